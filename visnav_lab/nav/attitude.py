"""Relative attitude kinematics and rate models (paper eqs. 10-13 and 52-55).

Convention (NAV_API.md): q = [rho, q4] of C_s^m and w = omega_sm^m, the angular velocity of the master
frame relative to the secondary frame in master components, so that

    dC_s^m/dt = -[w x] C_s^m   (eq. 12b)   and   dq/dt = 1/2 Xi(q) w = 1/2 Omega(w) q   (eq. 13).

If the master turns at omega_m (master components) and the secondary at omega_s (secondary components),
both relative to inertial space, then w = omega_m - C_s^m omega_s (:func:`relative_rate`).

Rate models: the paper's simulation uses eq. 55, w' = lambda I_s^-1 w (lambda = 0.02, I_s of eq. 52),
whose solution is w(t) = expm(lambda I_s^-1 t) w0; the physical alternative is Euler's equations with
torques for each body, I omega' + omega x I omega = tau (inertias of eqs. 52-53).
Eq. 55 grows |w| exponentially; :func:`eq55_log_growth` bounds it (scenario check, EQ55_MAX_GROWTH).

The master's own attitude relative to its LVLH frame L (scenario ``[master] attitude = "track"``):
:func:`track_attitude` turns the master so the sensor boresight points along a predicted line of sight,
giving C_L^m and its rate (master relative to L, master components, dC_L^m/dt = -[w x] C_L^m) in closed form.
No I/O.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav_lab.nav.rotations import dcm_to_quat, omega_matrix, quat_normalize, quat_to_dcm, xi
from visnav_lab.nav.types import Target

Array = NDArray[np.float64]


def quaternion_rate(q: ArrayLike, w: ArrayLike) -> Array:
    """Eq. 13: dq/dt = 1/2 Xi(q) w, (...,4)."""
    return 0.5 * np.einsum("...ij,...j->...i", xi(q), np.asarray(w, float))


def propagate_quaternion(q: ArrayLike, w: ArrayLike, dt: ArrayLike) -> Array:
    """Exact solution of eq. 13 over ``dt`` for a constant ``w`` (rad/s), normalised (...,4).

    q(t + dt) = [cos(|w| dt/2) I + sin(|w| dt/2)/|w| Omega(w)] q(t), since Omega(w)^2 = -|w|^2 I.
    """
    q = np.asarray(q, float)
    w = np.asarray(w, float)
    dt = np.asarray(dt, float)
    wn = np.linalg.norm(w, axis=-1)
    half = 0.5 * wn * dt
    c = np.cos(half)
    s_over_w = 0.5 * dt * np.sinc(half / np.pi)  # sin(|w| dt/2)/|w|, finite at w = 0
    out = c[..., None] * q + s_over_w[..., None] * np.einsum("...ij,...j->...i", omega_matrix(w), q)
    return quat_normalize(out)


def relative_rate(omega_m: ArrayLike, omega_s: ArrayLike, q: ArrayLike) -> Array:
    """w = omega_sm^m = omega_m^m - C_s^m omega_s^s from the two bodies' inertial rates (...,3)."""
    return np.asarray(omega_m, float) - np.einsum("...ij,...j->...i", quat_to_dcm(q), np.asarray(omega_s, float))


# --- rate models ---------------------------------------------------------------------------------------------

def eq55_matrix(inertia: ArrayLike, lam: float = 0.02) -> Array:
    """A = lambda I^-1 (3,3) of eq. 55, w' = A w."""
    return lam * np.linalg.inv(np.asarray(inertia, float))


def eq55_rate(w: ArrayLike, inertia: ArrayLike, lam: float = 0.02) -> Array:
    """Eq. 55: w' = lambda I^-1 w (...,3)."""
    return np.einsum("ij,...j->...i", eq55_matrix(inertia, lam), np.asarray(w, float))


def eq55_solution(w0: ArrayLike, inertia: ArrayLike, lam: float, t: ArrayLike) -> Array:
    """Exact solution of eq. 55 at times ``t``: w(t) = expm(lambda I^-1 t) w0, (K,3)."""
    A = eq55_matrix(inertia, lam)
    vals, vecs = np.linalg.eig(A)
    coef = np.linalg.solve(vecs, np.asarray(w0, float))
    t = np.atleast_1d(np.asarray(t, float))
    return np.real(np.exp(np.outer(t, vals)) * coef @ vecs.T)


