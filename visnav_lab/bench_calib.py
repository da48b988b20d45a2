"""Calibration benchmarks: each target measured as a ratio to a baseline run in the same process.

* order sweep 1..40 by one factorisation vs one ``numpy.linalg.lstsq`` per order
  (target >= 8x), on a paper-sized problem (the 1-degree grid, ~6600 lit points);
* order-35 evaluation on 10^6 points, Clenshaw over the triangular set vs
  ``numpy.polynomial.chebyshev.chebval2d`` with a square coefficient matrix (>= 2x);
* peak memory of the order-1..40 fit with cross-validation, measured as the
  growth of the resident set of a fresh process (<= 250 MB).

Every benchmark returns a dict whose ``"figures"`` list is what ``visnav-lab
bench`` judges and tabulates (one ``figure(...)`` per target: name, value,
unit, target, pass); the other keys are details, kept in the JSON.
"""

from __future__ import annotations

import json
import operator
import subprocess
import sys
import time
from typing import Any, NamedTuple

import numpy as np

from visnav_lab.calib.basis import Normalisation, design_matrix, n_coeffs
from visnav_lab.calib.evaluate import chebyshev_series, triangular
from visnav_lab.calib.lsq import factorise
from visnav_lab.rig import load_rig
from visnav_lab.synthetic import grid_points, simulate_points

_OPS = {">=": operator.ge, "<=": operator.le, ">": operator.gt, "<": operator.lt}


def figure(name: str, value: float, unit: str, op: str, limit: float) -> dict[str, Any]:
    """One benchmark figure: ``{"name", "value", "unit", "target", "pass"}`` (target e.g. ">= 8")."""
    if op not in _OPS:
        raise ValueError(f"figure {name!r}: op must be one of {', '.join(_OPS)}, got {op!r}")
    value = float(value)
    return {"name": name, "value": value, "unit": unit, "target": f"{op} {limit:g}",
            "pass": bool(_OPS[op](value, limit))}


def paper_problem(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v, g) of the paper's 1-degree sweep through the sensor model, lit points only."""
    rig = load_rig()
    roll, pitch = grid_points((-50, 50, 1), (-50, 50, 1))
    pts = simulate_points(rig.geometry, roll, pitch, seed=seed)
    gx, gy, _ = rig.geometry.ideal_points(roll, pitch, 0 * roll)
    lit = pts["sum"] > 0.05
    u, v = Normalisation.from_data(pts["vx"][lit], pts["vy"][lit]).apply(pts["vx"][lit], pts["vy"][lit])
    return u, v, np.column_stack([gx[lit], gy[lit]])


