"""Navigation reports: ``navigate``'s error-versus-time page (the paper's Fig. 7 panels) and
``pose``'s lab check page.  One self-contained HTML page each (visnav_lab/report/page.py):
figures embedded, provenance, citation.  Figures use matplotlib's Figure + Agg (no pyplot).
"""

from __future__ import annotations

import html
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from visnav_lab.report.page import (
    Column,
    esc,
    figure_html,
    fmt_sci_html,
    fmt_sig,
    html_page,
    table_html,
)

# The navigation pages' statistics: name -> (definition, where the number is in the JSON / CSV). The same
# contract as visnav_lab/report/statistics.py (one metric, one name, every name documented in docs/statistics.md
# "Navigation", a page names a statistic only through :func:`nav_tag`).
NAV_STATISTICS: dict[str, tuple[str, str]] = {
    "error rms": ("root-mean-square over the epochs of a block (all epochs, or those after the settling time) of "
                  "the error per master axis, estimate minus truth; for attitude the rotation vector of "
                  "C_est C_true^T", "statistics.<block>.<quantity>.rms (block: all, settled)"),
    "max |error|": ("largest |error| per master axis over the block's epochs", "statistics.<block>.<quantity>.max_abs"),
    "mean error": ("mean of the error per master axis over the block's epochs (a bias)",
                   "statistics.<block>.<quantity>.mean"),
    "1σ (own)": ("the estimator's own one-sigma per axis: the square root of its covariance's diagonal (the "
                 "estimates CSV's sig_ columns; the observer has none)", "sig_att_deg, sig_p_m, sig_v_mps, "
                 "sig_w_radps in the estimates CSV"),
    "median 1σ (own)": ("median of 1σ (own) per axis over the solved epochs", "summary.median_sigma"),
    "3σ (own)": ("three times 1σ (own): the dashed band of the error figure", "(derived)"),
    "within 3σ (own)": ("fraction of the block's epochs whose |error| is at most 3σ (own), per axis (0.997 for an "
                        "honest Gaussian covariance)", "statistics.<block>.<quantity>.within_3sigma"),
    "error rms / 1σ (own)": ("sqrt(mean((error / 1σ (own))^2)) per axis over the block's epochs: 1 for an honest "
                             "covariance", "statistics.<block>.<quantity>.rms_over_sigma"),
    "CRB 1σ": ("single-frame Cramer-Rao bound one-sigma per axis at the true pose with the beacons measured at "
               "that epoch (visnav_lab.nav.bounds.crb)", "(per epoch)"),
    "CRB median 1σ": ("median of CRB 1σ per axis over the block's epochs", "statistics.<block>.crb_median"),
    "3σ (CRB)": ("three times CRB 1σ: the dotted band of the error figure (glsdc)", "(derived)"),
    "error rms / CRB": ("error rms over the root-mean-square of CRB 1σ over the same epochs, per axis: 1 for an "
                        "efficient single-frame estimator", "statistics.<block>.rms_over_crb"),
}
ERR_RMS, ERR_MAX, ERR_MEAN = "error rms", "max |error|", "mean error"
SIG_OWN, SIG_OWN_MEDIAN, SIG3_OWN, WITHIN_3SIG = "1σ (own)", "median 1σ (own)", "3σ (own)", "within 3σ (own)"
RMS_OVER_SIG, CRB_SIG, CRB_MEDIAN, SIG3_CRB, RMS_OVER_CRB = ("error rms / 1σ (own)", "CRB 1σ", "CRB median 1σ",
                                                            "3σ (CRB)", "error rms / CRB")


def nav_tag(name: str) -> str:
    """A navigation statistic's name as a page shows it, ``<span class="stat" data-stat="NAME">NAME</span>`` (the
    markup of :func:`visnav_lab.report.statistics.tag`); KeyError for a name not in NAV_STATISTICS."""
    if name not in NAV_STATISTICS:
        raise KeyError(f"{name!r} is not a documented navigation statistic (docs/statistics.md)")
    text = html.escape(name, quote=True)
    return f'<span class="stat" data-stat="{text}">{text}</span>'


def log_html(lines: list[str]) -> str:
    """Lines quoted verbatim from an estimator's log (its events): ``<samp>``, not statistics the page reports."""
    return "<ul>" + "".join(f"<li><samp>{esc(line)}</samp></li>" for line in lines) + "</ul>"