def euler_rate(omega: ArrayLike, inertia: ArrayLike, torque: ArrayLike | None = None) -> Array:
    """Euler's equations: omega' = I^-1 (tau - omega x I omega), body components (...,3)."""
    I = np.asarray(inertia, float)
    om = np.asarray(omega, float)
    h = np.einsum("ij,...j->...i", I, om)
    rhs = -np.cross(om, h)
    if torque is not None:
        rhs = rhs + np.asarray(torque, float)
    return np.einsum("ij,...j->...i", np.linalg.inv(I), rhs)


def target_rate_model(target: Target | None) -> tuple[Any, float | None]:
    """(model, lambda) of the secondary's rate model as the target's ``[attitude]`` table states it (the
    scenario's ``model``, ``lambda``: written by ``simulate``, checked by :mod:`visnav_lab.case.target` on
    reading; ``Target.settings["attitude"]``): (None, None) without a target, without the table or when it names
    no model (real data: not known); lambda None unless the model is "eq55" and the table gives one.
    ValueError for an eq55 lambda that is not a finite number >= 0 (a target built in code)."""
    att = (target.settings or {}).get("attitude") if target is not None else None
    if not isinstance(att, Mapping) or "model" not in att:
        return None, None
    model = att["model"]
    if model != "eq55" or "lambda" not in att:
        return model, None
    lam = att["lambda"]
    if isinstance(lam, bool) or not isinstance(lam, (int, float)) or not math.isfinite(lam) or lam < 0:
        raise ValueError(f"target [attitude] lambda must be a number >= 0, got {lam!r}")
    return model, float(lam)


# --- integration ---------------------------------------------------------------------------------------------

EQ55_MAX_GROWTH = 100.0
"""Largest growth of |w| that eq. 55 may produce over a run (scenario check; the model is exponential)."""


def eq55_log_growth(inertia: ArrayLike, lam: float, duration_s: float) -> float:
    """ln of the largest factor by which eq. 55 can grow |w| over ``duration_s``: the largest real part of
    the eigenvalues of lambda I^-1 times the duration (0 for lambda <= 0: no growth)."""
    ev = np.linalg.eigvals(eq55_matrix(inertia, lam))
    return max(0.0, float(np.max(ev.real)) * float(duration_s))


def magnus_steps(w_of_t: Callable[[Array], Array], t0: Array, h: Array) -> Array:
    """Rotation vectors (S,3) of the 4th-order Magnus step of eq. 13 over [t0, t0 + h] (vectorised):
    phi = h/2 (w1 + w2) + sqrt(3)/12 h^2 (w1 x w2), w1, w2 at the two Gauss points, so that
    q(t0 + h) = exp(1/2 Omega(phi)) q(t0) to O(h^5) (uses [Omega(a), Omega(b)] = -2 Omega(a x b))."""
    c = np.sqrt(3.0) / 6.0
    w1 = np.asarray(w_of_t(t0 + (0.5 - c) * h), float)
    w2 = np.asarray(w_of_t(t0 + (0.5 + c) * h), float)
    hh = h[:, None]
    return 0.5 * hh * (w1 + w2) + np.sqrt(3.0) / 12.0 * hh**2 * np.cross(w1, w2)


def integrate_rate(q0: ArrayLike, w_of_t: Callable[[Array], Array], t: ArrayLike,
                   max_step_s: float = 0.25) -> Array:
    """Eq. 13 for a known rate history w(t) (vectorised callable: times (S,) -> (S,3)), from q0 at t[0]:
    4th-order Magnus steps of at most ``max_step_s`` between the requested times, each applied exactly
    (:func:`propagate_quaternion`'s closed form), in one linear pass.  Returns q (K,4), normalised."""
    t = np.atleast_1d(np.asarray(t, float))
    if t.ndim != 1 or np.any(np.diff(t) < 0):
        raise ValueError("t must be increasing")
    gaps = np.diff(t)
    n_sub = np.maximum(1, np.ceil(gaps / max_step_s - 1e-9).astype(np.int64))
    owner = np.repeat(np.arange(len(gaps)), n_sub)            # interval of each substep
    first = np.concatenate([[0], np.cumsum(n_sub)[:-1]])
    j = np.arange(owner.size) - first[owner]
    h = gaps[owner] / n_sub[owner]
    phi = magnus_steps(w_of_t, t[:-1][owner] + j * h, h)
    M = _step_matrices(phi)                                    # (S,4,4): q+ = M q
    q = quat_normalize(np.asarray(q0, float)).tolist()
    out = np.empty((len(t), 4))
    out[0] = q
    ends = np.cumsum(n_sub) - 1
    k = 0
    Ml = M.reshape(-1, 16).tolist()
    for s, m in enumerate(Ml):
        a, b, c, d = q
        q = [m[0] * a + m[1] * b + m[2] * c + m[3] * d, m[4] * a + m[5] * b + m[6] * c + m[7] * d,
             m[8] * a + m[9] * b + m[10] * c + m[11] * d, m[12] * a + m[13] * b + m[14] * c + m[15] * d]
        if s == ends[k]:
            n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]) ** 0.5
            q = [x / n for x in q]
            k += 1
            out[k] = q
    return out


