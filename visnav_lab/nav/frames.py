"""The master body frame m versus its LVLH frame L: eq. 14 holds in L, the sensor measures in m.

The master's attitude C_L^m(t) and its rate w (master relative to LVLH, master components,
dC_L^m/dt = -[w x] C_L^m) are known on board and travel with the measurements
(``Measurements.q_master``/``w_master``; None means m = L).  Positions and velocities follow
the case convention: p in the frame's components, v = dp/dt as seen in that frame, so

    p^m = C p^L,        v^m = C v^L - w x p^m,
    p^L = C^T p^m,      v^L = C^T (v^m + w x p^m).

A covariance of [p^L, v^L] turns with that map's Jacobian T = [[C, 0], [-[w x] C, C]]
(:func:`lvlh_to_master_jacobian`, :func:`lvlh_to_master_covariance`): the map is linear in (p, v), so
T P T^T is exact, not a linearisation.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from visnav_lab.nav.attitude import propagate_quaternion
from visnav_lab.nav.rotations import quat_to_dcm, skew
from visnav_lab.nav.types import Array, Measurements, State


def master_attitude(meas: Measurements) -> tuple[Array, Array]:
    """(q (K, 4), w (K, 3)) of the master relative to LVLH; identity and zero when m = L."""
    k = np.asarray(meas.t_s).shape[0]
    if meas.q_master is None:
        q = np.zeros((k, 4))
        q[:, 3] = 1.0
    else:
        q = np.asarray(meas.q_master, float)
    w = np.zeros((k, 3)) if meas.w_master is None else np.asarray(meas.w_master, float)
    if q.shape != (k, 4) or w.shape != (k, 3):
        raise ValueError(f"master attitude: expected ({k}, 4) and ({k}, 3) arrays, got {q.shape} and {w.shape}")
    return q, w


def is_lvlh(meas: Measurements) -> bool:
    """True when the master frame is its LVLH frame at every epoch (nothing to rotate)."""
    return meas.q_master is None


def master_at(meas: Measurements, t_s: float) -> tuple[Array, Array]:
    """The master's attitude (q of C_L^m, w) at ``t_s``: the nearest epoch's, propagated over the offset with its
    rate (exact for a constant rate; identity and zero when the master frame is LVLH)."""
    q, w = master_attitude(meas)
    if is_lvlh(meas):
        return q[0] if len(q) else np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3)
    t = np.asarray(meas.t_s, float)
    k = int(np.argmin(np.abs(t - t_s)))
    return propagate_quaternion(q[k], w[k], float(t_s - t[k])), w[k]


def start_in_lvlh(meas: Measurements, init: State) -> tuple[Array, Array]:
    """(p^L, v^L) of an estimator's start ``init`` (p, v in master components at ``init.t_s``), turned with the
    master's attitude then (:func:`master_at`); as given when the master frame is LVLH."""
    if is_lvlh(meas):
        return np.asarray(init.p_m, float), np.asarray(init.v_mps, float)
    return master_to_lvlh(*master_at(meas, float(init.t_s)), init.p_m, init.v_mps)


def lvlh_to_master(q: ArrayLike, w: ArrayLike, p_l: ArrayLike, v_l: ArrayLike) -> tuple[Array, Array]:
    """(p^m, v^m) from (p^L, v^L); batched over leading dimensions."""
    c = quat_to_dcm(q)
    p_m = np.einsum("...ij,...j->...i", c, np.asarray(p_l, float))
    v_m = np.einsum("...ij,...j->...i", c, np.asarray(v_l, float)) - np.cross(np.asarray(w, float), p_m)
    return p_m, v_m


def master_to_lvlh(q: ArrayLike, w: ArrayLike, p_m: ArrayLike, v_m: ArrayLike) -> tuple[Array, Array]:
    """(p^L, v^L) from (p^m, v^m); the inverse of :func:`lvlh_to_master`."""
    c = quat_to_dcm(q)
    p_m = np.asarray(p_m, float)
    v_rel = np.asarray(v_m, float) + np.cross(np.asarray(w, float), p_m)
    return (np.einsum("...ji,...j->...i", c, p_m), np.einsum("...ji,...j->...i", c, v_rel))


def lvlh_to_master_jacobian(q: ArrayLike, w: ArrayLike) -> Array:
    """T (...,6,6) = d[p^m, v^m]/d[p^L, v^L] of :func:`lvlh_to_master`: [[C, 0], [-[w x] C, C]], C = C_L^m."""
    c = quat_to_dcm(q)
    t = np.zeros((*c.shape[:-2], 6, 6))
    t[..., 0:3, 0:3] = t[..., 3:6, 3:6] = c
    t[..., 3:6, 0:3] = -np.einsum("...ij,...jl->...il", skew(np.asarray(w, float)), c)
    return t


def lvlh_to_master_covariance(q: ArrayLike, w: ArrayLike, P: ArrayLike, at: int = 0) -> Array:
    """``P`` (...,n,n) with its [p, v] rows and columns ``at:at+6`` turned from L to m components: T P T^T for
    that block and T times its cross-covariances with the other states (T of :func:`lvlh_to_master_jacobian`);
    the other blocks are unchanged. A new array; batched over leading dimensions."""
    t = lvlh_to_master_jacobian(q, w)
    out = np.array(P, dtype=float)
    pv = slice(at, at + 6)
    if out.shape[-1] != out.shape[-2] or out.shape[-1] < at + 6:
        raise ValueError(f"covariance: expected (..., n, n) with n >= {at + 6}, got {out.shape}")
    out[..., pv, :] = np.einsum("...ij,...jl->...il", t, out[..., pv, :])
    out[..., :, pv] = np.einsum("...ij,...lj->...il", out[..., :, pv], t)
    return out
