"""A multiplicative extended Kalman filter on the beacons' image points, beside the paper's observer.

State: the attitude q (C_s^m, :mod:`visnav_lab.nav.rotations`), the relative rate w = omega_sm^m, three rate-model
states (the correction d of eq. 55's lambda I^-1, 1/s, or a free rate derivative alpha, rad/s^2: see "Rate
model"), the position p and the velocity v. The translational state is kept in the master's LVLH frame L, where
eq. 14 holds; the attitude and rate are between m and s directly. Error state (15):
dx = [dphi, dw, dd or dalpha, dp^L, dv^L] with the multiplicative attitude error q_true = rotvec_to_quat(dphi) (x) q_est,
i.e. C_true = exp(-[dphi x]) C_est, the perturbation of :func:`visnav_lab.nav.measurement.jacobian` (and
``attitude_error(q_est, q_true) = -dphi``).

Rate model (setting ``rate_model``: "auto" (default), "eq55" or "random_walk"). "auto" takes what the target says
about the secondary's attitude: its ``[attitude]`` table (the scenario's keys ``model``, ``lambda``) with
``model = "eq55"`` gives eq55 with that lambda (``simulate`` writes the table: the simulation knows its model, as
the paper tells its observer lambda), another model (``"euler"``) random_walk, and a target without
``[attitude]`` (real data: a secondary not known to follow eq. 55) random_walk too. The events say which model
ran and why.
- ``"eq55"`` (the paper's simulation, eqs. 52-55): dw/dt = (A + diag(d)) w + n_w with A = lambda I^-1,
  the KNOWN lambda (``rate_model_lambda``, 0.02) and a NOMINAL diagonal inertia (``inertia_kgm2``), by default the
  observer's eq. 53 [110, 115, 140] kg m^2, not the truth's eq. 52 [100, 120, 130]: the filter is told what the
  observer is told. States 7-9 are then d (1/s), the unknown correction lambda (I_true^-1 - I_nom^-1) of A's
  diagonal, a constant (``q_alpha`` on it, default 0 s^-3) started at zero with one-sigma ``inertia_rel_sigma`` x
  lambda / I_i (``inertia_rel_sigma`` 0.1: eq. 53 is 10 %, 4 %, 8 % off eq. 52). The mismatch's rate derivative
  d w grows with w (eq. 55 doubles |w| in the paper's hour) and d stays constant: no process noise needed for
  it; ``q_rate`` (default 1e-16 rad^2/s^3) covers what a diagonal correction cannot (off-diagonal inertia).
  Giving the true inertia (``inertia_kgm2``) with ``inertia_rel_sigma = 0`` and ``q_rate = 0`` makes the model
  exact: its covariance is then the posterior bound (:func:`visnav_lab.nav.bounds.posterior_bound`).
- ``"random_walk"``: dw/dt = alpha + n_w, dalpha/dt = n_alpha (rate: integrated random walk, no eq. 55; the
  truth's drift is alpha; states 7-9 are alpha, rad/s^2), ``q_rate`` default 1e-14 rad^2/s^3, ``q_alpha`` 1e-18
  rad^2/s^5, ``init_sigma_alpha_degps2`` 1e-4: for a secondary that does not follow eq. 55 (Euler's equations
  with torques, real data), chosen by "auto" when the target's ``[attitude] model`` is not eq55 or the target
  has no ``[attitude]``, or by
  ``rate_model = "random_walk"`` in the target's ``[mekf]`` table.
:attr:`MekfResult.alpha` is the rate derivative beyond the nominal model in both (eq55: d w).

Model (continuous):
    dq/dt = 1/2 Xi(q) w                              (eq. 13)
    dw/dt = (A + diag(d)) w + n_w,  dd/dt = n_d      (eq55)
    dw/dt = alpha + n_w,  dalpha/dt = n_alpha        (random_walk)
    dp/dt = v,   dv/dt = f(p, v) + n_a               (eq. 14 in L, Battin's form)
with white process noise of spectral densities q_rate (rad^2/s^3), q_alpha (on d: s^-3; on alpha: rad^2/s^5),
q_accel (m^2/s^3; default 1e-18, a floor: set it on real data, :data:`UNMODELLED_ACCEL`). Error dynamics:
dphi' = dw - [w x] dphi, dw' = (A + diag(d)) dw + diag(w) dd (eq55) or dw' = dalpha (random_walk), dp' = dv,
dv' = G dp - 2 [omega x] dv with G = d f/d p = mu/|R + p|^3 (3 u u^T - I) - [omega_dot x] - [omega x]^2 (u the
unit of R + p). The attitude block of exp(F h) is its series to second order in |w| h (~3e-4) and first in
|A| h (~5e-5; diag(exp(A h)) exact), Q the exact integrals for the integrator chains (A's effect on Q, ~|A| h
relative, neglected).

Propagation between epochs in steps of at most one sample interval: w exactly (eq55: w(h) = exp((A + d) h) w,
d w(h)/d d = h w(h); random_walk: w + h alpha), q exactly for the step's midpoint rate (the formula of
:func:`visnav_lab.nav.attitude.propagate_quaternion`), p and v by exponential (Rosenbrock) Euler on eq. 14.

Master frame (:mod:`visnav_lab.nav.frames`): when the measurements carry ``q_master`` (C_L^m) and ``w_master``,
the predicted position is p^m = C_L^m p^L and the measurement Jacobian's position columns are J_p C_L^m; the
estimates are reported in master components (p^m, v^m = C v^L - w x p^m, and their covariance turned likewise);
the start (``init``, master components) is turned to L with the master's attitude at ``init.t_s``. Without
``q_master`` (m = L) nothing is rotated. The attitude C_s^m and w stay between m and s (NAV_API "Session 3").

Measurement: the visible beacons' image points (eq. 4), noise sigma_m per axis, H = [J_phi, 0, 0, J_p C_L^m, 0]
(J from the pinhole d^f = C_m^f (p + C X_j), the formulas of :func:`visnav_lab.nav.measurement.jacobian`, inlined
for one epoch). Gating: each beacon's innovation nu_j against its own 2x2 innovation covariance,
nu_j^T S_jj^-1 nu_j > chi2_2(1 - gate_alpha) rejects that image point (a reflection), recorded in status and
events. The update is iterated (IEKF) while the attitude correction exceeds ``iekf_threshold_rad``. Covariance
update P - K H P (equal to the Joseph form for the optimal gain of the final H), symmetrised.

Lost track: ``lost_track_epochs`` epochs in a row with at most half the usable points accepted (or the update's
post-fit residual failing chi2_2m(1 - gate_alpha): the linearisation failed), or the accepted points' NIS per
dof averaging above ``lost_track_nis`` over as many epochs, mean the gate has locked the filter out. Attitude and
position are then re-initialised from the epoch's single-frame GLSDC pose (:func:`visnav_lab.nav.pose.solve_frames`,
solved in m, turned to L) with the initial covariance ("lost track: re-initialised from GLSDC"; "re-acquiring
after lost track" until as many good epochs followed); without a GLSDC pose the epoch is "lost track: no GLSDC
pose (...)" with NaN. Settings are range-checked (:data:`RANGES`). No I/O.

Settings (``[mekf]`` table of target.toml, :data:`DEFAULTS`): rate_model, rate_model_lambda, inertia_kgm2,
inertia_rel_sigma, q_rate, q_alpha, q_accel, init_sigma_att_deg, init_sigma_rate_degps, init_sigma_alpha_degps2,
init_sigma_pos_m, init_sigma_vel_mps, gate_alpha, iekf_threshold_rad, iekf_max_iterations, lost_track_epochs,
lost_track_nis.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dposv
from scipy.stats import chi2 as chi2_dist

from visnav_lab.nav import frames
from visnav_lab.nav.attitude import target_rate_model
from visnav_lab.nav.measurement import project
from visnav_lab.nav.observer import POSITIVE, Range, _check_init, _grid, _Translation, merge_settings
from visnav_lab.nav.rotations import quat_normalize, quat_to_dcm
from visnav_lab.nav.types import Estimates, Measurements, State, Target

Array = NDArray[np.float64]

HANDLES_MASTER_ATTITUDE = True
"""This estimator uses ``Measurements.q_master``/``w_master`` (navigate refuses an estimator without the flag)."""

RATE_MODELS = ("eq55", "random_walk")
EQ53_INERTIA_KGM2 = (110.0, 115.0, 140.0)
"""The observer's (mismatched) inertia of the paper's eq. 53: the MEKF's nominal eq. 55 model by default."""