def _step_matrices(phi: Array) -> Array:
    """exp(1/2 Omega(phi)) = cos(|phi|/2) I + sin(|phi|/2)/|phi| Omega(phi), (S,4,4)."""
    ang = np.linalg.norm(phi, axis=-1)
    c = np.cos(0.5 * ang)
    s_over = 0.5 * np.sinc(0.5 * ang / np.pi)
    return c[:, None, None] * np.eye(4) + s_over[:, None, None] * omega_matrix(phi)


def integrate_eq55(q0: ArrayLike, w0: ArrayLike, t: ArrayLike, inertia: ArrayLike, lam: float = 0.02, *,
                   max_step_s: float = 0.25) -> tuple[Array, Array]:
    """Attitude truth of the paper's simulation: w(t) = expm(lambda I^-1 t) w0 (eq. 55, closed form) and q
    from eq. 13 by exact-per-step 4th-order Magnus propagation (:func:`integrate_rate`), linear in time.

    ``t`` increasing from 0 (the epoch of q0, w0).  Returns q (K,4) normalised, w (K,3).
    """
    t = np.atleast_1d(np.asarray(t, float))
    q = integrate_rate(q0, lambda tt: eq55_solution(w0, inertia, lam, tt), t, max_step_s)
    return q, eq55_solution(w0, inertia, lam, t)


def integrate_euler(q0: ArrayLike, omega_s0: ArrayLike, t: ArrayLike, inertia_s: ArrayLike,
                    omega_m: Callable[[float], Array] | None = None, *, inertia_m: ArrayLike | None = None,
                    omega_m0: ArrayLike | None = None, torque_s: Callable[[float], Array] | ArrayLike | None = None,
                    torque_m: Callable[[float], Array] | ArrayLike | None = None, rtol: float = 1e-12,
                    atol: float = 1e-13) -> tuple[Array, Array, Array, Array]:
    """Relative attitude from each body's Euler equations with torques (eqs. 52-53 give the inertias).

    The secondary always follows Euler's equations (``inertia_s``, ``torque_s`` in s components).  The
    master either turns as prescribed (``omega_m(t)``, master components, e.g. the LVLH rate [0, 0, n]) or
    follows its own Euler equations (``inertia_m``, ``omega_m0``, ``torque_m``).  Torques are constant
    vectors or functions of t.  Returns q (K,4), w = omega_sm^m (K,3), omega_m (K,3), omega_s (K,3).
    """
    from scipy.integrate import solve_ivp

    t = np.atleast_1d(np.asarray(t, float))
    free_master = omega_m is None
    if free_master and (inertia_m is None or omega_m0 is None):
        raise ValueError("give omega_m(t), or inertia_m and omega_m0 for a free master")

    def tau(src, tt):
        if src is None:
            return None
        return np.asarray(src(tt) if callable(src) else src, float)

    def rhs(tt: float, y: Array) -> Array:
        q, om_s = y[:4], y[4:7]
        om_m = y[7:10] if free_master else np.asarray(omega_m(tt), float)
        w = relative_rate(om_m, om_s, q)
        out = [quaternion_rate(q, w), euler_rate(om_s, inertia_s, tau(torque_s, tt))]
        if free_master:
            out.append(euler_rate(om_m, inertia_m, tau(torque_m, tt)))
        return np.concatenate(out)

    y0 = [quat_normalize(q0), np.asarray(omega_s0, float)]
    if free_master:
        y0.append(np.asarray(omega_m0, float))
    sol = solve_ivp(rhs, (0.0, max(float(t[-1]), 1e-12)), np.concatenate(y0), method="DOP853", t_eval=t,
                    rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"attitude integration failed: {sol.message}")
    q = quat_normalize(sol.y[:4].T)
    om_s = sol.y[4:7].T
    om_m = sol.y[7:10].T if free_master else np.stack([np.asarray(omega_m(tt), float) for tt in t])
    return q, relative_rate(om_m, om_s, q), om_m, om_s


