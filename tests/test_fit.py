"""The calibration fit on synthetic data from a sensor model with known noise."""

from pathlib import Path

import numpy as np
import pytest

from tests.conftest import make_points
from visnav_lab.bench_calib import between_error, between_nodes_truth
from visnav_lab.calib.basis import n_coeffs
from visnav_lab.calib.fit import CalibrationData, FitOptions, fit_calibration
from visnav_lab.errors import VisnavError
from visnav_lab.geometry import beacon_direction
from visnav_lab.rig import load_rig
from visnav_lab.sensor_model import SensorModel
from visnav_lab.session import read_session

GEOM = load_rig().geometry
MODEL = SensorModel()  # whatever the virtual lab's default sensor is
# a sensor the polynomial can represent to the noise (session-2's model, when the lab keeps it as an option)
ANALYTIC = SensorModel.analytic() if hasattr(SensorModel, "analytic") else SensorModel()


def fit(points, **opts):
    return fit_calibration(CalibrationData.from_points(points, GEOM), GEOM.focal_length_m, FitOptions(**opts))


@pytest.fixture(scope="module")
def fitted(points_2deg):
    return fit(points_2deg, orders=(1, 36))


@pytest.fixture(scope="module")
def fitted_plain(points_2deg):
    """The same fit without the roughness penalty (the ridge only): what order 35 was before the remedy."""
    return fit(points_2deg, orders=(1, 36), roughness=0.0)


def between_nodes(model=MODEL):
    """Noise-free truth from the sensor model and the geometry at gimbal points no fit saw: the 2-deg
    grid shifted by 1 deg in roll and pitch, i.e. midway between the nodes in both axes."""
    return between_nodes_truth(2.0, model, GEOM)


@pytest.fixture(scope="module")
def heldout():
    """Noise-free truth at gimbal points the fit never saw (the 2-deg grid shifted by 1 deg)."""
    return between_nodes()


@pytest.fixture(scope="module")
def heldout_analytic():
    return between_nodes(ANALYTIC)


@pytest.fixture(scope="module")
def fitted_analytic():
    return fit(make_points(step=2.0, model=ANALYTIC), orders=(1, 24))


def truth_rms(result, order, heldout):
    return between_error(result, order, heldout)[0]


def truth_max(result, order, heldout):
    return between_error(result, order, heldout)[1]


def noise_in_metres(result, heldout, rng, sensor=MODEL):
    """Per-point noise of the averaged voltages, mapped to metres through the fitted map."""
    d = heldout.direction
    vx0, vy0, _ = sensor.ideal_response(d)
    vx, vy, _ = sensor.sample(d, rng, 10)
    model = result.model()
    x0, y0 = model.xy(vx0, vy0, extrapolate=True)  # the local scale of the map, wherever the point is
    x1, y1 = model.xy(vx.mean(-1), vy.mean(-1), extrapolate=True)
    return np.sqrt(np.mean((x1 - x0) ** 2 + (y1 - y0) ** 2) / 2)


def test_selection_drops_exactly_the_dark_points(fitted, points_2deg):
    roll, pitch = points_2deg["roll_deg"], points_2deg["pitch_deg"]
    d = beacon_direction(GEOM.beacon_m, GEOM.sensor_m, np.radians(roll), np.radians(pitch), 0.0)
    lit = MODEL.in_fov(d)
    assert fitted.selection.dropped["dark"] == (~lit).sum()
    assert fitted.selection.dropped["outlier"] == 0  # clean data: no false alarms
    assert np.array_equal(fitted.selection.keep, lit)
    assert "Otsu" in fitted.selection.threshold_rule


def test_recovers_the_noise_free_truth_within_what_the_noise_allows(fitted_analytic, heldout_analytic, rng):
    # A least-squares fit with p parameters on m points with per-point noise s has
    # an RMS error against the truth of about s * sqrt(p/m).  Allow a factor 2.  (A sensor the
    # polynomial represents to below the noise: the default lab sensor keeps paying order to 40.)
    fitted, heldout = fitted_analytic, heldout_analytic
    order = fitted.chosen_order
    sigma = noise_in_metres(fitted, heldout, rng, ANALYTIC)
    m = int(fitted.selection.keep.sum())
    allowed = 2.0 * sigma * np.sqrt(n_coeffs(order) / m)
    err = truth_rms(fitted, order, heldout)
    assert err < allowed, (err, allowed, order)
    # and it is far below the raw distortion it corrects
    assert fitted.stats[0]["fit_rms_x_m"] > 50 * err