DEFAULTS: dict[str, Any] = {
    "rate_model": "auto",  # "eq55" (dw/dt = (lambda I^-1 + d) w), "random_walk" (dw/dt = alpha), "auto": by target
    "rate_model_lambda": 0.02,  # lambda of eq. 55
    "inertia_kgm2": list(EQ53_INERTIA_KGM2),  # nominal diagonal inertia of eq. 55 (eq. 53, the observer's)
    "inertia_rel_sigma": 0.1,  # eq55: one-sigma relative error of the nominal inertia (d's initial sigma)
    "q_rate": None,  # rad^2/s^3: white noise on dw/dt (None: 1e-16 for eq55, 1e-14 for random_walk)
    "q_alpha": None,  # white noise on states 7-9 (None: 0 s^-3 on d for eq55, 1e-18 rad^2/s^5 for random_walk)
    "q_accel": 1e-18,  # m^2/s^3: white acceleration noise on dv/dt (unmodelled forces; see UNMODELLED_ACCEL)
    "init_sigma_att_deg": 20.0,  # initial one-sigma per axis
    "init_sigma_rate_degps": 0.05,
    "init_sigma_alpha_degps2": None,  # random_walk only (None: 1e-4); eq55 uses inertia_rel_sigma
    "init_sigma_pos_m": 15.0,
    "init_sigma_vel_mps": 0.1,
    "gate_alpha": 1e-4,  # false-alarm probability of the per-beacon innovation gate (chi-square, 2 dof)
    "iekf_threshold_rad": 1e-3,  # iterate the update while the attitude correction exceeds this
    "iekf_max_iterations": 4,
    "lost_track_epochs": 20,  # this many epochs in a row with at most half the points accepted: lost track
    "lost_track_nis": 5.0,  # ... or the accepted points' NIS per dof averaged over those epochs above this
}
UNMODELLED_ACCEL = """q_accel is the spectral density of the accelerations eq. 14 leaves out. In the simulation
there are none (truth from two two-body orbits), so the default 1e-18 m^2/s^3 is a numerical floor (a velocity
random walk of 6e-8 m/s over an hour, an eighth of the posterior bound's 0.47 um/s across the line of sight); the
earlier 1e-14 made the covariance 2-3x too wide across the line of sight on the tracked hour (NEES 6.6 instead of
~12). On real data set it to what is not modelled: a differential acceleration of rms a that is correlated over
tau seconds is q_accel ~ a^2 tau, e.g. differential drag of two LEO spacecraft, a ~ 1e-8 m/s^2 over a quarter
orbit (tau ~ 1500 s): q_accel ~ 1.5e-13 m^2/s^3; solar pressure on unlike spacecraft similarly."""

MODE_DEFAULTS: dict[str, dict[str, float]] = {
    "eq55": {"q_alpha": 0.0, "q_rate": 1e-16},
    "random_walk": {"q_alpha": 1e-18, "init_sigma_alpha_degps2": 1e-4, "q_rate": 1e-14},
}

RANGES: dict[str, Range] = {
    "rate_model_lambda": Range(0.0), "inertia_kgm2": Range(0.0, lo_closed=False, vector=True),
    "inertia_rel_sigma": Range(0.0),
    "q_accel": Range(0.0),
    **{k: POSITIVE for k in ("init_sigma_att_deg", "init_sigma_rate_degps", "init_sigma_pos_m",
                             "init_sigma_vel_mps")},
    "gate_alpha": Range(0.0, 0.1, lo_closed=False, why="false-alarm probability of the innovation gate; the gate "
                                                      "cannot be switched off"),
    "iekf_threshold_rad": POSITIVE,
    "iekf_max_iterations": Range(1.0, 100.0, integer=True),
    "lost_track_epochs": Range(2.0, 100000.0, integer=True),
    "lost_track_nis": Range(1.0, lo_closed=False, why="a multiple of the NIS's expected value 1 per dof"),
}
OPTIONAL_RANGES: dict[str, Range] = {"q_rate": Range(0.0), "q_alpha": Range(0.0), "init_sigma_alpha_degps2": POSITIVE}
"""Settings whose default (None) depends on the rate model; a given value is checked like the others."""

