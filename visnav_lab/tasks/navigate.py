"""``visnav-lab navigate``: run an estimator on a case, score it against the truth and the bound.

Inputs are all read and checked before anything runs (one VisnavError naming file, line and
key); the estimator is imported lazily from ``ESTIMATORS`` so one not built yet is a clear
error; an estimator's ValueError becomes one line naming the target file.  Outputs: the
estimates CSV, ``<stem>.json`` beside it (summary, and with a truth: errors over all epochs and
after ``settle_s``, per axis rms/max/mean, the fraction within 3 of the estimate's own sigma,
the single-frame Cramer-Rao bound) and ``<stem>.html`` (Fig. 7's four panels).  Without ``out`` the
estimates go to ``<estimator>.csv`` beside the measurements, so runs of different estimators on one case
keep their own CSV, JSON and report.  Every file is rendered first and written by temp file + rename.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from visnav_lab import __version__
from visnav_lab.case import (
    MEAS_NAME,
    PSD_NAME,
    TARGET_NAME,
    TRUTH_NAME,
    beside,
    check_in_front,
    read_measurements,
    read_target,
    read_truth,
    write_estimates,
)
from visnav_lab.errors import VisnavError
from visnav_lab.files import sha256_of
from visnav_lab.nav.types import Estimates, Measurements, State, Target, Trajectory
from visnav_lab.report.nav_report import summary_line  # noqa: F401  (the terminal line; re-exported)

ESTIMATORS: dict[str, str] = {
    "glsdc": "visnav_lab.nav.pose:estimate",
    "observer": "visnav_lab.nav.observer:estimate",
    "mekf": "visnav_lab.nav.mekf:estimate",
}
INITIAL = "visnav_lab.nav.initial"
INIT_CHOICES = ("glsdc", "truth+paper")
DEFAULT_SETTLE_S = {"glsdc": 0.0}
FILTER_SETTLE_S = 300.0
"""Default settling time of the filters (observer, mekf); a single-frame solver needs none."""
TRUTH_MATCH_S = 1e-6
MIN_BEACONS = 4


def default_settle_s(estimator: str) -> float:
    return DEFAULT_SETTLE_S.get(estimator, FILTER_SETTLE_S)


# -- progress ----------------------------------------------------------------------------------

class ProgressBar:
    """``(done, total)`` callback drawing a bar on a terminal; a line every 10 % otherwise."""

    def __init__(self, label: str, stream: TextIO | None = None, min_interval_s: float = 0.1) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.min_interval_s = min_interval_s
        self._last = -1e9
        self._last_decile = -1
        self._t0 = time.monotonic()

    def __call__(self, done: int, total: int) -> None:
        total = max(int(total), 1)
        done = min(max(int(done), 0), total)
        now = time.monotonic()
        if self.tty:
            if done < total and now - self._last < self.min_interval_s:
                return
            width = 30
            bar = "#" * int(width * done / total)
            self.stream.write(f"\r{self.label}: [{bar:<{width}}] {done}/{total} ({now - self._t0:.1f} s)")
            if done == total:
                self.stream.write("\n")
            self.stream.flush()
        else:
            decile = int(10 * done / total)
            if decile > self._last_decile:
                self._last_decile = decile
                print(f"{self.label}: {done}/{total} ({100 * done / total:.0f}%)", file=self.stream, flush=True)
        self._last = now


# -- estimators --------------------------------------------------------------------------------

def load_estimator(name: str) -> Callable[..., Estimates]:
    """The ``estimate`` function of a registered estimator, imported now (VisnavError if absent)."""
    if name not in ESTIMATORS:
        raise VisnavError(f"--estimator {name!r}: unknown (valid: {', '.join(ESTIMATORS)})")
    module_name, _, func = ESTIMATORS[name].partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and module_name.startswith(exc.name):
            raise VisnavError(f"--estimator {name}: {module_name} is not built in this version of visnav-lab "
                              f"({__version__})") from None
        raise
    try:
        return getattr(module, func)
    except AttributeError:
        raise VisnavError(f"--estimator {name}: {module_name} has no {func}()") from None


FRAME_FREE = ("glsdc",)
"""Estimators that solve every epoch on its own in the master frame: the master's attitude does not enter."""


