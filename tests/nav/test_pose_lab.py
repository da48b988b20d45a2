"""``visnav-lab pose``: the lab check of a calibration on the 5-beacon session recorded through the emulated
VISNAV lab (fixtures/sessions/pose_5beacon.h5), scored with a calibration fitted on a separate session
(the paper fixture's), so on data the calibration never saw."""

from __future__ import annotations

import csv
import json
import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from visnav_lab.cli import main
from visnav_lab.files import sha256_text
from visnav_lab.session import read_session

ROOT = Path(__file__).resolve().parents[2]
SESSION = ROOT / "fixtures" / "sessions" / "pose_5beacon.h5"
CAL_SESSION = ROOT / "fixtures" / "sessions" / "paper_2deg.h5"
PAPER_CAL = ROOT / "calib_results" / "paper_2deg" / "calibration.h5"
BIAS = (1.0e-4, -6.0e-5)  # 0.1 mm: about bias/f = 0.57 deg on a line of sight


def _pose(session: Path, cal: Path, out: Path) -> int:
    return main(["pose", str(session), "--cal", str(cal), "--out", str(out), "--quiet"])


@pytest.fixture(scope="module")
def pose_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("pose") / "result"
    code = _pose(SESSION, PAPER_CAL, out)
    return code, out


def _binom_miss_limit(n: int, p_inside: float, quantile: float = 0.999) -> int:
    """The most points outside that an honest covariance gives at ``quantile``: binomial(n, 1 - p_inside)."""
    from scipy.stats import binom

    return int(binom.ppf(quantile, n, 1.0 - p_inside))


def _mean_chi2_interval(n: int, dof: int = 3, p: float = 0.999) -> tuple[float, float]:
    """Two-sided ``p`` interval of the mean of n independent chi2(dof) values (n * mean ~ chi2(dof * n)):
    where the mean chi2_att of n points falls under an honest covariance."""
    from scipy.stats import chi2

    lo, hi = chi2.ppf([(1 - p) / 2, (1 + p) / 2], dof * n) / n
    return float(lo), float(hi)


def _chi2_att(rows: list[dict]) -> np.ndarray:
    return np.array([float(r["chi2_att"]) for r in rows if r["status"] == "ok"])


def test_the_mean_chi2_catches_a_covariance_the_ellipsoid_fraction_lets_pass():
    """161 points of simulated errors against their own correlated 3x3 covariances, and the same errors
    against 0.7 x that covariance (sigma 0.84x): mean chi2 3/0.7 = 4.29. The ellipsoid check (>= 99 % within
    14.16) lets about 18 % of such sets pass; the mean chi2's 99.9 % interval about 1 %, an honest set 0.1 %."""
    from scipy.stats import binom, chi2

    n, trials = 161, 400
    lo, hi = _mean_chi2_interval(n)
    assert lo < 3 < hi < 3 / 0.7
    rng = np.random.default_rng(20261215)
    A = rng.normal(size=(trials, n, 3, 3))
    P = A @ np.swapaxes(A, -1, -2) + 0.05 * np.eye(3)
    e = np.einsum("tkij,tkj->tki", np.linalg.cholesky(P), rng.normal(size=(trials, n, 3)))
    c2 = np.einsum("tki,tki->tk", e, np.linalg.solve(P, e[..., None])[..., 0])
    c2_small = np.einsum("tki,tki->tk", e, np.linalg.solve(0.7 * P, e[..., None])[..., 0])
    assert np.allclose(c2_small, c2 / 0.7)

    def mean_ok(c):
        return (lo <= c.mean(axis=1)) & (c.mean(axis=1) <= hi)

    ellipsoid_ok = np.mean(c2_small <= chi2.ppf(0.9973, 3), axis=1) >= 0.99
    assert np.sum(~mean_ok(c2)) <= binom.ppf(0.999, trials, 0.001)  # honest: 0.1 % outside
    assert np.sum(mean_ok(c2_small)) <= binom.ppf(0.999, trials, 0.0107)  # 0.7x: 1.07 % inside
    assert np.sum(ellipsoid_ok) >= binom.ppf(0.001, trials, 0.18)  # the old check alone: ~18 % pass


