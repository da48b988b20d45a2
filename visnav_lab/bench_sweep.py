"""Sweep benchmarks: sequencer overhead and visiting order, measured against the plan in the same run.

* overhead: an emulated sweep at real time (time scale 1), wall time as a ratio
  to the plan's own motion and settling time (the emulated PSD has no
  integration time, so the plan's integration estimate is not in the
  baseline); target within 5 %;
* visnav overhead: the same at real time through the VISNAV electronics reading three beacons
  (the emulated electronics stream at 100 Hz, so the plan's integration time is in the baseline);
  target within 10 %;
* order: serpentine versus raster on the same gimbal model: the plan's motion
  time for the paper's full grid, and the measured wall time of a small grid;
  target: raster takes longer in both (ratio > 1).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from visnav_lab.bench_calib import figure
from visnav_lab.rig import parse_rig
from visnav_lab.sweep.plan import build_plan, estimate
from visnav_lab.tasks.sweep import SweepOptions, run_sweep

_RIG = """
[geometry]
focal_length_m = 0.01
beacon_m = [1.5716, 0, 0]

[sweep]
roll_deg = [{r0}, {r1}, {step}]
pitch_deg = [{p0}, {p1}, {step}]
samples_per_point = 10
settle_s = 0.2
order = "{order}"
"""


def _rig(order: str = "serpentine", r0=-10.0, r1=10.0, p0=-10.0, p1=10.0, step=5.0):
    return parse_rig(_RIG.format(order=order, r0=r0, r1=r1, p0=p0, p1=p1, step=step), f"<bench {order}>")


def _timed_sweep(rig, time_scale: float, psd: str | None = None) -> float:
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        out = run_sweep(rig, Path(d) / "s.h5", SweepOptions(emulate=True, time_scale=time_scale, psd=psd),
                        handle_signals=False)
        wall = time.perf_counter() - t0
    if out.status != "complete":
        raise RuntimeError(f"benchmark sweep aborted: {out.reason}")
    return wall


def bench_sequencer_overhead() -> dict:
    rig = _rig(r0=-5.0, r1=5.0, p0=-10.0, p1=10.0, step=5.0)  # 3 x 5 = 15 points, ~15 s at real time
    plan = build_plan(rig)
    e = estimate(plan)
    baseline = e.motion_s + e.settle_s
    wall = _timed_sweep(rig, 1.0)
    return {
        "points": len(plan),
        "time_scale": 1.0,
        "plan_motion_plus_settle_s": baseline,
        "wall_s": wall,
        "ratio": wall / baseline,
        "overhead_per_point_ms": 1000 * (wall - baseline) / len(plan),
        "figures": [figure(f"{len(plan)}-point sweep at real time: wall / planned motion and settling",
                           wall / baseline, "x", "<=", 1.05)],
    }


_VISNAV_RIG = """
[geometry]
focal_length_m = 0.01
beacon_m = [1.5716, 0, 0]
extra_beacons_m = [[1.5716, 0.25, 0.0], [1.5716, 0.0, 0.25]]

[sweep]
roll_deg = [-5.0, 5.0, 5.0]
pitch_deg = [-5.0, 5.0, 5.0]
beacons = [0, 1, 2]
samples_per_point = 10
sample_period_s = 0.01
settle_s = 0.2
"""


def bench_visnav_overhead() -> dict:
    """A 9-point, 3-beacon sweep at real time through the VISNAV electronics: wall per point against
    the plan's motion, settling and integration (10 samples at the electronics' 100 Hz)."""
    rig = parse_rig(_VISNAV_RIG, "<bench visnav>")
    plan = build_plan(rig)
    e = estimate(plan)
    baseline = e.motion_s + e.settle_s + e.integration_s
    wall = _timed_sweep(rig, 1.0, psd="visnav")
    return {
        "points": len(plan),
        "beacons": len(plan.beacons),
        "plan_motion_settle_integration_s": baseline,
        "wall_s": wall,
        "ratio": wall / baseline,
        "per_point_ms": 1000 * wall / len(plan),
        "overhead_per_point_ms": 1000 * (wall - baseline) / len(plan),
        "figures": [figure(f"{len(plan)}-point 3-beacon VISNAV sweep at real time: wall / planned motion, "
                           "settling and integration", wall / baseline, "x", "<=", 1.10)],
    }


def bench_order() -> dict:
    paper = {o: estimate(build_plan(_rig(o, -50, 50, -50, 50, 1.0))) for o in ("serpentine", "raster")}
    small = {o: _timed_sweep(_rig(o, -20, 20, -20, 20, 5.0), 20.0) for o in ("serpentine", "raster")}
    return {
        "paper_grid_motion_s": {o: e.motion_s for o, e in paper.items()},
        "paper_grid_raster_over_serpentine": paper["raster"].motion_s / paper["serpentine"].motion_s,
        "paper_grid_travel_pitch_deg": {o: e.travel_pitch_deg for o, e in paper.items()},
        "small_grid_wall_s_at_20x": small,
        "small_grid_raster_over_serpentine": small["raster"] / small["serpentine"],
        "figures": [figure("paper grid, planned motion time: raster / serpentine",
                           paper["raster"].motion_s / paper["serpentine"].motion_s, "x", ">", 1),
                    figure("9 x 9 grid at 20x, wall time: raster / serpentine",
                           small["raster"] / small["serpentine"], "x", ">", 1)],
    }
