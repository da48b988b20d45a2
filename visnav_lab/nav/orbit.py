"""Two-body orbits and the relative motion of the secondary in the master's LVLH frame (paper eq. 14).

Frames: inertial (ECI) and the master's LVLH frame m: x radial outward (along R_m), z along the orbit
normal (R_m x V_m), y = z x x (along-track for a circular orbit).  The LVLH frame turns about its z axis
with omega = |R x V| / R^2 and omega-dot = -2 omega Rdot / R (exact for a Keplerian master, eccentric too).

Eq. 14 (derived here; the paper's printed denominators are garbled): with r the secondary relative to the
master in m components,

    r'' = -mu [(R + r)/|R + r|^3 - R/|R|^3] - omega_dot x r - 2 omega x r' - omega x (omega x r) + Delta a,

R = [R_m, 0, 0] and omega = [0, 0, omega].  The gravity difference is written without the cancellation of
two large numbers by Battin's f(q) (An Introduction to the Mathematics and Methods of Astrodynamics, 1987,
sec. 8.4): q = r.(r + 2R)/|R|^2, f(q) = q (3 + 3q + q^2)/(1 + (1 + q)^(3/2)) = (1 + q)^(3/2) - 1 and

    -mu [(R + r)/|R + r|^3 - R/|R|^3] = -mu (r - f(q) R) / |R + r|^3.

Two-body propagation is the closed-form Kepler solution (Lagrange f and g with the eccentric-anomaly
difference solved by Newton's method to machine precision; elliptic orbits), so it needs no integrator
tolerance.  ``relative_propagate`` integrates eq. 14 with scipy's DOP853 (rtol 1e-12 by default).
The Clohessy-Wiltshire solution (circular master, linearised eq. 14) is the linear reference.
No I/O.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav_lab.nav.types import OrbitElements

Array = NDArray[np.float64]

MU_EARTH = 3.986004418e14
"""Earth's gravitational parameter, m^3/s^2 (WGS-84 / EGM-96)."""


# --- elements <-> state -------------------------------------------------------------------------------------

def solve_kepler(M: ArrayLike, e: float) -> Array:
    """Eccentric anomaly E (rad) with E - e sin E = M, by Newton's method to machine precision."""
    M = np.asarray(M, float)
    if not 0.0 <= e < 1.0:
        raise ValueError(f"e: elliptic orbits only (0 <= e < 1), got {e!r}")
    Mw = np.remainder(M + np.pi, 2 * np.pi) - np.pi
    E = Mw + e * np.sin(Mw) if e < 0.8 else np.where(Mw >= 0, np.pi, -np.pi) + 0 * Mw  # Newton start
    for _ in range(50):
        dE = (E - e * np.sin(E) - Mw) / (1.0 - e * np.cos(E))
        E = E - dE
        if np.all(np.abs(dE) < 1e-15):
            break
    return E + (M - Mw)


def _perifocal_to_eci(i: float, raan: float, argp: float) -> Array:
    ci, si = np.cos(i), np.sin(i)
    cO, sO = np.cos(raan), np.sin(raan)
    cw, sw = np.cos(argp), np.sin(argp)
    return np.array([
        [cO * cw - sO * sw * ci, -cO * sw - sO * cw * ci, sO * si],
        [sO * cw + cO * sw * ci, -sO * sw + cO * cw * ci, -cO * si],
        [sw * si, cw * si, ci],
    ])


def elements_to_state(el: OrbitElements) -> tuple[Array, Array]:
    """Inertial position (m) and velocity (m/s) of the elements at their epoch."""
    if el.a_m <= 0 or el.mu <= 0:
        raise ValueError("a_m and mu must be > 0")
    E = float(solve_kepler(np.radians(el.M_deg), el.e))
    a, e = el.a_m, el.e
    b = a * np.sqrt(1 - e * e)
    n = np.sqrt(el.mu / a**3)
    r_pf = np.array([a * (np.cos(E) - e), b * np.sin(E), 0.0])
    Edot = n / (1 - e * np.cos(E))
    v_pf = np.array([-a * np.sin(E) * Edot, b * np.cos(E) * Edot, 0.0])
    Q = _perifocal_to_eci(np.radians(el.i_deg), np.radians(el.raan_deg), np.radians(el.argp_deg))
    return Q @ r_pf, Q @ v_pf


