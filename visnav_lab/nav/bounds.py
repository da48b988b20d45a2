"""Fisher information and the Cramer-Rao bound of one epoch's pose from its beacon image points.

With independent isotropic focal-plane noise sigma (m, per axis) on every image point (x, y), the information of
the 6-vector [phi (rad, master axes), p (m)] (see :mod:`visnav_lab.nav.measurement` for phi) is

    J = sum_j H_j^T H_j / sigma^2        (H_j the 2x6 Jacobian of beacon j; visible beacons only)

and the bound on any unbiased estimator's covariance is CRB = J^-1. Working on focal-plane points avoids the
rank-2 line-of-sight covariance entirely (see docs/navigation.md). No I/O.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav_lab.nav.measurement import jacobian
from visnav_lab.nav.types import Sensor, Target, Trajectory


def information_from_jacobian(
    H: ArrayLike, sigma_m: float | ArrayLike, mask: ArrayLike | None = None
) -> NDArray[np.float64]:
    """J (...,6,6) from the Jacobian (...,N,2,6); ``mask`` (...,N) True for beacons that count.

    ``sigma_m``: one sigma for every point, or each point's own (broadcastable to (...,N), the same for its x and
    y): J = sum_j H_j^T H_j / sigma_j^2 over the points that count."""
    H = np.asarray(H, dtype=float)
    if np.ndim(sigma_m):  # whitened rows (a point that does not count may have no sigma: masked after)
        with np.errstate(divide="ignore", invalid="ignore"):
            H = H / np.asarray(sigma_m, dtype=float)[..., None, None]
        sigma_m = 1.0
    if mask is not None:
        H = np.where(np.asarray(mask, dtype=bool)[..., None, None], H, 0.0)
    Hf = H.reshape(*H.shape[:-3], H.shape[-3] * H.shape[-2], 6)  # explicit: also for zero epochs
    return np.einsum("...ki,...kj->...ij", Hf, Hf) / sigma_m**2


def information(
    q_or_C: ArrayLike, p_m: ArrayLike, beacons_m: ArrayLike, sensor: Sensor, mask: ArrayLike | None = None
) -> NDArray[np.float64]:
    """Fisher information (...,6,6) of [phi (rad), p (m)] at the pose, noise ``sensor.sigma_m``."""
    return information_from_jacobian(jacobian(q_or_C, p_m, beacons_m, sensor), sensor.sigma_m, mask)


def crb(
    q_or_C: ArrayLike, p_m: ArrayLike, beacons_m: ArrayLike, sensor: Sensor, mask: ArrayLike | None = None
) -> NDArray[np.float64]:
    """Cramer-Rao bound (...,6,6) = J^-1 (attitude rad, position m). Singular geometry gives inf/nan entries."""
    return invert_information(information(q_or_C, p_m, beacons_m, sensor, mask))


def invert_information(J: ArrayLike, cond_max: float = 1e14) -> NDArray[np.float64]:
    """J^-1 (...,6,6), NaN where J is singular or its condition number exceeds ``cond_max``."""
    J = np.asarray(J, dtype=float)
    out = np.full(J.shape, np.nan)
    # scale to unit diagonal before judging conditioning (attitude in rad and position in m differ by ~range)
    dg = np.sqrt(np.abs(np.einsum("...ii->...i", J)))
    ok = np.all(np.isfinite(J), axis=(-2, -1)) & np.all(dg > 0, axis=-1)
    safe_dg = np.where(ok[..., None], dg, 1.0)
    Js = J / (safe_dg[..., :, None] * safe_dg[..., None, :])
    Js = np.where(ok[..., None, None], Js, np.eye(J.shape[-1]))
    Js = 0.5 * (Js + np.swapaxes(Js, -1, -2))
    try:
        Pi = np.linalg.inv(Js)
        # Frobenius condition number (>= the 2-norm one): cheap, and enough to call a matrix singular
        c = np.sqrt(np.einsum("...ij,...ij->...", Js, Js) * np.einsum("...ij,...ij->...", Pi, Pi))
        ok &= np.isfinite(c) & (c < cond_max)
    except np.linalg.LinAlgError:  # an exactly singular matrix in the batch
        lam, V = np.linalg.eigh(Js)
        ok &= np.all(np.isfinite(lam), axis=-1) & (lam[..., 0] > lam[..., -1] / cond_max)
        lam = np.where(ok[..., None], lam, 1.0)
        Pi = (V / lam[..., None, :]) @ np.swapaxes(V, -1, -2)
    P = Pi / (safe_dg[..., :, None] * safe_dg[..., None, :])
    return np.where(ok[..., None, None], P, out)


def sigma_attitude_deg(P: ArrayLike) -> NDArray[np.float64]:
    """One-sigma attitude (...,3), degrees per master axis, from a 6x6 covariance."""
    d = np.einsum("...ii->...i", np.asarray(P, dtype=float))
    return np.degrees(np.sqrt(d[..., :3]))


def sigma_position_m(P: ArrayLike) -> NDArray[np.float64]:
    """One-sigma position (...,3), metres per master axis, from a 6x6 covariance."""
    d = np.einsum("...ii->...i", np.asarray(P, dtype=float))
    return np.sqrt(d[..., 3:])


def mahalanobis2(err6: ArrayLike, J: ArrayLike) -> NDArray[np.float64]:
    """e^T J e (...) of 6-vector errors [attitude rad, position m] against an information matrix."""
    e = np.asarray(err6, dtype=float)
    return np.einsum("...i,...ij,...j->...", e, np.asarray(J, dtype=float), e)


def nees(err: ArrayLike, P: ArrayLike) -> NDArray[np.float64]:
    """e^T P^-1 e (K,) of errors ``err`` (K,n) against their covariances ``P`` (K,n,n), the same units
    (the squared Mahalanobis distance, the NEES: chi-square with n dof for an honest Gaussian covariance)."""
    e = np.asarray(err, float)
    return np.einsum("ki,ki->k", e, np.linalg.solve(np.asarray(P, float), e[..., None])[..., 0])


# --- posterior (filtering) bound along a trajectory -----------------------------------------------------------
# State order of the posterior bound: [attitude error phi (rad), rate w (rad/s), position p (m), velocity v (m/s)].
_POSE_IDX = np.array([0, 1, 2, 6, 7, 8])  # where the epoch's [phi, p] information goes in the 12-state


def continuous_matrix(w_radps: ArrayLike, G: ArrayLike, omega: float, rate_matrix: ArrayLike | None = None
                      ) -> NDArray[np.float64]:
    """F (12x12) of the deterministic error dynamics about the truth (the MEKF's model, :mod:`visnav_lab.nav.mekf`,
    without its alpha state and noise): dphi' = dw - [w x] dphi (eq. 13 linearised), dw' = A dw (A the rate
    model's Jacobian: eq. 55 gives A = lambda I_s^-1; None = constant rate), [dp, dv]' from eq. 14 linearised
    (:func:`visnav_lab.nav.orbit.translational_matrix` with G = d f/d p, Coriolis -2 [omega z x])."""
    from visnav_lab.nav.orbit import translational_matrix
    from visnav_lab.nav.rotations import skew

    F = np.zeros((12, 12))
    F[0:3, 0:3] = -skew(np.asarray(w_radps, float))
    F[0:3, 3:6] = np.eye(3)
    if rate_matrix is not None:
        F[3:6, 3:6] = np.asarray(rate_matrix, float)
    F[6:12, 6:12] = translational_matrix(np.asarray(G, float), float(omega))
    return F


def trajectory_transitions(target: Target, truth: Trajectory, rate_matrix: ArrayLike | None = None,
                           inverse: bool = False, free_rate_derivative: bool = False) -> NDArray[np.float64]:
    """Phi_k = exp(F h_k) (K-1,12,12) from epoch k to k+1 of ``truth`` (or their inverses exp(-F h_k)), F of
    :func:`continuous_matrix` at the step's midpoint: rate, position, and the master orbit's R_m, omega,
    omega_dot (:func:`visnav_lab.nav.orbit.lvlh_rates`; free space when ``target.orbit`` is None).
    ``free_rate_derivative``: (K-1,15,15) with a 13th-15th state alpha, an unknown constant added to dw/dt
    (the MEKF's rate model without its noise: what a filter that does not know eq. 55 can reach)."""
    from scipy.linalg import expm

    from visnav_lab.nav.orbit import accel_jacobian, lvlh_rates

    t = np.asarray(truth.t_s, float)
    K = len(t)
    if K < 2:
        n = 15 if free_rate_derivative else 12
        return np.zeros((0, n, n))
    h = np.diff(t)
    tm = 0.5 * (t[:-1] + t[1:])
    wm = 0.5 * (truth.w_radps[:-1] + truth.w_radps[1:])
    pm = 0.5 * (truth.p_m[:-1] + truth.p_m[1:])
    n = 15 if free_rate_derivative else 12
    F = np.zeros((K - 1, n, n))
    if free_rate_derivative:
        F[:, 3:6, 12:15] = np.eye(3)
    if target.orbit is not None:
        R, om, omd = (np.broadcast_to(a, tm.shape) for a in lvlh_rates(target.orbit, t=tm))
        for k in range(K - 1):
            F[k, :12, :12] = continuous_matrix(wm[k], accel_jacobian(pm[k], R[k], om[k], omd[k], target.orbit.mu),
                                               om[k], rate_matrix)
    else:
        for k in range(K - 1):
            F[k, :12, :12] = continuous_matrix(wm[k], np.zeros((3, 3)), 0.0, rate_matrix)
    return _expm_small((-1.0 if inverse else 1.0) * F * h[:, None, None], expm)


def _expm_small(M: NDArray[np.float64], expm: Any) -> NDArray[np.float64]:
    """exp(M) (...,n,n) by its Taylor series when every |M|_1 <= 0.5 (the steps here: ~0.25, 12 terms leave
    < 1e-16 relative), batched; scipy's expm otherwise."""
    if np.abs(M).sum(axis=-2).max(initial=0.0) > 0.5:
        return expm(M)
    out = np.broadcast_to(np.eye(M.shape[-1]), M.shape).copy()
    term = out.copy()
    for k in range(1, 13):
        term = term @ M / k
        out += term
    return out


def information_recursion(I_epochs: ArrayLike, Phi_inv: ArrayLike, eval_idx: ArrayLike,
                          J0: ArrayLike | None = None) -> NDArray[np.float64]:
    """Information of a deterministic linear system after each epoch in ``eval_idx``:
    J_0 = J0 + I_0, J_{k+1} = Phi_k^-T J_k Phi_k^-1 + I_{k+1} (Phi_k the transition from epoch k to k+1).

    ``I_epochs`` (K,n,n) per-epoch measurement information (H^T R^-1 H), ``Phi_inv`` (K-1,n,n); returns (E,n,n)."""
    I_epochs = np.asarray(I_epochs, float)
    Phi_inv = np.asarray(Phi_inv, float)
    n = I_epochs.shape[-1]
    eval_idx = np.atleast_1d(np.asarray(eval_idx, int))
    out = np.full((len(eval_idx), n, n), np.nan)
    want: dict[int, list[int]] = {}
    for e, k in enumerate(eval_idx.tolist()):
        want.setdefault(k, []).append(e)
    J = (np.zeros((n, n)) if J0 is None else np.asarray(J0, float)) + I_epochs[0]
    last = max(want) if want else -1
    for k in range(last + 1):
        if k:
            A = Phi_inv[k - 1]
            J = A.T @ J @ A + I_epochs[k]
        for e in want.get(k, ()):
            out[e] = 0.5 * (J + J.T)
    return out


def posterior_bound(target: Target, truth: Trajectory, t_eval: ArrayLike, *,
                    rate_matrix: ArrayLike | None = None, prior: ArrayLike | None = None,
                    mask: ArrayLike | None = None, free_rate_derivative: bool = False,
                    master: tuple[ArrayLike, ArrayLike] | None = None,
                    alpha_prior_sigma: ArrayLike | None = None) -> dict[str, NDArray[np.float64]]:
    """The posterior Cramer-Rao bound of [phi, w, p, v] at ``t_eval`` from every image point up to then.

    Deterministic system (no process noise: the filter's best case), linearised along the TRUE trajectory:
    J_{k+1} = Phi^-T J_k Phi^-1 + H^T R^-1 H, Phi = exp(F h) with F (:func:`continuous_matrix`) at the step's
    midpoint (rate, position, and the master orbit's R_m, omega, omega_dot of eq. 14; free space when
    ``target.orbit`` is None), H from :func:`visnav_lab.nav.measurement.jacobian` (zeros for rate and velocity),
    R = sigma_m^2 I. Epochs are ``truth.t_s``; ``mask`` (K,N) True for image points that exist (default: every
    beacon in front of the sensor; pass ``~isnan(meas.xy_m[..., 0])`` for a case's own visibility).
    ``rate_matrix``: A of the rate model w' = A w (eq. 55: lambda I_s^-1); None = constant rate.
    ``prior``: None = zero information at the start (the pure data bound), or a 12x12 covariance of the
    state at ``truth.t_s[0]`` (e.g. :func:`visnav_lab.nav.initial.paper_prior_covariance`).
    ``free_rate_derivative``: add an unknown constant alpha to dw/dt (states 13-15, no prior information: the
    bound of the MEKF's own rate model, which does not use eq. 55's lambda and inertia); adds sig_alpha_degps2.
    ``alpha_prior_sigma``: with ``free_rate_derivative``, a one-sigma prior (3,) rad/s^2 on alpha (None: no prior
    information on it): the bound of the MEKF's default model, eq. 55 with a nominal inertia whose error alpha
    carries, told how large that error can be (:func:`visnav_lab.nav.mekf.initial_covariance`).
    ``master``: (q_master (K,4), w_master (K,3)) of C_L^m and the master's rate relative to LVLH when the master
    frame m is not LVLH (``Measurements.q_master``/``w_master``; ``truth`` p, v in m components as in truth.csv):
    the dynamics are then linearised in L (eq. 14 holds there, truth turned with :func:`visnav_lab.nav.frames.
    master_to_lvlh`), the image points' position columns are J_p C_L^m, and J, P describe [phi, w, p^L, v^L];
    sig_pos_m and sig_vel_mps are turned back to master components (the covariance of p^m = C p^L,
    v^m = C v^L - w x p^m). None: m = L, as before.
    Returns t_s (E,) (the last epoch at or before each t_eval), J (E,n,n), P (E,n,n; NaN if singular; n = 12
    or 15), and one-sigma sig_att_deg, sig_rate_degps, sig_pos_m, sig_vel_mps (E,3).
    """
    from visnav_lab.nav.measurement import in_front

    t = np.asarray(truth.t_s, float)
    X = np.asarray(target.beacons_m, float)
    seen = in_front(truth.q, truth.p_m, X, target.sensor)
    if mask is not None:
        seen = seen & np.asarray(mask, bool)
    if master is None:
        I6 = information(truth.q, truth.p_m, X, target.sensor, seen)
        truth_l = truth
    else:
        from dataclasses import replace

        from visnav_lab.nav.frames import master_to_lvlh
        from visnav_lab.nav.rotations import quat_to_dcm

        q_m, w_m = (np.asarray(a, float) for a in master)
        C_lm = quat_to_dcm(q_m)
        H = jacobian(truth.q, truth.p_m, X, target.sensor)
        H[..., 3:] = H[..., 3:] @ C_lm[:, None, :, :]
        I6 = information_from_jacobian(H, target.sensor.sigma_m, seen)
        p_l, v_l = master_to_lvlh(q_m, w_m, truth.p_m, truth.v_mps)
        truth_l = replace(truth, p_m=p_l, v_mps=v_l)
    n = 15 if free_rate_derivative else 12
    I12 = np.zeros((len(t), n, n))
    I12[:, _POSE_IDX[:, None], _POSE_IDX[None, :]] = I6
    Phi_inv = trajectory_transitions(target, truth_l, rate_matrix, inverse=True,
                                     free_rate_derivative=free_rate_derivative)
    te = np.atleast_1d(np.asarray(t_eval, float))
    idx = np.searchsorted(t, te + 1e-9, side="right") - 1
    if np.any(idx < 0):
        raise ValueError(f"t_eval: {te[idx < 0][0]:g} s is before the first epoch {t[0]:g} s")
    J0 = None
    if prior is not None:
        try:
            P0 = np.asarray(prior, float)
        except (TypeError, ValueError):
            raise ValueError(f"prior: None or a 12x12 covariance of [phi, w, p, v], got {prior!r}") from None
        if P0.shape != (12, 12):
            raise ValueError(f"prior: a 12x12 covariance of [phi, w, p, v], got shape {P0.shape}")
        J0 = np.zeros((n, n))
        J0[:12, :12] = np.linalg.inv(P0)
    if alpha_prior_sigma is not None:
        if not free_rate_derivative:
            raise ValueError("alpha_prior_sigma: only with free_rate_derivative=True (the alpha states)")
        sa = np.broadcast_to(np.asarray(alpha_prior_sigma, float), (3,))
        if not np.all(np.isfinite(sa) & (sa > 0)):
            raise ValueError(f"alpha_prior_sigma: 3 numbers > 0 (rad/s^2), got {alpha_prior_sigma!r}")
        J0 = np.zeros((n, n)) if J0 is None else J0
        J0[12:15, 12:15] += np.diag(1.0 / sa**2)
    J = information_recursion(I12, Phi_inv, idx, J0)
    P = invert_information(J, cond_max=1e16)
    sd = np.sqrt(np.einsum("...ii->...i", P))
    out = {"t_s": t[idx], "J": J, "P": P, "sig_att_deg": np.degrees(sd[:, 0:3]),
           "sig_rate_degps": np.degrees(sd[:, 3:6]), "sig_pos_m": sd[:, 6:9], "sig_vel_mps": sd[:, 9:12]}
    if master is not None:  # p^m = C p^L, v^m = C v^L - [w x] C p^L
        from visnav_lab.nav.frames import lvlh_to_master_covariance

        Pm = lvlh_to_master_covariance(q_m[idx], w_m[idx], P[:, 6:12, 6:12])
        sdm = np.sqrt(np.einsum("...ii->...i", Pm))
        out["sig_pos_m"], out["sig_vel_mps"] = sdm[:, 0:3], sdm[:, 3:6]
    if free_rate_derivative:
        out["sig_alpha_degps2"] = np.degrees(sd[:, 12:15])
    return out
