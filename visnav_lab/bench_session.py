"""Session-file benchmark: ``SweepFile.append_point`` against the code path it replaced, in the same run.

* append: a paper-sized plan (the 2-degree grid, 2601 points) appended point by point to two
  session files side by side, one through today's ``append_point`` and one through the former
  high-level h5py path (``ds.resize`` + ``ds[n:] = ...`` per column, then the same per-point
  flush), in alternating blocks so that both see the same machine load; one-beacon rows and
  three-beacon rows (a 3-beacon VISNAV sweep's points).  Both files must end up holding the same
  columns; the figure is old ms/point over new ms/point (target >= 2).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from visnav_lab.bench_calib import figure
from visnav_lab.rig import parse_rig
from visnav_lab.session.store import ALL_COLUMNS
from visnav_lab.session.sweep_file import SAMPLE_COLUMNS, PointRow, SweepFile
from visnav_lab.sweep.plan import build_plan

_RIG = """
[geometry]
focal_length_m = 0.01
beacon_m = [1.5716, 0, 0]
extra_beacons_m = [[1.5716, 0.25, 0.0], [1.5716, 0.0, 0.25]]

[sweep]
roll_deg = [-50.0, 50.0, 2.0]
pitch_deg = [-50.0, 50.0, 2.0]
beacons = {beacons}
samples_per_point = 10
"""

BLOCK = 50
"""Points appended through one path before switching to the other."""


def legacy_append(sf: SweepFile, rows: list[Any]) -> None:
    """The former ``append_point`` body (before the low-level fast path): rows as dicts, each
    dataset grown with ``ds.resize`` and written with ``ds[n:] = ...``, then the per-point flush.
    Kept here only as the benchmark's baseline (no space check, no undo: the timing is the writes)."""
    dicts = [r.as_dict() if isinstance(r, PointRow) else r for r in rows]
    n, m = sf.n_points, len(dicts)
    for j, name in enumerate(SAMPLE_COLUMNS):
        if name in sf._samples:
            ds = sf._samples[name]
            block = np.full((m, ds.shape[1]), np.nan)
            for i, r in enumerate(dicts):
                vals = [smp[j] for smp in r.get("samples", ())][: ds.shape[1]]
                block[i, : len(vals)] = vals
            ds.resize((n + m, ds.shape[1]))
            ds[n:] = block
    for name, ds in sf._points.items():
        default = ALL_COLUMNS[name].default
        ds.resize((n + m,))
        ds[n:] = [float(r.get(name, default)) for r in dicts]
    sf._f.flush()
    sf.n_points = n + m


def _rows(k: int, beacons: list[int], rng: np.random.Generator) -> list[PointRow]:
    """The rows of plan point ``k``: one per beacon, realistic values (no samples kept)."""
    t = 1.7e9 + k
    return [PointRow(plan_index=k, grid_index=k, beacon=b, roll_deg=float(rng.uniform(-50, 50)),
                     pitch_deg=float(rng.uniform(-50, 50)), yaw_deg=0.0, vx=float(rng.uniform(-1, 1)),
                     vy=float(rng.uniform(-1, 1)), sum=float(rng.uniform(0, 1)), vx_std=1e-3, vy_std=1e-3,
                     sum_std=1e-3, n_samples=10, roll_meas_deg=0.0, pitch_meas_deg=0.0, t_start=t,
                     t_end=t + 0.5, settle_s=0.2, low_signal=False, saturated=False, attempts=1)
            for b in beacons]


def _columns(sf: SweepFile) -> dict[str, np.ndarray]:
    return {name: ds[...] for name, ds in sf._points.items()}


def _compare(beacons: list[int], points: int | None = None) -> dict[str, Any]:
    """Old and new path on one plan, alternating blocks of ``BLOCK`` points; ms per point each."""
    rig = parse_rig(_RIG.format(beacons=beacons), "<bench session>")
    plan = build_plan(rig)
    count = len(plan) if points is None else min(points, len(plan))
    rng = np.random.default_rng(0)
    rows = [_rows(k, list(plan.beacons), rng) for k in range(count)]
    spent = {"old": 0.0, "new": 0.0}
    with tempfile.TemporaryDirectory() as d:
        files = {"old": SweepFile.create(Path(d) / "old.h5", rig, plan, {}),
                 "new": SweepFile.create(Path(d) / "new.h5", rig, plan, {})}
        try:
            for start in range(0, count, BLOCK):
                for which in ("old", "new") if (start // BLOCK) % 2 == 0 else ("new", "old"):
                    sf = files[which]
                    t0 = time.perf_counter()
                    for r in rows[start:start + BLOCK]:
                        if which == "old":
                            legacy_append(sf, r)
                        else:
                            sf.append_point(r)
                    spent[which] += time.perf_counter() - t0
            old, new = _columns(files["old"]), _columns(files["new"])
            same = all(np.array_equal(old[c], new[c], equal_nan=True) for c in old)
            if not same or len(new["vx"]) != count * len(plan.beacons):
                raise RuntimeError("benchmark: the old and new append paths wrote different columns")
        finally:
            for sf in files.values():
                sf.close()
    ms = {k: 1000 * v / count for k, v in spent.items()}
    return {"points": count, "beacons": len(plan.beacons), "old_ms_per_point": ms["old"],
            "new_ms_per_point": ms["new"], "ratio": ms["old"] / ms["new"]}


def append_benchmark(points: int | None = None) -> dict:
    """``append_point`` on the 2-degree grid (2601 points), one beacon and three, old path / new path."""
    one = _compare([0], points)
    three = _compare([0, 1, 2], points)
    return {
        "one_beacon": one,
        "three_beacons": three,
        "figures": [
            figure(f"session append, {one['points']} points x 1 beacon: old ms/point / new ms/point",
                   one["ratio"], "x", ">=", 2),
            figure(f"session append, {three['points']} points x 3 beacons: old ms/point / new ms/point",
                   three["ratio"], "x", ">=", 2),
        ],
    }


if __name__ == "__main__":  # python -m visnav_lab.bench_session
    import json

    print(json.dumps(append_benchmark(), indent=2))
