"""Replay: a recorded session through the real sequencer and the fit, and ``emulate --replay``."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from drivers.esp301 import Esp301
from drivers.kpa101 import Kpa101
from visnav_lab.calib.fit import FitOptions
from visnav_lab.cli import main
from visnav_lab.errors import VisnavError
from visnav_lab.replay import Recording, ReplayOptions, replay_session
from visnav_lab.rig import parse_rig
from visnav_lab.session import read_session
from visnav_lab.tasks.fit import fit_session
from visnav_lab.tasks.sweep import SweepOptions, run_sweep
from visnav_lab.virtual_lab import VirtualLab

ROOT = Path(__file__).resolve().parents[1]
V1_FIXTURE = ROOT / "fixtures" / "sessions" / "paper_2deg.h5"
REPLAY_TIMING_COLUMNS = {"t_start", "t_end", "settle_s"}  # describe the replay, not the recording
SMALL_ORDERS = FitOptions(orders=(1, 5))

RIG_TEXT = """
[geometry]
focal_length_m = 0.01
beacon_m = [1.5716, 0.0, 0.0]

[sweep]
roll_deg = [-40.0, 40.0, 10.0]
pitch_deg = [-40.0, 40.0, 10.0]
samples_per_point = 5
settle_s = 0.2
reference_every = 20
"""


def record(path: Path, *, abort_after: int | None = None, time_scale: float = 200.0) -> Path:
    """A real emulated sweep (virtual lab over ptys) into ``path``; optionally aborted after N points."""
    rig = parse_rig(RIG_TEXT, source="test-rig.toml")
    seqs = []

    def progress(p) -> None:
        if abort_after is not None and p.done >= abort_after:
            seqs[0].abort("test abort")

    outcome = run_sweep(rig, path, SweepOptions(emulate=True, time_scale=time_scale), on_progress=progress,
                        on_sequencer=seqs.append, handle_signals=False)
    assert outcome.status == ("complete" if abort_after is None else "aborted")
    return path


@pytest.fixture(scope="session")
def recorded(tmp_path_factory) -> Path:
    return record(tmp_path_factory.mktemp("rec") / "recorded.h5")


@pytest.fixture(scope="session")
def aborted(tmp_path_factory) -> Path:
    return record(tmp_path_factory.mktemp("rec") / "aborted.h5", abort_after=30)


def test_replay_serves_every_recorded_value_through_the_sequencer(recorded, tmp_path):
    result = replay_session(recorded, tmp_path / "r.h5")
    assert result.outcome.status == "complete"
    src, dst = read_session(recorded), read_session(tmp_path / "r.h5")
    assert dst.n_points == src.n_points == 87
    for name, values in src.points.items():
        if name not in REPLAY_TIMING_COLUMNS:
            np.testing.assert_array_equal(dst.points[name], values, err_msg=name)
    assert dst.attrs["replay_of"] == str(recorded.resolve())
    assert dst.attrs["status"] == "complete" and dst.attrs["source"] == "sweep"
    assert dst.extras["events"]["kind"][0] == b"replay"
    assert json.loads(dst.attrs["devices"])["gimbal"]["device"] == "replay"


@pytest.mark.parametrize("which", ["v2 sweep", "v1 import"])
def test_fit_of_the_replay_equals_fit_of_the_file(which, recorded, tmp_path):
    source, opts = (recorded, SMALL_ORDERS) if which == "v2 sweep" else (V1_FIXTURE, FitOptions(orders=(1, 12)))
    replayed = replay_session(source, tmp_path / "r.h5", ReplayOptions(fit=True, fit_options=opts))
    direct, _ = fit_session(source, tmp_path / "direct", opts)
    assert replayed.fit is not None and (replayed.fit_dir / "calibration.h5").exists()
    assert replayed.fit.chosen_order == direct.chosen_order
    assert replayed.fit.coefficients.keys() == direct.coefficients.keys()
    for order, (a, b) in direct.coefficients.items():
        np.testing.assert_allclose(replayed.fit.coefficients[order][0], a, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(replayed.fit.coefficients[order][1], b, rtol=1e-12, atol=1e-15)


def test_aborted_session_replays_only_what_it_holds(aborted, tmp_path):
    src = read_session(aborted)
    assert src.attrs["status"] == "aborted" and 30 <= src.n_points < 87
    result = replay_session(aborted, tmp_path / "r.h5")
    dst = read_session(result.session_path)
    assert result.outcome.status == "complete" and result.outcome.total == src.n_points
    np.testing.assert_array_equal(dst.points["grid_index"], src.points["grid_index"])
    np.testing.assert_array_equal(dst.points["vx"], src.points["vx"])


def test_speed_scales_the_recorded_timing(recorded, tmp_path):
    rec = Recording.load(recorded)
    assert rec.timed
    recorded_s = float(rec.durations_s.sum())
    t0 = time.monotonic()
    replay_session(recorded, tmp_path / "slow.h5", ReplayOptions(speed=1.0))  # speed 1: the recorded pace
    slow = time.monotonic() - t0
    t0 = time.monotonic()
    replay_session(recorded, tmp_path / "fast.h5", ReplayOptions(speed=0.0))
    fast = time.monotonic() - t0
    assert slow >= 0.9 * recorded_s
    assert slow <= recorded_s + 5.0
    assert fast < 0.5 * slow


def test_v1_session_without_timing_replays_at_the_estimated_pace():
    rec = Recording.load(V1_FIXTURE)
    assert not rec.timed and rec.plan.grid_shape == (51, 51)
    assert np.all(rec.durations_s >= rec.plan.sweep.settle_s)
    assert sorted(rec.plan.grid_index) == list(range(51 * 51))


def test_abort_mid_replay_stops_the_axes_and_resume_completes(recorded, tmp_path):
    out = tmp_path / "r.h5"
    seqs = []

    def progress(p) -> None:
        if p.done == 10:
            seqs[0].abort("test abort")

    first = replay_session(recorded, out, ReplayOptions(speed=0), on_progress=progress, on_sequencer=seqs.append)
    assert first.outcome.status == "aborted" and first.outcome.recorded == 10
    assert seqs[0].gimbal.stop_calls == 1
    assert read_session(out).attrs["status"] == "aborted"
    second = replay_session(recorded, out, ReplayOptions(resume=True))
    assert second.outcome.status == "complete"
    src, dst = read_session(recorded), read_session(out)
    assert sorted(dst.points["plan_index"].astype(int)) == list(range(src.n_points))
    order = np.argsort(dst.points["plan_index"])
    np.testing.assert_array_equal(dst.points["vx"][order], src.points["vx"])
    np.testing.assert_array_equal(dst.points["sum"][order], src.points["sum"])


def test_repeated_angles_are_served_once_each_in_recording_order(recorded):
    rec = Recording.load(recorded)
    assert (rec.plan.grid_index < 0).sum() >= 3  # reference revisits at (0, 0), like grid point (0, 0)
    served = [rec.take(r, p) for r, p in zip(rec.plan.roll_deg, rec.plan.pitch_deg)]
    assert served == list(range(rec.n_points))
    nearest_commanded = int(np.argmin(np.hypot(rec.plan.roll_deg, rec.plan.pitch_deg)))
    assert rec.take(0.0, 0.0) == nearest_commanded  # all served: the nearest commanded visit


def test_bad_session_files_are_one_line_errors(tmp_path, capsys):
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5\n")
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = [1.0]
    for path, fragment in ((text, "not an HDF5 file"), (foreign, "not a visnav-lab session"),
                           (tmp_path / "missing.h5", "not found")):
        with pytest.raises(VisnavError, match=fragment):
            Recording.load(path)
        assert main(["replay", str(path), "--out", str(tmp_path / "o.h5")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and fragment in err[0] and str(path) in err[0]
    assert main(["replay", str(V1_FIXTURE), "--speed", "-1"]) == 2
    assert "--speed" in capsys.readouterr().err


def test_replay_refuses_to_overwrite(recorded, tmp_path):
    out = tmp_path / "r.h5"
    replay_session(recorded, out)
    with pytest.raises(VisnavError, match="exists"):
        replay_session(recorded, out)


def test_replay_cli_with_fit(recorded, tmp_path):
    out = tmp_path / "cli.h5"
    done = subprocess.run([sys.executable, "-m", "visnav_lab", "replay", str(recorded), "--out", str(out),
                           "--fit", "--orders", "1:5"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert f"replay complete: 87 of 87 points in {out}" in done.stdout
    assert (tmp_path / "cli-fit" / "calibration.h5").exists()
    first = done.stderr.splitlines()[0]
    assert first.startswith(f"replay of {recorded.resolve()} (87 recorded points") and "replay: replay" not in done.stderr
    assert "replay: 87/87" in done.stderr and "sweep:" not in done.stderr  # the progress says what runs


def test_replay_refuses_recorded_points_beyond_the_rig_limits_as_a_sweep_does(tmp_path):
    """A rig without [sweep] has the default limits (+-60 deg): an import holding a point at 70 deg
    reads (its angles are physical) but is not replayed: the sequencer's check, before anything is written."""
    from visnav_lab.session import SessionWriter

    rig = parse_rig("[geometry]\nfocal_length_m = 0.01\nbeacon_m = [1.5716, 0.0, 0.0]\n", "bare.toml")
    src = tmp_path / "wide.h5"
    n = 5
    with SessionWriter(src, rig, source="import:wide.csv") as w:
        w.append({"roll_deg": np.array([0.0, 10.0, 20.0, 70.0, 0.0]), "pitch_deg": np.zeros(n),
                  "yaw_deg": np.zeros(n), "vx": np.zeros(n), "vy": np.zeros(n), "sum": np.full(n, 0.5)})
    assert read_session(src).n_points == n
    out = tmp_path / "r.h5"
    with pytest.raises(VisnavError, match=r"wide\.h5: the recorded points leave the rig's limits: point 3: roll 70 deg"):
        replay_session(src, out)
    assert not out.exists()