def state_to_elements(r: ArrayLike, v: ArrayLike, mu: float = MU_EARTH) -> OrbitElements:
    """Keplerian elements of an inertial state (elliptic).  For e = 0 the perigee is put at the node
    (argp = 0) and for i = 0 the node on the x axis (raan = 0), so the round trip is still exact."""
    r = np.asarray(r, float)
    v = np.asarray(v, float)
    rn, v2 = np.linalg.norm(r), float(v @ v)
    h = np.cross(r, v)
    hn = np.linalg.norm(h)
    energy = v2 / 2 - mu / rn
    if energy >= 0:
        raise ValueError("state is not on an elliptic orbit (energy >= 0)")
    a = -mu / (2 * energy)
    e_vec = np.cross(v, h) / mu - r / rn
    e = float(np.linalg.norm(e_vec))
    i = float(np.arccos(np.clip(h[2] / hn, -1, 1)))
    node = np.cross([0.0, 0.0, 1.0], h)
    nn = np.linalg.norm(node)
    tol = 1e-11
    if nn < tol * hn:
        node_dir = np.array([1.0, 0.0, 0.0])
        raan = 0.0
    else:
        node_dir = node / nn
        raan = float(np.arctan2(node_dir[1], node_dir[0]))
    h_hat = h / hn
    perp = np.cross(h_hat, node_dir)  # 90 deg ahead of the node in the orbit plane
    if e < tol:
        argp = 0.0
        p_dir = node_dir
        e = 0.0
    else:
        argp = float(np.arctan2(e_vec @ perp, e_vec @ node_dir))
        p_dir = e_vec / e
    q_dir = np.cross(h_hat, p_dir)
    nu = float(np.arctan2(r @ q_dir, r @ p_dir))
    E = 2 * np.arctan2(np.sqrt(1 - e) * np.sin(nu / 2), np.sqrt(1 + e) * np.cos(nu / 2))
    M = E - e * np.sin(E)
    return OrbitElements(mu=mu, a_m=float(a), e=e, i_deg=float(np.degrees(i)),
                         raan_deg=float(np.degrees(raan) % 360.0), argp_deg=float(np.degrees(argp) % 360.0),
                         M_deg=float(np.degrees(M) % 360.0))


def period(a_m: float, mu: float = MU_EARTH) -> float:
    """Orbital period 2 pi sqrt(a^3/mu), s."""
    return float(2 * np.pi * np.sqrt(a_m**3 / mu))


# --- two-body propagation -----------------------------------------------------------------------------------

