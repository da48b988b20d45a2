"""Fit Chebyshev calibration functions to a session, every order at once (eqs. 5-9).

The pipeline: select points (``selection``), compute the ideal centroids g_x,
g_y from the rig geometry (eqs. 1-4), normalise (Vx, Vy) onto [-1, 1]^2, build
the design H of the highest order, factorise once (``lsq``), read every order's
coefficients and residuals from that factorisation, and K-fold cross-validate
every order the same way (one factorisation per fold).

Order choice (``order=None``, the CLI's ``--order auto``): the one-standard-error rule, the lowest
order whose combined CV RMS sqrt((cv_x^2 + cv_y^2) / 2) is within one standard error over the folds of
the smallest (``crossval.one_standard_error``).

High orders (issue 12, item 3): every order is fitted with a spectral roughness penalty whose weight mu
is chosen per order by the same cross-validation from ``ROUGHNESS_GRID`` (``lsq.regularise``); each
order's statistics (``OrderStats``) report mu, the effective degrees of freedom and the CV RMS
without it.  Cross-validation decides the light threshold and the outliers inside each fold
(``fold_selections``, item 6).

Order range: the default range (``DEFAULT_ORDERS``, 1:40) is capped at the
highest order the valid points support, and the cap is said
(``FitResult.orders_note``); an explicit range the points cannot determine is an
error naming the ``--orders`` to use (an explicit range they determine but do
not support is fitted, with a note).  An order is *supported* when every
training fold holds at least ``SUPPORT_MARGIN`` (1.5) times as many points as
the order has coefficients per axis: a fold that merely determines its
coefficients exactly (no spare points) interpolates its noise and predicts
nothing (``supported_order``, ``points_needed``).  Fewer points than order 1
supports is one message, whatever was asked (``min_points``).  ``FitOptions.for_orders`` builds the
options of a ``--orders`` argument (None: the default range, capped).

Gross outliers are found with a fit of fixed order 20 (or the highest order
the points support), whatever ``orders`` asks for, so the set of points used
does not depend on the range of orders reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from visnav_lab.calib.basis import Normalisation, design_matrix, n_coeffs
from visnav_lab.calib.crossval import FoldSelection, cross_validate, one_standard_error
from visnav_lab.calib.lsq import DEFAULT_RIDGE_REL, data_factor, factorise, regularise
from visnav_lab.calib.model import CalibrationModel, Domain, convex_hull
from visnav_lab.calib.order_stats import OrderStats
from visnav_lab.calib.selection import OUTLIER_K, Selection, reject_outliers, select_points
from visnav_lab.calib.weights import WEIGHTINGS, light_variance_m2, noise_rms_m
from visnav_lab.errors import VisnavError
from visnav_lab.rig import Geometry

DEFAULT_WEIGHTS = "light"  # gains 3-23 % between nodes over "none" (docs/calibration.md, Weights)
USABLE_RATIO = 2.0  # a forced order is usable when its CV RMS in excess of the noise is within this x the best's
ROUGHNESS_GRID: tuple[float, ...] = (0.0,) + tuple(float(10.0 ** (e / 2)) for e in range(-8, 1))
"""The roughness weights mu cross-validation chooses from, per order (``lsq.regularise``): none, and
1e-4 .. 1 in half decades."""
OUTLIER_FIT_ORDER = 20
DEFAULT_ORDERS: tuple[int, int] = (1, 40)
SUPPORT_MARGIN = 1.5  # points per training fold / coefficients per axis, at least, for an order to count

Progress = Callable[[str], None]


@dataclass(frozen=True)
class FitOptions:
    """What ``visnav-lab fit`` may be told; defaults are the CLI's."""

    orders: tuple[int, int] = DEFAULT_ORDERS
    order: int | None = None  # None: auto
    folds: int = 5
    seed: int = 0
    min_sum: float | None = None
    outlier_k: float = OUTLIER_K
    ridge_rel: float = DEFAULT_RIDGE_REL
    roughness: float | None = None  # mu of the roughness penalty; None: chosen per order by CV; else this mu
    # at every order (0: off)
    weights: str = DEFAULT_WEIGHTS  # "none", "samples" or "light" (calib.weights)
    # cap ``orders`` at what the data support (and say so) instead of failing; None: cap only the default
    # range; False: an explicit range (refused when the points cannot determine it). FitOptions.for_orders
    cap_orders: bool | None = None

    def capping(self) -> bool:
        """Whether the order range is capped at what the data support."""
        return self.orders == DEFAULT_ORDERS if self.cap_orders is None else bool(self.cap_orders)

    @classmethod
    def for_orders(cls, orders: tuple[int, int] | None, **fields) -> "FitOptions":
        """The options of a ``--orders LO:HI`` argument: None = the default range, capped at what the
        data support (and said); an explicit range (even 1:40) is fitted as asked or refused."""
        if orders is None:
            return cls(orders=DEFAULT_ORDERS, cap_orders=True, **fields)
        return cls(orders=tuple(orders), cap_orders=False, **fields)

    @property
    def roughness_grid(self) -> list[float]:
        """The roughness weights cross-validation scores: ``ROUGHNESS_GRID`` (``--roughness auto``), else 0
        and the given mu (the unregularised curve is always scored, to report the remedy's effect)."""
        return list(ROUGHNESS_GRID) if self.roughness is None else sorted({0.0, float(self.roughness)})

    @property
    def orders_arg(self) -> tuple[int, int] | None:
        """The ``--orders`` that makes these options again (None: the default, capped)."""
        return None if self.capping() and self.orders == DEFAULT_ORDERS else self.orders


