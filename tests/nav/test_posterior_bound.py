"""The posterior Cramer-Rao bound along a trajectory (bounds.posterior_bound): NOTES' fixed-geometry figures,
one epoch = the single-frame information, the transition against the nonlinear truth, and a linear Kalman
filter's Monte-Carlo errors at the recursion's bound."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from tests.nav.scenarios import lvlh_paper, lvlh_paper_scenario
from visnav_lab.nav import bounds, orbit
from visnav_lab.nav.attitude import eq55_matrix
from visnav_lab.nav.initial import paper_prior_covariance
from visnav_lab.nav.orbit import translational_matrix
from visnav_lab.nav.rotations import quat_conj, quat_mul, quat_to_rotvec, rotvec_to_quat
from visnav_lab.nav.scenario import boresight_dcm
from visnav_lab.nav.simulate import truth_trajectory
from visnav_lab.nav.types import Trajectory

PAPER = Path(__file__).resolve().parents[2] / "fixtures" / "scenarios" / "paper.toml"
P_FIXED = np.array([94.0, 30.0, 30.0])


@pytest.fixture(scope="module")
def scn():
    """The paper scenario with m = LVLH (these tests treat truth p, v as LVLH ones; ``master=`` has its own)."""
    return lvlh_paper_scenario()


def _fixed(scn, duration_s: float):
    """NOTES' fixed geometry: secondary at [94, 30, 30] m, q = identity, boresight at it, 4 Hz, no rotation."""
    tg = scn.target()
    tg = dataclasses.replace(tg, sensor=dataclasses.replace(tg.sensor, C_focal_to_master=boresight_dcm(P_FIXED)))
    t = np.arange(int(duration_s * 4) + 1) / 4.0
    K = len(t)
    tr = Trajectory(t_s=t, q=np.tile([0.0, 0.0, 0.0, 1.0], (K, 1)), p_m=np.tile(P_FIXED, (K, 1)),
                    v_mps=np.zeros((K, 3)), w_radps=np.zeros((K, 3)))
    return tg, tr


def test_one_epoch_is_the_single_frame_information(scn):
    tg, tr = _fixed(scn, 1.0)
    b = bounds.posterior_bound(tg, tr, [0.0])
    J6 = bounds.information(tr.q[0], tr.p_m[0], tg.beacons_m, tg.sensor)
    idx = np.array([0, 1, 2, 6, 7, 8])
    np.testing.assert_allclose(b["J"][0][np.ix_(idx, idx)], J6, rtol=1e-12)
    assert np.all(b["J"][0][3:6] == 0) and np.all(b["J"][0][9:12] == 0)
    assert np.all(np.isnan(b["sig_att_deg"]))  # rate and velocity unobservable from one frame: no bound
    # the single-frame figures of NOTES (1.52/1.95/1.95 deg, 231/75/75 cm)
    P6 = np.linalg.inv(J6)
    np.testing.assert_allclose(np.degrees(np.sqrt(np.diag(P6)[:3])), [1.52, 1.95, 1.95], rtol=0.01)
    np.testing.assert_allclose(np.sqrt(np.diag(P6)[3:]) * 100, [231, 75, 75], rtol=0.01)


def test_notes_fixed_geometry_figures(scn):
    """NOTES: attitude 0.20/0.25/0.25 deg after 60 s and 0.062/0.079/0.079 deg after 600 s (constant-rate model),
    position 21.5/6.7/6.9 cm after 60 s and 2.7/0.82/0.76 cm after 600 s (CW, attitude a nuisance per frame)."""
    tg, tr = _fixed(scn, 600.0)
    b = bounds.posterior_bound(tg, tr, [60.0, 600.0])  # eq. 14 about a fixed point ~ CW (|p|/R ~ 1e-5)
    np.testing.assert_allclose(b["sig_att_deg"], [[0.20, 0.25, 0.25], [0.062, 0.079, 0.079]], rtol=0.03)
    assert np.all(b["sig_pos_m"][1] < b["sig_pos_m"][0])
    # position as NOTES computed it: the frame's attitude eliminated (Schur complement), exact CW transition
    J6 = bounds.information(tr.q[0], tr.p_m[0], tg.beacons_m, tg.sensor)
    Ipp = J6[3:, 3:] - J6[3:, :3] @ np.linalg.solve(J6[:3, :3], J6[:3, 3:])
    n = 2 * np.pi / orbit.period(scn.master.a_m, scn.master.mu)
    A = translational_matrix(np.diag([3 * n * n, 0.0, -n * n]), n)
    K = len(tr.t_s)
    Iep = np.zeros((K, 6, 6))
    Iep[:, :3, :3] = Ipp
    J = bounds.information_recursion(Iep, np.broadcast_to(expm(-0.25 * A), (K - 1, 6, 6)), [240, 2400])
    sig_cm = np.array([np.sqrt(np.diag(np.linalg.inv(Jk)))[:3] * 100 for Jk in J])
    np.testing.assert_allclose(sig_cm, [[21.5, 6.7, 6.9], [2.7, 0.82, 0.76]], rtol=0.03)