TRACK_MIN_NORMAL_ANGLE_DEG = 10.0
"""The tracking roll rule (focal x perpendicular to the orbit normal) is singular along the normal: a
predicted line of sight closer than this to +-z_L is refused."""


def track_attitude(p_l: ArrayLike, v_l: ArrayLike, C_focal_to_master: ArrayLike,
                   t_s: ArrayLike | None = None) -> tuple[Array, Array]:
    """The master attitude that points the boresight at ``p_l`` (LVLH components, (K,3); ``v_l`` = dp/dt
    seen in L): (q (K,4) of C_L^m, w (K,3) master relative to L in master components).

    Focal axes in L: z_f = u = p/|p| (the boresight on the line of sight), x_f = (z_L x u)/|z_L x u|
    (perpendicular to the orbit normal z_L), y_f = u x x_f (so y_f has a positive z_L component).  Then
    C_f^L = [x_f y_f z_f] =: T and C_L^m = C_f^m T^T.  Rate: dT/dt = T [w_f x], so w_f = [z.dy, x.dz, y.dx]
    = [-y.du, x.du, y.da / |a|] with a = z_L x u, and w = C_f^m w_f (exact, no differencing).  The quaternion
    is kept continuous in sign.  ValueError if u comes within TRACK_MIN_NORMAL_ANGLE_DEG of +-z_L (naming
    the time, from ``t_s`` if given, else the sample).
    """
    p = np.atleast_2d(np.asarray(p_l, float))
    v = np.atleast_2d(np.asarray(v_l, float))
    c_fm = np.asarray(C_focal_to_master, float)
    r = np.linalg.norm(p, axis=-1, keepdims=True)
    u = p / r
    du = (v - u * np.sum(u * v, axis=-1, keepdims=True)) / r
    a = np.stack([-u[:, 1], u[:, 0], np.zeros(len(u))], axis=-1)  # z_L x u
    s = np.linalg.norm(a, axis=-1, keepdims=True)
    worst = int(np.argmin(s[:, 0]))
    if s[worst, 0] < np.sin(np.radians(TRACK_MIN_NORMAL_ANGLE_DEG)):
        when = f"at t = {float(np.asarray(t_s, float).reshape(-1)[worst]):g} s" if t_s is not None else f"(sample {worst})"
        raise ValueError(f"the predicted line of sight {when} is "
                         f"{np.degrees(np.arcsin(min(1.0, s[worst, 0]))):.3g} deg from the orbit normal, closer than "
                         f"{TRACK_MIN_NORMAL_ANGLE_DEG:g} deg: the tracking roll rule (focal x perpendicular to the "
                         "orbit normal) is singular there")
    x = a / s
    y = np.cross(u, x)
    da = np.stack([-du[:, 1], du[:, 0], np.zeros(len(u))], axis=-1)
    w_f = np.stack([-np.sum(y * du, -1), np.sum(x * du, -1), np.sum(y * da, -1) / s[:, 0]], axis=-1)
    T = np.stack([x, y, u], axis=-1)  # columns: focal axes in L components
    c_lm = np.einsum("ij,kjl->kil", c_fm, np.swapaxes(T, -1, -2))
    q = continuous_sign(dcm_to_quat(c_lm))
    return q, w_f @ c_fm.T


def continuous_sign(q: ArrayLike) -> Array:
    """Quaternions (K,4) with signs flipped so that consecutive ones have a positive dot product."""
    q = np.array(q, float)
    if len(q) > 1:
        flip = np.sum(q[1:] * q[:-1], axis=-1) < 0
        sign = np.concatenate([[1.0], np.where(np.cumsum(flip) % 2 == 1, -1.0, 1.0)])
        q *= sign[:, None]
    return q
