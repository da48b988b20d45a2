"""GLSDC against OpenCV's PnP solvers on the same Monte-Carlo frames, each measured against the Cramer-Rao bound.

Frames: attitudes uniform on SO(3), positions uniform in range inside a cone about the boresight, image points
from :func:`visnav_lab.nav.measurement.image_points` plus isotropic focal-plane noise ``sensor.sigma_m``.

OpenCV's camera frame is our focal frame: X_cam = R X^s + t with R = C_m^f C_s^m and t = C_m^f p, and its
normalised image coordinates are d1/d3 = -x/f, d2/d3 = -y/f. The camera matrix is diag(F, F, 1) with F = 1000 px
(NOTES: with the identity matrix ITERATIVE and solvePnPRefineLM stop early, their tolerances being in pixels).

Per method and frame the 6-vector error e = [attitude_error (rad, master axes), p_est - p (m)] is compared with
the bound at the truth, P = J^-1:
- failure: no finite answer, or |e_i| > 5 sqrt(P_ii) on any axis;
- error_over_crb: sqrt(mean(e^T J e) / 6) over the frames that did not fail (1 = efficient);
- axis_ratio_max: the largest, over the 6 axes, of std(e_i / sqrt(P_ii)) over those frames;
- success_flag_but_failed: OpenCV said success (or GLSDC said "ok") on a failed frame;
- us_per_pose: CPU time of this process per pose (best of the repeats; see ``compare``);
- reprojection_caught: of the failed frames with a finite answer, the fraction whose reprojection chi^2 exceeds
  its chi^2(2N - 6) level at p = 1e-6 (a check that needs no truth; OpenCV's success flag is never trusted).
No I/O: the tables are returned as data (``bench_nav.bench_pose`` and docs/navigation.md use them).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation
from scipy.stats import chi2 as chi2_dist

from visnav_lab.nav import pose
from visnav_lab.nav.bounds import information, invert_information
from visnav_lab.nav.measurement import image_points
from visnav_lab.nav.rotations import attitude_error, dcm_to_quat, from_scipy, quat_mul, quat_to_dcm, rotvec_to_quat
from visnav_lab.nav.types import Sensor

Array = NDArray[np.float64]
_clock = time.process_time
"""Times are this process's CPU seconds: on a shared machine wall time mostly measures the other jobs."""
F_PX = 1000.0
C_FOCAL_TO_MASTER = np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]]).T  # focal +Z (boresight) = master +X
PAPER_BEACONS = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]])
CLOSE_BEACONS = np.array(
    [[0.5, 0, 0], [-0.5, 0.2, 0.1], [0, 0.5, -0.1], [0.1, -0.5, 0.2], [0.2, 0.1, 0.5], [-0.1, -0.2, -0.5]]
)


@dataclass(frozen=True)
class Geometry:
    """A Monte-Carlo geometry: beacons (N,3), sensor, range interval (m), cone half-angle about the boresight."""

    name: str
    beacons_m: Array
    sensor: Sensor
    range_m: tuple[float, float]
    cone_deg: float = 25.0


def _paper_sensor(noise_scale: float) -> tuple[Sensor, str]:
    """(the paper's sensor, f = 0.01 m, noise 0.01/3000 m times ``noise_scale``; the name's noise tag)."""
    s = Sensor(0.01, 0.01 / 3000 * noise_scale, 4.0, C_FOCAL_TO_MASTER)
    return s, ("" if noise_scale == 1 else f", noise x{noise_scale:g}")


def paper_geometry(noise_scale: float = 1.0) -> Geometry:
    """The paper's layout (1 m on the axes and [1,1,1]) at 30-100 m, noise 0.01/3000 m on f = 0.01 m (x scale)."""
    s, tag = _paper_sensor(noise_scale)
    return Geometry(f"paper: 4 beacons 1 m apart, 30-100 m{tag}", PAPER_BEACONS, s, (30.0, 100.0))


def close_geometry(noise_scale: float = 1.0) -> Geometry:
    """Well conditioned: 6 non-coplanar beacons within 0.5 m of the origin, seen from 3-5 m."""
    s, tag = _paper_sensor(noise_scale)
    return Geometry(f"close: 6 beacons, 3-5 m{tag}", CLOSE_BEACONS, s, (3.0, 5.0))