N_STATE = 15
MAX_EVENT_LINES = 20  # rejected image points listed one by one in the events; the rest only counted
ATT, RATE, ALPHA, POS, VEL = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
_I6 = np.array([0, 1, 2, 9, 10, 11])  # the error states the image points see: [dphi, dp]
_D22 = np.array([3 * 15 + 3, 4 * 15 + 4, 5 * 15 + 5])  # flat indices of Phi's dw/dw diagonal
_D23 = np.array([3 * 15 + 6, 4 * 15 + 7, 5 * 15 + 8])  # ... and of dw/dd


@dataclass(frozen=True)
class MekfResult:
    """The estimates plus the full error covariance per epoch (K,15,15) after the update (position and velocity
    blocks in master components, like the estimates), the NIS and the rate model used."""

    estimates: Estimates
    P: Array
    alpha: Array  # (K,3) rad/s^2: the unmodelled rate derivative
    nis: Array  # (K,) normalised innovation squared of the accepted image points
    nis_dof: NDArray[np.int64]
    rate_model: str = "eq55"
    rate_matrix: Array | None = None  # (3,) diagonal of A (1/s) in dw/dt = A w + alpha


def resolve_rate_model(target: Target | None, settings: Mapping[str, Any] | None) -> tuple[str, float | None, str]:
    """(rate model, lambda from the target or None, why) for ``rate_model = "auto"`` (module docstring): what the
    target's ``[attitude]`` table (the scenario's: ``model``, ``lambda``; :func:`visnav_lab.nav.attitude.
    target_rate_model`) says; random_walk when it says nothing
    (real data: a secondary not known to follow eq. 55) or names another model."""
    given = (settings or {}).get("rate_model", "auto")
    if given != "auto":
        return str(given), None, "rate_model setting"
    model, lam = target_rate_model(target)
    if model is None:
        return "random_walk", None, ("the target has no [attitude] table (real data): the secondary is not known "
                                     "to follow eq. 55")
    if model != "eq55":
        return "random_walk", None, f"the target's [attitude] model = {model!r} is not eq. 55"
    return "eq55", lam, "the target's [attitude] model = 'eq55'"


def check_settings(settings: Mapping[str, Any] | None, target: Target | None = None) -> dict[str, Any]:
    """The merged settings, every value checked (ValueError naming the key); ``rate_model = "auto"`` resolved
    (:func:`resolve_rate_model`, the target's lambda unless ``rate_model_lambda`` is given) and the rate model's
    defaults filled; ``s["rate_model_why"]`` says why that model."""
    s = merge_settings(DEFAULTS, settings, "mekf", RANGES)
    if s["rate_model"] not in RATE_MODELS + ("auto",):
        raise ValueError(f"mekf setting 'rate_model' must be in {list(RATE_MODELS + ('auto',))}, "
                         f"got {s['rate_model']!r}")
    model, lam, why = resolve_rate_model(target, settings)
    s["rate_model"], s["rate_model_why"] = model, why
    if lam is not None and "rate_model_lambda" not in (settings or {}):
        s["rate_model_lambda"] = lam
        s["rate_model_why"] = f"{why}, lambda {lam:g} from it"
    elif lam is not None:
        s["rate_model_why"] = f"{why}, lambda from the rate_model_lambda setting (the target says {lam:g})"
    if model == "eq55" and s["init_sigma_alpha_degps2"] is not None:
        raise ValueError("mekf setting 'init_sigma_alpha_degps2' must be None with rate_model 'eq55' (its states "
                         "7-9 are the inertia correction d, sigma from inertia_rel_sigma); got "
                         f"{s['init_sigma_alpha_degps2']!r}")
    for key, rng in OPTIONAL_RANGES.items():
        if s[key] is None:
            s[key] = MODE_DEFAULTS[model].get(key)
        else:
            rng.check("mekf", key, s[key])
    inertia = np.asarray(s["inertia_kgm2"], float).reshape(-1)
    if inertia.shape != (3,):
        raise ValueError(f"mekf setting 'inertia_kgm2' must be 3 numbers > 0 (the diagonal inertia), got "
                         f"{s['inertia_kgm2']!r}")
    return s


def rate_matrix(s: Mapping[str, Any]) -> Array:
    """The diagonal (3,) of A in dw/dt = A w + alpha: lambda I^-1 for eq55, zeros for random_walk."""
    if s["rate_model"] != "eq55":
        return np.zeros(3)
    return float(s["rate_model_lambda"]) / np.asarray(s["inertia_kgm2"], float).reshape(3)


def process_noise(dt: float, q_rate: float, q_alpha: float, q_accel: float) -> Array:
    """Discrete Q (15x15) of the integrator chains phi <- w <- alpha and p <- v over dt."""
    Q = np.zeros((N_STATE, N_STATE))
    I3 = np.eye(3)
    d2, d3, d4, d5 = dt**2, dt**3, dt**4, dt**5
    blk = {  # (i, j) -> coefficient on I3
        (0, 0): q_rate * d3 / 3 + q_alpha * d5 / 20, (0, 1): q_rate * d2 / 2 + q_alpha * d4 / 8,
        (1, 1): q_rate * dt + q_alpha * d3 / 3, (0, 2): q_alpha * d3 / 6, (1, 2): q_alpha * d2 / 2,
        (2, 2): q_alpha * dt,
    }
    for (i, j), c in blk.items():
        Q[3 * i:3 * i + 3, 3 * j:3 * j + 3] = c * I3
        Q[3 * j:3 * j + 3, 3 * i:3 * i + 3] = c * I3
    Q[POS, POS] = q_accel * d3 / 3 * I3
    Q[POS, VEL] = Q[VEL, POS] = q_accel * d2 / 2 * I3
    Q[VEL, VEL] = q_accel * dt * I3
    return Q


