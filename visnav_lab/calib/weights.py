"""Point weights for the least squares of eq. 9: none, the recorded sample variances, or a light model.

``samples``: 1 / the variance of each point's mean voltage from its own ~10
samples ((vx_std^2 + vy_std^2) / (2 n), ``fit.point_variance``).  With 10
samples that variance scatters by about 47 % from point to point, and it is in
voltage units: the fit's errors are in metres.

``light`` (issue 12, item 7): the voltage variance as a smooth function of the
light level, log var = c0 + c1 log(sum) + c2 log(sum)^2 fitted to the sample
variances of the selected points (the PSD's imbalance noise grows as the light
falls), mapped to metres through the local scale of a preliminary fit:
var_m = var_V * |J|_F^2 / 2 with J the Jacobian of (x, y) with respect to
(Vx, Vy), by central differences of an order-``JACOBIAN_ORDER`` fit.

Which is the default is decided by held-out truth (docs/calibration.md, tests/test_fit.py).  Inside
cross-validation each fold fits the light model and its local scale to its own training points
(``fit.fold_selections``), so a held-out point's sample variance never shapes its fold's weights.

``noise_rms_m``: the measurement noise per axis in metres, the recorded sample
variances mapped through the same local scale: what a held-out error contains
however good the fit (``FitResult.order_verdict`` judges the excess over it).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from visnav_lab.calib.basis import Normalisation, design_matrix, n_coeffs
from visnav_lab.calib.evaluate import chebyshev_series
from visnav_lab.calib.lsq import factorise

WEIGHTINGS = ("none", "samples", "light")
JACOBIAN_ORDER = 10


def light_variance_model(light: NDArray, variance: NDArray) -> NDArray[np.float64]:
    """Coefficients (c0, c1, c2) of log var = c0 + c1 L + c2 L^2, L = log(sum), by least squares."""
    s, var = np.asarray(light, float), np.asarray(variance, float)
    ok = np.isfinite(s) & (s > 0) & np.isfinite(var) & (var > 0)
    if ok.sum() < 3:
        raise ValueError("fewer than 3 points with a light level and a variance")
    L = np.log(s[ok])
    a = np.column_stack([np.ones_like(L), L, L * L])
    return np.linalg.lstsq(a, np.log(var[ok]), rcond=None)[0]


def metres_per_volt2(vx: NDArray, vy: NDArray, gx: NDArray, gy: NDArray, order: int = JACOBIAN_ORDER,
                     at: tuple[NDArray, NDArray] | None = None) -> NDArray:
    """|J|_F^2 / 2 of the map (Vx, Vy) -> (x, y) of an order-``order`` fit to these points, per point (or at the
    voltages ``at`` = (Vx, Vy): the fit of these points evaluated there).  The order is capped where the points
    number fewer than 3 x its coefficients (a coarse sweep); ValueError below 9 points (order 1)."""
    order = max((k for k in range(order + 1) if 3 * n_coeffs(k) <= len(vx)), default=0)
    if order < 1:
        raise ValueError(f"{len(vx)} points: too few for the local scale of the map (needs 9)")
    norm = Normalisation.from_data(vx, vy)
    u, v = norm.apply(vx, vy)
    c = factorise(design_matrix(u, v, order), np.column_stack([gx, gy]), order=order).coefficients(order)
    if at is not None:
        u, v = norm.apply(np.asarray(at[0], float), np.asarray(at[1], float))
    hu, hv = 1e-4, 1e-4
    du = (chebyshev_series(c, order, u + hu, v) - chebyshev_series(c, order, u - hu, v)) / (2 * hu * norm.half_range[0])
    dv = (chebyshev_series(c, order, u, v + hv) - chebyshev_series(c, order, u, v - hv)) / (2 * hv * norm.half_range[1])
    return (np.sum(du**2, axis=-1) + np.sum(dv**2, axis=-1)) / 2


def light_variance_m2(light: NDArray, variance: NDArray, vx: NDArray, vy: NDArray, gx: NDArray,
                      gy: NDArray, at: tuple[NDArray, NDArray, NDArray] | None = None) -> NDArray[np.float64]:
    """Variance in metres^2 of each point's mean position under the light model (see module doc), fitted to
    these points; at them, or at the points ``at`` = (sum, Vx, Vy) (NaN where a sum is not positive).  A sum
    outside the fitted points' range is taken at its end: the quadratic in log(sum) is not extrapolated (a
    held-out point dimmer than every training point would get a huge variance, so a tiny weight, and its
    garbage residual would pass the outlier rule that judges residuals by the weights)."""
    c0, c1, c2 = light_variance_model(light, variance)
    where = (light, vx, vy) if at is None else at
    s = np.asarray(where[0], float)
    fitted = np.asarray(light, float)
    fitted = fitted[np.isfinite(fitted) & (fitted > 0)]
    L = np.log(np.clip(np.where(np.isfinite(s) & (s > 0), s, np.nan), fitted.min(), fitted.max()))
    var_v = np.exp(c0 + c1 * L + c2 * L * L)
    return var_v * metres_per_volt2(vx, vy, gx, gy, at=None if at is None else (where[1], where[2]))


def noise_rms_m(variance: NDArray | None, vx: NDArray, vy: NDArray, gx: NDArray, gy: NDArray) -> float:
    """RMS per axis, metres, of the measurement noise of these points' mean positions: sqrt(mean(var_V *
    |J|_F^2 / 2)) with the recorded sample variances (NaN when they are unknown or too few points)."""
    if variance is None or len(vx) < 3 * JACOBIAN_ORDER**2:
        return float("nan")
    var = np.asarray(variance, float)
    return float(np.sqrt(np.mean(var * metres_per_volt2(vx, vy, gx, gy))))
