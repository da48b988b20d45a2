"""``visnav-lab fit`` and ``visnav-lab apply``."""

from __future__ import annotations

import argparse
import json
import sys

from visnav_lab.errors import VisnavError


def _orders(text: str) -> tuple[int, int]:
    try:
        lo, hi = (int(p) for p in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO:HI (e.g. 1:40), got {text!r}") from None
    if not 0 <= lo <= hi:
        raise argparse.ArgumentTypeError(f"expected 0 <= LO <= HI (e.g. 1:40), got {text!r}")
    return lo, hi


def _order(text: str) -> int | None:
    if text == "auto":
        return None
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto' or an integer, got {text!r}") from None


def _roughness(text: str) -> float | None:
    if text == "auto":
        return None
    if text == "off":
        return 0.0
    try:
        mu = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto', 'off' or a number >= 0, got {text!r}") from None
    if not mu >= 0:
        raise argparse.ArgumentTypeError(f"expected 'auto', 'off' or a number >= 0, got {text!r}")
    return mu


class _WeightsHelp(str):
    """The --weights help with the fit's real default (``calib.fit.DEFAULT_WEIGHTS``), read only when the
    help is printed, so building the parser imports no numpy."""

    def __mod__(self, params: object) -> str:
        from visnav_lab.calib.fit import DEFAULT_WEIGHTS

        return f"{self} (default: {DEFAULT_WEIGHTS}; docs/calibration.md)"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fit", help="fit Chebyshev calibration tables to a session file")
    p.add_argument("session", help="session file (.h5) from 'visnav-lab import' or a sweep")
    p.add_argument("--out", help="result directory (default calib_results/<session stem>/)")
    p.add_argument("--orders", type=_orders, default=None, metavar="LO:HI",
                   help="orders to fit (default 1:40, capped at the highest order the points support; "
                        "an explicit range beyond that is an error)")
    p.add_argument("--order", type=_order, default=None, metavar="auto|N", help="order to use (default auto)")
    p.add_argument("--folds", type=int, default=5, help="cross-validation folds (default 5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fold assignment (default 0)")
    p.add_argument("--min-sum", type=float, default=None, help="light-level threshold (default: from the data)")
    p.add_argument("--outlier-k", type=float, default=None, help="outlier threshold in robust sigmas (0 = off)")
    p.add_argument("--ridge", type=float, default=None, help="relative Tikhonov level (default 1e-6)")
    p.add_argument("--roughness", type=_roughness, default=None, metavar="auto|off|MU",
                   help="roughness penalty weight (default auto: chosen per order by cross-validation; "
                        "off: none; docs/calibration.md)")
    p.add_argument("--weights", choices=("none", "samples", "light"), default=None,
                   help=_WeightsHelp("point weights"))
    p.add_argument("--self-calibrate", action="store_true",
                   help="also estimate the rig parameters (beacon, gimbal zeros, mounting, focal length): rig_estimate.json")
    p.add_argument("--ignore-free-space", action="store_true",
                   help="write the result even when the free disk space looks too small (warns)")
    p.add_argument("--quiet", action="store_true", help="no progress messages (the order-cap note is still said)")
    p.set_defaults(func=run_fit)

    a = sub.add_parser("apply", help="turn voltages into focal-plane points and lines of sight")
    a.add_argument("calibration", help="calibration.h5 from 'visnav-lab fit'")
    a.add_argument("input", help="CSV with columns vx, vy (other columns pass through)")
    a.add_argument("--out", required=True, help="output CSV")
    a.add_argument("--extrapolate", action="store_true", help="also write values outside the fitted domain")
    a.set_defaults(func=run_apply)


def run_fit(args: argparse.Namespace) -> int:
    from visnav_lab.calib.fit import FitOptions
    from visnav_lab.report.page import command_line
    from visnav_lab.tasks.fit import fit_session

    opts = FitOptions.for_orders(args.orders, order=args.order, folds=args.folds, seed=args.seed,
                                 min_sum=args.min_sum)
    if args.outlier_k is not None:
        opts = FitOptions(**{**opts.__dict__, "outlier_k": args.outlier_k})
    if args.roughness is not None:
        opts = FitOptions(**{**opts.__dict__, "roughness": args.roughness})
    if args.weights is not None:
        opts = FitOptions(**{**opts.__dict__, "weights": args.weights})
    if args.ridge is not None:
        if args.ridge < 0:
            raise VisnavError(f"--ridge {args.ridge}: must be >= 0")
        opts = FitOptions(**{**opts.__dict__, "ridge_rel": args.ridge})
    progress = None if args.quiet else (lambda msg: print(f"fit: {msg}", file=sys.stderr, flush=True))
    result, out = fit_session(args.session, args.out, opts, progress, self_calibrate=args.self_calibrate,
                              command=command_line(getattr(args, "argv", None)),
                              ignore_free_space=args.ignore_free_space)
    print("\n".join(describe_fit(result, out)))
    return 0


def describe_fit(result, out) -> list[str]:
    """The few lines a person reads after a fit: points used, chosen order, errors, report (stdout; the
    order-cap note went to stderr, once)."""
    from visnav_lab.report.statistics import fmt_count, um

    stats = result.stats_of()
    sel = result.selection
    dropped = ", ".join(f"{fmt_count(v)} {k.replace('_', ' ')}" for k, v in sel.dropped.items() if v)
    lines = [f"used {fmt_count(sel.keep.sum())} of {fmt_count(result.n_points_total)} points"
             + (f" (dropped: {dropped})" if dropped else "")]
    lines += [
        f"chosen order {result.chosen_order}: fit std x {um(stats.fit_std_x_m)} um, "
        f"fit std y {um(stats.fit_std_y_m)} um; CV RMS x {um(stats.cv_rms_x_m)} um, "
        f"CV RMS y {um(stats.cv_rms_y_m)} um",
        f"report: {out / 'report.html'} (one file, figures embedded)",
    ]
    if result.options.order is not None:  # a forced order: say plainly whether it is usable
        ok, verdict = result.order_verdict()
        lines.insert(2, ("" if ok else "warning: ") + verdict)
    if result.weights_note:  # the asked weights fell back to none: one line says so
        lines.insert(1, f"warning: weights none: {result.weights_note} (the fit is unweighted)")
    estimate = out / "rig_estimate.json"
    if estimate.exists():
        lines += describe_rig_estimate(json.loads(estimate.read_text(encoding="utf-8")))
        lines.append(f"rig estimate: {estimate}")
    return lines


def describe_rig_estimate(doc: dict) -> list[str]:
    """What ``--self-calibrate`` determined, in the words ``visnav-lab plan`` uses for a design."""
    from visnav_lab.report.statistics import SELFCAL_HO_RMS, fmt_count, um

    observable, unobservable = doc.get("observable", []), doc.get("unobservable", [])
    lines = ["self-calibration: this session determines " + (", ".join(observable) or "no rig parameter")]
    ho = doc.get("holdout") or {}
    if "rms_surveyed_rig_m" in ho:
        lines.append(f"  {SELFCAL_HO_RMS} ({fmt_count(ho.get('n_holdout'))} points): "
                     f"{um(ho['rms_surveyed_rig_m'])} um with the surveyed rig, "
                     f"{um(ho.get('rms_estimated_rig_m'))} um with the estimated rig")
    if unobservable:
        lines.append("  not determined (the calibration function absorbs them; they keep their surveyed values): "
                     + ", ".join(unobservable))
    if not observable:
        lines.append("  warning: this design determines nothing; a sweep with several beacons or yaws does "
                     "(check a rig with 'visnav-lab plan', docs/self-calibration.md)")
    return lines


def run_apply(args: argparse.Namespace) -> int:
    from visnav_lab.tasks.apply import apply_csv

    n, inside = apply_csv(args.calibration, args.input, args.out, extrapolate=args.extrapolate)
    print(f"wrote {args.out}: {n} rows, {inside} in the fitted domain, {n - inside} outside")
    return 0