def test_information_grows_and_prior_only_adds(scn):
    """Along the paper's truth: every bound from zero information >= the bound with the paper prior, and the
    information at 600 s minus the propagated information at 300 s is positive semidefinite."""
    t = np.arange(0, 600.25, 0.25)
    tr = truth_trajectory(scn, t)
    tg = scn.target()
    A = eq55_matrix(scn.inertia_s, scn.lam)
    b0 = bounds.posterior_bound(tg, tr, [300.0, 600.0], rate_matrix=A)
    bp = bounds.posterior_bound(tg, tr, [300.0, 600.0], rate_matrix=A, prior=paper_prior_covariance(tr.w_radps[0], tr.p_m[0], tr.v_mps[0]))
    for key in ("sig_att_deg", "sig_rate_degps", "sig_pos_m", "sig_vel_mps"):
        assert np.all(np.isfinite(b0[key]))
        assert np.all(bp[key] <= b0[key] * (1 + 1e-6))
    Phi_inv = bounds.trajectory_transitions(tg, tr, A, inverse=True)
    M = np.eye(12)
    for k in range(1200, 2400):
        M = M @ Phi_inv[k]  # Phi(300 -> 600)^-1 = Phi_1200^-1 ... Phi_2399^-1 applied right to left
    D = b0["J"][1] - M.T @ b0["J"][0] @ M
    s = np.sqrt(np.diag(b0["J"][1]))
    assert np.linalg.eigvalsh(D / np.outer(s, s)).min() > -1e-9


def test_transition_matches_the_nonlinear_truth(scn):
    """A small perturbation of the initial state, propagated by the truth's own code (two-body orbits, eq. 55),
    against the product of the bound's transition matrices: the linearisation (and its attitude convention)."""
    t = np.arange(0, 120.25, 0.25)
    tr = truth_trajectory(scn, t)
    A = eq55_matrix(scn.inertia_s, scn.lam)
    dx0 = np.concatenate([[1e-4, -2e-4, 1.5e-4], [2e-6, -1e-6, 3e-6], [0.01, -0.02, 0.015], [1e-4, 2e-4, -1e-4]])
    pert = dataclasses.replace(scn, q0=quat_mul(rotvec_to_quat(dx0[0:3]), scn.q0), w0_radps=scn.w0_radps + dx0[3:6],
                               p0_m=scn.p0_m + dx0[6:9], v0_mps=scn.v0_mps + dx0[9:12])
    tp = truth_trajectory(pert, t)
    Phi = bounds.trajectory_transitions(scn.target(), tr, A)
    dx = dx0.copy()
    for P in Phi:
        dx = P @ dx
    actual = np.concatenate([quat_to_rotvec(quat_mul(tp.q[-1], quat_conj(tr.q[-1]))), tp.w_radps[-1] - tr.w_radps[-1],
                             tp.p_m[-1] - tr.p_m[-1], tp.v_mps[-1] - tr.v_mps[-1]])
    scale = np.repeat(np.abs(dx0).reshape(4, 3).max(axis=1), 3)
    # no-effect baseline would be |dx0| off; second-order terms ~ |dx|^2; the truth's own p0/v0 frames differ
    # slightly (p0, v0 given in LVLH at t0 and mapped through the inertial orbits) hence 2 %
    assert np.max(np.abs(dx - actual) / scale) < 0.02, (dx, actual)
    assert np.max(np.abs(dx - dx0) / scale) > 0.1  # the perturbation did evolve


