"""Shared test data: the paper rig and synthetic sessions from the sensor model."""

from __future__ import annotations

import contextlib
import os
import subprocess
from pathlib import Path

# One BLAS thread per process: the suite's matrices are small and its emulators, subprocesses and Qt
# share two cores; OpenBLAS's threads then only contend (the self-calibration tests run ~10x faster).
# Set before numpy loads OpenBLAS; subprocesses inherit it.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from visnav_lab.rig import load_rig
from visnav_lab.sensor_model import SensorModel
from visnav_lab.synthetic import grid_points, simulate_points


@pytest.fixture(scope="session")
def paper_rig():
    return load_rig()


def make_points(step: float = 4.0, span: float = 50.0, seed: int = 0, model: SensorModel = SensorModel(), samples: int = 10):
    """Session columns for the paper rig over a square grid of half-width ``span``."""
    rig = load_rig()
    roll, pitch = grid_points((-span, span, step), (-span, span, step))
    return simulate_points(rig.geometry, roll, pitch, model=model, samples=samples, seed=seed)


@pytest.fixture(scope="session")
def points_2deg():
    return make_points(step=2.0)


@pytest.fixture()
def rng():
    return np.random.default_rng(12345)


@contextlib.contextmanager
def mounted_small_disk(d: Path):
    """Mount a 120 KiB tmpfs at the (empty) folder ``d`` for the block; skip where mounting needs root."""
    d.mkdir(exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=120k", "tmpfs", str(d)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a 120 KiB tmpfs here ({(r.stderr or r.stdout).strip()}): needs root")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


@pytest.fixture
def small_disk(tmp_path):
    """A 120 KiB tmpfs at tmp_path/full (a full disk in miniature); skipped where mounting needs root."""
    with mounted_small_disk(tmp_path / "full") as d:
        yield d
