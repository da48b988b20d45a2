"""fit and apply end to end: real files, the real console script, and bad input."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from visnav_lab.calib import load
from visnav_lab.calib.basis import n_coeffs
from visnav_lab.cli import main
from visnav_lab.rig import load_rig
from visnav_lab.session import SessionWriter

ROOT = Path(__file__).resolve().parents[1]
SESSION = ROOT / "fixtures/sessions/paper_2deg.h5"
CONTRACT = {"session", "n_points_total", "n_points_used", "chosen_order", "orders"}
ORDER_KEYS = {"order", "n_coeffs", "fit_std_x_m", "fit_std_y_m", "fit_rms_x_m", "fit_rms_y_m", "cv_rms_x_m",
              "cv_rms_y_m", "max_abs_x_m", "max_abs_y_m", "cond"}


@pytest.fixture(scope="module")
def fitted_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("fit") / "result"
    done = subprocess.run(
        [sys.executable, "-m", "visnav_lab", "fit", str(SESSION), "--out", str(out), "--orders", "1:25"],
        capture_output=True, text=True,
    )
    assert done.returncode == 0, done.stderr
    assert "chosen order" in done.stdout and "cross-validation fold 5/5" in done.stderr
    return out


def test_fit_writes_every_output(fitted_dir):
    names = {p.name for p in fitted_dir.iterdir()}
    assert {"calibration.h5", "coefficients.csv", "order_report.json", "order_report.csv", "report.html"} <= names
    assert sum(n.endswith(".png") for n in names) == 3
    rep = json.loads((fitted_dir / "order_report.json").read_text())
    assert CONTRACT <= set(rep) and all(ORDER_KEYS <= set(o) for o in rep["orders"])
    assert [o["order"] for o in rep["orders"]] == list(range(1, 26))
    with h5py.File(fitted_dir / "calibration.h5") as f:
        assert sorted(int(k) for k in f["orders"]) == list(range(1, 26))
        o = f["orders/15"]
        assert len(o["a"]) == n_coeffs(15) and list(o["j"][:3]) == [0, 0, 1]
        assert f.attrs["source_sha256"] and "focal_length_m" in f.attrs["rig_toml"]


def test_load_api_and_los(fitted_dir, points_2deg):
    model = load(fitted_dir / "calibration.h5")
    lit = points_2deg["sum"] > 0.1
    vx, vy = points_2deg["vx"][lit], points_2deg["vy"][lit]
    x, y = model.xy(vx, vy)
    inside = model.in_domain(vx, vy)
    assert inside.mean() > 0.97  # NaN outside the fitted domain, a number inside
    assert np.isfinite(x[inside]).all() and np.isnan(x[~inside]).all()
    gx, gy, _ = load_rig().geometry.ideal_points(points_2deg["roll_deg"][lit], points_2deg["pitch_deg"][lit], 0.0)
    assert np.sqrt(np.mean((x - gx)[inside] ** 2)) < 5e-6  # an independent noisy session, same sensor
    los = model.los(vx[inside], vy[inside])
    ix, _ = model.image_point(vx[inside], vy[inside])
    assert np.allclose(np.linalg.norm(los, axis=1), 1.0) and (los[:, 2] > 0).all()
    assert np.allclose(los[:, 0] / los[:, 2], -ix / model.focal_length_m)  # eq. 2 on the image point
    assert not model.in_domain(np.array([0.99, np.nan]), np.array([0.99, 0.0])).any()
    assert load(fitted_dir / "calibration.h5", order=7).order == 7


def test_apply_adds_columns_and_flags_extrapolation(fitted_dir, tmp_path):
    src = tmp_path / "in.csv"
    src.write_text("label,vx,vy\nA,0.01,-0.02\nB,0.99,0.99\nC,-0.3,0.25\n")
    out = tmp_path / "out.csv"
    assert main(["apply", str(fitted_dir / "calibration.h5"), str(src), "--out", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert [r["label"] for r in rows] == ["A", "B", "C"]
    assert [r["in_domain"] for r in rows] == ["1", "0", "1"]
    assert rows[1]["x_m"] == "" and rows[1]["los_z"] == ""  # never extrapolated silently
    model = load(fitted_dir / "calibration.h5")
    x, y = model.xy(0.01, -0.02)
    assert np.isclose(float(rows[0]["x_m"]), x) and np.isclose(float(rows[0]["y_m"]), y)
    los = np.array([float(rows[2][k]) for k in ("los_x", "los_y", "los_z")])
    assert np.isclose(np.linalg.norm(los), 1.0)
    assert main(["apply", str(fitted_dir / "calibration.h5"), str(src), "--out", str(out), "--extrapolate"]) == 0
    assert list(csv.DictReader(out.open()))[1]["x_m"] != ""


def test_apply_bad_input(fitted_dir, tmp_path, capsys):
    src = tmp_path / "in.csv"
    src.write_text("vx,vy\n0.1,0.2\n0.1,oops\n")
    out = tmp_path / "out.csv"
    assert main(["apply", str(fitted_dir / "calibration.h5"), str(src), "--out", str(out)]) == 2
    assert "in.csv:3: column 'vy': not a number" in capsys.readouterr().err
    assert not out.exists()
    assert main(["apply", str(SESSION), str(src), "--out", str(out)]) == 2
    assert "not a visnav-lab calibration" in capsys.readouterr().err


def one_line_error(capsys):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("visnav-lab: error: ")
    return err


def test_fit_bad_input_leaves_the_result_dir_untouched(tmp_path, capsys):
    out = tmp_path / "res"
    out.mkdir()
    (out / "keep.txt").write_text("previous results")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"\x89HDF\r\n garbage")
    assert main(["fit", str(junk), "--out", str(out), "--quiet"]) == 2
    assert "junk.h5: not an HDF5 file" in one_line_error(capsys)
    assert main(["fit", str(tmp_path / "none.h5"), "--out", str(out), "--quiet"]) == 2
    assert "session file not found" in one_line_error(capsys)
    # a folder of someone's files is never replaced by a result
    assert main(["fit", str(SESSION), "--out", str(out), "--orders", "1:3", "--quiet"]) == 2
    assert "holds other files (no calibration.h5); choose another --out" in one_line_error(capsys)
    small = tmp_path / "small.h5"
    with SessionWriter(small, load_rig()) as w:
        w.append({k: np.zeros(20) for k in ("roll_deg", "pitch_deg", "yaw_deg", "vx", "vy")} | {"sum": np.ones(20)})
    assert main(["fit", str(small), "--out", str(tmp_path / "new"), "--orders", "1:40", "--quiet"]) == 2
    err = one_line_error(capsys)
    assert f"{small}: too few valid points for order 40" in err  # names the session
    # 20 points, 16 per training fold: order 3 (10 coefficients, 15 points with the 1.5 x margin) is the
    # highest they support; order 4 (15 coefficients) they would only determine exactly
    assert "the highest order they support is 3" in err and "use --orders 1:3" in err
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"] and not (tmp_path / "new").exists()


def test_fit_replaces_an_earlier_result_only_on_success(tmp_path):
    out = tmp_path / "res"
    assert main(["fit", str(SESSION), "--out", str(out), "--orders", "1:4", "--quiet"]) == 0
    (out / "stale.txt").write_text("old")
    first = (out / "order_report.json").read_text()
    assert main(["fit", str(tmp_path / "missing.h5"), "--out", str(out), "--quiet"]) == 2
    assert (out / "stale.txt").exists() and (out / "order_report.json").read_text() == first
    assert main(["fit", str(SESSION), "--out", str(out), "--orders", "1:6", "--quiet"]) == 0
    assert not (out / "stale.txt").exists() and (out / "calibration.h5").exists()
    assert json.loads((out / "order_report.json").read_text())["orders"][-1]["order"] == 6


def test_broken_calibration_and_unwritable_output_are_one_line(fitted_dir, tmp_path, capsys):
    import shutil

    broken = tmp_path / "broken.h5"
    shutil.copy(fitted_dir / "calibration.h5", broken)
    with h5py.File(broken, "a") as f:
        del f.attrs["focal_length_m"]
    src = tmp_path / "in.csv"
    src.write_text("vx,vy\n0.1,0.2\n")
    assert main(["apply", str(broken), str(src), "--out", str(tmp_path / "o.csv")]) == 2
    assert "broken calibration file: root attribute 'focal_length_m' is missing" in one_line_error(capsys)
    assert main(["apply", str(fitted_dir / "calibration.h5"), str(src), "--out", "/proc/no/such/o.csv"]) == 2
    assert "/proc/no/such" in one_line_error(capsys)


@pytest.fixture(scope="module")
def coarse_session(tmp_path_factory):
    """A first coarse sweep: the paper rig at a 10 deg step (121 points, about 60 lit)."""
    from visnav_lab.synthetic import grid_points, simulate_points

    rig = load_rig()
    r, p = grid_points((-50, 50, 10), (-50, 50, 10))
    path = tmp_path_factory.mktemp("coarse") / "coarse.h5"
    with SessionWriter(path, rig, source="test") as w:
        w.append(simulate_points(rig.geometry, r, p, seed=3))
    return path


def test_default_orders_are_capped_at_what_the_data_support_and_say_so(coarse_session, tmp_path, capsys):
    from visnav_lab.calib.fit import SUPPORT_MARGIN, points_needed

    out = tmp_path / "res"
    assert main(["fit", str(coarse_session), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    rep = json.loads((out / "order_report.json").read_text())
    top = rep["orders"][-1]["order"]
    n_train = rep["n_points_used"] - -(-rep["n_points_used"] // 5)
    # the highest order whose every training fold holds 1.5 x its coefficients, no lower
    assert 1 < top < 40 and SUPPORT_MARGIN * n_coeffs(top) <= n_train < points_needed(top + 1)
    assert n_coeffs(top + 1) <= n_train  # an order the folds would determine exactly is not counted
    note = f"orders capped at 1:{top} instead of the default 1:40"
    assert captured.err.count(note) == 1 and note not in captured.out  # said once, on stderr
    assert note in (out / "report.html").read_text(encoding="utf-8")
    opts = json.loads((out / "fit_options.json").read_text())
    assert opts["orders_fitted"] == [1, top] and opts["orders"] == [1, 40] and note in opts["orders_note"]
    # quiet: the cap is still said, once, on stderr, and not repeated on stdout
    assert main(["fit", str(coarse_session), "--out", str(out), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err.count(note) == 1 and note not in captured.out
    # an explicit range beyond the data is an error naming the --orders to use (even the default's 1:40)
    for orders in ("1:30", "1:40"):
        assert main(["fit", str(coarse_session), "--out", str(tmp_path / "x"), "--orders", orders]) == 2
        assert f"use --orders 1:{top}" in one_line_error(capsys)
    # an explicit --order beyond the capped range is refused, naming the order to choose
    assert main(["fit", str(coarse_session), "--out", str(tmp_path / "y"), "--order", "35", "--quiet"]) == 2
    assert f"choose --order {top} or lower" in one_line_error(capsys)
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def _tiny_session(path: Path, n: int) -> Path:
    """A session of ``n`` lit points near the optical axis."""
    from visnav_lab.synthetic import simulate_points

    rig = load_rig()
    roll = np.linspace(-6.0, 6.0, n)
    with SessionWriter(path, rig, source="test") as w:
        w.append(simulate_points(rig.geometry, roll, -roll / 2, seed=1))
    return path


@pytest.mark.parametrize("n", [1, 2, 3, 6])
def test_too_few_points_for_any_calibration_is_one_clear_message(n, tmp_path, capsys):
    from visnav_lab.calib.fit import min_points

    session = _tiny_session(tmp_path / "tiny.h5", n)
    need = min_points(1, 5)
    assert n < need <= 8
    for extra in ([], ["--orders", "1:3"]):
        assert main(["fit", str(session), "--out", str(tmp_path / "r"), "--quiet", *extra]) == 2
        line = one_line_error(capsys)
        points = "1 usable point:" if n == 1 else f"{n} usable points:"
        assert f"{points} too few for any calibration of order >= 1 (needs at least {need}" in line
        assert "--orders" not in line and "order -1" not in line and "0:0" not in line, line
    assert not (tmp_path / "r").exists() and not list(tmp_path.glob(".r.tmp-*"))


def test_just_enough_points_fit_order_one(tmp_path, capsys):
    from visnav_lab.calib.fit import min_points

    session = _tiny_session(tmp_path / "tiny.h5", min_points(1, 5))
    assert main(["fit", str(session), "--out", str(tmp_path / "r"), "--quiet"]) == 0
    assert json.loads((tmp_path / "r/order_report.json").read_text())["orders"][-1]["order"] == 1
    capsys.readouterr()


def test_an_unusable_out_is_refused_before_the_fit_naming_the_out_as_given(coarse_session, tmp_path, capsys,
                                                                          monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "blocker").write_text("a file")
    for out, why in (("blocker/res", "blocker is a file, not a folder"), ("/sys/visnav-res", "cannot write in /sys")):
        assert main(["fit", str(coarse_session), "--out", out]) == 2
        captured = capsys.readouterr()
        line = captured.err.strip().splitlines()[-1]
        assert line.startswith(f"visnav-lab: error: {out}: ") and why in line, line
        assert ".tmp-" not in captured.err and "cross-validation" not in captured.err  # before any fitting
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocker"]


def test_a_full_disk_is_refused_before_the_fit_and_the_flag_it_names_exists(coarse_session, tmp_path, small_disk):
    d = small_disk  # a 120 KiB tmpfs at tmp_path / "full"
    for command in ("fit", "compare"):
        cmd = [sys.executable, "-m", "visnav_lab", command, str(coarse_session), "--out", "full/res"]
        done = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=300)
        assert done.returncode == 2, done.stderr
        assert done.stderr.startswith(f"visnav-lab: error: full/res: the {command} result needs about")
        assert "pass --ignore-free-space" in done.stderr and "fold" not in done.stderr
        # the flag the message names exists; the write then fails as one line naming --out, nothing left
        done = subprocess.run([*cmd, "--ignore-free-space", "--quiet"], capture_output=True, text=True,
                              cwd=tmp_path, timeout=300)
        assert done.returncode == 2 and "--ignore-free-space: going ahead" in done.stderr, done.stderr
        last = done.stderr.strip().splitlines()[-1]
        assert last.startswith("visnav-lab: error: full/res: ") and "Traceback" not in done.stderr, last
        assert list(d.iterdir()) == []


def test_self_calibrate_on_a_design_that_determines_nothing_says_so(coarse_session, tmp_path, capsys):
    from visnav_lab.report.statistics import um

    out = tmp_path / "res"
    assert main(["fit", str(coarse_session), "--out", str(out), "--self-calibrate"]) == 0
    captured = capsys.readouterr()
    text = captured.out
    est = json.loads((out / "rig_estimate.json").read_text())
    # the held-out figures under their documented name and format, not "held-out rms: 2.2 um"
    ho = est["holdout"]
    assert (f"self-cal held-out RMS ({ho['n_holdout']} points): {um(ho['rms_surveyed_rig_m'])} um with the surveyed "
            f"rig, {um(ho['rms_estimated_rig_m'])} um with the estimated rig") in text
    assert "held-out rms" not in captured.err + captured.out
    if est["observable"]:
        pytest.skip(f"this design determines {est['observable']}")
    assert "self-calibration: this session determines no rig parameter" in text
    assert "warning: this design determines nothing" in text and "visnav-lab plan" in text
    for name in est["unobservable"]:
        assert name in text
    page = (out / "report.html").read_text(encoding="utf-8")
    assert "self-calibration: this session determines no rig parameter" in page
    assert '<a href="rig_estimate.json">' in page


def test_demo_on_a_coarse_step_caps_the_orders_and_takes_orders(tmp_path, capsys):
    """The README's demo at --step 10 (121 points) fits what the sweep supports; --orders beyond it is refused."""
    import re
    import shlex

    assert main(["demo", "--step", "10", "--out", str(tmp_path / "d"), "--quiet"]) == 0
    captured = capsys.readouterr()
    rep = json.loads((tmp_path / "d/calibration/order_report.json").read_text())
    top = rep["orders"][-1]["order"]
    note = f"note: orders capped at 1:{top} instead of the default 1:40"
    assert captured.err.count(note) == 1 and note not in captured.out and top < 40
    # the demo writes no compare: the report's link to it says so and gives the command that writes it there
    page = (tmp_path / "d/calibration/report.html").read_text(encoding="utf-8")
    m = re.search(r'<a href="\.\./calibration-compare/compare\.html">[^<]*</a> <small class="link-note">'
                  r"\(not written yet: ([^<]*)\)</small>", page)
    assert m, page[:3000]
    import html as _html
    words = shlex.split(_html.unescape(m.group(1)))
    assert words[:3] == ["visnav-lab", "compare", str(tmp_path / "d/session.h5")]
    assert words[3:] == ["--out", str(tmp_path / "d/calibration-compare"), "--fit", str(tmp_path / "d/calibration")]
    assert main(["demo", "--step", "10", "--out", str(tmp_path / "e"), "--orders", "1:30", "--quiet"]) == 2
    assert f"use --orders 1:{top}" in one_line_error(capsys)
    assert not (tmp_path / "e/calibration").exists()


