"""``report.html``: one self-contained page (figures embedded, inline CSS, no scripts).

Built with ``visnav_lab.report.page``: the provenance block (session path and
SHA-256, instruments, command, fit options), the paper's citation, and
relative links to the sibling files.  Statistic names are those of
``visnav_lab.report.statistics`` (docs/statistics.md).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from visnav_lab.calib.fit import FitResult
from visnav_lab.report import statistics as S
from visnav_lab.report.order_report import chosen_stats
from visnav_lab.report.page import Column, esc, figure_html, fmt_int, fmt_sig, html_page, provenance, table_html

UM = 1e6
PAPER_REFERENCE = {"order": 35, "std_x_um": 6.77, "std_y_um": 5.95}
T = S.tag
CAPTIONS = {  # name -> caption HTML (statistic names tagged)
    "fig2_points.png": "Fig. 2 - ideal focal-plane centroids (left) and measured PSD voltages (right).",
    "fig3_residuals.png": (f"Fig. 3 - residuals of the chosen order over the focal plane ({T(S.RESIDUAL)} as colour, "
                           f"{T(S.CELL_MEAN)} as arrows), and the x and y histograms with {T(S.FIT_STD_X)} "
                           f"and {T(S.FIT_STD_Y)}."),
    "fig4_order_error.png": (f"Fig. 4 - {T(S.FIT_STD_X)}, {T(S.FIT_STD_Y)}, {T(S.CV_RMS_X)} and {T(S.CV_RMS_Y)} "
                             f"versus order (left axis), with the design's {T(S.COND)} (right axis); grey: "
                             f"{T(S.CV_RMS_XY)} without the roughness penalty and with it (the remedy's effect)."),
}
DROP_REASONS = {
    "behind_lens": "behind the lens",
    "non_finite": "not finite",
    "saturated": "saturated",
    "dark": "dark (off the detector)",
    "outlier": "gross outlier",
}
MAX_LISTED_OUTLIERS = 50
SIG = 3  # significant figures of every error column


def _um(metres: float | None) -> str:
    return fmt_sig(None if metres is None else float(metres) * UM, SIG)


def rule_text(result: FitResult) -> str:
    """How the order was chosen, in the documented statistic names (HTML, names tagged)."""
    if result.options.order is not None:
        return "given by --order"
    best = min(result.stats, key=lambda t: t.cv_rms_m)
    root2 = 2**0.5
    return (f"auto, one standard error: the lowest order whose {T(S.CV_RMS_XY)} is within one standard error "
            f"over the {result.options.folds} folds ({_um(best.cv_se_m * root2)} µm) of the smallest "
            f"({_um(best.cv_rms_m * root2)} µm, order {best.order})")


def remedy_html(result: FitResult) -> str:
    """The chosen order's roughness remedy and, for a forced order, the verdict's detail (its decision is the
    summary's first line, ``verdict_banner``)."""
    s = result.stats_of()
    text = (f"roughness penalty at order {s.order}: &mu; = {fmt_sig(s.roughness, 3)} chosen by cross-validation "
            f"from {esc(', '.join(f'{m:g}' for m in result.options.roughness_grid))} (0 = none), "
            f"{fmt_sig(s.effective_dof, 3)} effective degrees of freedom per axis of {fmt_int(s.n_coeffs)}")
    if result.options.order is None:
        return f"<li>{text}</li>"
    _, _, detail = result.verdict_parts()
    return f"<li>{text}; --order {s.order}, the verdict's detail: {esc(detail)}</li>"


def verdict_banner(result: FitResult) -> str:
    """For a forced order, the verdict's decision where a reader sees it first (above the summary's list):
    the verdict's own words up to its detail (``FitResult.order_verdict``); empty for ``--order auto``."""
    if result.options.order is None:
        return ""
    ok, decision, _ = result.verdict_parts()
    look = ("border: 2px solid #a00; background: #fff4f4; padding: 0.5em 0.8em" if not ok else
            "border: 1px solid #d8dde8; background: #f4f6fa; padding: 0.5em 0.8em")  # page.py's .missing colours
    cls = "" if ok else ' class="warning"'
    return f'<p id="verdict"{cls} style="{look}"><b>--order {result.chosen_order}: {esc(decision)}</b></p>\n'


OTSU_RULE = re.compile(r"Otsu split of log10\(sum\): dark mean (\S+), lit mean (\S+), between-class share (\S+)")


def threshold_rule_html(rule: str) -> str:
    """The light-threshold rule of the selection, its class means as the documented statistics."""
    m = OTSU_RULE.fullmatch(rule)
    if not m:
        return esc(rule)
    dark, lit, share = m.groups()
    return (f"Otsu split of log10(sum): {T(S.DARK_MEAN)} {fmt_sig(float(dark), 3)}, {T(S.LIT_MEAN)} "
            f"{fmt_sig(float(lit), 3)}, between-class share {esc(share)}")


def _self_calibration(doc: Mapping[str, Any] | None) -> str:
    """The summary line of ``--self-calibrate``: what the design determined, in plan's words."""
    if doc is None:
        return ""
    observable, unobservable = doc.get("observable", []), doc.get("unobservable", [])
    if not observable:
        return ("<li class=\"warning\"><b>self-calibration: this session determines no rig parameter</b> "
                f"({esc(', '.join(unobservable))} keep their surveyed values); a sweep with several beacons or "
                "yaws does: check a rig with <code>visnav-lab plan</code> (rig_estimate.json)</li>")
    text = f"self-calibration: this session determines {esc(', '.join(observable))}"
    if unobservable:
        text += f"; not determined (the calibration function absorbs them): {esc(', '.join(unobservable))}"
    return f"<li>{text} (rig_estimate.json)</li>"


def _weights_fallback(result: FitResult) -> str:
    """The summary line when the asked weights fell back to none (``FitResult.weights_note``), else empty."""
    if not result.weights_note:
        return ""
    return f'<li class="warning"><b>weights: none ({esc(result.weights_note)}; the fit is unweighted)</b></li>\n'


def _summary(result: FitResult, report: dict[str, Any], rig_estimate: Mapping[str, Any] | None = None) -> str:
    sel = result.selection
    row = chosen_stats(report)
    dropped = "".join(
        f"<li>{esc(DROP_REASONS.get(k, k))}: {fmt_int(v)}</li>" for k, v in sel.dropped.items()
    )
    outliers = [int(i) for i in sel.outlier_index]
    listed = ", ".join(str(i) for i in outliers[:MAX_LISTED_OUTLIERS])
    if len(outliers) > MAX_LISTED_OUTLIERS:
        listed += f", ... ({len(outliers) - MAX_LISTED_OUTLIERS} more)"
    outlier_text = (
        f"{len(outliers)} (residual above {_um(sel.outlier_threshold_m)} µm; point indices {esc(listed)})"
        if outliers
        else f"none (threshold {_um(sel.outlier_threshold_m)} µm)"
    )
    ref = PAPER_REFERENCE
    lo, hi = result.orders[0], result.orders[-1]
    cap = f" &mdash; <b>{esc(result.orders_note)}</b>" if result.orders_note else ""
    std_xy = S.combined(row["fit_std_x_m"], row["fit_std_y_m"])
    cv_xy = S.combined(row["cv_rms_x_m"], row["cv_rms_y_m"])
    return f"""<h2>Summary</h2>
{verdict_banner(result)}<ul>
<li>points: {fmt_int(report['n_points_total'])} total, {fmt_int(report['n_points_used'])} used</li>
<li>dropped:<ul>{dropped}</ul></li>
<li>light threshold: sum &lt; {esc(fmt_sig(sel.sum_threshold, 4))} is dark ({threshold_rule_html(sel.threshold_rule)})</li>
<li>outliers: {outlier_text}</li>
<li>orders fitted: {lo} to {hi}{cap}</li>
<li>chosen order: <b>{report['chosen_order']}</b> ({fmt_int(row['n_coeffs'])} coefficients per axis;
 {rule_text(result)})</li>
{remedy_html(result)}
<li>chosen order, its statistics: {T(S.FIT_STD_X)} {_um(row['fit_std_x_m'])} µm, {T(S.FIT_STD_Y)}
 {_um(row['fit_std_y_m'])} µm, {T(S.FIT_STD_XY)} {_um(std_xy)} µm; {T(S.CV_RMS_X)} {_um(row['cv_rms_x_m'])} µm,
 {T(S.CV_RMS_Y)} {_um(row['cv_rms_y_m'])} µm, {T(S.CV_RMS_XY)} {_um(cv_xy)} µm</li>
<li>the paper (Alonso et al., see Reference below), order {ref['order']}: {T(S.FIT_STD_X)} {ref['std_x_um']} µm,
 {T(S.FIT_STD_Y)} {ref['std_y_um']} µm (in its words {S.paper_quote(S.FIT_STD_X, "the standard deviation of the x errors")}
 and {S.paper_quote(S.FIT_STD_Y, "of the y errors")})</li>
{_weights_fallback(result)}{_self_calibration(rig_estimate)}
</ul>
<p>Residual r = ideal minus calibrated focal-plane position, in µm. Statistic names as defined in
docs/statistics.md of visnav-lab: {T(S.FIT_STD_X)} / {T(S.FIT_STD_Y)} over the points used in the fit,
{T(S.CV_RMS_X)} / {T(S.CV_RMS_Y)} over the cross-validation folds ({result.options.folds} folds),
the xy columns combine x and y as sqrt(x&sup2; + y&sup2;).</p>"""


def _figures(out_dir: Path, png_names: Sequence[str]) -> str:
    parts = ["<h2>Figures</h2>"]
    for name in png_names:
        path = out_dir / name
        cap = CAPTIONS.get(name, esc(name))
        parts.append(figure_html(path if path.is_file() else None, re.sub(r"<[^>]+>", "", cap), name=name,
                                 caption_html=cap))
    return "\n".join(parts)


ORDER_COLUMNS: tuple[Column, ...] = (
    Column("order", "order", kind="int"),
    Column("n_coeffs", "coefficients per axis", kind="int"),
    Column("std_x", S.FIT_STD_X, "µm", sig=SIG),
    Column("std_y", S.FIT_STD_Y, "µm", sig=SIG),
    Column("std_xy", S.FIT_STD_XY, "µm", sig=SIG),
    Column("cv_x", S.CV_RMS_X, "µm", sig=SIG),
    Column("cv_y", S.CV_RMS_Y, "µm", sig=SIG),
    Column("cv_xy", S.CV_RMS_XY, "µm", sig=SIG),
    Column("max_x", S.FIT_MAX_X, "µm", sig=SIG),
    Column("max_y", S.FIT_MAX_Y, "µm", sig=SIG),
    Column("cond", S.COND, kind="sci"),
    Column("cond_effective", S.COND_REG, kind="sci"),
)
REMEDY_COLUMNS: tuple[Column, ...] = (
    Column("order", "order", kind="int"),
    Column("n_coeffs", "coefficients per axis", kind="int"),
    Column("roughness", "roughness weight mu", kind="sig"),
    Column("dof", "effective degrees of freedom per axis", kind="sig"),
    Column("cv_plain_xy", S.CV_RMS_XY, "µm", sig=SIG),
)


def order_rows(report: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The order table in µm, with the combined xy columns."""
    rows = []
    for r in report["orders"]:
        rows.append({
            "order": r["order"], "n_coeffs": r["n_coeffs"],
            "std_x": r["fit_std_x_m"] * UM, "std_y": r["fit_std_y_m"] * UM,
            "std_xy": S.combined(r["fit_std_x_m"], r["fit_std_y_m"]) * UM,
            "cv_x": r["cv_rms_x_m"] * UM, "cv_y": r["cv_rms_y_m"] * UM,
            "cv_xy": S.combined(r["cv_rms_x_m"], r["cv_rms_y_m"]) * UM,
            "max_x": r["max_abs_x_m"] * UM, "max_y": r["max_abs_y_m"] * UM,
            "cond": r["cond"], "cond_effective": r.get("cond_effective"),
        })
    return rows


def remedy_rows(result: FitResult) -> list[dict[str, Any]]:
    """Per order: the roughness weight cross-validation chose, its effective degrees of freedom, and the
    CV RMS xy the same folds give without the penalty (µm)."""
    return [{"order": s.order, "n_coeffs": s.n_coeffs, "roughness": s.roughness, "dof": s.effective_dof,
             "cv_plain_xy": S.combined(s.cv_rms_plain_x_m, s.cv_rms_plain_y_m) * UM} for s in result.stats]


def _remedy_table(result: FitResult) -> str:
    table = table_html(REMEDY_COLUMNS, remedy_rows(result), table_id="remedy")  # one highlighted row per page
    return ("<h2>High orders: the roughness penalty</h2>\n<p>Every order is fitted with a roughness penalty "
            "mu<sup>2</sup> times the sum over the coefficients a<sub>pq</sub> of ((p&sup2; + q&sup2;)/100)<sup>3</sup> "
            "a<sub>pq</sub>&sup2; "
            "whose weight mu cross-validation chooses per order (0: none; docs/calibration.md). The order table "
            f"above is with it; the {T(S.CV_RMS_XY)} column here is the same folds' without it, so the two "
            "show the remedy's effect. The effective degrees of freedom are the trace of the fit's hat "
            "matrix (the number of coefficients when mu = 0).</p>\n" + table)


def _table(report: dict[str, Any], result: FitResult) -> str:
    table = table_html(ORDER_COLUMNS, order_rows(report), highlight=report["chosen_order"], highlight_key="order",
                       table_id="orders")
    return ("<h2>Order versus error</h2>\n<p>One row per order; the chosen order is highlighted; the header stays "
            f"visible while scrolling. {T(S.COND)} and {T(S.COND_REG)} span many decades and are written "
            "m&thinsp;&times;&thinsp;10<sup>k</sup> in every row.</p>\n" + table)


def sibling_links(compare: tuple[str, bool, str] | None, rig_estimate: bool = False) -> list[tuple[str, ...]]:
    """The fit report's relative links: its own folder's files, and compare.html in the sibling folder
    ``compare`` = (href, whether it exists, the command that writes it): a compare report not written
    yet is shown with that command."""
    links: list[tuple[str, ...]] = [
        ("calibration.h5", "calibration.h5 (the calibration)"), ("coefficients.csv", "coefficients.csv"),
        ("order_report.json", "order_report.json"), ("order_report.csv", "order_report.csv"),
        ("fit_options.json", "fit_options.json")]
    if rig_estimate:
        links.append(("rig_estimate.json", "rig_estimate.json (self-calibration)"))
    if compare:
        href, exists, command = compare
        folder = href.rsplit("/", 1)[0]
        label = f"compare.html (the methods compared on the same session, in {folder}/)"
        links.append((href, label) if exists else (href, label, f"not written yet: {command}"))
    return links


def write_html_report(
    out_dir: str | Path, result: FitResult, report_dict: dict[str, Any], png_names: Sequence[str],
    prov: Mapping[str, Any] | None = None, compare: tuple[str, bool, str] | None = None,
    rig_estimate: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``out_dir/report.html`` from the fit, its order report and the PNGs beside it (embedded)."""
    out = Path(out_dir)
    title = f"VISNAV calibration: {report_dict['session']}"
    body = "\n".join([_summary(result, report_dict, rig_estimate), _figures(out, png_names), _table(report_dict, result), _remedy_table(result)])
    prov = prov if prov is not None else provenance(None, {}, {"fit options": result.options.__dict__})
    page = html_page(title, body, prov, links=sibling_links(compare, rig_estimate is not None))
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path
