"""Self-calibration: observability by design, recovery of a rig that is off, the JSON hook."""

from __future__ import annotations

import json

import numpy as np
import pytest

from visnav_lab.rig import Geometry
from visnav_lab.selfcal import RigSpace, SelfCalOptions, estimate_rig, plan_observability, write_rig_estimate
from visnav_lab.selfcal.estimate import _holdout_rms, _Problem
from visnav_lab.selfcal.simulate import simulate_rig_points
from visnav_lab.sensor_model import SensorModel
from visnav_lab.synthetic import grid_points

GEO = Geometry(0.01, (1.5716, 0.0, 0.0), extra_beacons_m=((1.5, 0.4, 0.0), (1.5, -0.3, 0.35), (1.55, 0.1, -0.4)))
YAWS = (0.0, 90.0, 200.0)
ORDER = 12
ALWAYS_ABSORBED = ("focal_length_m", "mount_x_deg", "mount_y_deg", "mount_z_deg", "yaw_offset_deg", "beacon0_range_m")


def _grid(step: float = 5.0):
    return grid_points((-50, 50, step), (-50, 50, step))


def _perturbed(space: RigSpace) -> np.ndarray:
    """Rig off its survey by tenths of a degree and millimetres."""
    t = space.nominal.copy()
    t[:7] += [0.15, -0.2, 0.1, 0.1, -0.1, 0.05, 1e-4]
    for k, b in enumerate(space.beacons):
        rng = t[7 + 3 * k]
        t[7 + 3 * k] += 0.003
        t[8 + 3 * k] += np.degrees((-1) ** k * 0.004 / rng)
        t[9 + 3 * k] += np.degrees(0.003 / rng)
    return t


def test_plan_single_beacon_single_yaw_determines_nothing():
    r, p = _grid(4.0)
    out = plan_observability(GEO, r, p, 0.0, (0,))
    assert out["observable"] == []
    assert set(ALWAYS_ABSORBED) <= set(out["unobservable"])
    assert all(v["predicted_sigma"] > 0.1 * v["prior_sigma"] for v in out["parameters"].values())


def test_plan_several_yaws_determines_pitch_offset_but_never_focal_length():
    r, p = _grid(4.0)
    rr, pp = np.tile(r, 3), np.tile(p, 3)
    yy = np.repeat(YAWS, len(r))
    out = plan_observability(GEO, rr, pp, yy, (0,))
    assert "pitch_offset_deg" in out["observable"] and "beacon0_azimuth_deg" in out["observable"]
    assert set(ALWAYS_ABSORBED) <= set(out["unobservable"])
    # roll offset and the beacon's elevation are one rotation about the roll axis
    assert any({"roll_offset_deg", "beacon0_elevation_deg"} <= set(w["combination"]) for w in out["weak_directions"])
    assert out["yaws_deg"] == list(YAWS)


def test_plan_several_beacons_determines_their_azimuths():
    r, p = _grid(4.0)
    out = plan_observability(GEO, r, p, 0.0, (0, 1, 2, 3))
    assert {f"beacon{i}_azimuth_deg" for i in range(4)} <= set(out["observable"])
    assert "focal_length_m" in out["unobservable"]


@pytest.fixture(scope="module")
def multi_design():
    """Four beacons seen at once, swept at three yaws, with the rig off its survey."""
    space = RigSpace.for_rig(GEO, (0, 1, 2, 3))
    truth = _perturbed(space)
    r, p = _grid()
    # the session-2 sensor: the order-12 floor here is its noise floor (with the lateral sensor, the lab's
    # default, order 12 leaves 6.2 um of the PSD's fine structure, and the surveyed rig is 9.5x that)
    points = simulate_rig_points(space, truth, r, p, YAWS, model=SensorModel.analytic(), seed=3)
    return space, truth, points, estimate_rig(points, GEO, SelfCalOptions(order=ORDER))