def test_the_mean_chi2_of_the_attitude_is_that_of_an_honest_covariance(pose_run):
    """The mean chi2_att over the solved points lies within the 99.9 % interval of its sampling distribution
    under an honest covariance (161 points: [2.41, 3.68]; a covariance 0.7x too small gives 4.29, 1.4x too
    large 2.14): catches what the 3-sigma ellipsoid fraction lets pass."""
    _, out = pose_run
    c2 = _chi2_att(list(csv.DictReader((out / "pose.csv").read_text().splitlines())))
    lo, hi = _mean_chi2_interval(len(c2))
    assert len(c2) >= 150 and lo <= c2.mean() <= hi, (c2.mean(), lo, hi)
    assert not lo <= c2.mean() / 0.7 <= hi  # the same points against a covariance 0.7x as large would fail


def test_pose_recovers_the_gimbal_angles_within_its_own_3_sigma(pose_run):
    """The issue's check: >= 99 % of points within 3 sigma of their own covariance, read for a 3x3 covariance as
    the 3-sigma ellipsoid (chi2, 3 dof, <= 14.16: expectation 99.73 %); the per-angle box (all three angles
    within 3 sigma each: expectation 0.9973^3 = 99.19 %, so ">= 99 %" would fail a perfect covariance about a
    third of the time on 161 points) judged against its own binomial spread; the covariance neither too large
    nor too small (rms(error / sigma) in [0.8, 1.25]). The session's noise grows towards the edge of the field;
    each point's sigma comes from a fit to GLSDC's residuals, never the encoders."""
    from scipy.stats import chi2, norm

    code, out = pose_run
    assert code == 0
    doc = json.loads((out / "pose.json").read_text())
    s = doc["summary"]
    n = s["n_solved"]
    assert doc["beacons"] == [0, 1, 2, 3, 4] and s["n_points"] == 169
    assert n >= 150 and set(s["not_solved"]) <= {"fewer than 4 beacons"}
    p1 = norm.cdf(3) - norm.cdf(-3)  # |z| <= 3 in one dimension
    assert s["chi2_att_3sigma"] == pytest.approx(chi2.ppf(p1, 3), rel=1e-12) == pytest.approx(14.156, abs=1e-3)
    assert s["expected_fraction_in_3sigma_ellipsoid"] == pytest.approx(p1, rel=1e-12)
    assert s["expected_fraction_all_angles_within_3sigma"] == pytest.approx(p1**3, rel=1e-12)
    assert s["fraction_in_3sigma_ellipsoid"] >= 0.99, s
    assert s["n_outside_3sigma_ellipsoid"] == round(n * (1 - s["fraction_in_3sigma_ellipsoid"]))
    misses = s["n_outside_all_angles_3sigma"]
    assert misses == round(n * (1 - s["fraction_all_angles_within_3sigma"]))
    assert misses <= _binom_miss_limit(n, p1**3), s
    assert all(0.8 <= r <= 1.25 for r in s["rms_over_sigma_per_angle"]), s
    table = {r["quantity"]: r for r in doc["table"]}
    assert all(table[f"{a} error"]["rms"] < 0.1 for a in ("roll", "pitch", "yaw"))
    assert all(0.8 <= table[f"sensor position error {a} (lab)"]["rms_over_sigma"] <= 1.25 for a in "xyz")
    # the noise model: residuals binned by off-axis angle grow towards the edge; the fit follows the bins and
    # the weighted solve's chi2 per degree of freedom is then 1
    nm = s["noise_model"]
    bins = nm["bins"]
    assert len(bins) == 8 and sum(b["n_points"] for b in bins) >= 750 and s["residual_dof"] >= 500
    assert bins[-1]["sigma_m"] > 2 * bins[0]["sigma_m"]
    assert all(abs(b["model_sigma_m"] / b["sigma_m"] - 1) < 0.3 for b in bins), bins
    assert np.all(np.diff([b["model_sigma_m"] for b in bins]) >= 0)
    assert 0.9 < nm["chi2_per_dof"] < 1.1 and 1 <= nm["iterations"] <= 6
    # the comparison: one pooled sigma for all points (calibration rms x variance factor) covers fewer points
    pooled = s["pooled"]
    assert 0.2 < pooled["variance_factor"] < 0.8
    assert pooled["noise_sigma_m"] == pytest.approx(s["calibration_cv_rms_m"] * pooled["variance_factor"] ** 0.5)
    assert pooled["fraction_all_angles_within_3sigma"] < s["fraction_all_angles_within_3sigma"]
    assert pooled["fraction_in_3sigma_ellipsoid"] < s["fraction_in_3sigma_ellipsoid"]
    html = (out / "report.html").read_text()
    assert "Focal-plane noise" in html and "one pooled σ for every point" in html
    assert "inside the attitude's 3σ ellipsoid" in html and "all three angles within 3σ each" in html
    assert "Gaussian expectation" in html and "99.73 %" in html and "99.19 %" in html