def test_linear_kalman_filter_reaches_the_recursion_bound():
    """Toy double integrator measured in position (no process noise): a Kalman filter's Monte-Carlo error
    variance at the end equals the inverse of information_recursion's J with the same prior."""
    rng = np.random.default_rng(7)
    h, K, R, runs = 1.0, 40, 0.5**2, 4000
    Phi = np.array([[1.0, h], [0.0, 1.0]])
    H = np.array([[1.0, 0.0]])
    P0 = np.diag([4.0, 1.0])
    x = rng.multivariate_normal([0, 0], P0, size=runs)  # truth errors relative to the prior mean 0
    xe = np.zeros((runs, 2))
    P = P0.copy()
    for k in range(K):
        if k:
            x, xe, P = x @ Phi.T, xe @ Phi.T, Phi @ P @ Phi.T
        z = x[:, 0] + rng.normal(0, np.sqrt(R), runs)
        S = float((H @ P @ H.T)[0, 0]) + R
        G = (P @ H.T / S)[:, 0]
        xe = xe + np.outer(z - xe[:, 0], G)
        P = P - np.outer(G, G) * S
    Iep = np.broadcast_to(H.T @ H / R, (K, 2, 2))
    J = bounds.information_recursion(Iep, np.broadcast_to(np.linalg.inv(Phi), (K - 1, 2, 2)), [K - 1],
                                     J0=np.linalg.inv(P0))[0]
    crb = np.linalg.inv(J)
    np.testing.assert_allclose(P, crb, rtol=1e-9)  # the KF covariance is the bound (linear-Gaussian)
    var = np.var(xe - x, axis=0)
    np.testing.assert_allclose(var, np.diag(crb), rtol=0.1)  # 4000 runs: ~2.2 % standard error


def test_montecarlo_entry_is_cheap_and_finite():
    import time

    from visnav_lab.tasks.montecarlo import MonteCarloOptions, posterior_bound_entry

    t0 = time.perf_counter()
    e = posterior_bound_entry(str(PAPER), MonteCarloOptions(duration_s=240.0, settle_s=120.0), 1)
    assert time.perf_counter() - t0 < 2.0
    assert (e["t_settle_s"], e["t_end_s"]) == (120.0, 240.0)
    for q in ("attitude_deg", "rate_radps", "position_m", "velocity_mps"):
        a, b, r = (np.asarray(e[k][q]) for k in ("at_settle", "at_end", "settled_rms"))
        assert np.all(np.isfinite(a)) and np.all(a > 0) and np.all(b > 0)
        assert np.all(r <= np.maximum(a, b) * 1.5) and np.all(r > 0)
        own = np.asarray(e["mekf_rate_model"]["at_end"][q])
        assert np.all(own >= b * (1 - 1e-9))  # an estimator not told eq. 55 can do no better


def test_free_rate_derivative_costs_information(scn):
    """An unknown constant added to dw/dt (the MEKF's rate model) can only loosen the bound, most on the rate;
    position only through the frames' attitude-position correlation (2 % at 300 s)."""
    t = np.arange(0, 300.25, 0.25)
    tr = truth_trajectory(scn, t)
    tg = scn.target()
    A = eq55_matrix(scn.inertia_s, scn.lam)
    prior = paper_prior_covariance(tr.w_radps[0], tr.p_m[0], tr.v_mps[0])
    b12 = bounds.posterior_bound(tg, tr, [300.0], rate_matrix=A, prior=prior)
    b15 = bounds.posterior_bound(tg, tr, [300.0], rate_matrix=A, prior=prior, free_rate_derivative=True)
    assert b15["J"].shape == (1, 15, 15) and np.all(np.isfinite(b15["sig_alpha_degps2"]))
    assert np.all(b15["sig_att_deg"] > b12["sig_att_deg"]) and np.all(b15["sig_rate_degps"] > 1.5 * b12["sig_rate_degps"])
    assert np.all(b15["sig_pos_m"] >= b12["sig_pos_m"] * (1 - 1e-9))
    assert np.all(b15["sig_pos_m"] <= b12["sig_pos_m"] * 1.05)
    with pytest.raises(ValueError, match="prior"):
        bounds.posterior_bound(tg, tr, [300.0], prior="flat")