def test_auto_order_is_close_to_the_best_heldout_order(fitted, heldout):
    errs = {o: truth_rms(fitted, o, heldout) for o in fitted.orders}
    best = min(errs, key=errs.get)
    assert errs[fitted.chosen_order] <= 1.2 * errs[best], (fitted.chosen_order, best)
    assert fitted.auto_rule.startswith("one standard error")


def test_high_orders_are_usable_between_the_nodes(fitted, fitted_plain, heldout):
    """Issue 12 item 3: scored between the grid nodes (truth from the sensor model, not the fit's own
    model).  Without the roughness penalty the high orders of a 2-deg grid (1.5 points per coefficient
    in a training fold) oscillate between the nodes; with it no order from the plain fit's best upward
    is worse than that best, every order from the auto order up is within 2x of the best order, and
    the top order is far better than without."""
    plain = {o: truth_rms(fitted_plain, o, heldout) for o in fitted_plain.orders}
    remedy = {o: truth_rms(fitted, o, heldout) for o in fitted.orders}
    ref = min(plain, key=plain.get)  # the best order without the remedy
    # from the plain fit's best order upward, no order is worse than that best (the plain fit's own
    # high orders are up to 20x worse); below the 1-SE order the remaining error is truncation
    assert all(remedy[o] <= 1.2 * plain[ref] for o in fitted.orders if o >= ref), (ref, remedy)
    best = min(remedy.values())
    assert all(remedy[o] <= 2.0 * best for o in fitted.orders if o >= max(ref, fitted.chosen_order))
    assert all(remedy[o] <= 1.15 * plain[o] for o in fitted.orders if o >= 6)  # never much worse than without
    top = fitted.orders[-1]
    assert remedy[top] < 0.5 * plain[top] and truth_max(fitted, top, heldout) < 0.5 * truth_max(fitted_plain, top, heldout)
    by = {s.order: s for s in fitted.stats}
    assert by[top].roughness > 0 and by[top].effective_dof < 0.9 * by[top].n_coeffs  # reported per order
    assert all(s.roughness == 0 and s.cv_rms_m == s.cv_rms_plain_m for s in fitted_plain.stats)
    a, b = fitted.coefficients[top]
    assert max(np.abs(a).max(), np.abs(b).max()) < 0.1  # metres: bounded, no cancellation games
    # the weighted fit error never increases with order without the penalty (nested least squares)
    w = np.ones(int(fitted_plain.used().sum())) if fitted_plain.fit_weights is None else fitted_plain.fit_weights
    fits = [float(np.sum(w * np.hypot(*fitted_plain.residuals(o)) ** 2)) for o in fitted_plain.orders]
    assert all(b <= a * (1 + 1e-6) for a, b in zip(fits, fits[1:]))


def test_a_forced_order_is_said_plainly_when_the_remedy_cannot_make_it_usable(fitted):
    best = min(fitted.stats, key=lambda s: s.cv_rms_m)
    ok, text = fitted.order_verdict(best.order)
    assert ok and "NOT USABLE" not in text and f"order {best.order}" in text
    worst = max(fitted.stats, key=lambda s: s.cv_rms_m)  # order 1: truncation, no penalty can help
    ok, text = fitted.order_verdict(worst.order)
    assert not ok and "NOT USABLE AS ASKED" in text and f"--order {best.order}" in text
    assert worst.cv_rms_m > 2 * best.cv_rms_m


def test_the_forced_order_verdict_judges_the_error_beyond_the_noise(fitted, heldout):
    """A CV RMS holds ~2.5 um of noise whatever the order: order 15 (truncation-limited, > 2x the best
    true between-node error) read 1.8x "usable" as a ratio of CV RMS values; the excess over the noise
    (estimated from the sample variances) says it is not."""
    true = {o: truth_rms(fitted, o, heldout) for o in fitted.orders}
    best_true = min(true.values())
    assert true[15] > 2.5 * best_true  # the truth: order 15 is not usable
    cv = {s.order: s.cv_rms_m for s in fitted.stats}
    assert cv[15] < 2.0 * min(cv.values())  # what the old verdict compared (and called usable)
    assert 1.5e-6 < fitted.noise_m < 4e-6  # the per-axis noise in metres on this grid
    ok, text = fitted.order_verdict(15)
    assert not ok and "NOT USABLE AS ASKED" in text and "beyond the measurement noise" in text
    assert f"noise {fitted.noise_m * 1e6:.3g} um" in text


