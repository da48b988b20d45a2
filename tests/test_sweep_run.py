"""Sweeps end to end: real drivers through real pyserial to the virtual lab's emulators."""

import os
import re
import threading
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from visnav_lab.errors import VisnavError
from visnav_lab.rig import parse_rig
from visnav_lab.session import read_session
from visnav_lab.sweep.plan import build_plan
from visnav_lab.tasks.sweep import SweepOptions, run_sweep
from visnav_lab.virtual_lab import VirtualLab

RIG = """
[geometry]
focal_length_m = 0.01
beacon_m = [1.5716, 0, 0]

[sweep]
roll_deg = [-20.0, 20.0, 10.0]
pitch_deg = [-20.0, 20.0, 10.0]
samples_per_point = 4
settle_s = 0.05
reference_every = 10
roll_limits_deg = [-30.0, 30.0]
pitch_limits_deg = [-30.0, 30.0]
"""
FAST = 400.0


def rig(text=RIG):
    return parse_rig(text, "sweep-test.toml")


def check_complete(path, plan):
    s = read_session(path)
    assert s.attrs["status"] == "complete"
    idx = s.points["plan_index"].astype(int)
    assert sorted(idx) == list(range(len(plan)))  # every planned point exactly once
    assert np.array_equal(s.points["grid_index"], plan.grid_index[idx])
    assert np.all(np.isfinite(s.points["vx"])) and np.all(np.isfinite(s.points["vy"]))
    # the encoder agrees with the command: the gimbal really went there (and was re-homed after resets)
    assert np.max(np.abs(s.points["roll_meas_deg"] - s.points["roll_deg"])) < 0.05
    assert np.max(np.abs(s.points["pitch_meas_deg"] - s.points["pitch_deg"])) < 0.05
    return s


def kinds(session):
    return [k.decode() for k in session.extras["events"]["kind"]]


def messages(session):
    return [m.decode() for m in session.extras["events"]["message"]]


def test_sweep_records_every_point_and_sets_the_controller_limits(tmp_path):
    r = rig()
    plan = build_plan(r)
    limits = {}
    engine = []

    def first_point(_progress):  # after setup: ask the controller what its soft limits are
        if not limits:
            g = engine[0].gimbal
            limits["roll"] = (g.roll.left_limit, g.roll.right_limit)
            limits["pitch"] = (g.pitch.left_limit, g.pitch.right_limit)

    out = run_sweep(r, tmp_path / "s.h5", SweepOptions(emulate=True, time_scale=FAST), on_sequencer=engine.append,
                    on_progress=first_point, handle_signals=False)
    assert (out.status, out.recorded, out.total) == ("complete", len(plan), len(plan))
    s = check_complete(tmp_path / "s.h5", plan)
    assert limits == {"roll": (-30.0, 30.0), "pitch": (-30.0, 30.0)}  # queried back from the controller
    assert kinds(s)[0] == "start" and kinds(s)[-1] == "complete"
    lit = s.points["sum"] > 0.05
    assert lit.sum() >= 20 and np.all(s.points["vx_std"][lit] > 0) and np.all(s.points["n_samples"] == 4)
    assert '"model": "ESP301"' in s.attrs["devices"] and "KPA101" in s.attrs["devices"]


@pytest.mark.parametrize(
    "spec, kind",
    [
        ("gimbal:drop=0.002", "drop"),
        ("gimbal:garbage=0.002", "garbage"),
        ("psd:stall=0.002:0.3", "stall"),
        ("gimbal:reset@3000", "reset"),
        ("psd:reset@2000", "reset"),
        ("gimbal:disconnect@2500:0.2", "disconnect"),
    ],
)
def test_sweep_survives_every_fault_kind(tmp_path, spec, kind):
    r = rig()
    with VirtualLab(r, time_scale=FAST, faults=spec, seed=7, link_dir=str(tmp_path)) as lab:
        out = run_sweep(r, tmp_path / "s.h5", lab=lab, handle_signals=False)
        injected = sum(p.counts[kind] for p in lab.plans.values() if p is not None)
    assert out.status == "complete", out.reason
    assert injected >= 1
    s = check_complete(tmp_path / "s.h5", build_plan(r))
    log = messages(s)
    assert any(f"{kind}" in m and "injected" in m for m in log)  # the faults are in the event log
    if spec.startswith("gimbal:reset"):
        assert "reset" in kinds(s)  # motors off after the power cycle: set up and homed again