@dataclass
class CalibrationData:
    """Points of a session ready to fit: voltages, light, weights and ideal centroids."""

    vx: NDArray[np.float64]
    vy: NDArray[np.float64]
    light: NDArray[np.float64]
    gx: NDArray[np.float64]
    gy: NDArray[np.float64]
    in_front: NDArray[np.bool_]
    variance: NDArray[np.float64] | None = None
    saturated: NDArray[np.bool_] | None = None

    @classmethod
    def from_points(cls, points: dict[str, NDArray], geometry: Geometry) -> "CalibrationData":
        beacon = points.get("beacon", np.zeros(len(points["vx"])))
        gx, gy, front = geometry.ideal_points(points["roll_deg"], points["pitch_deg"], points["yaw_deg"],
                                              np.asarray(beacon, int))
        var = point_variance(points)
        sat = np.asarray(points["saturated"]) > 0 if "saturated" in points else None
        return cls(points["vx"], points["vy"], points["sum"], gx, gy, front, var, sat)


def point_variance(points: dict[str, NDArray]) -> NDArray[np.float64] | None:
    """Variance of each point's mean voltage, (vx_std^2 + vy_std^2) / (2 n_samples); None if unknown.

    Missing values are filled with the median and tiny ones floored at 1 % of
    it, so one lucky point cannot dominate the fit.
    """
    sx, sy = points.get("vx_std"), points.get("vy_std")
    if sx is None or sy is None:
        return None
    n = np.asarray(points.get("n_samples", np.ones_like(sx)), float)
    n = np.where(np.isfinite(n) & (n >= 1), n, 1.0)
    var = (np.asarray(sx, float) ** 2 + np.asarray(sy, float) ** 2) / (2 * n)
    good = np.isfinite(var) & (var > 0)
    if not good.any():
        return None
    med = float(np.median(var[good]))
    var = np.where(good, var, med)
    return np.maximum(var, 0.01 * med)