def test_observable_parameters_recovered_within_three_sigma(multi_design):
    space, truth, _, est = multi_design
    names = [n for n, o in zip(space.names, est.observable) if o]
    assert {"pitch_offset_deg", "beacon0_azimuth_deg", "beacon1_azimuth_deg", "beacon2_azimuth_deg",
            "beacon3_azimuth_deg"} <= set(names)
    for k, o in enumerate(est.observable):
        if o:
            assert abs(est.value[k] - truth[k]) < 3 * est.sigma[k], space.names[k]
            assert est.sigma[k] < 0.1 * space.prior_sigma[k]
    # the survey was off by many sigmas in each of them: the data did move the estimate
    k = space.index("pitch_offset_deg")
    assert abs(space.nominal[k] - truth[k]) > 20 * est.sigma[k]


def test_unobservable_parameters_are_flagged_not_invented(multi_design):
    space, _, _, est = multi_design
    for name in ALWAYS_ABSORBED + ("roll_offset_deg",):
        value, sigma, observable = est.get(name)
        assert not observable, name
        k = space.index(name)
        assert sigma > 0.1 * space.prior_sigma[k]  # its sigma stays near the survey's, honestly
        # exactly at the survey: at order 12 mount_x_deg used to come out 0.63 +- 0.19 (truth 0.10), an
        # echo of the truncation residual three survey sigmas away, reported as "not observable"
        assert value == space.nominal[k] and np.isclose(sigma, space.prior_sigma[k]), name