def test_the_fit_library_options_of_an_orders_argument(coarse_session, tmp_path):
    """FitOptions.for_orders: None (no --orders) caps the default range and says so; an explicit range,
    1:40 included, is fitted as asked or refused naming the --orders to use (what replay --fit needs)."""
    from visnav_lab.calib.fit import DEFAULT_ORDERS, FitOptions
    from visnav_lab.errors import VisnavError
    from visnav_lab.tasks.fit import fit_session

    messages: list[str] = []
    capped = FitOptions.for_orders(None)
    assert capped.orders == DEFAULT_ORDERS and capped.capping() and capped.orders_arg is None
    result, _ = fit_session(coarse_session, tmp_path / "a", capped, messages.append)
    top = result.orders[-1]
    assert top < 40 and result.orders_note.startswith(f"orders capped at 1:{top}")
    assert result.orders_note in messages
    explicit = FitOptions.for_orders((1, 40), folds=5)
    assert not explicit.capping() and explicit.orders_arg == (1, 40)
    for options in (explicit, FitOptions.for_orders((1, 39)), FitOptions(orders=(1, 40), cap_orders=False)):
        with pytest.raises(VisnavError, match=rf"use --orders 1:{top}\b"):
            fit_session(coarse_session, tmp_path / "b", options)
    assert not (tmp_path / "b").exists()
    ok, _ = fit_session(coarse_session, tmp_path / "c", FitOptions.for_orders((1, top)))
    assert ok.orders == list(range(1, top + 1)) and ok.orders_note == ""


