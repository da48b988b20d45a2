"""A real sweep process killed with SIGKILL at chosen moments, resumed each time.

Every kill moment is set by what the sweep has done, not by a wall-clock guess, so the test proves
the same at any load: a mid-sweep kill waits for the run's first point to be reported on stderr,
then for a seeded random number of further points to appear in the file (read by this process
while the sweep writes it), then a seeded random fraction of a point's time, and kills; so each
one lands mid-sweep and must have made progress.  A third of the kills land at a random moment of
start-up (a seeded fraction of the previous run's time to its first point: imports, the resume's
copy of the file, the open), before the run's first point; one that the load let reach a point is
repeated with half the delay.  A run that aborts on its own because a loaded machine made the
virtual lab miss its 0.1 s reply timeout (``DeviceTimeout``, exit 3) is checked like a kill and
the kill is made again (at most MAX_ABORTS, 1, such runs in a test).  VISNAV_KILL_STRESS=N runs N kills instead of
6 (N > 10 on a finer grid, so the sweep outlasts the kills; e.g. VISNAV_KILL_STRESS=30).
"""

import os
import random
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from visnav_lab.rig import parse_rig
from visnav_lab.session import read_session
from visnav_lab.sweep.plan import build_plan

KILLS = int(os.environ.get("VISNAV_KILL_STRESS", "6"))
STARTUP_KILLS = KILLS // 3  # kills before the run's first point; the others land mid-sweep
STEP = 4.0 if KILLS <= 10 else 2.0  # stress mode: a longer sweep, so it outlasts the kills
MAX_FURTHER = 12  # a mid-sweep kill waits for 0..MAX_FURTHER points after the run's first
TIMEOUT_S = 90.0  # for a run's first point, or the next points: seconds at worst on a loaded machine
POLL_S = 0.05  # between this process's reads of the file being written (each takes ~30 ms of a core)
MAX_ABORTS = 1  # runs a loaded machine may abort in one test (DeviceTimeout: the virtual lab's reply came
# late; 0 of 30 runs at load 10 since the emulator's 10 ms poll): more would let a sweep that aborts now and
# then pass (a reviewer's 1 % injected DeviceTimeout per point aborted 3 runs and passed with 5 allowed)
LOAD_ABORT = re.compile(r"sweep aborted \(DeviceTimeout: ")
RIG = f"""
[geometry]
focal_length_m = 0.01
beacon_m = [1.5716, 0, 0]

[sweep]
roll_deg = [-42.0, 42.0, {STEP}]
pitch_deg = [-42.0, 42.0, {STEP}]
samples_per_point = 3
settle_s = 0.05
reference_every = 25
"""
SIGINT_RIG = RIG.replace(f"[-42.0, 42.0, {STEP}]", "[-40.0, 40.0, 8.0]")
"""The SIGINT test's sweep: 126 points (11 x 11 and references), enough to be interrupted after 5
and resumed; the kill test needs the long one."""
PROGRESS = re.compile(r"sweep: (\d+)/(\d+)")


def sweep_cmd(rig_path, out, resume, time_scale=40):
    cmd = [sys.executable, "-m", "visnav_lab", "sweep", str(rig_path), "--out", str(out), "--emulate",
           "--time-scale", str(time_scale)]
    return cmd + (["--resume"] if resume else [])


def reported_done(stderr: str) -> int:
    counts = [int(m.group(1)) for m in PROGRESS.finditer(stderr)]
    return max(counts, default=0)


class LoadAbort(Exception):
    """The sweep aborted on its own, resumably: a reply of the virtual lab came after the 0.1 s
    timeout (drivers/emulators/faults.py MIN_TIMEOUT_S) on a loaded machine."""


def load_abort(rc: int | None, err: str) -> bool:
    return rc == 3 and LOAD_ABORT.search(err) is not None and "resume with: " in err