def propagate_two_body(r0: ArrayLike, v0: ArrayLike, t: ArrayLike, mu: float = MU_EARTH) -> tuple[Array, Array]:
    """Inertial states at times ``t`` (s after the state's epoch): (K,3) positions and velocities.

    Closed-form Kepler solution (Battin sec. 4.4): the eccentric-anomaly change dE solves
    n t = dE + sigma0/sqrt(a) (1 - cos dE) - (1 - r0/a) sin dE, then Lagrange's f, g, fdot, gdot.
    Nonsingular for circular orbits; elliptic only.
    """
    r0 = np.asarray(r0, float)
    v0 = np.asarray(v0, float)
    t = np.atleast_1d(np.asarray(t, float))
    rn0 = float(np.linalg.norm(r0))
    a = 1.0 / (2.0 / rn0 - float(v0 @ v0) / mu)
    if a <= 0:
        raise ValueError("state is not on an elliptic orbit (energy >= 0)")
    n = np.sqrt(mu / a**3)
    sig0 = float(r0 @ v0) / np.sqrt(mu)
    sa = np.sqrt(a)
    c1 = sig0 / sa          # e sin E0
    c2 = 1.0 - rn0 / a      # e cos E0
    Mt = n * t
    # Kepler's equation in dE: dE - c2 sin dE + c1 (1 - cos dE) = n t; with e sin(E0 + dE) etc.
    e = np.hypot(c1, c2)
    E0 = np.arctan2(c1, c2) if e > 0 else 0.0
    M0 = E0 - e * np.sin(E0)
    dE = solve_kepler(M0 + Mt, e) - E0
    for _ in range(3):  # polish in the dE form itself (removes rounding of M0 + Mt)
        F = dE - c2 * np.sin(dE) + c1 * (1 - np.cos(dE)) - Mt
        dF = 1 - c2 * np.cos(dE) + c1 * np.sin(dE)
        dE = dE - F / dF
    s, c = np.sin(dE), np.cos(dE)
    r = a + (rn0 - a) * c + sig0 * sa * s
    f = 1 - a / rn0 * (1 - c)
    g = t + (s - dE) / n
    fdot = -np.sqrt(mu * a) / (r * rn0) * s
    gdot = 1 - a / r * (1 - c)
    pos = f[:, None] * r0 + g[:, None] * v0
    vel = fdot[:, None] * r0 + gdot[:, None] * v0
    return pos, vel


def propagate_elements(el: OrbitElements, t: ArrayLike) -> tuple[Array, Array]:
    """Inertial states (K,3), (K,3) of the orbit ``el`` at times ``t`` after its epoch."""
    r0, v0 = elements_to_state(el)
    return propagate_two_body(r0, v0, t, el.mu)


# --- LVLH ---------------------------------------------------------------------------------------------------

def lvlh_dcm(r: ArrayLike, v: ArrayLike) -> Array:
    """C from inertial to LVLH components (...,3,3): rows x = r/|r|, y = z x x, z = h/|h|."""
    r = np.asarray(r, float)
    v = np.asarray(v, float)
    x = r / np.linalg.norm(r, axis=-1, keepdims=True)
    h = np.cross(r, v)
    z = h / np.linalg.norm(h, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-2)


def lvlh_rates(r_or_el: ArrayLike | OrbitElements, v: ArrayLike | None = None,
               t: ArrayLike = 0.0) -> tuple[Array, Array, Array]:
    """The three master-orbit parameters eq. 14 needs: R_m (m), omega (rad/s), omega_dot (rad/s^2).

    Either ``lvlh_rates(r, v)`` for inertial states (...,3), or ``lvlh_rates(elements, t=t)`` at times t.
    omega = |r x v|/|r|^2 (the LVLH frame turns about its z axis), omega_dot = -2 omega (r.v)/|r|^2.
    """
    if isinstance(r_or_el, OrbitElements):
        r, v = propagate_elements(r_or_el, t)
        if np.ndim(t) == 0:
            r, v = r[0], v[0]
    else:
        r = np.asarray(r_or_el, float)
        v = np.asarray(v, float)
    R2 = np.einsum("...i,...i->...", r, r)
    h = np.linalg.norm(np.cross(r, v), axis=-1)
    omega = h / R2
    omega_dot = -2.0 * omega * np.einsum("...i,...i->...", r, v) / R2
    return np.sqrt(R2), omega, omega_dot