@dataclass(frozen=True)
class NavColumn(Column):
    """A table column whose header, when a navigation statistic's name, is tagged (:func:`nav_tag`)."""

    def head(self) -> str:
        if self.header not in NAV_STATISTICS:
            return super().head()
        unit = f"<br><small>({esc(self.unit)})</small>" if self.unit else ""
        return f"<th{self.css} scope=\"col\">{nav_tag(self.header)}{unit}</th>"


DPI = 100
AXIS_COLOURS = ("tab:blue", "tab:orange", "tab:green")
AXES = ("x", "y", "z")
PANELS = (
    # quantity key, title, unit label, scale from SI
    ("attitude_deg", "attitude error", "deg", 1.0),
    ("rate_radps", "rate error", "deg/s", float(np.degrees(1.0))),
    ("position_m", "position error", "m", 1.0),
    ("velocity_mps", "velocity error", "m/s", 1.0),
)
MAX_PLOT_POINTS = 20000


def new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _thin(n: int) -> slice:
    return slice(None, None, max(1, n // MAX_PLOT_POINTS))


def error_figure(err: Any, estimator: str, settle_s: float | None = None) -> Figure:
    """Fig. 7's four panels (attitude, rate, position, velocity error), one column per master axis,
    with the band of 3σ (own) and, for glsdc, of 3σ (CRB) (names: NAV_STATISTICS)."""
    fig = new_figure(13.0, 10.0)
    axes = fig.subplots(len(PANELS), 3, sharex=True, squeeze=False)
    t = np.asarray(err.t_s, float)
    s = _thin(len(t))
    bounds = {"attitude_deg": err.crb_attitude_deg, "position_m": err.crb_position_m}
    for row, (key, title, unit, scale) in enumerate(PANELS):
        e = np.asarray(getattr(err, key), float) * scale
        sig = np.asarray(err.sigma[key], float) * scale
        for col in range(3):
            ax = axes[row, col]
            ax.grid(True, lw=0.3, alpha=0.5)
            ax.set_title(f"{title}, master {AXES[col]}", fontsize=9)
            if col == 0:
                ax.set_ylabel(unit)
            if not np.isfinite(e[:, col]).any():
                ax.text(0.5, 0.5, f"not estimated by {estimator}", ha="center", va="center",
                        transform=ax.transAxes, color="0.4")
                ax.set_yticks([])
                continue
            colour = AXIS_COLOURS[col]
            ax.plot(t[s], e[s, col], lw=0.6, color=colour, label="error")
            if np.isfinite(sig[:, col]).any():
                ax.plot(t[s], 3 * sig[s, col], lw=0.8, ls="--", color="k", label=f"±{SIG3_OWN}")
                ax.plot(t[s], -3 * sig[s, col], lw=0.8, ls="--", color="k")
            if key in bounds and estimator == "glsdc":
                b = np.asarray(bounds[key], float)[:, col] * scale
                ax.plot(t[s], 3 * b[s], lw=0.8, ls=":", color="tab:red", label=f"±{SIG3_CRB}")
                ax.plot(t[s], -3 * b[s], lw=0.8, ls=":", color="tab:red")
            if settle_s and len(t) and settle_s > 0:
                ax.axvline(t[0] + settle_s, color="0.5", lw=0.8, ls="-.")
                _zoom_to_settled(ax, t >= t[0] + settle_s, e[:, col], 3 * sig[:, col])
            if row == 0 and col == 0:
                ax.legend(fontsize=7, loc="upper right")
    for col in range(3):
        axes[-1, col].set_xlabel("t (s)")
    fig.suptitle(f"{estimator}: errors against the truth (Fig. 7 panels)")
    return fig


def _zoom_to_settled(ax: Any, settled: np.ndarray, e: np.ndarray, band: np.ndarray) -> None:
    """y limits from the settled part (the start's transient is clipped), when it has finite values."""
    values = np.concatenate([np.abs(e[settled]), np.abs(band[settled])])
    values = values[np.isfinite(values)]
    if values.size and values.max() > 0:
        lim = 1.25 * float(values.max())
        ax.set_ylim(-lim, lim)


def sigma_figure(est: Any) -> Figure:
    """Without a truth: the estimate's own one-sigma over time, and the beacons used."""
    fig = new_figure(12.0, 7.0)
    ax_a, ax_p, ax_n = fig.subplots(3, 1, sharex=True)
    t = np.asarray(est.t_s, float)
    s = _thin(len(t))
    for ax, values, unit in ((ax_a, est.sig_att_deg, "deg"), (ax_p, est.sig_p_m, "m")):
        v = np.asarray(values, float)
        for col in range(3):
            ax.semilogy(t[s], v[s, col], lw=0.7, color=AXIS_COLOURS[col], label=f"master {AXES[col]}")
        ax.set_ylabel(f"{SIG_OWN} ({unit})")
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend(fontsize=7)
    ax_a.set_title(f"attitude {SIG_OWN}")
    ax_p.set_title(f"position {SIG_OWN}")
    ax_n.step(t[s], np.asarray(est.n_beacons)[s], where="mid", lw=0.7)
    ax_n.set_ylabel("beacons used")
    ax_n.set_xlabel("t (s)")
    ax_n.grid(True, lw=0.3, alpha=0.5)
    fig.suptitle(f"{est.estimator}: no truth, the estimate's own uncertainty")
    return fig


STAT_COLUMNS = [NavColumn("quantity", "quantity", kind="text"), NavColumn("unit", "unit", kind="text"),
                NavColumn("axis", "axis", kind="text"), NavColumn("n", "epochs", kind="int"),
                NavColumn("rms", ERR_RMS), NavColumn("max_abs", ERR_MAX), NavColumn("mean", ERR_MEAN),
                NavColumn("crb", CRB_MEDIAN), NavColumn("rms_over_crb", RMS_OVER_CRB),
                NavColumn("within_3sigma", WITHIN_3SIG, unit="fraction"),
                NavColumn("rms_over_sigma", RMS_OVER_SIG)]


def statistics_rows(block: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Table rows of one statistics block (all or settled) of navigate's JSON."""
    rows = []
    for key, title, unit, scale in PANELS:
        st = block.get(key, {})
        crb = (block.get("crb_median") or {}).get(key)
        ratio = (block.get("rms_over_crb") or {}).get(key)
        for i, axis in enumerate(AXES):
            r: dict[str, Any] = {"quantity": title, "unit": unit, "axis": axis, "n": st.get("n", 0)}
            if st.get("n"):
                r.update(rms=st["rms"][i] * scale, max_abs=st["max_abs"][i] * scale, mean=st["mean"][i] * scale)
                for k in ("within_3sigma", "rms_over_sigma"):
                    if k in st:
                        r[k] = st[k][i]
            if crb:
                r["crb"] = crb[i] * scale
            if ratio:
                r["rms_over_crb"] = ratio[i]
            rows.append(r)
    return rows


MAX_EVENTS = 50


def navigate_page(est: Any, err: Any, doc: Mapping[str, Any]) -> str:
    """The HTML of navigate's report.html."""
    summ = doc["summary"]
    stats = doc.get("statistics")
    parts = [f"<h2>Summary</h2><p>{summary_html(summ)}</p>"]
    events = list(summ.get("events") or [])
    if events:
        more = (f"<p>... and {len(events) - MAX_EVENTS} more (in the statistics JSON)</p>"
                if len(events) > MAX_EVENTS else "")
        parts.append("<p>What the estimator did (its log, verbatim):</p>" + log_html(events[:MAX_EVENTS]) + more)
    for note in doc.get("notes", []):
        parts.append(f"<p><i>{esc(note)}</i></p>")
    if err is not None and len(err.t_s):
        fig = error_figure(err, est.estimator, stats["settle_s"] if stats else None)
        parts.append("<h2>Errors against the truth</h2>")
        cap = ("Errors versus time per master axis: attitude (rotation vector of C_est C_true^T), rate, position, "
               "velocity; dashed ±{own}, dotted ±{crb} (glsdc); the dash-dot line is the end of the settling time; "
               "with a settling time the y axes are zoomed to the settled part (the start's transient is clipped).")
        parts.append(figure_html(fig, cap.format(own=SIG3_OWN, crb=SIG3_CRB), name="errors.png",
                                 caption_html=cap.format(own=nav_tag(SIG3_OWN), crb=nav_tag(SIG3_CRB))))
        for name, label in (("settled", f"after settling ({stats['settle_s']:g} s)"), ("all", "all epochs")):
            parts.append(f"<h3>Statistics, {esc(label)}</h3>")
            parts.append(table_html(STAT_COLUMNS, statistics_rows(stats[name])))
    else:
        parts.append("<h2>No truth</h2><p>No truth.csv beside the measurements (or --truth): the page shows "
                     "the estimate's own uncertainty.</p>")
        parts.append(figure_html(sigma_figure(est), f"{SIG_OWN} of attitude and position, beacons used.",
                                 name="sigma.png",
                                 caption_html=f"{nav_tag(SIG_OWN)} of attitude and position, beacons used."))
    prov = doc["provenance"]
    links = [(Path(doc["estimates"]).name, "estimates CSV"), (Path(doc["estimates"]).with_suffix(".json").name,
                                                              "statistics JSON")]
    return html_page(f"VISNAV navigation: {est.estimator}", "\n".join(parts), prov, links)


def summary_line(name: str, s: Mapping[str, Any]) -> str:
    """The one line a person reads: epochs solved of total, median sigma."""
    text = f"{name}: solved {s['n_solved']} of {s['n_epochs']} epochs"
    if s["not_solved"]:
        text += " (" + ", ".join(f"{n} {why}" for why, n in sorted(s["not_solved"].items(), key=lambda x: -x[1])) + ")"
    med = s["median_sigma"]
    parts = []
    if med.get("attitude_deg"):
        parts.append("attitude " + "/".join(f"{v:.3g}" for v in med["attitude_deg"]) + " deg")
    if med.get("position_m"):
        parts.append("position " + "/".join(f"{v:.3g}" for v in med["position_m"]) + " m")
    if parts:
        text += "; median sigma " + ", ".join(parts) + " (master x/y/z)"
    return text



def summary_html(s: Mapping[str, Any]) -> str:
    """The summary line as the page shows it: the statistic's name tagged."""
    text = esc(f"{s.get('estimator') or 'estimator'}: solved {s['n_solved']} of {s['n_epochs']} epochs")
    if s["not_solved"]:
        text += esc(" (" + ", ".join(f"{n} {why}" for why, n in sorted(s["not_solved"].items(),
                                                                        key=lambda x: -x[1])) + ")")
    med = s["median_sigma"]
    parts = [f"{what} " + "/".join(fmt_sig(v, 3) for v in med[key]) + f" {unit}"
             for key, what, unit in (("attitude_deg", "attitude", "deg"), ("position_m", "position", "m"))
             if med.get(key)]
    if parts:
        text += f"; {nav_tag(SIG_OWN_MEDIAN)} " + esc(", ".join(parts)) + " (master x/y/z)"
    return text


def grid_figure(roll_deg: np.ndarray, pitch_deg: np.ndarray, values: Mapping[str, np.ndarray],
                title: str) -> Figure:
    """Maps over the roll/pitch grid, one panel per named value (NaN shown blank)."""
    n = len(values)
    fig = new_figure(4.2 * min(n, 3), 3.8 * ((n + 2) // 3))
    axes = np.atleast_1d(fig.subplots((n + 2) // 3, min(n, 3), squeeze=False)).ravel()
    for ax, (name, v) in zip(axes, values.items()):
        v = np.asarray(v, float)
        ok = np.isfinite(v)
        sc = ax.scatter(np.asarray(roll_deg)[ok], np.asarray(pitch_deg)[ok], c=v[ok], s=18, cmap="viridis",
                        marker="s", linewidths=0)
        if (~ok).any():
            ax.scatter(np.asarray(roll_deg)[~ok], np.asarray(pitch_deg)[~ok], s=10, marker="x", c="0.6",
                       linewidths=0.6, label="no solution")
            ax.legend(fontsize=7, loc="upper right")
        fig.colorbar(sc, ax=ax, shrink=0.85)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("roll (deg)")
        ax.set_ylabel("pitch (deg)")
        ax.set_aspect("equal", adjustable="datalim")
    for ax in axes[n:]:
        ax.set_visible(False)
    fig.suptitle(title)
    return fig


POSE_COLUMNS = [Column("quantity", "quantity", kind="text"), Column("unit", "unit", kind="text"),
                Column("rms", "rms"), Column("max_abs", "max |error|"), Column("mean", "mean"),
                Column("sigma_median", "median 1σ (own)"), Column("rms_over_sigma", "rms / 1σ (own)"),
                Column("crb_median", "CRB median 1σ"), Column("within_3sigma", "within 3σ (own)", unit="fraction")]


NOISE_COLUMNS = [Column("t_min", "t from"), Column("t_max", "t to"), Column("n_points", "points", kind="int"),
                 Column("dof", "residual dof"), Column("sigma_m", "σ from residuals", unit="m", kind="sci"),
                 Column("model_sigma_m", "σ(t) fitted", unit="m", kind="sci")]


THREE_SIGMA_COLUMNS = [Column("statistic", "within 3σ of the solver's own covariance", kind="text"),
                       Column("observed", "observed", unit="%", sig=4),
                       Column("expected", "Gaussian expectation", unit="%", sig=4),
                       Column("outside", "points outside", kind="int"), Column("n", "of solved", kind="int"),
                       Column("pooled", "with one pooled σ", unit="%", sig=4)]


def _pct(v: Any) -> Any:
    return None if v is None else 100 * v


def three_sigma_rows(s: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The pose summary's two 'within 3σ' statistics (pose_lab.three_sigma_statistics), one row each, with
    their Gaussian expectations and the pooled-σ comparison."""
    pooled = s.get("pooled") or {}
    n = s["n_solved"]
    return [
        {"statistic": f"inside the attitude's 3σ ellipsoid: e^T P^-1 e ≤ {fmt_sig(s['chi2_att_3sigma'], 4)} "
                      "(χ², 3 dof; the 3-D region of 3σ's probability)",
         "observed": _pct(s.get("fraction_in_3sigma_ellipsoid")),
         "expected": _pct(s["expected_fraction_in_3sigma_ellipsoid"]),
         "outside": s.get("n_outside_3sigma_ellipsoid"), "n": n,
         "pooled": _pct(pooled.get("fraction_in_3sigma_ellipsoid"))},
        {"statistic": "all three angles within 3σ each (a box; expectation exact for uncorrelated angles, "
                      "a lower bound otherwise)",
         "observed": _pct(s.get("fraction_all_angles_within_3sigma")),
         "expected": _pct(s["expected_fraction_all_angles_within_3sigma"]),
         "outside": s.get("n_outside_all_angles_3sigma"), "n": n,
         "pooled": _pct(pooled.get("fraction_all_angles_within_3sigma"))},
    ]


def _three_sigma_note(s: Mapping[str, Any]) -> str:
    """What the two 'within 3σ' statistics expect of an honest Gaussian covariance, so a reader can judge them."""
    p1, p3, pe = (s[k] for k in ("expected_fraction_within_3sigma_per_angle",
                                 "expected_fraction_all_angles_within_3sigma", "expected_fraction_in_3sigma_ellipsoid"))
    return ("<p>Two readings of one check, each beside what an honest Gaussian covariance gives. The squared "
            "Mahalanobis distance of the three angle errors against their own 3×3 covariance, e^T P^-1 e (pose.csv "
            f"column chi2_att), is χ² with 3 dof: inside {fmt_sig(s['chi2_att_3sigma'], 4)} with probability "
            f"{fmt_sig(100 * pe, 4)} %, the probability of |z| ≤ 3 in one dimension. Each angle alone is within 3σ "
            f"with probability {fmt_sig(100 * p1, 4)} %, all three at once with {fmt_sig(100 * p1, 4)} %³ = "
            f"{fmt_sig(100 * p3, 4)} % when the angles are uncorrelated, more when they are correlated (Šidák). "
            f"The count outside is binomial: about n × {fmt_sig(100 * (1 - pe), 2)} % and "
            f"n × {fmt_sig(100 * (1 - p3), 2)} % of n solved points.</p>")


def _noise_html(s: Mapping[str, Any]) -> str:
    """The focal-plane noise model (bins and fit) and the pooled single-sigma comparison."""
    nm = s.get("noise_model") or {}
    out = [f"<h2>Focal-plane noise</h2><p>{esc(nm.get('form', ''))}"]
    if nm.get("coefficients_m2") is not None:
        terms = " + ".join(f"{fmt_sci_html(c, 3)} t<sup>{k}</sup>" for c, k in zip(nm["coefficients_m2"],
                                                                                    nm["powers"]))
        lo, hi = nm.get("sigma_m_range") or (float("nan"), float("nan"))
        out.append(f": σ² = {terms} m², σ from {fmt_sig(lo * 1e6, 3)} to {fmt_sig(hi * 1e6, 3)} µm "
                   f"({nm.get('iterations')} re-solves; χ²/dof with it {fmt_sig(nm.get('chi2_per_dof'), 3)}).")
    out.append("</p>")
    if nm.get("bins"):
        out.append(table_html(NOISE_COLUMNS, nm["bins"]))
    pooled = s.get("pooled") or {}
    if pooled.get("fraction_in_3sigma_ellipsoid") is not None:
        out.append("<p>For comparison, one pooled σ for every point (the calibration's cross-validated rms "
                   f"{fmt_sig(s['calibration_cv_rms_m'] * 1e6, 3)} µm × the a-posteriori variance factor "
                   f"{fmt_sig(pooled['variance_factor'], 3)} = {fmt_sig(pooled['noise_sigma_m'] * 1e6, 3)} µm): "
                   f"{fmt_sig(100 * pooled['fraction_in_3sigma_ellipsoid'], 4)} % inside the 3σ ellipsoid "
                   f"(expectation {fmt_sig(100 * pooled['expected_fraction_in_3sigma_ellipsoid'], 4)} %), "
                   f"{fmt_sig(100 * pooled['fraction_all_angles_within_3sigma'], 4)} % with all three angles "
                   f"within 3σ each (expectation {fmt_sig(100 * pooled['expected_fraction_all_angles_within_3sigma'], 4)}"
                   " %), rms/σ roll/pitch/yaw "
                   + "/".join(fmt_sig(v, 3) for v in pooled["rms_over_sigma_per_angle"]) + ".</p>")
    return "".join(out)


def pose_page(doc: Mapping[str, Any], grid: Mapping[str, Any], csv_name: str, json_name: str) -> str:
    """The HTML of ``pose``'s report.html: summary, statistics table, noise model, maps over the grid."""
    s = doc["summary"]
    p1 = s["expected_fraction_within_3sigma_per_angle"]
    parts = [
        ("<h2>Summary</h2><ul>"
        f"<li>gimbal points: {s['n_points']}, solved {s['n_solved']} "
        f"({esc(', '.join(f'{n} {w}' for w, n in s['not_solved'].items()) or 'all solved')})</li>"
        f"<li>beacons: {esc(', '.join(str(b) for b in doc['beacons']))} (lab frame positions in the session's rig)</li>"
        + (f"<li>within 3σ of the solver's own covariance: "
           f"<b>{fmt_sig(100 * s['fraction_in_3sigma_ellipsoid'], 4)} %</b> of solved points inside the attitude's "
           f"3σ ellipsoid (Gaussian expectation {fmt_sig(100 * s['expected_fraction_in_3sigma_ellipsoid'], 4)} %); "
           f"{fmt_sig(100 * s['fraction_all_angles_within_3sigma'], 4)} % with all three angles within 3σ each "
           f"(expectation ≥ {fmt_sig(100 * s['expected_fraction_all_angles_within_3sigma'], 4)} %)</li>"
           if s.get("fraction_in_3sigma_ellipsoid") is not None else "") +
        f"<li>eq. 3 bias removed from the calibrated points: {esc(doc['bias_removed_m'])} m (issue 12)</li>"
        "</ul>"),
        "<h2>Within 3σ of the solver's own covariance</h2>",
        table_html(THREE_SIGMA_COLUMNS, three_sigma_rows(s)),
        _three_sigma_note(s),
        "<h2>Errors</h2>",
        table_html(POSE_COLUMNS, doc["table"]),
        f"<p>within 3σ (own): per quantity; Gaussian expectation {fmt_sig(100 * p1, 4)} %.</p>",
        _noise_html(s),
    ]
    for note in doc.get("notes", []):
        parts.append(f"<p><i>{esc(note)}</i></p>")
    yaws = np.unique(np.asarray(grid.get("yaw_deg", [0.0]), float))
    title = "pose errors over the gimbal grid" + (
        f" ({len(yaws)} yaws overlaid: {', '.join(f'{y:g}' for y in yaws)} deg)" if len(yaws) > 1 else "")
    fig = grid_figure(grid["roll_deg"], grid["pitch_deg"], grid["values"], title)
    parts.append(figure_html(fig, "Errors of the pose from the calibrated lines of sight over the roll/pitch "
                             "grid: angles against the encoders, position against the surveyed sensor, and the "
                             "attitude CRB; each at its (roll, pitch) point.", name="pose_grid.png"))
    prov = doc["provenance"]
    return html_page("VISNAV pose from calibrated lines of sight", "\n".join(parts), prov,
                     [(csv_name, "per-point CSV"), (json_name, "statistics JSON")])
