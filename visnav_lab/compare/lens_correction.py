"""A lens model plus a low-order polynomial correction: the hybrid baseline (issue 12).

Two stages, both fitted on the training samples only:

1. an OpenCV lens family (``opencv_models.LensMethod``: voltages as pixels, rays
   known from the gimbal) gives x_lens(V), the model's own undistortion;
2. its focal-plane residual on the training points, g - x_lens(V), is fitted by a
   total-degree Chebyshev series of order n in the voltages normalised onto
   [-1, 1]^2 by the training points' bounding box (the calibration core's basis,
   eqs. 5-9), by weighted least squares with the samples' weights.

The correction's order n is chosen from 0..``max_order`` (low: 8, 45
coefficients per axis, against the global fit's hundreds) by K-fold
cross-validation inside the training set, both stages refitted in every fold,
smallest RMS over x and y on the left-out fold; an order whose fold fits would
hold fewer than ``POINTS_PER_COEFF`` points per coefficient is not tried.
The held-out points never enter.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from visnav_lab.calib.basis import Normalisation, design_matrix, n_coeffs
from visnav_lab.compare.opencv_models import FAMILIES, FittedLens, LensFamily, LensMethod
from visnav_lab.compare.samples import Samples

MAX_ORDER = 8
FOLDS = 5
POINTS_PER_COEFF = 3
HYBRID_FAMILIES = ("opencv_fisheye", "opencv_plumb_bob")


def _family(name: str) -> LensFamily:
    return next(f for f in FAMILIES if f.name == name)


def _residual(lens: FittedLens, s: Samples) -> NDArray[np.float64]:
    """What the correction fits: g - lens(V) on ``s``, shape (n, 2)."""
    lx, ly = lens.xy(s.vx, s.vy)
    return np.column_stack([s.gx - lx, s.gy - ly])


def _solve(h: NDArray[np.float64], r: NDArray[np.float64], sw: NDArray[np.float64]) -> NDArray[np.float64]:
    """Weighted least squares of ``r`` on the columns of ``h`` (``sw``: sqrt weights, a column)."""
    c, *_ = np.linalg.lstsq(h * sw, r * sw, rcond=None)
    return c


def _correction(lens: FittedLens, s: Samples, norm: Normalisation, order: int) -> NDArray[np.float64]:
    """Weighted least-squares Chebyshev coefficients (n_coeffs(order), 2) of g - lens(V) on ``s``."""
    return _solve(design_matrix(*norm.apply(s.vx, s.vy), order), _residual(lens, s), np.sqrt(s.weight)[:, None])


@dataclass
class FittedLensCorrection:
    """x = x_lens(V) + H(V) c: the lens model, then the correction in the normalised voltages."""

    lens: FittedLens
    norm: Normalisation
    coeffs: NDArray[np.float64]
    order: int
    cv_rms_m: dict[int, float] = field(default_factory=dict)

    def xy(self, vx: NDArray, vy: NDArray) -> tuple[NDArray, NDArray]:
        vx, vy = np.ravel(vx), np.ravel(vy)
        lx, ly = self.lens.xy(vx, vy)
        d = design_matrix(*self.norm.apply(vx, vy), self.order) @ self.coeffs
        return lx + d[:, 0], ly + d[:, 1]

    @property
    def nbytes(self) -> int:
        return int(self.lens.nbytes + self.coeffs.nbytes + 4 * 8)  # + the normalisation

    @property
    def cost_rms_v(self) -> float:
        return self.lens.cost_rms_v

    def param_dict(self) -> dict[str, float]:
        return self.lens.param_dict()


@dataclass(frozen=True)
class LensCorrectionMethod:
    """Fit ``family`` (an OpenCV lens), then a Chebyshev correction of order chosen by CV (or ``order``)."""

    family_name: str = "opencv_fisheye"
    order: int | None = None
    max_order: int = MAX_ORDER
    folds: int = FOLDS
    seed: int = 0

    @property
    def name(self) -> str:
        return f"{self.family_name}+chebyshev"

    def _lens(self, s: Samples) -> FittedLens:
        return LensMethod(_family(self.family_name)).fit(s)

    def _choose(self, train: Samples) -> tuple[int, dict[int, float]]:
        """The order of smallest K-fold CV RMS (both stages refitted per fold) and the curve."""
        n = len(train)
        fold = np.random.default_rng(self.seed).permutation(n) % self.folds
        n_fit = n - int(np.ceil(n / self.folds))
        orders = [k for k in range(self.max_order + 1) if n_coeffs(k) * POINTS_PER_COEFF <= n_fit]
        if not orders:
            raise ValueError(f"{n} training points are too few for a polynomial correction")
        sq = {k: 0.0 for k in orders}
        top = max(orders)
        for j in range(self.folds):
            fit, val = train.subset(fold != j), train.subset(fold == j)
            lens = self._lens(fit)
            norm = Normalisation.from_data(fit.vx, fit.vy)
            # eq. 6's ordering: order k's columns are the first n_coeffs(k) of order top's, so each
            # fold builds its two design matrices once and every order takes a prefix
            h_fit = design_matrix(*norm.apply(fit.vx, fit.vy), top)
            h_val = design_matrix(*norm.apply(val.vx, val.vy), top)
            r_fit, r_val = _residual(lens, fit), _residual(lens, val)
            sw = np.sqrt(fit.weight)[:, None]
            for k in orders:
                m = n_coeffs(k)
                e = r_val - h_val[:, :m] @ _solve(h_fit[:, :m], r_fit, sw)
                sq[k] += float(np.sum(e[:, 0] ** 2 + e[:, 1] ** 2))
        curve = {k: float(np.sqrt(sq[k] / (2 * n))) for k in orders}
        return min(curve, key=curve.get), curve

    def fit(self, train: Samples) -> FittedLensCorrection:
        if self.order is None:
            order, curve = self._choose(train)
        else:
            order, curve = self.order, {}
        lens = self._lens(train)
        norm = Normalisation.from_data(train.vx, train.vy)
        return FittedLensCorrection(lens, norm, _correction(lens, train, norm, order), order, curve)


def lens_correction_methods() -> list[LensCorrectionMethod]:
    """The hybrid baselines compared by default: a fisheye and a pinhole (Brown) lens, each corrected."""
    return [LensCorrectionMethod(name) for name in HYBRID_FAMILIES]