def handles_master_attitude(name: str) -> bool:
    """Whether estimator ``name`` uses ``Measurements.q_master`` (module flag ``HANDLES_MASTER_ATTITUDE``), or
    needs none (single frame)."""
    if name in FRAME_FREE:
        return True
    module_name = ESTIMATORS[name].partition(":")[0]
    return bool(getattr(importlib.import_module(module_name), "HANDLES_MASTER_ATTITUDE", False))


def check_master_frame(name: str, meas: Measurements, where: str) -> None:
    """VisnavError when the measurements' master frame is not LVLH and the estimator assumes it is: its eq. 14
    would run in a turning frame (a wrong answer, not an error, otherwise)."""
    if meas.q_master is None or handles_master_attitude(name):
        return
    ok = [n for n in ESTIMATORS if handles_master_attitude(n)]
    raise VisnavError(f"{where}: the master frame is not its LVLH frame (the measurements carry the master's "
                      f"attitude), and --estimator {name} assumes it is; use one that handles it: {', '.join(ok)}")


def _initial_module() -> Any:
    try:
        return importlib.import_module(INITIAL)
    except ModuleNotFoundError as exc:
        if exc.name and INITIAL.startswith(exc.name):
            return None
        raise


def initial_state(init: str, estimator: str, target: Target, meas: Measurements, truth: Trajectory | None,
                  seed: int, notes: list[str]) -> State | None:
    """The estimator's start: None for glsdc (single frame); else ``visnav_lab.nav.initial``'s."""
    if init not in INIT_CHOICES:
        raise VisnavError(f"--init {init!r}: unknown (valid: {', '.join(INIT_CHOICES)})")
    if init == "truth+paper" and truth is None:
        raise VisnavError("--init truth+paper needs a truth file (truth.csv beside the measurements, or --truth)")
    if estimator == "glsdc":
        if init == "truth+paper":
            notes.append("--init truth+paper ignored: glsdc solves every epoch on its own")
        return None
    module = _initial_module()
    if init == "truth+paper":
        if module is None or not hasattr(module, "paper_initial_state"):
            raise VisnavError(f"--init truth+paper: {INITIAL}.paper_initial_state is not built in this version")
        k = _truth_index(truth, np.asarray(meas.t_s[:1]))[0]
        if k < 0:
            raise VisnavError(f"--init truth+paper: the truth has no row at the first epoch t_s = {meas.t_s[0]!r}")
        return module.paper_initial_state(truth.state(int(k)), seed)
    if module is None or not hasattr(module, "glsdc_initial_state"):
        notes.append(f"{INITIAL}.glsdc_initial_state is not built: the estimator starts by itself")
        return None
    try:
        return module.glsdc_initial_state(target, meas)
    except ValueError as exc:
        raise VisnavError(f"--init glsdc: {exc}") from None


# -- statistics against the truth ----------------------------------------------------------------

def _truth_index(truth: Trajectory, t: np.ndarray) -> np.ndarray:
    """Row of the truth at each time (within 1 us), -1 where the truth has none."""
    tt = np.asarray(truth.t_s, float)
    k = np.clip(np.searchsorted(tt, t), 0, len(tt) - 1)
    km = np.clip(k - 1, 0, len(tt) - 1)
    k = np.where(np.abs(tt[km] - t) < np.abs(tt[k] - t), km, k)
    return np.where(np.abs(tt[k] - t) <= TRUTH_MATCH_S, k, -1)




@dataclass
class Errors:
    """Errors of the estimates against the truth at the epochs the truth has (NaN where not solved)."""

    t_s: np.ndarray
    attitude_deg: np.ndarray  # (K, 3) rotation vector of C_est C_true^T, master axes
    position_m: np.ndarray
    velocity_mps: np.ndarray
    rate_radps: np.ndarray
    sigma: dict[str, np.ndarray]  # the estimates' one-sigma per quantity (K, 3)
    crb_attitude_deg: np.ndarray  # (K, 3) single-frame bound at the true pose
    crb_position_m: np.ndarray
    n_without_truth: int = 0


QUANTITIES = ("attitude_deg", "rate_radps", "position_m", "velocity_mps")
SIGMA_OF = {"attitude_deg": "sig_att_deg", "position_m": "sig_p_m", "velocity_mps": "sig_v_mps",
            "rate_radps": "sig_w_radps"}


