"""A navigation case as a folder: write it all or nothing, find its files, check them together."""

from __future__ import annotations

import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from visnav_lab.case.tables import (
    check_measurements,
    write_measurements,
    write_psd,
    write_truth,
)
from visnav_lab.case.target import parse_target, target_to_toml
from visnav_lab.errors import VisnavError
from visnav_lab.files import check_result_dir, replace_dir, temp_beside
from visnav_lab.nav.types import Measurements, Target, Trajectory

TARGET_NAME = "target.toml"
MEAS_NAME = "meas.csv"
TRUTH_NAME = "truth.csv"
PSD_NAME = "meas_psd.csv"
SCENARIO_NAME = "scenario.toml"


def _dcm(q: np.ndarray) -> np.ndarray:
    """C_s^m of q = [rho, q4] (DESIGN.md), written out here so checks do not share the estimators' code."""
    q = np.asarray(q, float)
    r, q4 = q[..., :3], q[..., 3]
    eye = np.eye(3)
    rx = np.zeros(q.shape[:-1] + (3, 3))
    rx[..., 0, 1], rx[..., 0, 2], rx[..., 1, 2] = -r[..., 2], r[..., 1], -r[..., 0]
    rx[..., 1, 0], rx[..., 2, 0], rx[..., 2, 1] = r[..., 2], -r[..., 1], r[..., 0]
    rr = np.einsum("...i,...i->...", r, r)
    return ((q4 ** 2 - rr)[..., None, None] * eye + 2 * np.einsum("...i,...j->...ij", r, r)
            - 2 * q4[..., None, None] * rx)


def beacon_depths(target: Target, truth: Trajectory) -> np.ndarray:
    """d3 of every beacon at every truth epoch (K, N): > 0 where the beacon is in front of the lens."""
    c_ms = _dcm(np.asarray(truth.q, float))
    d_m = np.asarray(truth.p_m, float)[:, None, :] + np.einsum("kij,nj->kni", c_ms, np.asarray(target.beacons_m))
    c_mf = np.asarray(target.sensor.C_focal_to_master, float).T
    return np.einsum("ij,knj->kni", c_mf, d_m)[..., 2]


def check_in_front(target: Target, meas: Measurements, truth: Trajectory, meas_name: str = MEAS_NAME,
                   lines: Mapping[tuple[int, int], int] | None = None) -> None:
    """VisnavError if a measured beacon is behind the sensor according to the truth at that epoch.

    Only epochs whose time is in the truth (to 1 us) are checked.
    """
    t_true = np.asarray(truth.t_s, float)
    t = np.asarray(meas.t_s, float)
    k_true = np.clip(np.searchsorted(t_true, t), 0, len(t_true) - 1)
    for shift in (0, -1):
        kk = np.clip(k_true + shift, 0, len(t_true) - 1)
        closer = np.abs(t_true[kk] - t) < np.abs(t_true[k_true] - t)
        k_true = np.where(closer, kk, k_true)
    match = np.abs(t_true[k_true] - t) < 1e-6
    if not match.any():
        return
    depth = beacon_depths(target, Trajectory(t_s=t_true[k_true[match]], q=np.asarray(truth.q)[k_true[match]],
                                             p_m=np.asarray(truth.p_m)[k_true[match]],
                                             v_mps=np.asarray(truth.v_mps)[k_true[match]],
                                             w_radps=np.asarray(truth.w_radps)[k_true[match]]))
    seen = np.isfinite(np.asarray(meas.xy_m, float)[match, :, 0])
    bad = np.argwhere(seen & (depth <= 0))
    if len(bad):
        i, j = bad[0]
        k = int(np.flatnonzero(match)[i])
        bid = int(target.beacon_ids[j])
        line = (lines or {}).get((k, int(j)))
        where = f"{meas_name}:{line}" if line else meas_name
        raise VisnavError(f"{where}: column 'beacon': beacon {bid} at t_s = {float(t[k])!r} is behind the sensor "
                          f"according to the truth (d3 = {float(depth[i, j]):.3g} m; {len(bad)} such rows)")


def _psd_array(psd: Any) -> np.ndarray:
    if isinstance(psd, Mapping):
        return np.stack([np.asarray(psd[k], float) for k in ("vx", "vy", "sum")], axis=-1)
    return np.asarray(psd, float)


def write_case(out_dir: str | Path, target: Target, meas: Measurements, truth: Trajectory | None = None,
               psd: Any = None, scenario_text: str | None = None) -> Path:
    """Write a case folder all or nothing: target.toml, meas.csv, truth.csv (if given), meas_psd.csv
    (``psd``: PSD voltages (K, N, 3) [vx, vy, sum] or a mapping of those three (K, N) arrays, NaN = not
    seen), scenario.toml (if given).  An earlier case in ``out_dir`` is replaced only after success;
    a folder holding other files is refused.  Inconsistent data is a VisnavError naming ``out_dir``.
    """
    out = check_result_dir(Path(out_dir), TARGET_NAME)
    try:
        check_measurements(target, meas)
    except ValueError as exc:
        raise VisnavError(f"{out_dir}: measurements do not fit the target: {exc}") from None
    text = target_to_toml(target, comment="Navigation case target (visnav-lab): docs/navigation.md")
    parse_target(text, f"{out_dir}/{TARGET_NAME}")  # what is written must read back
    if truth is not None:
        check_in_front(target, meas, truth, f"{out_dir}/{MEAS_NAME}")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_beside(out)
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        (tmp / TARGET_NAME).write_text(text, encoding="utf-8")
        write_measurements(tmp / MEAS_NAME, target, meas)
        if truth is not None:
            try:
                write_truth(tmp / TRUTH_NAME, truth)
            except ValueError as exc:
                raise VisnavError(f"{out_dir}: truth: {exc}") from None
        if psd is not None:
            try:
                write_psd(tmp / PSD_NAME, target, meas.t_s, _psd_array(psd), meas)
            except ValueError as exc:
                raise VisnavError(f"{out_dir}: psd: {exc}") from None
        if scenario_text is not None:
            (tmp / SCENARIO_NAME).write_text(scenario_text, encoding="utf-8")
        replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def beside(meas_path: str | Path, name: str) -> Path | None:
    """``name`` in the folder of the measurements, if it exists."""
    p = Path(meas_path).parent / name
    return p if p.is_file() else None