def test_holdout_error_returns_to_the_noise_floor(multi_design):
    space, truth, points, est = multi_design
    h = est.holdout
    # reference: the same split fitted with the true rig (what the noise and the order allow)
    beacon = points["beacon"].astype(int)
    _, _, front = space.ideal_points(truth, points["roll_deg"], points["pitch_deg"], points["yaw_deg"], beacon)
    lit = front & (points["sum"] > 0.01)
    prob = _Problem(points["roll_deg"][lit], points["pitch_deg"][lit], points["yaw_deg"][lit], beacon[lit],
                    points["vx"][lit], points["vy"][lit], np.ones(int(lit.sum())))
    held = np.zeros(int(lit.sum()), bool)
    held[np.random.default_rng(1).permutation(held.size)[: held.size // 4]] = True
    floor = _holdout_rms(prob.take(~held), prob.take(held), space, truth, ORDER)
    assert h["rms_surveyed_rig_m"] > 10 * floor
    assert h["rms_estimated_rig_m"] < 1.3 * floor


def test_single_beacon_single_yaw_estimate_says_nothing_is_observable():
    space = RigSpace.for_rig(GEO, (0,))
    truth = _perturbed(space)
    r, p = _grid(4.0)
    pts = simulate_rig_points(space, truth, r, p, (0.0,), seed=5)
    est = estimate_rig(pts, GEO, SelfCalOptions(order=ORDER))
    assert not est.observable.any()
    assert np.all(np.abs(est.value - space.nominal) < 1.0 * space.prior_sigma)


def test_rig_estimate_json(multi_design, tmp_path):
    _, _, _, est = multi_design
    path = write_rig_estimate(tmp_path / "rig_estimate.json", est)
    doc = json.loads(path.read_text())
    p = doc["parameters"]["pitch_offset_deg"]
    assert set(p) >= {"value", "sigma", "observable", "unit"} and p["unit"] == "deg" and p["observable"] is True
    assert doc["parameters"]["focal_length_m"]["observable"] is False
    assert set(doc["beacons_m"]) == {"0", "1", "2", "3"} and len(doc["beacons_m"]["1"]) == 3
    assert doc["holdout"]["rms_estimated_rig_m"] < doc["holdout"]["rms_surveyed_rig_m"]


def test_bad_beacon_column():
    from visnav_lab.errors import VisnavError

    space = RigSpace.for_rig(GEO, (0,))
    r, p = _grid(10.0)
    pts = simulate_rig_points(space, space.nominal, r, p, seed=1)
    pts["beacon"] = np.full_like(pts["vx"], 7.0)
    with pytest.raises(VisnavError, match="beacon"):
        estimate_rig(pts, GEO, SelfCalOptions(order=6))


# --- z-scores over seeds, data from the virtual lab's sensor (issue 12, item 5) ---------------------------

Z_SURVEY = Geometry(0.01, (1.5716, 0.0, 0.0), extra_beacons_m=((1.5, 0.4, 0.0),))
Z_YAWS = (0.0, 120.0)
Z_SEEDS = 10


SENSORS = {"lateral": SensorModel(), "analytic": SensorModel.analytic()}


def _sensor_session(seed: int, sensor: SensorModel) -> tuple[RigSpace, np.ndarray, dict]:
    """A rig drawn from its survey prior (gimbal offsets, mounting, focal length, beacons, lever arm), swept at
    two yaws with two beacons, read by the virtual lab's sensor ``sensor`` along directions from
    geometry.beacon_direction, the mounting rotation and the lever arm: not the estimator's own forward
    model (RigSpace)."""
    from dataclasses import replace

    from visnav_lab.geometry import R1, R2, R3, beacon_direction
    rng = np.random.default_rng(100 + seed)
    beacons = (0, 1)
    space = RigSpace.for_rig(Z_SURVEY, beacons)
    off = rng.standard_normal(7) * space.prior_sigma[:7]
    true_b = [np.asarray(Z_SURVEY.beacons_m[b]) + 0.005 * rng.standard_normal(3) for b in beacons]
    k = space.lever_slot
    lever = space.nominal[k:k + 3] + space.prior_sigma[k:k + 3] * rng.standard_normal(3)
    mount = R1(np.radians(off[3])) @ R2(np.radians(off[4])) @ R3(np.radians(off[5]))
    sensor = replace(sensor, focal_length_m=0.01 + off[6])
    r, p = grid_points((-48, 48, 5.0), (-48, 48, 5.0))
    s0 = np.asarray(Z_SURVEY.sensor_m, float)
    cols: dict[str, list] = {}
    for yaw in Z_YAWS:
        for b, tb in zip(beacons, true_b):
            # C (b - s) in the gimbal's frame, turned by the mounting; the pinhole sits the lever arm off
            cb = beacon_direction(tb, s0, np.radians(r + off[0]), np.radians(p + off[1]),
                                  np.radians(yaw + off[2])) * np.linalg.norm(tb - s0)
            d = cb @ mount.T - lever
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            vx, vy, s = sensor.sample(d, rng, 10)
            for key, v in (("roll_deg", r), ("pitch_deg", p), ("yaw_deg", np.full_like(r, yaw)),
                           ("beacon", np.full_like(r, b)), ("vx", vx.mean(-1)), ("vy", vy.mean(-1)),
                           ("sum", s.mean(-1)), ("vx_std", vx.std(-1, ddof=1)), ("vy_std", vy.std(-1, ddof=1)),
                           ("n_samples", np.full_like(r, 10.0))):
                cols.setdefault(key, []).append(v)
    truth = space.nominal.copy()
    truth[:7] += off
    for i, tb in enumerate(true_b):
        rg = float(np.linalg.norm(tb - s0))
        dl = tb - s0
        truth[7 + 3 * i: 10 + 3 * i] = [rg, np.degrees(np.arctan2(dl[1], dl[0])), np.degrees(np.arcsin(dl[2] / rg))]
    truth[k:k + 3] = lever
    return space, truth, {key: np.concatenate(v) for key, v in cols.items()}


@pytest.mark.parametrize("kind", ["lateral", "analytic"])
def test_estimates_are_honest_over_seeds_with_the_virtual_lab_sensor(kind):
    """z-scores over seeds on the lab's default sensor (lateral: a truncation residual 2-3x the white noise
    at the auto order) and on the session-2 one (analytic: at the noise floor)."""
    z_seen, z_unseen, infl = [], [], []
    for seed in range(Z_SEEDS):
        space, truth, pts = _sensor_session(seed, SENSORS[kind])
        # the auto order: at the noise floor; no held-out check (it does not touch the estimate)
        est = estimate_rig(pts, Z_SURVEY, SelfCalOptions(holdout=0.0))
        seen = est.observable
        assert {"pitch_offset_deg", "beacon0_azimuth_deg", "beacon1_azimuth_deg"} <= {
            n for n, o in zip(space.names, seen) if o}
        # what the data cannot see is reported exactly at the survey, with the survey's sigma
        assert np.array_equal(est.value[~seen], space.nominal[~seen])
        assert np.allclose(est.sigma[~seen], space.prior_sigma[~seen])
        assert min(est.variance_inflation) >= 1.0
        z = (est.value - truth) / est.sigma
        z_seen.append(z[seen])
        z_unseen.append(z[~seen])
        infl.append(max(est.variance_inflation))
    zs = np.concatenate(z_seen)
    # one z per seed and parameter; the observable ones of one seed are strongly correlated, so judge the
    # spread over seeds with a margin for 10 of them
    print(f"{kind}: observable z over {Z_SEEDS} seeds: mean {zs.mean():.2f} spread {zs.std():.2f} "
          f"max |z| {np.abs(zs).max():.2f}; variance_inflation {min(infl):.2f}-{max(infl):.2f}")
    assert abs(zs.mean()) < 0.5 and 0.6 < zs.std() < 1.4, (zs.mean(), zs.std())
    assert np.abs(zs).max() < 4.0
    zu = np.concatenate(z_unseen)  # survey minus truth over the survey sigma: the prior's own spread
    assert abs(zu.mean()) < 0.5 and 0.6 < zu.std() < 1.4 and np.abs(zu).max() < 4.5, (zu.mean(), zu.std())


def test_residual_field_recovers_a_known_white_level_and_field():
    """White noise plus fields drawn (Cholesky, numpy) from a Gaussian covariance of known length, left by an
    order-6 calibration (which absorbs ~10 % of a field this fine): over six draws (twelve component fields)
    the fit splits them, and the sandwich's pair sum on a subset stands for the full one."""
    import visnav_lab.selfcal.residual_field as rf
    from visnav_lab.selfcal.projection import Projector

    rng = np.random.default_rng(7)
    n, white, field, ell, order = 1600, 1.0, 2.0, 0.05, 6
    u, v = rng.uniform(-1, 1, (2, n))
    d = np.hypot(u[:, None] - u[None], v[:, None] - v[None])
    chol = np.linalg.cholesky(field**2 * np.exp(-d**2 / (2 * ell**2)) + 1e-9 * np.eye(n))
    proj = Projector.build(u, v, order)
    fits = []
    for _ in range(6):
        res = proj.residual(chol @ rng.standard_normal((n, 2)) + white * rng.standard_normal((n, 2)))
        fits.append(rf.fit_residual_field(res, u, v, np.ones(n), order))
        assert np.all(fits[-1].coef >= 0) and np.all(fits[-1].nugget >= 0)
    nug = np.mean([f.nugget[0] for f in fits])
    var = np.mean([f.field_variance for f in fits])
    corr = np.mean([[f.k(np.array([ell]), c)[0] / f.field_variance[c] for c in (0, 1)] for f in fits])
    print(f"white rms {np.sqrt(nug):.3f}, field rms {np.sqrt(var):.3f}, correlation at ell {corr:.3f} "
          f"(drawn: {white}, {field}, {np.exp(-0.5):.3f})")
    assert abs(np.sqrt(nug) - white) < 0.15 * white  # 0.97-1.09 over five seeds of this test
    assert abs(np.sqrt(var) - field) < 0.1 * field  # 1.84-1.95 (the calibration absorbs some)
    assert abs(corr - np.exp(-0.5)) < 0.15 * np.exp(-0.5)
    j = np.column_stack([np.repeat(u, 2), np.repeat(v, 2) ** 2, np.tile([1.0, -1.0], n)])
    exact = rf.sandwich_middle(fits[0], j, u, v, np.ones(n))
    assert np.all(np.linalg.eigvalsh(exact) > 0)
    old = rf.PAIR_POINTS
    try:
        rf.PAIR_POINTS = 800
        half = rf.sandwich_middle(fits[0], j, u, v, np.ones(n))
    finally:
        rf.PAIR_POINTS = old
    assert np.allclose(np.diag(half), np.diag(exact), rtol=0.2)
