"""``visnav-lab pose SESSION.h5 --cal CAL.h5 --out DIR``: the lab's end-to-end check of a calibration.

A sweep that reads four or more beacons at surveyed lab positions gives, at every gimbal point, the
calibrated image points of the beacons; the single-frame solver (GLSDC, ``visnav_lab.nav.pose``) turns
them into the sensor's attitude and position, compared here with the encoders and the surveyed pinhole.

Mapping to the navigation frames (docs/navigation.md):

* s = the lab frame (the beacons are surveyed in it: ``[geometry] beacon_m`` + ``extra_beacons_m``);
* m = f = the focal frame (``C_focal_to_master = I``);
* C_s^m = C_lab_to_focal = R3(yaw) R2(pitch) R1(roll) C0 (visnav_lab/geometry.py);
* p = C (0 - pinhole) = -(C sensor_m + lever_m): the lab origin seen from the pinhole, focal components
  (the pinhole is at sensor_m + C^T lever_m, geometry.pinhole_position: the lever arm turns with the sensor).

The calibration's x, y include the focal-plane bias of eq. 3 (geometry adds ``[geometry] bias_m`` to the
fit targets); ``CalibrationModel.image_point`` removes the bias the calibration was fitted with, giving the
ideal pinhole point the pose is solved from.

The focal-plane noise is a function of where a point falls on the focal plane: sigma(t)^2 = a + b t^2 + c t^4
(a, b, c >= 0, so smooth and non-decreasing) of t = |(x, y)| / f, the tangent of the point's off-axis angle,
since the calibration's error grows towards the edge of the field (on the fixture from 0.8 um on axis to
2.7 um at 45 deg). It is estimated from GLSDC's own residuals, never from the encoders: a first solve with the
calibration's cross-validated rms for all points, then, repeated until the sigmas settle (``NOISE_ITERATIONS``),
the squared residuals pooled in ``NOISE_BINS`` bins of t (equal counts), each bin's variance = sum |r|^2 / sum
(2 - leverage) (leverage = the point's share of the 6 solved parameters, tr(H_j P H_j^T), so a bin's degrees
of freedom are counted honestly), the polynomial fitted to the bins by non-negative least squares (weights
from each bin's degrees of freedom), and GLSDC solved again with every point weighted by its own sigma
(``solve_frames(point_sigma_m=...)``). The covariance is that weighted solve's inverse information. For
comparison ``pose.json`` keeps the single pooled sigma of the first solve (the calibration's rms times the
a-posteriori variance factor) and its statistics under ``summary.pooled``.

"Within 3 sigma of its own covariance" is reported two ways, each beside its Gaussian expectation
(:func:`three_sigma_statistics`): the fraction of points inside the 3-sigma ellipsoid of their 3x3 angle
covariance P, chi2_att = e^T P^-1 e <= 14.16 (the chi-square 3-dof quantile of 99.73 %, the probability of
|z| <= 3 in one dimension; expectation 99.73 %), and the fraction with all three angles within 3 sigma each
(a box; expectation 0.9973^3 = 99.19 % for uncorrelated angles, more for correlated ones by Sidak's
inequality). ``pose.csv`` carries chi2_att per point.

Outputs (all or nothing, ``check_result_dir``): ``pose.csv`` (one row per gimbal point),
``pose.json`` (statistics, provenance) and ``report.html``.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from visnav_lab import __version__
from visnav_lab.errors import VisnavError
from visnav_lab.files import check_result_dir, replace_dir, temp_beside
from visnav_lab.geometry import C0, lab_to_focal, pinhole_position
from visnav_lab.nav.types import Measurements, Sensor, Target

MIN_BEACONS = 4
MIN_DOF_VARIANCE = 20  # residual degrees of freedom needed to take the noise level from the residuals
NOISE_BINS = 8  # bins of the off-axis tangent t for the noise model (fewer when there are few residuals)
DOF_PER_BIN = 40  # residual degrees of freedom wanted per bin (a bin's variance then known to ~ +-22 %)
NOISE_POWERS = (0, 2, 4)  # sigma(t)^2 = sum c_i t^i, c_i >= 0
NOISE_ITERATIONS = 6  # at most: re-solve with the fitted sigmas until they change by < NOISE_TOLERANCE
NOISE_TOLERANCE = 0.005
NOISE_ALARM = 2.0  # a bin's residual sigma above this x the calibration's rms: a note that they do not fit
RESULT_MARKER = "pose.json"
CSV_COLUMNS = ("point", "roll_deg", "pitch_deg", "yaw_deg", "n_beacons", "status",
               "roll_est_deg", "pitch_est_deg", "yaw_est_deg", "roll_err_deg", "pitch_err_deg", "yaw_err_deg",
               "sig_roll_deg", "sig_pitch_deg", "sig_yaw_deg", "chi2_att",
               "sensor_err_x_m", "sensor_err_y_m", "sensor_err_z_m", "sig_sensor_x_m", "sig_sensor_y_m",
               "sig_sensor_z_m", "crb_att_x_deg", "crb_att_y_deg", "crb_att_z_deg")
ANGLES = ("roll", "pitch", "yaw")
P_3SIGMA = math.erf(3.0 / math.sqrt(2.0))  # 0.99730: P(|z| <= 3) of one Gaussian component


def gimbal_angles(C: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) in radians of C_lab_to_focal = R3(yaw) R2(pitch) R1(roll) C0 (...,3,3) -> (...,3)."""
    M = np.asarray(C, float) @ C0.T  # R3(yaw) R2(pitch) R1(roll): third row [s_p, -c_p s_r, c_p c_r]
    pitch = np.arcsin(np.clip(M[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(-M[..., 2, 1], M[..., 2, 2])
    yaw = np.arctan2(-M[..., 1, 0], M[..., 0, 0])  # first column [c_y c_p, -s_y c_p, s_p]
    return np.stack([roll, pitch, yaw], axis=-1)


def angle_jacobian(C: np.ndarray, h: float = 1e-7) -> np.ndarray:
    """d(roll, pitch, yaw)/d(phi) (...,3,3) for C(phi) = exp(-[phi x]) C (phi in focal = master axes)."""
    from visnav_lab.nav.rotations import quat_to_dcm, rotvec_to_quat

    C = np.asarray(C, float)
    cols = []
    for i in range(3):
        d = np.zeros(3)
        d[i] = h
        plus = gimbal_angles(quat_to_dcm(rotvec_to_quat(d)) @ C)
        minus = gimbal_angles(quat_to_dcm(rotvec_to_quat(-d)) @ C)
        cols.append(np.angle(np.exp(1j * (plus - minus))) / (2 * h))
    return np.stack(cols, axis=-1)


@dataclass
class PoseResult:
    out_dir: Path
    doc: dict[str, Any]
    rows: list[dict[str, Any]]


def _point_groups(points: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(point of each row, first row of each point): rows of one gimbal visit share plan_index
    (sweeps), else the commanded (roll, pitch, yaw)."""
    plan = np.asarray(points.get("plan_index", np.full(len(points["vx"]), -1.0)))
    if np.all(plan >= 0):
        keys = np.column_stack([plan, np.zeros_like(plan), np.zeros_like(plan)])
    else:
        keys = np.column_stack([points["roll_deg"], points["pitch_deg"], points["yaw_deg"]])
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # points in recorded order
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[inverse.ravel()], first[order]


def _calibration_sigma(cal: Any, cal_path: Path) -> float:
    """The calibration's cross-validated rms (m) at its chosen order, or a VisnavError."""
    from visnav_lab.case.tables import calibration_sigma

    sig = calibration_sigma(cal)
    if sig is None:
        raise VisnavError(f"{cal_path}: no usable order statistics (root attribute 'statistics') to take the "
                          "focal-plane noise from")
    return sig


def pose_session(session_path: str | Path, cal_path: str | Path, out_dir: str | Path, *,
                 progress: Callable[[int, int], None] | None = None,
                 command: Sequence[str] | None = None) -> PoseResult:
    """Solve the sensor pose at every gimbal point of a multi-beacon session; write the result directory."""
    from visnav_lab.calib import load
    from visnav_lab.case.tables import calibration_sum_threshold
    from visnav_lab.nav.bounds import (
        information_from_jacobian,
        invert_information,
        sigma_attitude_deg,
    )
    from visnav_lab.nav.measurement import jacobian
    from visnav_lab.session import read_session

    session_path, cal_path = Path(session_path), Path(cal_path)
    out = check_result_dir(Path(out_dir), RESULT_MARKER)
    session = read_session(session_path)
    cal = load(cal_path)
    g = session.rig.geometry
    pts = session.points
    ids_all = np.asarray(pts["beacon"], float)
    if not np.all(np.isfinite(ids_all)):
        raise VisnavError(f"{session_path}: /points/beacon has non-finite ids")
    beacon_ids = np.unique(ids_all.astype(int))
    if np.any(beacon_ids >= len(g.beacons_m)) or np.any(beacon_ids < 0):
        bad = int(beacon_ids[(beacon_ids >= len(g.beacons_m)) | (beacon_ids < 0)][0])
        raise VisnavError(f"{session_path}: /points/beacon names beacon {bad}, the rig ({session_path}:/rig_toml) "
                          f"has {len(g.beacons_m)} ([geometry] beacon_m is 0, extra_beacons_m 1..)")
    if len(beacon_ids) < MIN_BEACONS:
        raise VisnavError(f"{session_path}: reads {len(beacon_ids)} beacon(s) ({', '.join(map(str, beacon_ids))}); "
                          f"a pose needs >= {MIN_BEACONS} ([sweep] beacons)")
    lab_beacons = np.asarray(g.beacons_m, float)[beacon_ids]
    centred = lab_beacons - lab_beacons.mean(axis=0)
    if np.linalg.svd(centred, compute_uv=False)[-1] < 1e-6 * max(1.0, np.abs(centred).max()):
        raise VisnavError(f"{session_path}:/rig_toml: [geometry] beacons {', '.join(map(str, beacon_ids))} are "
                          "coplanar: a pose from them is ambiguous; survey a non-coplanar set")
    notes: list[str] = []
    cal_bias = np.asarray(cal.bias_m, float)
    if np.any(np.abs(cal_bias - np.asarray(g.bias_m, float)) > 1e-12):
        notes.append(f"the calibration was fitted on a rig with bias_m {cal_bias.tolist()}, the session's rig has "
                     f"{list(g.bias_m)}: the calibration's is removed (it is the one its x, y carry)")
    sigma = _calibration_sigma(cal, cal_path)
    f = cal.focal_length_m
    if abs(f - g.focal_length_m) > 1e-12 * f:
        notes.append(f"focal length: calibration {f} m, session rig {g.focal_length_m} m; the calibration's is used")
    sensor = Sensor(focal_length_m=f, sigma_m=sigma, rate_hz=1.0, C_focal_to_master=np.eye(3))
    target = Target(sensor=sensor, orbit=None, beacon_ids=beacon_ids, beacons_m=lab_beacons, settings={})

    point, first = _point_groups(pts)
    n_points = len(first)
    vx, vy, light = (np.asarray(pts[k], float) for k in ("vx", "vy", "sum"))
    x, y = cal.image_point(vx, vy)  # eq. 3's bias removed: the ideal pinhole point
    usable = (np.asarray(cal.in_domain(vx, vy), bool) & np.isfinite(x) & np.isfinite(y)
              & np.isfinite(light) & (light >= calibration_sum_threshold(cal))
              & (np.asarray(pts.get("saturated", np.zeros_like(vx))) != 1))
    xy = np.full((n_points, len(beacon_ids), 2), np.nan)
    col = np.searchsorted(beacon_ids, ids_all.astype(int))
    xy[point[usable], col[usable], 0] = x[usable]
    xy[point[usable], col[usable], 1] = y[usable]
    meas = Measurements(t_s=np.arange(n_points, dtype=float), xy_m=xy)

    tracker = _Progress(progress, len(meas.t_s), NOISE_ITERATIONS + 1)
    sol0 = _solve(meas, target, tracker, session_path)
    # the single pooled level (for comparison): GLSDC's a-posteriori variance factor, chi^2 pooled over every
    # solved point (sum chi2 / sum (2n - 6)) with the calibration's cross-validated rms for all points
    sol_ok = np.asarray(sol0.status) == "ok"
    dof_all = int(np.sum(2 * np.asarray(sol0.n_beacons)[sol_ok] - 6))
    factor2 = float(np.sum(np.asarray(sol0.chi2)[sol_ok]) / dof_all) if dof_all >= MIN_DOF_VARIANCE else 1.0
    sigma_cal, sigma = sigma, sigma * math.sqrt(factor2)
    pooled_sol = replace(sol0, cov=np.asarray(sol0.cov, float) * factor2)
    # the honest per-point level: sigma(t) fitted to the residuals, GLSDC re-solved with per-point weights
    t_off = np.hypot(xy[..., 0], xy[..., 1]) / f  # tangent of each point's off-axis angle (NaN: not seen)
    if dof_all >= MIN_DOF_VARIANCE:
        sol, noise = _fit_noise(meas, target, t_off, sol0, tracker, session_path)
    else:
        notes.append(f"only {dof_all} residual degrees of freedom: the calibration's rms is the noise level")
        sol, noise = sol0, {"form": "the calibration's cross-validated rms for every point (too few residuals)",
                            "iterations": 0}
    tracker.finish()
    worst = max((b["sigma_m"] for b in noise.get("bins", [])), default=0.0)
    if worst > NOISE_ALARM * sigma_cal:
        notes.append(f"the residuals reach {worst * 1e6:.3g} um rms (bins of the off-axis angle), {worst / sigma_cal:.2g} "
                     f"x the calibration's cross-validated {sigma_cal * 1e6:.3g} um: the calibration does not fit "
                     "this session (another sensor, bias or focal length?); the sigmas follow the residuals")

    roll_c = np.asarray(pts["roll_deg"], float)[first]
    pitch_c = np.asarray(pts["pitch_deg"], float)[first]
    yaw = np.asarray(pts["yaw_deg"], float)[first]
    enc_roll = np.asarray(pts.get("roll_meas_deg", roll_c), float)[first]
    enc_pitch = np.asarray(pts.get("pitch_meas_deg", pitch_c), float)[first]
    enc_roll = np.where(np.isfinite(enc_roll), enc_roll, roll_c)
    enc_pitch = np.where(np.isfinite(enc_pitch), enc_pitch, pitch_c)
    if not np.all(np.isfinite(np.asarray(pts.get("roll_meas_deg", [np.nan]), float))):
        notes.append("some points have no encoder reading: the commanded angles are used there")
    sensor_m = np.asarray(g.sensor_m, float)
    C_enc, p_true, pinhole = encoder_pose(g, enc_roll, enc_pitch, yaw)

    enc = np.column_stack([enc_roll, enc_pitch, yaw])
    ok, angles, err, sig_ang, s_err, sig_s, chi2_att = _errors(sol, C_enc, p_true, enc, pinhole)
    ok_p, _, err_p, sig_p, _, _, chi2_p = _errors(pooled_sol, C_enc, p_true, enc, pinhole)
    visible = meas.visible
    # the bound at the encoders' pose with the noise model's sigmas (a pooled sensor sigma without one)
    point_sigma = noise.get("point_sigma_m")
    info = information_from_jacobian(jacobian(C_enc, p_true, lab_beacons, sensor),
                                     sensor.sigma_m if point_sigma is None else point_sigma, visible)
    crb_att = sigma_attitude_deg(invert_information(info))

    n_ok = int(ok.sum())
    reasons: dict[str, int] = {}
    for s in np.asarray(sol.status).astype(str)[~ok]:
        reasons[s.split(":")[0]] = reasons.get(s.split(":")[0], 0) + 1

    def stats(e: np.ndarray, sig: np.ndarray | None, bound: np.ndarray | None, name: str, unit: str,
              scale: float = 1.0) -> dict[str, Any]:
        e = e[ok] * scale
        r: dict[str, Any] = {"quantity": name, "unit": unit}
        if len(e):
            r.update(rms=float(np.sqrt(np.mean(e**2))), max_abs=float(np.max(np.abs(e))), mean=float(np.mean(e)))
            if sig is not None:
                r["sigma_median"] = float(np.median(sig[ok]) * scale)
                r["rms_over_sigma"] = float(np.sqrt(np.mean((e / (sig[ok] * scale)) ** 2)))
                r["within_3sigma"] = float(np.mean(np.abs(e) <= 3 * sig[ok] * scale))
        if bound is not None and np.isfinite(bound).any():
            r["crb_median"] = float(np.nanmedian(bound) * scale)
        return r

    table = [stats(err[:, i], sig_ang[:, i], None, f"{ANGLES[i]} error", "deg") for i in range(3)]
    table += [stats(s_err[:, i], sig_s[:, i], None, f"sensor position error {a} (lab)", "mm", 1e3)
              for i, a in enumerate("xyz")]
    table += [stats(np.zeros(n_points), None, crb_att[:, i], f"attitude CRB, focal {a}", "deg")
              for i, a in enumerate("xyz")]
    for r in table[-3:]:
        for k in ("rms", "max_abs", "mean"):
            r.pop(k, None)
    summary = {"n_points": n_points, "n_solved": n_ok, "not_solved": reasons,
               **three_sigma_statistics(err[ok] / sig_ang[ok], chi2_att[ok]),
               "median_sigma_deg": (np.median(sig_ang[ok], axis=0).tolist() if n_ok else None),
               "calibration_cv_rms_m": sigma_cal, "residual_dof": dof_all,
               "noise_model": {k: v for k, v in noise.items() if k != "point_sigma_m"},
               "pooled": {"noise_sigma_m": sigma, "variance_factor": factor2,
                          **three_sigma_statistics(err_p[ok_p] / sig_p[ok_p], chi2_p[ok_p])}}
    rows = []
    n_beacons = np.asarray(sol.n_beacons, int)
    status = np.asarray(sol.status).astype(str)
    for k in range(n_points):
        vals = [k, roll_c[k], pitch_c[k], yaw[k], int(n_beacons[k]), status[k], *angles[k], *err[k], *sig_ang[k],
                chi2_att[k], *s_err[k], *sig_s[k], *crb_att[k]]
        rows.append(dict(zip(CSV_COLUMNS, vals)))
    inputs = {"session": session_path, "calibration": cal_path}
    from visnav_lab.report.page import provenance

    doc = {
        "command": "pose",
        "software_version": __version__,
        "provenance": provenance(command, inputs, {"noise_model": noise.get("form"),
                                                   "calibration_cv_rms_m": sigma_cal,
                                                   "dark_sum_threshold": calibration_sum_threshold(cal)}),
        "beacons": beacon_ids.tolist(),
        "beacons_lab_m": lab_beacons.tolist(),
        "sensor_m": sensor_m.tolist(),
        "lever_m": list(g.lever_m),
        "bias_removed_m": cal_bias.tolist(),
        "frames": "s = lab, m = f = focal (C_focal_to_master = I), C_s^m = R3(yaw) R2(pitch) R1(roll) C0, "
                  "p = C (0 - pinhole), pinhole = sensor_m + C^T lever_m",
        "summary": summary,
        "table": table,
        "notes": notes,
        "n_multistart": int(np.sum(sol.multistart)),
        "options": {"noise_bins": NOISE_BINS, "noise_powers": list(NOISE_POWERS),
                    "calibration_cv_rms_m": sigma_cal, "dark_sum_threshold": calibration_sum_threshold(cal)},
    }
    grid = {"roll_deg": roll_c, "pitch_deg": pitch_c, "yaw_deg": yaw, "values": {
        "roll error (deg)": err[:, 0], "pitch error (deg)": err[:, 1], "yaw error (deg)": err[:, 2],
        "|sensor position error| (mm)": np.linalg.norm(s_err, axis=1) * 1e3,
        "max |angle error| / sigma": np.max(np.abs(err) / sig_ang, axis=1),
        "attitude CRB, focal z (deg)": crb_att[:, 2]}}
    try:
        _write(out, doc, rows, grid, inputs, command)
    except OSError as exc:  # name the user's --out, not the temporary folder beside it
        from visnav_lab.files import is_disk_full

        why = "disk full" if is_disk_full(exc) else (exc.strerror or str(exc))
        raise VisnavError(f"{out_dir}: cannot write the result folder: {why} (nothing written)") from None
    return PoseResult(out, doc, rows)


def _solve(meas: Measurements, target: Target, progress: Callable[[int], None] | None,
           session_path: Path, point_sigma_m: np.ndarray | None = None) -> Any:
    """GLSDC (visnav_lab.nav.pose.solve_frames) on every point, in chunks for the progress bar
    (``progress(points done in this solve)``); ``point_sigma_m`` (K,N): each point's own sigma."""
    from dataclasses import fields

    try:
        from visnav_lab.nav.pose import PoseSolutions, solve_frames
    except ModuleNotFoundError as exc:
        if exc.name and "visnav_lab.nav.pose".startswith(exc.name):
            raise VisnavError("pose: visnav_lab.nav.pose (GLSDC) is not built in this version") from None
        raise
    K, chunk, parts = len(meas.t_s), 256, []
    for start in range(0, K, chunk):
        try:
            ps = None if point_sigma_m is None else point_sigma_m[start:start + chunk]
            parts.append(solve_frames(meas.xy_m[start:start + chunk], target.beacons_m, target.sensor,
                                      point_sigma_m=ps))
        except ValueError as exc:
            raise VisnavError(f"{session_path}: glsdc: {exc}") from None
        if progress is not None:
            progress(min(start + chunk, K))
    return PoseSolutions(*(np.concatenate([getattr(x, f.name) for x in parts]) for f in fields(PoseSolutions)))


class _Progress:
    """The progress bar over all solves: ``(done, total)`` with total = points x the most solves."""

    def __init__(self, progress: Callable[[int, int], None] | None, n_points: int, n_solves: int) -> None:
        self.progress, self.n, self.total, self.base = progress, n_points, n_points * n_solves, 0

    def __call__(self, done: int) -> None:
        if self.progress is not None:
            self.progress(self.base + done, self.total)
        if done >= self.n:
            self.base += self.n

    def finish(self) -> None:
        if self.progress is not None:
            self.progress(self.total, self.total)


def encoder_pose(g: Any, roll_deg: np.ndarray, pitch_deg: np.ndarray, yaw_deg: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(C_s^m, p, pinhole) per point from the gimbal's angles: the pose the navigation frames give the rig
    (s = lab, m = f): C = R3 R2 R1 C0, pinhole = sensor_m + C^T lever_m, p = C (0 - pinhole)."""
    r, pch, y = np.radians(roll_deg), np.radians(pitch_deg), np.radians(yaw_deg)
    C = lab_to_focal(r, pch, y)
    pinhole = pinhole_position(np.asarray(g.sensor_m, float), g.lever_m, r, pch, y)
    return C, -np.einsum("kij,kj->ki", C, pinhole), pinhole


def _errors(sol: Any, C_enc: np.ndarray, p_true: np.ndarray, enc_deg: np.ndarray, pinhole_m: np.ndarray
            ) -> tuple[np.ndarray, ...]:
    """(ok, angles, angle errors (deg), their sigma from the solver's covariance, pinhole position error in the
    lab (m) against ``pinhole_m`` (per point, or one lab point), its sigma, the angle errors' chi2 against their
    3x3 covariance (:func:`attitude_chi2`)) per point; NaN where not solved."""
    from visnav_lab.nav.rotations import quat_to_dcm, skew

    ok = np.asarray(sol.status) == "ok"
    q = np.asarray(sol.q, float)
    # unsolved points get the encoders' pose as a placeholder (their results are set to NaN below)
    C_est = np.where(ok[:, None, None], quat_to_dcm(np.where(ok[:, None], q, [0.0, 0.0, 0.0, 1.0])), C_enc)
    p_est = np.where(ok[:, None], np.asarray(sol.p_m, float), p_true)
    angles = np.degrees(gimbal_angles(C_est))
    err = (angles - enc_deg + 180.0) % 360.0 - 180.0
    # the solver's own covariance (GLSDC: the inverse information at its solution)
    P = np.where(ok[:, None, None], np.asarray(sol.cov, float), np.eye(6))
    G = angle_jacobian(C_est)
    P_ang = np.einsum("kij,kjl,kml->kim", G, P[:, :3, :3], G)
    sig_ang = np.degrees(np.sqrt(np.einsum("kii->ki", P_ang)))
    # sensor position in the lab: s = -C^T p, ds = C^T [p x] phi - C^T dp
    Ct = np.swapaxes(C_est, -1, -2)
    J = np.concatenate([Ct @ skew(p_est), -Ct], axis=-1)
    sig_s = np.sqrt(np.einsum("kii->ki", J @ P @ np.swapaxes(J, -1, -2)))
    s_err = -np.einsum("kij,kj->ki", Ct, p_est) - pinhole_m
    chi2_att = attitude_chi2(np.radians(np.where(ok[:, None], err, 0.0)), P_ang)
    for a in (angles, err, sig_ang, s_err, sig_s, chi2_att):
        a[~ok] = np.nan
    return ok, angles, err, sig_ang, s_err, sig_s, chi2_att


def chi2_3sigma(dof: int = 3) -> float:
    """The chi-square (``dof`` degrees of freedom) quantile of probability P_3SIGMA = 0.9973: the ellipsoid
    e^T P^-1 e <= it holds a Gaussian error with the probability that |z| <= 3 has in one dimension
    (14.16 for 3 dof)."""
    from scipy.stats import chi2

    return float(chi2.ppf(P_3SIGMA, dof))


def attitude_chi2(err: np.ndarray, P: np.ndarray) -> np.ndarray:
    """e^T P^-1 e (K,) of attitude errors against their 3x3 covariances (``bounds.nees``)."""
    from visnav_lab.nav.bounds import nees

    return nees(err, P)


def three_sigma_statistics(z: np.ndarray, chi2_att: np.ndarray) -> dict[str, Any]:
    """The two ways of reading 'within 3 sigma of its own covariance' over solved points, each with its
    expectation for an honest Gaussian covariance, from the angle errors over their one-sigma ``z`` (K,3) and
    their chi2 against the 3x3 covariance ``chi2_att`` (K,):

    * inside the 3-sigma ellipsoid: chi2_att <= chi2_3sigma(3) = 14.16, expectation P_3SIGMA = 99.73 %;
    * all three angles within 3 sigma each: expectation P_3SIGMA^3 = 99.19 % for uncorrelated angles, and
      at least that for correlated ones (Sidak's inequality), so 99.19 % is the lower bound of the
      expectation (a box, the issue's wording read per angle).

    Also the fraction per angle (expectation 99.73 % each), rms(z) per angle (1), the mean chi2 (3, the
    attitude NEES). Fractions and rms are None when no point was solved."""
    z, c2 = np.asarray(z, float).reshape(-1, 3), np.asarray(chi2_att, float).ravel()
    thr = chi2_3sigma(3)
    out: dict[str, Any] = {
        "chi2_att_3sigma": thr, "expected_fraction_in_3sigma_ellipsoid": P_3SIGMA,
        "expected_fraction_all_angles_within_3sigma": P_3SIGMA**3,
        "expected_fraction_within_3sigma_per_angle": P_3SIGMA}
    n = len(z)
    all_in, inside = np.all(np.abs(z) <= 3, axis=1), c2 <= thr
    out.update(
        fraction_in_3sigma_ellipsoid=float(inside.mean()) if n else None,
        n_outside_3sigma_ellipsoid=int(n - inside.sum()),
        mean_chi2_att=float(c2.mean()) if n else None,
        fraction_all_angles_within_3sigma=float(all_in.mean()) if n else None,
        n_outside_all_angles_3sigma=int(n - all_in.sum()),
        fraction_within_3sigma_per_angle=np.mean(np.abs(z) <= 3, axis=0).tolist() if n else None,
        rms_over_sigma_per_angle=np.sqrt(np.mean(z**2, axis=0)).tolist() if n else None)
    return out


def _residual_terms(sol: Any, meas: Measurements, target: Target, point_sigma: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(used (K,N) bool, squared residual |r_kj|^2 (m^2), degrees of freedom 2 - leverage_kj) of the points of
    solved epochs; leverage = tr(H_j P H_j^T) with H_j = dh_j/d[phi, p] / sigma_kj (sums to 6 per epoch)."""
    from visnav_lab.nav.measurement import image_points, jacobian

    ok = np.asarray(sol.status) == "ok"
    used = meas.visible & ok[:, None]
    e2 = np.zeros(used.shape)
    dof = np.zeros(used.shape)
    if ok.any():
        q, p = np.asarray(sol.q, float)[ok], np.asarray(sol.p_m, float)[ok]
        X, sensor = target.beacons_m, target.sensor
        r = np.asarray(meas.xy_m, float)[ok] - image_points(q, p, X, sensor)
        H = jacobian(q, p, X, sensor) / np.where(used[ok], point_sigma[ok], np.inf)[..., None, None]
        lev = np.einsum("knai,kij,knaj->kn", H, np.asarray(sol.cov, float)[ok], H)
        e2[ok] = np.where(used[ok], np.sum(np.where(used[ok][..., None], r, 0.0) ** 2, axis=-1), 0.0)
        dof[ok] = np.where(used[ok], 2.0 - lev, 0.0)
    return used, e2, dof


def radial_noise_fit(t: np.ndarray, e2: np.ndarray, dof: np.ndarray, n_bins: int,
                     powers: Sequence[int] = NOISE_POWERS) -> tuple[np.ndarray, list[dict[str, float]]]:
    """sigma(t)^2 = sum_i c_i t^powers[i], c_i >= 0, fitted to squared residuals ``e2`` with degrees of freedom
    ``dof`` (1-D, one per point) pooled in ``n_bins`` bins of ``t`` of equal counts: each bin's variance is
    sum e2 / sum dof (relative error sqrt(2 / dof)), the fit non-negative least squares weighted by that.
    Returns (c, the bins: t range, points, dof, sigma_m). Fewer bins than powers use the first powers only."""
    from scipy.optimize import nnls

    n_bins = max(1, min(int(n_bins), len(t)))
    edges = np.quantile(t, np.linspace(0.0, 1.0, n_bins + 1))
    b = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, n_bins - 1)
    bins, rows, rhs, wts = [], [], [], []
    for i in range(n_bins):
        sel = b == i
        d = float(dof[sel].sum())
        if not sel.any() or d <= 0:
            continue
        s2 = float(e2[sel].sum()) / d
        tc = float(np.sqrt(np.mean(t[sel] ** 2)))
        bins.append({"t_min": float(t[sel].min()), "t_max": float(t[sel].max()), "t_rms": tc,
                     "n_points": int(sel.sum()), "dof": d, "sigma_m": math.sqrt(s2)})
        rows.append([tc**k for k in powers])
        rhs.append(s2)
        wts.append(math.sqrt(d / 2.0) / max(s2, 1e-300))
    k = min(len(powers), len(rows))
    A = np.asarray(rows, float)[:, :k] * np.asarray(wts)[:, None]
    c_fit, _ = nnls(A, np.asarray(rhs) * np.asarray(wts))
    c = np.zeros(len(powers))
    c[:k] = c_fit
    for row in bins:
        row["model_sigma_m"] = math.sqrt(max(float(radial_sigma2(c, row["t_rms"], powers)), 0.0))
    return c, bins


def radial_sigma2(c: np.ndarray, t: Any, powers: Sequence[int] = NOISE_POWERS) -> Any:
    """sigma(t)^2 of the radial noise model's coefficients ``c``."""
    t = np.asarray(t, float)
    return sum(ci * t**k for ci, k in zip(c, powers))


def _fit_noise(meas: Measurements, target: Target, t_off: np.ndarray, sol0: Any,
               progress: Callable[[int], None] | None, session_path: Path) -> tuple[Any, dict[str, Any]]:
    """The per-point noise model (module docstring) and GLSDC weighted by it: (solution, model for pose.json,
    with ``point_sigma_m`` (K,N) the sigmas used)."""
    seen = meas.visible
    sigma = np.where(seen, target.sensor.sigma_m, np.nan)
    sol, c, bins, it = sol0, np.zeros(len(NOISE_POWERS)), [], 0
    floor2 = 0.0
    for it in range(1, NOISE_ITERATIONS + 1):
        used, e2, dof = _residual_terms(sol, meas, target, sigma)
        n_bins = max(1, min(NOISE_BINS, int(dof[used].sum() // DOF_PER_BIN)))
        c, bins = radial_noise_fit(t_off[used], e2[used], dof[used], n_bins)
        floor2 = 0.25 * min(b["sigma_m"] for b in bins) ** 2  # no point weighs more than (2 x the best bin)^2
        new = np.where(seen, np.sqrt(np.maximum(radial_sigma2(c, np.where(seen, t_off, 0.0)), floor2)), np.nan)
        change = float(np.nanmax(np.abs(new / sigma - 1.0)))
        sigma = new
        sol = _solve(meas, target, progress, session_path, np.where(seen, sigma, 1.0))
        if change < NOISE_TOLERANCE:
            break
    ok = np.asarray(sol.status) == "ok"
    dof_w = float(np.sum(2 * np.asarray(sol.n_beacons)[ok] - 6))
    return sol, {
        "form": "sigma(t)^2 = c0 + c2 t^2 + c4 t^4 (c >= 0), t = |(x, y)| / f = tan(off-axis angle); from GLSDC's "
                "residuals pooled in bins of t, GLSDC re-solved with each point's sigma",
        "powers": list(NOISE_POWERS), "coefficients_m2": c.tolist(), "floor_sigma_m": math.sqrt(floor2),
        "bins": bins, "iterations": it,
        "sigma_m_range": [float(np.nanmin(sigma[seen])), float(np.nanmax(sigma[seen]))] if seen.any() else None,
        "chi2_per_dof": float(np.sum(np.asarray(sol.chi2)[ok]) / dof_w) if dof_w > 0 else None,
        "point_sigma_m": sigma,
    }


def _cell(v: Any) -> str:
    if isinstance(v, (float, np.floating)):
        return "" if not math.isfinite(float(v)) else repr(float(v))
    return str(v)


def _write(out: Path, doc: dict[str, Any], rows: list[dict[str, Any]], grid: dict[str, Any],
           inputs: dict[str, Path], command: Sequence[str] | None) -> None:
    from visnav_lab.report.nav_report import pose_page
    from visnav_lab.tasks.navigate import json_safe

    page = pose_page(doc, grid, "pose.csv", "pose.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_beside(out)
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        with (tmp / "pose.csv").open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(CSV_COLUMNS)
            for r in rows:
                w.writerow([_cell(r[c]) for c in CSV_COLUMNS])
        (tmp / "pose.json").write_text(json.dumps(json_safe(doc), indent=2, allow_nan=False) + "\n",
                                       encoding="utf-8")
        (tmp / "report.html").write_text(page, encoding="utf-8")
        replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def summary_lines(result: PoseResult) -> list[str]:
    """What ``visnav-lab pose`` prints."""
    s = result.doc["summary"]
    t = {r["quantity"]: r for r in result.doc["table"]}
    lines = [(f"pose: solved {s['n_solved']} of {s['n_points']} gimbal points with beacons "
              f"{', '.join(map(str, result.doc['beacons']))}")]
    if s["n_solved"]:
        lines.append("angle error rms roll/pitch/yaw " + "/".join(f"{t[f'{a} error']['rms']:.3g}" for a in ANGLES)
                     + " deg, max " + "/".join(f"{t[f'{a} error']['max_abs']:.3g}" for a in ANGLES) + " deg")
        lines.append(f"within 3 sigma of its own covariance: {100 * s['fraction_in_3sigma_ellipsoid']:.1f} % inside "
                     f"the 3-sigma ellipsoid (chi2 3 dof <= {s['chi2_att_3sigma']:.2f}; Gaussian expectation "
                     f"{100 * s['expected_fraction_in_3sigma_ellipsoid']:.2f} %), "
                     f"{100 * s['fraction_all_angles_within_3sigma']:.1f} % with all three angles within 3 sigma "
                     f"each (expectation >= {100 * s['expected_fraction_all_angles_within_3sigma']:.2f} %)")
        nm = s.get("noise_model") or {}
        if nm.get("sigma_m_range"):
            lo, hi = nm["sigma_m_range"]
            lines.append(f"focal-plane sigma {lo * 1e6:.3g}-{hi * 1e6:.3g} um from the centre to the edge of the "
                         f"field (fitted to the residuals); rms(error/sigma) roll/pitch/yaw "
                         + "/".join(f"{v:.3g}" for v in s["rms_over_sigma_per_angle"]))
        lines.append("sensor position error rms x/y/z " + "/".join(
            f"{t[f'sensor position error {a} (lab)']['rms']:.3g}" for a in "xyz") + " mm")
    lines.append(f"report: {result.out_dir / 'report.html'}")
    return lines