def test_a_forced_order_is_said_plainly_in_the_terminal_the_report_and_the_file(tmp_path, capsys):
    """--order N: the verdict (CV RMS against the best order's, the roughness remedy chosen for N) on
    stdout, in report.html and calibration.h5; an order the remedy cannot bring within 2x says so."""
    out = tmp_path / "forced"
    assert main(["fit", str(SESSION), "--out", str(out), "--orders", "1:12", "--order", "2", "--quiet"]) == 0
    text = capsys.readouterr().out
    line = next(t for t in text.splitlines() if t.startswith("warning: order 2:"))
    # the decision leads (issue 12 review, item 3): the advice before the detail
    assert line.startswith("warning: order 2: NOT USABLE AS ASKED - ") and "use --order auto" in line
    assert line.index("use --order auto") < line.index("Detail: CV RMS")
    html = (out / "report.html").read_text(encoding="utf-8")
    summary = html[html.index("<h2>Summary</h2>"):]
    # the decision is the summary's first line, above its list (not inside a bullet)
    assert summary.index('<p id="verdict" class="warning"') < summary.index("<ul>")
    assert "--order 2: NOT USABLE AS ASKED" in summary[:summary.index("<ul>")] and 'id="remedy"' in html
    with h5py.File(out / "calibration.h5") as f:
        remedy = json.loads(f.attrs["remedy"])
    assert remedy["forced_order"]["order"] == 2 and remedy["forced_order"]["usable"] is False
    assert [r["order"] for r in remedy["orders"]] == list(range(1, 13))
    assert all(r["roughness"] >= 0 and 0 < r["effective_dof"] <= n_coeffs(r["order"]) + 1e-9 for r in remedy["orders"])
    assert main(["info", str(out / "calibration.h5")]) == 0
    assert "NOT USABLE AS ASKED" in capsys.readouterr().out