def test_a_gimbal_that_stops_answering_aborts_resumably(tmp_path):
    r = rig()
    with VirtualLab(r, time_scale=FAST, faults="gimbal:stall@4000:6000", seed=1) as lab:
        t0 = time.monotonic()
        out = run_sweep(r, tmp_path / "s.h5", lab=lab, handle_signals=False)
        elapsed = time.monotonic() - t0
    assert out.status == "aborted" and "DeviceTimeout" in out.reason and "gimbal" in out.reason
    assert elapsed < 60
    s = read_session(tmp_path / "s.h5")
    assert s.attrs["status"] == "aborted" and 0 < s.n_points < out.total
    assert kinds(s).count("retry") >= 1 and kinds(s)[-3:] == ["abort", "link", "faults"]  # link: driver retries
    # resume on a healthy lab with the same instruments (the emulators' serials follow the seed)
    out2 = run_sweep(r, tmp_path / "s.h5", SweepOptions(resume=True, emulate=True, time_scale=FAST, seed=1),
                     handle_signals=False)
    assert out2.status == "complete"
    assert "resume" in kinds(check_complete(tmp_path / "s.h5", build_plan(r)))


def test_pause_holds_the_sweep_and_resume_continues(tmp_path):
    r = rig()
    seen = {}

    def control(seq):
        def worker():
            while seq.file.n_points < 5:
                time.sleep(0.005)
            seq.pause()
            time.sleep(0.4)
            seen["during"] = seq.file.n_points
            seen["state"] = seq.state
            time.sleep(0.3)
            seen["after_wait"] = seq.file.n_points
            seq.resume()

        threading.Thread(target=worker, daemon=True).start()

    out = run_sweep(r, tmp_path / "s.h5", SweepOptions(emulate=True, time_scale=FAST), on_sequencer=control,
                    handle_signals=False)
    assert out.status == "complete"
    assert seen["state"] == "paused" and seen["during"] == seen["after_wait"]  # nothing recorded while paused
    k = kinds(read_session(tmp_path / "s.h5"))
    assert k.index("pause") < k.index("resume")


def test_abort_from_another_thread_stops_and_marks_aborted(tmp_path):
    r = rig()

    def control(seq):
        def worker():
            while seq.file.n_points < 3:
                time.sleep(0.005)
            seq.abort("operator pressed abort")

        threading.Thread(target=worker, daemon=True).start()

    out = run_sweep(r, tmp_path / "s.h5", SweepOptions(emulate=True, time_scale=FAST), on_sequencer=control,
                    handle_signals=False)
    assert out.status == "aborted" and out.reason == "operator pressed abort"
    s = read_session(tmp_path / "s.h5")
    assert s.attrs["status"] == "aborted" and 3 <= s.n_points < out.total


def test_resume_refuses_a_different_rig_or_plan(tmp_path):
    r = rig()
    path = tmp_path / "s.h5"
    out = run_sweep(r, path, SweepOptions(emulate=True, time_scale=FAST), handle_signals=False,
                    on_progress=lambda p: p.done >= 3 and engine[0].abort("test"), on_sequencer=(engine := []).append)
    assert out.status == "aborted"
    other = rig(RIG.replace("settle_s = 0.05", "settle_s = 0.06"))
    with pytest.raises(VisnavError, match=r"\[sweep\] settle_s: recorded 0\.05, now 0\.06; refusing to resume"):
        run_sweep(other, path, SweepOptions(resume=True, emulate=True, time_scale=FAST), handle_signals=False)
    moved = rig(RIG.replace("beacon_m = [1.5716, 0, 0]", "beacon_m = [1.6, 0, 0]"))
    with pytest.raises(VisnavError, match=r"\[geometry\] beacon_m: recorded \[1\.5716, 0\.0, 0\.0\], now \[1\.6, 0\.0, 0\.0\]"):
        run_sweep(moved, path, SweepOptions(resume=True, emulate=True, time_scale=FAST), handle_signals=False)
    with pytest.raises(VisnavError) as step:
        run_sweep(r, path, SweepOptions(resume=True, emulate=True, time_scale=FAST, step_deg=5.0),
                  handle_signals=False)
    said = str(step.value)  # what differs, with both values (as the rig-key lines)
    assert "the plan differs from the one recorded: roll axis: recorded [-20, 20] step 10 (5 values), " \
           "now [-20, 20] step 5 (9 values)" in said, said
    assert "pitch axis: recorded" in said and "points: recorded" in said and said.endswith("refusing to resume")
    assert "\n" not in said and "digest" not in said
    with pytest.raises(VisnavError, match="exists; resume it with --resume"):
        run_sweep(r, path, SweepOptions(emulate=True, time_scale=FAST), handle_signals=False)
    with pytest.raises(VisnavError, match="nothing to resume"):
        run_sweep(r, tmp_path / "none.h5", SweepOptions(resume=True, emulate=True), handle_signals=False)