def _rate_coefficients(a: Array, h: float) -> tuple[Array, Array]:
    """(exp(a h), (exp(a h) - 1)/a) per axis (h where a = 0): w(h) = e w + c alpha for dw/dt = a w + alpha."""
    e = np.exp(a * h)
    c = np.where(a != 0.0, np.expm1(a * h) / np.where(a != 0.0, a, 1.0), h)
    return e, c


def _attitude_base(a: Array, h: float) -> tuple[Array, Array, Array]:
    """The parts of the 9x9 attitude block of exp(F h) that do not depend on w: (T (9x9) with its first block row's
    constant part, C6 (6x9) so that row 0:3 = base + [W | W^2] @ C6)."""
    e, c = _rate_coefficients(a, h)
    I3 = np.eye(3)
    T = np.zeros((9, 9))
    T[0:3, 0:3] = I3
    T[0:3, 3:6] = h * I3 + (h * h / 2) * np.diag(a)
    T[0:3, 6:9] = (h * h / 2) * I3 + (h**3 / 6) * np.diag(a)
    T[3:6, 3:6] = np.diag(e)
    T[3:6, 6:9] = np.diag(c)
    T[6:9, 6:9] = I3
    C6 = np.zeros((6, 9))
    C6[0:3, 0:3], C6[0:3, 3:6], C6[0:3, 6:9] = -h * I3, -(h * h / 2) * I3, -(h**3 / 6) * I3  # on W = [w x]
    C6[3:6, 0:3], C6[3:6, 3:6] = (h * h / 2) * I3, (h**3 / 6) * I3  # on W^2
    return T, T[0:3].copy(), C6


def attitude_transition(w: Array, h: float, a: Array | None = None) -> Array:
    """The 9x9 block of exp(F h) for [dphi, dw, dalpha] (dphi' = dw - [w x] dphi, dw' = diag(a) dw + dalpha),
    second order in |w| h, first in |a| h (diag(exp(a h)) exact)."""
    T, base, C6 = _attitude_base(np.zeros(3) if a is None else np.asarray(a, float), h)
    T[0:3] = base + _w_blocks(w) @ C6
    return T


def eq55_step(Phi: Array, a: Array, d: Array, w: Array, h: float) -> tuple[Array, Array]:
    """One step of eq. 55 with the correction d: (w(h/2), w(h)) of dw/dt = (a + d) w (exact), and the attitude
    block of ``Phi`` (15x15, in place) for the error dynamics dphi' = dw - [w x] dphi, dw' = (a + d) dw + diag(w) dd:
    d w(h)/d w = exp((a + d) h), d w(h)/d d = h w(h), d phi/d d = (h^2/2 I - h^3/6 [w x]) diag(w) (second order in
    |w| h; a's terms nominal, d's second-order ones dropped: |d| h^2 < 1e-6)."""
    a1, a2, a3 = (float(c) for c in a)
    d1, d2, d3 = d.tolist() if isinstance(d, np.ndarray) else d
    x1, x2, x3 = w.tolist() if isinstance(w, np.ndarray) else w
    e1, e2, e3 = math.exp(0.5 * h * (a1 + d1)), math.exp(0.5 * h * (a2 + d2)), math.exp(0.5 * h * (a3 + d3))
    w_mid = [e1 * x1, e2 * x2, e3 * x3]
    w_new = [e1 * w_mid[0], e2 * w_mid[1], e3 * w_mid[2]]
    Phi[0:3, 0:9] = _attitude_rows(w_mid, h, (a1, a2, a3), w_mid)
    Phi.flat[_D22] = [e1 * e1, e2 * e2, e3 * e3]
    Phi.flat[_D23] = [h * w_new[0], h * w_new[1], h * w_new[2]]
    return np.array(w_mid), np.array(w_new)


def _attitude_rows(w: Any, h: float, a: Any, g: Any) -> list[list[float]]:
    """The first block row (3x9) of the attitude transition in plain floats (a few dozen products: numpy's per-call
    cost would dominate): [I - h W + h^2/2 W^2, h I + h^2/2 (A - W) + h^3/6 W^2, (h^2/2 I + h^3/6 (A - W)) diag(g)]
    with W = [w x], W^2 = w w^T - |w|^2 I, A = diag(a); g = 1 for random_walk, g = w for eq55's d columns."""
    w1, w2, w3 = w
    a1, a2, a3 = a
    g1, g2, g3 = g
    c2, c3 = 0.5 * h * h, h * h * h / 6.0
    n2 = w1 * w1 + w2 * w2 + w3 * w3
    # W2 = w w^T - n2 I
    q11, q22, q33 = w1 * w1 - n2, w2 * w2 - n2, w3 * w3 - n2
    q12, q13, q23 = w1 * w2, w1 * w3, w2 * w3
    return [
        [1.0 + c2 * q11, h * w3 + c2 * q12, -h * w2 + c2 * q13,
         h + c2 * a1 + c3 * q11, c2 * w3 + c3 * q12, -c2 * w2 + c3 * q13,
         (c2 + c3 * a1) * g1, c3 * w3 * g2, -c3 * w2 * g3],
        [-h * w3 + c2 * q12, 1.0 + c2 * q22, h * w1 + c2 * q23,
         -c2 * w3 + c3 * q12, h + c2 * a2 + c3 * q22, c2 * w1 + c3 * q23,
         -c3 * w3 * g1, (c2 + c3 * a2) * g2, c3 * w1 * g3],
        [h * w2 + c2 * q13, -h * w1 + c2 * q23, 1.0 + c2 * q33,
         c2 * w2 + c3 * q13, -c2 * w1 + c3 * q23, h + c2 * a3 + c3 * q33,
         c3 * w2 * g1, -c3 * w1 * g2, (c2 + c3 * a3) * g3],
    ]

def _w_blocks(w: Array) -> Array:
    """[W | W^2] (3x6) with W = [w x], W^2 = w w^T - |w|^2 I."""
    w1, w2, w3 = float(w[0]), float(w[1]), float(w[2])
    n2 = w1 * w1 + w2 * w2 + w3 * w3
    return np.array([[0.0, -w3, w2, w1 * w1 - n2, w1 * w2, w1 * w3],
                     [w3, 0.0, -w1, w1 * w2, w2 * w2 - n2, w2 * w3],
                     [-w2, w1, 0.0, w1 * w3, w2 * w3, w3 * w3 - n2]])


