"""The live view on a real X server (Xvfb + matchbox-window-manager), as a lab user runs it.

Each test runs the live view in a child process on a fresh virtual desktop (``gui.desktop``):
this file doubles as the probe script (``python tests/test_gui_x11.py probe ...``) that opens the
window, lets the window manager place it, and prints what is on the screen as JSON.  Skipped,
with the reason, only where Xvfb, matchbox-window-manager or xdotool is not installed; with
``CI=true`` in the environment a missing tool fails the tests instead (``.ci/run`` installs them,
so CI never skips silently).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import pytest

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "fixtures" / "rigs" / "paper.toml"
STEP = "10"  # the paper rig at 10 deg: 11 x 11 = 121 points
TOTAL = 121


# -- the probe (runs in the child, on the virtual desktop) ---------------------------------------------
def probe(argv: list[str]) -> None:
    """Open a sweep's live view (``--resume OUT``: a half-done session), report buttons, map and text;
    ``--then-start``: press Start, wait for the end and report again."""
    import argparse

    from visnav_lab.gui.app import gui_resume_command, qt_app, sweep_window_parts
    from visnav_lab.gui.window import LiveWindow
    from visnav_lab.rig import load_rig
    from visnav_lab.tasks.sweep import SweepOptions, resume_command

    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--then-start", action="store_true")
    ap.add_argument("--then-abort", action="store_true", help="press Start, Abort after 3 points, report")
    ap.add_argument("--shot", default=None)
    a = ap.parse_args(argv)
    app = qt_app()
    from pyqtgraph.Qt import QtCore, QtWidgets

    opts = SweepOptions(resume=a.resume, emulate=True, time_scale=200.0, step_deg=float(STEP))
    hint = gui_resume_command(resume_command(str(RIG), Path(a.out), opts), str(RIG))  # as the CLI: long paths
    state, controller = sweep_window_parts(load_rig(str(RIG)), Path(a.out), opts, resume_hint=hint)
    window = LiveWindow(state, controller)
    window.show_fitted()

    def settle(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            app.processEvents()
            time.sleep(0.01)

    settle(1.0)  # mapped, reparented and resized by the window manager, drawn

    def report() -> dict:
        window.poll()
        app.processEvents()
        screen = window.screen().geometry()
        buttons = {}
        for b in window.findChildren(QtWidgets.QPushButton):
            top_left = b.mapToGlobal(QtCore.QPoint(0, 0))
            seen = b.visibleRegion().boundingRect()
            buttons[b.text()] = {"x": top_left.x(), "y": top_left.y(), "w": b.width(), "h": b.height(),
                                 "visible": b.isVisible(), "unclipped": seen == b.rect()}
        f = window.frameGeometry()
        g = window.geometry()
        img = window.image.image
        view = window.scroll.viewport()
        v0 = view.mapToGlobal(QtCore.QPoint(0, 0)).x()
        texts = [*window.scroll.widget().findChildren(QtWidgets.QLabel),
                 *window.scroll.widget().findChildren(QtWidgets.QTextEdit)]  # status and resume command
        labels = [(lab.mapToGlobal(QtCore.QPoint(0, 0)).x(), lab.width(), lab.text())
                  for lab in texts if lab.isVisible()]
        return {
            "screen": [screen.x(), screen.y(), screen.width(), screen.height()],
            "frame": [f.x(), f.y(), f.width(), f.height()],
            "inner": [g.x(), g.y(), g.width(), g.height()],
            "controls": {"viewport": [v0, view.width()], "needs": window.scroll.widget().minimumSizeHint().width(),
                         "hbar": window.scroll.horizontalScrollBar().isVisible(), "labels": labels},
            "minimum": [window.minimumSizeHint().width(), window.minimumSizeHint().height()],
            "buttons": buttons,
            "filled": state.filled,
            "map_cells": int((img == img).sum()),  # finite cells drawn in the heat map
            "progress": window.progress_label.text(),
            "status": window.status_label.text(),
            "start": window.start_button.text(),
            "hint": window.hint_label.text() if window.hint_label.isVisible() else "",
            "log": window.log.toPlainText(),
            "platform": app.platformName(),
        }

    out = {"before": report()}
    if a.shot:
        window.screen().grabWindow(0).save(a.shot)
    if a.then_start:
        done = []
        window.finished.connect(lambda: done.append(True))
        window.start_button.click()
        end = time.monotonic() + 60
        while not done and time.monotonic() < end:
            app.processEvents()
            time.sleep(0.01)
        out["after"] = report()
    if a.then_abort:
        window.start_button.click()
        held = state.done
        end = time.monotonic() + 60
        while state.done < held + 3 and time.monotonic() < end:
            app.processEvents()
            time.sleep(0.01)
        window.abort_button.click()
        while controller.running and time.monotonic() < end:
            app.processEvents()
            time.sleep(0.01)
        settle(0.3)
        out["aborted"] = report()
        if a.shot:
            window.screen().grabWindow(0).save(a.shot.replace(".png", "-aborted.png"))
    print(json.dumps(out))
    window.close()


def stuck() -> None:
    """The live view (``app.run_window``, as the CLI runs it) over a job that does not stop when aborted,
    as a sweep would behave with a device that no longer answers: prints "running" once it runs."""
    import threading

    from visnav_lab.gui.app import run_window
    from visnav_lab.gui.state import LiveState
    from visnav_lab.gui.worker import RunController
    from visnav_lab.rig import load_rig
    from visnav_lab.sweep.plan import build_plan

    rig = load_rig(str(RIG))
    never = threading.Event()

    def job(resume, cb):
        print("running", flush=True)
        never.wait(120)  # deaf to abort

    state = LiveState(build_plan(rig, step_deg=float(STEP)), rig.geometry, title="stuck job")
    state.resume_hint = "visnav-lab gui ... --resume"
    run_window(state, RunController(job))
    print("run_window returned", flush=True)


if __name__ == "__main__":
    if sys.argv[1:2] == ["probe"]:
        probe(sys.argv[2:])
        sys.exit(0)
    if sys.argv[1:2] == ["stuck"]:
        stuck()
        sys.exit(0)

# -- the tests ----------------------------------------------------------------------------------------------
pytest.importorskip("pyqtgraph")
from tests.test_replay import recorded  # noqa: E402,F401 (a session fixture: an emulated sweep, 87 points)
from visnav_lab.gui.desktop import VirtualDesktop, missing, missing_window_manager  # noqa: E402
from visnav_lab.session import read_session  # noqa: E402

TITLE = "visnav-lab live view"
QUESTIONS = "Abort the run|Cancel the fit"  # the titles of the live view's close questions (xdotool regex)
CI = os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def need(why: str) -> None:
    """Skip, saying why, when a tool is missing; under ``CI=true`` fail instead (CI never silently skips)."""
    if why:
        if CI:
            pytest.fail(f"{why} (CI=true: the X tests must run, not skip)", pytrace=False)
        pytest.skip(why)


def desktop(width: int, height: int) -> Iterator[VirtualDesktop]:
    """A virtual desktop with a window manager (the tests check the frame it draws)."""
    need(missing())
    need(missing_window_manager())
    with VirtualDesktop(width, height, window_manager=True) as desk:
        yield desk


@pytest.fixture
def xdotool() -> None:
    need("" if shutil.which("xdotool") else "xdotool is not installed (Debian package xdotool; .ci/run installs it)")


@pytest.fixture(scope="module")
def laptop():
    yield from desktop(1366, 768)


@pytest.fixture(scope="module")
def small():
    yield from desktop(1000, 700)


@pytest.fixture(scope="module")
def tiny():
    yield from desktop(800, 600)


def run_probe(desk: VirtualDesktop, *args: str) -> dict:
    done = subprocess.run([sys.executable, __file__, "probe", *args], env=desk.env, capture_output=True, text=True,
                          timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def assert_fits(shown: dict) -> None:
    sx, sy, sw, sh = shown["screen"]
    fx, fy, fw, fh = shown["frame"]
    assert shown["platform"] == "xcb"
    assert fh > shown["inner"][3], "no window-manager frame (title bar) around the window"
    assert shown["minimum"][0] <= sw and shown["minimum"][1] <= sh
    assert sx <= fx and sy <= fy and fx + fw <= sx + sw and fy + fh <= sy + sh, shown["frame"]
    assert len(shown["buttons"]) >= 4
    for text, b in shown["buttons"].items():
        assert b["visible"] and b["unclipped"], (text, b)
        assert sx <= b["x"] and b["x"] + b["w"] <= sx + sw and sy <= b["y"] and b["y"] + b["h"] <= sy + sh, (text, b)
    # the control column is as wide as it needs (no horizontal scrolling), every text wrapped inside it
    c = shown["controls"]
    v0, vw = c["viewport"]
    assert c["needs"] <= vw and not c["hbar"], c
    for x, w, text in c["labels"]:
        assert v0 <= x and x + w <= v0 + vw, (text, x, w, c["viewport"])


def run_probes(*runs: tuple[VirtualDesktop, tuple[str, ...]]) -> list[dict]:
    """Several probes side by side, each on its own desktop (``run_probe``'s result for each)."""
    procs = [subprocess.Popen([sys.executable, __file__, "probe", *args], env=desk.env, cwd=ROOT, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE) for desk, args in runs]
    shown = []
    for p in procs:
        try:
            out, err = p.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
            raise
        assert p.returncode == 0, err
        shown.append(json.loads(out.strip().splitlines()[-1]))
    return shown


def test_window_fits_a_laptop_screen_with_every_button_on_it(laptop, small, tmp_path):
    desks = (laptop, small)
    for desk, probed in zip(desks, run_probes(*[(d, ("--out", str(tmp_path / f"s{d.width}.h5"))) for d in desks])):
        shown = probed["before"]
        assert shown["screen"][2:] == [desk.width, desk.height]
        assert_fits(shown)
        assert {"Start", "Pause", "Resume", "Abort"} <= set(shown["buttons"])
        assert shown["filled"] == 0 and f"0 recorded, {TOTAL} to go" in shown["progress"]


@pytest.fixture(scope="module")
def half_done_source(tmp_path_factory) -> Path:
    """A real emulated sweep of the paper rig at 10 deg, aborted after 30 points (made once)."""
    from visnav_lab.gui.desktop import half_done_session

    return half_done_session(tmp_path_factory.mktemp("half") / "half.h5", RIG, float(STEP), 30)


@pytest.fixture
def half_done(half_done_source, tmp_path) -> Path:
    """This test's own copy of the half-done session (the test resumes it)."""
    out = tmp_path / "half.h5"
    shutil.copy(half_done_source, out)
    return out


def test_resume_fits_800x600_with_every_button_and_text_inside(tiny, half_done):
    """After an abort (or with --resume) Start reads "Resume session": the control column still holds
    all four buttons unclipped and wraps its texts inside it on an 800x600 screen."""
    out = half_done
    shown = run_probe(tiny, "--out", str(out), "--resume", "--then-abort")
    for when in ("before", "aborted"):
        seen = shown[when]
        assert seen["screen"][2:] == [800, 600] and seen["start"] == "Resume session", when
        assert_fits(seen)
        assert {"Resume session", "Pause", "Resume", "Abort"} <= set(seen["buttons"])
    assert "aborted" in shown["aborted"]["status"] and "--resume" in shown["aborted"]["hint"]


def test_resume_shows_the_recorded_points_before_start(laptop, half_done):
    out = half_done
    s = read_session(out)
    n = s.n_points
    cells = len(set(int(g) for g in s.points["grid_index"] if g >= 0))
    shown = run_probe(laptop, "--out", str(out), "--resume", "--then-start")
    before, after = shown["before"], shown["after"]
    assert_fits(before)
    assert before["filled"] == before["map_cells"] == cells > 0
    assert f"{n} recorded, {TOTAL - n} to go" in before["progress"]
    assert before["start"] == "Resume session" and "press Resume session" in before["status"]
    assert "aborted after the first part" in before["log"] and "start" in before["log"]  # the file's own event log
    assert after["filled"] == after["map_cells"] == TOTAL  # the whole map: the old points and the new
    assert f"{TOTAL} recorded, 0 to go" in after["progress"]
    assert read_session(out).attrs["status"] == "complete" and read_session(out).n_points == TOTAL


@contextlib.contextmanager
def gui(desk: VirtualDesktop, out: Path, *extra: str) -> Iterator[subprocess.Popen]:
    """``visnav-lab gui`` of the paper rig at 10 deg, emulated, on ``desk`` (killed if a test fails)."""
    proc = subprocess.Popen([sys.executable, "-m", "visnav_lab", "gui", str(RIG), "--emulate", "--step", STEP,
                             "--out", str(out), *extra], env=desk.env, cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def window_id(desk: VirtualDesktop, proc: subprocess.Popen, timeout: float = 60.0) -> str:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()
        found = subprocess.run(["xdotool", "search", "--name", TITLE], env=desk.env, capture_output=True, text=True)
        if found.stdout.strip():
            return found.stdout.split()[0]
        time.sleep(0.1)
    raise AssertionError("the live view window never appeared")


def wait_points(out: Path, n: int, proc: subprocess.Popen, timeout: float = 60.0) -> int:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()
        if out.exists():
            try:
                got = read_session(out).n_points
            except Exception:  # noqa: BLE001 (the file is being created)
                got = 0
            if got >= n:
                return got
        time.sleep(0.1)
    raise AssertionError(f"fewer than {n} points after {timeout} s")


@pytest.mark.parametrize("how", ["windowclose", "windowkill"])
def test_losing_the_window_mid_sweep_aborts_resumably_and_exits_3(laptop, xdotool, tmp_path, how):
    """windowclose destroys the X window behind Qt's back; windowkill cuts the X connection."""
    out = tmp_path / "s.h5"
    with gui(laptop, out, "--start", "--time-scale", "10") as proc:
        wid = window_id(laptop, proc)
        wait_points(out, 3, proc)
        subprocess.run(["xdotool", how, wid], env=laptop.env, check=True, timeout=10)
        _, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 3, stderr
    s = read_session(out)
    assert s.attrs["status"] == "aborted" and 3 <= s.n_points < TOTAL
    assert "resume with:" in stderr and "--resume" in stderr
    reason = "window was destroyed" if how == "windowclose" else "lost its display"
    assert reason in stderr
    if how == "windowclose":  # resumable: the plain sweep finishes it
        done = subprocess.run([sys.executable, "-m", "visnav_lab", "sweep", str(RIG), "--out", str(out), "--resume",
                               "--emulate", "--time-scale", "200", "--step", STEP], capture_output=True, text=True,
                              timeout=120, cwd=ROOT)
        assert done.returncode == 0, done.stderr
        assert read_session(out).n_points == TOTAL


def test_sigterm_ends_an_idle_window_and_sigint_a_running_sweep(laptop, xdotool, tmp_path):
    with gui(laptop, tmp_path / "idle.h5") as idle:
        window_id(laptop, idle)
        t0 = time.monotonic()
        idle.send_signal(signal.SIGTERM)
        stdout, _ = idle.communicate(timeout=15)
        assert time.monotonic() - t0 < 5
    assert idle.returncode == 0 and "no sweep was run" in stdout
    out = tmp_path / "run.h5"
    with gui(laptop, out, "--start", "--time-scale", "10") as running:
        window_id(laptop, running)
        wait_points(out, 2, running)
        running.send_signal(signal.SIGINT)
        _, stderr = running.communicate(timeout=30)
    assert running.returncode == 3 and "SIGINT received" in stderr
    assert read_session(out).attrs["status"] == "aborted"


def test_window_manager_close_mid_sweep_asks_first(laptop, xdotool, tmp_path):
    """The title bar's close button (matchbox draws it at the top right) asks; the sweep goes on
    meanwhile; 'Abort and close' (Alt+A) aborts it resumably and the program exits 3."""
    out = tmp_path / "s.h5"
    with gui(laptop, out, "--start", "--time-scale", "10") as proc:
        window_id(laptop, proc)
        n = wait_points(out, 3, proc)
        subprocess.run(["xdotool", "mousemove", str(laptop.width - 10), "9", "click", "1"], env=laptop.env,
                       check=True, timeout=10)
        found = subprocess.run(["xdotool", "search", "--sync", "--name", "Abort the run"], env=laptop.env,
                               capture_output=True, text=True, timeout=20)
        dialog = found.stdout.split()[0]
        wait_points(out, n + 3, proc)  # asked, not aborted: points keep coming
        subprocess.run(["xdotool", "windowfocus", "--sync", dialog, "key", "--window", dialog, "alt+a"],
                       env=laptop.env, check=True, timeout=10)
        _, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 3 and "sweep aborted (live view closed)" in stderr
    assert read_session(out).attrs["status"] == "aborted"


def questions(desk: VirtualDesktop) -> list[str]:
    """The live view's close questions on the screen (X window ids)."""
    found = subprocess.run(["xdotool", "search", "--onlyvisible", "--name", QUESTIONS], env=desk.env,
                           capture_output=True, text=True, timeout=10)
    return found.stdout.split()


def watch_exit(desk: VirtualDesktop, proc: subprocess.Popen, timeout: float) -> tuple[float, list[str]]:
    """Wait for ``proc`` to end, looking for a close question meanwhile: (seconds taken, questions seen)."""
    t0 = time.monotonic()
    seen: list[str] = []
    while proc.poll() is None and time.monotonic() - t0 < timeout:
        seen += questions(desk)
        time.sleep(0.05)
    return time.monotonic() - t0, seen


def test_two_signals_mid_sweep_end_it_at_once_without_asking(laptop, xdotool, tmp_path):
    """SIGINT then SIGTERM 0.2 s later: no "Abort the run?" question (Qt 6's quit asks every window to
    close, and the window asks while a run goes on), the program is gone within seconds, exit 3."""
    out = tmp_path / "s.h5"
    with gui(laptop, out, "--start", "--time-scale", "10") as proc:
        window_id(laptop, proc)
        wait_points(out, 3, proc)
        proc.send_signal(signal.SIGINT)
        time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        took, seen = watch_exit(laptop, proc, timeout=20)
        _, stderr = proc.communicate(timeout=10)
    assert not seen, "a signal opened the close question"
    assert took < 6.0 and proc.returncode == 3, (took, stderr)
    assert "SIGINT received" in stderr
    assert read_session(out).attrs["status"] in ("aborted", "running")  # aborted, or left as a killed sweep


def test_a_second_signal_ends_a_run_that_will_not_stop_without_asking(laptop, xdotool):
    """A run deaf to abort (a device that no longer answers): the first signal aborts it, the second,
    0.2 s later, ends the program after at most FORCED_WAIT_S, exit 3, without ever asking."""
    from visnav_lab.gui.lifecycle import FORCED_WAIT_S

    proc = subprocess.Popen([sys.executable, __file__, "stuck"], env=laptop.env, cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        window_id(laptop, proc)
        assert proc.stdout.readline().strip() == "running"
        proc.send_signal(signal.SIGINT)
        time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        took, seen = watch_exit(laptop, proc, timeout=30)
        stdout, stderr = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert not seen, "a signal opened the close question"
    assert proc.returncode == 3 and took < FORCED_WAIT_S + 2.0, (took, stderr)
    assert "did not stop in time after SIGINT received" in stderr and "--resume" in stderr
    assert "run_window returned" not in stdout


def test_sigterm_during_the_fit_of_a_replay_cancels_it(laptop, xdotool, recorded, tmp_path):
    """``replay --fit --gui``: SIGTERM while the fit runs ends the program within seconds (exit 3), the
    replayed session complete, nothing of the fit written (no result directory, no temp directory)."""
    out = tmp_path / "r.h5"
    proc = subprocess.Popen([sys.executable, "-m", "visnav_lab", "replay", str(recorded), "--out", str(out), "--speed",
                             "0", "--fit", "--orders", "1:5", "--gui"], env=laptop.env, cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        window_id(laptop, proc)
        fit = fit_child(proc, timeout=60)
        proc.send_signal(signal.SIGTERM)
        took, seen = watch_exit(laptop, proc, timeout=20)
        stdout, stderr = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert not seen and took < 5.0 and proc.returncode == 3, (took, stderr)
    assert not Path(f"/proc/{fit}").exists() or "zombie" in Path(f"/proc/{fit}/status").read_text().lower()
    assert "replay complete: 87 of 87" in stdout and "fit cancelled" in stderr and "visnav-lab fit" in stderr
    assert read_session(out).attrs["status"] == "complete"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.h5"]  # no r-fit/, no .r-fit.tmp-*


def fit_child(proc: subprocess.Popen, timeout: float) -> int:
    """The pid of the fit's child process of ``proc`` once it runs (Linux /proc)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()
        for task in Path(f"/proc/{proc.pid}/task").iterdir():
            for pid in (task / "children").read_text().split():
                with contextlib.suppress(OSError):
                    if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                        return int(pid)
        time.sleep(0.02)
    raise AssertionError("the fit never started")
