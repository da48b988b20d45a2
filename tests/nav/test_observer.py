"""The paper's observer (eqs. 39-51): gains, the lines-of-sight solution, convergence, stability, bad data.

Truth comes from the simulator (two inertial two-body orbits, eq. 55 attitude), never from eq. 14.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tests.nav.rotating_master import rotating_master_case, truth_rows
from tests.nav.scenarios import LONG, sim
from visnav_lab.nav import observer
from visnav_lab.nav.initial import paper_initial_state
from visnav_lab.nav.rotations import attitude_error, quat_mul, quat_normalize, rotvec_to_quat
from visnav_lab.nav.types import Measurements, State


def errors(est, truth):
    att = np.degrees(np.linalg.norm(attitude_error(est.q, truth.q), axis=-1))
    return att, np.linalg.norm(est.p_m - truth.p_m, axis=-1), np.degrees(np.abs(est.w_radps - truth.w_radps)).max(-1)


def test_design_rule_places_the_linearised_poles():
    s = {"attitude_bandwidth_radps": 0.02, "attitude_damping": 0.7, "position_bandwidth_radps": 0.01,
         "position_damping": 0.7}
    g = observer.design_gains(s)
    A, P = observer.error_dynamics(g, mean_motion_radps=2 * np.pi / 5676.8)
    ev = np.linalg.eigvals(A)
    assert np.all(ev.real < 0)
    # the placed poles -w, -zeta w +- i w sqrt(1 - zeta^2) appear (per axis), perturbed only by Lambda, H and M
    wanted = np.array([-0.02, -0.014 + 0.02j * np.sqrt(1 - 0.49), -0.014 - 0.02j * np.sqrt(1 - 0.49)])
    for p in wanted:
        assert np.min(np.abs(ev - p)) < 0.06 * 0.02
    # the fourth (bias) state adds a slow mode: rate and bias trade places at a constant sum, decaying with M
    slow = ev[np.abs(ev) < 1e-3]
    assert len(slow) == 3 and np.all(slow.real < 0)
    evp = np.linalg.eigvals(P)
    assert np.all(evp.real < 0)
    assert np.min(np.abs(evp - (-0.007 + 0.01j * np.sqrt(0.51)))) < 0.1 * 0.01  # orbit terms n^2 << w_p^2
    # a bias share outside [0, 1) or a negative bandwidth is refused, naming the key
    with pytest.raises(ValueError, match="bias_fraction"):
        observer.design_gains({"bias_fraction": 1.5})
    with pytest.raises(ValueError, match="position_bandwidth_radps"):
        observer.design_gains({"position_bandwidth_radps": -1})


def test_unknown_setting_names_the_key():
    s = sim("paper.toml", 10.0, 1)
    init = paper_initial_state(s.truth.state(0), 0)
    with pytest.raises(ValueError, match="'gain_k'"):
        observer.estimate(s.target, s.meas, init, {"gain_k": 1.0})


def test_los_solution_is_the_exact_pose_from_far_starts():
    s = sim("paper.toml", 10.0, 1)
    X = s.target.beacons_m
    rng = np.random.default_rng(3)
    K = 50
    q_true = quat_normalize(rng.normal(size=(K, 4)))
    p_true = np.array([94.0, 30.0, 30.0]) + rng.normal(size=(K, 3))
    r = p_true[:, None, :] + np.einsum("kij,nj->kni", observer.quat_to_dcm(q_true), X)
    u = r / np.linalg.norm(r, axis=-1, keepdims=True)
    # starts 20 deg and 8 m away
    q0 = quat_normalize(quat_mul(rotvec_to_quat(np.radians(20) * rng.normal(size=(K, 3)) / np.sqrt(3)), q_true))
    p0 = p_true + 8.0 * rng.normal(size=(K, 3)) / np.sqrt(3)
    q, p, ok = observer.los_solutions(q0, p0, u, np.ones((K, 4), bool), X, iterations=20)
    assert ok.all()
    assert np.degrees(np.abs(attitude_error(q, q_true))).max() < 1e-6
    assert np.abs(p - p_true).max() < 1e-6


def test_sign_of_dq0_takes_the_shorter_rotation():
    """-q_m is the same attitude: the feedback must not change (sign(dq4) in eqs. 45-49)."""
    g = observer.design_gains()
    ga = tuple(tuple(float(c) for c in a) for a in (g.K_v, g.K_p, g.K_T, g.K_b, g.Lambda, g.H, g.M))
    x = list(quat_normalize(np.array([0.1, -0.2, 0.3, 0.9]))) + [1e-3, 0, 0] + [0.0] * 6
    qm = quat_normalize(np.array([0.12, -0.18, 0.33, 0.88]))
    a = observer._att_rhs(x, tuple(qm), ga)
    b = observer._att_rhs(x, tuple(-qm), ga)
    assert np.allclose(a, b) and np.abs(np.array(a[4:7])).max() > 0


@pytest.mark.parametrize("name", ["paper.toml", "close_eccentric.toml"])
def test_converges_from_the_paper_initial_errors(name):
    dur = 900.0 if LONG else 600.0
    s = sim(name, dur, 1)
    init = paper_initial_state(s.truth.state(0), 1)
    est = observer.estimate(s.target, s.meas, init)
    assert np.all(np.isfinite(est.q)) and np.all(np.isfinite(est.p_m))
    att, pos, rate = errors(est, s.truth)
    late = est.t_s > dur - 150
    assert att[0] > 20 and pos[0] > 1.0  # the paper's start: ~26 deg, 10 % of the range
    assert att[late].max() < 1.0, att[late].max()
    assert pos[late].max() < 0.6, pos[late].max()
    assert rate[late].max() < 0.01  # deg/s
    assert (est.status == "ok").mean() > 0.99


def test_stable_for_20_random_initial_attitudes_up_to_90_deg():
    s = sim("paper.toml", 350.0, 3)
    rng = np.random.default_rng(5)
    s0 = s.truth.state(0)
    for _ in range(20):
        axis = rng.normal(size=3)
        angle = np.radians(rng.uniform(5.0, 90.0))
        q0 = quat_mul(rotvec_to_quat(angle * axis / np.linalg.norm(axis)), s0.q)
        init = State(0.0, q0, s0.p_m, s0.v_mps, s0.w_radps)
        est = observer.estimate(s.target, s.meas, init)
        att = np.degrees(np.linalg.norm(attitude_error(est.q, s.truth.q), axis=-1))
        assert np.all(np.isfinite(att))
        assert att.max() <= np.degrees(angle) + 1.0  # no excursion beyond the start
        # the slow modes (bias and torque states, time constants 2000 s and 20000 s) leave ~5 % of the start's
        # angle at 350 s (measured 0.052 x angle at worst: 4.4 deg from 85 deg)
        assert att[-40:].max() < 0.06 * np.degrees(angle) + 0.2, (np.degrees(angle), att[-40:].max())


def _with_bad_data(s, k_outlier: int, beacon_col: int):
    xy = s.meas.xy_m.copy()
    t = s.meas.t_s
    xy[k_outlier, beacon_col] += 30 * s.target.sensor.sigma_m  # a reflection: 0.1 mm on the focal plane (10 mrad)
    xy[k_outlier + 40, beacon_col] -= 3000 * s.target.sensor.sigma_m  # and a gross one (1 rad)
    xy[(t >= 300) & (t < 360), 2] = np.nan  # beacon 3 out for 60 s
    keep = ~((t >= 400) & (t < 410))  # ten seconds of epochs missing entirely
    qm = None if s.meas.q_master is None else s.meas.q_master[keep]  # the tracked master's attitude goes along
    wm = None if s.meas.w_master is None else s.meas.w_master[keep]
    return Measurements(t[keep], xy[keep], q_master=qm, w_master=wm), keep


def test_outlier_dropout_and_gap_are_handled_and_reported():
    s = sim("paper.toml", 600.0, 2)
    init = paper_initial_state(s.truth.state(0), 2)
    clean = observer.estimate(s.target, s.meas, init)
    k_out = int(np.searchsorted(s.meas.t_s, 250.0))
    meas, keep = _with_bad_data(s, k_out, 1)
    est = observer.estimate(s.target, meas, init)
    assert np.all(np.isfinite(est.q)) and np.all(np.isfinite(est.p_m)) and np.all(np.isfinite(est.v_mps))
    assert "outlier rejected: beacon 2" in est.status[k_out]
    assert "outlier rejected: beacon 2" in est.status[k_out + 40]
    assert any("outlier" in e for e in est.events)
    drop = (meas.t_s >= 300) & (meas.t_s < 360)
    assert np.all(np.char.startswith(est.status[drop], "no update"))  # 3 beacons: no deterministic solution
    assert np.all(est.n_beacons[drop] == 0)
    truth_k = np.flatnonzero(keep)
    att, pos, _ = errors(est, replace(s.truth, t_s=s.truth.t_s[truth_k], q=s.truth.q[truth_k],
                                      p_m=s.truth.p_m[truth_k], v_mps=s.truth.v_mps[truth_k],
                                      w_radps=s.truth.w_radps[truth_k]))
    att_c, pos_c, _ = errors(clean, s.truth)
    late = meas.t_s > 500
    assert att[late].max() < 2 * att_c[s.meas.t_s > 500].max() + 0.2
    assert pos[late].max() < 2 * pos_c[s.meas.t_s > 500].max() + 0.2


def test_no_beacons_at_all_runs_open_loop_with_a_status():
    s = sim("paper.toml", 60.0, 1)
    xy = s.meas.xy_m.copy()
    xy[100:140] = np.nan
    est = observer.estimate(s.target, replace(s.meas, xy_m=xy), paper_initial_state(s.truth.state(0), 1))
    assert np.all(np.isfinite(est.q))
    assert all(st.startswith("no update: fewer than 4 beacons") for st in est.status[100:140])
    assert any("without a measurement update" in e for e in est.events)


def test_initial_states_paper_errors_and_glsdc_start():
    from visnav_lab.nav.initial import glsdc_initial_state

    s = sim("paper_lvlh.toml", 120.0, 1)  # the LVLH geometry: the truth's velocity along y only
    s0 = s.truth.state(0)
    init = paper_initial_state(s0, 7)
    # ~15 deg about each axis (composed: |phi| ~ 26 deg); rate 50 %, position 10 %, velocity 30 % of the norm
    assert 24 < np.degrees(np.linalg.norm(attitude_error(init.q, s0.q))) < 28
    for key, frac in (("w_radps", 0.5), ("p_m", 0.1), ("v_mps", 0.3)):
        d = getattr(init, key) - getattr(s0, key)
        assert np.isclose(np.linalg.norm(d), frac * np.linalg.norm(getattr(s0, key)), rtol=1e-12), key
    # the truth's velocity has zero x and z components: they get their share of the error all the same
    assert abs(s0.v_mps[0]) < 1e-9 and abs(s0.v_mps[2]) < 1e-9
    dv = np.array([paper_initial_state(s0, k).v_mps - s0.v_mps for k in range(20)])
    share = np.sqrt(np.mean(dv**2, 0)) / (0.3 * np.linalg.norm(s0.v_mps))
    assert np.all(share > 0.3), share  # ~0.58 per axis for a uniform direction
    assert not np.allclose(paper_initial_state(s0, 8).p_m, init.p_m)  # directions follow the seed
    assert np.allclose(paper_initial_state(s0, 7).p_m, init.p_m)
    g = glsdc_initial_state(s.target, s.meas, window_s=60.0)
    # 240 GLSDC frames of 1.5-2 deg / 0.75-2.3 m each: the fit is good to a fraction of a frame's sigma
    assert np.degrees(np.linalg.norm(attitude_error(g.q, s0.q))) < 1.5
    assert np.linalg.norm(g.p_m - s0.p_m) < 1.0
    assert np.linalg.norm(g.v_mps - s0.v_mps) < 0.05
    assert np.degrees(np.abs(g.w_radps - s0.w_radps)).max() < 0.02
    empty = Measurements(s.meas.t_s[:20], np.full_like(s.meas.xy_m[:20], np.nan))
    with pytest.raises(ValueError, match="GLSDC solutions"):
        glsdc_initial_state(s.target, empty)


def test_with_five_beacons_the_outlier_epoch_still_updates():
    s = sim("close_eccentric.toml", 200.0, 1)
    xy = s.meas.xy_m.copy()
    k = int(np.searchsorted(s.meas.t_s, 150.0))
    xy[k, 2] += 30 * s.target.sensor.sigma_m
    est = observer.estimate(s.target, replace(s.meas, xy_m=xy), paper_initial_state(s.truth.state(0), 1))
    bid = int(s.target.beacon_ids[2])
    assert est.status[k] == f"outlier rejected: beacon {bid}"
    assert est.n_beacons[k] == len(s.target.beacon_ids) - 1
    assert (est.status == "ok").sum() >= len(est.status) - 3


@pytest.mark.parametrize("key, value", [
    ("hold_intervals", 0), ("hold_intervals", -1.0), ("hold_intervals", 0.5), ("outlier_alpha", 5.0),
    ("outlier_alpha", 0.0), ("outlier_alpha", 1.0), ("los_iterations", 0), ("los_iterations", 2.5),
    ("min_beacons", 3), ("min_beacons", 4.5), ("min_beacons", 5), ("substeps", 0), ("los_tolerance", 0.0),
    ("attitude_bandwidth_radps", 0.0), ("attitude_bandwidth_radps", "fast"), ("inertia_kgm2", [1.0, 2.0]),
    ("bias_fraction", 1.0), ("rate_model_lambda", -0.1), ("position_damping", float("nan")), ("lost_track_s", 0),
])
def test_bad_setting_is_refused_naming_key_and_range(key, value):
    s = sim("paper.toml", 5.0, 1)
    with pytest.raises(ValueError, match=rf"observer setting '{key}' must be .*(>|in|\[).*got"):
        observer.estimate(s.target, s.meas, paper_initial_state(s.truth.state(0), 1), {key: value})


def test_edge_settings_are_accepted():
    s = sim("paper.toml", 5.0, 1)
    est = observer.estimate(s.target, s.meas, paper_initial_state(s.truth.state(0), 1),
                            {"hold_intervals": 1, "min_beacons": 4, "los_iterations": 1, "outlier_alpha": 0.05})
    assert np.all(np.isfinite(est.q))


def test_noise_level_too_small_is_reported_not_blamed_on_an_outlier():
    """sigma_m 10x too small: nearly every epoch fails the reprojection test; the status says to check sigma_m."""
    s = sim("paper.toml", 40.0, 1)
    target = replace(s.target, sensor=replace(s.target.sensor, sigma_m=s.target.sensor.sigma_m / 10))
    est = observer.estimate(target, s.meas, paper_initial_state(s.truth.state(0), 1))
    late = est.t_s >= 12.0
    assert np.mean(np.char.find(est.status[late], "check sigma_m") >= 0) > 0.95
    assert not any(st.startswith("outlier rejected") for st in est.status[late])
    assert any("check sigma_m" in e for e in est.events)
    clean = observer.estimate(s.target, s.meas, paper_initial_state(s.truth.state(0), 1))
    assert not any("sigma_m" in st for st in clean.status)


# -- a master frame that is not LVLH (Measurements.q_master/w_master) -----------------------------------------

def test_rotating_master_position_is_the_lvlh_solution_turned_to_the_master_frame():
    """Noise-free: the position observer sees the same LVLH positions either way, so its estimate from a master
    frame turning at 2 mrad/s is the LVLH run's estimate turned by C_L^m, with v = dp/dt seen in m."""
    from visnav_lab.nav.rotations import quat_to_dcm

    s = sim("paper_lvlh.toml", 200.0, 1)  # an LVLH case, turned by the helper
    assert s.meas.q_master is None
    meas, truth = rotating_master_case(s, 2e-3, None)
    k0 = truth_rows(s)
    lvlh_init = paper_initial_state(s.truth.state(int(k0[0])), 1)
    lvlh = observer.estimate(s.target, Measurements(s.meas.t_s, image_points_of(s)), lvlh_init)
    # the same start in L (the paper's errors drawn there), turned to m by hand; the attitude start from m's truth
    Cm = quat_to_dcm(meas.q_master)
    p0 = Cm[0] @ lvlh_init.p_m
    v0 = Cm[0] @ lvlh_init.v_mps - np.cross(meas.w_master[0], p0)
    init = replace(paper_initial_state(truth.state(int(k0[0])), 1), p_m=p0, v_mps=v0)
    est = observer.estimate(s.target, meas, init)
    p_expect = np.einsum("kij,kj->ki", Cm, lvlh.p_m)
    v_expect = np.einsum("kij,kj->ki", Cm, lvlh.v_mps) - np.cross(meas.w_master, p_expect)
    assert np.abs(est.p_m - p_expect).max() < 1e-5, np.abs(est.p_m - p_expect).max()
    assert np.abs(est.v_mps - v_expect).max() < 1e-6, np.abs(est.v_mps - v_expect).max()
    assert any("LVLH" in e for e in est.events)
    # and it is the truth's (built by finite differences, not by frames.py) within the LVLH run's own error
    err = np.linalg.norm(est.p_m - truth.p_m[k0], axis=-1)
    err0 = np.linalg.norm(lvlh.p_m - s.truth.p_m[k0], axis=-1)
    assert np.abs(err - err0).max() < 1e-5
    assert err0[0] > 1.0 and err0[-1] < err0[0] / 3  # the start's error, and it converges


