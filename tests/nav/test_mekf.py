"""The MEKF beside the observer: honest covariance (NEES), convergence on two scenarios, gating, gaps.

Truth comes from the simulator (two inertial two-body orbits, eq. 55 attitude), never from eq. 14.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from tests.nav.rotating_master import rotating_master_case
from tests.nav.scenarios import LONG, lvlh_paper, scenario, sim
from visnav_lab.nav import mekf
from visnav_lab.nav.initial import paper_initial_state
from visnav_lab.nav.rotations import attitude_error, quat_conj, quat_mul, quat_to_rotvec, rotvec_to_quat
from visnav_lab.nav.simulate import simulate
from visnav_lab.nav.types import Measurements, State


def error12(res, truth):
    """[dphi, dw, dp, dv] with q_true = rotvec_to_quat(dphi) (x) q_est (the filter's error convention)."""
    e = res.estimates
    return np.concatenate([quat_to_rotvec(quat_mul(truth.q, quat_conj(e.q))), truth.w_radps - e.w_radps,
                           truth.p_m - e.p_m, truth.v_mps - e.v_mps], -1)


SEL12 = np.r_[0:6, 9:15]


def _nees_runs(runs: int, dur: float, settings=None):
    nees, z2 = [], []
    for r in range(runs):
        s = simulate(scenario("paper.toml"), duration_s=dur, seed=100 + r)
        res = mekf.run(s.target, s.meas, paper_initial_state(s.truth.state(0), 100 + r), settings)
        err = error12(res, s.truth)
        P = res.P[:, SEL12][:, :, SEL12]
        nees.append(np.einsum("ki,ki->k", err, np.linalg.solve(P, err[..., None])[..., 0]))
        z2.append(err**2 / np.diagonal(P, axis1=1, axis2=2))
    return s.meas.t_s, np.asarray(nees), np.asarray(z2)


@pytest.mark.parametrize("rate_model", ["eq55"] + (["random_walk"] if LONG else []))
@pytest.mark.parametrize("dur, settle", [(300.0, 150.0)] + ([(900.0, 600.0)] if LONG else []))
def test_nees_over_20_runs_lies_in_its_95_percent_interval(dur, settle, rate_model):
    """The 20-run average NEES per epoch against chi2(12 x 20)/20, early and in the settled window; and per axis
    the rms of error/sigma over runs and settled epochs near 1. A run's settled epochs are one slow error
    process (about one independent sample per run and axis), so 20 runs put the per-axis figure in ~[0.7, 1.3]
    for an honest covariance; 2x too wide (0.5) fails. 300 s keeps it short; VISNAV_LONG=1 adds 900 s.
    Eq. 55 with the observer's eq. 53 inertia (the default); VISNAV_LONG=1 adds the random walk."""
    runs = 20
    t, nees, z2 = _nees_runs(runs, dur, {"rate_model": rate_model})
    avg = nees.mean(axis=0)
    lo, hi = chi2.ppf(0.025, 12 * runs) / runs, chi2.ppf(0.975, 12 * runs) / runs
    check = np.searchsorted(t, np.linspace(30.0, settle, 10))
    inside = (avg[check] >= lo) & (avg[check] <= hi)
    assert inside.sum() >= 8, (avg[check], lo, hi)  # each epoch has a 5 % chance to fall outside
    settled = t >= settle
    assert np.mean((avg[settled] >= lo) & (avg[settled] <= hi)) > 0.6
    assert lo <= avg[settled].mean() <= hi, (avg[settled].mean(), lo, hi)
    z = np.sqrt(z2[:, settled].mean(axis=(0, 1)))  # attitude, rate, position, velocity per axis
    assert np.all((z > 0.7) & (z < 1.4)), np.round(z, 2)


@pytest.mark.parametrize("name", ["paper.toml", "close_eccentric.toml"])
def test_converges_from_the_paper_initial_errors_within_its_covariance(name):
    dur = 900.0 if LONG else 600.0
    s = sim(name, dur, 1)
    res = mekf.run(s.target, s.meas, paper_initial_state(s.truth.state(0), 1))
    est = res.estimates
    assert np.all(np.isfinite(est.q)) and np.all(np.isfinite(est.sig_att_deg))
    att = np.degrees(attitude_error(est.q, s.truth.q))
    pos = est.p_m - s.truth.p_m
    late = est.t_s > dur - 200
    assert np.sqrt(np.mean(att[late] ** 2, 0)).max() < 0.2
    assert np.sqrt(np.mean(pos[late] ** 2, 0)).max() < 0.03
    # and honestly inside its own sigma
    z = np.abs(np.concatenate([att / est.sig_att_deg, pos / est.sig_p_m], -1))[est.t_s > 60]
    assert np.mean(z < 3.0) > 0.97


def _bound(s, t_eval, inertia=(100.0, 120.0, 130.0)):
    """The posterior bound along the simulation's truth with the truth's eq. 55 (eq. 52 inertia), its visibility
    and its master frame."""
    from visnav_lab.nav.bounds import posterior_bound

    master = None if s.meas.q_master is None else (s.meas.q_master, s.meas.w_master)
    return posterior_bound(s.target, s.truth, t_eval, rate_matrix=np.diag(0.02 / np.asarray(inertia)),
                           mask=~np.isnan(s.meas.xy_m[..., 0]), master=master)


def test_at_the_paper_bounds_where_the_noise_allows():
    """Settled (after 600 s of the 900 s run) position within the paper's 1 cm or the filter's own 1.5 sigma,
    attitude within the paper's 0.3/0.05/0.05 deg or 1.5 sigma: the sigma says what the noise allows; and the
    sigma is the posterior bound's (eq. 55 with the truth's inertia, no process noise) within 1.35x."""
    dur = 900.0 if LONG else 700.0
    s = sim("paper.toml", dur, 4)
    est = mekf.estimate(s.target, s.meas, paper_initial_state(s.truth.state(0), 4))
    settled = est.t_s >= 600.0
    att = np.degrees(attitude_error(est.q, s.truth.q))[settled]
    pos = (est.p_m - s.truth.p_m)[settled]
    rms_att, rms_pos = np.sqrt(np.mean(att**2, 0)), np.sqrt(np.mean(pos**2, 0))
    sig_att, sig_pos = est.sig_att_deg[settled].mean(0), est.sig_p_m[settled].mean(0)
    assert np.all(rms_att <= np.maximum([0.3, 0.05, 0.05], 1.5 * sig_att)), (rms_att, sig_att)
    assert np.all(rms_pos <= np.maximum(0.01, 1.5 * sig_pos)), (rms_pos, sig_pos)
    b = _bound(s, [0.5 * (600.0 + dur)])
    assert np.all(sig_att <= 1.35 * b["sig_att_deg"][0]), (sig_att, b["sig_att_deg"][0])
    assert np.all(sig_pos <= 1.35 * b["sig_pos_m"][0]), (sig_pos, b["sig_pos_m"][0])


def test_covariance_across_the_line_of_sight_is_the_bound_over_the_tracked_hour():
    """On the paper's tracked hour eq. 14 is exact (no unmodelled force in the simulation): the MEKF's position
    and velocity sigma follow the posterior bound (measured 1.00-1.11x at 1800 s, 1.00-1.18x at 3600 s). The
    earlier q_accel = 1e-14 m^2/s^3 kept them up to 2x wider across the line of sight at 1800 s (4.9x at 3600 s:
    sigma_v(z) 2.29 vs 0.47 um/s), the NEES at 7.1 on four runs of the hour, below its interval. Half the hour
    keeps the test short."""
    s = sim("paper.toml", 1800.0, 1)
    est = mekf.estimate(s.target, s.meas, paper_initial_state(s.truth.state(0), 1))
    t_eval = [1200.0, 1800.0]
    b = _bound(s, t_eval)
    k = np.searchsorted(est.t_s, np.asarray(t_eval) - 1e-9)
    for name, sig, bound in (("position", est.sig_p_m[k], b["sig_pos_m"]), ("velocity", est.sig_v_mps[k],
                                                                               b["sig_vel_mps"])):
        ratio = sig / bound
        assert np.all((ratio > 0.9) & (ratio < 1.3)), (name, np.round(ratio, 2))


def test_eq55_with_the_true_inertia_is_at_the_posterior_bound_and_the_random_walk_above_it():
    """Told the truth's eq. 52 inertia (eq. 55 exact, no alpha, no process noise) the MEKF's settled attitude
    sigma IS the posterior bound (within 5 %) and its errors are of that size; the default (eq. 53 inertia with
    alpha for the mismatch) is within 1.35x; the random walk (no eq. 55) has a larger sigma than either."""
    s = sim("paper.toml", 700.0, 5)
    init = paper_initial_state(s.truth.state(0), 5)
    exact = {"inertia_kgm2": [100.0, 120.0, 130.0], "inertia_rel_sigma": 0.0, "q_rate": 0.0}
    sig = {}
    settled = s.meas.t_s >= 600.0
    for name, st in (("exact", exact), ("default", {}), ("random_walk", {"rate_model": "random_walk"})):
        est = mekf.estimate(s.target, s.meas, init, st)
        sig[name] = est.sig_att_deg[settled].mean(0)
        if name == "exact":
            att = np.degrees(attitude_error(est.q, s.truth.q))[settled]
            rms = np.sqrt(np.mean(att**2, 0))
    b = _bound(s, [650.0])["sig_att_deg"][0]
    assert np.all(np.abs(sig["exact"] / b - 1) < 0.05), (sig["exact"], b)
    assert np.all((rms > 0.4 * b) & (rms < 2.0 * b)), (rms, b)  # one run: ~1 sample of a slow error per axis
    assert np.all(sig["default"] <= 1.35 * b), (sig["default"], b)
    assert np.all(sig["random_walk"] > sig["default"]) and np.all(sig["default"] > sig["exact"]), sig


def test_outlier_dropout_gap_and_empty_epochs():
    s = sim("paper.toml", 600.0, 2)
    sig = s.target.sensor.sigma_m
    xy = s.meas.xy_m.copy()
    t = s.meas.t_s
    k_out = int(np.searchsorted(t, 250.0))
    xy[k_out, 1] += 30 * sig  # a reflection (10 mrad)
    xy[k_out + 40, 3] -= 3000 * sig  # a gross one
    xy[(t >= 300) & (t < 360), 2] = np.nan  # beacon 3 out for a minute
    xy[(t >= 380) & (t < 385)] = np.nan  # five seconds with no beacon
    keep = ~((t >= 400) & (t < 410))  # ten seconds of epochs missing
    mst = {} if s.meas.q_master is None else {"q_master": s.meas.q_master[keep], "w_master": s.meas.w_master[keep]}
    meas = Measurements(t[keep], xy[keep], **mst)
    res = mekf.run(s.target, meas, paper_initial_state(s.truth.state(0), 2))
    est = res.estimates
    assert np.all(np.isfinite(est.q)) and np.all(np.isfinite(est.p_m)) and np.all(np.isfinite(est.sig_p_m))
    k2 = np.flatnonzero(keep)
    kk = int(np.searchsorted(meas.t_s, t[k_out]))
    assert est.status[kk] == "outlier rejected: beacon 2"
    assert est.status[kk + 40] == "outlier rejected: beacon 4"
    assert sum("rejected" in e for e in est.events) >= 2
    drop = (meas.t_s >= 300) & (meas.t_s < 360)
    assert np.all(est.status[drop] == "ok") and np.all(est.n_beacons[drop] == 3)  # three beacons still update
    empty = (meas.t_s >= 380) & (meas.t_s < 385)
    assert np.all(est.status[empty] == "propagated: no beacons") and np.all(est.n_beacons[empty] == 0)
    err = error12(res, type(s.truth)(s.truth.t_s[k2], s.truth.q[k2], s.truth.p_m[k2], s.truth.v_mps[k2],
                                     s.truth.w_radps[k2]))
    z = np.abs(err) / np.sqrt(np.diagonal(res.P[:, SEL12][:, :, SEL12], axis1=1, axis2=2))
    assert np.mean(z[meas.t_s > 60] < 3.5) > 0.98
    assert np.nanmax(res.nis[meas.t_s > 60] / res.nis_dof[meas.t_s > 60]) < 10  # no outlier got in


def test_unknown_setting_names_the_key():
    s = sim("paper.toml", 10.0, 1)
    with pytest.raises(ValueError, match="'q_gyro'"):
        mekf.estimate(s.target, s.meas, paper_initial_state(s.truth.state(0), 0), {"q_gyro": 1.0})
    with pytest.raises(ValueError, match="q_rate"):
        mekf.estimate(s.target, s.meas, paper_initial_state(s.truth.state(0), 0), {"q_rate": -1.0})


def test_discretisation_matches_the_continuous_model():
    """exp(F h) of the attitude chain and Q are those of the integrator chain (checked against expm/Van Loan)."""
    from scipy.linalg import expm

    w = np.array([1e-3, -2e-3, 5e-4])
    h = 0.25
    F = np.zeros((9, 9))
    F[0:3, 0:3] = -np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    F[0:3, 3:6] = np.eye(3)
    F[3:6, 6:9] = np.eye(3)
    assert np.abs(mekf.attitude_transition(w, h) - expm(F * h)).max() < 10 * (np.linalg.norm(w) * h) ** 3  # 2nd order
    q_r, q_a, q_acc = 1e-12, 1e-16, 1e-10
    Fz = F.copy()
    Fz[0:3, 0:3] = 0.0
    G = np.zeros((9, 6))
    G[3:6, 0:3] = np.eye(3)
    G[6:9, 3:6] = np.eye(3)
    Qc = np.diag([q_r] * 3 + [q_a] * 3)
    M = expm(np.block([[-Fz, G @ Qc @ G.T], [np.zeros((9, 9)), Fz.T]]) * h)  # Van Loan
    Qd = M[9:, 9:].T @ M[:9, 9:]
    a = np.array([2e-4, 1.7e-4, 1.5e-4])  # eq. 55: lambda I^-1 with lambda = 0.02 and eq. 52's inertia
    Fa = F.copy()
    Fa[3:6, 3:6] = np.diag(a)
    assert np.abs(mekf.attitude_transition(w, h, a) - expm(Fa * h)).max() < 10 * (np.linalg.norm(w) * h) ** 3
    # eq. 55 with the inertia correction d (the run's step): F = [[-W, I, 0], [0, diag(a + d), diag(w)], [0, 0, 0]]
    d = np.array([-1.8e-5, 7e-6, -1.1e-5])
    Phi = np.eye(15)
    Phi[0:9, 0:9] = mekf.attitude_transition(w, h, a)
    w_mid, w_new = mekf.eq55_step(Phi, a, d, w, h)
    assert np.allclose(w_new, np.exp((a + d) * h) * w, rtol=1e-14) and np.allclose(w_mid, np.exp((a + d) * h / 2) * w)
    Fd = np.zeros((9, 9))
    Wm = np.array([[0, -w_mid[2], w_mid[1]], [w_mid[2], 0, -w_mid[0]], [-w_mid[1], w_mid[0], 0]])
    Fd[0:3, 0:3], Fd[0:3, 3:6], Fd[3:6, 3:6], Fd[3:6, 6:9] = -Wm, np.eye(3), np.diag(a + d), np.diag(w_mid)
    E = expm(Fd * h)
    scale = np.abs(E) + np.abs(w).max() * h  # d-columns carry a factor |w|
    assert np.max(np.abs(Phi[0:9, 0:9] - E) / scale) < 1e-5, np.max(np.abs(Phi[0:9, 0:9] - E) / scale)
    for aa in (np.zeros(3), a):  # the run's plain-float rows (random_walk: a = 0) = the transition's first block row
        rows = np.array(mekf._attitude_rows(w.tolist(), h, aa.tolist(), [1.0, 1.0, 1.0]))
        assert np.allclose(rows, mekf.attitude_transition(w, h, aa)[0:3], rtol=1e-14, atol=1e-18)
    Q = mekf.process_noise(h, q_r, q_a, q_acc)
    assert np.allclose(Q[:9, :9], Qd, rtol=1e-9, atol=1e-30)
    assert np.all(np.linalg.eigvalsh(Q) >= -1e-30)


@pytest.mark.parametrize("key, value", [
    ("gate_alpha", 2.0), ("gate_alpha", 0.0), ("gate_alpha", 0.5), ("iekf_max_iterations", 0),
    ("iekf_max_iterations", 2.5), ("init_sigma_att_deg", 0.0), ("init_sigma_pos_m", -1.0),
    ("init_sigma_vel_mps", 0), ("init_sigma_rate_degps", float("inf")), ("init_sigma_alpha_degps2", 0.0),
    ("q_rate", -1e-14), ("q_accel", float("nan")), ("iekf_threshold_rad", 0.0), ("lost_track_epochs", 1),
    ("lost_track_nis", 0.5), ("q_alpha", "small"), ("rate_model", "gyro"), ("rate_model_lambda", -0.1),
    ("inertia_kgm2", [100.0, 0.0, 130.0]), ("inertia_kgm2", [100.0, 120.0]), ("inertia_rel_sigma", -1.0),
    ("q_alpha", -1e-20),
])
def test_bad_setting_is_refused_naming_key_and_range(key, value):
    s = sim("paper.toml", 5.0, 1)
    with pytest.raises(ValueError, match=rf"mekf setting '{key}' must be .*(>|in|\[).*got"):
        mekf.estimate(s.target, s.meas, paper_initial_state(s.truth.state(0), 1), {key: value})


@pytest.mark.parametrize("angle_deg", [120.0, 180.0])
def test_far_start_recovers_through_glsdc_and_is_never_confidently_wrong(angle_deg):
    """From 120 or 180 deg the gate rejects every point; the filter says so, restarts from the frame's GLSDC
    pose and ends within its sigma; no "ok" epoch is far outside its own covariance."""
    s = sim("paper.toml", 120.0, 1)
    s0 = s.truth.state(0)
    q0 = quat_mul(rotvec_to_quat(np.radians(angle_deg) * np.array([0.6, 0.0, 0.8])), s0.q)
    est = mekf.estimate(s.target, s.meas, State(0.0, q0, s0.p_m, s0.v_mps, s0.w_radps))
    assert "lost track: re-initialised from GLSDC" in est.status
    assert any("lost track" in e and "GLSDC" in e for e in est.events)
    att = np.degrees(np.linalg.norm(attitude_error(est.q, s.truth.q), axis=-1))
    sig = np.linalg.norm(est.sig_att_deg, axis=-1)
    assert att[-1] < 3 * sig[-1] and att[-1] < 1.0, (att[-1], sig[-1])
    ok = est.status == "ok"
    assert ok[-100:].all()
    assert np.all(att[ok] < 5 * sig[ok]), np.max(att[ok] / sig[ok])
    # the GLSDC pose (solved in the tracking master frame m) is turned to L for the state: right after the
    # re-initialisation the position is the frame's (~1 m off), not the frame's rotated the wrong way (~40 m)
    k = int(np.flatnonzero(est.status == "lost track: re-initialised from GLSDC")[0])
    assert np.linalg.norm(est.p_m[k] - s.truth.p_m[k]) < 5.0, (est.t_s[k], est.p_m[k] - s.truth.p_m[k])


def test_start_at_the_truth_on_the_tracked_case_stays_at_the_truth():
    """Started at the truth with a tight covariance on the tracked paper case (master != LVLH), the start is
    turned from m to L correctly: every epoch "ok" and the position within 1 cm of the truth from the start."""
    s = sim("paper.toml", 120.0, 1)
    assert s.meas.q_master is not None
    tight = {"init_sigma_att_deg": 0.01, "init_sigma_pos_m": 0.01, "init_sigma_vel_mps": 1e-4,
             "init_sigma_rate_degps": 1e-4}
    est = mekf.estimate(s.target, s.meas, s.truth.state(0), tight)
    assert np.all(est.status == "ok"), sorted(set(est.status))
    dp = np.linalg.norm(est.p_m - s.truth.p_m, axis=1)
    assert np.all(dp[:40] < 0.01), dp[:40].max()


def test_noise_level_too_small_is_lost_track_not_silent():
    """sigma_m 10x too small: "lost track", NaN where GLSDC has no pose either, never "ok" far outside sigma."""
    s = sim("paper.toml", 60.0, 1)
    target = replace(s.target, sensor=replace(s.target.sensor, sigma_m=s.target.sensor.sigma_m / 10))
    est = mekf.estimate(target, s.meas, paper_initial_state(s.truth.state(0), 1))
    lost = np.char.startswith(est.status, "lost track")
    assert lost.sum() > 0.1 * len(lost) and any("check sigma_m" in st for st in est.status[lost])
    assert np.all(np.isnan(est.q[np.char.startswith(est.status, "lost track: no GLSDC pose")]))
    ok = (est.status == "ok") & (est.t_s > 2.0)
    assert ok.mean() < 0.05
    att = np.degrees(np.linalg.norm(attitude_error(est.q, s.truth.q), axis=-1))
    assert np.all(att[ok] < 5 * np.linalg.norm(est.sig_att_deg[ok], axis=-1))
    assert any("lost track" in e for e in est.events)


# -- a master frame that is not LVLH (Measurements.q_master/w_master) -----------------------------------------

def test_rotating_master_converges_within_its_covariance_and_ignoring_it_does_not():
    """A master frame turning at 1 mrad/s relative to LVLH (a tracking master turns at n = 1.1 mrad/s), truth and
    image points built with scipy and finite differences: every one of the 12 states within 3.5 of its own sigma
    (p, v and their covariance in master components), converged; the same points without q_master (eq. 14 in a
    turning frame) end far outside its sigma. The master here turns w^m too (w^m = w_L^m + C w^L, not eq. 55
    between m and s): the random-walk rate model. (The simulator's tracking master keeps eq. 55 between m and s:
    the paper-scenario tests run eq. 55 through the master frame.)"""
    s = lvlh_paper(240.0, 1)
    assert s.meas.q_master is None
    meas, truth = rotating_master_case(s, 1e-3, 7, c0_rotvec=(0.0, np.radians(3.0), 0.0))
    st = {"rate_model": "random_walk"}
    init = paper_initial_state(truth.state(0), 3)
    res = mekf.run(s.target, meas, init, st)
    est = res.estimates
    assert any("LVLH" in e for e in est.events)
    assert np.all(est.status[est.t_s > 10] == "ok")
    z = np.abs(error12(res, truth)) / np.sqrt(np.diagonal(res.P[:, SEL12][:, :, SEL12], axis1=1, axis2=2))
    late = est.t_s > 60
    assert np.mean(z[late] < 3.5) > 0.99, np.mean(z[late] < 3.5, axis=0)
    pos = np.linalg.norm(est.p_m - truth.p_m, axis=-1)
    assert np.linalg.norm(init.p_m - truth.p_m[0]) > 5.0 and pos[-1] < 0.2, pos[-1]  # measured 0.13 m
    blind = mekf.run(s.target, Measurements(meas.t_s, meas.xy_m), init, st)
    zb = np.abs(error12(blind, truth)) / np.sqrt(np.diagonal(blind.P[:, SEL12][:, :, SEL12], axis1=1, axis2=2))
    assert np.mean(zb[late] < 3.5) < 0.9, np.mean(zb[late] < 3.5)


def test_auto_rate_model_follows_what_the_target_says():
    """rate_model "auto" (the default): eq. 55 with the target's [attitude] lambda, the random walk for a target
    whose secondary follows another model, the random walk when the target says nothing (real data); an explicit
    setting wins; the events say which and why."""
    s = sim("paper.toml", 5.0, 1)
    init = paper_initial_state(s.truth.state(0), 1)
    eq53 = np.array(mekf.EQ53_INERTIA_KGM2)
    assert s.target.settings["attitude"] == {"model": "eq55", "lambda": 0.02}  # the simulation says so

    def run(att, settings=None):
        base = {k: v for k, v in s.target.settings.items() if k != "attitude"}
        tg = replace(s.target, settings={**base, **({} if att is None else {"attitude": att})})
        return mekf.run(tg, s.meas, init, settings)

    r = run(None)
    assert r.rate_model == "random_walk" and np.all(r.rate_matrix == 0)
    assert any("rate model random walk" in e and "no [attitude]" in e for e in r.estimates.events)
    r = mekf.run(s.target, s.meas, init)
    assert r.rate_model == "eq55" and np.allclose(r.rate_matrix, 0.02 / eq53)
    r = run({"model": "eq55", "lambda": 0.01})
    assert r.rate_model == "eq55" and np.allclose(r.rate_matrix, 0.01 / eq53)
    assert any("rate model eq. 55 (lambda 0.01" in e and "lambda 0.01 from it" in e for e in r.estimates.events)
    r = run({"model": "eq55", "lambda": 0.01}, {"rate_model_lambda": 0.03})
    assert np.allclose(r.rate_matrix, 0.03 / eq53)
    r = run({"model": "euler"})
    assert r.rate_model == "random_walk" and np.all(r.rate_matrix == 0)
    assert any("random walk" in e and "'euler'" in e for e in r.estimates.events)
    assert run({"model": "euler"}, {"rate_model": "eq55"}).rate_model == "eq55"
    with pytest.raises(ValueError, match="lambda"):
        run({"model": "eq55", "lambda": "big"})


def test_a_written_case_tells_the_estimators_its_rate_model(tmp_path):
    """Through the files: simulate's target.toml carries [attitude] (close_eccentric: eq55, lambda 0.01) and the
    MEKF (auto) and the observer run eq. 55 with 0.01, as their events say; the same case with the [attitude]
    table deleted (what real data looks like) gives the MEKF the random walk and the observer its default."""
    from visnav_lab import case
    from visnav_lab.nav import observer

    s = sim("close_eccentric.toml", 5.0, 2)
    folder = case.write_case(tmp_path / "case", s.target, s.meas, s.truth)
    text = (folder / "target.toml").read_text()
    assert '[attitude]\nmodel = "eq55"\nlambda = 0.01\n' in text
    init = paper_initial_state(s.truth.state(0), 2)
    tg = case.read_target(folder / "target.toml")
    ev = mekf.estimate(tg, s.meas, init, tg.settings.get("mekf")).events
    assert any(e.startswith("mekf: rate model eq. 55 (lambda 0.01,") and "[attitude]" in e for e in ev), ev
    ev = observer.estimate(tg, s.meas, init, tg.settings.get("observer")).events
    assert any("lambda 0.01 (the target's [attitude])" in e for e in ev), ev
    # the observer's explicit setting wins over the target
    ev = observer.estimate(tg, s.meas, init, {**tg.settings.get("observer", {}), "rate_model_lambda": 0.03}).events
    assert any("lambda 0.03 (the rate_model_lambda setting)" in e for e in ev), ev
    start, end = text.index("[attitude]"), text.index("lambda = 0.01\n") + len("lambda = 0.01\n")
    (folder / "target.toml").write_text(text[:start] + text[end:])
    bare = case.read_target(folder / "target.toml")
    assert "attitude" not in bare.settings
    ev = mekf.estimate(bare, s.meas, init, bare.settings.get("mekf")).events
    assert any(e.startswith("mekf: rate model random walk") and "no [attitude]" in e for e in ev), ev
    ev = observer.estimate(bare, s.meas, init, bare.settings.get("observer")).events
    assert any("lambda 0.02 (the default: the target has no [attitude] table)" in e for e in ev), ev


def test_bench_prints_the_same_run_baseline_ratio_and_the_load():
    """`visnav-lab bench --only estimators`: beside each speed, its ratio to a plain 15-state Kalman filter timed
    interleaved in the same run, and the load average in the printed figure's name."""
    from visnav_lab.bench_nav_filters import bench_estimators

    out = bench_estimators(duration_s=20.0, repeats=1)
    names = [f["name"] for f in out["figures"]]
    for est in ("observer", "mekf", "mekf (random_walk)"):
        d = out[est]
        assert d["reference_seconds"] > 0 and d["ratio_to_reference"] == d["seconds"] / d["reference_seconds"]
        (ratio,) = [f for f in out["figures"] if f["name"] == f"{est} time / plain 15-state EKF (same run)"]
        assert ratio["value"] == d["ratio_to_reference"] and ratio["target"].startswith("<=")
        assert any(n.startswith(f"{est} speed (load ") and n.endswith(" cpus)") for n in names), names
