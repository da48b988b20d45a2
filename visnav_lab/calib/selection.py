"""Which recorded points a calibration may use, and why the others were dropped.

1. the beacon must be in front of the lens (d3 > 0, from the rig geometry);
2. the voltages must be finite, and the electronics must not have flagged
   the point saturated;
3. the light level must say the spot is on the detector: out of the field of
   view the electronics return dark-current garbage that geometry cannot
   flag.  The threshold comes from the data: Otsu's two-class split of
   log10(sum), accepted only when the classes are clearly separate (at least
   one decade between their means and a between-class share of variance of
   at least 0.8), the threshold in the middle (in log10) of the gap between
   the brightest dark and the dimmest lit point; otherwise there is no dark
   population and no point is dropped for light.  ``min_sum`` overrides the rule.  A sum <= 0 is
   always dark;
4. gross outliers: points whose residual to a moderate-order fit is more
   than ``outlier_k`` robust standard deviations (1.4826 MAD) above the
   median residual.  They are peeled off worst first (each pass drops only
   residuals above half the largest one, then refits), because a gross
   outlier drags the fit near it and makes its honest neighbours look bad.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray

DECADE_SEPARATION = 1.0
MIN_BETWEEN_SHARE = 0.8
OUTLIER_K = 10.0


@dataclass
class Selection:
    """The outcome of point selection: a mask and the reasons points were dropped."""

    keep: NDArray[np.bool_]
    dropped: dict[str, int] = field(default_factory=dict)
    sum_threshold: float = 0.0
    threshold_rule: str = ""
    outlier_threshold_m: float = np.inf
    outlier_index: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def summary(self) -> dict:
        return {
            "n_kept": int(self.keep.sum()),
            "dropped": dict(self.dropped),
            "sum_threshold": float(self.sum_threshold),
            "threshold_rule": self.threshold_rule,
            "outlier_threshold_m": float(self.outlier_threshold_m),
            "outlier_index": [int(i) for i in self.outlier_index],
        }


def otsu_split(values: NDArray[np.float64], bins: int = 256) -> tuple[float, float, float, float]:
    """Otsu's threshold of ``values``: (threshold, between-class share, low mean, high mean)."""
    hist, edges = np.histogram(values, bins=bins)
    centers = (edges[:-1] + edges[1:]) / 2
    w = hist.astype(float) / hist.sum()
    w0 = np.cumsum(w)
    m = np.cumsum(w * centers)
    mt = m[-1]
    w1 = 1.0 - w0
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mt * w0 - m) ** 2 / (w0 * w1)
    between[~np.isfinite(between)] = 0.0
    k = int(np.argmax(between))
    total = float(np.var(values))
    share = float(between[k] / total) if total > 0 else 0.0
    lo_mean = m[k] / w0[k] if w0[k] > 0 else centers[0]
    hi_mean = (mt - m[k]) / w1[k] if w1[k] > 0 else centers[-1]
    return float(edges[k + 1]), share, float(lo_mean), float(hi_mean)


def light_threshold(sum_values: NDArray[np.float64]) -> tuple[float, str]:
    """The sum level below which the spot is taken to be off the detector, and the rule used."""
    s = np.asarray(sum_values, float)
    s = s[np.isfinite(s) & (s > 0)]
    if s.size < 10:
        return 0.0, "too few points to split dark from lit; none dropped for light"
    logs = np.log10(s)
    t, share, lo, hi = otsu_split(logs)
    below, above = logs[logs < t], logs[logs >= t]
    if below.size and above.size:  # the middle of the empty gap, not its bottom edge: a point a little
        t = (below.max() + above.min()) / 2  # brighter than every dark one of these is still dark
    if hi - lo >= DECADE_SEPARATION and share >= MIN_BETWEEN_SHARE:
        return float(10**t), (
            f"Otsu split of log10(sum): dark mean {10**lo:.3g}, lit mean {10**hi:.3g}, "
            f"between-class share {share:.2f}"
        )
    return 0.0, f"no dark population (Otsu classes {hi - lo:.2f} decades apart, share {share:.2f})"


def robust_outliers(residual_m: NDArray[np.float64], k: float = OUTLIER_K) -> tuple[NDArray[np.bool_], float]:
    """Mask of residual magnitudes above median + k * 1.4826 MAD, and that threshold."""
    r = np.asarray(residual_m, float)
    med = np.median(r)
    mad = 1.4826 * np.median(np.abs(r - med))
    thr = med + k * max(mad, 1e-15)
    return r > thr, float(thr)


def select_points(
    in_front: NDArray[np.bool_],
    vx: NDArray[np.float64],
    vy: NDArray[np.float64],
    light: NDArray[np.float64],
    *,
    min_sum: float | None = None,
    saturated: NDArray[np.bool_] | None = None,
) -> Selection:
    """Steps 1-3: geometry, finiteness, saturation and light level (outliers come after a first fit)."""
    keep = np.asarray(in_front, bool).copy()
    dropped = {"behind_lens": int((~keep).sum())}
    if saturated is not None:
        sat = keep & np.asarray(saturated, bool)
        dropped["saturated"] = int(sat.sum())
        keep &= ~sat
    finite = np.isfinite(vx) & np.isfinite(vy) & np.isfinite(light)
    dropped["non_finite"] = int((keep & ~finite).sum())
    keep &= finite
    if min_sum is None:
        threshold, rule = light_threshold(light[keep])
    else:
        threshold, rule = float(min_sum), "given by --min-sum"
    dark = keep & ((light < threshold) | (light <= 0))
    dropped["dark"] = int(dark.sum())
    keep &= ~dark
    return Selection(keep=keep, dropped=dropped, sum_threshold=threshold, threshold_rule=rule)


def reject_outliers(
    selection: Selection,
    residual_of: Callable[[NDArray[np.bool_]], NDArray[np.float64]],
    k: float = OUTLIER_K,
    max_passes: int = 30,
) -> Selection:
    """Step 4: drop gross outliers; ``residual_of(mask)`` fits on ``mask`` and returns
    the residual magnitude (metres) of every point of the mask."""
    keep = selection.keep.copy()
    outliers: list[int] = []
    thr = np.inf
    if k > 0:
        for _ in range(max_passes):
            idx = np.flatnonzero(keep)
            r = residual_of(keep)
            bad, thr = robust_outliers(r, k)
            if not bad.any():
                break
            bad &= r > 0.5 * r.max()
            outliers.extend(idx[bad].tolist())
            keep[idx[bad]] = False
    dropped = dict(selection.dropped, outlier=len(outliers))
    return Selection(
        keep=keep,
        dropped=dropped,
        sum_threshold=selection.sum_threshold,
        threshold_rule=selection.threshold_rule,
        outlier_threshold_m=thr,
        outlier_index=np.array(sorted(outliers), dtype=np.int64),
    )
