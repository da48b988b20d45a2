"""Self-calibration: the rig parameters jointly with the calibration, by nonlinear least squares.

Minimise over the rig parameters theta (the calibration coefficients are
eliminated by variable projection, ``projection``)

    || (I - Q Q^T) W^{1/2} g(theta) ||^2 / s^2  +  || (theta - theta_0) / sigma_0 ||^2

with scipy ``least_squares``: the survey (theta_0, sigma_0) is a prior.  s,
the residual scale, is re-estimated after a first solve.  Each parameter is
flagged observable or not by ``observability``.  A first joint solve gives
the information F; the directions (eigenvectors of F) the data inform less than the survey does are then
held at the survey and the rest solved again (``_estimate``): a weakly seen direction, such as a lever arm
on a design with little parallax, would otherwise soak up the residual's structure and drag the observable
parameters with it.  The held directions are consider parameters: the covariance carries their full survey
spread.  The unobservable parameters are reported *exactly* at the survey with its sigma: a value the data
cannot separate from the calibration function would only echo the residual.

The residual is not trusted as white noise.  A truncation residual is a function of the voltage (the
focal-plane position) only, the same for every beacon and yaw imaging there, so most of it cancels in the
rig parameters (they are seen through the differences between beacons and yaws at one voltage) or is
absorbed by the calibration.  ``residual_field`` models it as white noise plus a stationary field in the
voltage plane, K_ij = nugget delta_ij + sqrt(w_i w_j) k(|v_i - v_j|), with k a positive-definite kernel sum
fitted to the residual's covariance binned by voltage separation (pairs across beacons and yaws included),
and the covariance of the solved directions is the sandwich G (J^T K J / s^2 + I) G (G: the gain of the
solve, J in units of s); the held directions add their survey spread.  ``variance_inflation`` (per
parameter, in rig_estimate.json) is that variance over the one white noise at the nugget alone would give
(>= 1).  Treating the whole residual as white noise of its own rms, (s / s_white)^2 = 4.6-5.8 times the
white-noise variance on the lateral-effect sensor, over-counted it: z spread 0.39 over 10 seeds
(tests/test_selfcal.py, the lab's default sensor).  Measured there now, z = (estimate - truth) / sigma of
the observable parameters over 10 seeds (data from the virtual lab's sensor, a rig drawn from its survey
prior, lever arm included): lateral-effect sensor mean -0.06, spread 0.88, max |z| 1.88 (inflation
1.3-3.3); analytic sensor mean -0.38, spread 1.13, max |z| 2.03 (inflation 1.0-1.1).  The default
order is the core's auto order on one beacon at one yaw, where every rig
error is a smooth field the calibration absorbs, so it stops at the noise
floor of the sensor, not at the rig's error.

Points: the calibration core's selection (in front, finite, lit, gross
outliers against the projected residual at the surveyed rig).  A seeded
quarter is held out: the rig is estimated on the rest, and the held-out RMS
of g(theta) - H c is reported for the surveyed and for the estimated rig;
the reported estimate then uses every point (``SelfCalOptions(holdout=0)``: no held-out check).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from visnav_lab.calib.basis import design_matrix, n_coeffs
from visnav_lab.calib.fit import CalibrationData, FitOptions, fit_calibration, point_variance
from visnav_lab.calib.selection import reject_outliers, select_points
from visnav_lab.errors import VisnavError
from visnav_lab.selfcal.observability import OBSERVABLE_RATIO, information_report, projected_jacobian
from visnav_lab.selfcal.params import Priors, RigSpace
from visnav_lab.selfcal.projection import Projector
from visnav_lab.selfcal.residual_field import ResidualField, fit_residual_field, sandwich_middle

HOLDOUT_FRACTION = 0.25
HOLD_INFORMATION = 1.0  # a direction the data inform less than the survey does is held at the survey
AUTO_MAX_ORDER = 20


@dataclass(frozen=True)
class SelfCalOptions:
    order: int | None = None  # calibration order; None: the core's auto rule on the surveyed rig
    priors: Priors = Priors()
    holdout: float = HOLDOUT_FRACTION
    seed: int = 0


@dataclass
class RigEstimate:
    """Estimated rig parameters with sigmas and observability, and the held-out check."""

    space: RigSpace
    value: NDArray[np.float64]
    covariance: NDArray[np.float64]
    observable: NDArray[np.bool_]
    sigma_ratio: NDArray[np.float64]
    residual_scale_m: float
    order: int
    n_points: int
    holdout: dict[str, float]
    weak_directions: list[dict] = field(default_factory=list)
    singular_values: list[float] = field(default_factory=list)
    variance_inflation: list[float] = field(default_factory=list)  # sandwich / white-at-the-nugget variance
    residual_field: dict = field(default_factory=dict)  # the fitted residual covariance (residual_field)

    @property
    def sigma(self) -> NDArray[np.float64]:
        return np.sqrt(np.diag(self.covariance))

    def get(self, name: str) -> tuple[float, float, bool]:
        k = self.space.index(name)
        return float(self.value[k]), float(self.sigma[k]), bool(self.observable[k])

    def to_json(self) -> dict[str, Any]:
        params = {}
        for k, name in enumerate(self.space.names):
            params[name] = {
                "value": float(self.value[k]),
                "sigma": float(self.sigma[k]),
                "observable": bool(self.observable[k]),
                "unit": self.space.units[k],
                "surveyed": float(self.space.nominal[k]),
                "prior_sigma": float(self.space.prior_sigma[k]),
            }
        beacons = {str(b): [float(x) for x in self.space.beacon_position(self.value, b)] for b in self.space.beacons}
        return {
            "parameters": params,
            "observable": [n for n, o in zip(self.space.names, self.observable) if o],
            "unobservable": [n for n, o in zip(self.space.names, self.observable) if not o],
            "beacons_m": beacons,
            "lever_m": [float(x) for x in self.space.lever(self.value)],
            "calibration_order": self.order,
            "n_points": self.n_points,
            "residual_scale_m": self.residual_scale_m,
            "holdout": self.holdout,
            "singular_values": self.singular_values,
            "weak_directions": self.weak_directions,
            "variance_inflation": {n: v for n, v in zip(self.space.names, self.variance_inflation)},
            "residual_field": self.residual_field,
            "rule": "observable: the data shrink the survey sigma to <= 0.1 of it after projecting out what the "
            "calibration function absorbs; unobservable parameters keep exactly their surveyed value and sigma, and the "
            "observable ones' covariance carries the survey spread of those (consider covariance) and the residual's "
            "structure: the residual is modelled as white noise (residual_field.white_rms_m) plus a field in the "
            "voltage plane shared by every beacon and yaw (field_rms_m, a positive-definite kernel sum fitted to its "
            "covariance binned by voltage separation), and the covariance is the sandwich G (J^T K J / s^2 + I) G; "
            "variance_inflation is its variance over that of white noise at the white part alone (>= 1)",
        }


def write_rig_estimate(path: str | Path, estimate: RigEstimate) -> Path:
    """Write ``rig_estimate.json`` (strict JSON, via a temporary file renamed into place)."""
    p = Path(path)
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.write_text(json.dumps(estimate.to_json(), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    tmp.replace(p)
    return p


@dataclass
class _Problem:
    """The selected points of a session in the form the solver wants."""

    roll: NDArray
    pitch: NDArray
    yaw: NDArray
    beacon: NDArray
    vx: NDArray
    vy: NDArray
    weight: NDArray

    def take(self, mask: NDArray) -> "_Problem":
        w = self.weight[mask]
        return _Problem(self.roll[mask], self.pitch[mask], self.yaw[mask], self.beacon[mask],
                        self.vx[mask], self.vy[mask], w / w.mean())

    def g_of(self, space: RigSpace) -> Callable[[NDArray], NDArray]:
        def g(theta: NDArray) -> NDArray:
            return space.scaled_points(theta, self.roll, self.pitch, self.yaw, self.beacon)
        return g


def _beacon_column(points: dict[str, NDArray], n_beacons: int) -> NDArray[np.int64]:
    b = points.get("beacon")
    if b is None:
        return np.zeros(len(points["vx"]), dtype=np.int64)
    b = np.asarray(b, float)
    if not np.all(np.isfinite(b)) or np.any(b != np.round(b)) or b.min() < 0 or b.max() >= n_beacons:
        raise VisnavError(f"column 'beacon' must hold beacon ids 0..{n_beacons - 1} (the rig's beacons)")
    return b.astype(np.int64)


def _select(points: dict[str, NDArray], space: RigSpace, beacon: NDArray, order: int) -> tuple[_Problem, int]:
    r, p, y = (np.asarray(points[k], float) for k in ("roll_deg", "pitch_deg", "yaw_deg"))
    vx, vy, light = (np.asarray(points[k], float) for k in ("vx", "vy", "sum"))
    _, _, front = space.ideal_points(space.nominal, r, p, y, beacon)
    sel = select_points(front, vx, vy, light)
    var = point_variance(points)
    w = np.ones(len(vx)) if var is None else 1.0 / var
    full = _Problem(r, p, y, beacon, vx, vy, w)

    def residual(mask: NDArray) -> NDArray:
        sub = full.take(mask)
        proj = Projector.build(sub.vx, sub.vy, order, sub.weight)
        res = proj.residual(sub.g_of(space)(space.nominal)) / proj.sqrt_w[:, None]
        return np.hypot(res[:, 0], res[:, 1])

    if sel.keep.sum() < 3 * n_coeffs(order):
        raise VisnavError(f"{int(sel.keep.sum())} valid points are too few to self-calibrate with an "
                          f"order-{order} calibration (need {3 * n_coeffs(order)})")
    sel = reject_outliers(sel, residual)
    return full.take(sel.keep), int(sel.keep.sum())


def _auto_order(points: dict[str, NDArray], space: RigSpace, beacon: NDArray) -> int:
    """The core's auto order, fitted with the surveyed rig on the points of one beacon at one yaw (the
    most numerous pair): there a rig error is a smooth field, so the order is the noise floor's."""
    yaw = np.round(np.asarray(points["yaw_deg"], float), 6)
    pairs, counts = np.unique(np.column_stack([beacon, yaw]), axis=0, return_counts=True)
    b_best, y_best = pairs[int(np.argmax(counts))]
    b0 = (beacon == b_best) & (yaw == y_best)
    sub = {k: np.asarray(v)[b0] for k, v in points.items() if np.ndim(v) == 1 and len(v) == len(beacon)}
    gx, gy, front = space.ideal_points(space.nominal, sub["roll_deg"], sub["pitch_deg"], sub["yaw_deg"], beacon[b0])
    data = CalibrationData(sub["vx"], sub["vy"], sub["sum"], gx, gy, front, point_variance(sub))
    n = int(front.sum())
    hi = max(1, max(k for k in range(AUTO_MAX_ORDER + 1) if n_coeffs(k) <= max(n // 2, 1)))
    # weights="none": the order the z-scores of tests/test_selfcal.py were measured at (14-17 on its 400-point
    # 5-deg sessions).  The core's default "light" picked order 1 on 6 of 10 of them until b858978 (light model
    # extrapolated below its dimmest point); since then 13-16, not re-measured here
    return fit_calibration(data, float(space.nominal[6]), FitOptions(orders=(1, hi), weights="none")).chosen_order


def _solve(problem: _Problem, space: RigSpace, order: int, basis: NDArray | None = None,
           start: NDArray | None = None, scale: float | None = None) -> tuple[NDArray, float, NDArray, Projector]:
    """Two-pass prior-regularised variable-projection solve; returns theta, s, data Jacobian, projector.

    The step from the survey, in prior sigmas, is z = basis @ a (default: every direction); the directions
    outside ``basis`` are held at the survey; ``start``: a first step z to begin from (projected on it);
    ``scale``: the residual scale of an earlier solve (one pass instead of two)."""
    proj = Projector.build(problem.vx, problem.vy, order, problem.weight)
    g_of = problem.g_of(space)
    theta0, sigma0 = space.nominal, space.prior_sigma
    dof = max(2 * len(problem.vx) - 2 * n_coeffs(order), 1)
    basis = np.eye(len(theta0)) if basis is None else np.asarray(basis, float)

    def data_res(theta: NDArray) -> NDArray:
        return proj.residual(g_of(theta)).ravel()

    def theta_of(a: NDArray) -> NDArray:
        return theta0 + (basis @ a) * sigma0

    passes = 2 if scale is None else 1
    if scale is None:
        scale = float(np.sqrt(np.sum(data_res(theta0) ** 2) / dof))
    a = np.zeros(basis.shape[1]) if start is None else basis.T @ np.asarray(start, float)
    for _ in range(passes):
        s = scale

        def stacked(aa: NDArray, s: float = s) -> NDArray:
            return np.concatenate([data_res(theta_of(aa)) / s, aa])  # |z| = |a|: basis is orthonormal

        if a.size:
            a = least_squares(stacked, a, method="trf", x_scale=1.0, xtol=1e-12, ftol=1e-12, gtol=1e-12).x
        scale = float(np.sqrt(np.sum(data_res(theta_of(a)) ** 2) / dof))
    theta = theta_of(a)
    j = projected_jacobian(g_of, theta, sigma0, proj, scale)
    return theta, scale, j, proj


def _estimate(problem: _Problem, space: RigSpace, order: int) -> tuple[NDArray, float, NDArray, Projector,
                                                                      dict, NDArray, NDArray]:
    """A joint solve, then the solve again in the well-determined directions only.

    The weak directions (eigenvectors of F = J^T J with less information than the survey's, HOLD_INFORMATION,
    e.g. a lever arm a design barely sees) are held at the survey: solved with the rest, they soak up the
    residual's structure and drag the observable parameters with them (with the lever arm in the model, the
    observable z-scores of tests/test_selfcal.py's two-beacon design came out mean -0.57, spread 1.33 over 10
    seeds; held: 0.12, 1.03).  They are *consider* directions: in prior-sigma units the covariance is
    V_s (L_s + I)^-1 V_s^T + V_w V_w^T, the survey's full spread along each weak direction.  Returns theta,
    s, J, projector, the information report of the joint solve, the gain G = V_s (L_s + I)^-1 V_s^T (the
    white-noise covariance of the solved directions) and the consider part V_w V_w^T."""
    theta, scale, j, proj = _solve(problem, space, order)
    info = information_report(j, space)
    limit = HOLD_INFORMATION
    lam, vec = np.linalg.eigh(j.T @ j)
    strong = lam >= limit
    if not strong.all():
        z = (theta - space.nominal) / space.prior_sigma
        theta, scale, j, proj = _solve(problem, space, order, basis=vec[:, strong], start=z, scale=scale)
        lam, vec = np.linalg.eigh(j.T @ j)
        strong = lam >= limit
    gain = (vec[:, strong] / (lam[strong] + 1.0)) @ vec[:, strong].T
    consider = vec[:, ~strong] @ vec[:, ~strong].T
    return theta, scale, j, proj, info, gain, consider


def _field_summary(field: ResidualField, scale: float) -> dict[str, Any]:
    """The fitted residual field for rig_estimate.json (weighted units, metres at the mean weight)."""
    return {
        "white_rms_m": [float(x) for x in np.sqrt(field.nugget)],
        "field_rms_m": [float(x) for x in np.sqrt(field.field_variance)],
        "residual_rms_m": [float(x) for x in np.sqrt(field.total)],
        "length_scales": [float(x) for x in field.scales],
        "kernel_weights": [[float(x) for x in row] for row in field.coef / max(scale**2, 1e-300)],
        "reach": field.reach,
        "units": "length scales and reach in normalised voltage units (the detector spans [-1, 1]); "
        "kernel_weights: a_m, b_m per length scale, per component (x, y), in units of residual_scale_m^2",
    }


def _holdout_rms(train: _Problem, test: _Problem, space: RigSpace, theta: NDArray, order: int) -> float:
    """RMS over x and y of g(theta) - H c at the held-out points, c fitted on the training points."""
    proj = Projector.build(train.vx, train.vy, order, train.weight)
    h_tr = design_matrix(*proj.norm.apply(train.vx, train.vy), order) * proj.sqrt_w[:, None]
    g_tr = train.g_of(space)(theta) * proj.sqrt_w[:, None]
    c, *_ = np.linalg.lstsq(h_tr, g_tr, rcond=None)
    r = test.g_of(space)(theta) - design_matrix(*proj.norm.apply(test.vx, test.vy), order) @ c
    return float(np.sqrt(np.mean(r**2)))


def estimate_rig(session_points: dict[str, NDArray], rig, options: SelfCalOptions = SelfCalOptions(),
                 progress: Callable[[str], None] | None = None) -> RigEstimate:
    """Estimate the rig parameters of a session (optional column ``beacon``: the beacon id of each row)."""
    say = progress or (lambda _m: None)
    geometry = getattr(rig, "geometry", rig)
    beacon = _beacon_column(session_points, len(geometry.beacons_m))
    space = RigSpace.for_rig(geometry, tuple(int(b) for b in np.unique(beacon)), options.priors)
    order = options.order if options.order is not None else _auto_order(session_points, space, beacon)
    problem, n = _select(session_points, space, beacon, order)
    say(f"self-calibration: {n} points, {len(space.beacons)} beacon(s), "
        f"{len(np.unique(problem.yaw))} yaw angle(s), calibration order {order}")

    holdout: dict[str, float] = {"n_train": n, "n_holdout": 0}
    if options.holdout > 0:
        rng = np.random.default_rng(options.seed)
        held = np.zeros(n, bool)
        held[rng.permutation(n)[: int(round(options.holdout * n))]] = True
        train, test = problem.take(~held), problem.take(held)
        theta_train, *_ = _estimate(train, space, order)
        holdout = {
            "rms_surveyed_rig_m": _holdout_rms(train, test, space, space.nominal, order),
            "rms_estimated_rig_m": _holdout_rms(train, test, space, theta_train, order),
            "n_train": int((~held).sum()),
            "n_holdout": int(held.sum()),
        }
        say(f"self-calibration: scored the surveyed and the estimated rig on {holdout['n_holdout']} held-out "
            "points (self-cal held-out RMS: rig_estimate.json)")

    theta, scale, j, proj, info, gain, consider = _estimate(problem, space, order)
    if not math.isfinite(scale):
        raise VisnavError("self-calibration failed: non-finite residual (check the session's angles and rig)")
    # the residual as white noise plus a field in the voltage plane shared by every beacon and yaw
    # (residual_field); the solved directions' covariance is the sandwich G (J^T K J / s^2 + I) G
    u, v = proj.norm.apply(problem.vx, problem.vy)
    field = fit_residual_field(proj.residual(problem.g_of(space)(theta)), u, v, proj.sqrt_w, order)
    middle = sandwich_middle(field, j, u, v, proj.sqrt_w) / scale**2
    post = gain @ (middle + np.eye(len(middle))) @ gain + consider
    white = min(field.nugget) / scale**2 * gain + consider  # white noise at the nugget alone
    ratio = np.sqrt(np.clip(np.diag(post), 0.0, None))  # posterior / survey sigma, the weak directions held
    seen = np.asarray(info["observable"], bool) & (ratio <= OBSERVABLE_RATIO)
    dw = np.diag(white)
    inflation = np.where(seen & (dw > 0), np.diag(post) / np.where(dw > 0, dw, 1.0), 1.0)
    post = np.where(np.outer(seen, seen), post, 0.0)
    post[~seen, ~seen] = 1.0  # what the data cannot see is reported exactly at the survey, with its sigma
    cov = post * np.outer(space.prior_sigma, space.prior_sigma)
    theta = np.where(seen, theta, space.nominal)
    return RigEstimate(space, theta, cov, seen, ratio, scale, order, n, holdout,
                       info["weak_directions"], [float(x) for x in info["singular_values"]],
                       [float(max(x, 1.0)) for x in inflation], _field_summary(field, scale))