PA = re.compile(rb"(\d)\s*PA\s*(-?[0-9.]+)")


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    lo=st.floats(-40, 0), span=st.floats(2, 40), step=st.sampled_from([2.0, 5.0, 7.5]),
    lim_lo=st.floats(-45, 5), lim_hi=st.floats(-5, 45), order=st.sampled_from(["serpentine", "raster", "random"]),
)
def test_no_command_outside_the_limits_reaches_the_gimbal(tmp_path_factory, lo, span, step, lim_lo, lim_hi, order):
    if lim_hi <= lim_lo:
        lim_hi = lim_lo + 1.0
    text = f"""
[geometry]
focal_length_m = 0.01
beacon_m = [1.5716, 0, 0]

[sweep]
roll_deg = [{lo}, {min(lo + span, 40.0)}, {step}]
pitch_deg = [{-span / 2}, {span / 2}, {step}]
samples_per_point = 1
settle_s = 0.0
order = "{order}"
roll_limits_deg = [{lim_lo}, {lim_hi}]
pitch_limits_deg = [{lim_lo}, {lim_hi}]
"""
    r = parse_rig(text, "random.toml")
    plan = build_plan(r)
    if len(plan) > 40:
        return
    with VirtualLab(r, time_scale=1e4) as lab:
        sent = bytearray()
        receive = lab.gimbal.receive

        def recording(data, now):
            sent.extend(data)
            return receive(data, now)

        lab.gimbal.receive = recording
        path = tmp_path_factory.mktemp("p") / "s.h5"
        if plan.violations():
            with pytest.raises(VisnavError, match="leaves the rig's limits"):
                run_sweep(r, path, lab=lab, handle_signals=False)
        else:
            assert run_sweep(r, path, lab=lab, handle_signals=False).status == "complete"
    targets = [(int(a), float(v)) for a, v in PA.findall(bytes(sent))]
    assert bool(targets) == (not plan.violations())
    for axis, value in targets:
        assert lim_lo - 1e-6 <= value <= lim_hi + 1e-6, (axis, value)


def test_a_reset_controller_is_not_homed_outside_the_limits(tmp_path):
    text = RIG.replace("roll_limits_deg = [-30.0, 30.0]", "roll_limits_deg = [5.0, 30.0]").replace(
        "roll_deg = [-20.0, 20.0, 10.0]", "roll_deg = [10.0, 20.0, 10.0]").replace("reference_every = 10\n", "")
    r = rig(text)
    with VirtualLab(r, time_scale=FAST, faults="gimbal:reset@400/in", seed=2) as lab:
        sent = bytearray()
        receive = lab.gimbal.receive
        lab.gimbal.receive = lambda data, now: (sent.extend(data), receive(data, now))[1]
        out = run_sweep(r, tmp_path / "s.h5", lab=lab, handle_signals=False)
    assert out.status == "aborted" and "home (0, 0) deg is outside the rig's limits" in out.reason
    assert b"OR" not in bytes(sent)  # no home search was ever sent
    assert read_session(tmp_path / "s.h5").attrs["status"] == "aborted"


def test_abort_then_pause_does_not_hang(tmp_path):
    r = rig()
    engine = []

    def press_both(p):
        if p.done == 3:
            engine[0].abort("abort pressed")
            engine[0].pause()  # a late Pause click must not hold an aborting sweep

    t0 = time.monotonic()
    out = run_sweep(r, tmp_path / "s.h5", SweepOptions(emulate=True, time_scale=FAST), on_sequencer=engine.append,
                    on_progress=press_both, handle_signals=False)
    assert out.status == "aborted" and time.monotonic() - t0 < 30