PAPER_2DEG = Path(__file__).resolve().parents[1] / "fixtures/sessions/paper_2deg.h5"


@pytest.fixture(scope="module")
def golden_session_fit():
    """The golden example's session (2-deg grid) fitted with the defaults, and its between-node truth."""
    session = read_session(PAPER_2DEG)
    geom = session.rig.geometry
    res = fit_calibration(CalibrationData.from_points(session.points, geom), geom.focal_length_m, FitOptions())
    return res, between_nodes_truth(2.0, MODEL, geom)


@pytest.fixture(scope="module")
def fitted_1deg():
    """The paper's 1-degree grid (6,635 lit points) fitted with the defaults, and its between-node truth."""
    return fit(make_points(step=1.0)), between_nodes_truth(1.0, MODEL, GEOM)


def verdict_disagreements(result, truth) -> list[str]:
    """Orders whose verdict contradicts the true between-node ratio where that ratio is clearly on one side
    of 2x: usable (ok) above 2.3x, not usable below 1.7x."""
    true = {o: truth_rms(result, o, truth) for o in result.orders}
    best = min(true.values())
    wrong = []
    for o in result.orders:
        ok, text = result.order_verdict(o)
        ratio = true[o] / best
        if (ratio > 2.3 and ok) or (ratio < 1.7 and not ok):
            wrong.append(f"order {o}: {ratio:.2f} x true, verdict: {text}")
    return wrong


@pytest.mark.parametrize("case", ["golden_session_fit", "fitted_1deg"])
def test_the_forced_order_verdict_agrees_with_the_true_between_node_ratio(case, request):
    """Issue 12 item 3: at every order, the verdict agrees with the true between-node ratio to the best
    order wherever that ratio is clearly on one side of 2x.  The old verdict (the excess sqrt(CV^2 -
    noise^2) over the best's) read low near 2x: the folds' fits (80 % of the points, predicting nodes they
    did not see) inflate the variance-limited best order's error most.  On these fits it called
    paper_2deg.h5's orders 23 and 24 (2.56x, 2.62x true) usable at 1.88x and 1.76x, and the 1-deg grid's
    order 27 (2.60x) at 1.82x; unweighted, paper_2deg.h5's order 20 (2.33x) at 1.98x."""
    res, truth = request.getfixturevalue(case)
    assert verdict_disagreements(res, truth) == []
    for o in res.orders:  # the words follow the estimate and its range
        ratio, lo, hi, best, beyond = res.verdict_ratio(o)
        ok, text = res.order_verdict(o)
        assert beyond and lo <= ratio <= hi and f"{ratio:.2f} x (one standard error over the folds: {lo:.2f}-{hi:.2f} x)" in text
        assert ok == (hi <= 2.0)
        assert ("NOT USABLE AS ASKED" in text) == (ratio > 2.0) and ("MAY NOT BE USABLE AS ASKED" in text) == (ratio <= 2.0 < hi)
        # the decision leads, then the advice, then the detail (issue 12 review, item 3)
        decision = ("NOT USABLE AS ASKED" if ratio > 2.0 else "MAY NOT BE USABLE AS ASKED" if hi > 2.0 else "usable")
        assert text.startswith(f"order {o}: {decision} - {ratio:.2f} x (one standard error")
        assert text.index("the best order's error beyond the noise") < text.index(". Detail: CV RMS")
        assert ok or text.index(f"use --order auto or --order {best.order}") < text.index(". Detail:")
    if case == "golden_session_fit":
        assert truth_rms(res, 20, truth) > 2.2 * min(truth_rms(res, o, truth) for o in res.orders)
        ok, text = res.order_verdict(20)  # not called plainly usable
        assert not ok and "USABLE AS ASKED" in text and "one standard error over the folds" in text


def test_gross_outliers_are_found_and_reported(points_2deg, rng):
    pts = {k: v.copy() for k, v in points_2deg.items()}
    lit = np.flatnonzero(pts["sum"] > 0.1)
    bad = rng.choice(lit, 12, replace=False)
    pts["vx"][bad] += rng.choice([-1, 1], 12) * rng.uniform(0.003, 0.05, 12)
    res = fit(pts, orders=(1, 20))
    found = set(res.selection.outlier_index.tolist())
    assert set(bad.tolist()) <= found
    assert len(found) <= len(bad) + 4
    assert res.selection.dropped["outlier"] == len(found)


