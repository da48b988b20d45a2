"""The temporary and set-aside names of all-or-nothing writes (``files.temp_beside``,
``files.aside_beside``): ``atomic_write`` and ``replace_dir`` use them, and the live view's fit
cleanup (``gui.fitchild.clean_after_kill``) finds what a killed writer left under them."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from visnav_lab.files import aside_beside, atomic_write, replace_dir, temp_beside

ROOT = Path(__file__).resolve().parents[1]

# A writer killed between replace_dir's two renames: the earlier result is aside, the new one not in place.
KILLED_WRITER = """
import os, sys, time
from pathlib import Path
from visnav_lab import files
out = Path(sys.argv[1])
tmp = files.temp_beside(out)
tmp.mkdir()
(tmp / "calibration.h5").write_text("new")
real = os.replace
def slow_replace(a, b):
    real(a, b)
    print("aside", flush=True)
    time.sleep(60)
files.os.replace = slow_replace
files.replace_dir(tmp, out)
"""


def test_the_names_are_dot_name_tmp_pid_and_dot_name_old_pid(tmp_path):
    out = tmp_path / "r-fit"
    assert temp_beside(out, 123) == tmp_path / ".r-fit.tmp-123"
    assert aside_beside(out, 123) == tmp_path / ".r-fit.old-123"
    assert temp_beside(str(out)) == tmp_path / f".r-fit.tmp-{os.getpid()}"
    assert aside_beside(out) == tmp_path / f".r-fit.old-{os.getpid()}"


def test_atomic_write_writes_under_temp_beside(tmp_path):
    target = tmp_path / "a.json"
    with atomic_write(target) as tmp:
        assert tmp == temp_beside(target)
        tmp.write_text("{}")
    assert target.read_text() == "{}" and sorted(tmp_path.iterdir()) == [target]


def test_replace_dir_sets_the_earlier_result_aside_under_aside_beside(tmp_path, monkeypatch):
    import visnav_lab.files as files

    out = tmp_path / "r-fit"
    out.mkdir()
    (out / "calibration.h5").write_text("old")
    tmp = temp_beside(out)
    tmp.mkdir()
    (tmp / "calibration.h5").write_text("new")
    seen = []
    real = os.replace
    monkeypatch.setattr(files.os, "replace", lambda a, b: (seen.append(Path(b)), real(a, b))[1])
    replace_dir(tmp, out)
    assert seen == [aside_beside(out), out]
    assert (out / "calibration.h5").read_text() == "new" and sorted(tmp_path.iterdir()) == [out]


@pytest.mark.skipif(sys.platform != "linux", reason="SIGKILL of a child process")
def test_clean_after_kill_undoes_a_writer_killed_inside_replace_dir(tmp_path):
    from visnav_lab.gui.fitchild import clean_after_kill

    out = tmp_path / "r-fit"
    out.mkdir()
    (out / "calibration.h5").write_text("old")
    child = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                             text=True)
    try:
        assert child.stdout.readline().strip() == "aside"
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == [f".r-fit.old-{child.pid}", f".r-fit.tmp-{child.pid}"]  # killed between the renames
    clean_after_kill(out, child.pid)
    assert sorted(tmp_path.iterdir()) == [out] and (out / "calibration.h5").read_text() == "old"
