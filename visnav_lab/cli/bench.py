"""``visnav-lab bench``: speed and memory targets as ratios to baselines measured in the same run.

Each suite is a function ``module:function`` returning a JSON-able dict.  Its
``"figures"`` list says what it measured against which target::

    {"figures": [{"name": str, "value": float, "unit": str, "target": ">= 8", "pass": bool}, ...],
     ...details}

(``visnav_lab.bench_calib.figure`` builds one; a dict of such figures by name
is read too, and a result without ``"figures"`` is searched for nested dicts
holding ``value``, ``target`` and ``pass``, named by their path).  The command shows progress
per suite on stderr, prints a summary table of every figure at the end, and
with ``--json PATH`` writes everything (figures and details) to PATH.  A suite
whose module (or a package it needs) is not installed is listed as "not
available" instead of stopping the run.  Exit status (docs/exit-codes.md): 0
when every measured figure meets its target, 1 when one misses it or a suite
fails.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from typing import Any, Callable

from visnav_lab import __version__
from visnav_lab.errors import VisnavError
from visnav_lab.files import write_json

SUITES = {
    "order_sweep": "visnav_lab.bench_calib:bench_order_sweep",
    "evaluation": "visnav_lab.bench_calib:bench_evaluation",
    "fit_memory": "visnav_lab.bench_calib:bench_fit_memory",
    "high_orders": "visnav_lab.bench_calib:bench_high_orders",
    "frame_decode": "visnav_lab.bench_frames:frame_decode_benchmark",
    "sequencer_overhead": "visnav_lab.bench_sweep:bench_sequencer_overhead",
    "visnav_sweep_overhead": "visnav_lab.bench_sweep:bench_visnav_overhead",
    "sweep_order": "visnav_lab.bench_sweep:bench_order",
    "session_append": "visnav_lab.bench_session:append_benchmark",
    "gui_redraw": "visnav_lab.gui.bench:redraw_rate",
    "pose_vs_pnp": "visnav_lab.bench_nav:bench_pose",
    "separation": "visnav_lab.bench_nav_models:bench_separation",
    "estimators": "visnav_lab.bench_nav_filters:bench_estimators",
}
"""Each benchmark, by name: ``module:function`` returning a JSON-able dict (see the module docstring)."""

FIGURE_KEYS = ("name", "value", "unit", "target", "pass")
EXIT_TARGET_MISSED = 1


def _gui_figures(r: dict[str, Any]) -> list[dict[str, Any]]:
    from visnav_lab.bench_calib import figure

    return [figure("live view, full-window redraws of a 10201-cell grid", r["full_window_hz"], "Hz", ">=", 10.0)]


LEGACY_FIGURES: dict[str, Callable[[dict[str, Any]], list[dict[str, Any]]]] = {"gui_redraw": _gui_figures}
"""Figures for suites whose function returns plain numbers (no ``"figures"``)."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run the benchmarks: every figure with its target and pass/fail, "
                                     "a summary table, optionally the JSON")
    p.add_argument("--only", action="append", choices=sorted(SUITES), metavar="SUITE",
                   help=f"run only these (repeatable): {', '.join(SUITES)}")
    p.add_argument("--json", dest="json_path", metavar="PATH", help="also write all results as JSON to PATH")
    p.set_defaults(func=run)


def load_suite(target: str) -> tuple[Callable[[], dict] | None, str]:
    """The suite function, or (None, why it is not available)."""
    module, _, func = target.partition(":")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        missing = exc.name or module
        return None, f"no module {missing}"
    fn = getattr(mod, func, None)
    if not callable(fn):
        return None, f"{module} has no {func}"
    return fn, ""


def _as_figure(name: str, f: Any) -> dict[str, Any]:
    if not isinstance(f, dict):
        raise ValueError(f"figure {name!r} is {type(f).__name__}, expected a dict")
    f = {"name": name, **f} if "name" not in f else dict(f)
    missing = [k for k in FIGURE_KEYS if k not in f and k != "unit"]
    if missing:
        raise ValueError(f"figure {f.get('name', name)!r} lacks {', '.join(missing)}")
    f.setdefault("unit", "")
    f["pass"], f["target"] = bool(f["pass"]), str(f["target"])
    return f


def _nested_figures(node: Any, path: str) -> list[dict[str, Any]]:
    """Dicts holding "value", "target" and "pass" anywhere in a result, named by their path."""
    if isinstance(node, dict):
        if {"value", "target", "pass"} <= set(node):
            return [_as_figure(path, node)]
        return [f for k, v in node.items() for f in _nested_figures(v, f"{path}.{k}" if path else str(k))]
    if isinstance(node, list):
        return [f for k, v in enumerate(node) for f in _nested_figures(v, f"{path}[{k}]")]
    return []