def test_all_lit_data_drops_nothing_for_light():
    pts = make_points(step=4.0, span=30.0)  # every point inside the 45 deg field of view
    res = fit(pts, orders=(1, 10), folds=3)
    assert res.selection.dropped["dark"] == 0 and "no dark population" in res.selection.threshold_rule


def test_min_sum_override(points_2deg):
    res = fit(points_2deg, orders=(1, 8), min_sum=0.5)
    assert res.selection.sum_threshold == 0.5
    assert res.selection.dropped["dark"] == int(np.sum(points_2deg["sum"] < 0.5))


def test_weights_follow_the_per_point_variances():
    pts = make_points(step=4.0, span=30.0)
    noisy = np.arange(len(pts["vx"])) % 3 == 0
    rng = np.random.default_rng(7)
    pts["vx"][noisy] += 0.01 * rng.standard_normal(noisy.sum())
    pts["vx_std"][noisy] = 0.01 * np.sqrt(10)  # honest about being noisy
    weighted = fit(pts, orders=(1, 8), folds=3, outlier_k=0, weights="samples")
    unweighted = fit({k: v for k, v in pts.items() if k not in ("vx_std", "vy_std")}, orders=(1, 8), folds=3, outlier_k=0)
    clean = ~noisy & weighted.selection.keep
    rx_w = weighted.data.gx - weighted.model(8).xy(pts["vx"], pts["vy"])[0]
    rx_u = unweighted.data.gx - unweighted.model(8).xy(pts["vx"], pts["vy"])[0]
    assert np.std(rx_w[clean]) < 0.5 * np.std(rx_u[clean])


def test_too_few_points_names_the_highest_feasible_order():
    pts = make_points(step=10.0, span=40.0)
    with pytest.raises(VisnavError, match=r"too few valid points for order 30: .* highest order they support is \d+"):
        fit(pts, orders=(1, 30))


def test_no_valid_points():
    pts = make_points(step=10.0, span=40.0)
    pts["pitch_deg"] = pts["pitch_deg"] + 150.0  # beacon behind the lens everywhere
    with pytest.raises(VisnavError, match="no valid points: of 81, 81 behind the lens, 0 not finite, 0 saturated"):
        fit(pts, orders=(1, 3))


def test_bad_order_options():
    pts = make_points(step=10.0, span=40.0)
    with pytest.raises(VisnavError, match="outside --orders"):
        fit(pts, orders=(1, 3), order=5)
    with pytest.raises(VisnavError, match="at least 2 folds"):
        fit(pts, orders=(1, 3), folds=1)


def test_points_the_electronics_flagged_saturated_are_dropped(points_2deg):
    pts = {k: v.copy() for k, v in points_2deg.items()}
    lit = np.flatnonzero(pts["sum"] > 0.1)
    pts["saturated"] = np.zeros(len(pts["vx"]))
    pts["saturated"][lit[:7]] = 1
    res = fit(pts, orders=(1, 8), folds=3)
    assert res.selection.dropped["saturated"] == 7 and not res.selection.keep[lit[:7]].any()


def test_a_given_roughness_is_used_at_every_order():
    """--roughness MU is honoured as given (it was the grid [0, MU], and CV chose 0 at most orders)."""
    res = fit(make_points(step=5.0), orders=(1, 10), roughness=1.0)
    assert all(s.roughness == 1.0 for s in res.stats), [s.roughness for s in res.stats]
    assert all(s.effective_dof < s.n_coeffs for s in res.stats if s.order >= 2)
    assert any(s.cv_rms_m != s.cv_rms_plain_m for s in res.stats)  # the unpenalised curve is still reported


def test_light_weights_judge_outliers_by_each_points_own_noise(points_2deg):
    """Clean synthetic data has no outliers.  With ``light`` weights the outlier rule judged weighted-fit
    residuals in plain metres, so 12 honest dim edge points of the folds' held-out sets were dropped;
    standardised by the weights (r sqrt(w)) they are kept."""
    res = fit(points_2deg, orders=(1, 12), weights="light")
    assert res.selection.dropped["outlier"] == 0
    assert res.cv_not_scored["outlier"] <= 3, res.cv_not_scored


def test_the_lateral_sensors_error_keeps_falling_to_high_order(fitted, heldout):
    """The current (lateral-effect) sensor is not representable by order 20: between the nodes, order 30
    (with its roughness remedy) is well below order 20, as the paper's Fig. 4 keeps falling."""
    assert truth_rms(fitted, 30, heldout) < 0.6 * truth_rms(fitted, 20, heldout)
