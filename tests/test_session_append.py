"""SweepFile.append_point's low-level fast path: the same file as the high-level h5py path, point by point."""

import h5py
import numpy as np

from visnav_lab.bench_session import _compare, legacy_append
from visnav_lab.rig import parse_rig
from visnav_lab.session import read_session
from visnav_lab.session.store import ALL_COLUMNS
from visnav_lab.session.sweep_file import SAMPLE_COLUMNS, PointRow, SweepFile
from visnav_lab.sweep.plan import build_plan

RIG = """
[geometry]
focal_length_m = 0.01
beacon_m = [1.5716, 0, 0]
extra_beacons_m = [[1.5716, 0.25, 0.0]]

[sweep]
roll_deg = [-4.0, 4.0, 2.0]
pitch_deg = [-4.0, 4.0, 2.0]
beacons = [0, 1]
samples_per_point = 4
keep_samples = true
"""


def _point(plan, k: int, rng: np.random.Generator) -> list:
    """Plan point k's two rows: a PointRow and a mapping that leaves optional columns out; samples
    fewer than, equal to and more than samples_per_point."""
    n_smp = [0, 2, 4, 7][k % 4]
    samples = tuple(tuple(float(x) for x in rng.uniform(-1, 1, 3)) for _ in range(n_smp))
    full = PointRow(plan_index=k, grid_index=int(plan.grid_index[k]), beacon=0, roll_deg=float(plan.roll_deg[k]),
                    pitch_deg=float(plan.pitch_deg[k]), yaw_deg=float(plan.yaw_deg[k]), vx=float(rng.uniform(-1, 1)),
                    vy=float(rng.uniform(-1, 1)), sum=float(rng.uniform(0, 1)), vx_std=0.01, vy_std=0.02,
                    sum_std=0.03, n_samples=max(n_smp, 1), roll_meas_deg=0.1, pitch_meas_deg=-0.1, t_start=1.0 + k,
                    t_end=2.0 + k, settle_s=0.2, low_signal=k % 3 == 0, saturated=k % 5 == 0, attempts=1 + k % 2,
                    samples=samples)
    sparse = {"plan_index": k, "grid_index": full.grid_index, "beacon": 1, "roll_deg": full.roll_deg,
              "pitch_deg": full.pitch_deg, "yaw_deg": full.yaw_deg,
              "vx": -full.vx, "vy": -full.vy, "sum": full.sum / 2, "samples": samples[::-1]}
    return [full, sparse]


def _datasets(f: h5py.File) -> dict[str, tuple]:
    """Every dataset of /points and /samples: shape, maxshape, chunks, Fletcher-32, fill value, contents."""
    out = {}
    for group in ("points", "samples"):
        for name, ds in f[group].items():
            out[f"{group}/{name}"] = (ds.shape, ds.maxshape, ds.chunks, ds.fletcher32, ds.fillvalue, ds[...])
    return out


def _same(a: dict[str, tuple], b: dict[str, tuple]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert a[key][:4] == b[key][:4], key
        assert np.array_equal(a[key][4], b[key][4], equal_nan=True), key
        assert np.array_equal(a[key][5], b[key][5], equal_nan=True), key


def test_every_point_leaves_the_datasets_the_high_level_path_leaves(tmp_path):
    rig = parse_rig(RIG, "<append>")
    plan = build_plan(rig)
    rng = np.random.default_rng(3)
    points = [_point(plan, k, rng) for k in range(len(plan))]
    old = SweepFile.create(tmp_path / "old.h5", rig, plan, {})
    new = SweepFile.create(tmp_path / "new.h5", rig, plan, {})
    try:
        for k, rows in enumerate(points):
            if k == len(points) - 1:  # the last point's rows one at a time, each given alone (not in a list)
                for row in rows:
                    legacy_append(old, [row])
                    new.append_point(row)
                    _same(_datasets(old._f), _datasets(new._f))
            else:
                legacy_append(old, rows)
                new.append_point(rows)
            assert new.n_points == old.n_points == 2 * (k + 1)
            _same(_datasets(old._f), _datasets(new._f))
    finally:
        old.close()
        new.close()
    # What a separate reader sees, against the rows themselves (not the writer's own code).
    s = read_session(tmp_path / "new.h5")
    flat = [r for rows in points for r in rows]
    assert s.n_points == len(flat)
    for i, r in enumerate(flat):
        d = r.as_dict() if isinstance(r, PointRow) else r
        for name, col in ALL_COLUMNS.items():
            want = float(d.get(name, col.default))
            got = s.points[name][i]
            assert (np.isnan(want) and np.isnan(got)) or got == want, (i, name)
        for j, name in enumerate(SAMPLE_COLUMNS):
            want = np.full(4, np.nan)
            vals = [smp[j] for smp in d["samples"]][:4]
            want[: len(vals)] = vals
            assert np.array_equal(s.extras["samples"][name][i], want, equal_nan=True), (i, name)


def test_the_fast_path_is_faster_than_the_high_level_path_in_the_same_run():
    """The benchmark's comparison on 150 points of the 2-degree plan (alternating blocks, same load);
    measured 4.3-4.7x on the full plan, asserted at 1.5x to stay clear of a loaded machine's noise."""
    r = _compare([0, 1, 2], points=150)
    assert r["points"] == 150 and r["beacons"] == 3
    assert r["ratio"] >= 1.5, r