def inertial_to_lvlh(r_m: ArrayLike, v_m: ArrayLike, r_s: ArrayLike, v_s: ArrayLike) -> tuple[Array, Array]:
    """The secondary relative to the master in the master's LVLH frame: p = C (r_s - r_m) and
    v = dp/dt seen in LVLH = C (v_s - v_m) - omega x p."""
    C = lvlh_dcm(r_m, v_m)
    _, omega, _ = lvlh_rates(r_m, v_m)
    dr = np.asarray(r_s, float) - np.asarray(r_m, float)
    dv = np.asarray(v_s, float) - np.asarray(v_m, float)
    p = np.einsum("...ij,...j->...i", C, dr)
    w = np.zeros_like(p)
    w[..., 2] = omega
    vel = np.einsum("...ij,...j->...i", C, dv) - np.cross(w, p)
    return p, vel


def lvlh_to_inertial(r_m: ArrayLike, v_m: ArrayLike, p: ArrayLike, v_rel: ArrayLike) -> tuple[Array, Array]:
    """Inverse of :func:`inertial_to_lvlh`: the secondary's inertial state."""
    C = lvlh_dcm(r_m, v_m)
    _, omega, _ = lvlh_rates(r_m, v_m)
    p = np.asarray(p, float)
    w = np.zeros_like(p)
    w[..., 2] = omega
    CT = np.swapaxes(C, -1, -2)
    r_s = np.asarray(r_m, float) + np.einsum("...ij,...j->...i", CT, p)
    v_s = np.asarray(v_m, float) + np.einsum("...ij,...j->...i", CT, np.asarray(v_rel, float) + np.cross(w, p))
    return r_s, v_s


# --- eq. 14 ------------------------------------------------------------------------------------------------

def battin_f(q: ArrayLike) -> Array:
    """Battin's f(q) = q (3 + 3q + q^2)/(1 + (1 + q)^(3/2)) = (1 + q)^(3/2) - 1, without cancellation."""
    q = np.asarray(q)
    return q * (3 + 3 * q + q * q) / (1 + (1 + q) ** 1.5)


def _master_radius(r_rel: ArrayLike, R_m: ArrayLike) -> tuple[Array, Array, Array]:
    """(r, R, R vector [R, 0, 0] in LVLH, shaped like r) for the gravity difference of eq. 14."""
    r = np.asarray(r_rel)
    R = np.asarray(R_m, dtype=r.dtype if r.dtype.kind == "f" else float)
    Rv = np.zeros_like(r)
    Rv[..., 0] = R
    return r, R, Rv


def gravity_difference(r_rel: ArrayLike, R_m: ArrayLike, mu: float = MU_EARTH) -> Array:
    """-mu [(R + r)/|R + r|^3 - R/|R|^3] with R = [R_m, 0, 0], in Battin's form (...,3)."""
    r, R, Rv = _master_radius(r_rel, R_m)
    q = np.einsum("...i,...i->...", r, r + 2 * Rv) / (R * R)
    d3 = (R * R * (1 + q)) ** 1.5
    return -mu * (r - battin_f(q)[..., None] * Rv) / d3[..., None]


def gravity_difference_naive(r_rel: ArrayLike, R_m: ArrayLike, mu: float = MU_EARTH) -> Array:
    """The same difference as printed in eq. 14 (two large, nearly equal terms): for comparison only."""
    r, R, Rv = _master_radius(r_rel, R_m)
    Rs = Rv + r
    ns = np.sqrt(np.einsum("...i,...i->...", Rs, Rs))
    return -mu * (Rs / ns[..., None] ** 3 - Rv / (R ** 3)[..., None])


def relative_accel(r_rel: ArrayLike, v_rel: ArrayLike, R_m: ArrayLike, omega: ArrayLike, omega_dot: ArrayLike,
                   mu: float = MU_EARTH, delta_a: ArrayLike | None = None) -> Array:
    """Right-hand side f(r, v) of eq. 14 in the master's LVLH frame (Battin form), vectorised (...,3).

    r'' = g(r) - omega_dot [-y, x, 0] - omega [-2 y' - omega x, 2 x' - omega y, 0] + Delta a.
    """
    r = np.asarray(r_rel, float)
    v = np.asarray(v_rel, float)
    w = np.asarray(omega, float)[..., None]
    wd = np.asarray(omega_dot, float)[..., None]
    x, y = r[..., 0:1], r[..., 1:2]
    xd, yd = v[..., 0:1], v[..., 1:2]
    zero = np.zeros_like(x)
    acc = gravity_difference(r, R_m, mu)
    acc = acc - wd * np.concatenate([-y, x, zero], -1)
    acc = acc - w * np.concatenate([-2 * yd - w * x, 2 * xd - w * y, zero], -1)
    if delta_a is not None:
        acc = acc + np.asarray(delta_a, float)
    return acc


