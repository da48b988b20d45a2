"""What ``visnav-lab info calibration.h5`` says: order, domain, source session, statistics.

Plain functions over a loaded ``CalibrationModel`` (its ``meta`` holds the
root attributes of calibration.h5, docs/calibration-format.md); no file I/O.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from visnav_lab.calib.model import CalibrationModel


def _text(v: Any) -> Any:
    return v.decode() if isinstance(v, bytes) else v


def _json(meta: dict[str, Any], key: str) -> dict[str, Any]:
    raw = _text(meta.get(key))
    if not raw:
        return {}
    try:
        out = json.loads(raw)
    except (TypeError, ValueError):
        return {}
    return out if isinstance(out, dict) else {}


def hull_area(hull: np.ndarray) -> float:
    """Area of a counter-clockwise polygon (shoelace), in (Vx, Vy) units squared."""
    if len(hull) < 3:
        return 0.0
    x, y = hull[:, 0], hull[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def describe_calibration(model: CalibrationModel, path: str) -> list[str]:
    """The lines ``info`` prints for a calibration file."""
    meta = {k: _text(v) for k, v in model.meta.items()}
    stats = _json(meta, "statistics")
    selection = _json(meta, "selection") or stats.get("selection", {})
    orders = [o for o in stats.get("orders", []) if isinstance(o, dict) and "order" in o]
    fitted = sorted(int(o["order"]) for o in orders)
    lines = [
        f"calibration: {path}",
        f"format: {meta.get('format')} v{meta.get('format_version')}, "
        f"written by visnav-lab {meta.get('software_version')}, created {meta.get('created_utc')}",
        f"order: {model.order} ({len(model.a)} coefficients per axis)"
        + (f"; fitted orders {fitted[0]}..{fitted[-1]}" if fitted else "")
        + (f"; rule: {meta['auto_rule']}" if meta.get("auto_rule") else ""),
        f"focal length: {model.focal_length_m:g} m",
    ]
    hull = np.asarray(model.domain_hull, float)
    if hull.size:
        lines.append(f"domain: Vx {hull[:, 0].min():.4g} .. {hull[:, 0].max():.4g}, "
                     f"Vy {hull[:, 1].min():.4g} .. {hull[:, 1].max():.4g} "
                     + _domain_text(model, hull))
    source = meta.get("source_session") or stats.get("session")
    sha = meta.get("source_sha256")
    lines.append(f"source session: {source or '-'}" + (f" (sha256 {sha[:16]}...)" if sha else ""))
    used, total = stats.get("n_points_used"), stats.get("n_points_total")
    if used is not None and total is not None:
        dropped = selection.get("dropped", {}) if isinstance(selection.get("dropped"), dict) else {}
        why = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in dropped.items() if v)
        lines.append(f"points: {used} of {total} used" + (f" (dropped: {why})" if why else ""))
    chosen = next((o for o in orders if int(o["order"]) == model.order), None)
    if chosen is not None:
        def um(key: str) -> str:
            v = chosen.get(key)
            return f"{v * 1e6:.3g}" if isinstance(v, (int, float)) else "?"

        lines.append(f"statistics at order {model.order}: fit std x {um('fit_std_x_m')} um, y {um('fit_std_y_m')} um; "
                     f"cross-validated rms x {um('cv_rms_x_m')} um, y {um('cv_rms_y_m')} um; "
                     f"max |error| x {um('max_abs_x_m')} um, y {um('max_abs_y_m')} um")
    remedy = _json(meta, "remedy")
    row = next((r for r in remedy.get("orders", []) if isinstance(r, dict) and r.get("order") == model.order), None)
    if row is not None:
        lines.append(f"roughness penalty at order {model.order}: mu {float(row.get('roughness', 0)):g} "
                     f"(chosen by cross-validation), {float(row.get('effective_dof', float('nan'))):.0f} effective "
                     f"degrees of freedom of {len(model.a)}")
    forced = remedy.get("forced_order")
    if isinstance(forced, dict) and forced.get("verdict"):
        lines.append(("" if forced.get("usable") else "warning: ") + str(forced["verdict"]))
    if meta.get("ridge_rel") is not None:
        lines.append(f"ridge: relative {float(meta['ridge_rel']):g}"
                     + (f" (absolute {float(meta['ridge']):.3g})" if meta.get("ridge") is not None else ""))
    return lines


def _domain_text(model: CalibrationModel, hull: np.ndarray) -> str:
    """How ``in_domain`` decides (``model.Domain``): within reach of a fitted point, inside their hull."""
    dom = model.domain
    if dom is None:
        return f"(convex hull of {len(hull)} vertices, area {hull_area(hull):.3g}; no fitted points stored)"
    from visnav_lab.calib.model import DOMAIN_REACH

    return (f"(within {DOMAIN_REACH:g} x the nearest-neighbour spacing, median "
            f"{float(np.median(dom.radius)) / DOMAIN_REACH:.3g} V, of one of the {len(dom.points)} fitted points, "
            f"inside their convex hull of {len(hull)} vertices, area {hull_area(hull):.3g})")