@dataclass
class FitResult:
    """Everything a fit produced: per-order statistics, coefficients, the chosen model."""

    n_points_total: int
    selection: Selection
    orders: list[int]
    stats: list[OrderStats]
    chosen_order: int
    coefficients: dict[int, tuple[NDArray, NDArray]]
    normalisation: Normalisation
    domain_hull: NDArray[np.float64]
    data: CalibrationData
    focal_length_m: float
    auto_rule: str
    ridge: float
    options: FitOptions = field(default_factory=FitOptions)
    orders_note: str = ""  # set when the order range was capped, or an explicit one exceeds what the data support
    cv_not_scored: dict[str, int] = field(default_factory=dict)  # held-out points the folds' own rules dropped
    noise_m: float = math.nan  # measurement noise per axis in metres from the sample variances (weights.noise_rms_m)
    cv_train_points: float = math.nan  # mean training points per cross-validation fold (FitResult.error_estimate_m)
    fit_weights: NDArray[np.float64] | None = None  # the full fit's weights at the used points, mean 1 (None: unweighted)
    weights_note: str = ""  # set when the asked weights fell back to none ("light asked; no sample variances")
    _domain: Domain | None = field(default=None, repr=False, compare=False)

    @property
    def weights_used(self) -> str:
        """The weights the fit used: ``options.weights``, or "none" when they fell back (``weights_note``)."""
        return "none" if self.weights_note else self.options.weights

    def error_estimate_m(self, s: OrderStats) -> tuple[float, float]:
        """The error of the full fit at ``s``'s order estimated from the cross-validation, and its standard
        error over the folds (NaN, NaN: noise unknown).

        The excess sqrt(CV^2 - noise^2) is the error of fits on a training fold (about (K-1)/K of the n
        points) at the nodes they did not see.  Its noise-driven part, for a fit with p effective degrees
        of freedom, is about noise^2 p / (n_t - p) there (the variance of a linear fit at a new point),
        and the full fit's between the nodes about noise^2 p / n (its in-sample variance); the difference
        grows with p, so the excess inflates the best (high-p, variance-limited) order's error more than a
        truncation-limited one's, and the ratio read low near the threshold (paper_2deg.h5: order 20 read
        1.98x against 2.33x true).  The estimate exchanges the one for the other:
        sqrt(max(CV^2 - noise^2 - noise^2 (p / (n_t - p) - p / n), 0))."""
        if not np.isfinite(self.noise_m):
            return math.nan, math.nan
        n = float(self.selection.keep.sum())
        n_t = self.cv_train_points if np.isfinite(self.cv_train_points) else n * (self.options.folds - 1) / self.options.folds
        p = min(float(s.effective_dof), 0.95 * n_t)
        extra = self.noise_m**2 * (p / (n_t - p) - p / n)
        e2 = s.cv_rms_m**2 - self.noise_m**2 - extra
        e = math.sqrt(max(e2, 0.0))
        # d(e^2) = 2 CV d(CV): one standard error of the CV RMS carried to the estimate
        se = s.cv_rms_m * s.cv_se_m / e if e > 0 and np.isfinite(s.cv_se_m) else math.nan
        return e, se

    def verdict_ratio(self, order: int | None = None) -> tuple[float, float, float, OrderStats, bool]:
        """``order``'s estimated error over the best order's (``error_estimate_m``), the range one standard
        error over the folds either way gives (errors of the two added in quadrature), the best order, and
        whether the ratio is of error estimates beyond the noise (False: plain CV RMS values, no noise known)."""
        s = self.stats_of(order)
        est = {t.order: self.error_estimate_m(t) for t in self.stats}
        finite = [t for t in self.stats if np.isfinite(est[t.order][0]) and est[t.order][0] > 0]
        if finite:
            best = min(finite, key=lambda t: t.cv_rms_m)  # the CV's best order (its estimate is the least noisy)
            (e_s, se_s), (e_b, se_b) = est[s.order], est[best.order]
            ratio = e_s / e_b
            rel = math.hypot(se_s / e_s if e_s > 0 and np.isfinite(se_s) else 0.0,
                             se_b / e_b if np.isfinite(se_b) else 0.0)
            return ratio, ratio * (1 - rel), ratio * (1 + rel), best, True
        best = min(self.stats, key=lambda t: (t.cv_rms_m if np.isfinite(t.cv_rms_m) else np.inf))
        ratio = s.cv_rms_m / best.cv_rms_m if best.cv_rms_m > 0 else np.inf
        rel = math.hypot(*(t.cv_se_m / t.cv_rms_m if np.isfinite(t.cv_se_m) and t.cv_rms_m > 0 else 0.0
                           for t in (s, best)))
        return ratio, ratio * (1 - rel), ratio * (1 + rel), best, False

    def order_verdict(self, order: int | None = None) -> tuple[bool, str]:
        """Whether ``order``'s error is within ``USABLE_RATIO`` (2x) of the best order's, and the sentence that
        says so: ``order N: DECISION. Detail: DETAIL`` (``verdict_parts``)."""
        ok, decision, detail = self.verdict_parts(order)
        return ok, f"order {self.stats_of(order).order}: {decision}. Detail: {detail}"

    def verdict_parts(self, order: int | None = None) -> tuple[bool, str, str]:
        """``order_verdict``'s decision and its detail apart (the report shows them in two places): the
        decision first, then what was compared and how sure it is.

        A CV RMS contains the noise of the held-out points (~2.5 um on the paper grid) whatever the fit, so
        a ratio of CV RMS values calls truncation-limited orders usable; the verdict compares the full fit's
        error estimated from the CV RMS beyond the noise (``error_estimate_m``, the noise from the sample
        variances, ``noise_m``).  It is usable only when the whole range of one standard error over the
        folds is within 2x: a range reaching past 2x says plainly that the order may exceed it.  Without
        sample variances (or with every order at the noise) there is no error beyond the noise to compare:
        the verdict says it CANNOT TELL and is not ok (a ratio of CV RMS values read 1.43x for
        paper_2deg's order 20 without them, 2.33x true)."""
        s = self.stats_of(order)
        ratio, lo, hi, best, beyond = self.verdict_ratio(order)
        span = f"{ratio:.2f} x (one standard error over the folds: {lo:.2f}-{hi:.2f} x)"
        advice = f"use --order auto or --order {best.order}"
        remedy = (f"roughness mu {s.roughness:.3g} chosen by cross-validation, {s.effective_dof:.0f} effective "
                  f"degrees of freedom of {s.n_coeffs}; without it {s.cv_rms_plain_m * 1e6:.3g} um"
                  if s.roughness > 0 else "no roughness penalty (cross-validation chose none)")
        if not beyond:
            why = ("the session has no sample variances, so the measurement noise is unknown"
                   if not np.isfinite(self.noise_m) else
                   f"every order's CV RMS is within the measurement noise ({self.noise_m * 1e6:.3g} um)")
            decision = (f"CANNOT TELL WHETHER ORDER {s.order} IS USABLE - {why}, and a ratio of CV RMS values "
                        f"({span} the best order's, order {best.order}) understates the fit's error; use --order auto")
            return False, decision, (f"CV RMS {s.cv_rms_m * 1e6:.3g} um against {best.cv_rms_m * 1e6:.3g} um "
                                     f"at order {best.order}; {remedy}")
        e_s, e_b = self.error_estimate_m(s)[0], self.error_estimate_m(best)[0]
        if ratio > USABLE_RATIO:
            head = f"NOT USABLE AS ASKED - {span} the best order's error beyond the noise; {advice}"
        elif hi > USABLE_RATIO:
            head = (f"MAY NOT BE USABLE AS ASKED - {span} the best order's error beyond the noise, and the "
                    f"range reaches past {USABLE_RATIO:g} x; {advice}")
        else:
            head = f"usable - {span} the best order's error beyond the noise, within {USABLE_RATIO:g} x"
        detail = (f"CV RMS {s.cv_rms_m * 1e6:.3g} um; the error estimated from the CV RMS beyond the "
                  f"measurement noise (sqrt(CV^2 - noise^2) with the noise {self.noise_m * 1e6:.3g} um from the "
                  f"sample variances, the fold fits' extra variance exchanged for the full fit's) is "
                  f"{e_s * 1e6:.3g} um against {e_b * 1e6:.3g} um at order {best.order} (CV RMS "
                  f"{best.cv_rms_m * 1e6:.3g} um); {remedy}")
        return bool(hi <= USABLE_RATIO), head, detail

    def stats_of(self, order: int | None = None) -> OrderStats:
        """The statistics of ``order`` (default the chosen one)."""
        order = self.chosen_order if order is None else order
        return next(s for s in self.stats if s.order == order)

    def model(self, order: int | None = None) -> CalibrationModel:
        order = self.chosen_order if order is None else order
        a, b = self.coefficients[order]
        m = CalibrationModel(order, a, b, self.normalisation, self.focal_length_m, self.domain_hull,
                             domain=self._domain)
        self._domain = m.domain  # the same for every order: built by the first model, then shared
        return m

    def used(self) -> NDArray[np.bool_]:
        return self.selection.keep

    def residuals(self, order: int | None = None) -> tuple[NDArray, NDArray]:
        """g - f(V) at the used points for ``order`` (default the chosen one), metres."""
        m = self.model(order)
        keep = self.selection.keep
        x, y = m.xy(self.data.vx[keep], self.data.vy[keep])
        return self.data.gx[keep] - x, self.data.gy[keep] - y