def _best_of(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_order_sweep(top: int = 40, repeat: int = 2) -> dict:
    u, v, g = paper_problem()

    def ours() -> None:
        f = factorise(design_matrix(u, v, top), g, order=top)
        for order in range(1, top + 1):
            f.coefficients(order)

    def baseline() -> None:
        for order in range(1, top + 1):
            np.linalg.lstsq(design_matrix(u, v, order), g, rcond=None)

    t_ours, t_base = _best_of(ours, repeat), _best_of(baseline, repeat)
    return {
        "points": int(len(u)),
        "orders": f"1..{top}",
        "one_factorisation_s": t_ours,
        "lstsq_per_order_s": t_base,
        "speedup": t_base / t_ours,
        "figures": [figure(f"orders 1..{top}: lstsq per order / one factorisation", t_base / t_ours, "x", ">=", 8)],
    }


def bench_evaluation(order: int = 35, n_points: int = 1_000_000, repeat: int = 2) -> dict:
    rng = np.random.default_rng(1)
    c = rng.standard_normal(n_coeffs(order)) / np.arange(1, n_coeffs(order) + 1)
    u, v = rng.uniform(-1, 1, n_points), rng.uniform(-1, 1, n_points)
    square = triangular(c, order)
    ours = _best_of(lambda: chebyshev_series(c, order, u, v), repeat)
    base = _best_of(lambda: np.polynomial.chebyshev.chebval2d(u, v, square), repeat)
    agree = float(np.max(np.abs(chebyshev_series(c, order, u[:10000], v[:10000]) - np.polynomial.chebyshev.chebval2d(u[:10000], v[:10000], square))))
    return {
        "order": order,
        "points": n_points,
        "clenshaw_triangular_s": ours,
        "chebval2d_square_s": base,
        "speedup": base / ours,
        "max_abs_difference": agree,
        "figures": [figure(f"order {order} on {n_points:.0e} points: chebval2d / Clenshaw", base / ours, "x", ">=", 2),
                    figure("largest difference between the two", agree, "", "<=", 1e-9)],
    }


_MEMORY_PROBE = """
import json, sys
def peak_kb():  # VmHWM: this process's own peak (ru_maxrss would inherit the forking parent's)
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
from visnav_lab.calib.fit import CalibrationData, FitOptions, fit_calibration
from visnav_lab.rig import load_rig
from visnav_lab.synthetic import grid_points, simulate_points
rig = load_rig()
roll, pitch = grid_points((-50, 50, 1), (-50, 50, 1))
data = CalibrationData.from_points(simulate_points(rig.geometry, roll, pitch), rig.geometry)
before = peak_kb()
fit_calibration(data, rig.geometry.focal_length_m, FitOptions(orders=(1, 40)))
after = peak_kb()
print(json.dumps({"before_kb": before, "after_kb": after}))
"""


LIMIT_MB = 250.0


def bench_fit_memory() -> dict:
    """The fit's own peak memory: growth of a fresh process's peak resident set during the fit.

    The process's whole peak (interpreter, numpy, h5py and the data) is
    reported too, as a detail; the target applies to the growth.
    """
    out = subprocess.run([sys.executable, "-c", _MEMORY_PROBE], capture_output=True, text=True, check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    peak_mb = (r["after_kb"] - r["before_kb"]) / 1024
    return {
        "fit": "orders 1..40 with 5-fold cross-validation, paper-sized",
        "peak_growth_mb": peak_mb,
        "process_peak_before_fit_mb": r["before_kb"] / 1024,
        "process_peak_mb": r["after_kb"] / 1024,
        "figures": [figure("peak memory growth of the order 1..40 fit", peak_mb, "MB", "<=", LIMIT_MB)],
    }


class BetweenNodes(NamedTuple):
    """Noise-free truth at gimbal points midway between a grid's nodes (``between_nodes_truth``)."""

    vx: np.ndarray
    vy: np.ndarray
    gx: np.ndarray
    gy: np.ndarray
    direction: np.ndarray  # the beacon's focal-frame direction at each point


def between_nodes_truth(step: float = 1.0, sensor=None, geometry=None) -> BetweenNodes:
    """Noise-free (Vx, Vy) and ideal (x, y) midway between the nodes of the paper's grid (shifted by half a
    step in roll and pitch): the virtual lab's sensor model (``sensor``, default ``SensorModel()``) and the
    rig geometry (default the paper rig's), not a fit's model; lit points only."""
    from visnav_lab.geometry import beacon_direction
    from visnav_lab.sensor_model import SensorModel

    g = geometry or load_rig().geometry
    roll, pitch = grid_points((-50 + step / 2, 50 - step / 2, step), (-50 + step / 2, 50 - step / 2, step))
    d = beacon_direction(g.beacon_m, g.sensor_m, np.radians(roll), np.radians(pitch), 0.0)
    vx, vy, _ = (sensor or SensorModel()).ideal_response(d)
    gx, gy, _ = g.ideal_points(roll, pitch, 0 * roll)
    lit = np.isfinite(vx)
    return BetweenNodes(vx[lit], vy[lit], gx[lit], gy[lit], d[lit])


def between_error(result, order: int, truth: BetweenNodes) -> tuple[float, float]:
    """``result``'s order-``order`` error at the between-node truth inside its domain: rms per axis
    (sqrt(mean(dx^2 + dy^2) / 2)) and max |e|, metres."""
    model = result.model(order)
    inside = model.in_domain(truth.vx, truth.vy)
    x, y = model.xy(truth.vx[inside], truth.vy[inside])
    e = np.hypot(x - truth.gx[inside], y - truth.gy[inside])
    return float(np.sqrt(np.mean(e**2) / 2)), float(e.max())


def bench_high_orders(step: float = 1.0, top: int = 40, sensor=None) -> dict:
    """Issue 12 item 3: the roughness penalty chosen per order by cross-validation against the ridge-only
    fit, both fitted in this run on the paper's grid (``step`` deg) through the virtual lab's sensor
    (``sensor``: another ``SensorModel``): the between-node error per order (rms over x and y, and
    max |e|), the remedy's cost (fit time ratio) and the forced-order verdict per order against the true
    between-node ratio to the best order."""
    from visnav_lab.calib.fit import CalibrationData, FitOptions, fit_calibration

    rig = load_rig()
    roll, pitch = grid_points((-50, 50, step), (-50, 50, step))
    kw = {} if sensor is None else {"model": sensor}
    data = CalibrationData.from_points(simulate_points(rig.geometry, roll, pitch, **kw), rig.geometry)
    truth = between_nodes_truth(step, sensor)
    fits, seconds = {}, {}
    for name, mu in (("ridge only", 0.0), ("roughness by CV", None)):
        t = time.process_time()
        fits[name] = fit_calibration(data, rig.geometry.focal_length_m, FitOptions(orders=(1, top), roughness=mu))
        seconds[name] = time.process_time() - t
    plain, remedy = fits["ridge only"], fits["roughness by CV"]
    rows = []
    for order in remedy.orders:
        p_rms, p_max = between_error(plain, order, truth)
        r_rms, r_max = between_error(remedy, order, truth)
        s = remedy.stats_of(order)
        ratio, lo, hi, _, _ = remedy.verdict_ratio(order)
        rows.append({"order": order, "plain_rms_m": p_rms, "plain_max_m": p_max, "remedy_rms_m": r_rms,
                     "remedy_max_m": r_max, "roughness": s.roughness, "effective_dof": s.effective_dof,
                     "n_coeffs": s.n_coeffs, "cv_rms_m": s.cv_rms_m, "cv_rms_plain_m": s.cv_rms_plain_m,
                     "verdict_ratio": ratio, "verdict_range": [lo, hi], "usable": remedy.order_verdict(order)[0]})
    by = {r["order"]: r for r in rows}
    best = min(r["remedy_rms_m"] for r in rows)
    for r in rows:
        r["true_ratio"] = r["remedy_rms_m"] / best
    # the forced-order verdict against the truth where the true ratio is clearly on one side of 2x
    wrong = [r["order"] for r in rows if (r["true_ratio"] > 2.3 and r["usable"]) or (r["true_ratio"] < 1.7 and not r["usable"])]
    ref = min(rows, key=lambda r: r["plain_rms_m"])["order"]  # the best order without the remedy
    above = [r for r in rows if r["order"] >= ref]
    worst_above = max(r["remedy_rms_m"] for r in above)
    at = 35 if 35 in by else remedy.orders[-1]
    ratio = seconds["roughness by CV"] / seconds["ridge only"]
    return {
        "grid_step_deg": step,
        "points_used": int(remedy.selection.keep.sum()),
        "auto_order": {"ridge only": plain.chosen_order, "roughness by CV": remedy.chosen_order},
        "fit_cpu_s": seconds,
        "orders": rows,
        "figures": [
            figure(f"order {at} between nodes: rms with / without the roughness penalty",
                   by[at]["remedy_rms_m"] / by[at]["plain_rms_m"], "x", "<=", 1.0),
            figure(f"order {at} between nodes: rms with the penalty", by[at]["remedy_rms_m"] * 1e6, "um", "<=",
                   2.0 * best * 1e6),
            figure(f"orders {ref}..{remedy.orders[-1]} (from the ridge-only best up): worst rms / best order's",
                   worst_above / best, "x", "<=", 2.0),
            figure("fit CPU time with the penalty chosen by CV / ridge only", ratio, "x", "<=", 4.0),
            figure("forced-order verdicts contradicting the true between-node ratio (usable above 2.3x, "
                   "not usable below 1.7x)", len(wrong), "orders", "<=", 0),
        ],
        "verdict_contradictions": wrong,
    }


if __name__ == "__main__":  # python -m visnav_lab.bench_calib [STEP] [analytic]: the high-order bench alone, JSON
    from visnav_lab.sensor_model import SensorModel

    chosen = SensorModel.analytic() if "analytic" in sys.argv[2:] else None
    print(json.dumps(bench_high_orders(float(sys.argv[1]) if len(sys.argv) > 1 else 1.0, sensor=chosen), indent=1))
