"""compare.json, the error maps and the accuracy / memory / cost plot, and compare.html.

``compare.json``::

    {"session", "n_points_total", "n_selected", "n_train", "n_holdout",
     "n_holdout_outside_hull", "holdout_fraction", "seed", "reference",
     "methods": [{"method", "holdout_rms_x_m", "holdout_rms_y_m", "holdout_max_m",
                  "model_bytes", "eval_ns_per_point", "details": {...}}, ...]}

Errors in metres; a method that failed has null numbers and details.error.
``compare.html`` is one self-contained page (figures embedded, provenance,
citation; ``visnav_lab.report.page``); statistic names are those of
docs/statistics.md.  Figures use matplotlib's Figure + Agg (no pyplot).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

from visnav_lab.compare.runner import REFERENCE, Comparison
from visnav_lab.report import statistics as S
from visnav_lab.report.page import Column, figure_html, fmt_int, html_page, provenance, table_html
from visnav_lab.report.plots import FIG_WIDTH, plain_log_ticks

UM, MM, DPI = 1e6, 1e3, 100
ERROR_MAPS = "compare_error_maps.png"
TRADEOFF = "compare_tradeoff.png"
TAB10 = colormaps["tab10"]
GROUP_COLOURS = {"chebyshev": "tab:red", "opencv": "tab:blue", "hybrid": "tab:orange", "interpolation": "tab:green",
                 "local": "tab:purple"}
GROUP_MARKERS = {"chebyshev": "*", "opencv": "o", "hybrid": "^", "interpolation": "s", "local": "D"}
MERGE_PX = 10.0  # points closer than this on the plot are drawn as one marker with one label


def comparison_json(c: Comparison, session: str, n_points_total: int, fraction: float, seed: int) -> dict[str, Any]:
    return {
        "session": session,
        "n_points_total": int(n_points_total),
        "n_selected": c.split.n_selected,
        "n_train": len(c.split.train),
        "n_holdout": len(c.split.holdout),
        "n_holdout_outside_hull": c.split.n_outside,
        "holdout_fraction": fraction,
        "seed": seed,
        "reference": REFERENCE,
        "methods": [s.row() for s in c.scores],
    }


def write_json(path: Path, doc: dict[str, Any]) -> Path:
    path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


# ------------------------------------------------------------------ methods in words

OPENCV_WORDS = {
    "opencv_plumb_bob": "OpenCV pinhole lens model, 5 distortion coefficients (k1 k2 p1 p2 k3)",
    "opencv_rational": "OpenCV pinhole lens model, 8 coefficients (rational radial k1..k6, tangential p1 p2)",
    "opencv_thin_prism": "OpenCV pinhole lens model, 12 coefficients (rational + thin prism s1..s4)",
    "opencv_tilted": "OpenCV pinhole lens model, 14 coefficients (thin prism + tilted sensor tauX tauY)",
    "opencv_fisheye": "OpenCV fisheye lens model (Kannala-Brandt, k1..k4)",
    "opencv_omnidir_xi1": "OpenCV omnidirectional lens model (Mei), xi fixed at 1 (it trades off with f and k1)",
}


def group_of(method: str) -> str:
    if method.startswith("chebyshev"):
        return "chebyshev"
    if method.endswith("+chebyshev"):
        return "hybrid"
    if method.startswith("opencv"):
        return "opencv"
    if method.startswith("local_"):
        return "local"
    return "interpolation"


def describe_method(method: str, details: Mapping[str, Any]) -> str:
    """One line saying what a compared method is and the numbers that explain its row."""
    if "error" in details:
        return f"failed: {details['error']}"
    if method.startswith("chebyshev_global"):
        how = "order chosen by 5-fold cross-validation (the fit's auto rule)" if method.endswith("auto") else "fixed order"
        return f"global total-degree Chebyshev series (the paper's eqs. 5-9), {how}: order {details.get('order', '?')}"
    if method in OPENCV_WORDS:
        return OPENCV_WORDS[method] + "; voltages as pixels, rays known from the gimbal, undistortPoints back"
    if method.endswith("+chebyshev") and method[: -len("+chebyshev")] in OPENCV_WORDS:
        lens = OPENCV_WORDS[method[: -len("+chebyshev")]]
        order = details.get("order", "?")
        tried = [int(k) for k in details.get("cv_rms_m_by_order", {})]
        capped = " (the highest tried: the cross-validation error still falls there)" if tried and order == max(tried) else ""
        return (f"{lens}, then a total-degree Chebyshev correction of its residual in the voltages, order "
                f"{order}{capped}, chosen by 5-fold cross-validation on the training points, both stages refitted "
                "per fold")
    if method == "rbf_thin_plate":
        s = details.get("smoothing")
        return ("thin-plate radial-basis-function interpolation of the training points, smoothing "
                f"{S.fmt_sig(s, 3, missing='?')} (chosen by 3-fold cross-validation)")
    if method == "clough_tocher":
        return "piecewise-cubic C1 interpolation on the Delaunay triangulation of the training voltages"
    m = re.fullmatch(r"local_(\d+)x\1_order(\d+)", method)
    if m:
        p, n = int(m.group(1)), int(m.group(2))
        kept, nodes = details.get("n_patches"), details.get("n_nodes", p * p)
        text = f"{p}x{p} grid of local Chebyshev patches of degree <= {n}, blended by a C1 partition of unity"
        if kept is not None:
            text += f"; {kept} of {nodes} patches kept"
            if kept < nodes:
                text += (f" ({nodes - kept} nodes hold fewer than 3 training points: corners of the voltage square "
                         "outside the lit disk)")
            lowered = details.get("n_patches_lowered")
            if lowered:
                text += f"; {lowered} sparse patches fitted at a lower degree"
        return text
    return method


# ------------------------------------------------------------------ figures


def _figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _ok(c: Comparison):
    return [s for s in c.scores if s.holdout_rms_x_m is not None]


def error_maps_figure(c: Comparison) -> Figure:
    """|e| over the focal plane, one panel per method, one logarithmic colour scale (every method readable)."""
    ok = _ok(c)
    cols = 4
    rows = max(1, -(-len(ok) // cols))
    fig = _figure(FIG_WIDTH + 2.0, 3.0 * rows + 0.8)
    axes = np.atleast_1d(fig.subplots(rows, cols, sharex=True, sharey=True)).ravel()
    ho = c.split.holdout
    mags = [np.hypot(s.error_x, s.error_y) * UM for s in ok]
    every = np.concatenate(mags) if mags else np.array([1.0])
    positive = every[every > 0]
    lo = float(np.percentile(positive, 1)) if positive.size else 0.01
    hi = float(every.max()) if every.size else 1.0
    norm = LogNorm(vmin=max(lo, 1e-3), vmax=max(hi, lo * 10))
    sc = None
    for ax, s, mag in zip(axes, ok, mags):
        sc = ax.scatter(ho.gx * MM, ho.gy * MM, c=np.maximum(mag, norm.vmin), s=9, cmap="magma_r", norm=norm,
                        linewidths=0)
        rms = S.combined(s.holdout_rms_x_m, s.holdout_rms_y_m)
        ax.set_title(f"{s.method}\n{S.HO_RMS_XY} {S.um(rms)} µm", fontsize=8)
        ax.set_aspect("equal")
    for ax in axes[len(ok):]:
        ax.set_axis_off()
    for ax in axes[::cols]:
        ax.set_ylabel("y (mm)")
    for ax in axes[-cols:]:
        ax.set_xlabel("x (mm)")
    if sc is not None:
        bar = fig.colorbar(sc, ax=axes.tolist(), label=f"{S.HO_ERROR} (µm, logarithmic scale)", shrink=0.8)
        plain_log_ticks(bar.ax.yaxis)
    fig.suptitle(f"Held-out error {S.HO_ERROR} over the focal plane ({S.fmt_count(len(ho))} points, same split for every method)")
    return fig


def plot_error_maps(c: Comparison, path: Path) -> Path:
    """Write error_maps_figure(c) as a PNG."""
    error_maps_figure(c).savefig(path, format="png")
    return path


def _merge_close(xs: Sequence[float], ys: Sequence[float], ax, px: float = MERGE_PX) -> list[list[int]]:
    """Groups of point indices that land within ``px`` pixels of each other on ``ax``."""
    disp = ax.transData.transform(np.column_stack([xs, ys]))
    groups: list[list[int]] = []
    for i, p in enumerate(disp):
        for g in groups:
            if np.hypot(*(disp[g[0]] - p)) < px:
                g.append(i)
                break
        else:
            groups.append([i])
    return groups


LABEL_DIRECTIONS = ((8, 4), (8, -4), (-8, 4), (-8, -4), (0, 9), (0, -9), (3, 9), (3, -9), (-3, 9), (-3, -9))
"""Where a label may sit from its point (points; times ``LABEL_RADII``): beside it, above or below it,
centred or starting just beside it."""
LABEL_RADII = (1, 2, 3, 4, 6, 8)


def _place_labels(ax, points: Sequence[tuple[float, float]], labels: Sequence[str], colours: Sequence[str]) -> None:
    """Label every point directly: try offsets around it (``LABEL_DIRECTIONS`` x ``LABEL_RADII``, nearest
    first) and take the first whose box stays inside the axes and overlaps neither an earlier label nor a
    marker; where none is free, the one that overlaps least.  A label set away from its point gets a thin
    leader line.  The axes' layout must be final (``tradeoff_figure`` freezes it)."""
    renderer = ax.figure.canvas.get_renderer()
    disp = ax.transData.transform(np.asarray(points, float))
    taken: list[tuple[float, ...]] = []
    marks = [(x - 7, y - 7, x + 7, y + 7) for x, y in disp]
    axbox = ax.get_window_extent(renderer)
    frame = (axbox.x0, axbox.y0, axbox.x1, axbox.y1)
    offsets = [(dx * r, dy * r) for r in LABEL_RADII for dx, dy in LABEL_DIRECTIONS]
    for k in np.argsort([-y for _, y in disp]):  # top first
        best: tuple[float, tuple[float, float], tuple[float, ...]] | None = None
        for dx, dy in offsets:
            t = _label(ax, labels[k], points[k], colours[k], dx, dy, leader=False)
            bb = t.get_window_extent(renderer)  # the text alone, not its leader line
            t.remove()
            box = (bb.x0 - 1, bb.y0 - 1, bb.x1 + 1, bb.y1 + 1)
            cost = (_area(box) - _intersection(box, frame)
                    + sum(_intersection(box, o) for o in taken) + sum(_intersection(box, m) for m in marks))
            if best is None or cost < best[0]:
                best = (cost, (dx, dy), box)
            if cost == 0:
                break
        assert best is not None
        _label(ax, labels[k], points[k], colours[k], *best[1])
        taken.append(best[2])