def test_emulated_psd_answers_from_the_nearest_recorded_point(recorded):
    rec = Recording.load(recorded)
    pts = rec.session.points
    with VirtualLab(replay=recorded, time_scale=50.0) as lab:
        assert lab.describe()["replay"] == str(recorded)
        with Esp301(lab.gimbal_url) as g, Kpa101(lab.psd_url) as psd:
            g.motor_on()
            for target, expect in (((10.0, -20.0), (10.0, -20.0)), ((11.8, -21.9), (10.0, -20.0)),
                                   ((-22.5, 33.0), (-20.0, 30.0))):
                g.move_to(*target)
                g.wait_done()
                row = rec.nearest(*g.position())
                assert (pts["roll_deg"][row], pts["pitch_deg"][row]) == expect
                reading = psd.read(3)
                assert reading.vx == pytest.approx(pts["vx"][row], abs=2e-3)
                assert reading.vy == pytest.approx(pts["vy"][row], abs=2e-3)
                assert reading.sum == pytest.approx(pts["sum"][row], rel=2e-3)


def test_emulate_cli_replay(recorded, tmp_path):
    bad = subprocess.Popen([sys.executable, "-m", "visnav_lab", "emulate", "--replay", str(recorded), "--rig",
                            str(ROOT / "fixtures" / "rigs" / "paper.toml")], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)  # refused; runs meanwhile
    proc = subprocess.Popen([sys.executable, "-m", "visnav_lab", "emulate", "--replay", str(recorded)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        info = json.loads(proc.stdout.readline())
        assert info["replay"] == str(recorded)
        with Esp301(info["gimbal"]["port"]) as g, Kpa101(info["psd"]["port"]) as psd:
            g.motor_on()
            g.move_to(20.0, 0.0)
            g.wait_done()
            rec = Recording.load(recorded)
            row = rec.nearest(20.0, 0.0)
            assert psd.read(2).vx == pytest.approx(rec.session.points["vx"][row], abs=2e-3)
    finally:
        proc.terminate()
        assert proc.wait(10) == 0
        proc.stdout.close()
        proc.stderr.close()
    _, bad_err = bad.communicate(timeout=60)
    assert bad.returncode == 2 and "--replay" in bad_err and len(bad_err.strip().splitlines()) == 1


def _cli_side_by_side(*argvs: list[str], timeout: float = 120) -> list[subprocess.CompletedProcess]:
    """``visnav-lab`` runs started together (they read the same session, write different outputs)."""
    procs = [subprocess.Popen([sys.executable, "-m", "visnav_lab", *a], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for a in argvs]
    done = []
    for a, p in zip(argvs, procs):
        try:
            out, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
            raise
        done.append(subprocess.CompletedProcess(a, p.returncode, out, err))
    return done


def test_replay_fit_orders_explicit_beyond_support_is_refused_default_is_capped(recorded, tmp_path):
    explicit, default = _cli_side_by_side(
        ["replay", str(recorded), "--out", str(tmp_path / "e.h5"), "--fit", "--orders", "1:40"],
        ["replay", str(recorded), "--out", str(tmp_path / "d.h5"), "--fit"])
    assert explicit.returncode == 2, explicit.stderr
    last = explicit.stderr.strip().splitlines()[-1]
    assert "use --orders 1:" in last and "Traceback" not in explicit.stderr
    assert not (tmp_path / "e-fit").exists()
    assert default.returncode == 0, default.stderr
    assert "capped" in default.stderr and (tmp_path / "d-fit" / "calibration.h5").exists()
    assert "not recorded (called from Python)" not in (tmp_path / "d-fit" / "report.html").read_text()