def test_a_session_being_written_cannot_be_resumed_by_another_sweep(tmp_path):
    from visnav_lab.session.sweep_file import SweepFile, writer_alive

    r = rig()
    plan = build_plan(r)
    path = tmp_path / "s.h5"
    writer = SweepFile.create(path, r, plan, {})
    try:
        assert writer_alive(path)
        with pytest.raises(VisnavError, match="another sweep is writing this session now"):
            SweepFile.resume(path, r, plan, {})
    finally:
        writer.close()
    assert not writer_alive(path)
    SweepFile.resume(path, r, plan, {}).close()


def test_resume_refuses_other_instruments(tmp_path):
    r = rig()
    path = tmp_path / "s.h5"
    engine = []
    out = run_sweep(r, path, SweepOptions(emulate=True, time_scale=FAST), on_sequencer=engine.append,
                    on_progress=lambda p: p.done >= 2 and engine[0].abort("test"), handle_signals=False)
    assert out.status == "aborted"
    with pytest.raises(VisnavError, match="recorded with psd KPA101 .* now connected to VBE-8"):
        run_sweep(r, path, SweepOptions(resume=True, emulate=True, psd="visnav", time_scale=FAST),
                  handle_signals=False)


def test_unwritable_output_is_refused_before_any_device_is_opened(tmp_path, capsys):
    from visnav_lab.cli import main

    p = tmp_path / "rig.toml"
    p.write_text(RIG)
    assert main(["sweep", str(p), "--out", "/proc/no/such/s.h5", "--emulate"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "/proc/no/such/s.h5: cannot create its folder" in err


def test_the_resume_command_reproduces_the_emulated_lab(tmp_path, monkeypatch):
    """Stored with absolute paths: the command works from any directory."""
    from pathlib import Path

    from visnav_lab.tasks.sweep import resume_command

    monkeypatch.chdir(tmp_path)
    cmd = resume_command("r.toml", Path("s.h5"), SweepOptions(emulate=True, time_scale=50, seed=7, faults="drop=0.01"))
    assert cmd == (f"visnav-lab sweep {tmp_path / 'r.toml'} --out {tmp_path / 's.h5'} --resume --emulate "
                   "--time-scale 50 --seed 7 --faults drop=0.01")


def test_raw_samples_are_kept_on_request_and_survive_resume_and_replay(tmp_path):
    from visnav_lab.replay.task import replay_session

    r = rig(RIG.replace("samples_per_point = 4", "samples_per_point = 5\nkeep_samples = true"))
    path = tmp_path / "s.h5"
    engine = []
    out = run_sweep(r, path, SweepOptions(emulate=True, time_scale=FAST), on_sequencer=engine.append,
                    on_progress=lambda p: p.done >= 4 and engine[0].abort("test"), handle_signals=False)
    assert out.status == "aborted"
    assert run_sweep(r, path, SweepOptions(resume=True, emulate=True, time_scale=FAST), handle_signals=False).status == "complete"
    s = read_session(path)
    raw = s.extras["samples"]
    assert raw["vx"].shape == (s.n_points, 5)
    lit = s.points["sum"] > 0.05
    assert np.allclose(raw["vx"].mean(axis=1), s.points["vx"])
    assert np.allclose(raw["vy"].std(axis=1, ddof=1), s.points["vy_std"])
    assert np.allclose(raw["sum"].std(axis=1, ddof=1)[lit], s.points["sum_std"][lit])
    replayed = replay_session(path, tmp_path / "r.h5")
    assert replayed.outcome.status == "complete"
    assert np.array_equal(read_session(tmp_path / "r.h5").extras["samples"]["vx"], raw["vx"])


def test_resume_accepts_comments_and_device_urls_and_logs_them(tmp_path):
    """What does not determine the data may change between a sweep and its resume: comments,
    formatting and where the instruments are plugged in; each accepted change is in the event log."""
    from visnav_lab.session.sweep_file import rig_changes

    devices = '\n[devices.gimbal]\ndriver = "esp301"\nurl = "/dev/ttyUSB0"\n'
    r = rig(RIG + devices)
    path = tmp_path / "s.h5"
    out = run_sweep(r, path, SweepOptions(emulate=True, time_scale=FAST), handle_signals=False,
                    on_progress=lambda p: p.done >= 3 and engine[0].abort("test"), on_sequencer=(engine := []).append)
    assert out.status == "aborted"
    edited = rig("# re-plugged after lunch\n" + RIG + devices.replace("ttyUSB0", "ttyUSB1"))
    accepted, refused = rig_changes(r, edited)
    assert refused == [] and accepted == ["[devices.gimbal] url: recorded '/dev/ttyUSB0', now '/dev/ttyUSB1'"]
    assert rig_changes(r, rig("# a comment\n" + RIG + devices))[0] == ["rig text differs in comments or formatting only"]
    done = run_sweep(edited, path, SweepOptions(resume=True, emulate=True, time_scale=FAST), handle_signals=False)
    assert done.status == "complete"
    s = check_complete(path, build_plan(edited))
    assert "accepted on resume: [devices.gimbal] url: recorded '/dev/ttyUSB0', now '/dev/ttyUSB1'" in messages(s)
    assert s.rig.text == edited.text and s.rig.devices["gimbal"].url == "/dev/ttyUSB1"
    assert not (tmp_path / ".s.h5.lock").exists()  # a finished session leaves no lock file beside it
    import json

    from visnav_lab.files import sha256_text

    history = json.loads(s.attrs["rig_history"])  # the rig text it was recorded with is not lost
    assert [h["rig_toml"] for h in history] == [r.text] and history[0]["rig_sha256"] == sha256_text(r.text)
    assert any("kept in the root attribute rig_history" in m for m in messages(s))
    from visnav_lab.session.integrity import check_session

    report = check_session(path)
    assert report.ok and "intact: rig history: 1 earlier rig text(s) (SHA-256 verified)" in report.lines
    import h5py

    with h5py.File(path, "a") as f:  # the kept text edited: refused, naming the attribute
        f.attrs["rig_history"] = json.dumps([{**history[0], "rig_toml": r.text.replace("1.5716", "1.6")}])
    with pytest.raises(VisnavError, match=r"attribute 'rig_history': entry 0: the rig text fails its SHA-256"):
        read_session(path)


def test_info_says_paused_while_paused_and_resumable_with_the_command(tmp_path):
    """The file's status follows the sweep (paused while paused); info says whether and how to resume."""
    from visnav_lab.session.summary import describe_session

    path = tmp_path / "s.h5"
    engine = []
    seen = {}

    def progress(p):
        if p.done == 3:
            engine[0].pause()

            def look():
                time.sleep(0.5)
                seen["status"] = read_session(path).attrs["status"]
                seen["info"] = describe_session(read_session(path))
                engine[0].abort("test")

            threading.Thread(target=look).start()

    out = run_sweep(rig(), path, SweepOptions(emulate=True, time_scale=FAST), handle_signals=False,
                    on_progress=progress, on_sequencer=engine.append)
    assert out.status == "aborted"
    assert seen["status"] == "paused"
    assert any(line.startswith("status: paused,") for line in seen["info"])
    assert "resumable: not now (a sweep is writing it)" in seen["info"]
    lines = describe_session(read_session(path))
    rig_abs = os.path.abspath("sweep-test.toml")  # stored resume commands use absolute paths
    assert f"resumable: yes; resume with: visnav-lab sweep {rig_abs} --out {path}" in "\n".join(lines)
    assert any(line.startswith("integrity: verified") for line in lines)


def test_a_soft_limit_that_does_not_read_back_aborts_before_anything_moves(tmp_path):
    r = rig()
    with VirtualLab(r, time_scale=FAST, seed=2) as lab:
        emu = lab.gimbal
        honest = emu._cmd_sl

        def lossy(ax, query, value, t):  # "1SL-30" arrives as "1SL-3": a valid, wrong limit, no error
            return honest(ax, query, None if value is None else (value / 10 if not query else value), t)

        emu._cmd_sl = lossy
        out = run_sweep(r, tmp_path / "s.h5", lab=lab, handle_signals=False)
        moved = [ax.target for ax in emu.axes]
    assert out.status == "aborted" and out.recorded == 0
    assert out.reason.startswith("SettingMismatch: gimbal at ")
    assert "roll (axis 1) negative software travel limit (SL) reads -3 after setting -30: refusing to move" in out.reason
    assert moved == [0.0, 0.0]  # no move was ever commanded
    s = read_session(tmp_path / "s.h5")
    assert kinds(s).count("retry") == 4 and s.n_points == 0  # set-up tried 5 times, each refused


def test_stop_signals_calls_the_handler_and_gives_the_previous_one_back():
    import signal

    from visnav_lab.signals import stop_signals

    got = []
    before = signal.getsignal(signal.SIGTERM)
    before_int = signal.getsignal(signal.SIGINT)  # default_int_handler, or SIG_IGN in a background job
    with stop_signals(got.append):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)
        assert signal.getsignal(signal.SIGTERM) is not before
    assert got == [signal.SIGTERM] and signal.getsignal(signal.SIGTERM) is before
    with pytest.raises(ZeroDivisionError), stop_signals(got.append):
        1 / 0
    assert signal.getsignal(signal.SIGINT) is before_int


def test_point_rows_are_typed_and_cover_every_session_column():
    import dataclasses

    from visnav_lab.session.store import ALL_COLUMNS
    from visnav_lab.session.sweep_file import PointRow

    names = [f.name for f in dataclasses.fields(PointRow)]
    assert set(names) - {"samples"} == set(ALL_COLUMNS)
    row = PointRow(**{n: 1 for n in names if n != "samples"})
    assert all(isinstance(row.as_dict()[n], float) for n in ALL_COLUMNS)
    with pytest.raises(dataclasses.FrozenInstanceError):
        row.vx = 2.0  # type: ignore[misc]


SMALL = RIG.replace("[-20.0, 20.0, 10.0]", "[0.0, 2.0, 2.0]").replace("settle_s = 0.05", "settle_s = 0.01")


def test_resume_with_other_serials_is_refused_unless_accepted_and_info_lists_every_instrument(tmp_path, capsys):
    """Resumed on another lab (other stage serials): refused naming the role and both serials; with
    --accept-new-devices it goes on, logs the change, and info lists both starts' instruments."""
    import json

    from visnav_lab.cli import main

    path = tmp_path / "q.h5"
    engine = []
    out = run_sweep(rig(SMALL), path, SweepOptions(emulate=True, time_scale=FAST), on_sequencer=engine.append,
                    on_progress=lambda p: p.done >= 2 and engine[0].abort("test"), handle_signals=False)
    assert out.status == "aborted"
    done = len(set(read_session(path).points["plan_index"].tolist()))
    assert done >= 2
    with VirtualLab(rig(SMALL), tcp=True, time_scale=FAST, seed=1) as lab:
        rig_b = tmp_path / "q.toml"
        rig_b.write_text(SMALL + f'\n[devices.gimbal]\ndriver = "esp301"\nurl = "{lab.gimbal_url}"\n'
                         f'\n[devices.psd]\ndriver = "kpa101"\nurl = "{lab.psd_url}"\n')
        capsys.readouterr()
        assert main(["sweep", str(rig_b), "--out", str(path), "--resume"]) == 2
        err = capsys.readouterr().err
        assert ("recorded with gimbal ESP301 serial B000001, B000002, now connected to ESP301 serial "
                "B001001, B001002; refusing to resume (pass --accept-new-devices") in err
        assert len(set(read_session(path).points["plan_index"].tolist())) == done  # nothing appended
        assert main(["sweep", str(rig_b), "--out", str(path), "--resume", "--accept-new-devices"]) == 0
    s = read_session(path)
    assert s.attrs["status"] == "complete"
    hist = json.loads(s.attrs["device_history"])
    assert [(h["at"], h["emulated"], h["devices"]["gimbal"]["serial"]) for h in hist] == [
        ("start", True, "B000001, B000002"), ("resume", False, "B001001, B001002")]
    assert hist[1]["points_before"] == done and hist[1]["devices"]["psd"]["driver"] == "kpa101"
    assert any(m.startswith(f"accepted on resume (--accept-new-devices) after {done} points: recorded with "
                            "gimbal ESP301 serial B000001, B000002, now connected to ESP301 serial B001001")
               for m in messages(s))
    capsys.readouterr()
    assert main(["info", str(path)]) == 0
    info = capsys.readouterr().out
    assert "instruments at the start after 0 points (--emulate): gimbal esp301 ESP301 serial B000001, B000002" in info
    assert (f"instruments at the resume after {done} points (the rig's [devices]): gimbal esp301 ESP301 serial B001001, "
            "B001002; psd kpa101 KPA101 serial") in info


MULTI = RIG.replace("beacon_m = [1.5716, 0, 0]", "beacon_m = [1.5716, 0, 0]\n"
                    "extra_beacons_m = [[1.5716, 0.25, 0.0], [1.5716, 0.0, 0.25]]").replace(
    "samples_per_point = 4", "samples_per_point = 4\nbeacons = [0, 1, 2]")


def test_a_three_beacon_visnav_sweep_survives_garbled_lines_lost_bytes_and_a_reset(tmp_path):
    """One stream per point (pipelined start) under the VISNAV link's faults: every point has a row per
    beacon, each beacon's own spot, and the driver's recoveries are logged."""
    r = rig(MULTI)
    spec = "psd:drop=0.03,garbage=0.03,reset@40000/out"
    with VirtualLab(r, psd="visnav", time_scale=FAST, faults=spec, seed=5) as lab:
        out = run_sweep(r, tmp_path / "s.h5", lab=lab, handle_signals=False)
        counts = lab.plans["psd"].counts
    assert out.status == "complete", out.reason
    assert counts["drop"] >= 1 and counts["garbage"] >= 1 and counts["reset"] == 1
    plan = build_plan(r)
    s = read_session(tmp_path / "s.h5")
    p = s.points
    assert s.attrs["status"] == "complete" and s.n_points == 3 * len(plan)
    assert sorted(p["plan_index"].astype(int)) == sorted(list(range(len(plan))) * 3)
    centre = (p["roll_deg"] == 0) & (p["pitch_deg"] == 0)
    vx = {int(b): v for b, v in zip(p["beacon"][centre], p["vx"][centre])}
    assert sorted(vx) == [0, 1, 2] and abs(vx[0] - vx[1]) > 0.05  # each beacon its own spot
    assert np.all(p["n_samples"] == 4)
    link = " ".join(m for k, m in zip(kinds(s), messages(s)) if k == "link")
    assert "psd driver recovered on its own" in link and "settings re-applied after a reset" in link


def test_the_drivers_debug_log_shows_every_frames_bytes_and_costs_nothing_when_off(caplog, monkeypatch):
    """drivers.transport formats bytes (``show``, a per-byte loop) only when its debug log is on:
    on, every write and each read path (exact, until, available) is a line with the bytes; off,
    ``show`` is never called."""
    import logging

    import drivers.transport as transport

    calls = []
    real_show = transport.show
    monkeypatch.setattr(transport, "show", lambda data: calls.append(data) or real_show(data))

    def dialogue() -> None:
        with transport.Transport("loop://", transport.LineSettings(timeout_s=0.3), name="psd") as t:
            t.write(b"\x02\x00\xff" + b"1TP?\r\n" + b"xyz")
            assert t.read_exact(3) == b"\x02\x00\xff"
            assert t.read_until(b"\r\n") == b"1TP?\r\n"
            deadline = time.monotonic() + 2
            got = b""
            while got != b"xyz" and time.monotonic() < deadline:
                got += t.read_available()
            assert got == b"xyz"

    caplog.set_level(logging.INFO, logger="drivers.transport")
    dialogue()
    assert calls == [] and not any(" > " in r.getMessage() or " < " in r.getMessage() for r in caplog.records)

    caplog.clear()
    caplog.set_level(logging.DEBUG, logger="drivers.transport")
    dialogue()
    lines = [r.getMessage() for r in caplog.records]
    assert "psd at loop:// > hex 02 00 ff 31 54 50 3f 0d 0a 78 79 7a" in lines
    assert "psd at loop:// < hex 02 00 ff" in lines
    assert "psd at loop:// < 1TP?\\r\\n" in lines
    assert sum(line.startswith("psd at loop:// < ") for line in lines) >= 3 and "xyz" in "".join(lines)
    assert len(calls) >= 4
