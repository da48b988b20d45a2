"""The paper's nonlinear observer (eqs. 39-51): relative attitude, rate, position and velocity from lines of sight.

Measurement step (eqs. 39-44). At every epoch the lines of sight u_j (master axes, from the image points by
eq. 2 and C_f^m) are compared with the ones the observer predicts, u^_j = unit(p^ + C^ X_j). Eq. 42 writes the
residual of a small rotation of the secondary frame as dz = [u^ x] delta; stacked over all beacons (eq. 43) and
solved by the pseudo-inverse (eq. 44) it gives the rotation error. With beacons 1 m apart seen from ~100 m the
residual is dominated by the position error (10 m of position error turns the lines of sight by 6 deg, 15 deg of
attitude error by 0.15 deg), so the stacked matrix carries, beside eq. 43's [u^_j x] block (the rotation with the
pinhole's position in the secondary frame r^s held fixed, exactly eq. 1), the block of r^s:

    u_j - u^_j = [u^_j x] delta - (I - u^_j u^_j^T) C^ d r^s / |p^ + C^ X_j|,

and [delta, d r^s] = V^+ (u - u^) is iterated (Gauss-Newton, ``los_iterations``) to the lines of sight's
least-squares solution q_m, p_m: the "deterministic solution" the paper feeds its filter with four or more
beacons. Each beacon's rows are mapped to the focal plane by the pseudo-inverse of du/d(x, y)
(:func:`focal_weights`), which makes it the maximum-likelihood solution; all epochs are solved at once from
GLSDC's no-prior start (:func:`frame_measurements`). The error quaternion keeps all four elements,
dq = q_m (x) q^^-1 (Delta C = C_m C^^T, eq. 39), and the feedback is drho sign(dq4), so the observer always
takes the shorter rotation. A failed reprojection chi-square (or no convergence) makes an epoch suspect; the
observer's prediction names the outlier beacon (:func:`resolve_outlier`), which is dropped.

Observer (eqs. 45-51), with w = omega_sm^m and dq/dt = 1/2 Xi(q) w (:mod:`visnav_lab.nav.rotations`):

    dq^/dt = 1/2 Xi(q^) (w^ + b^ + K_v e),      e = drho sign(dq4)                     (45, 46)
    dw^/dt = -Lambda w^ + dT^ + K_p e                                                    (47)
    ddT^/dt = -H dT^ + K_T e                                                             (48)
    db^/dt = -M b^ + K_b e                                                               (49)
    dr^/dt = v^ - K_r dz,   dv^/dt = f(r^, v^) - K_rv dz,   dz = r^ - p_m                (50, 51)

with f() eq. 14 in Battin's form (:func:`visnav_lab.nav.orbit.relative_accel`). Lambda is the simulation's rate
model eq. 55 with the observer's inertia eq. 53: Lambda = -lambda I_obs^-1; H and M are inverse time constants.
lambda (``rate_model_lambda``) is, as the paper tells its observer, the simulation's: the target's ``[attitude]``
table (written by ``simulate``) gives it when its ``model = "eq55"`` and the settings do not set
``rate_model_lambda`` (an explicit ``[observer] rate_model_lambda`` wins); otherwise (no ``[attitude]``, or
another model) the default 0.02. The events say which lambda ran and from where.

Gain design rule (documented in docs/navigation.md ("Filters")). Linearised per axis with eps = 2 drho and
s~ = w^ + b^ - w the attitude loop is eps' = -(K_v/2) eps - s~, s~' = dT^ + (K_p + K_b)/2 eps, dT^' = K_T/2 eps,
whose characteristic polynomial s^3 + a s^2 + c s + d is placed at (s + w_a)(s^2 + 2 zeta_a w_a s + w_a^2):

    K_v = 2 w_a (1 + 2 zeta_a),  K_p + K_b = 2 w_a^2 (1 + 2 zeta_a),  K_T = 2 w_a^3,  K_b = beta (K_p + K_b).

The position loop dz'' + K_r dz' + K_rv dz = 0 (orbit terms ~ n^2 << w_p^2 aside) is placed at
s^2 + 2 zeta_p w_p s + w_p^2: K_r = 2 zeta_p w_p, K_rv = w_p^2 (per axis; w_p may be a 3-vector).
:func:`error_dynamics` returns the full linearised error system (with Lambda, H, M and the orbit terms) so its
eigenvalues can be checked.

Integration: the 13 attitude states [q(4), w(3), dT(3), b(3)] by classical RK4 with ``substeps`` steps per
sample interval, q renormalised after every step; the epoch's measurement (q_m, p_m) is held over the interval
(zero-order hold) and dq is recomputed from it at every RK4 stage. The 6 translational states by exponential
(Rosenbrock) Euler, y+ = y + h phi_1(h A) F(y, t + h/2) with A the Jacobian of eqs. 50-51 (exact for the linear
part; eq. 14's nonlinear remainder, ~3 mu/R^4 per metre, is negligible). Over a gap longer than
``hold_intervals`` sample intervals the held measurement acts for that long, then the observer runs open loop
in steps of at most one interval until the next measurement.

Master frame (:mod:`visnav_lab.nav.frames`). Eq. 14 holds in the master's LVLH frame L, the lines of sight
and everything reported are in the master frame m. When the measurements carry the master's attitude
(``Measurements.q_master`` = C_L^m, ``w_master``), the position observer's state r^, v^ is kept in L: the
epoch's measured position is turned to L, p_L = C_k^T p_m (and held there), the initial state is turned to L
with the master's attitude at ``init.t_s`` (the nearest epoch's, propagated over the offset with its rate), and
the output is p^m = C_k r^, v^m = C_k v^ - w_k x p^m (v = dp/dt seen in m). The attitude observer (eqs. 39-49)
is between m and s directly and is unchanged. A per-axis position bandwidth stays per master axis: the gains
act in L as C_k^T diag(K) C_k, C_k of the held measurement's epoch (a full-matrix step, not cached). Without
``q_master`` (m = L) nothing is rotated. No I/O.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2 as chi2_dist

from visnav_lab.nav import frames
from visnav_lab.nav.attitude import target_rate_model
from visnav_lab.nav.measurement import image_points
from visnav_lab.nav.orbit import accel_jacobian, translational_matrix  # noqa: F401  (eq. 14 linearised)
from visnav_lab.nav.rotations import quat_mul, quat_normalize, quat_to_dcm, rotvec_to_quat
from visnav_lab.nav.types import Estimates, Measurements, Sensor, State, Target

Array = NDArray[np.float64]

HANDLES_MASTER_ATTITUDE = True
"""This estimator uses ``Measurements.q_master``/``w_master`` (navigate refuses an estimator without the flag)."""

DEFAULTS: dict[str, Any] = {
    "attitude_bandwidth_radps": 0.015,  # w_a of the attitude loop
    "attitude_damping": 0.7,  # zeta_a
    "bias_fraction": 0.1,  # beta: share of the rate-integral gain given to the bias state b (eq. 49)
    "rate_model_lambda": 0.02,  # lambda of eq. 55 ...
    "inertia_kgm2": [110.0, 115.0, 140.0],  # ... with the observer's inertia, eq. 53
    "torque_time_constant_s": 2000.0,  # H = 1/tau (eq. 48)
    "bias_time_constant_s": 20000.0,  # M = 1/tau (eq. 49)
    "position_bandwidth_radps": 0.01,  # w_p of the position loop (scalar or per master axis)
    "position_damping": 0.7,  # zeta_p
    "substeps": 1,  # RK4 steps per sample interval
    "hold_intervals": 1.5,  # a measurement is held at most this many nominal sample intervals
    "los_iterations": 8,  # Gauss-Newton iterations of eqs. 42-44 per epoch (at most)
    "los_tolerance": 1e-6,  # stop when the step (rad, and m / mean range) is below this
    "outlier_alpha": 1e-4,  # false-alarm probability of the reprojection chi-square test
    "min_beacons": 4,  # fewer visible beacons: no measurement, the observer runs open loop
    "lost_track_s": 10.0,  # most epochs' points rejected over this long: say so (check sigma_m), not "outlier"
}



def merge_settings(defaults: Mapping[str, Any], settings: Mapping[str, Any] | None, name: str,
                   ranges: Mapping[str, Range] | None = None) -> dict[str, Any]:
    """defaults updated by ``settings``; an unknown key, or a value outside ``ranges``, is a ValueError naming the
    key, the table and the valid range."""
    out = dict(defaults)
    for key, value in (settings or {}).items():
        if key not in defaults:
            raise ValueError(f"unknown {name} setting {key!r} (known: {', '.join(sorted(defaults))})")
        out[key] = value
    for key, rng in (ranges or {}).items():
        rng.check(name, key, out[key])
    return out


@dataclass(frozen=True)
class Range:
    """The valid values of one setting: numbers (all elements of a list when ``vector``) in the interval from
    ``lo`` to ``hi`` (closed ends where ``lo_closed``/``hi_closed``), integers when ``integer``."""

    lo: float = -math.inf
    hi: float = math.inf
    lo_closed: bool = True
    hi_closed: bool = True
    integer: bool = False
    vector: bool = False
    why: str = ""

    def text(self) -> str:
        kind = "an integer" if self.integer else ("numbers" if self.vector else "a number")
        if self.lo == -math.inf and self.hi == math.inf:
            span = "finite"
        elif self.hi == math.inf:
            span = f"{'>=' if self.lo_closed else '>'} {self.lo:g}"
        elif self.lo == -math.inf:
            span = f"{'<=' if self.hi_closed else '<'} {self.hi:g}"
        else:
            span = f"in {'[' if self.lo_closed else '('}{self.lo:g}, {self.hi:g}{']' if self.hi_closed else ')'}"
        return f"{kind} {span}" + (f" ({self.why})" if self.why else "")

    def check(self, table: str, key: str, value: Any) -> None:
        bad = isinstance(value, (bool, str)) or (isinstance(value, (list, tuple)) and not self.vector)
        try:
            a = np.asarray(value, float).reshape(-1)
        except (TypeError, ValueError):
            bad = True
            a = np.zeros(0)
        if self.vector and a.size not in (1, 3):
            bad = True
        if not bad:
            lo_ok = a >= self.lo if self.lo_closed else a > self.lo
            hi_ok = a <= self.hi if self.hi_closed else a < self.hi
            bad = not (np.all(np.isfinite(a)) and np.all(lo_ok) and np.all(hi_ok)
                       and (not self.integer or np.all(a == np.round(a))))
        if bad:
            raise ValueError(f"{table} setting {key!r} must be {self.text()}, got {value!r}")


POSITIVE = Range(0.0, lo_closed=False)
RANGES: dict[str, Range] = {
    "attitude_bandwidth_radps": Range(0.0, 1.0, lo_closed=False, vector=True, why="rad/s"),
    "attitude_damping": POSITIVE,
    "bias_fraction": Range(0.0, 1.0, hi_closed=False),
    "rate_model_lambda": Range(0.0),
    "inertia_kgm2": Range(0.0, lo_closed=False, vector=True),
    "torque_time_constant_s": POSITIVE,
    "bias_time_constant_s": POSITIVE,
    "position_bandwidth_radps": Range(0.0, 1.0, lo_closed=False, vector=True, why="rad/s"),
    "position_damping": POSITIVE,
    "substeps": Range(1.0, 100.0, integer=True),
    "hold_intervals": Range(1.0, 1000.0, why="sample intervals: a measurement must act at least until the next "
                                             "sample; below 1 it would act for part of the interval only"),
    "los_iterations": Range(1.0, 100.0, integer=True),
    "los_tolerance": Range(0.0, 1e-2, lo_closed=False),
    "outlier_alpha": Range(0.0, 0.1, lo_closed=False, why="false-alarm probability of the chi-square test"),
    "min_beacons": Range(4.0, integer=True, why="the 6-dof solution and its chi-square test need 4"),
    "lost_track_s": POSITIVE,
}


@dataclass(frozen=True)
class Gains:
    """The observer's gains and time constants (diagonal matrices as 3-vectors)."""

    K_v: Array
    K_p: Array
    K_T: Array
    K_b: Array
    Lambda: Array
    H: Array
    M: Array
    K_r: Array
    K_rv: Array