def test_fit_help_states_the_real_weights_default_and_info_the_real_domain(fitted_dir, capsys):
    from visnav_lab.calib.fit import DEFAULT_WEIGHTS, FitOptions

    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    helptext = " ".join(capsys.readouterr().out.split())
    assert f"point weights (default: {DEFAULT_WEIGHTS};" in helptext and FitOptions().weights == DEFAULT_WEIGHTS
    assert main(["info", str(fitted_dir / "calibration.h5")]) == 0
    line = next(t for t in capsys.readouterr().out.splitlines() if t.startswith("domain:"))
    assert "nearest-neighbour spacing" in line and "fitted points" in line and "inside their convex hull" in line


def test_fit_computes_the_order_report_once(coarse_session, tmp_path, monkeypatch):
    """calibration.h5's statistics and order_report.json are the same report, computed once per fit."""
    import importlib

    order_report_module = importlib.import_module("visnav_lab.report.order_report")
    write_module = importlib.import_module("visnav_lab.report.write")

    calls = []
    real = order_report_module.order_report

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(order_report_module, "order_report", counting)
    monkeypatch.setattr(write_module, "order_report", counting)
    out = tmp_path / "once"
    assert main(["fit", str(coarse_session), "--out", str(out), "--quiet"]) == 0
    assert len(calls) == 1
    with h5py.File(out / "calibration.h5") as f:
        stats = json.loads(f.attrs["statistics"])
    assert stats == json.loads((out / "order_report.json").read_text())