def image_points_of(s):
    """The LVLH case's noise-free image points (the pinhole of the helper above with C_L^m = I)."""
    sensor, X = s.target.sensor, np.asarray(s.target.beacons_m, float)
    from visnav_lab.nav.rotations import quat_to_dcm

    k = truth_rows(s)
    d = np.einsum("ij,knj->kni", np.asarray(sensor.C_focal_to_master, float).T,
                  s.truth.p_m[k][:, None, :] + np.einsum("kij,nj->kni", quat_to_dcm(s.truth.q[k]), X))
    return -sensor.focal_length_m * d[..., :2] / d[..., 2:3]


def test_rotating_master_converges_and_ignoring_its_attitude_does_not():
    """With the sensor's noise and a master turning at 1 mrad/s (a tracking master turns at n = 1.1 mrad/s): the
    observer converges as on the LVLH case; the same measurements without q_master (eq. 14 applied in a turning
    frame) leave a position error many times larger."""
    s = sim("paper_lvlh.toml", 600.0, 1)
    assert s.meas.q_master is None
    meas, truth = rotating_master_case(s, 1e-3, 7)
    k = truth_rows(s)
    init = paper_initial_state(truth.state(int(k[0])), 1)
    est = observer.estimate(s.target, meas, init)
    tr = replace(truth, t_s=truth.t_s[k], q=truth.q[k], p_m=truth.p_m[k], v_mps=truth.v_mps[k],
                 w_radps=truth.w_radps[k])
    att, pos, rate = errors(est, tr)
    late = est.t_s > 450
    assert att[0] > 20 and pos[0] > 1.0
    assert att[late].max() < 1.0, att[late].max()
    assert pos[late].max() < 0.6, pos[late].max()  # measured 0.34 m (the LVLH case: 0.31 m)
    assert rate[late].max() < 0.015, rate[late].max()  # deg/s; measured 0.0098 (the LVLH case: 0.0075)
    vel = np.linalg.norm(est.v_mps - tr.v_mps, axis=-1)
    blind = observer.estimate(s.target, Measurements(meas.t_s, meas.xy_m), init)
    _, pos_b, _ = errors(blind, tr)
    vel_b = np.linalg.norm(blind.v_mps - tr.v_mps, axis=-1)
    assert pos_b[late].max() > 3 * pos[late].max(), (pos_b[late].max(), pos[late].max())
    assert vel_b[late].max() > 3 * vel[late].max(), (vel_b[late].max(), vel[late].max())