def relative_solution(p0: ArrayLike, v0: ArrayLike, t_end: float, master: OrbitElements, *,
                      rtol: float = 1e-12, atol: float = 1e-12,
                      delta_a: Callable[[float, Array, Array], Array] | None = None
                      ) -> Callable[[ArrayLike], tuple[Array, Array]]:
    """Integrate eq. 14 (Battin form) once from (p0, v0) at t = 0 (the master's element epoch) to ``t_end``
    and return ``state(t) -> (p (K,3), v (K,3))`` at any times in [0, t_end] (DOP853's dense output: the
    same values ``solve_ivp`` gives at ``t_eval``).

    R_m, omega, omega_dot come from the master's own Kepler orbit at each instant.
    ``delta_a(t, r, v)``: an extra relative acceleration (m/s^2), e.g. a control.
    """
    from scipy.integrate import solve_ivp

    r0m, v0m = elements_to_state(master)
    mu = master.mu
    y0 = np.concatenate([np.asarray(p0, float), np.asarray(v0, float)])

    def rhs(tt: float, y: Array) -> Array:
        rm, vm = propagate_two_body(r0m, v0m, tt, mu)
        R, w, wd = lvlh_rates(rm[0], vm[0])
        da = None if delta_a is None else delta_a(tt, y[:3], y[3:])
        return np.concatenate([y[3:], relative_accel(y[:3], y[3:], R, w, wd, mu, da)])

    if not t_end > 0:
        def still(t: ArrayLike) -> tuple[Array, Array]:
            n = len(np.atleast_1d(np.asarray(t, float)))
            return np.tile(y0[:3], (n, 1)), np.tile(y0[3:], (n, 1))
        return still
    sol = solve_ivp(rhs, (0.0, float(t_end)), y0, method="DOP853", dense_output=True, rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"eq. 14 integration failed: {sol.message}")
    dense = sol.sol

    def state(t: ArrayLike) -> tuple[Array, Array]:
        y = np.atleast_2d(dense(np.atleast_1d(np.asarray(t, float))).T)
        return y[:, :3], y[:, 3:]
    return state


def relative_propagate(p0: ArrayLike, v0: ArrayLike, t: ArrayLike, master: OrbitElements, *,
                       rtol: float = 1e-12, atol: float = 1e-12,
                       delta_a: Callable[[float, Array, Array], Array] | None = None) -> tuple[Array, Array]:
    """Integrate eq. 14 (Battin form) from (p0, v0) at t = 0 (the master's element epoch) to times ``t``
    (:func:`relative_solution` evaluated there).  Returns (K,3), (K,3)."""
    t = np.atleast_1d(np.asarray(t, float))
    return relative_solution(p0, v0, float(t.max()), master, rtol=rtol, atol=atol, delta_a=delta_a)(t)


# --- Clohessy-Wiltshire --------------------------------------------------------------------------------------