def test_a_session_without_sample_variances_cannot_tell_and_records_the_weights_it_used(tmp_path, capsys):
    """Issue 12 review, items 1-2: without vx_std/vy_std the noise is unknown, so a forced order's verdict
    (a ratio of CV RMS values: paper_2deg's order 20 read 1.43x "usable", 2.33x true) says it CANNOT TELL
    and is not ok; the default light weights fall back to none, and fit_options.json, calibration.h5 and the
    report record "none" with the reason, with one warning line on stdout."""
    from visnav_lab.calib.fit import FitOptions
    from visnav_lab.cli.calib import describe_fit
    from visnav_lab.tasks.fit import fit_session

    src = ROOT / "fixtures/sessions/paper_2deg.csv"
    with open(src, newline="") as f:
        rows = list(csv.DictReader(f))
    keep = [k for k in rows[0] if k not in ("vx_std", "vy_std", "n_samples")]
    nostd = tmp_path / "nostd.csv"
    with open(nostd, "w", newline="") as f:
        w = csv.DictWriter(f, keep, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    assert main(["import", str(nostd), "--out", str(tmp_path / "nostd.h5")]) == 0
    out = tmp_path / "fit"
    result, _ = fit_session(tmp_path / "nostd.h5", out, FitOptions.for_orders((1, 14), order=8))
    assert result.fit_weights is None and result.options.weights == "light"
    for o in result.orders:  # no order, not even the best, is called usable without the noise
        ok, text = result.order_verdict(o)
        assert not ok and text.startswith(f"order {o}: CANNOT TELL WHETHER ORDER {o} IS USABLE - the session has "
                                          "no sample variances") and "use --order auto" in text
    lines = describe_fit(result, out)
    warned = [t for t in lines if t.startswith("warning:")]
    assert warned == ["warning: weights none: light asked; no sample variances (the fit is unweighted)",
                      warned[1]] and warned[1].startswith("warning: order 8: CANNOT TELL WHETHER ORDER 8 IS USABLE")
    opts = json.loads((out / "fit_options.json").read_text())
    assert opts["weights"] == "none" and opts["weights_note"] == "light asked; no sample variances"
    with h5py.File(out / "calibration.h5") as f:
        assert f.attrs["weights"] == "none" and f.attrs["weights_note"] == "light asked; no sample variances"
        assert json.loads(f.attrs["remedy"])["forced_order"]["usable"] is False
    html = (out / "report.html").read_text(encoding="utf-8")
    assert "weights: none (light asked; no sample variances; the fit is unweighted)" in html
    assert "weights_note" in html  # the provenance's fit options too
    banner = html[html.index("<h2>Summary</h2>"):html.index("<ul>", html.index("<h2>Summary</h2>"))]
    assert '<p id="verdict" class="warning"' in banner and "CANNOT TELL WHETHER ORDER 8 IS USABLE" in banner