def _vec3(value: Any, key: str) -> Array:
    a = np.broadcast_to(np.asarray(value, float), (3,)).copy()
    if not np.all(np.isfinite(a)):
        raise ValueError(f"observer setting {key!r} must be finite, got {value!r}")
    return a


def design_gains(settings: Mapping[str, Any] | None = None) -> Gains:
    """Gains from the bandwidth/damping design rule of the module docstring (settings as in DEFAULTS)."""
    s = merge_settings(DEFAULTS, settings, "observer", RANGES)
    wa, za = _vec3(s["attitude_bandwidth_radps"], "attitude_bandwidth_radps"), float(s["attitude_damping"])
    wp, zp = _vec3(s["position_bandwidth_radps"], "position_bandwidth_radps"), float(s["position_damping"])
    beta = float(s["bias_fraction"])
    inertia = _vec3(s["inertia_kgm2"], "inertia_kgm2")
    for key, ok in (("attitude_bandwidth_radps", np.all(wa > 0)), ("position_bandwidth_radps", np.all(wp > 0)),
                    ("attitude_damping", za > 0), ("position_damping", zp > 0), ("bias_fraction", 0 <= beta < 1),
                    ("inertia_kgm2", np.all(inertia > 0)),
                    ("torque_time_constant_s", float(s["torque_time_constant_s"]) > 0),
                    ("bias_time_constant_s", float(s["bias_time_constant_s"]) > 0)):
        if not ok:
            raise ValueError(f"observer setting {key!r} out of range: {s[key]!r}")
    k_int = 2.0 * wa**2 * (1.0 + 2.0 * za)
    return Gains(
        K_v=2.0 * wa * (1.0 + 2.0 * za), K_p=(1.0 - beta) * k_int, K_T=2.0 * wa**3, K_b=beta * k_int,
        Lambda=-float(s["rate_model_lambda"]) / inertia,
        H=np.full(3, 1.0 / float(s["torque_time_constant_s"])), M=np.full(3, 1.0 / float(s["bias_time_constant_s"])),
        K_r=2.0 * zp * wp, K_rv=wp**2,
    )