def check_figures(name: str, result: Any) -> list[dict[str, Any]]:
    """The suite's figures: its ``"figures"`` list (or a dict of them by name), else the legacy adapter's,
    else every nested ``{"value", "target", "pass"}`` dict; ValueError naming a malformed one."""
    if not isinstance(result, dict):
        raise ValueError(f"returned {type(result).__name__}, expected a dict")
    figures = result.get("figures")
    if isinstance(figures, dict):
        return [_as_figure(str(k), f) for k, f in figures.items()]
    if isinstance(figures, list):
        return [_as_figure(str(f.get("name", k)) if isinstance(f, dict) else str(k), f)
                for k, f in enumerate(figures)]
    if figures is not None:
        raise ValueError(f"'figures' is {type(figures).__name__}, expected a list of dicts")
    if name in LEGACY_FIGURES:
        return LEGACY_FIGURES[name](result)
    return _nested_figures(result, "")


def run_suite(name: str, target: str) -> dict[str, Any]:
    """One suite's entry in the JSON: status ("ok", "failed", "error", "not available"), seconds, figures, details."""
    import time

    fn, why = load_suite(target)
    if fn is None:
        return {"status": "not available", "reason": why, "figures": []}
    t0 = time.perf_counter()
    try:
        result = fn()
        figures = check_figures(name, result)
    except Exception as exc:  # one broken suite must not hide the others' results
        return {"status": "error", "reason": f"{type(exc).__name__}: {exc}", "figures": [],
                "seconds": time.perf_counter() - t0}
    details = {k: v for k, v in result.items() if k != "figures"}
    status = "ok" if all(f["pass"] for f in figures) else "failed"
    return {"status": status, "seconds": time.perf_counter() - t0, "figures": figures, "details": details}


def _value(f: dict[str, Any]) -> str:
    v, unit = f["value"], f.get("unit") or ""
    text = f"{v:.4g}" if isinstance(v, (int, float)) else str(v)
    return f"{text} {unit}".strip()


def _short(text: str, width: int = 60) -> str:
    return text if len(text) <= width else text[: width - 3] + "..."


def summary_table(results: dict[str, dict[str, Any]]) -> list[str]:
    """Every figure, one row each: suite, figure, value, target, pass/fail; then the totals."""
    rows = [("suite", "figure", "value", "target", "result")]
    for name, r in results.items():
        if not r["figures"]:
            what = r.get("reason") or "no figures reported (details in the JSON)"
            rows.append((name, what, "-", "-", "-" if r["status"] == "ok" else r["status"]))
        for f in r["figures"]:
            unit = f.get("unit") or ""
            rows.append((name, _short(str(f["name"])), _value(f), _short(f"{f['target']} {unit}".strip()),
                         "pass" if f["pass"] else "FAIL"))
    widths = [max(len(row[k]) for row in rows) for k in range(4)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row[:4], widths)) + "  " + row[4] for row in rows]
    figures = [f for r in results.values() for f in r["figures"]]
    passed = sum(bool(f["pass"]) for f in figures)
    absent = [n for n, r in results.items() if r["status"] == "not available"]
    broken = [n for n, r in results.items() if r["status"] == "error"]
    total = f"{passed} of {len(figures)} figures meet their targets"
    if absent:
        total += f"; not available: {', '.join(absent)}"
    if broken:
        total += f"; errors: {', '.join(broken)}"
    return lines + ["", total]


def run(args: argparse.Namespace) -> int:
    import os
    import platform

    json_path = Path(args.json_path) if args.json_path else None
    if json_path is not None and (json_path.is_dir() or not json_path.parent.is_dir()):
        raise VisnavError(f"--json {json_path}: not a file in an existing folder")
    names = list(dict.fromkeys(args.only or SUITES))
    results: dict[str, dict[str, Any]] = {}
    for k, name in enumerate(names, 1):
        print(f"bench [{k}/{len(names)}] {name} ...", file=sys.stderr, flush=True)
        r = results[name] = run_suite(name, SUITES[name])
        took = f" in {r['seconds']:.1f} s" if "seconds" in r else ""
        if r["status"] in ("ok", "failed"):
            n_pass = sum(bool(f["pass"]) for f in r["figures"])
            verdict = f"{n_pass} of {len(r['figures'])} figures meet their targets"
        else:
            verdict = r["status"] + (f": {r['reason']}" if r.get("reason") else "")
        print(f"bench [{k}/{len(names)}] {name}: {verdict}{took}", file=sys.stderr, flush=True)
    print("\n".join(summary_table(results)))
    if json_path is not None:
        write_json(json_path, {"visnav_lab_version": __version__, "python": platform.python_version(),
                               "machine": platform.machine(), "cpus": os.cpu_count(), "suites": results})
        print(f"json: {json_path}")
    bad = any(r["status"] in ("failed", "error") for r in results.values())
    return EXIT_TARGET_MISSED if bad else 0
