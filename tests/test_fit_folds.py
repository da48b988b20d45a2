"""Issue 12 items 6 and 7: the selection inside the cross-validation folds, and the light-level variance model.

Truth comes from the virtual lab's sensor model (sensor_model.py) and the rig geometry, never from the
fit's own model.
"""

import numpy as np
import pytest

from tests.conftest import make_points
from visnav_lab.calib.fit import CalibrationData, FitOptions, candidates, fit_calibration, fold_selections
from visnav_lab.calib.weights import light_variance_m2, metres_per_volt2
from visnav_lab.geometry import beacon_direction
from visnav_lab.rig import load_rig
from visnav_lab.sensor_model import SensorModel

GEOM = load_rig().geometry
OPTS = FitOptions(orders=(1, 8), folds=3)


def _data(points):
    return CalibrationData.from_points(points, GEOM)


@pytest.mark.parametrize("weighting", ["none", "light"])
def test_a_folds_training_selection_never_looks_at_its_held_out_points(weighting):
    """Nor do its weights: with ``light`` each fold fits the light model and its local scale to its own
    training points (it was fitted once on every selected point, held-out ones included)."""
    opts = FitOptions(orders=(1, 8), folds=3, weights=weighting)
    pts = make_points(step=3.0, span=50.0)  # dark points beyond the field stop: the light threshold matters
    data = _data(pts)
    before = fold_selections(data, opts)
    # fold 0's held-out points: the fit's own draw over the candidates (in front, finite, not saturated)
    pool = np.flatnonzero(candidates(data))
    draw = np.random.default_rng(opts.seed).permutation(len(pool)) % opts.folds
    pool_test = np.zeros(len(data.vx), bool)
    pool_test[pool[draw == 0]] = True
    changed = _data({k: v.copy() for k, v in pts.items()})
    lit_test = pool_test & (changed.light > 0.05)
    changed.light[pool_test] *= 1e-3  # held-out points made dark...
    bad = np.flatnonzero(lit_test)[:20]
    changed.vx[bad] += 0.05  # ...and some gross outliers among them
    after = fold_selections(changed, opts)
    assert np.array_equal(after[0][0], before[0][0])  # fold 0's training selection: unchanged
    if weighting == "none":
        assert before[0][3] is None and after[0][3] is None
    else:  # fold 0's weights: the same (to rounding), although its held-out points' light and voltages changed
        assert np.allclose(after[0][3], before[0][3], rtol=1e-9)
        assert not np.allclose(after[1][3][:50], before[1][3][:50], rtol=1e-3)  # fold 1 trains on them
    assert not after[0][1].any() and before[0][1].any()  # its held-out points: now dark by its own rule
    assert after[0][2]["dark"] == int(pool_test.sum())
    # the other folds train on them: their light threshold and outliers follow (they are their data)
    assert not np.array_equal(after[1][0], before[1][0])


def test_held_out_gross_outliers_are_judged_by_the_training_folds_rule_not_scored():
    pts = make_points(step=3.0, span=30.0)
    rng = np.random.default_rng(11)
    bad = rng.choice(len(pts["vx"]), 15, replace=False)
    pts["vx"][bad] += rng.choice([-1, 1], 15) * rng.uniform(0.01, 0.05, 15)
    res = fit_calibration(_data(pts), GEOM.focal_length_m, OPTS)
    assert set(bad.tolist()) <= set(res.selection.outlier_index.tolist())
    # every outlier is held out once and its fold's own rule (training points only) drops it
    assert res.cv_not_scored["outlier"] >= len(bad)
    # (a held-out residual includes its prediction error, so a few honest points fail the training threshold)
    assert res.cv_not_scored["outlier"] <= len(bad) + 0.03 * len(pts["vx"])
    clean = fit_calibration(_data(make_points(step=3.0, span=30.0)), GEOM.focal_length_m, OPTS)
    # so the CV RMS is what a clean session's is, not inflated by the outliers
    assert res.stats_of(8).cv_rms_m < 1.3 * clean.stats_of(8).cv_rms_m


@pytest.fixture(scope="module")
def lab_points():
    return make_points(step=3.0, span=50.0, seed=5)