def _eq14(y: Array, terms: tuple[float, float, float], mu: float) -> Array:
    """[v, f(p, v)] of eq. 14 in Battin's form for one state (the formula of orbit.relative_accel, scalars)."""
    x, yy, z, xd, yd, zd = y.tolist()
    R, om, omd = terms
    if mu:
        q = (x * x + yy * yy + z * z + 2.0 * R * x) / (R * R)
        fq = q * (3.0 + 3.0 * q + q * q) / (1.0 + (1.0 + q) ** 1.5)
        g = -mu / (R * R * (1.0 + q)) ** 1.5
        ax, ay, az = g * (x - fq * R), g * yy, g * z
    else:
        ax = ay = az = 0.0
    ax += omd * yy + om * (2.0 * yd + om * x)
    ay += -omd * x - om * (2.0 * xd - om * yy)
    return np.array([xd, yd, zd, ax, ay, az])


def _rotate(q: Array, phi: Array) -> Array:
    """rotvec_to_quat(phi) (x) q, normalised (rotations' formulas for one quaternion, without batching)."""
    p1, p2, p3 = float(phi[0]), float(phi[1]), float(phi[2])
    a = math.sqrt(p1 * p1 + p2 * p2 + p3 * p3)
    sa = math.sin(0.5 * a) / a if a > 1e-8 else 0.5 - a * a / 48.0
    b1, b2, b3, b4 = p1 * sa, p2 * sa, p3 * sa, math.cos(0.5 * a)
    q1, q2, q3, q4 = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    # Shuster's product: vec = a4 b + b4 a - a x b, sca = a4 b4 - a . b  (a = dq, b = q)
    v1 = b4 * q1 + q4 * b1 - (b2 * q3 - b3 * q2)
    v2 = b4 * q2 + q4 * b2 - (b3 * q1 - b1 * q3)
    v3 = b4 * q3 + q4 * b3 - (b1 * q2 - b2 * q1)
    v4 = b4 * q4 - (b1 * q1 + b2 * q2 + b3 * q3)
    n = 1.0 / math.sqrt(v1 * v1 + v2 * v2 + v3 * v3 + v4 * v4)
    return np.array([v1 * n, v2 * n, v3 * n, v4 * n])


def _dcm(q: Array) -> Array:
    """A(q) for one unit quaternion (the formula of rotations.quat_to_dcm, without batching overhead)."""
    x, y, z, w = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    return np.array([
        [w * w + x * x - y * y - z * z, 2 * (x * y + w * z), 2 * (x * z - w * y)],
        [2 * (x * y - w * z), w * w - x * x + y * y - z * z, 2 * (y * z + w * x)],
        [2 * (x * z + w * y), 2 * (y * z - w * x), w * w - x * x - y * y + z * z]])


def _qstep(q: Array, w: Array, h: float) -> Array:
    """Exact step of eq. 13 for a constant rate (the formula of attitude.propagate_quaternion, one quaternion)."""
    w1, w2, w3 = float(w[0]), float(w[1]), float(w[2])
    q1, q2, q3, q4 = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    wn = math.sqrt(w1 * w1 + w2 * w2 + w3 * w3)
    half = 0.5 * wn * h
    c = math.cos(half)
    so = math.sin(half) / wn if wn > 1e-300 else 0.5 * h
    # Omega(w) q = [-w x rho + q4 w, -w . rho]
    o1 = c * q1 + so * (-(w2 * q3 - w3 * q2) + q4 * w1)
    o2 = c * q2 + so * (-(w3 * q1 - w1 * q3) + q4 * w2)
    o3 = c * q3 + so * (-(w1 * q2 - w2 * q1) + q4 * w3)
    o4 = c * q4 - so * (w1 * q1 + w2 * q2 + w3 * q3)
    n = 1.0 / math.sqrt(o1 * o1 + o2 * o2 + o3 * o3 + o4 * o4)
    return np.array([o1 * n, o2 * n, o3 * n, o4 * n])


def _glsdc_pose(target: Target, xy: Array) -> tuple[Array, Array] | str:
    """The single-frame GLSDC pose (q, p^m) of one epoch's image points (:func:`visnav_lab.nav.pose.solve_frames`),
    or its status when it has none."""
    from visnav_lab.nav.pose import solve_frames

    sol = solve_frames(np.asarray(xy, float)[None], target.beacons_m, target.sensor, target.settings.get("glsdc"))
    if not sol.ok[0]:
        return str(sol.status[0])
    return np.asarray(sol.q[0], float), np.asarray(sol.p_m[0], float)


def initial_covariance(s: Mapping[str, Any]) -> Array:
    """P0 (15x15 diagonal) from the settings; for eq55 states 7-9 are d, sigma from ``inertia_rel_sigma``."""
    d2r = np.pi / 180
    if s["rate_model"] == "eq55":  # d = lambda (I^-1 - I_nom^-1): sigma = inertia_rel_sigma lambda / I_i
        sig_al = float(s["inertia_rel_sigma"]) * rate_matrix(s)
    else:
        sig_al = np.full(3, float(s["init_sigma_alpha_degps2"]) * d2r)
    return np.diag(np.concatenate([
        np.full(3, (float(s["init_sigma_att_deg"]) * d2r) ** 2),
        np.full(3, (float(s["init_sigma_rate_degps"]) * d2r) ** 2), sig_al**2,
        np.full(3, float(s["init_sigma_pos_m"]) ** 2), np.full(3, float(s["init_sigma_vel_mps"]) ** 2)]))