def error_dynamics(g: Gains, mean_motion_radps: float = 0.0) -> tuple[Array, Array]:
    """Linearised error dynamics (A_att 12x12 for [eps, w~, dT, b], A_pos 6x6 for [dr, dv]).

    Attitude per axis (eps = 2 drho, errors estimate minus truth, truth rate constant): eps' = -(w~ + b) - K_v/2 eps,
    w~' = -Lambda w~ + dT + K_p/2 eps, dT' = -H dT + K_T/2 eps, b' = -M b + K_b/2 eps. Position: the estimate's
    error with eq. 14 linearised about a circular orbit of mean motion n (Clohessy-Wiltshire terms).
    """
    A = np.zeros((12, 12))
    for i in range(3):
        e, w, T, b = i, 3 + i, 6 + i, 9 + i
        A[e, e], A[e, w], A[e, b] = -g.K_v[i] / 2, -1.0, -1.0
        A[w, w], A[w, T], A[w, e] = -g.Lambda[i], 1.0, g.K_p[i] / 2
        A[T, T], A[T, e] = -g.H[i], g.K_T[i] / 2
        A[b, b], A[b, e] = -g.M[i], g.K_b[i] / 2
    n = mean_motion_radps
    G = np.diag([3 * n**2, 0.0, -n**2])
    W = np.array([[0.0, 2 * n, 0.0], [-2 * n, 0.0, 0.0], [0.0, 0.0, 0.0]])
    P = np.zeros((6, 6))
    P[:3, :3] = -np.diag(g.K_r)
    P[:3, 3:] = np.eye(3)
    P[3:, :3] = G - np.diag(g.K_rv)
    P[3:, 3:] = W
    return A, P


def lines_of_sight(xy_m: Array, sensor: Sensor) -> Array:
    """Unit lines of sight (...,3) in master axes from image points (...,2): u^f ~ (-x, -y, f) (eq. 2)."""
    xy = np.asarray(xy_m, float)
    uf = np.concatenate([-xy, np.full(xy.shape[:-1] + (1,), sensor.focal_length_m)], axis=-1)
    uf /= np.linalg.norm(uf, axis=-1, keepdims=True)
    return uf @ np.asarray(sensor.C_focal_to_master, float).T


