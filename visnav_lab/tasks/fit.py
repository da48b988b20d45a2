"""``visnav-lab fit``: a session file in, a result directory out, all or nothing.

``fit_session`` reads the session, fits, and writes ``calibration.h5`` plus
the report files into a temporary directory beside ``out_dir`` that is renamed
into place only when everything is written: a failure leaves ``out_dir`` as
it was (absent, or the previous results).
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from typing import Any, Callable

from visnav_lab.calib.basis import n_coeffs
from visnav_lab.calib.fit import CalibrationData, FitOptions, FitResult, Progress, fit_calibration
from visnav_lab.calib.model import save_calibration
from visnav_lab.errors import VisnavError
from visnav_lab.files import check_result_dir, ensure_free_space, is_disk_full, replace_dir, sha256_of, temp_beside
from visnav_lab.session import read_session

COMPARE_SUFFIX = "-compare"  # compare's default result directory is the fit's sibling NAME-compare/


def default_out_dir(session_path: Path) -> Path:
    return Path("calib_results") / session_path.stem


SESSION_ATTRS = ("created_utc", "source", "status", "format_version", "software_version", "rig_sha256", "plan_sha256",
                 "operator", "sample_id", "sensor_id", "notes", "note", "replay_of", "replay_of_sha256")


def session_provenance(session, command: list[str] | None, options: dict[str, Any],
                       inputs: dict[str, Path] | None = None) -> dict[str, Any]:
    """The provenance block of a report made from ``session``: its path and SHA-256 (and those of the
    other ``inputs``), the instruments it was recorded with, what it says about itself (source, operator,
    notes), the command and the options."""
    from visnav_lab.report.page import provenance

    attrs = session.attrs
    try:
        devices = json.loads(attrs.get("devices", "") or "{}")
    except (TypeError, ValueError):
        devices = {"devices": str(attrs.get("devices"))}
    about = {f"session {k}": attrs[k] for k in SESSION_ATTRS if attrs.get(k) not in (None, "")}
    g = session.rig.geometry
    rig = {"rig focal_length_m": g.focal_length_m, "rig beacons_m": [list(b) for b in g.beacons_m],
           "rig sensor_m": list(g.sensor_m), "rig lever_m": list(g.lever_m), "rig bias_m": list(g.bias_m)}
    return provenance(command, {"session": session.path, **(inputs or {})}, {**about, **rig, **options}, devices)


def write_calibration(path: Path, result: FitResult, session_path: Path, rig_text: str,
                      report: dict[str, Any]) -> Path:
    """calibration.h5 of ``result``; ``report`` is its order report (``order_report``)."""
    return save_calibration(
        path,
        models=result.coefficients,
        chosen_order=result.chosen_order,
        normalisation=result.normalisation,
        focal_length_m=result.focal_length_m,
        domain_hull=result.domain_hull,
        domain=result.model().domain,  # the result's own (built once per fit; the report's plots reuse it)
        attrs={
            "source_session": str(session_path.resolve()),
            "source_sha256": sha256_of(session_path),
            "rig_toml": rig_text,
            "ridge_rel": result.options.ridge_rel,
            "ridge": result.ridge,
            "auto_rule": result.auto_rule,
            "weights": result.weights_used,
            **({"weights_note": result.weights_note} if result.weights_note else {}),
            "remedy": remedy_doc(result),
            "selection": result.selection.summary(),
            "statistics": report,
        },
    )


def remedy_doc(result: FitResult) -> dict[str, Any]:
    """calibration.h5's ``remedy`` attribute (JSON): the roughness penalty chosen per order by
    cross-validation (docs/calibration.md), its effective degrees of freedom, the CV RMS without it and
    the standard error the one-standard-error rule used; and the forced order's verdict."""
    doc: dict[str, Any] = {
        "penalty": "spectral roughness: mu^2 (sum w) sum_pq ((p^2 + q^2) / 100)^3 a_pq^2",
        "orders": [{"order": s.order, "roughness": s.roughness, "effective_dof": s.effective_dof,
                    "cv_rms_plain_x_m": s.cv_rms_plain_x_m, "cv_rms_plain_y_m": s.cv_rms_plain_y_m,
                    "cv_se_m": s.cv_se_m} for s in result.stats],
        "cv_not_scored": dict(result.cv_not_scored),
    }
    if result.options.order is not None:
        ok, verdict = result.order_verdict()
        doc["forced_order"] = {"order": result.chosen_order, "usable": ok, "verdict": verdict}
    return doc


FIGURE_BYTES = 1_500_000  # the three PNGs of a paper-sized fit (about 0.6 MB), and report.html embedding them


def orders_bytes(orders: list[int] | range) -> int:
    """About how many bytes a fit result of ``orders`` takes: every order's tables (and their CSV/JSON
    rows) plus the figures, which report.html embeds once more."""
    tables = sum(n_coeffs(o) for o in orders) * 2 * 8 * 3
    return int(tables + 2 * FIGURE_BYTES + 200 * len(orders) + 64_000)


def result_bytes(result: FitResult) -> int:
    """About how many bytes the result directory of ``result`` takes."""
    return orders_bytes(result.orders)


def _shown_parent(shown: Path) -> str:
    return str(shown.parent) if str(shown.parent) not in ("", ".") else "the current folder"