def cw_propagate(p0: ArrayLike, v0: ArrayLike, t: ArrayLike, n: float) -> tuple[Array, Array]:
    """Closed-form Clohessy-Wiltshire solution (circular master of mean motion n, LVLH as above).

    x'' = 3 n^2 x + 2 n y',  y'' = -2 n x',  z'' = -n^2 z  (eq. 14 linearised for e = 0).
    """
    x0, y0, z0 = np.asarray(p0, float)
    xd, yd, zd = np.asarray(v0, float)
    t = np.atleast_1d(np.asarray(t, float))
    s, c = np.sin(n * t), np.cos(n * t)
    x = (4 - 3 * c) * x0 + s / n * xd + 2 / n * (1 - c) * yd
    y = 6 * (s - n * t) * x0 + y0 - 2 / n * (1 - c) * xd + (4 * s - 3 * n * t) / n * yd
    z = c * z0 + s / n * zd
    vx = 3 * n * s * x0 + c * xd + 2 * s * yd
    vy = -6 * n * (1 - c) * x0 - 2 * s * xd + (4 * c - 3) * yd
    vz = -n * s * z0 + c * zd
    return np.stack([x, y, z], -1), np.stack([vx, vy, vz], -1)


def cw_bounded_velocity(p0: ArrayLike, n: float, vx: float = 0.0, vz: float = 0.0) -> Array:
    """An initial relative velocity with no along-track drift in CW: y' = -2 n x (x', z' free)."""
    p0 = np.asarray(p0, float)
    return np.array([vx, -2.0 * n * p0[0], vz])


def energy_matched_velocity(master: OrbitElements, p0: ArrayLike, v0: ArrayLike) -> Array:
    """``v0`` with its LVLH along-track (y) component corrected so the secondary's semi-major axis equals
    the master's: equal periods, so the two-body relative orbit is periodic (no drift) exactly."""
    r_m, v_m = elements_to_state(master)
    v0 = np.asarray(v0, float).copy()
    C = lvlh_dcm(r_m, v_m)
    r_s, v_s = lvlh_to_inertial(r_m, v_m, p0, v0)
    target = master.mu * (2 / np.linalg.norm(r_s) - 1 / master.a_m)  # |v_s|^2 wanted
    u = C[1]  # inertial direction of the LVLH y axis
    # |v_s + k u|^2 = target: k^2 + 2 k (v_s.u) + |v_s|^2 - target = 0, root nearest 0
    b = float(v_s @ u)
    c = float(v_s @ v_s) - target
    disc = b * b - c
    if disc < 0:
        raise ValueError("no along-track velocity matches the master's energy")
    k = c / (-b - np.sqrt(disc)) if b >= 0 else c / (-b + np.sqrt(disc))  # stable form of the small root
    v0[1] += k
    return v0


# -- eq. 14 linearised (the observer's and the MEKF's covariance, the posterior bound) ----------

def accel_jacobian(p: NDArray[np.float64], R_m: float, omega: float, omega_dot: float, mu: float) -> NDArray[np.float64]:
    """G = d f/d p of eq. 14 in LVLH (master at R_m [1,0,0], frame turning at omega about z):
    mu/|R + p|^3 (3 u u^T - I) - [omega_dot z x] - [omega z x]^2; d f/d v = -2 [omega z x]."""
    rr = np.array([R_m + p[0], p[1], p[2]])
    n2 = rr @ rr
    u = rr / np.sqrt(n2)
    G = mu / (n2 * np.sqrt(n2)) * (3.0 * np.outer(u, u) - np.eye(3))
    G[0, 0] += omega**2
    G[1, 1] += omega**2
    G[0, 1] += omega_dot
    G[1, 0] -= omega_dot
    return G


def translational_matrix(G: NDArray[np.float64], omega: float, K_r: NDArray[np.float64] | None = None, K_rv: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """A (6x6) of the linearised [r, v] dynamics, with the observer's feedback -K_r, -K_rv (eqs. 50-51) if given."""
    A = np.zeros((6, 6))
    A[0:3, 3:6] = np.eye(3)
    A[3:6, 0:3] = G
    A[3, 4] = 2.0 * omega
    A[4, 3] = -2.0 * omega
    if K_r is not None:
        A[0:3, 0:3] -= np.diag(K_r)
        A[3:6, 0:3] -= np.diag(K_rv)
    return A