def _label(ax, text: str, point: tuple[float, float], colour: str, dx: float, dy: float, *, leader: bool = True):
    """One label at (dx, dy) points from ``point``, aligned away from it; a leader line when it is far
    (and ``leader``: without one, the annotation's extent is its text's)."""
    far = leader and abs(dx) + abs(dy) > 14
    return ax.annotate(text, point, xytext=(dx, dy), textcoords="offset points", fontsize=7, color=colour,
                       ha="left" if dx > 0 else ("right" if dx < 0 else "center"),
                       va="bottom" if dy > 0 else "top",
                       arrowprops=dict(arrowstyle="-", color=colour, lw=0.5, alpha=0.7) if far else None)


def _area(a: tuple[float, ...]) -> float:
    return max(0.0, a[2] - a[0]) * max(0.0, a[3] - a[1])


def _intersection(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """Area (pixels^2) two boxes (x0, y0, x1, y1) share."""
    return max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))


def _short(method: str) -> str:
    return method.replace("opencv_", "").replace("chebyshev_global_auto", "Chebyshev global (auto)")


def tradeoff_figure(c: Comparison) -> Figure:
    """held-out RMS xy versus model bytes and versus evaluation cost; every point labelled on the plot.

    Axes, ticks, legend and title are laid out first and the layout is then frozen, so that the
    labels are placed (``_place_labels``) in the pixels the saved figure has: a constrained layout
    run again at saving would move the points under labels placed for an earlier layout."""
    ok = _ok(c)
    fig = _figure(FIG_WIDTH + 2.0, 5.8)
    ax_m, ax_t = fig.subplots(1, 2, sharey=True)
    rms = [S.combined(s.holdout_rms_x_m, s.holdout_rms_y_m) * UM for s in ok]
    panels = ((ax_m, [s.model_bytes for s in ok], f"{S.MODEL_BYTES} (logarithmic)"),
              (ax_t, [s.eval_ns_per_point for s in ok], f"{S.EVAL_NS} (logarithmic)"))
    drawn = []
    for ax, xs, label in panels:
        have = [i for i, x in enumerate(xs) if x is not None and x > 0]
        if not have:
            ax.text(0.5, 0.5, "not measured", transform=ax.transAxes, ha="center")
            continue
        x = np.array([xs[i] for i in have], float)
        y = np.array([rms[i] for i in have], float)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(x.min() / 2.5, x.max() * 2.5)
        ax.set_ylim(y.min() / 1.6, y.max() * 1.6)
        ax.set_xlabel(label)
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        plain_log_ticks(ax.xaxis, steps_up_to_decades=2.5)  # wide axis labels: 1-2-5 only on short spans
        plain_log_ticks(ax.yaxis)
        drawn.append((ax, have, x, y))
    ax_m.set_ylabel(f"{S.HO_RMS_XY} (µm, logarithmic)")
    handles = [ax_m.scatter([], [], color=GROUP_COLOURS[g], marker=GROUP_MARKERS[g], edgecolors="k", linewidths=0.4,
                            s=60 if g == "chebyshev" else 30, label=name)
               for g, name in (("chebyshev", "global Chebyshev (reference)"), ("opencv", "OpenCV lens models"),
                               ("hybrid", "lens model + low-order correction"), ("interpolation", "interpolation"),
                               ("local", "local patches"))]
    fig.legend(handles=handles, loc="outside lower center", ncols=5, fontsize=8, frameon=False)
    fig.suptitle("Accuracy versus memory and evaluation cost (points that coincide share one marker and label)")
    fig.canvas.draw()  # the final layout ...
    fig.set_layout_engine("none")  # ... kept: the transforms below are the saved figure's
    for ax, have, x, y in drawn:
        groups = _merge_close(x, y, ax)
        pts, labels, colours = [], [], []
        for g in groups:
            first = ok[have[g[0]]]
            grp = group_of(first.method)
            colour = GROUP_COLOURS[grp]
            gx, gy = float(np.exp(np.log(x[g]).mean())), float(np.exp(np.log(y[g]).mean()))
            ax.scatter([gx], [gy], color=colour, marker=GROUP_MARKERS[grp], s=110 if grp == "chebyshev" else 36,
                       edgecolors="k", linewidths=0.4, zorder=3)
            names = [_short(ok[have[i]].method) for i in g]
            pts.append((gx, gy))
            labels.append(" / ".join(names))
            colours.append(colour)
        _place_labels(ax, pts, labels, colours)
    return fig