def _skew_rows(u: Array) -> Array:
    """[u x] for every vector of u (...,3) -> (...,3,3)."""
    z = np.zeros(u.shape[:-1])
    return np.stack([np.stack([z, -u[..., 2], u[..., 1]], -1), np.stack([u[..., 2], z, -u[..., 0]], -1),
                     np.stack([-u[..., 1], u[..., 0], z], -1)], -2)


def focal_weights(xy_m: Array, sensor: Sensor) -> Array:
    """L (...,2,3): the pseudo-inverse of d u^m/d(x, y), mapping a line-of-sight residual back to the focal plane.

    Weighting eq. 44's rows by L makes the pseudo-inverse solution the maximum-likelihood one for isotropic
    focal-plane noise (GLSDC's, to first order); unweighted, field angles up to ~40 deg weight the beacons by
    up to cos^2 = 0.55 and move the solution by a third of a frame's sigma."""
    xy = np.asarray(xy_m, float)
    f = sensor.focal_length_m
    ut = np.concatenate([-xy, np.full(xy.shape[:-1] + (1,), f)], axis=-1)
    n = np.linalg.norm(ut, axis=-1)
    uf = ut / n[..., None]
    proj = (np.eye(3) - uf[..., :, None] * uf[..., None, :]) / n[..., None, None]
    J = -np.asarray(sensor.C_focal_to_master, float) @ proj[..., :, :2]  # (...,3,2)
    JtJ = np.einsum("...ji,...jk->...ik", J, J)
    return np.linalg.solve(JtJ, np.swapaxes(J, -1, -2))