def run(target: Target, meas: Measurements, init: State | None = None,
        settings: Mapping[str, Any] | None = None,
        progress: Callable[[int, int], None] | None = None) -> MekfResult:
    """Run the MEKF over every epoch of ``meas`` from ``init``; the estimates and the covariance history."""
    s = check_settings(settings, target)
    init = _check_init(init, "mekf")
    q_rate, q_alpha, q_accel = (float(s[k]) for k in ("q_rate", "q_alpha", "q_accel"))
    a_rate = rate_matrix(s)
    eq55 = s["rate_model"] == "eq55"
    sensor = target.sensor
    X = np.asarray(target.beacons_m, float)
    N = len(X)
    sig2 = float(sensor.sigma_m) ** 2
    gate_alpha = float(s["gate_alpha"])
    gate = float(chi2_dist.isf(gate_alpha, 2))
    post_limit: dict[int, float] = {}
    iekf_thr, iekf_max = float(s["iekf_threshold_rad"]), int(s["iekf_max_iterations"])
    lost_n, lost_nis = int(s["lost_track_epochs"]), float(s["lost_track_nis"])
    tr = _Translation(target, None)
    mu = float(tr.mu) if tr.accel is not None else 0.0
    t = np.asarray(meas.t_s, float)
    K = len(t)
    nominal = 1.0 / float(sensor.rate_hz)
    C_fm = np.asarray(sensor.C_focal_to_master, float)  # d^f rows = r^T C_f^m
    C_mf = C_fm.T.copy()
    f = float(sensor.focal_length_m)
    B = np.zeros((6, 6))  # focal-component Jacobian columns -> [dphi (m axes), dp^L]
    B[0:3, 0:3] = B[3:6, 3:6] = C_mf
    R2N = sig2 * np.eye(2 * N)

    # the master frame: the translational state lives in L (eq. 14), the image points are seen from m
    lvlh = frames.is_lvlh(meas)
    if lvlh:
        C_mst = w_mst = None
    else:
        q_mst, w_mst = frames.master_attitude(meas)
        C_mst = quat_to_dcm(q_mst)  # (K,3,3) C_L^m
    p_init, v_init = frames.start_in_lvlh(meas, init)

    x = np.zeros(16)  # [q (4), w, alpha, p^L, v^L]
    x[0:4] = quat_normalize(np.asarray(init.q, float))
    x[4:7] = np.asarray(init.w_radps, float)
    x[10:13], x[13:16] = p_init, v_init
    P0 = initial_covariance(s)
    P = P0.copy()
    t_prev = np.concatenate([[float(init.t_s)], t[:-1]])
    mid_terms = tr.terms_at(0.5 * (t_prev + t))
    # the translational matrices depend on R_m, omega, omega_dot only through G (observer._Translation.matrices
    # caches them rounded to ~1e-6 relative); the same rounding here, vectorised once
    mt = np.asarray(mid_terms, float).reshape(-1, 3)
    mid_keys = list(zip(np.round(mt[:, 0], -1).tolist(), np.round(mt[:, 1], 9).tolist(),
                        np.round(mt[:, 2], 12).tolist()))
    trans_cache: dict[tuple, tuple[Array, Array]] = {}
    steps: dict[float, tuple] = {}  # h -> (Qd, attitude base, its constant row, C6, rate coefficients)

    out = np.full((K, 16), np.nan)
    P_out = np.full((K, N_STATE, N_STATE), np.nan)
    nis = np.full(K, np.nan)
    nis_dof = np.zeros(K, dtype=np.int64)
    n_used = np.zeros(K, dtype=np.int64)
    status = np.empty(K, dtype=object)
    events: list[str] = []
    if eq55:
        events.append(f"mekf: rate model eq. 55 (lambda {float(s['rate_model_lambda']):g}, nominal inertia "
                      f"{'/'.join(f'{c:g}' for c in np.asarray(s['inertia_kgm2'], float).reshape(3))} kg m^2, "
                      f"{100 * float(s['inertia_rel_sigma']):g} % one-sigma): {s['rate_model_why']}")
    else:
        events.append(f"mekf: rate model random walk: {s['rate_model_why']}")
    if not lvlh:
        events.append("mekf: translational state in LVLH (eq. 14); p, v turned to the master frame with the "
                      "measurements' master attitude")
    n_rej = n_skip = 0
    t_now = float(init.t_s)
    diverged = False
    Phi = np.eye(N_STATE)
    h_last = -1.0
    n_bad = 0  # epochs in a row with at most half the usable points accepted
    nis_win: deque[tuple[float, int]] = deque()  # (NIS, dof) of the last lost_n updated epochs
    win_nis, win_dof = 0.0, 0  # their sums (kept exactly: re-summed when the window restarts)
    lost = False  # lost track and no GLSDC pose to restart from yet: NaN out
    n_reinit = n_lost_epochs = 0
    probation = 0  # after a re-initialisation: epochs with most points accepted still needed before "ok"
    xy_all = np.asarray(meas.xy_m, float)
    xy_rows = xy_all.reshape(K, 2 * N).tolist()
    rhs_full = np.empty((2 * N, N_STATE + 1))
    vis_all = ~np.isnan(xy_all.sum(axis=2))

    for k in range(K):
        if diverged:
            status[k] = "diverged: non-finite state"
            continue
        tk = float(t[k])
        if tk > t_now:
            n, h = _grid(t_now, tk, nominal)
            terms = [mid_terms[k]] if n == 1 else tr.terms_at(t_now + h * (np.arange(n) + 0.5))
            st = steps.get(h)
            if st is None:
                T9, base, C6 = _attitude_base(a_rate, h)
                e_full, c_full = _rate_coefficients(a_rate, h)
                e_half, c_half = _rate_coefficients(a_rate, 0.5 * h)
                Qh = process_noise(h, q_rate, 0.0 if eq55 else q_alpha, q_accel)
                if eq55:  # white noise on d: its own variance only (the chain terms are O(h |w|) smaller)
                    Qh[ALPHA, ALPHA] = q_alpha * h * np.eye(3)
                st = steps.setdefault(h, (Qh, T9, base, C6, e_full, c_full, e_half, c_half))
            Qd, T9, base, C6, e_full, c_full, e_half, c_half = st
            if h != h_last:
                Phi[0:9, 0:9] = T9
                h_last = h
            for i in range(n):
                key = mid_keys[k] + (h,) if n == 1 else None
                mats = trans_cache.get(key) if key is not None else None
                if mats is None:
                    mats = tr.matrices(x[10:13], terms[i], h, False)
                    if key is not None:
                        if len(trans_cache) > 256:  # an eccentric orbit: keys change along it
                            trans_cache.clear()
                        trans_cache[key] = mats
                Sm, Pt = mats
                if eq55:
                    w_mid, w_new = eq55_step(Phi, a_rate, x[7:10], x[4:7], h)
                else:
                    w_mid = e_half * x[4:7] + c_half * x[7:10]
                    w_new = e_full * x[4:7] + c_full * x[7:10]
                    Phi[0:3, 0:9] = _attitude_rows(w_mid.tolist(), h, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
                Phi[9:15, 9:15] = Pt
                x[0:4] = _qstep(x[0:4], w_mid, h)
                x[4:7] = w_new
                x[10:16] += Sm @ _eq14(x[10:16], terms[i], mu)
                P = Phi @ P @ Phi.T
                P += Qd
            t_now = tk
        xy = xy_all[k]
        vis = vis_all[k]
        notes: list[str] = []
        m = 0
        n_ok = 0
        post_bad = False
        n_vis = int(vis.sum())
        if n_vis:
            C = _dcm(x[0:4])
            Cm = None if lvlh else C_mst[k]
            p_m = x[10:13] if lvlh else Cm @ x[10:13]
            if not lvlh:
                B[3:6, 3:6] = C_mf @ Cm
            p_f = p_m @ C_fm
            d = X @ (C.T @ C_fm) + p_f
            ok = vis & (d[:, 2] > 0)
            n_ok = int(ok.sum())
            if n_ok:
                rows, pred = _image_jacobian(d, p_f.tolist(), f)
                H6 = np.array(rows) @ B
                PH = P[:, _I6] @ H6.T  # (15, 2N)
                S = H6 @ PH[_I6]
                S += R2N
                nul = [z - zp if z == z else 0.0 for z, zp in zip(xy_rows[k], pred)]  # z - h (eq. 4); 0 if missing
                nu = np.array(nul)
                # per-beacon gate on the 2x2 blocks (plain floats: a few beacons)
                Sl = S.tolist()
                d2 = []
                for j in range(N):
                    a, b, c = Sl[2 * j][2 * j], Sl[2 * j][2 * j + 1], Sl[2 * j + 1][2 * j + 1]
                    n0, n1 = nul[2 * j], nul[2 * j + 1]
                    d2.append((c * n0 * n0 - 2 * b * n0 * n1 + a * n1 * n1) / (a * c - b * b))
                acc = ok & (np.array(d2) <= gate)
                m = int(acc.sum())
                if m < n_ok:
                    for j in np.flatnonzero(ok & ~acc):
                        notes.append(f"outlier rejected: beacon {int(target.beacon_ids[j])}")
                        if n_rej < MAX_EVENT_LINES:
                            events.append(f"mekf: t = {tk:.2f} s beacon {int(target.beacon_ids[j])} rejected "
                                          f"(innovation chi2 = {d2[j]:.1f} > {gate:.1f})")
                        n_rej += 1
                if n_ok < n_vis:
                    for j in np.flatnonzero(vis & ~ok):
                        notes.append(f"not used: beacon {int(target.beacon_ids[j])} predicted behind the sensor")
                if m:
                    if m < N:
                        rows = np.flatnonzero(np.repeat(acc, 2))
                        H6, PH, nu = H6[rows], PH[:, rows], nu[rows]
                        S = S[np.ix_(rows, rows)]
                    rhs = rhs_full if m == N else np.empty((2 * m, N_STATE + 1))
                    rhs[:, :N_STATE] = PH.T
                    rhs[:, N_STATE] = nu
                    _, sol, info = dposv(S, rhs)
                    if info != 0:  # not positive definite (cannot happen with R > 0, but never silently)
                        sol = np.linalg.solve(S, rhs)
                    Kg = sol[:, :N_STATE].T  # P H^T S^-1 (15, 2m)
                    nis[k] = float(nu @ sol[:, N_STATE])
                    nis_dof[k] = 2 * m
                    dx = PH @ sol[:, N_STATE]
                    q0, p0 = x[0:4], x[10:13]  # views: x changes only after the iterations
                    it = 1
                    while it < iekf_max and math.sqrt(float(dx[0:3] @ dx[0:3])) > iekf_thr:  # IEKF about the iterate
                        it += 1
                        qi = _rotate(q0, dx[ATT])
                        Ci = _dcm(qi)
                        pi = p0 + dx[POS]
                        pf_i = (pi if lvlh else Cm @ pi) @ C_fm
                        di = X[acc] @ (Ci.T @ C_fm) + pf_i
                        if not np.all(di[:, 2] > 0):
                            break
                        rows, pred_i = _image_jacobian(di, pf_i.tolist(), f)
                        H6 = np.array(rows) @ B
                        PH = P[:, _I6] @ H6.T
                        S = H6 @ PH[_I6] + sig2 * np.eye(2 * m)
                        r = xy[acc].reshape(-1) - np.array(pred_i)
                        Kg = np.linalg.solve(S, PH.T).T
                        dx_new = Kg @ (r + H6 @ dx[_I6])
                        step = math.sqrt(float((dx_new[0:3] - dx[0:3]) @ (dx_new[0:3] - dx[0:3])))
                        dx = dx_new
                        if step < iekf_thr:
                            break
                    # Joseph form (I - K H) P (I - K H)^T + K R K^T = P - K H P for the gain K = P H^T S^-1 of
                    # this H (also after IEKF iterations: K and H belong together), symmetrised below
                    P = P - Kg @ PH.T
                    x[0:4] = _rotate(q0, dx[ATT])
                    x[4:16] += dx[3:15]
                    # the update's own fit: far outside the noise, the linearisation failed (a far start). Only
                    # after a large correction (the IEKF iterated): a small one is in the linear regime.
                    if it > 1:
                        pm_new = x[10:13] if lvlh else Cm @ x[10:13]
                        dp = (pm_new + X[acc] @ _dcm(x[0:4]).T) @ C_fm
                        r = xy[acc] - project(dp, f) if np.all(dp[:, 2] > 0) else np.full((m, 2), np.inf)
                        chi2_post = float(np.sum(r * r)) / sig2
                        limit = post_limit.get(m) or post_limit.setdefault(
                            m, float(chi2_dist.isf(gate_alpha, 2 * m)))
                        if not chi2_post <= limit:
                            post_bad = True
                            notes.append(f"suspect: post-fit chi2 = {chi2_post:.3g} for {2 * m} points")
        if n_ok:
            n_bad = n_bad + 1 if (2 * m <= n_ok or post_bad) else 0
        if m:
            nis_win.append((float(nis[k]), int(nis_dof[k])))
            win_nis += nis_win[-1][0]
            win_dof += nis_win[-1][1]
            if len(nis_win) > lost_n:
                a0, b0 = nis_win.popleft()
                win_nis -= a0
                win_dof -= b0
        nis_high = len(nis_win) == lost_n and win_nis > lost_nis * win_dof
        if lost or n_bad >= lost_n or nis_high:
            why = ("" if lost else f"at most half the points accepted for {n_bad} epochs" if n_bad >= lost_n
                   else f"NIS {win_nis / win_dof:.1f} per dof over "
                        f"{lost_n} epochs")
            pose = _glsdc_pose(target, xy) if n_vis >= 4 else None
            n_bad, nis_win, win_nis, win_dof = 0, deque(), 0.0, 0
            if pose is not None and isinstance(pose, tuple):
                x[0:4] = pose[0]
                x[10:13] = pose[1] if lvlh else C_mst[k].T @ pose[1]  # GLSDC solves in m
                P = P0.copy()  # attitude and position from the frame, the rest kept, every variance reset
                m = n_vis
                if n_reinit < MAX_EVENT_LINES:
                    events.append(f"mekf: t = {tk:.2f} s lost track ({why or 'no pose'}); re-initialised "
                                  "attitude and position from GLSDC, covariance reset to the initial one")
                n_reinit += 1
                lost = False
                probation = lost_n
                notes = ["lost track: re-initialised from GLSDC"]
            else:
                if not lost:
                    events.append(f"mekf: t = {tk:.2f} s lost track ({why}); no GLSDC pose to restart from: "
                                  f"{pose or 'fewer than 4 beacons'}")
                lost = True
                n_lost_epochs += 1
                why_not = str(pose).split(":")[0] if pose else "fewer than 4 beacons"
                status[k] = f"lost track: no GLSDC pose ({why_not}); check sigma_m"
                n_used[k] = 0
                if progress is not None and (k % 1024 == 0 or k == K - 1):
                    progress(k + 1, K)
                continue
        elif probation and n_ok:
            probation = probation - 1 if (2 * m > n_ok and not post_bad) else probation
            if probation:
                notes.append("re-acquiring after lost track")
        if m == 0:
            n_skip += 1
            notes.append("propagated: " + ("no beacons" if not n_vis else "no image point accepted"))
        P += P.T
        P *= 0.5
        n_used[k] = m
        if not math.isfinite(float(x.sum()) + float(P.sum())):
            diverged = True
            status[k] = "diverged: non-finite state"
            events.append(f"mekf: state not finite at t = {tk:.2f} s; stopped")
            continue
        status[k] = "; ".join(notes) if notes else "ok"
        out[k] = x
        P_out[k] = P
        if progress is not None and (k % 1024 == 0 or k == K - 1):
            progress(k + 1, K)
    if n_reinit:
        events.append(f"mekf: lost track and re-initialised from GLSDC {n_reinit} times")
    if n_lost_epochs:
        events.append(f"mekf: {n_lost_epochs} of {K} epochs lost track without a GLSDC pose (NaN)")
    if n_skip:
        events.append(f"mekf: {n_skip} of {K} epochs without an update (propagated only)")
    if n_rej:
        events.append(f"mekf: {n_rej} image points rejected by the innovation gate")
    p_out, v_out = out[:, 10:13], out[:, 13:16]
    if not lvlh:  # to master components: p^m = C p^L, v^m = C v^L - w x p^m, and the covariance likewise
        p_out, v_out = frames.lvlh_to_master(q_mst, w_mst, p_out, v_out)
        P_out = frames.lvlh_to_master_covariance(q_mst, w_mst, P_out, at=POS.start)
    sd = np.sqrt(np.maximum(np.diagonal(P_out, axis1=1, axis2=2), 0.0))
    est = Estimates(
        t_s=t, q=out[:, 0:4], p_m=p_out, v_mps=v_out, w_radps=out[:, 4:7],
        sig_att_deg=np.degrees(sd[:, ATT]), sig_p_m=sd[:, POS], sig_v_mps=sd[:, VEL], sig_w_radps=sd[:, RATE],
        n_beacons=n_used, status=np.asarray(status, dtype=str), events=tuple(events), estimator="mekf",
    )
    alpha = out[:, 7:10] * out[:, 4:7] if eq55 else out[:, 7:10]  # eq55: alpha = d w
    return MekfResult(estimates=est, P=P_out, alpha=alpha, nis=nis, nis_dof=nis_dof,
                      rate_model=str(s["rate_model"]), rate_matrix=a_rate)


def _image_jacobian(d: Array, p_f: Array, f: float) -> tuple[list[list[float]], list[float]]:
    """(rows of the Jacobian (2n,6) wrt [C_m^f phi, C_m^f p] in focal components, predicted image points (2n,))
    for one epoch's focal vectors d (n,3) and C_m^f p: the formulas of
    :func:`visnav_lab.nav.measurement.jacobian_focal` for n beacons in plain floats (a few beacons: numpy's
    per-call cost would dominate). w_f = d - C_m^f p = C_m^f C X_j; s = -f/d3, u = d1/d3, v = d2/d3."""
    rows: list[list[float]] = []
    pred: list[float] = []
    pf1, pf2, pf3 = p_f
    for d1, d2, d3 in d.tolist():
        s = -f / d3
        su, sv = s * d1 / d3, s * d2 / d3
        w1, w2, w3 = d1 - pf1, d2 - pf2, d3 - pf3
        rows.append([su * w2, -su * w1 - s * w3, s * w2, s, 0.0, -su])
        rows.append([s * w3 + sv * w2, -sv * w1, -s * w1, 0.0, s, -sv])
        pred.append(s * d1)
        pred.append(s * d2)
    return rows, pred


def estimate(target: Target, meas: Measurements, init: State | None = None,
             settings: Mapping[str, Any] | None = None,
             progress: Callable[[int, int], None] | None = None) -> Estimates:
    """The "mekf" estimator (NAV_API.md)."""
    return run(target, meas, init, settings, progress).estimates