def plot_tradeoff(c: Comparison, path: Path) -> Path:
    """Write tradeoff_figure(c) as a PNG."""
    tradeoff_figure(c).savefig(path, format="png")
    return path


# ------------------------------------------------------------------ the page

METHOD_COLUMNS: tuple[Column, ...] = (
    Column("method", "method", kind="text"),
    Column("rms_x", S.HO_RMS_X, "µm"),
    Column("rms_y", S.HO_RMS_Y, "µm"),
    Column("rms_xy", S.HO_RMS_XY, "µm"),
    Column("max", S.HO_MAX, "µm"),
    Column("bytes", S.MODEL_BYTES, "bytes", kind="int"),
    Column("ns", S.EVAL_NS, "ns", sig=3),
    Column("what", "what it is", kind="text"),
)


def method_rows(doc: Mapping[str, Any]) -> list[dict[str, Any]]:
    def um(v: Any) -> float | None:
        return None if v is None else float(v) * UM

    rows = []
    for m in doc["methods"]:
        rows.append({
            "method": m["method"],
            "rms_x": um(m["holdout_rms_x_m"]), "rms_y": um(m["holdout_rms_y_m"]),
            "rms_xy": um(S.combined(m["holdout_rms_x_m"], m["holdout_rms_y_m"])),
            "max": um(m["holdout_max_m"]), "bytes": m["model_bytes"], "ns": m["eval_ns_per_point"],
            "what": describe_method(m["method"], m.get("details", {})),
        })
    return rows