def test_the_calibration_never_saw_the_pose_session():
    """Scored on data the calibration never saw: it was fitted on another sweep (the single-beacon paper
    session, 1 deg grid to +-50 deg), named with its SHA-256 in calibration.h5; the pose session is a separate
    5-beacon sweep (5 deg grid to +-30 deg, another pinhole position)."""
    from visnav_lab.files import sha256_of

    with h5py.File(PAPER_CAL, "r") as f:
        source = f.attrs["source_sha256"]
    source = source.decode() if isinstance(source, bytes) else str(source)
    assert source == sha256_of(CAL_SESSION) and source != sha256_of(SESSION)
    cal_rig, pose_rig = read_session(CAL_SESSION).rig, read_session(SESSION).rig
    assert cal_rig.geometry.sensor_m != pose_rig.geometry.sensor_m


def test_pose_csv_against_the_session_encoders(pose_run):
    """The per-point CSV read back and compared with the encoder angles read from the session here."""
    _, out = pose_run
    rows = list(csv.DictReader((out / "pose.csv").read_text().splitlines()))
    session = read_session(SESSION)
    p = session.points
    ok = [r for r in rows if r["status"] == "ok"]
    assert len(rows) == 169 and len(ok) >= 150
    for r in ok[:: max(1, len(ok) // 20)]:
        rows_of_point = p["plan_index"] == int(r["point"])
        roll_enc = float(p["roll_meas_deg"][rows_of_point][0])
        pitch_enc = float(p["pitch_meas_deg"][rows_of_point][0])
        assert float(r["roll_est_deg"]) - roll_enc == pytest.approx(float(r["roll_err_deg"]), abs=1e-9)
        assert float(r["pitch_est_deg"]) - pitch_enc == pytest.approx(float(r["pitch_err_deg"]), abs=1e-9)
        assert abs(float(r["roll_err_deg"])) < 4 * float(r["sig_roll_deg"])
    # the surveyed pinhole offset (a few mm) is recovered: mean error well inside the per-point sigma
    err = np.array([[float(r[f"sensor_err_{a}_m"]) for a in "xyz"] for r in ok])
    sig = np.array([[float(r[f"sig_sensor_{a}_m"]) for a in "xyz"] for r in ok])
    assert np.all(np.abs(err.mean(axis=0)) < 3 * np.median(sig, axis=0) / np.sqrt(len(ok)))
    unsolved = [r for r in rows if r["status"] != "ok"]
    assert all(r["roll_est_deg"] == "" and r["chi2_att"] == "" and int(r["n_beacons"]) < 4 for r in unsolved)
    # chi2_att = e^T P^-1 e is at least each angle's own (e_i / sigma_i)^2 (the Mahalanobis distance bounds
    # every marginal one), and the rows inside 14.16 are the summary's ellipsoid fraction
    c2 = _chi2_att(rows)
    z = np.array([[float(r[f"{a}_err_deg"]) / float(r[f"sig_{a}_deg"]) for a in ("roll", "pitch", "yaw")] for r in ok])
    assert np.all(c2 >= np.max(z**2, axis=1) * (1 - 1e-9))
    assert not np.allclose(c2, np.sum(z**2, axis=1), rtol=1e-3)  # the angles' correlations are used
    s = json.loads((out / "pose.json").read_text())["summary"]
    assert np.mean(c2 <= s["chi2_att_3sigma"]) == pytest.approx(s["fraction_in_3sigma_ellipsoid"], abs=1e-12)


def test_pose_report_is_one_self_contained_page(pose_run):
    _, out = pose_run
    html = (out / "report.html").read_text()
    assert len(re.findall(r'src="data:image/png;base64,', html)) == 1
    assert 'id="provenance"' in html and str(SESSION) in html
    assert sorted(p.name for p in out.iterdir()) == ["pose.csv", "pose.json", "report.html"]


def _with_rig(src: Path, dst: Path, edit) -> Path:
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        text = f.attrs["rig_toml"]
        new = edit(text.decode() if isinstance(text, bytes) else text)
        f.attrs["rig_toml"] = new
        if "rig_sha256" in f.attrs:  # the session's own integrity check of its rig text
            f.attrs["rig_sha256"] = sha256_text(new)
    return dst


def _add_bias(text: str) -> str:
    return text.replace("[geometry]\n", f"[geometry]\nbias_m = [{BIAS[0]!r}, {BIAS[1]!r}]\n", 1)


def test_the_rig_bias_is_removed_from_the_calibrated_points(tmp_path, capsys):
    """A calibration fitted on a rig with eq. 3's bias carries it in x, y: pose removes the bias the
    calibration was fitted with (CalibrationModel.image_point), whatever the session's rig says; the
    x, y as fitted (bias kept) would put the angles off by about bias/f."""
    biased_cal_session = _with_rig(CAL_SESSION, tmp_path / "cal_session.h5", _add_bias)
    assert main(["fit", str(biased_cal_session), "--out", str(tmp_path / "fit"), "--orders", "1:32", "--quiet"]) == 0
    cal = tmp_path / "fit" / "calibration.h5"
    from visnav_lab.calib import load

    model = load(cal)
    assert np.allclose(model.bias_m, BIAS)
    vx, vy = np.array([0.01, -0.2]), np.array([0.02, 0.1])
    x, y = model.xy(vx, vy)
    ix, iy = model.image_point(vx, vy)
    assert np.allclose(x - ix, BIAS[0]) and np.allclose(y - iy, BIAS[1])
    for name, session in (("same", _with_rig(SESSION, tmp_path / "pose_session.h5", _add_bias)), ("other", SESSION)):
        assert _pose(session, cal, tmp_path / name) == 0
        result = json.loads((tmp_path / name / "pose.json").read_text())
        assert result["bias_removed_m"] == list(BIAS)
        assert result["summary"]["fraction_all_angles_within_3sigma"] >= 0.97, name
        assert result["summary"]["fraction_in_3sigma_ellipsoid"] >= 0.97, name
        table = {r["quantity"]: r for r in result["table"]}
        assert table["roll error"]["rms"] < 0.1 and table["pitch error"]["rms"] < 0.1, name
        assert (result["notes"] == []) == (name == "same"), result["notes"]  # a rig with another bias is said
    # what the bias alone does to a line of sight: about |bias| / f, far above the pose errors above
    assert np.degrees(np.hypot(*BIAS) / model.focal_length_m) > 0.5


def test_bad_sessions_are_one_line_and_write_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    assert _pose(CAL_SESSION, PAPER_CAL, out) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("visnav-lab: error: ") and len(err.splitlines()) == 1
    assert f"{CAL_SESSION}: reads 1 beacon(s) (0); a pose needs >= 4 ([sweep] beacons)" in err
    coplanar = _with_rig(SESSION, tmp_path / "coplanar.h5", lambda t: re.sub(
        r"extra_beacons_m = .*\n",
        "extra_beacons_m = [[1.5716, 0.3, 0.0], [1.5716, 0.0, 0.3], [1.5716, -0.25, -0.2], [1.5716, 0.15, -0.3]]\n", t))
    assert _pose(coplanar, PAPER_CAL, out) == 2
    assert "are coplanar" in capsys.readouterr().err
    assert not out.exists()
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("x")
    assert _pose(SESSION, PAPER_CAL, other) == 2
    assert "holds other files" in capsys.readouterr().err
    assert [p.name for p in other.iterdir()] == ["keep.txt"]
    # an output that cannot be created: the error names the user's path, not the temporary folder
    assert _pose(SESSION, PAPER_CAL, Path("/proc/visnav-nope")) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("visnav-lab: error: /proc/visnav-nope: cannot write the result folder") and ".tmp" not in err


# -- the pieces: GLSDC with per-point sigma, the radial noise fit ---------------------------------------------

def _frames(K: int, seed: int):
    """K frames of 6 beacons ~1 m around the target origin seen from 4-8 m, projected here with scipy's Rotation
    and a pinhole (C_s^m = R.as_matrix().T for q scalar-last; x = -f d1/d3)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    X = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [-0.8, -0.6, 0.3], [0.5, -0.9, -0.4], [-0.3, 0.7, -0.9]])
    R = Rotation.from_rotvec(rng.normal(0, 0.3, (K, 3)))
    q = R.as_quat()  # [x, y, z, w]: vector first, scalar last
    p = np.column_stack([rng.uniform(-0.5, 0.5, (K, 2)), rng.uniform(4, 8, K)])
    d = p[:, None, :] + np.einsum("kji,nj->kni", R.as_matrix(), X)  # C X = R^T X
    f = 0.01
    return X, q, p, -f * d[..., :2] / d[..., 2:3], f, rng


def test_glsdc_with_per_point_sigma_is_efficient_and_its_covariance_honest():
    """Noise 1-6x different between beacons: weighting each point by its own sigma gives errors whose NEES
    against its own covariance is 6 (the 6 solved parameters) and a smaller attitude error than one sigma."""
    from scipy.spatial.transform import Rotation

    from visnav_lab.nav.pose import solve_frames
    from visnav_lab.nav.types import Sensor

    K = 3000
    X, q, p, xy, f, rng = _frames(K, 11)
    base = 2e-6
    sig = base * np.array([1.0, 1.0, 2.0, 3.0, 4.0, 6.0])[None, :] * rng.uniform(0.7, 1.4, (K, 1))
    z = xy + rng.normal(size=xy.shape) * sig[..., None]
    sensor = Sensor(focal_length_m=f, sigma_m=base, rate_hz=1.0, C_focal_to_master=np.eye(3))
    w = solve_frames(z, X, sensor, point_sigma_m=sig)
    # one sigma for all (their rms; no chi2 test, which a single sigma fails at the noisy beacons)
    one = Sensor(focal_length_m=f, sigma_m=float(np.sqrt(np.mean(sig**2))), rate_hz=1.0, C_focal_to_master=np.eye(3))
    u = solve_frames(z, X, one, {"chi2_alarm_p": 1e-300})
    assert w.ok.all() and u.ok.all()

    def errors(sol):
        C_est = np.swapaxes(Rotation.from_quat(sol.q).as_matrix(), 1, 2)
        C_true = np.swapaxes(Rotation.from_quat(q).as_matrix(), 1, 2)
        # rotation vector of C_est C_true^T with C = exp(-[phi x]) = scipy's from_rotvec(phi).as_matrix().T
        phi = Rotation.from_matrix(np.swapaxes(C_est @ np.swapaxes(C_true, 1, 2), 1, 2)).as_rotvec()
        return np.concatenate([phi, sol.p_m - p], axis=1)

    e = errors(w)
    nees = np.einsum("ki,kij,kj->k", e, np.linalg.inv(w.cov), e)
    assert 5.6 < nees.mean() < 6.4, nees.mean()  # chi2(6): mean 6, its mean over 3000 frames known to 1 %
    assert np.mean(nees <= 16.81) > 0.98  # 99 % point of chi2(6)
    assert 5.6 < w.chi2.mean() < 6.4  # 2N - 6 = 6 residual dof with the right sigmas
    # one sigma for all: less accurate
    mse_w, mse_u = np.mean(e[:, :3] ** 2), np.mean(errors(u)[:, :3] ** 2)
    assert mse_w < 0.8 * mse_u, (mse_w, mse_u)


def test_per_point_sigma_defaults_scaling_and_bad_values():
    from visnav_lab.nav.pose import solve_frames
    from visnav_lab.nav.types import Sensor

    X, _, _, xy, f, rng = _frames(200, 3)
    z = xy + rng.normal(0, 2e-6, xy.shape)
    z[5, 2] = np.nan  # a missing beacon
    sensor = Sensor(focal_length_m=f, sigma_m=2e-6, rate_hz=1.0, C_focal_to_master=np.eye(3))
    a = solve_frames(z, X, sensor)
    same = solve_frames(z, X, sensor, point_sigma_m=np.full(z.shape[:2], 2e-6))
    assert np.array_equal(a.q, same.q, equal_nan=True) and np.array_equal(a.cov, same.cov, equal_nan=True)
    assert list(a.status) == list(same.status) and int(a.n_beacons[5]) == 5
    ps = np.full(z.shape[:2], 6e-6)
    ps[5, 2] = np.nan  # ignored where the beacon is missing
    b = solve_frames(z, X, sensor, point_sigma_m=ps)
    assert b.ok.all() and np.allclose(b.q, a.q, atol=1e-9) and np.allclose(b.cov, 9 * a.cov, rtol=1e-6)
    assert np.allclose(b.chi2, a.chi2 / 9, rtol=1e-9)
    for bad, text in ((0.0, r"point_sigma_m\[0, 0\] = 0.0 must be finite and > 0"),
                      (np.nan, "must be finite and > 0"), (np.ones(4), r"must be \(K,N\) = \(200, 6\)")):
        arr = bad if np.ndim(bad) else np.where(np.arange(6) == 0, bad, 2e-6)[None].repeat(200, 0)
        with pytest.raises(ValueError, match=text):
            solve_frames(z, X, sensor, point_sigma_m=arr)


def test_radial_noise_fit_recovers_a_known_law():
    """Squared residuals drawn as sigma(t)^2 chi2(dof) / dof * dof with sigma(t)^2 = a + c t^4: the fit gives
    a and c back within their statistical error, and the bins' sigmas follow the law."""
    from visnav_lab.tasks.pose_lab import radial_noise_fit, radial_sigma2

    rng = np.random.default_rng(4)
    n = 4000
    t = rng.uniform(0, 1, n)
    a, c = (0.8e-6) ** 2, (2.5e-6) ** 2
    s2 = a + c * t**4
    dof = rng.uniform(0.6, 1.4, n)  # 2 - leverage
    e2 = s2 * rng.chisquare(2, n) / 2 * dof
    coef, bins = radial_noise_fit(t, e2, dof, 8)
    assert len(bins) == 8 and sum(b["n_points"] for b in bins) == n
    tt = np.linspace(0, 1, 11)
    assert np.allclose(np.sqrt(radial_sigma2(coef, tt)), np.sqrt(a + c * tt**4), rtol=0.1)
    assert all(abs(b["sigma_m"] / np.sqrt(a + c * b["t_rms"] ** 4) - 1) < 0.15 for b in bins)
    assert np.all(coef >= 0)
    one, one_bin = radial_noise_fit(t, e2, dof, 1)  # one bin: a constant, the pooled sum e2 / sum dof
    assert len(one_bin) == 1 and one[1:].tolist() == [0.0, 0.0]
    assert one[0] == pytest.approx(e2.sum() / dof.sum())


def _random_covariances(rng, K: int) -> np.ndarray:
    """K correlated 3x3 covariances (correlations up to ~0.9, sigmas spread 10x), in rad^2."""
    A = rng.normal(size=(K, 3, 3)) * rng.uniform(0.2, 2.0, (K, 3, 1)) * 1e-3
    return A @ np.swapaxes(A, 1, 2) + 1e-9 * np.eye(3)


def test_the_ellipsoid_statistic_on_errors_of_a_known_covariance():
    """Errors drawn from known 3x3 covariances (e = L w, L L^T = P, w standard normal, so e^T P^-1 e = |w|^2
    exactly): chi2 is |w|^2, the ellipsoid fraction is 99.73 % within its binomial spread, and a covariance
    0.7x too small (chi2 1/0.7 too large: 98.1 % inside) falls below that spread. The per-angle box on
    uncorrelated angles matches 99.73 %^3 = 99.19 %, and on correlated ones it is more (Sidak)."""
    from scipy.stats import binom

    from visnav_lab.tasks.pose_lab import P_3SIGMA, attitude_chi2, chi2_3sigma, three_sigma_statistics

    rng = np.random.default_rng(12)
    K = 20000
    P = _random_covariances(rng, K)
    w = rng.normal(size=(K, 3))
    e = np.einsum("kij,kj->ki", np.linalg.cholesky(P), w)
    c2 = attitude_chi2(e, P)
    np.testing.assert_allclose(c2, np.sum(w**2, axis=1), rtol=1e-8)
    lo, hi = binom.ppf(0.0005, K, P_3SIGMA) / K, binom.ppf(0.9995, K, P_3SIGMA) / K
    sig = np.sqrt(np.einsum("kii->ki", P))
    st = three_sigma_statistics(e / sig, c2)
    assert lo <= st["fraction_in_3sigma_ellipsoid"] <= hi, (lo, st["fraction_in_3sigma_ellipsoid"], hi)
    assert st["n_outside_3sigma_ellipsoid"] == int(np.sum(np.sum(w**2, axis=1) > chi2_3sigma(3)))
    assert 2.9 < st["mean_chi2_att"] < 3.1  # chi2(3): mean 3, known to +-0.03 over 20000 points
    small = three_sigma_statistics(e / (np.sqrt(0.7) * sig), attitude_chi2(e, 0.7 * P))
    assert small["fraction_in_3sigma_ellipsoid"] < lo, small
    # the box: exactly P_3SIGMA^3 only for uncorrelated angles, more with correlations
    z_ind = rng.normal(size=(K, 3))
    box = three_sigma_statistics(z_ind, np.sum(z_ind**2, axis=1))["fraction_all_angles_within_3sigma"]
    p3 = P_3SIGMA**3
    assert binom.ppf(0.0005, K, p3) / K <= box <= binom.ppf(0.9995, K, p3) / K, box
    assert st["fraction_all_angles_within_3sigma"] >= binom.ppf(0.0005, K, p3) / K
    assert st["expected_fraction_all_angles_within_3sigma"] == pytest.approx(p3)
    empty = three_sigma_statistics(np.zeros((0, 3)), np.zeros(0))
    assert empty["fraction_in_3sigma_ellipsoid"] is None and empty["n_outside_3sigma_ellipsoid"] == 0


def test_encoder_pose_carries_the_lever_arm_into_the_navigation_frames():
    """The rig's pose in the navigation frames (s = lab, m = f) images each beacon where the rig's geometry
    does, with a body-fixed lever arm and a lab-fixed offset (a lab-fixed reading of the arm would not)."""
    from types import SimpleNamespace

    from visnav_lab.geometry import beacon_direction
    from visnav_lab.nav.measurement import focal_vectors
    from visnav_lab.nav.types import Sensor
    from visnav_lab.tasks.pose_lab import encoder_pose

    g = SimpleNamespace(sensor_m=(0.003, -0.002, 0.001), lever_m=(0.004, -0.01, 0.02))
    rng = np.random.default_rng(7)
    roll, pitch, yaw = rng.uniform(-40, 40, 25), rng.uniform(-40, 40, 25), rng.uniform(-10, 10, 25)
    beacons = np.array([[1.5716, 0.0, 0.0], [1.5, 0.3, -0.2], [1.4, -0.4, 0.3], [1.6, 0.1, 0.5]])
    C, p, _ = encoder_pose(g, roll, pitch, yaw)
    sensor = Sensor(0.01, 3e-6, 4.0, np.eye(3))
    for k in range(roll.size):
        d_nav = focal_vectors(C[k], p[k], beacons, sensor)
        d_nav = d_nav / np.linalg.norm(d_nav, axis=-1, keepdims=True)
        for j, b in enumerate(beacons):
            d_rig = beacon_direction(b, g.sensor_m, np.radians(roll[k]), np.radians(pitch[k]), np.radians(yaw[k]),
                                     lever_m=g.lever_m)
            np.testing.assert_allclose(d_nav[j], d_rig, atol=1e-12)
    # the arm matters here: as a lab-fixed offset it would move the directions by ~1e-2 rad
    lab_fixed = SimpleNamespace(sensor_m=np.add(g.sensor_m, g.lever_m), lever_m=(0.0, 0.0, 0.0))
    _, p_wrong, _ = encoder_pose(lab_fixed, roll, pitch, yaw)
    assert np.max(np.abs(p_wrong - p)) > 1e-3