def test_a_per_axis_position_bandwidth_is_per_master_axis():
    """A master frame turned 90 deg about LVLH y (close_eccentric's boresight, so the beacons stay in view): the
    bandwidth [a, b, b] per master axis is [b, b, a] per LVLH axis, so the noise-free estimate equals the LVLH
    run's with [b, b, a], turned to m; per LVLH axis it would have been the run with [a, b, b]."""
    from visnav_lab.nav.rotations import quat_to_dcm

    s = sim("close_eccentric.toml", 150.0, 1)
    assert s.meas.q_master is None
    meas, truth = rotating_master_case(s, 0.0, None, c0_rotvec=(0.0, np.pi / 2, 0.0))
    assert np.allclose(meas.w_master, 0.0)
    k0 = truth_rows(s)
    lvlh_init = paper_initial_state(s.truth.state(int(k0[0])), 1)
    Cm = quat_to_dcm(meas.q_master)
    init = replace(paper_initial_state(truth.state(int(k0[0])), 1), p_m=Cm[0] @ lvlh_init.p_m,
                   v_mps=Cm[0] @ lvlh_init.v_mps)
    est = observer.estimate(s.target, meas, init, {"position_bandwidth_radps": [0.004, 0.02, 0.02]})
    xy0 = Measurements(s.meas.t_s, image_points_of(s))
    same = observer.estimate(s.target, xy0, lvlh_init, {"position_bandwidth_radps": [0.02, 0.02, 0.004]})
    other = observer.estimate(s.target, xy0, lvlh_init, {"position_bandwidth_radps": [0.004, 0.02, 0.02]})
    p_same = np.einsum("kij,kj->ki", Cm, same.p_m)
    p_other = np.einsum("kij,kj->ki", Cm, other.p_m)
    assert np.abs(est.p_m - p_same).max() < 1e-5, np.abs(est.p_m - p_same).max()
    assert np.abs(est.p_m - p_other).max() > 0.1, np.abs(est.p_m - p_other).max()