def state_errors(est: Estimates, truth: Trajectory) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(k (K,): the truth's row at each estimate epoch, -1 where it has none; {quantity: (n, 3) estimate - truth
    at the n epochs with a row}) for the QUANTITIES; the attitude error is the rotation vector of C_est C_true^T
    in degrees, NaN where not solved."""
    from visnav_lab.nav.rotations import attitude_error

    k = _truth_index(truth, np.asarray(est.t_s, float))
    have = k >= 0
    kk = k[have]
    q_est = np.asarray(est.q, float)[have]
    solved = np.all(np.isfinite(q_est), axis=1)
    att = np.full((len(kk), 3), np.nan)
    if solved.any():
        att[solved] = np.degrees(attitude_error(q_est[solved], np.asarray(truth.q)[kk][solved]))
    return k, {
        "attitude_deg": att,
        "position_m": np.asarray(est.p_m, float)[have] - np.asarray(truth.p_m)[kk],
        "velocity_mps": np.asarray(est.v_mps, float)[have] - np.asarray(truth.v_mps)[kk],
        "rate_radps": np.asarray(est.w_radps, float)[have] - np.asarray(truth.w_radps)[kk],
    }


def errors_against_truth(target: Target, meas: Measurements, est: Estimates, truth: Trajectory) -> Errors:
    """Per-epoch errors of ``est`` (:func:`state_errors`) and the single-frame CRB at the true pose with the
    beacons seen."""
    from visnav_lab.nav.bounds import crb, sigma_attitude_deg, sigma_position_m

    t = np.asarray(est.t_s, float)
    k, err = state_errors(est, truth)
    have = k >= 0
    kk = k[have]
    # the bound: at the true pose, with the beacons measured at that epoch (meas epochs = estimate epochs)
    km = np.clip(np.searchsorted(np.asarray(meas.t_s, float), t[have]), 0, len(meas.t_s) - 1)
    same = np.abs(np.asarray(meas.t_s, float)[km] - t[have]) <= TRUTH_MATCH_S
    visible = np.asarray(meas.visible)[km] & same[:, None]
    P = crb(np.asarray(truth.q)[kk], np.asarray(truth.p_m)[kk], target.beacons_m, target.sensor, mask=visible)
    return Errors(
        t_s=t[have],
        **err,
        sigma={q: np.asarray(getattr(est, SIGMA_OF[q]), float)[have] for q in QUANTITIES},
        crb_attitude_deg=sigma_attitude_deg(P),
        crb_position_m=sigma_position_m(P),
        n_without_truth=int((~have).sum()),
    )


def _axis_stats(e: np.ndarray, sig: np.ndarray) -> dict[str, Any]:
    ok = np.all(np.isfinite(e), axis=1)
    n = int(ok.sum())
    if n == 0:
        return {"n": 0}
    e = e[ok]
    out: dict[str, Any] = {
        "n": n,
        "rms": np.sqrt(np.mean(e**2, axis=0)).tolist(),
        "max_abs": np.max(np.abs(e), axis=0).tolist(),
        "mean": np.mean(e, axis=0).tolist(),
    }
    s = sig[ok]
    has_sigma = np.all(np.isfinite(s) & (s > 0), axis=1)
    if has_sigma.any():
        z = e[has_sigma] / s[has_sigma]
        out["within_3sigma"] = np.mean(np.abs(z) <= 3, axis=0).tolist()
        out["rms_over_sigma"] = np.sqrt(np.mean(z**2, axis=0)).tolist()
    return out


def _median(a: np.ndarray) -> list[float] | None:
    ok = np.all(np.isfinite(a), axis=1)
    return np.median(a[ok], axis=0).tolist() if ok.any() else None


def error_statistics(err: Errors, settle_s: float) -> dict[str, Any]:
    """JSON-ready statistics: all epochs and settled (t >= t0 + settle_s), per quantity and axis."""
    t0 = float(err.t_s[0]) if len(err.t_s) else 0.0
    settled = err.t_s >= t0 + settle_s
    out: dict[str, Any] = {"settle_s": settle_s, "n_epochs_with_truth": len(err.t_s),
                           "n_epochs_without_truth": err.n_without_truth, "axes": "master x, y, z"}
    for name, mask in (("all", np.ones(len(err.t_s), bool)), ("settled", settled)):
        block: dict[str, Any] = {"n_epochs": int(mask.sum())}
        for q in QUANTITIES:
            e = getattr(err, q)[mask]
            block[q] = _axis_stats(e, err.sigma[q][mask]) if np.isfinite(e).any() else {"n": 0, "note": "not estimated"}
        block["crb_median"] = {"attitude_deg": _median(err.crb_attitude_deg[mask]),
                               "position_m": _median(err.crb_position_m[mask])}
        ratio: dict[str, Any] = {}
        for q, bound in (("attitude_deg", err.crb_attitude_deg[mask]), ("position_m", err.crb_position_m[mask])):
            e = getattr(err, q)[mask]
            ok = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(bound), axis=1)
            if ok.any():
                ratio[q] = (np.sqrt(np.mean(e[ok] ** 2, axis=0)) / np.sqrt(np.mean(bound[ok] ** 2, axis=0))).tolist()
        block["rms_over_crb"] = ratio
        out[name] = block
    return out


def summary(est: Estimates) -> dict[str, Any]:
    """Epochs solved, why the others were not, median one-sigma of what was estimated."""
    status = np.asarray(est.status).astype(str)
    reasons: dict[str, int] = {}
    for s in status[status != "ok"]:
        why = s.split(":")[0]  # "residual too large: chi2 = ..." counts as one reason
        reasons[why] = reasons.get(why, 0) + 1
    med = {}
    ok = status == "ok"
    for q, attr in SIGMA_OF.items():
        v = np.asarray(getattr(est, attr), float)[ok]
        good = np.all(np.isfinite(v), axis=1)
        med[q] = np.median(v[good], axis=0).tolist() if good.any() else None
    return {"estimator": est.estimator, "n_epochs": len(status), "n_solved": int(ok.sum()),
            "not_solved": reasons, "median_sigma": med, "events": list(est.events)}


def check_solvable(target: Target, meas: Measurements, target_path: Path, meas_path: Path) -> None:
    """A single-frame pose needs >= 4 beacons: in the target, and at some epoch (VisnavError otherwise)."""
    n = len(target.beacon_ids)
    if n < MIN_BEACONS:
        text = target_path.read_text(encoding="utf-8").splitlines()
        line = next((k for k, t in enumerate(text, start=1) if t.strip().startswith("[[beacons]]")), None)
        where = f"{target_path}:{line}" if line else str(target_path)
        raise VisnavError(f"{where}: [[beacons]]: {n} beacon(s); a single-frame pose needs >= {MIN_BEACONS}")
    most = int(np.max(meas.n_visible)) if len(meas.t_s) else 0
    if most < MIN_BEACONS:
        raise VisnavError(f"{meas_path}: column 'beacon': no epoch has {MIN_BEACONS} or more beacons "
                          f"(at most {most}); a single-frame pose needs >= {MIN_BEACONS}")


# -- the task ----------------------------------------------------------------------------------

@dataclass
class NavigateOptions:
    estimator: str = "glsdc"
    out: str | Path | None = None  # default: <estimator>.csv beside the measurements (default_out)
    init: str = "glsdc"
    cal: str | Path | None = None
    truth: str | Path | None = None
    settle_s: float | None = None
    seed: int = 0
    report: str | Path | None = None  # default: <out stem>.html beside the CSV (default_report)
    command: list[str] = field(default_factory=list)  # the command line, for the report's provenance


@dataclass
class NavigateResult:
    estimates: Estimates
    summary: dict[str, Any]
    statistics: dict[str, Any] | None
    paths: dict[str, Path]
    notes: list[str]


def case_paths(meas: str | Path, target: str | Path | None, cal: str | Path | None) -> tuple[Path, Path]:
    """(measurements, target) of a case given as files or as a folder.

    A folder holds meas.csv (meas_psd.csv instead, with --cal, when it is there) and target.toml; without
    --target the target.toml beside the measurements is used.
    """
    meas_path = Path(meas)
    if meas_path.is_dir():
        psd = meas_path / PSD_NAME
        meas_path = psd if cal is not None and psd.is_file() else meas_path / MEAS_NAME
        if not meas_path.is_file():
            raise VisnavError(f"{meas}: a case folder needs {MEAS_NAME} (not found in it)")
    if target is None:
        found = beside(meas_path, TARGET_NAME)
        if found is None:
            raise VisnavError(f"{meas_path}: no --target given and no {TARGET_NAME} beside it")
        return meas_path, found
    return meas_path, Path(target)


def default_out(meas_path: Path, estimator: str) -> Path:
    """``<estimator>.csv`` in the folder of the measurements (the case folder)."""
    return meas_path.parent / f"{estimator}.csv"


def default_report(out: Path) -> Path:
    """``<EST stem>.html`` beside EST.csv and EST.json: one report per estimates file, none clobbered."""
    return out.with_suffix(".html")


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return a.samefile(b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def check_output_paths(outputs: Mapping[str, Path], inputs: Mapping[str, Path | None]) -> None:
    """VisnavError before anything is read or written when an output is an input, another output, or a folder."""
    named = list(outputs.items())
    for i, (what, o) in enumerate(named):
        if o.is_dir():
            raise VisnavError(f"{o}: {what} is a folder; give a file path")
        if o.parent.exists() and not o.parent.is_dir():
            raise VisnavError(f"{o}: {what}: {o.parent} is not a folder")
        for kind, src in inputs.items():
            if src is not None and _same_file(o, Path(src)):
                raise VisnavError(f"{o}: {what} would overwrite {kind} ({src}); choose another output path")
        for other, o2 in named[:i]:
            if _same_file(o, o2):
                raise VisnavError(f"{o}: {what} is also {other}; choose another output path")


def write_outputs(files: list[tuple[Path, Callable[[Path], Any]]]) -> None:
    """Write every output to a temporary name beside it, then rename them all: nothing half-written.

    ``files``: (final path, write(temp path)). A failure is one VisnavError naming the final path; the
    temporary files (and folders made here) are removed.
    """
    from visnav_lab.files import atomic_write

    made: list[Path] = []
    for folder in dict.fromkeys(p.parent for p, _ in files):
        missing = [a for a in (folder, *folder.parents) if not a.exists()]
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise VisnavError(f"{folder}: cannot create the output folder: {exc.strerror}") from None
        made += missing
    try:
        with contextlib.ExitStack() as stack:  # every file written before any is renamed into place
            for final, write in files:
                write(stack.enter_context(atomic_write(final)))
    finally:
        if any(not p.exists() for p, _ in files):
            for folder in made:  # innermost first
                with contextlib.suppress(OSError):
                    folder.rmdir()


def navigate(meas_path: str | Path, target_path: str | Path | None, opts: NavigateOptions,
             progress: Callable[[int, int], None] | None = None) -> NavigateResult:
    """Read the case (files, or a folder as ``meas_path``), run the estimator, write the estimates, their
    statistics and the report (all or nothing)."""
    meas_path, target_path = case_paths(meas_path, target_path, opts.cal)
    notes: list[str] = []
    if opts.out is None:
        out = default_out(meas_path, opts.estimator)
        notes.append(f"no --out given: estimates to {out}")
    else:
        out = Path(opts.out)
    if out.suffix.lower() != ".csv":
        raise VisnavError(f"--out {out}: the estimates file must end in .csv")
    if out.exists() and out.is_dir():
        raise VisnavError(f"--out {out}: is a directory, expected the estimates CSV")
    if out.resolve().parent.exists() and not out.resolve().parent.is_dir():
        raise VisnavError(f"--out {out}: {out.parent} is not a folder")
    truth_path = Path(opts.truth) if opts.truth is not None else beside(meas_path, TRUTH_NAME)
    report_path = Path(opts.report) if opts.report is not None else default_report(out)
    json_path = out.with_suffix(".json")
    for given, what in ((meas_path, "the measurements"), (target_path, "the target"),
                        (opts.cal, "the calibration"), (truth_path, "the truth"), (opts.report, "the report")):
        if given is not None and Path(given).resolve() == out.resolve():
            raise VisnavError(f"--out {out}: is {what}; choose another estimates file")
    check_output_paths({"the estimates JSON": json_path, "the report": report_path},
                       {"the measurements": meas_path, "the target": target_path,
                        "the calibration": Path(opts.cal) if opts.cal is not None else None,
                        "the truth": truth_path, "the estimates CSV": out})
    if opts.init not in INIT_CHOICES:
        raise VisnavError(f"--init {opts.init!r}: unknown (valid: {', '.join(INIT_CHOICES)})")
    settle = default_settle_s(opts.estimator) if opts.settle_s is None else float(opts.settle_s)
    if not np.isfinite(settle) or settle < 0:
        raise VisnavError(f"--settle {opts.settle_s}: must be >= 0 seconds")
    target = read_target(target_path)
    lines: dict[tuple[int, int], int] = {}
    meas = read_measurements(meas_path, target, opts.cal, notes=notes, lines=lines)
    truth = read_truth(truth_path) if truth_path is not None else None
    if truth is not None:
        check_truth_overlap(truth, meas, truth_path, notes)
        check_in_front(target, meas, truth, str(meas_path), lines)
    if opts.estimator == "glsdc":
        check_solvable(target, meas, target_path, meas_path)
    estimate = load_estimator(opts.estimator)
    check_master_frame(opts.estimator, meas, str(meas_path))
    init = initial_state(opts.init, opts.estimator, target, meas, truth, opts.seed, notes)
    settings = dict(target.settings.get(opts.estimator, {}))
    try:
        est = estimate(target, meas, init=init, settings=settings, progress=progress)
    except ValueError as exc:
        raise VisnavError(f"{target_path}: {opts.estimator}: {exc}") from None
    if not est.estimator:
        est = _with_name(est, opts.estimator)
    summ = summary(est)
    stats = None
    err = None
    if truth is not None:
        err = errors_against_truth(target, meas, est, truth)
        stats = error_statistics(err, settle)
    inputs = {"measurements": meas_path, "target": target_path}
    if opts.cal is not None:
        inputs["calibration"] = Path(opts.cal)
    if truth_path is not None:
        inputs["truth"] = truth_path
    from visnav_lab.report.page import provenance

    prov = provenance(opts.command or None, inputs, {"estimator": opts.estimator, "init": opts.init,
                                                     "settle_s": settle, "seed": opts.seed, "settings": settings})
    doc = {
        "command": "navigate",
        "software_version": __version__,
        "provenance": prov,
        "inputs": {k: {"path": str(p), "sha256": sha256_of(p)} for k, p in inputs.items()},
        "estimates": str(out),
        "init": opts.init if opts.estimator != "glsdc" else None,
        "settings": settings,
        "summary": summ,
        "statistics": stats,
        "notes": notes,
    }
    from visnav_lab.report.nav_report import navigate_page

    page = navigate_page(est, err, doc)
    text = json.dumps(json_safe(doc), indent=2, allow_nan=False) + "\n"
    write_outputs([(out, lambda tmp: write_estimates(tmp, est)),
                   (json_path, lambda tmp: tmp.write_text(text, encoding="utf-8")),
                   (report_path, lambda tmp: tmp.write_text(page, encoding="utf-8"))])
    return NavigateResult(est, summ, stats, {"estimates": out, "json": json_path, "report": report_path}, notes)


def check_truth_overlap(truth: Trajectory, meas: Measurements, truth_path: Path, notes: list[str]) -> None:
    """VisnavError when the truth has no epoch of the measurements; a note counting the epochs without truth."""
    t = np.asarray(meas.t_s, float)
    have = _truth_index(truth, t) >= 0
    if len(t) and not have.any():
        tt = np.asarray(truth.t_s, float)
        raise VisnavError(f"{truth_path}: no epoch of the truth ({len(tt)} rows, t_s {tt[0]:g}..{tt[-1]:g} s) matches "
                          f"a measurement epoch (t_s {t[0]:g}..{t[-1]:g} s, to {TRUTH_MATCH_S:g} s)")
    if not have.all():
        notes.append(f"{int((~have).sum())} of {len(t)} measurement epochs have no truth in {truth_path} "
                     "(not scored)")


def json_safe(value: Any) -> Any:
    """Plain JSON values: arrays as lists, numpy scalars as numbers, NaN/inf as null, paths as text."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        value = value.item()
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    return str(value)


def _with_name(est: Estimates, name: str) -> Estimates:
    from dataclasses import replace

    return replace(est, estimator=name)