class Sweep:
    """A sweep process whose stderr a thread reads as it comes: its progress reports (the first at
    the run's first point, then every 5 %; a point is flushed to the file before it is reported)."""

    def __init__(self, cmd: list[str]):
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self._lines: list[str] = []
        self._eof = False
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            with self._cond:
                self._lines.append(line)
                self._cond.notify_all()
        with self._cond:
            self._eof = True
            self._cond.notify_all()

    def stderr(self) -> str:
        with self._cond:
            return "".join(self._lines)

    def reported(self) -> int:
        return reported_done(self.stderr())

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def alive(self, what: str) -> None:
        """Fail (with its stderr) if the sweep has ended on its own; LoadAbort if a loaded machine
        made it abort."""
        if self.proc.poll() is not None:
            self._reader.join(timeout=10)
            if load_abort(self.proc.returncode, self.stderr()):
                raise LoadAbort(self.stderr())
            pytest.fail(f"the sweep ended before {what}: rc {self.proc.returncode}, stderr: {self.stderr()[-800:]}")

    def wait_reported(self, n: int, what: str) -> float:
        """Wait until the sweep has reported point ``n`` done; the seconds since it started.  Fails
        with its stderr if it ends first or takes over TIMEOUT_S."""
        deadline = time.monotonic() + TIMEOUT_S
        with self._cond:
            while reported_done("".join(self._lines)) < n:
                if self._eof:
                    break
                if time.monotonic() >= deadline:
                    break
                self._cond.wait(min(1.0, max(deadline - time.monotonic(), 0.01)))
        if self.reported() < n:
            if self._eof:  # its stderr closed: it is ending
                self.proc.wait(timeout=30)
            self.alive(what)
            self.kill()
            pytest.fail(f"no report of point {n} within {TIMEOUT_S:.0f} s ({what}); stderr: {self.stderr()[-800:]}")
        return self.elapsed()

    def wait(self) -> str:
        """Wait for the end; everything it wrote to stderr."""
        self.proc.wait(timeout=30)
        self._reader.join(timeout=30)
        return self.stderr()

    def kill(self) -> str:
        """SIGKILL; everything it wrote to stderr."""
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
        return self.wait()


def wait_points(sweep: Sweep, out, n: int, at_least: int, what: str) -> int:
    """Read the session (this process, while the sweep writes it) until it holds ``n`` points; every
    read holds ``at_least`` (nothing recorded goes missing) and never fewer than the read before."""
    deadline = time.monotonic() + TIMEOUT_S
    seen = read_session(out).n_points
    while seen < n:
        sweep.alive(what)
        if time.monotonic() >= deadline:
            sweep.kill()
            pytest.fail(f"the file held {seen} of {n} points after {TIMEOUT_S:.0f} s ({what})")
        time.sleep(POLL_S)
        now = read_session(out).n_points
        assert now >= seen >= at_least, f"a reader saw the points go from {seen} to {now} ({what})"
        seen = now
    return seen


def check_after_kill(out, err: str, at_least: int):
    """The session after a kill: it opens, holds every point reported or seen, each once."""
    s = read_session(out)  # opens after every kill
    assert s.n_points >= max(reported_done(err), at_least), "a point reported complete (or read) is missing"
    idx = s.points["plan_index"].astype(int)
    assert len(idx) == len(set(idx)), "a point was recorded twice"
    return s


def complete(cmd: list[str], out, allowed: int = MAX_ABORTS) -> subprocess.CompletedProcess:
    """Run ``cmd`` (a resume) to the end, again after a run a loaded machine aborted (``allowed`` such
    runs); each abort keeps every point (it lets nothing be recorded twice)."""
    for _ in range(allowed + 1):
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if not load_abort(done.returncode, done.stderr):
            return done
        check_after_kill(out, done.stderr, 0)
    pytest.fail(f"{allowed + 1} runs aborted with DeviceTimeout: {done.stderr[-800:]}")


