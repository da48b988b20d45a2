"""A real sweep process killed with SIGKILL at random moments, resumed each time.

VISNAV_KILL_STRESS=N runs N kills instead of the normal suite's 6 (N > 10: on a finer grid, so every
kill lands mid-sweep; e.g. VISNAV_KILL_STRESS=30 for a stress run).  Six: the seeded kill delays
include three >= 1.25 s, each past a loaded machine's start-up (~0.8 s), so at least three kills
land mid-sweep and make progress.
"""

import os
import random
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from visnav_lab.rig import parse_rig
from visnav_lab.session import read_session
from visnav_lab.sweep.plan import build_plan

KILLS = int(os.environ.get("VISNAV_KILL_STRESS", "6"))
STEP = 4.0 if KILLS <= 10 else 2.0  # stress mode: a longer sweep, so every kill lands mid-sweep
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


def test_sigkill_at_random_moments_loses_nothing_reported(tmp_path):
    rig_path = tmp_path / "rig.toml"
    rig_path.write_text(RIG)
    plan = build_plan(parse_rig(RIG, str(rig_path)))
    out = tmp_path / "s.h5"
    rng = random.Random(20261214)
    kills = 0
    seen_growth = 0
    last = 0
    while kills < KILLS:
        proc = subprocess.Popen(sweep_cmd(rig_path, out, out.exists()), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        time.sleep(rng.uniform(0.6, 1.6))  # start-up is ~0.5 s: some kills land before the first point
        if proc.poll() is not None:
            pytest.fail(f"sweep finished before kill {kills}: rc {proc.returncode}, {proc.stderr.read()[-500:]}")
        # another process reads the file while the sweep writes it
        if out.exists():
            assert read_session(out).n_points >= last
        os.kill(proc.pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=10)
        kills += 1
        if not out.exists():  # killed while starting up (a loaded machine): nothing was reported done
            assert reported_done(err) == 0
            continue
        s = read_session(out)  # opens after every kill
        assert s.n_points >= reported_done(err), "a point reported complete is missing"
        idx = s.points["plan_index"].astype(int)
        assert len(idx) == len(set(idx)), "a point was recorded twice"
        seen_growth += s.n_points > last
        last = s.n_points
        if last == len(plan):
            break
    assert kills >= min(KILLS, 10) or last == len(plan)
    assert seen_growth >= 3  # the kills did land mid-sweep, and resuming made progress
    # the rest at 400x: only the kills need a pace at which they land mid-sweep
    done = subprocess.run(sweep_cmd(rig_path, out, True, 400), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-800:]
    final = read_session(out)
    assert final.attrs["status"] == "complete"
    idx = final.points["plan_index"].astype(int)
    assert sorted(idx) == list(range(len(plan)))  # every planned point exactly once
    grid = final.points["grid_index"].astype(int)
    assert sorted(grid[grid >= 0]) == list(range(plan.grid_shape[0] * plan.grid_shape[1]))
    kinds = [k.decode() for k in final.extras["events"]["kind"]]
    assert kinds.count("resume") >= 3


def test_sigint_aborts_cleanly_and_prints_the_resume_command(tmp_path):
    rig_path = tmp_path / "rig.toml"
    rig_path.write_text(SIGINT_RIG)
    out = tmp_path / "s.h5"
    proc = subprocess.Popen(sweep_cmd(rig_path, out, False), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not (out.exists() and read_session(out).n_points >= 5):
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 3, err
    s = read_session(out)
    assert s.attrs["status"] == "aborted" and s.n_points >= 5
    assert "SIGINT received" in err
    resume = re.search(r"resume with: (.*)", err).group(1)
    assert resume.startswith("visnav-lab sweep ") and "--resume" in resume and str(out) in resume
    argv = resume.split()[1:]
    done = subprocess.run([sys.executable, "-m", "visnav_lab", *argv], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-500:]
    final = read_session(out)
    assert final.attrs["status"] == "complete"
    assert sorted(final.points["plan_index"].astype(int)) == list(range(len(build_plan(s.rig))))
    assert np.all(final.points["attempts"] >= 1)