def test_master_frame_option_gives_the_lvlh_bound_turned_to_the_master_frame():
    """The information does not depend on the frame the sensor's mount is described in: for a master turning at
    1 mrad/s relative to LVLH (truth and master attitude built with scipy in tests/nav/rotating_master.py), ``master=`` gives the
    LVLH case's attitude bound, and its position/velocity covariance turned by C_L^m (v^m = C v^L - w x p^m)."""
    from tests.nav.rotating_master import rotating_master_case
    from visnav_lab.nav.rotations import quat_to_dcm, skew

    s = lvlh_paper(60.0, 1)
    meas, truth = rotating_master_case(s, 1e-3, None, c0_rotvec=(0.0, np.radians(3.0), 0.0))
    A = np.diag(0.02 / np.array([100.0, 120.0, 130.0]))
    t_eval = [20.0, 60.0]
    ref = bounds.posterior_bound(s.target, s.truth, t_eval, rate_matrix=A)
    got = bounds.posterior_bound(s.target, truth, t_eval, rate_matrix=A, master=(meas.q_master, meas.w_master))
    k = np.searchsorted(s.truth.t_s, t_eval)
    # attitude: the same rotation error (phi in m vs phi in L differ by C only when w is expressed in m; the
    # attitude states are m-s in both, so the bounds agree where the rate bound does: compare the full P)
    C = quat_to_dcm(meas.q_master[k])
    T = np.zeros((len(k), 6, 6))
    T[:, 0:3, 0:3] = T[:, 3:6, 3:6] = C
    T[:, 3:6, 0:3] = -skew(meas.w_master[k]) @ C
    Pm = T @ ref["P"][:, 6:12, 6:12] @ np.swapaxes(T, -1, -2)
    assert np.allclose(got["sig_pos_m"], np.sqrt(np.einsum("kii->ki", Pm)[:, 0:3]), rtol=0.02)
    assert np.allclose(got["sig_vel_mps"], np.sqrt(np.einsum("kii->ki", Pm)[:, 3:6]), rtol=0.02)
    # the attitude covariance's trace is the same in m and L axes (the rate model differs slightly: w^m turns)
    assert np.allclose(np.linalg.norm(got["sig_att_deg"], axis=-1), np.linalg.norm(ref["sig_att_deg"], axis=-1),
                       rtol=0.03)
    # without master= the turning case's positions are taken as LVLH ones: a different (wrong) bound
    wrong = bounds.posterior_bound(s.target, truth, t_eval, rate_matrix=A)
    assert not np.allclose(wrong["sig_pos_m"], got["sig_pos_m"], rtol=0.02)


def test_alpha_prior_lies_between_the_exact_model_and_a_free_rate_derivative():
    """The MEKF's default model (eq. 55 with a nominal inertia, alpha for the error, a prior on alpha): its bound
    is at most the free-alpha bound and at least the exact-model bound, approaching each as the prior's sigma
    grows or shrinks; misuse is refused."""

    s = lvlh_paper(120.0, 1)
    A = np.diag(0.02 / np.array([100.0, 120.0, 130.0]))
    t_eval = [120.0]
    exact = bounds.posterior_bound(s.target, s.truth, t_eval, rate_matrix=A)["sig_att_deg"][0]
    free = bounds.posterior_bound(s.target, s.truth, t_eval, rate_matrix=A, free_rate_derivative=True)
    free = free["sig_att_deg"][0]
    sig = {}
    for sa in (1e-12, 1e-6, 1e-2):
        b = bounds.posterior_bound(s.target, s.truth, t_eval, rate_matrix=A, free_rate_derivative=True,
                                   alpha_prior_sigma=[sa] * 3)
        sig[sa] = b["sig_att_deg"][0]
        assert np.all(sig[sa] >= exact * (1 - 1e-6)) and np.all(sig[sa] <= free * (1 + 1e-6))
    assert np.allclose(sig[1e-12], exact, rtol=1e-3) and np.allclose(sig[1e-2], free, rtol=1e-3)
    assert np.all(sig[1e-6] > exact * 1.05) and np.all(sig[1e-6] < free * 0.95)
    with pytest.raises(ValueError, match="alpha_prior_sigma"):
        bounds.posterior_bound(s.target, s.truth, t_eval, rate_matrix=A, alpha_prior_sigma=[1e-7] * 3)
    with pytest.raises(ValueError, match="alpha_prior_sigma"):
        bounds.posterior_bound(s.target, s.truth, t_eval, free_rate_derivative=True, alpha_prior_sigma=[0.0] * 3)