def test_sigkill_at_random_moments_loses_nothing_reported(tmp_path):
    rig_path = tmp_path / "rig.toml"
    rig_path.write_text(RIG)
    plan = build_plan(parse_rig(RIG, str(rig_path)))
    out = tmp_path / "s.h5"
    rng = random.Random(20261214)
    # the first kill is mid-sweep (it measures the start-up the start-up kills take a fraction of)
    kinds = ["mid"] + rng.sample(["startup"] * STARTUP_KILLS + ["mid"] * (KILLS - 1 - STARTUP_KILLS), KILLS - 1)
    kills = seen_growth = mid_kills = startup_landed = 0
    last = 0
    startup_s = point_s = None
    pending = list(kinds)
    retries = aborts = 0
    while pending:
        kind = pending.pop(0)
        what = f"kill {kills} ({kind}, {last} points before)"
        sweep = Sweep(sweep_cmd(rig_path, out, out.exists()))
        try:
            if kind == "mid":
                startup_s = sweep.wait_reported(last + 1, what + ": the run's first point")
                t_first = time.monotonic()
                reported = sweep.reported()
                first = read_session(out).n_points  # another process reads it while the sweep writes it
                assert first >= reported > last, f"{what}: a point reported complete is not in the file"
                seen = wait_points(sweep, out, first + rng.randint(0, MAX_FURTHER), last, what)
                if seen > first:
                    point_s = (time.monotonic() - t_first) / (seen - first)
                time.sleep(rng.uniform(0.0, min(point_s or 0.05, 1.0)))  # at a random moment of a point
                sweep.alive(what)
                err = sweep.kill()
                s = check_after_kill(out, err, seen)
                mid_kills += 1
                assert s.n_points > last, f"{what}: the resumed run made no progress"
                seen_growth += 1
            else:
                frac = rng.uniform(0.05, 0.8) / 2 ** retries
                time.sleep(max(frac * startup_s - sweep.elapsed(), 0.0))
                sweep.alive(what)
                assert read_session(out).n_points >= last  # another process reads it while the sweep starts
                err = sweep.kill()
                s = check_after_kill(out, err, last)
                if s.n_points == last and reported_done(err) == 0:
                    startup_landed += 1
                    retries = 0
                else:  # the load changed and the run reached a point first: again, with half the delay
                    seen_growth += s.n_points > last
                    assert retries < 4, f"{what}: no start-up kill landed before the first point"
                    retries += 1
                    pending.insert(0, "startup")
        except LoadAbort as exc:  # a loaded machine made the run abort: check it, then this kill again
            aborts += 1
            assert aborts <= MAX_ABORTS, f"{what}: {aborts} runs aborted with DeviceTimeout: {exc}"
            if out.exists():  # (an abort before the file was created leaves none)
                s = check_after_kill(out, str(exc), last)
                assert s.attrs["status"] == "aborted"
                last = s.n_points
            pending.insert(0, kind)
            continue
        kills += 1
        last = s.n_points
        assert last < len(plan), f"the sweep completed after {kills} kills (the kills must land before its end)"
    assert mid_kills == KILLS - STARTUP_KILLS and startup_landed == STARTUP_KILLS
    assert seen_growth >= min(3, mid_kills)  # every mid-sweep kill landed mid-sweep, and resuming made progress
    # the rest at 400x: only the kills need a pace at which they land mid-sweep
    done = complete(sweep_cmd(rig_path, out, True, 400), out, MAX_ABORTS - aborts)
    assert done.returncode == 0, done.stderr[-800:]
    final = read_session(out)
    assert final.attrs["status"] == "complete"
    idx = final.points["plan_index"].astype(int)
    assert sorted(idx) == list(range(len(plan)))  # every planned point exactly once
    grid = final.points["grid_index"].astype(int)
    assert sorted(grid[grid >= 0]) == list(range(plan.grid_shape[0] * plan.grid_shape[1]))
    kinds = [k.decode() for k in final.extras["events"]["kind"]]
    assert kinds.count("resume") >= mid_kills  # each mid-sweep kill after the first was resumed, and the rest


def test_sigint_aborts_cleanly_and_prints_the_resume_command(tmp_path):
    rig_path = tmp_path / "rig.toml"
    rig_path.write_text(SIGINT_RIG)
    out = tmp_path / "s.h5"
    sweep = Sweep(sweep_cmd(rig_path, out, False))
    for _ in range(MAX_ABORTS + 1):
        try:
            sweep.wait_reported(5, "the SIGINT")  # at the report of point 5 or more (every 5 %): mid-sweep
            break
        except LoadAbort:  # a loaded machine made it abort: interrupt the resumed run instead
            sweep = Sweep(sweep_cmd(rig_path, out, out.exists()))
    else:
        pytest.fail(f"{MAX_ABORTS + 1} runs aborted with DeviceTimeout: {sweep.stderr()[-800:]}")
    assert read_session(out).n_points >= 5  # another process reads it while the sweep writes it
    sweep.proc.send_signal(signal.SIGINT)
    err = sweep.wait()
    assert sweep.proc.returncode == 3, err
    s = read_session(out)
    assert s.attrs["status"] == "aborted" and s.n_points >= 5
    assert "SIGINT received" in err
    resume = re.search(r"resume with: (.*)", err).group(1)
    assert resume.startswith("visnav-lab sweep ") and "--resume" in resume and str(out) in resume
    argv = resume.split()[1:]
    done = complete([sys.executable, "-m", "visnav_lab", *argv], out)
    assert done.returncode == 0, done.stderr[-500:]
    final = read_session(out)
    assert final.attrs["status"] == "complete"
    assert sorted(final.points["plan_index"].astype(int)) == list(range(len(build_plan(s.rig))))
    assert np.all(final.points["attempts"] >= 1)