def points_needed(order: int, margin: float = SUPPORT_MARGIN) -> int:
    """Points a training fold needs for ``order`` to count as supported: ``margin`` x its coefficients."""
    return math.ceil(margin * n_coeffs(order) - 1e-9)


def _highest_order(n_points: int, cap: int, margin: float = 1.0) -> int:
    """The highest order <= cap that ``n_points`` points support with ``margin`` (-1: none, not even 0)."""
    return max((k for k in range(cap + 1) if points_needed(k, margin) <= n_points), default=-1)


def _n_train(m: int, folds: int) -> int:
    """Points in the smallest training fold of ``m`` points in ``folds`` folds."""
    return m - -(-m // folds)


def supported_order(m: int, folds: int, cap: int, margin: float = SUPPORT_MARGIN) -> int:
    """The highest order <= cap that ``m`` points support: every training fold holds at least ``margin``
    times its coefficients per axis (-1: none)."""
    return _highest_order(_n_train(m, folds), cap, margin)


def min_points(order: int, folds: int, margin: float = SUPPORT_MARGIN) -> int:
    """The fewest valid points that support ``order`` (every training fold ``margin`` x its coefficients)."""
    m = points_needed(order, margin)
    while _n_train(m, folds) < points_needed(order, margin):
        m += 1
    return m


def _support(m: int, folds: int, context: str = "") -> str:
    return f"{context}{m} valid points ({_n_train(m, folds)} per training fold)"


def _too_few(m: int, folds: int, context: str = "") -> VisnavError:
    """The one message for points that support no calibration of order >= 1 (no advice to fit a constant)."""
    return VisnavError(
        f"{context}{m} usable point{'' if m == 1 else 's'}: too few for any calibration of order >= 1 (needs at least "
        f"{min_points(1, folds)} with {folds} folds: each training fold {SUPPORT_MARGIN:g} x the "
        f"{n_coeffs(1)} coefficients of order 1); record more points"
    )


def _check_enough(m: int, lo: int, order: int, folds: int, context: str = "") -> None:
    """Refuse an explicit order range the points cannot determine, naming the --orders to use (the range
    they support, with the margin)."""
    if _n_train(m, folds) >= n_coeffs(order):
        return
    top = supported_order(m, folds, order)
    if top < 1:
        raise _too_few(m, folds, context)
    raise VisnavError(
        f"too few valid points for order {order}: {_support(m, folds, context)} cannot determine "
        f"{n_coeffs(order)} coefficients; the highest order they support is {top} (a training fold needs "
        f"{SUPPORT_MARGIN:g} x the coefficients per axis); use --orders {min(lo, top)}:{top} (or leave out "
        "--orders: the default range is capped at what the data support)"
    )


def _explicit_note(m: int, lo: int, hi: int, folds: int) -> str:
    """The note for an explicit range whose top orders the points determine but do not support."""
    top = supported_order(m, folds, hi)
    if top >= hi:
        return ""
    first = max(top + 1, lo)
    span = f"order {hi}" if first == hi else f"orders {first} to {hi}"
    return (f"{span} (asked for by --orders): {_support(m, folds)} hold fewer than {SUPPORT_MARGIN:g} x "
            f"their coefficients per training fold, so their CV RMS says little; supported: up to order {top}")


def _capped_top(m: int, lo: int, hi: int, folds: int, capping: bool, context: str = "") -> int:
    """The top order to fit: ``hi``, or (capping) the highest the ``m`` points support."""
    if not capping:
        _check_enough(m, lo, hi, folds, context)
        return hi
    top = supported_order(m, folds, hi)
    if top < max(lo, 1):
        if top < 1:
            raise _too_few(m, folds, context)
        raise VisnavError(
            f"too few valid points: {_support(m, folds, context)} support at most order {top}, "
            f"below the lowest order asked for ({lo}); use --orders 1:{top}"
        )
    return top


def _order_residuals(h: NDArray, g: NDArray, coeffs: NDArray, order: int) -> NDArray:
    return g - h[:, : n_coeffs(order)] @ coeffs


def _weights(variance: NDArray | None, mask: NDArray[np.bool_]) -> NDArray | None:
    if variance is None:
        return None
    w = 1.0 / variance[mask]
    return w / w.mean()


def fit_variance(data: CalibrationData, selected: NDArray[np.bool_], weighting: str) -> NDArray | None:
    """The per-point variance the weights are 1 / of (``weights``; None: unweighted), at every point, from the
    statistics of the ``selected`` points only (``light``: the model and its local scale fitted to them; None
    when they are too few for it, fewer than 9)."""
    if weighting not in WEIGHTINGS:
        raise VisnavError(f"--weights {weighting}: expected one of {', '.join(WEIGHTINGS)}")
    if weighting == "none" or data.variance is None:
        return None
    if weighting == "samples":
        return data.variance
    s = selected
    try:
        var = light_variance_m2(data.light[s], data.variance[s], data.vx[s], data.vy[s], data.gx[s], data.gy[s],
                                at=(data.light, data.vx, data.vy))
    except ValueError:  # too few points (< 9) for the light model and its local scale: unweighted
        return None
    return np.where(np.isfinite(var) & (var > 0), var, np.nanmedian(var[s]))  # dark or non-finite: no fit uses them


@dataclass(frozen=True)
class _OutlierFit:
    """The fixed-order fit the outlier rule judges residuals by (on one set of points)."""

    norm: Normalisation
    order: int
    coeffs: NDArray

    def residual(self, data: CalibrationData, mask: NDArray[np.bool_], weights: NDArray | None = None) -> NDArray:
        """|residual| at ``mask``'s points, standardised by the fit's weights (r sqrt(w), w of mean 1) when
        weighted, so a point the weights expect to be noisy (a dim edge point) is judged by its own noise
        and not called an outlier for it (issue 12, item 2 of the review)."""
        u, v = self.norm.apply(data.vx[mask], data.vy[mask])
        g = np.column_stack([data.gx[mask], data.gy[mask]])
        r = _order_residuals(design_matrix(u, v, self.order), g, self.coeffs, self.order)
        r = np.hypot(r[:, 0], r[:, 1])
        return r if weights is None else r * np.sqrt(weights)


def _outlier_fit(data: CalibrationData, mask: NDArray[np.bool_], norm: Normalisation, ridge_rel: float,
                 weights: Callable[[NDArray[np.bool_]], NDArray | None]) -> _OutlierFit:
    order = max(_highest_order(int(mask.sum()) // 3, OUTLIER_FIT_ORDER), 0)
    u, v = norm.apply(data.vx[mask], data.vy[mask])
    g = np.column_stack([data.gx[mask], data.gy[mask]])
    c = factorise(design_matrix(u, v, order), g, weights(mask), order=order, ridge_rel=ridge_rel).coefficients(order)
    return _OutlierFit(norm, order, c)


def _select(data: CalibrationData, within: NDArray[np.bool_], options: FitOptions,
            weights: Callable[[NDArray[np.bool_]], NDArray | None]) -> Selection:
    """Selection steps 1-4 (``selection``) using only the points of ``within``'s statistics."""
    sel = select_points(data.in_front & within, data.vx, data.vy, data.light, min_sum=options.min_sum,
                        saturated=data.saturated)
    if not sel.keep.any():
        return sel
    norm0 = Normalisation.from_data(data.vx[sel.keep], data.vy[sel.keep])

    def residual_of(mask: NDArray[np.bool_]) -> NDArray:
        return _outlier_fit(data, mask, norm0, options.ridge_rel, weights).residual(data, mask, weights(mask))

    return reject_outliers(sel, residual_of, options.outlier_k)


def candidates(data: CalibrationData) -> NDArray[np.bool_]:
    """Points any selection could use, by facts of each point alone (in front, finite, not saturated)."""
    ok = np.asarray(data.in_front, bool) & np.isfinite(data.vx) & np.isfinite(data.vy) & np.isfinite(data.light)
    if data.saturated is not None:
        ok &= ~np.asarray(data.saturated, bool)
    return ok


def fold_selections(data: CalibrationData, options: FitOptions) -> list[tuple[NDArray, NDArray, dict, NDArray | None]]:
    """Per fold: (training mask kept by the training fold's own selection, held-out mask its rules
    would use, held-out points they drop by reason, the fold's weights at its kept training points or None).
    Folds are drawn over ``candidates``.  The weights (``options.weights``) are the fold's own: the light
    model and its local scale fitted to the fold's lit training points (``fit_variance``)."""
    pool = np.flatnonzero(candidates(data))
    fold_of = np.random.default_rng(options.seed).permutation(len(pool)) % options.folds
    out = []
    for k in range(options.folds):
        train = np.zeros(len(data.vx), bool)
        train[pool[fold_of != k]] = True
        test = np.zeros(len(data.vx), bool)
        test[pool[fold_of == k]] = True
        lit_train = select_points(data.in_front & train, data.vx, data.vy, data.light, min_sum=options.min_sum,
                                  saturated=data.saturated).keep
        variance = fit_variance(data, lit_train, options.weights) if lit_train.any() else None

        def weights(mask: NDArray[np.bool_], variance: NDArray | None = variance) -> NDArray | None:
            return _weights(variance, mask)

        sel = _select(data, train, options, weights)
        n_test = int(test.sum())
        lit = test & (data.light >= sel.sum_threshold) & (data.light > 0)
        scored = lit.copy()
        if options.outlier_k > 0 and np.isfinite(sel.outlier_threshold_m) and sel.keep.sum() > 3 and lit.any():
            fit = _outlier_fit(data, sel.keep, Normalisation.from_data(data.vx[sel.keep], data.vy[sel.keep]),
                               options.ridge_rel, weights)
            idx = np.flatnonzero(lit)
            scored[idx[fit.residual(data, lit, weights(lit)) > sel.outlier_threshold_m]] = False
        out.append((sel.keep, scored, {"dark": n_test - int(lit.sum()), "outlier": int(lit.sum() - scored.sum())},
                    weights(sel.keep)))
    return out


def fit_calibration(
    data: CalibrationData,
    focal_length_m: float,
    options: FitOptions = FitOptions(),
    progress: Progress | None = None,
) -> FitResult:
    """Fit orders ``options.orders`` and choose one; raises VisnavError on unusable data."""
    say = progress or (lambda _msg: None)
    lo, hi = options.orders
    if not 0 <= lo <= hi:
        raise VisnavError(f"orders {lo}:{hi}: need 0 <= LO <= HI")
    if options.order is not None and not lo <= options.order <= hi:
        raise VisnavError(f"--order {options.order} is outside --orders {lo}:{hi}")
    if options.folds < 2:
        raise VisnavError(f"--folds {options.folds}: cross-validation needs at least 2 folds")
    if options.roughness is not None and not options.roughness >= 0:
        raise VisnavError(f"--roughness {options.roughness}: must be >= 0 (0 = off) or auto")
    n_total = len(data.vx)
    sel = select_points(data.in_front, data.vx, data.vy, data.light, min_sum=options.min_sum,
                        saturated=data.saturated)
    n_sel = int(sel.keep.sum())
    if n_sel == 0:
        raise VisnavError(
            f"no valid points: of {n_total}, {sel.dropped['behind_lens']} behind the lens, "
            f"{sel.dropped['non_finite']} not finite, {sel.dropped.get('saturated', 0)} saturated, "
            f"{sel.dropped['dark']} dark (sum below {sel.sum_threshold:.3g})"
        )
    hi = _capped_top(n_sel, lo, hi, options.folds, options.capping())

    variance = fit_variance(data, sel.keep, options.weights)
    weights_note = ""
    if options.weights != "none" and variance is None:  # fell back to unweighted: said and recorded
        weights_note = f"{options.weights} asked; " + ("no sample variances" if data.variance is None else
                                                       "too few points with sample variances for the light model")

    def weights_of(mask: NDArray[np.bool_]) -> NDArray | None:
        return _weights(variance, mask)

    say(f"selected {n_sel} of {n_total} points; checking for outliers")
    sel = _select(data, np.ones(n_total, bool), options, weights_of)
    keep = sel.keep
    m = int(keep.sum())
    hi = _capped_top(m, lo, hi, options.folds, options.capping(), f"after dropping {sel.dropped['outlier']} outliers, ")
    asked = options.orders[1]
    note = "" if options.capping() else _explicit_note(m, lo, hi, options.folds)
    if note:
        say(note)
    if hi < asked:
        asked_text = f"the default {lo}:{asked}" if options.orders == DEFAULT_ORDERS else f"{lo}:{asked}"
        note = (f"orders capped at {lo}:{hi} instead of {asked_text}: {_support(m, options.folds)} support "
                f"at most order {hi} ({n_coeffs(hi)} coefficients per axis; a training fold needs "
                f"{SUPPORT_MARGIN:g} x the coefficients, {points_needed(hi + 1)} for order {hi + 1}); "
                "record more points for higher orders")
        say(note)
    if options.order is not None and options.order > hi:
        raise VisnavError(f"--order {options.order}: {_support(m, options.folds)} support at most order {hi}; "
                          f"choose --order {hi} or lower")
    need = n_coeffs(hi)
    orders = list(range(lo, hi + 1))
    grid = options.roughness_grid

    # Cross-validation with the selection decided inside each fold (its training points only).
    say("selecting points inside each cross-validation fold")
    folds = fold_selections(data, options)
    fold_top = _highest_order(min(int(train.sum()) for train, _, _, _ in folds), hi)
    if fold_top < hi:  # a fold's own selection kept fewer training points than the capped range assumed
        if fold_top < max(lo, 1) or (options.order is not None and options.order > fold_top):
            raise VisnavError(f"too few valid points: a cross-validation fold's own selection keeps "
                              f"{min(int(t.sum()) for t, _, _, _ in folds)} training points, which determine at most "
                              f"order {fold_top}; record more points or use fewer --folds")
        note = (note + "; " if note else "") + (f"orders capped at {lo}:{fold_top}: a cross-validation fold's own "
                                                f"selection keeps too few training points for order {hi}")
        say(note)
        hi = fold_top
        need = n_coeffs(hi)
        orders = list(range(lo, hi + 1))
    used = keep.copy()
    for train, test, _, _ in folds:
        used |= train | test
    row_of = np.full(n_total, -1)
    row_of[used] = np.arange(int(used.sum()))
    norm = Normalisation.from_data(data.vx[keep], data.vy[keep])
    u, v = norm.apply(data.vx[used], data.vy[used])
    h = design_matrix(u, v, hi)
    g = np.column_stack([data.gx[used], data.gy[used]])
    fold_sel = [FoldSelection(row_of[np.flatnonzero(train)], row_of[np.flatnonzero(test)], reasons, w)
                for train, test, reasons, w in folds]
    cv = cross_validate(h, g, fold_sel, orders=orders, roughness=grid, ridge_rel=options.ridge_rel, say=say)
    best_w = cv.best_weight()
    if options.roughness is not None:  # --roughness MU (or off): MU at every order, as given; 0 is scored anyway
        best_w = np.full(len(orders), grid.index(float(options.roughness)))
    rms, se = cv.rms(), cv.standard_error()
    plain = grid.index(0.0)

    # The fits on every used point: one data factorisation, one regularisation per weight chosen.
    say(f"factorising order {hi} design ({m} points x {need} coefficients)")
    rows = row_of[np.flatnonzero(keep)]
    w_keep = _weights(variance, keep)
    base = data_factor(h, g, w_keep, order=hi, rows=rows)
    factors = {int(i): regularise(base, ridge_rel=options.ridge_rel, roughness=grid[int(i)])
               for i in sorted(set(best_w.tolist()) | {plain})}
    dof = {i: f.effective_dof() for i, f in factors.items()}
    h_keep, g_keep = h[rows], g[rows]
    coefficients: dict[int, tuple[NDArray, NDArray]] = {}
    stats: list[OrderStats] = []
    for o_idx, order in enumerate(orders):
        wi = int(best_w[o_idx])
        factor = factors[wi]
        c = factor.coefficients(order)
        coefficients[order] = (c[:, 0].copy(), c[:, 1].copy())
        r = _order_residuals(h_keep, g_keep, c, order)
        stats.append(OrderStats(
            order=order,
            n_coeffs=n_coeffs(order),
            fit_std_x_m=float(np.std(r[:, 0])),
            fit_std_y_m=float(np.std(r[:, 1])),
            fit_rms_x_m=float(np.sqrt(np.mean(r[:, 0] ** 2))),
            fit_rms_y_m=float(np.sqrt(np.mean(r[:, 1] ** 2))),
            max_abs_x_m=float(np.max(np.abs(r[:, 0]))),
            max_abs_y_m=float(np.max(np.abs(r[:, 1]))),
            cond=float(factor.cond[order]),
            cond_effective=float(factor.cond_effective[order]),
            cv_rms_x_m=float(rms[wi, o_idx, 0]),
            cv_rms_y_m=float(rms[wi, o_idx, 1]),
            cv_se_m=float(se[wi, o_idx]),
            cv_rms_plain_x_m=float(rms[plain, o_idx, 0]),
            cv_rms_plain_y_m=float(rms[plain, o_idx, 1]),
            roughness=float(grid[wi]),
            effective_dof=float(dof[wi][order]),
        ))

    if options.order is None:
        chosen, rule = one_standard_error(orders, np.array([s.cv_rms_m for s in stats]),
                                          np.array([s.cv_se_m for s in stats]))
    else:
        chosen = options.order
        rule = "given by --order"
    say(f"chosen order {chosen} ({rule})")
    return FitResult(
        n_points_total=n_total,
        selection=sel,
        orders=orders,
        stats=stats,
        chosen_order=chosen,
        coefficients=coefficients,
        normalisation=norm,
        domain_hull=convex_hull(data.vx[keep], data.vy[keep]),
        data=data,
        focal_length_m=focal_length_m,
        auto_rule=rule,
        ridge=factors[plain].ridge,
        options=options,
        orders_note=note,
        cv_not_scored=cv.not_scored,
        fit_weights=w_keep,
        weights_note=weights_note,
        cv_train_points=float(np.mean([len(f.train) for f in fold_sel])),
        noise_m=noise_rms_m(None if data.variance is None else data.variance[keep], data.vx[keep], data.vy[keep],
                            data.gx[keep], data.gy[keep]),
    )