def prepare_result_dir(out: Path, shown: str | Path, needed_bytes: int, what: str, *,
                       override: bool = False) -> Path:
    """Before any long work: make sure ``out``'s folder exists, is writable and has room for
    ``needed_bytes``; return a new empty temporary directory beside ``out`` to write the result into
    (``replace_dir`` moves it into place).  Every error is one line naming ``shown``, the ``--out`` as
    the user wrote it (never the temporary name)."""
    shown = Path(shown)
    here = out.parent
    while not here.exists() and here != here.parent:
        here = here.parent
    if not here.is_dir():
        raise VisnavError(f"{shown}: cannot create it: {here} is a file, not a folder; choose another --out")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise VisnavError(f"{shown}: cannot create its folder {_shown_parent(shown)} "
                          f"({exc.strerror or exc}); choose another --out") from None
    tmp = temp_beside(out)
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir()
        (tmp / ".write-test").write_bytes(b"")
        (tmp / ".write-test").unlink()
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise VisnavError(f"{shown}: cannot write in {_shown_parent(shown)} ({exc.strerror or exc}); "
                          "choose another --out") from None
    try:
        ensure_free_space(shown, needed_bytes, what, override=override)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return tmp


def finish_result_dir(tmp: Path, out: Path, shown: str | Path, write: Callable[[Path], object]) -> None:
    """``write(tmp)`` then move ``tmp`` to ``out``; on any failure remove ``tmp`` (``out`` stays as it
    was) and turn an OSError into one line naming ``shown``."""
    try:
        write(tmp)
        replace_dir(tmp, out)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if is_disk_full(exc):
            raise VisnavError(f"{shown}: the disk filled up while writing the result; nothing was changed "
                              "(free some space or choose another --out)") from None
        raise VisnavError(f"{shown}: writing the result failed ({exc.strerror or exc}); nothing was "
                          "changed") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def fit_options_doc(result: FitResult) -> dict[str, Any]:
    """``fit_options.json``: the options asked for, the order range actually fitted (and why), and the weights
    used (``weights`` "none" with a ``weights_note`` when the asked ones fell back: no sample variances)."""
    doc: dict[str, Any] = dict(result.options.__dict__)
    doc["orders_fitted"] = [result.orders[0], result.orders[-1]]
    doc["orders_note"] = result.orders_note
    doc["weights"] = result.weights_used
    if result.weights_note:  # the weights asked for fell back: why
        doc["weights_note"] = result.weights_note
    return doc


def fit_session(
    session_path: str | Path,
    out_dir: str | Path | None = None,
    options: FitOptions = FitOptions(),
    progress: Progress | None = None,
    *,
    self_calibrate: bool = False,
    command: list[str] | None = None,
    ignore_free_space: bool = False,
) -> tuple[FitResult, Path]:
    """``visnav-lab fit``: session -> result directory.  Returns the result and the directory.

    ``self_calibrate`` also estimates the uncertain rig parameters jointly with
    the calibration (visnav_lab/selfcal) and writes ``rig_estimate.json``.
    ``command`` is the command line recorded in the report's provenance.
    When the default order range was capped at what the data support and no
    ``progress`` is given, the note goes to stderr (the cap is always said, on
    stderr only).  The output folder is checked (created, writable, room for
    the result, or ``ignore_free_space``) before the fit starts.
    """
    from visnav_lab.report.write import write_fit_outputs

    src = Path(session_path)
    session = read_session(src)
    shown = Path(out_dir) if out_dir is not None else default_out_dir(src)
    out = check_result_dir(shown, "calibration.h5")
    lo, hi = options.orders
    tmp = prepare_result_dir(out, shown, orders_bytes(range(lo, max(lo, hi) + 1)), "the fit result",
                             override=ignore_free_space)
    try:
        data = CalibrationData.from_points(session.points, session.rig.geometry)
        try:
            result = fit_calibration(data, session.rig.geometry.focal_length_m, options, progress)
        except VisnavError as exc:
            raise VisnavError(f"{src}: {exc}") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if result.orders_note and progress is None:
        print(f"fit: note: {result.orders_note}", file=sys.stderr, flush=True)
    fit_options = fit_options_doc(result)
    prov = session_provenance(session, command, {f"fit {k}": v for k, v in fit_options.items()}
                              | {"fit self_calibrate": self_calibrate})

    from visnav_lab.report.order_report import order_report

    report = order_report(result, src.name)  # once: calibration.h5's statistics and the report files

    def write(tmp: Path) -> None:
        write_calibration(tmp / "calibration.h5", result, src, session.rig.text, report)
        rig_estimate = None
        if self_calibrate:
            from visnav_lab.selfcal import SelfCalOptions, estimate_rig, write_rig_estimate

            estimate = estimate_rig(session.points, session.rig, SelfCalOptions(seed=options.seed), progress)
            write_rig_estimate(tmp / "rig_estimate.json", estimate)
            rig_estimate = estimate.to_json()
        write_fit_outputs(tmp, result, src.name, prov, compare=compare_link(out, shown, src),
                          rig_estimate=rig_estimate, report=report)
        (tmp / "fit_options.json").write_text(json.dumps(fit_options, indent=2) + "\n")

    finish_result_dir(tmp, out, shown, write)
    return result, out


def compare_link(out: Path, shown: Path, session_path: Path) -> tuple[str, bool, str]:
    """The fit report's link to the compare report of the same session, ``NAME-compare/`` beside the
    fit's ``NAME/``: (relative href, whether it exists now, the command that writes it there, in the
    user's spelling of the paths)."""
    import shlex

    name = out.name + COMPARE_SUFFIX
    href = f"../{name}/compare.html"
    exists = (out.with_name(name) / "compare.html").is_file()
    cmd = shlex.join(["visnav-lab", "compare", str(session_path), "--out", str(shown.with_name(name)),
                      "--fit", str(shown)])
    return href, exists, cmd