def page_links(out_dir: Path, fit_dir: Path | None, fit_command: str | None = None) -> list[tuple[str, ...]]:
    """compare.json beside the page; the fit's report.html and calibration.h5 by relative path, with
    ``fit_command`` (the command that writes them) when they are not written yet."""
    import os

    links: list[tuple[str, ...]] = [("compare.json", "compare.json")]
    if fit_dir is not None:
        rel = Path(os.path.relpath(Path(fit_dir).resolve(), Path(out_dir).resolve())).as_posix()
        for name, what in (("report.html", "the fit report"), ("calibration.h5", "the calibration")):
            link: tuple[str, ...] = (f"{rel}/{name}", f"{name} ({what}, {rel}/)")
            if not (Path(fit_dir) / name).exists() and fit_command:
                link += (f"not written yet: {fit_command}",)
            links.append(link)
    return links


def write_html(path: Path, doc: dict[str, Any], prov: Mapping[str, Any] | None = None,
               links: Sequence[tuple[str, ...]] = (("compare.json", "compare.json"),)) -> Path:
    out = path.parent
    intro = (f"<p>{fmt_int(doc['n_selected'])} of {fmt_int(doc['n_points_total'])} points selected; "
             f"{fmt_int(doc['n_train'])} for training, {fmt_int(doc['n_holdout'])} held out and scored (seed "
             f"{doc['seed']}; {fmt_int(doc['n_holdout_outside_hull'])} held-out points beyond the training hull "
             "not scored). Every method is fitted on the same training points and scored on the same held-out "
             "points. Error e = ideal minus calibrated focal-plane point, in µm; the reference row is highlighted. "
             f"{S.tag(S.HO_RMS_XY)} combines x and y as sqrt(x&sup2; + y&sup2;); names as in docs/statistics.md of "
             "visnav-lab.</p>")
    table = table_html(METHOD_COLUMNS, method_rows(doc), highlight=doc["reference"], highlight_key="method",
                       table_id="methods")
    caps = {
        ERROR_MAPS: (f"{S.tag(S.HO_ERROR)} at every held-out point, one panel per method, on one logarithmic colour "
                     "scale: a factor of ten is the same step of colour for the best and the worst methods."),
        TRADEOFF: (f"{S.tag(S.HO_RMS_XY)} versus {S.tag(S.MODEL_BYTES)} (left) and {S.tag(S.EVAL_NS)} (right); each "
                   "point is labelled; methods whose points coincide share one marker."),
    }
    figures = []
    for (name, _plot), heading in zip(FIGURES, ("Error maps", "Accuracy, memory, cost")):
        figures.append(f"<h2>{heading}</h2>")
        figures.append(figure_html(out / name if (out / name).is_file() else None, re.sub(r"<[^>]+>", "", caps[name]),
                                   name=name, caption_html=caps[name]))
    body = "\n".join([intro, "<h2>Methods</h2>", table, *figures])
    prov = prov if prov is not None else provenance(None, {}, {})
    page = html_page(f"Calibration methods compared: {doc['session']}", body, prov, links=links)
    path.write_text(page, encoding="utf-8")
    return path


FIGURES = ((ERROR_MAPS, plot_error_maps), (TRADEOFF, plot_tradeoff))  # the page's figures, in order


def write_outputs(out_dir: Path, c: Comparison, doc: dict[str, Any], prov: Mapping[str, Any] | None = None,
                  links: Sequence[tuple[str, ...]] | None = None) -> list[Path]:
    """compare.json, the FIGURES' PNGs and compare.html (embedding them) into ``out_dir``."""
    paths = [write_json(out_dir / "compare.json", doc)]
    paths += [plot(c, out_dir / name) for name, plot in FIGURES]
    paths.append(write_html(out_dir / "compare.html", doc, prov,
                            links if links is not None else [("compare.json", "compare.json")]))
    return paths