def test_the_light_model_predicts_each_points_position_variance_better_than_its_own_samples(lab_points):
    """Item 7: the variance of a point's mean position in metres, from the sensor's repeated readings (the
    truth, other code than the model) against (a) the light model and (b) the point's own 10 samples
    mapped the same way: the model's log-ratio scatter is far below the samples' (47 % relative)."""
    data = _data(lab_points)
    lit = data.light > 0.05
    model_var = light_variance_m2(data.light[lit], data.variance[lit], data.vx[lit], data.vy[lit],
                                  data.gx[lit], data.gy[lit])
    sample_var = data.variance[lit] * metres_per_volt2(data.vx[lit], data.vy[lit], data.gx[lit], data.gy[lit])
    # truth: 40 repeated 10-sample means per point through the sensor, mapped to metres by a local scale
    # independent of the fit: J = d(g)/d(angles) inv(d(V)/d(angles)), finite differences of the rig's ideal
    # point and of the sensor model's noise-free response in roll and pitch (not metres_per_volt2)
    sensor = SensorModel()
    idx = np.flatnonzero(lit)[::7]
    roll, pitch = lab_points["roll_deg"][idx], lab_points["pitch_deg"][idx]
    d = beacon_direction(GEOM.beacon_m, GEOM.sensor_m, np.radians(roll), np.radians(pitch), 0.0)
    rng = np.random.default_rng(9)
    vx, vy, _ = sensor.sample(np.repeat(d[:, None, :], 40, axis=1), rng, 10)
    var_vx, var_vy = np.var(vx.mean(-1), axis=1), np.var(vy.mean(-1), axis=1)

    def response(dr: float, dp: float) -> tuple[np.ndarray, np.ndarray]:
        dd = beacon_direction(GEOM.beacon_m, GEOM.sensor_m, np.radians(roll + dr), np.radians(pitch + dp), 0.0)
        v = np.column_stack(sensor.ideal_response(dd)[:2])
        g = np.column_stack(GEOM.ideal_points(roll + dr, pitch + dp, 0 * roll)[:2])
        return v, g

    h = 1e-3  # deg
    (vr1, gr1), (vr0, gr0) = response(h, 0), response(-h, 0)
    (vp1, gp1), (vp0, gp0) = response(0, h), response(0, -h)
    dv = np.stack([vr1 - vr0, vp1 - vp0], axis=-1)  # (n, 2 voltages, 2 angles)
    dg = np.stack([gr1 - gr0, gp1 - gp0], axis=-1)
    jac = dg @ np.linalg.inv(dv)  # d(x, y) / d(Vx, Vy)
    truth = (var_vx * (jac[:, 0, 0] ** 2 + jac[:, 1, 0] ** 2) + var_vy * (jac[:, 0, 1] ** 2 + jac[:, 1, 1] ** 2)) / 2
    pick = np.searchsorted(np.flatnonzero(lit), idx)
    ok = np.isfinite(truth)
    assert ok.mean() > 0.95
    pick, truth = pick[ok], truth[ok]
    log_model = np.log(model_var[pick] / truth)
    log_sample = np.log(sample_var[pick] / truth)
    assert np.std(log_model) < 0.5 * np.std(log_sample), (np.std(log_model), np.std(log_sample))
    assert abs(np.median(log_model)) < 0.5  # and it is in the right units (metres^2), not just proportional


def test_default_is_the_light_model_and_every_weighting_fits():
    assert FitOptions().weights == "light"  # the held-out gain (docs/calibration.md, Weights)
    pts = make_points(step=4.0, span=30.0)
    for w in ("none", "samples", "light"):
        res = fit_calibration(_data(pts), GEOM.focal_length_m, FitOptions(orders=(1, 6), folds=3, weights=w))
        assert res.options.weights == w and np.isfinite(res.stats_of(6).cv_rms_m)


def test_a_dark_point_a_little_brighter_than_every_other_dark_one_is_dark():
    """The light threshold sits in the middle of the gap between the dark and the lit classes.  It sat at
    the gap's bottom edge, so in the fold that held out the brightest dark point that point was "lit"; under
    ``light`` its variance was the quadratic's extrapolation far below the lit range (a tiny weight), its
    garbage residual passed the weight-standardised outlier rule, and the CV RMS of every order came out
    ~650 um (the auto order 1) on a 5-deg sweep of tests/test_selfcal.py."""
    from visnav_lab.calib.selection import light_threshold

    rng = np.random.default_rng(3)
    sums = np.concatenate([rng.uniform(1e-3, 2e-3, 100), rng.uniform(0.2, 0.8, 300)])
    t, rule = light_threshold(sums)
    assert "Otsu" in rule and np.isclose(np.log10(t), (np.log10(sums[:100].max()) + np.log10(sums[100:].min())) / 2)
    assert 2.5e-3 < t < 0.2  # a dark point 25 % brighter than every other is still dark

    pts = make_points(step=5.0, span=48.0)  # 400 points, 267 lit
    clean = fit_calibration(_data(pts), GEOM.focal_length_m, FitOptions(weights="light"))
    lit = np.flatnonzero(clean.selection.keep)
    dark = np.flatnonzero((pts["sum"] < clean.selection.sum_threshold) & clean.data.in_front)
    for j in dark[[1, 6, 7]]:  # (these three each broke the old rules' CV: auto order 3, CV RMS 79-344 um)
        # the brightest dark point, reading the voltages of its nearest lit neighbour (beyond the field stop)
        near = lit[np.argmin(np.hypot(pts["roll_deg"][lit] - pts["roll_deg"][j], pts["pitch_deg"][lit] - pts["pitch_deg"][j]))]
        odd = {k: v.copy() for k, v in pts.items()}
        odd["sum"][j] = 1.1 * pts["sum"][dark].max()
        odd["vx"][j], odd["vy"][j] = pts["vx"][near], pts["vy"][near]
        res = fit_calibration(_data(odd), GEOM.focal_length_m, FitOptions(weights="light"))
        assert res.selection.dropped["dark"] == clean.selection.dropped["dark"]
        assert res.chosen_order == clean.chosen_order, j
        assert res.stats_of(res.chosen_order).cv_rms_m < 1.05 * clean.stats_of(res.chosen_order).cv_rms_m, j
    # and the light model is not extrapolated below the sums it was fitted to
    lit = clean.selection.keep
    d = _data(pts)
    below = light_variance_m2(d.light[lit], d.variance[lit], d.vx[lit], d.vy[lit], d.gx[lit], d.gy[lit],
                              at=(np.array([1e-4, d.light[lit].min()]), d.vx[lit][:2], d.vy[lit][:2]))
    at_min = light_variance_m2(d.light[lit], d.variance[lit], d.vx[lit], d.vy[lit], d.gx[lit], d.gy[lit],
                               at=(np.array([d.light[lit].min()] * 2), d.vx[lit][:2], d.vy[lit][:2]))
    assert np.allclose(below, at_min)
