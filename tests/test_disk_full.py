"""A full disk: the sweep stops the axes, says "disk full at point N (PATH); free space and resume
with: ...", exits 3 with no traceback and no crash, and the file it leaves verifies and resumes.

The disk is a real 120 KiB tmpfs (``mount -t tmpfs``: needs root; skipped with the reason
otherwise).  Two paths are exercised: the writer's own check before each point (the usual case)
and HDF5 really failing with ENOSPC (``VISNAV_NO_SPACE_CHECK=1`` turns the check off, as when
another program fills the disk between the check and the write).
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import mounted_small_disk
from visnav_lab.errors import VisnavError
from visnav_lab.files import atomic_write, ensure_free_space
from visnav_lab.rig import parse_rig
from visnav_lab.session import read_session
from visnav_lab.session.integrity import check_session

ROOT = Path(__file__).resolve().parents[1]
RIG = """
[geometry]
focal_length_m = 0.01
beacon_m = [1.5716, 0, 0]

[sweep]
roll_deg = [-30.0, 30.0, 2.0]
pitch_deg = [-30.0, 30.0, 2.0]
samples_per_point = 2
settle_s = 0.0
roll_limits_deg = [-35.0, 35.0]
pitch_limits_deg = [-35.0, 35.0]
"""
TOTAL = 31 * 31
DISK_FULL = re.compile(r"^disk full at point (\d+) \((.+)\); free space and resume with: (visnav-lab .+)$", re.M)


def _cli(args: list[str], cwd: Path, env: dict | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "visnav_lab", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, **(env or {})})


def _sweep_into_full_disk(tmp_path: Path, disk: Path, env: dict | None = None) -> tuple[Path, int, str]:
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG)
    out = disk / "s.h5"
    r = _cli(["sweep", str(rig), "--out", str(out), "--emulate", "--time-scale", "1000", "--ignore-free-space"],
             tmp_path, env)
    assert r.returncode == 3, r.stderr[-3000:]
    assert "Traceback" not in r.stderr and "Segmentation" not in r.stderr, r.stderr[-3000:]
    assert "--ignore-free-space: going ahead" in r.stderr  # it was told it would not fit
    m = DISK_FULL.search(r.stderr)
    assert m, r.stderr[-3000:]
    assert "sweep: abort" not in r.stderr and len(DISK_FULL.findall(r.stderr)) == 1, r.stderr[-3000:]  # said once
    n, path, command = int(m.group(1)), m.group(2), m.group(3)
    assert path == str(out) and "--resume" in command
    return out, n, command


@pytest.fixture(scope="module")
def filled(tmp_path_factory) -> tuple[Path, int, str]:
    """One sweep that filled a small disk (the session copied off it, its point count and the
    printed resume command), for the tests that then repair or resume it: each copies it back
    onto a small disk of its own (``refill``) instead of sweeping again."""
    base = tmp_path_factory.mktemp("filled")
    with mounted_small_disk(base / "full") as disk:
        out, n, command = _sweep_into_full_disk(base, disk)
        kept = base / "s.h5"
        shutil.copy(out, kept)
    return kept, n, command


def refill(filled: tuple[Path, int, str], disk: Path) -> tuple[Path, int, str]:
    """The filled session onto ``disk`` (as full as the one it filled), its resume command pointing there."""
    kept, n, command = filled
    out = disk / "s.h5"
    shutil.copy(kept, out)
    words = shlex.split(command)
    old = words[words.index("--out") + 1]
    words[words.index("--out") + 1] = str(out)
    assert old.endswith("/s.h5") and sorted(p.name for p in disk.iterdir()) == ["s.h5"]
    return out, n, shlex.join(words)


def _resume_elsewhere(tmp_path: Path, out: Path, n: int, command: str) -> None:
    """Copied to a disk with room, the session resumes to every point exactly once."""
    roomy = tmp_path / "roomy.h5"
    shutil.copy(out, roomy)
    words = shlex.split(command)
    words[words.index("--out") + 1] = str(roomy)
    r = _cli(words[1:], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    s = read_session(roomy)
    assert s.attrs["status"] == "complete" and sorted(s.points["plan_index"].astype(int)) == list(range(TOTAL))


def test_a_sweep_that_fills_the_disk_stops_cleanly_and_resumes(tmp_path, small_disk):
    out, n, command = _sweep_into_full_disk(tmp_path, small_disk)
    assert 0 < n < TOTAL
    s = read_session(out)  # intact, verified, resumable
    assert s.attrs["status"] == "aborted" and s.n_points == n
    assert check_session(out).ok
    info = _cli(["info", str(out)], tmp_path)
    assert info.returncode == 0 and "resumable: yes; resume with: visnav-lab sweep" in info.stdout
    assert not (small_disk / ".s.h5.lock").exists() and not (small_disk / ".s.h5.reserve").exists()
    _resume_elsewhere(tmp_path, out, n, command)


def test_enospc_from_hdf5_itself_is_handled_without_a_crash(tmp_path, small_disk):
    """No check before the write: HDF5's flush fails with ENOSPC; the half-written point is undone,
    the file closed (no segmentation fault at exit) and still verified."""
    out, n, command = _sweep_into_full_disk(tmp_path, small_disk, env={"VISNAV_NO_SPACE_CHECK": "1"})
    assert n > 0
    s = read_session(out)
    assert s.attrs["status"] == "aborted" and s.n_points == n and check_session(out).ok
    assert command.startswith("visnav-lab sweep ") and "--resume" in command


def test_the_axes_are_stopped_when_the_disk_fills(tmp_path, small_disk):
    from visnav_lab.tasks.sweep import SweepOptions, run_sweep
    from visnav_lab.virtual_lab import VirtualLab

    rig = parse_rig(RIG, "rig.toml")
    stops = []
    with VirtualLab(rig, time_scale=1000.0) as lab:
        def spy(seq):
            real = seq.gimbal.stop
            seq.gimbal.stop = lambda: (stops.append(len(seq.file.done_plan_indices())), real())[1]

        outcome = run_sweep(rig, small_disk / "s.h5", SweepOptions(ignore_free_space=True), lab=lab,
                            handle_signals=False, on_sequencer=spy)
    assert outcome.status == "aborted" and outcome.disk_full == outcome.recorded
    assert stops == [outcome.recorded]  # the axes were stopped, once, after the last recorded point


def test_a_sweep_that_will_not_fit_is_refused_before_anything_moves(tmp_path, small_disk):
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG)
    out = small_disk / "s.h5"
    r = _cli(["sweep", str(rig), "--out", str(out), "--emulate", "--time-scale", "1000"], tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert f"{out}: the sweep's session ({TOTAL} points) needs about" in r.stderr and "--ignore-free-space" in r.stderr
    assert list(small_disk.iterdir()) == []


def test_a_replay_into_a_full_disk(tmp_path, small_disk):
    src = ROOT / "fixtures" / "sessions" / "paper_2deg.h5"
    out = small_disk / "r.h5"
    r = _cli(["replay", str(src), "--out", str(out)], tmp_path)
    assert r.returncode == 2 and "the replayed session (2601 points) needs about" in r.stderr
    r = _cli(["replay", str(src), "--out", str(out), "--ignore-free-space"], tmp_path)
    assert r.returncode == 3 and "Traceback" not in r.stderr, r.stderr[-2000:]
    m = DISK_FULL.search(r.stderr)
    assert m and m.group(2) == str(out) and m.group(3).startswith("visnav-lab replay "), r.stderr[-2000:]


def test_free_space_helpers(tmp_path):
    with pytest.raises(VisnavError, match=r"out\.bin: the fit needs about .* free on its filesystem; .*--ignore-free-space"):
        ensure_free_space(tmp_path / "out.bin", 1e18, "the fit")
    said = []
    ensure_free_space(tmp_path / "out.bin", 1e18, "the fit", override=True, warn=said.append)
    assert len(said) == 1 and "going ahead" in said[0]
    ensure_free_space(tmp_path / "out.bin", 10, "the fit")  # fits: silent
    target = tmp_path / "t.txt"
    with pytest.raises(RuntimeError):
        with atomic_write(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert not target.exists() and list(tmp_path.iterdir()) == []
    with atomic_write(target) as tmp:
        tmp.write_text("whole")
    assert target.read_text() == "whole"


def test_a_simulated_case_that_will_not_fit_is_refused_before_writing(tmp_path, small_disk, capsys):
    from visnav_lab.cli import main

    scenario = Path(__file__).resolve().parents[1] / "fixtures" / "scenarios" / "paper.toml"
    out = small_disk / "case"
    assert main(["simulate", str(scenario), "--out", str(out), "--duration", "600", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and "--ignore-free-space" in err[0], err
    assert list(small_disk.iterdir()) == []


def _sha(path: Path) -> str:
    from visnav_lab.files import sha256_of

    return sha256_of(path)


def _one_line_no_crash(r: subprocess.CompletedProcess, code: int, out: Path) -> str:
    assert r.returncode == code, (r.returncode, r.stderr[-3000:])
    assert "Traceback" not in r.stderr and "RuntimeError" not in r.stderr, r.stderr[-3000:]
    lines = [x for x in r.stderr.splitlines() if x.strip() and "going ahead" not in x]
    assert len(lines) == 1, r.stderr[-3000:]
    assert str(out) in lines[0] and "disk full" in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("env", [{}, {"VISNAV_NO_SPACE_CHECK": "1"}], ids=["checked", "enospc"])
def test_repair_into_a_full_disk(tmp_path, small_disk, env, filled):
    """No room for the repaired copy: refused by the free-space check, or (check off) HDF5 never
    sees the ENOSPC (the copy is built in memory and written whole): one line, exit 2, no crash,
    no partial copy, the source untouched."""
    out, n, _ = refill(filled, small_disk)
    before = _sha(out)
    rep = small_disk / "rep.h5"
    r = _cli(["repair", str(out), "--out", str(rep)], tmp_path, env)
    _one_line_no_crash(r, 2, rep)
    assert _sha(out) == before and sorted(p.name for p in small_disk.iterdir()) == ["s.h5"]
    assert read_session(out).n_points == n


@pytest.mark.parametrize("env", [{}, {"VISNAV_NO_SPACE_CHECK": "1"}], ids=["checked", "enospc"])
def test_resume_in_place_on_a_full_disk(tmp_path, small_disk, env, filled):
    """The resume's copy does not fit beside the session: exit 3, one line naming the session and
    "disk full", no traceback or crash, the session unchanged, no lock, reserve or temporary left."""
    out, n, command = refill(filled, small_disk)
    before = _sha(out)
    words = shlex.split(command)[1:] + ["--ignore-free-space"]
    r = _cli(words, tmp_path, env)
    line = _one_line_no_crash(r, 3, out)
    assert "resume" in line and "unchanged" in line
    assert _sha(out) == before and sorted(p.name for p in small_disk.iterdir()) == ["s.h5"]
    assert read_session(out).n_points == n and check_session(out).ok