@dataclass(frozen=True)
class Frames:
    """Truth (q (K,4), p (K,3)), noisy image points xy (K,N,2) and the information at the truth J (K,6,6)."""

    q: Array
    p_m: Array
    xy_m: Array
    J: Array


def make_frames(geom: Geometry, n: int, seed: int = 0) -> Frames:
    """n random frames of ``geom`` (see the module docstring)."""
    rng = np.random.default_rng(seed)
    q = from_scipy(Rotation.random(n, random_state=rng))
    axis = np.column_stack([rng.standard_normal((n, 2)), np.zeros(n)])
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    tilt = np.radians(geom.cone_deg) * np.sqrt(rng.uniform(size=n))
    d_f = Rotation.from_rotvec(axis * tilt[:, None]).apply([0.0, 0.0, 1.0])
    p = (d_f @ np.asarray(geom.sensor.C_focal_to_master).T) * rng.uniform(*geom.range_m, n)[:, None]
    xy = image_points(q, p, geom.beacons_m, geom.sensor)
    xy = xy + rng.standard_normal(xy.shape) * geom.sensor.sigma_m
    return Frames(q, p, xy, information(q, p, geom.beacons_m, geom.sensor))


@dataclass(frozen=True)
class MethodResult:
    """One method on all frames: q, p (NaN where no answer), claimed success (K,), seconds per pose."""

    name: str
    q: Array
    p_m: Array
    claimed_ok: NDArray[np.bool_]
    s_per_pose: float
    note: str = ""


def camera_matrix(f_px: float = F_PX) -> Array:
    return np.diag([f_px, f_px, 1.0])


def to_pixels(xy_m: Array, sensor: Sensor, f_px: float = F_PX) -> Array:
    """OpenCV pixel coordinates (principal point 0) of our focal-plane points: f_px (-x/f, -y/f)."""
    return -np.asarray(xy_m, float) / sensor.focal_length_m * f_px


def to_opencv_pose(q: Array, p: Array, sensor: Sensor) -> tuple[Array, Array]:
    """(rvec (K,3), tvec (K,3)) of OpenCV for our (q, p)."""
    C_mf = np.asarray(sensor.C_focal_to_master, float).T
    R = C_mf @ quat_to_dcm(q)
    return Rotation.from_matrix(R).as_rotvec(), p @ C_mf.T


def from_opencv_pose(rvec: Array, tvec: Array, sensor: Sensor) -> tuple[Array, Array]:
    """(q, p) from OpenCV's rvec/tvec (K,3); NaN rows stay NaN."""
    rvec, tvec = np.asarray(rvec, float), np.asarray(tvec, float)
    good = np.all(np.isfinite(rvec), axis=-1) & np.all(np.isfinite(tvec), axis=-1)
    R = Rotation.from_rotvec(np.where(good[:, None], rvec, 0.0)).as_matrix()
    C_fm = np.asarray(sensor.C_focal_to_master, float)
    q = dcm_to_quat(C_fm @ R)
    p = tvec @ C_fm.T
    return np.where(good[:, None], q, np.nan), np.where(good[:, None], p, np.nan)


def _opencv_loop(
    name: str, frames: Frames, geom: Geometry, call: Callable[[Array, Array, int], tuple[bool, Array, Array]],
    note: str = "", f_px: float = F_PX,
) -> MethodResult:
    K = len(frames.q)
    px = to_pixels(frames.xy_m, geom.sensor, f_px)
    rv, tv = np.full((K, 3), np.nan), np.full((K, 3), np.nan)
    ok = np.zeros(K, bool)
    t0 = _clock()
    for k in range(K):
        try:
            good, r, t = call(px[k], np.ascontiguousarray(geom.beacons_m), k)
        except cv2.error:
            continue
        if good and r is not None:
            ok[k] = True
            rv[k], tv[k] = np.ravel(r), np.ravel(t)
    dt = (_clock() - t0) / K
    q, p = from_opencv_pose(rv, tv, geom.sensor)
    return MethodResult(name, q, p, ok, dt, note)