def los_solutions(q: Array, p: Array, u: Array, mask: NDArray[np.bool_], X: Array, iterations: int = 8,
                  tol: float = 1e-6, L: Array | None = None) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Eqs. 42-44 iterated for K epochs at once: the q_m (K,4), p_m (K,3) whose lines of sight fit ``u`` (K,N,3).

    From the start (q, p) each step solves the stacked system (eq. 43 plus the position block)
    [[u^_j x], -(I - u^_j u^_j^T) C^ / range_j] [delta, d r^s] = u_j - u^_j over the visible beacons (``mask``)
    by the pseudo-inverse (eq. 44; position columns scaled by the mean range), rotates q <- rotvec_to_quat(delta)
    (x) q (the small rotation exp(-[delta x]) C of eq. 42) and moves the pinhole in the secondary frame by
    d r^s. With ``L`` (K,N,2,3, :func:`focal_weights`) each beacon's three rows are mapped to its two
    focal-plane rows first. Returns (q_m, p_m, converged): the step below ``tol`` within ``iterations``.
    """
    q = np.array(q, float)
    C = quat_to_dcm(q)
    rs = -np.einsum("kji,kj->ki", C, p)
    w = mask.astype(float)[..., None]
    u = np.where(mask[..., None], u, 0.0)
    eye = np.eye(3)
    done = np.zeros(len(q), bool)
    for _ in range(iterations):
        r = np.einsum("kij,knj->kni", C, X[None] - rs[:, None, :])  # p + C X_j, master axes
        rng = np.linalg.norm(r, axis=-1)
        uh = r / rng[..., None]
        scale = (rng * w[..., 0]).sum(-1) / np.maximum(w[..., 0].sum(-1), 1.0)
        proj = eye - uh[..., :, None] * uh[..., None, :]
        Ap = -np.einsum("knij,kjl->knil", proj, C) * (scale[:, None] / rng)[..., None, None]
        A = np.concatenate([_skew_rows(uh), Ap], -1) * w[..., None]
        res = (u - uh) * w
        if L is not None:
            A = np.einsum("knij,knjl->knil", L, A)
            res = np.einsum("knij,knj->kni", L, res)
        A = A.reshape(len(q), -1, 6)
        res = res.reshape(len(q), -1)
        M = np.einsum("kri,krj->kij", A, A)
        M = np.where(done[:, None, None], np.eye(6), M)
        step = np.linalg.solve(M, np.einsum("kri,kr->ki", A, res)[..., None])[..., 0]
        step[done] = 0.0
        size = np.linalg.norm(step, axis=-1)
        big = np.maximum(np.linalg.norm(step[:, :3], axis=-1) / 0.5, 1.0)  # trust region: <= ~30 deg per step
        step = step / big[:, None]
        q = quat_normalize(quat_mul(rotvec_to_quat(step[:, :3]), q))
        C = quat_to_dcm(q)
        rs = rs + step[:, 3:] * scale[:, None]
        done |= size < tol
        if done.all():
            break
    return q, -np.einsum("kij,kj->ki", C, rs), done


@dataclass(frozen=True)
class FrameMeasurements:
    """The observer's per-epoch measurement (eqs. 42-44): q_m (K,4), p_m (K,3) NaN where none, used (K,N),
    status (K,) ("ok", "suspect: ..." (the reprojection test failed; resolved against the prediction by
    :func:`resolve_outlier`), or "no update: why")."""

    q: Array
    p: Array
    used: NDArray[np.bool_]
    status: NDArray[np.str_]


SUSPECT = "suspect"


def frame_measurements(target: Target, xy_m: Array, settings: Mapping[str, Any] | None = None) -> FrameMeasurements:
    """Every epoch's lines-of-sight solution, batched: GLSDC (:func:`visnav_lab.nav.pose.solve_frames`, no
    prior needed, its own residual test off) starts eqs. 42-44 (:func:`los_solutions`); the reprojection
    chi-square (dof 2n - 6) at the false-alarm probability ``outlier_alpha`` marks an epoch "suspect" (as do
    epochs that do not converge, which a gross outlier causes); fewer than ``min_beacons``: no measurement."""
    from visnav_lab.nav.pose import solve_frames

    s = merge_settings(DEFAULTS, settings, "observer", RANGES)
    sensor, X = target.sensor, np.asarray(target.beacons_m, float)
    xy = np.array(xy_m, float)
    K = xy.shape[0]
    used = np.all(np.isfinite(xy), axis=-1)
    q_out = np.full((K, 4), np.nan)
    p_out = np.full((K, 3), np.nan)
    status = np.full(K, "ok", dtype=object)
    min_b = int(s["min_beacons"])
    n = used.sum(-1)
    status[n < min_b] = f"no update: fewer than {min_b} beacons"
    todo = np.flatnonzero(n >= min_b)
    if todo.size:
        g = solve_frames(np.where(used[todo][..., None], xy[todo], np.nan), X, sensor, {"chi2_alarm_p": 1e-300})
        for i in np.flatnonzero(~g.ok):
            gross = g.status[i] == "not converged" or str(g.status[i]).startswith("residual too large")
            status[todo[i]] = f"{SUSPECT}: glsdc {g.status[i]}" if gross else f"no update: {g.status[i]}"
        idx = todo[g.ok]
        if idx.size:
            z = np.where(used[idx][..., None], xy[idx], 0.0)
            u = lines_of_sight(z, sensor)
            qm, pm, conv = los_solutions(g.q[g.ok], g.p_m[g.ok], u, used[idx], X, int(s["los_iterations"]),
                                         float(s["los_tolerance"]), focal_weights(z, sensor))
            r = np.where(used[idx][..., None], xy[idx] - image_points(qm, pm, X, sensor), 0.0) / sensor.sigma_m
            chi2 = np.einsum("kni,kni->k", r, r)
            dof = 2 * used[idx].sum(-1) - 6
            limit = np.where(dof > 0, chi2_dist.isf(float(s["outlier_alpha"]), np.maximum(dof, 1)), np.inf)
            good = conv & (chi2 <= limit)
            q_out[idx[good]], p_out[idx[good]] = qm[good], pm[good]
            for i in np.flatnonzero(~good):
                status[idx[i]] = (f"{SUSPECT}: reprojection chi2 = {chi2[i]:.3g} for {int(dof[i])} dof" if conv[i]
                                  else f"{SUSPECT}: lines of sight not converged")
    return FrameMeasurements(q_out, p_out, used, np.asarray(status, dtype=str))


def resolve_outlier(target: Target, xy: Array, used: NDArray[np.bool_], q_pred: Array, p_pred: Array,
                    settings: Mapping[str, Any]) -> tuple[FrameMeasurements, int]:
    """A suspect epoch against the observer's prediction: the beacon whose image residual departs most from the
    beacons' common (median) residual is the outlier (the prediction's own error is common to all beacons to
    first order: 1 m lever arms at ~100 m); dropped, the epoch is solved again. Returns (one-epoch result, column)."""
    sensor = target.sensor
    X = np.asarray(target.beacons_m, float)
    cols = np.flatnonzero(used)
    r = xy[cols] - image_points(q_pred, p_pred, X[cols], sensor)
    dev = np.linalg.norm(r - np.median(r, axis=0), axis=-1)
    worst = int(cols[int(np.argmax(dev))])
    xy2 = np.array(xy, float)
    xy2[worst] = np.nan
    return frame_measurements(target, xy2[None], settings), worst


def _orbit_model(target: Target) -> tuple[Callable[[Array], tuple], Callable[..., Array]] | tuple[None, None]:
    """(times -> (R_m, omega, omega_dot) arrays, f(r, v, R_m, omega, omega_dot)) for eq. 14, or (None, None)."""
    if target.orbit is None:
        return None, None
    from visnav_lab.nav import orbit

    el = target.orbit

    def terms(times: Array) -> tuple:
        return orbit.lvlh_rates(el, t=np.atleast_1d(np.asarray(times, float)))

    def accel(r: Array, v: Array, R_m: float, om: float, omd: float) -> Array:
        return orbit.relative_accel(r, v, R_m, om, omd, el.mu)

    return terms, accel


def phi1(Z: Array) -> Array:
    """phi_1(Z) = sum Z^k/(k+1)! to fourth order (|Z| ~ 1e-2 here), so exp(Z) = I + Z phi_1(Z)."""
    Z2 = Z @ Z
    return np.eye(len(Z)) + Z / 2.0 + Z2 / 6.0 + (Z2 @ Z) / 24.0 + (Z2 @ Z2) / 120.0


def _att_rhs(x: list[float], qm: tuple[float, ...] | None, g: tuple) -> list[float]:
    """Eqs. 45-49 for the 13 attitude states [q(4), w(3), dT(3), b(3)] as Python floats (speed)."""
    q1, q2, q3, q4 = x[0], x[1], x[2], x[3]
    Kv, Kp, KT, Kb, Lam, H, M = g
    if qm is not None:
        nq = 1.0 / math.sqrt(q1 * q1 + q2 * q2 + q3 * q3 + q4 * q4)
        r1, r2, r3, r4 = q1 * nq, q2 * nq, q3 * nq, q4 * nq
        a1, a2, a3, a4 = qm
        # dq = qm (x) conj(q^): vec = -a4 rho + r4 a + a x rho, sca = a4 r4 + a . rho
        e1 = -a4 * r1 + r4 * a1 + (a2 * r3 - a3 * r2)
        e2 = -a4 * r2 + r4 * a2 + (a3 * r1 - a1 * r3)
        e3 = -a4 * r3 + r4 * a3 + (a1 * r2 - a2 * r1)
        if a4 * r4 + a1 * r1 + a2 * r2 + a3 * r3 < 0.0:  # sign(dq4): the shorter rotation
            e1, e2, e3 = -e1, -e2, -e3
    else:
        e1 = e2 = e3 = 0.0
    e = (e1, e2, e3)
    out = [0.0] * 13
    wt = [x[4 + i] + x[10 + i] + Kv[i] * e[i] for i in range(3)]
    out[0] = 0.5 * (q4 * wt[0] + q2 * wt[2] - q3 * wt[1])
    out[1] = 0.5 * (q4 * wt[1] + q3 * wt[0] - q1 * wt[2])
    out[2] = 0.5 * (q4 * wt[2] + q1 * wt[1] - q2 * wt[0])
    out[3] = -0.5 * (q1 * wt[0] + q2 * wt[1] + q3 * wt[2])
    for i in range(3):
        out[4 + i] = -Lam[i] * x[4 + i] + x[7 + i] + Kp[i] * e[i]
        out[7 + i] = -H[i] * x[7 + i] + KT[i] * e[i]
        out[10 + i] = -M[i] * x[10 + i] + Kb[i] * e[i]
    return out


def _att_rk4(x: list[float], qm: tuple[float, ...] | None, g: tuple, h: float, n: int) -> list[float]:
    """n classical RK4 steps of eqs. 45-49 over n*h, q renormalised after every step."""
    for _ in range(n):
        k1 = _att_rhs(x, qm, g)
        k2 = _att_rhs([a + 0.5 * h * b for a, b in zip(x, k1)], qm, g)
        k3 = _att_rhs([a + 0.5 * h * b for a, b in zip(x, k2)], qm, g)
        k4 = _att_rhs([a + h * b for a, b in zip(x, k3)], qm, g)
        x = [a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
        nq = 1.0 / math.sqrt(x[0] ** 2 + x[1] ** 2 + x[2] ** 2 + x[3] ** 2)
        x[0], x[1], x[2], x[3] = x[0] * nq, x[1] * nq, x[2] * nq, x[3] * nq
    return x


class _Translation:
    """Eqs. 50-51 (or the free eq. 14) over one step: exponential (Rosenbrock) Euler, exact for the linear part,
    y+ = y + h phi_1(h A) F(y, t + h/2), A the Jacobian of F (gravity gradient, Coriolis, the feedback)."""

    def __init__(self, target: Target, gains: Gains | None):
        self.terms, self.accel = _orbit_model(target)
        self.mu = target.orbit.mu if target.orbit is not None else 0.0
        self.g = gains
        self._cache: dict[tuple, Array] = {}

    def terms_at(self, times: Array) -> list[tuple[float, float, float]]:
        if self.terms is None:
            return [(0.0, 0.0, 0.0)] * len(times)
        R, om, omd = self.terms(times)
        return list(zip(np.broadcast_to(R, times.shape).tolist(), np.broadcast_to(om, times.shape).tolist(),
                        np.broadcast_to(omd, times.shape).tolist()))

    def matrices(self, p: Array, terms: tuple[float, float, float], h: float, feedback: bool,
                 gains: tuple[Array, Array] | None = None) -> tuple[Array, Array]:
        """(h phi_1(h A), exp(h A)) for the step, cached on R_m, omega, omega_dot rounded to ~1e-6 relative
        (G varies by < 1e-9 relative over 100 m of relative motion; the step uses the exact f all the same).
        ``gains``: full 3x3 (K_r, K_rv) in LVLH (per-master-axis gains of a turning master), not cached."""
        R, om, omd = terms
        key = (round(R, -1), round(om, 9), round(omd, 12), h, feedback)  # ~1e-6 relative
        M = None if gains is not None and feedback else self._cache.get(key)
        if M is None:
            G = accel_jacobian(p, R, om, omd, self.mu) if self.accel is not None else np.zeros((3, 3))
            if gains is not None and feedback:
                A = translational_matrix(G, om)
                A[0:3, 0:3] -= gains[0]
                A[3:6, 0:3] -= gains[1]
                S = h * phi1(h * A)
                return S, np.eye(6) + A @ S
            A = translational_matrix(G, om, *((self.g.K_r, self.g.K_rv) if feedback else (None, None)))
            S = h * phi1(h * A)
            M = (S, np.eye(6) + A @ S)
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[key] = M
        return M

    def rhs(self, r: Array, v: Array, terms: tuple[float, float, float], p_m: Array | None,
            gains: tuple[Array, Array] | None = None) -> Array:
        a = self.accel(r, v, *terms) if self.accel is not None else np.zeros(3)
        if p_m is None or self.g is None:
            return np.concatenate([v, a])
        dz = r - p_m
        if gains is not None:
            return np.concatenate([v - gains[0] @ dz, a - gains[1] @ dz])
        return np.concatenate([v - self.g.K_r * dz, a - self.g.K_rv * dz])

    def step(self, y: Array, terms: tuple[float, float, float], h: float, p_m: Array | None,
             gains: tuple[Array, Array] | None = None) -> Array:
        M = self.matrices(y[:3], terms, h, p_m is not None, gains)[0]
        return y + M @ self.rhs(y[:3], y[3:], terms, p_m, gains)


def _check_init(init: State | None, name: str) -> State:
    if init is None:
        raise ValueError(f"{name} needs an initial state (init): initial.glsdc_initial_state or paper_initial_state")
    for key in ("q", "p_m", "v_mps", "w_radps"):
        if not np.all(np.isfinite(getattr(init, key))):
            raise ValueError(f"{name} initial state {key} is not finite: {getattr(init, key)}")
    return init


def _grid(t0: float, t1: float, nominal: float) -> tuple[int, float]:
    """Steps of at most one nominal interval over [t0, t1]."""
    n = max(1, int(math.ceil((t1 - t0) / nominal - 1e-9)))
    return n, (t1 - t0) / n


def target_lambda(target: Target, settings: Mapping[str, Any] | None, default: float) -> tuple[float, str]:
    """(lambda of eq. 55, where from): an explicit ``rate_model_lambda`` setting, else the target's ``[attitude]``
    lambda when its model is eq55 (what the simulation tells the observer; :func:`visnav_lab.nav.attitude.
    target_rate_model`), else ``default``."""
    if "rate_model_lambda" in (settings or {}):
        return default, "the rate_model_lambda setting"
    model, lam = target_rate_model(target)
    if lam is not None:
        return lam, "the target's [attitude]"
    if model is not None:
        return default, f"the default: the target's [attitude] model = {model!r} gives no lambda"
    return default, "the default: the target has no [attitude] table"


def estimate(target: Target, meas: Measurements, init: State | None = None,
             settings: Mapping[str, Any] | None = None,
             progress: Callable[[int, int], None] | None = None) -> Estimates:
    """The "observer" estimator (NAV_API.md): eqs. 39-51 from ``init`` over every epoch of ``meas``.

    With ``meas.q_master``/``w_master`` the position observer runs in LVLH (module docstring, "Master frame").
    Statuses: "ok" (updated), "outlier rejected: beacon j" (updated without it), "no update: why" (the observer
    ran open loop into this epoch's estimate); the state is never NaN unless it diverged ("diverged: ...").
    """
    s = merge_settings(DEFAULTS, settings, "observer", RANGES)
    s["rate_model_lambda"], lam_why = target_lambda(target, settings, float(s["rate_model_lambda"]))
    g = design_gains(s)
    init = _check_init(init, "observer")
    substeps = int(s["substeps"])
    if int(s["min_beacons"]) > len(target.beacon_ids):
        raise ValueError(f"observer setting 'min_beacons' must be an integer in [4, {len(target.beacon_ids)}] "
                         f"(the target's beacons), got {s['min_beacons']!r}")
    lost_s = float(s["lost_track_s"])
    min_b = int(s["min_beacons"])
    n_vis = np.all(np.isfinite(np.asarray(meas.xy_m, float)), axis=-1).sum(-1)
    t = np.asarray(meas.t_s, float)
    K = len(t)
    nominal = 1.0 / float(target.sensor.rate_hz)
    hold = float(s["hold_intervals"]) * nominal
    fm = frame_measurements(target, meas.xy_m, s)
    tr = _Translation(target, g)
    ga = tuple(tuple(float(c) for c in a) for a in (g.K_v, g.K_p, g.K_T, g.K_b, g.Lambda, g.H, g.M))
    # eq. 14's master-orbit terms at every interval's midpoint, in one vectorised call
    t_prev = np.concatenate([[float(init.t_s)], t[:-1]])
    mid_terms = tr.terms_at(0.5 * (t_prev + t))

    xa = [float(c) for c in quat_normalize(np.asarray(init.q, float))] + [float(c) for c in init.w_radps] + [0.0] * 6
    # the position observer lives in LVLH (eq. 14); the master's attitude turns p, v between m and L
    lvlh = frames.is_lvlh(meas)
    q_mst, w_mst = frames.master_attitude(meas)
    C_mst = quat_to_dcm(q_mst)  # (K, 3, 3) C_L^m
    y = np.concatenate(frames.start_in_lvlh(meas, init))
    # a per-axis position bandwidth is per master axis: turned into LVLH at each measurement when m turns
    rotate_gains = not lvlh and not (np.ptp(g.K_r) == 0 and np.ptp(g.K_rv) == 0)
    gain_held: tuple[Array, Array] | None = None
    out = np.full((K, 19), np.nan)
    status = np.empty(K, dtype=object)
    n_used = np.zeros(K, dtype=np.int64)
    events: list[str] = [f"observer: rate model eq. 55 with lambda {float(s['rate_model_lambda']):g} ({lam_why}), "
                         f"inertia {'/'.join(f'{c:g}' for c in _vec3(s['inertia_kgm2'], 'inertia_kgm2'))} kg m^2"]
    t_now = float(init.t_s)
    qm_held: tuple[float, ...] | None = None
    pm_held: Array | None = None
    held_until = t_now
    diverged = False
    window: deque[tuple[float, bool]] = deque()  # (t, no update) of the epochs with enough beacons, lost_track_s
    window_full = was_lost = False
    n_lost = n_lost_events = 0

    def advance(xa, y, t0, t1, qm, pm, terms_mid, gk=None):
        n, h = _grid(t0, t1, nominal)
        if n == 1 and terms_mid is not None:
            terms = [terms_mid]
        else:
            terms = tr.terms_at(t0 + h * (np.arange(n) + 0.5))
        xa = _att_rk4(xa, qm, ga, h / substeps, n * substeps)
        for i in range(n):
            y = tr.step(y, terms[i], h, pm, gk)
        return xa, y

    for k in range(K):
        if diverged:
            status[k] = "diverged: non-finite state"
            continue
        tk = float(t[k])
        if tk > t_now:
            t_hold = min(tk, max(held_until, t_now))
            if t_hold > t_now:
                xa, y = advance(xa, y, t_now, t_hold, qm_held, pm_held, mid_terms[k] if t_hold == tk else None,
                                gain_held)
            if tk > t_hold:
                xa, y = advance(xa, y, t_hold, tk, None, None, None)
            t_now = tk
        if not math.isfinite(sum(xa) + float(y.sum())):
            diverged = True
            status[k] = "diverged: non-finite state"
            events.append(f"observer: state not finite at t = {tk:.2f} s; stopped")
            continue
        out[k, :13] = xa
        out[k, 13:] = y
        p_pred = y[:3] if lvlh else C_mst[k] @ y[:3]  # the predicted position in master components
        q_k, p_k, st_k, n_k = fm.q[k], fm.p[k], str(fm.status[k]), int(fm.used[k].sum())
        dropped = []
        while st_k.startswith(SUSPECT) and n_k > 0:  # drop the outlier the prediction names, solve again
            one, col = resolve_outlier(target, np.where(fm.used[k][:, None] & ~np.isin(
                np.arange(len(fm.used[k])), dropped)[:, None], meas.xy_m[k], np.nan), fm.used[k] & ~np.isin(
                np.arange(len(fm.used[k])), dropped), np.asarray(xa[:4]), p_pred, s)
            dropped.append(col)
            q_k, p_k, st_k, n_k = one.q[0], one.p[0], str(one.status[0]), int(one.used[0].sum())
        if n_vis[k] >= min_b:  # epochs that could have updated: did they? (the last lost_track_s seconds)
            window.append((tk, not np.isfinite(q_k[0])))
        while window and window[0][0] <= tk - lost_s:
            window.popleft()
            window_full = True
        n_rejected = sum(r for _, r in window)
        in_stretch = window_full and bool(window) and 2 * n_rejected > len(window)
        if in_stretch:
            # not one outlier: most epochs' points disagree with their own noise level
            why = (f"points rejected at {n_rejected} of {len(window)} epochs in {lost_s:g} s: check sigma_m "
                   f"({target.sensor.sigma_m:g} m) and the beacon positions")
            st_k = f"no update: {why}" if not np.isfinite(q_k[0]) else f"updated, but {why}"
            if not was_lost and n_lost_events < 20:
                events.append(f"observer: t = {tk:.2f} s: {why} (not an outlier)")
                n_lost_events += 1
            n_lost += 1
        elif dropped:
            ids = ", ".join(str(int(target.beacon_ids[c])) for c in dropped)
            st_k = f"outlier rejected: beacon {ids}" + ("" if st_k == "ok" else f"; {st_k}")
        was_lost = in_stretch
        status[k] = st_k
        n_used[k] = n_k if np.isfinite(q_k[0]) else 0
        if np.isfinite(q_k[0]):
            qm_held = tuple(float(c) for c in q_k)
            pm_held = p_k if lvlh else C_mst[k].T @ p_k  # held in LVLH, the position observer's frame
            if rotate_gains:  # per-master-axis gains in LVLH components: C^T diag(K) C at the measurement's epoch
                gain_held = (C_mst[k].T @ (g.K_r[:, None] * C_mst[k]), C_mst[k].T @ (g.K_rv[:, None] * C_mst[k]))
            held_until = tk + hold
        else:
            qm_held = pm_held = None
        if progress is not None and (k % 1024 == 0 or k == K - 1):
            progress(k + 1, K)
    st = np.asarray(status, dtype=str)
    n_out = int(np.char.find(st, "outlier rejected").__ge__(0).sum())
    n_no = int(np.char.find(st, "no update").__ge__(0).sum())
    if n_no:
        events.append(f"observer: {n_no} of {K} epochs without a measurement update (open loop across them)")
    if n_lost:
        events.append(f"observer: {n_lost} epochs in stretches where most epochs' points were rejected "
                      "(not an outlier: check sigma_m)")
    if n_out:
        events.append(f"observer: {n_out} epochs with an outlier image point rejected by the reprojection chi-square")
        for k in np.flatnonzero(np.char.find(st, "outlier rejected") >= 0)[:20]:
            events.append(f"observer: t = {t[k]:.2f} s {st[k]}")
    p_out, v_out = out[:, 13:16], out[:, 16:19]
    if not lvlh:
        p_out, v_out = frames.lvlh_to_master(q_mst, w_mst, p_out, v_out)
        events.append("observer: position observer in LVLH (eq. 14); p, v turned to the master frame with the "
                      "measurements' master attitude")
    nan3 = np.full((K, 3), np.nan)
    return Estimates(
        t_s=t, q=out[:, 0:4], p_m=p_out, v_mps=v_out, w_radps=out[:, 4:7] + out[:, 10:13],
        sig_att_deg=nan3, sig_p_m=nan3.copy(), sig_v_mps=nan3.copy(), sig_w_radps=nan3.copy(),
        n_beacons=n_used, status=st, events=tuple(events), estimator="observer",
    )