def guess_from_truth(frames: Frames, seed: int = 1, angle_deg: float = 2.0, range_error: float = 0.05) -> tuple[Array, Array]:
    """A prior for the methods that need one: truth rotated by ``angle_deg`` about a random axis, range +5 %."""
    rng = np.random.default_rng(seed)
    axis = rng.standard_normal((len(frames.q), 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    q = quat_mul(rotvec_to_quat(axis * np.radians(angle_deg)), frames.q)
    return q, frames.p_m * (1 + range_error)


def run_opencv(method: str, frames: Frames, geom: Geometry) -> MethodResult:
    """One of OPENCV_METHODS on every frame (one call per frame).

    A "_unit_K" suffix runs the method with the identity camera matrix (normalised coordinates) instead of
    f = 1000 px, to show the early stop of OpenCV's pixel-based tolerances (NOTES-navigation.md)."""
    base, unit = (method[: -len("_unit_K")], True) if method.endswith("_unit_K") else (method, False)
    f_px = 1.0 if unit else F_PX
    Kc = camera_matrix(f_px)
    n = len(geom.beacons_m)
    kn = "; camera matrix = identity" if unit else ""
    if base in ("sqpnp", "epnp", "ap3p", "iterative"):
        flag = {"sqpnp": cv2.SOLVEPNP_SQPNP, "epnp": cv2.SOLVEPNP_EPNP, "ap3p": cv2.SOLVEPNP_AP3P,
                "iterative": cv2.SOLVEPNP_ITERATIVE}[base]
        use = slice(0, 4) if base == "ap3p" else slice(0, n)
        note = "beacons 1-4 only (AP3P takes 4 points)" if base == "ap3p" and n > 4 else ""
        return _opencv_loop(method, frames, geom, lambda px, X, k: cv2.solvePnP(X[use], px[use], Kc, None, flags=flag),
                            note + kn, f_px)
    if base == "iterative_guess":
        rg, tg = to_opencv_pose(*guess_from_truth(frames), geom.sensor)

        def call(px: Array, X: Array, k: int) -> tuple[bool, Array, Array]:
            return cv2.solvePnP(X, px, Kc, None, rg[k].copy(), tg[k].copy(), useExtrinsicGuess=True,
                                flags=cv2.SOLVEPNP_ITERATIVE)

        return _opencv_loop(method, frames, geom, call, "guess: truth rotated 2 deg, range +5 %" + kn, f_px)
    if base == "sqpnp_lm":
        def call2(px: Array, X: Array, k: int) -> tuple[bool, Array, Array]:
            good, r, t = cv2.solvePnP(X, px, Kc, None, flags=cv2.SOLVEPNP_SQPNP)
            if not good:
                return good, r, t
            r, t = cv2.solvePnPRefineLM(X, px, Kc, None, r, t)
            return True, r, t

        return _opencv_loop(method, frames, geom, call2, kn.lstrip("; "), f_px)
    raise ValueError(f"unknown PnP method {method!r} (known: {', '.join(OPENCV_METHODS)})")


OPENCV_METHODS = ("sqpnp", "sqpnp_lm", "epnp", "ap3p", "iterative", "iterative_guess", "sqpnp_lm_unit_K",
                  "iterative_guess_unit_K")


def run_glsdc(frames: Frames, geom: Geometry, repeat: int = 1) -> MethodResult:
    """GLSDC batched over all frames (best time of ``repeat`` runs)."""
    best = np.inf
    for _ in range(repeat):
        t0 = _clock()
        sol = pose.solve_frames(frames.xy_m, geom.beacons_m, geom.sensor)
        best = min(best, _clock() - t0)
    n_ms = int(sol.multistart.sum())
    return MethodResult("glsdc", sol.q, sol.p_m, sol.ok, best / len(frames.q),
                        f"batched; {n_ms} frames needed the multi-start" if n_ms else "batched")


def time_glsdc_per_call(frames: Frames, geom: Geometry, n: int = 100) -> float:
    """Seconds per pose of GLSDC called one frame at a time (Python overhead included)."""
    n = min(n, len(frames.q))
    t0 = _clock()
    for k in range(n):
        pose.solve_frame(frames.xy_m[k], geom.beacons_m, geom.sensor)
    return (_clock() - t0) / n


def evaluate(result: MethodResult, frames: Frames, geom: Geometry) -> dict[str, float | int | str]:
    """The comparison metrics of the module docstring for one method."""
    e = np.concatenate([attitude_error(result.q, frames.q), result.p_m - frames.p_m], axis=-1)
    sig = np.sqrt(np.einsum("kii->ki", invert_information(frames.J)))
    z = e / sig
    finite = np.all(np.isfinite(e), axis=-1)
    failed = ~finite | np.any(~(np.abs(z) <= 5), axis=-1)
    good = ~failed
    m2 = np.einsum("ki,kij,kj->k", np.where(good[:, None], e, 0), frames.J, np.where(good[:, None], e, 0))
    n_good = int(good.sum())
    # reprojection check (no truth needed)
    X, s = geom.beacons_m, geom.sensor
    qh = np.where(finite[:, None], result.q, [0, 0, 0, 1.0])
    ph = np.where(finite[:, None], result.p_m, 0)
    chi2 = np.sum(((image_points(qh, ph, X, s) - frames.xy_m) / s.sigma_m) ** 2, axis=(-2, -1))
    caught = chi2 > chi2_dist.isf(1e-6, 2 * len(X) - 6)
    fin_fail = failed & finite
    return {
        "frames": int(len(e)),
        "error_over_crb": float(np.sqrt(m2[good].mean() / 6)) if n_good else float("nan"),
        "axis_ratio_max": float(np.max(z[good].std(axis=0))) if n_good > 1 else float("nan"),
        "failure_rate": float(failed.mean()),
        "failures": int(failed.sum()),
        "success_flag_but_failed": int((result.claimed_ok & failed).sum()),
        "reprojection_caught": float(caught[fin_fail].mean()) if fin_fail.any() else float("nan"),
        "us_per_pose": result.s_per_pose * 1e6,
        "note": result.note,
    }


def _faster(a: MethodResult | None, b: MethodResult) -> MethodResult:
    return b if a is None or b.s_per_pose < a.s_per_pose else a


def compare(geom: Geometry, n: int = 1000, seed: int = 0, methods: tuple[str, ...] = OPENCV_METHODS,
            repeat: int = 1, speed_repeat: int | None = None) -> dict[str, object]:
    """GLSDC and each OpenCV method on the same ``n`` frames of ``geom``: {"geometry", "frames", "methods": {...}}.

    Times are the best of ``repeat`` runs over all frames; GLSDC and SQPNP (the speed comparison) are timed
    alternately, ``speed_repeat`` (default ``repeat``) times each, so that both see the same machine load.
    """
    frames = make_frames(geom, n, seed)
    rows: dict[str, dict[str, float | int | str]] = {}
    speed_repeat = repeat if speed_repeat is None else speed_repeat
    best: dict[str, MethodResult | None] = {"glsdc": None, "sqpnp": None}
    for _ in range(max(speed_repeat, 1)):
        best["glsdc"] = _faster(best["glsdc"], run_glsdc(frames, geom))
        if "sqpnp" in methods:
            best["sqpnp"] = _faster(best["sqpnp"], run_opencv("sqpnp", frames, geom))
    assert best["glsdc"] is not None
    rows["glsdc"] = evaluate(best["glsdc"], frames, geom)
    per_call = time_glsdc_per_call(frames, geom) * 1e6
    rows["glsdc"]["us_per_pose_one_call_per_frame"] = per_call
    rows["glsdc"]["note"] = f"{rows['glsdc']['note']}; {per_call:.0f} us per pose one call per frame"
    for m in methods:
        r = best.get(m)
        for _ in range(0 if r is not None else max(repeat, 1)):
            r = _faster(r, run_opencv(m, frames, geom))
        assert r is not None
        rows[m] = evaluate(r, frames, geom)
    return {"geometry": geom.name, "frames": n, "sigma_m": geom.sensor.sigma_m, "methods": rows}


def _fmt(x: float, spec: str) -> str:
    return "-" if x != x else format(x, spec)


def markdown_table(results: list[dict[str, object]]) -> str:
    """The comparison as a Markdown table (one block of rows per geometry)."""
    head = ("| geometry | method | error / CRB | worst axis std / CRB | failures (> 5 sigma) | "
            "success flag on a failure | failures caught by reprojection | us per pose | notes |\n"
            "|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for res in results:
        for name, row in res["methods"].items():  # type: ignore[union-attr]
            caught = row["reprojection_caught"]
            lines.append(
                f"| {res['geometry']} | {name} | {_fmt(row['error_over_crb'], '.3f')} | "
                f"{_fmt(row['axis_ratio_max'], '.3f')} | {row['failures']} / {row['frames']} | "
                f"{row['success_flag_but_failed']} | {_fmt(100 * caught, '.0f') + ' %' if caught == caught else '-'} | "
                f"{row['us_per_pose']:.1f} | {row['note']} |"
            )
    return head + "\n".join(lines) + "\n"
