"""A simulation scenario: the master's orbit, the secondary's initial relative state, attitudes and rate
model, beacons, sensor, duration and seed -- built and checked from an already-parsed TOML dict.

Tables and keys (SI units, angles in degrees; docs/navigation.md "Scenario files"):

- ``[master]`` the master's Keplerian elements at t = 0 (``mu``, ``a_m``, ``e``, ``i_deg``, ``raan_deg``,
  ``argp_deg``, ``M_deg``; paper Table 1), ``inertia_kgm2`` (3 diagonal values or 3 rows; eq. 52) and
  ``attitude``, the master body frame m: ``"lvlh"`` (default: m is the LVLH frame L, x radial outward, z
  orbit normal, y = z x x) or ``"track"`` (m turns so the boresight, C_focal_to_master's 3rd column,
  points at the secondary as the master predicts it on board: eq. 14 for the master's own orbit (eccentric
  too) integrated from the nominal initial relative state below -- a model of its own, not the simulated
  two-Kepler truth, which it follows to the integrator's error; roll about the boresight: focal x
  perpendicular to the orbit normal; :func:`visnav_lab.nav.attitude.track_attitude`).  The secondary's relative state below is
  always given in L; C_s^m, w (eq. 55) and the image points are relative to m.
- ``[secondary]`` the initial relative state in that frame, either ``position_m`` plus ``velocity_mps``
  (3 numbers, or ``"bounded"`` for the Clohessy-Wiltshire no-drift velocity y' = -2 n x with
  ``velocity_x_mps`` / ``velocity_z_mps`` free), optionally ``match_energy = true`` (correct the
  along-track velocity so that both orbits have the same semi-major axis: the two-body relative orbit is
  then exactly periodic), or ``[secondary.elements_offset]`` (``a_m``, ``e``, ``i_deg``, ``raan_deg``,
  ``argp_deg``, ``M_deg`` added to the master's elements: the paper's "small perturbation");
  ``q0`` (C_s^m at t = 0, [rho, q4]) and ``inertia_kgm2`` (eq. 52).
- ``[attitude]`` ``model = "eq55"`` (w' = lambda I_s^-1 w, ``lambda`` >= 0) or ``"euler"`` (the secondary's
  Euler equations with the constant torque ``torque_Nm`` in s components, the master turning with its
  frame m: LVLH's orbital rate, plus the tracking rate when ``master.attitude = "track"``); ``w0_deg_s`` =
  omega_sm^m at t = 0 (eq. 54).
- ``[sensor]`` ``focal_length_m``, ``sigma_m`` (focal-plane noise per axis, m, < f/10), ``rate_hz``,
  ``C_focal_to_master`` (3 rows, a rotation), optional ``fov_half_angle_deg`` (default 90: only "in front").
- ``[[beacons]]`` ``id``, ``position_m`` (secondary frame): at least 4, not coplanar.
- ``[run]`` ``duration_s``, ``seed``.
- ``[settings.NAME]`` passed through to the case's target (estimator settings), not checked here.

Every problem is a ``ValueError`` whose message starts with the dotted key (``sensor.C_focal_to_master: ...``).
No I/O.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from visnav_lab.nav import orbit
from visnav_lab.nav.types import OrbitElements, Sensor, Target

Array = NDArray[np.float64]

ELEMENT_KEYS = ("mu", "a_m", "e", "i_deg", "raan_deg", "argp_deg", "M_deg")
SCHEMA: dict[str, tuple[str, ...]] = {
    "": ("master", "secondary", "attitude", "sensor", "beacons", "run", "settings"),
    "master": ELEMENT_KEYS + ("inertia_kgm2", "attitude"),
    "secondary": ("position_m", "velocity_mps", "velocity_x_mps", "velocity_z_mps", "match_energy",
                  "elements_offset", "q0", "inertia_kgm2"),
    "secondary.elements_offset": ELEMENT_KEYS[1:],
    "attitude": ("model", "w0_deg_s", "lambda", "torque_Nm"),
    "sensor": ("focal_length_m", "sigma_m", "rate_hz", "C_focal_to_master", "fov_half_angle_deg"),
    "beacons": ("id", "position_m"),
    "run": ("duration_s", "seed"),
}
ATTITUDE_MODELS = ("eq55", "euler")
MASTER_ATTITUDES = ("lvlh", "track")
EARTH_RADIUS_M = 6378137.0
SIGMA_MAX_FRACTION = 0.1
"""sensor.sigma_m must be < this fraction of the focal length (0.1 f = 5.7 deg of line-of-sight noise)."""


@dataclass(frozen=True)
class Scenario:
    """A checked scenario; ``p0_m``/``v0_mps`` are the resolved initial relative state (LVLH, t = 0);
    ``master_attitude`` is "lvlh" (m = L) or "track" (m points the boresight at the predicted secondary)."""

    master: OrbitElements
    inertia_m: Array
    inertia_s: Array
    p0_m: Array
    v0_mps: Array
    q0: Array
    w0_radps: Array
    attitude_model: str
    lam: float
    torque_s_Nm: Array
    sensor: Sensor
    fov_half_angle_deg: float
    beacon_ids: NDArray[np.int64]
    beacons_m: Array
    duration_s: float
    seed: int
    settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    secondary_how: str = ""
    master_attitude: str = "lvlh"

    def attitude_record(self) -> dict[str, Any]:
        """The secondary's relative-rate model as the case records it (target.toml ``[attitude]``):
        ``{"model": "eq55", "lambda": lam}`` or ``{"model": "euler"}``. A fact of the simulation, as the paper
        tells its observer lambda (eq. 55); nothing of the truth's inertia (eq. 52) or torque."""
        if self.attitude_model == "eq55":
            return {"model": "eq55", "lambda": float(self.lam)}
        return {"model": self.attitude_model}

    def target(self) -> Target:
        """The case's target.toml content: sensor, the master's elements at t = 0, beacons, settings, the
        master attitude mode as table ``[master] attitude = ...`` (settings["master"]) and the secondary's
        rate model as ``[attitude]`` (settings["attitude"], :meth:`attitude_record`)."""
        return Target(sensor=self.sensor, orbit=self.master, beacon_ids=self.beacon_ids,
                      beacons_m=self.beacons_m,
                      settings={"master": {"attitude": self.master_attitude}, "attitude": self.attitude_record(),
                                **self.settings})


# --- small checkers ----------------------------------------------------------------------------------------

def _fail(key: str, msg: str) -> ValueError:
    return ValueError(f"{key}: {msg}")


def _hint(key: str, valid: tuple[str, ...]) -> str:
    close = difflib.get_close_matches(key, valid, n=1, cutoff=0.5)
    return f" (did you mean '{close[0]}'?)" if close else f" (valid: {', '.join(valid)})"


def choice_hint(value: Any, valid: tuple[str, ...]) -> str:
    """`` (did you mean 'x'?)`` for a value not among ``valid`` choices, matched in any case ("TRACK" ->
    'track') or by spelling; "" when nothing is close (the message lists the choices already)."""
    text = str(value).strip()
    folded = {v.casefold(): v for v in valid}
    if text.casefold() in folded:
        return f" (did you mean '{folded[text.casefold()]}'?)"
    close = difflib.get_close_matches(text.casefold(), list(folded), n=1, cutoff=0.5)
    return f" (did you mean '{folded[close[0]]}'?)" if close else ""


def _check_keys(where: str, table: Any, label: str | None = None) -> Mapping[str, Any]:
    label = where if label is None else label
    if not isinstance(table, Mapping):
        raise _fail(label or "scenario", "must be a table")
    valid = SCHEMA[where]
    for k in table:
        if k not in valid:
            name = f"{label}.{k}" if label else k
            raise _fail(name, f"unknown key{_hint(k, valid)}")
    return table


def _need(where: str, table: Mapping[str, Any], key: str) -> Any:
    if key not in table:
        raise _fail(f"{where}.{key}", "missing")
    return table[key]


def _num(key: str, v: Any, *, lo: float | None = None, lo_open: bool = False, hi: float | None = None,
         hi_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _fail(key, f"must be a finite number, got {v!r}")
    x = float(v)
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise _fail(key, f"must be {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    if hi is not None and (x > hi or (hi_open and x == hi)):
        raise _fail(key, f"must be {'<' if hi_open else '<='} {hi:g}, got {v!r}")
    return x


def _vec(key: str, v: Any, n: int = 3) -> Array:
    if not isinstance(v, list) or len(v) != n:
        raise _fail(key, f"must be a list of {n} numbers, got {v!r}")
    return np.array([_num(f"{key}[{i}]", x) for i, x in enumerate(v)])


def _inertia(key: str, v: Any) -> Array:
    if isinstance(v, list) and len(v) == 3 and all(isinstance(r, list) for r in v):
        m = np.array([_vec(f"{key}[{i}]", r) for i, r in enumerate(v)])
    elif isinstance(v, list) and len(v) == 3:
        m = np.diag(_vec(key, v))
    else:
        raise _fail(key, "must be 3 principal moments or 3 rows of 3 numbers (kg m^2)")
    if np.max(np.abs(m - m.T)) > 1e-9 * np.abs(m).max():
        raise _fail(key, "must be symmetric")
    ev = np.linalg.eigvalsh(m)
    if ev.min() <= 0:
        raise _fail(key, f"must be positive definite (principal moments {', '.join(f'{x:g}' for x in ev)})")
    s = ev.sum()
    if np.any(2 * ev > s * (1 + 1e-12)):
        raise _fail(key, "principal moments violate the triangle inequality (no rigid body has them)")
    return m


ORTHONORMAL_TOL = 1e-6
"""Largest |C C^T - I| entry of a rotation matrix read from a file (scenario, target.toml)."""


def proper_rotation(m: Array) -> Array:
    """``m`` (3x3 finite) if it is a proper rotation (orthonormal to ORTHONORMAL_TOL, det +1), else ValueError
    saying what is wrong (the caller names the key)."""
    err = float(np.max(np.abs(m @ m.T - np.eye(3))))
    if err > ORTHONORMAL_TOL:
        raise ValueError(f"is not orthonormal (max |C C^T - I| = {err:.3g} > {ORTHONORMAL_TOL:g})")
    if np.linalg.det(m) < 0:
        raise ValueError("is a reflection (det = -1), not a rotation")
    return m


def check_rotation(key: str, v: Any) -> Array:
    """A proper rotation matrix from 3 rows, or ValueError naming ``key``."""
    if not (isinstance(v, list) and len(v) == 3 and all(isinstance(r, list) for r in v)):
        raise _fail(key, "must be 3 rows of 3 numbers")
    m = np.array([_vec(f"{key}[{i}]", r) for i, r in enumerate(v)])
    try:
        return proper_rotation(m)
    except ValueError as exc:
        raise _fail(key, str(exc)) from None


def boresight_dcm(direction_m: Any) -> Array:
    """C_f^m whose focal +Z (boresight) points along ``direction_m`` (master components); focal X is
    horizontal (perpendicular to master z) unless the boresight is along z."""
    b = np.asarray(direction_m, float)
    b = b / np.linalg.norm(b)
    ref = np.array([0.0, 0.0, 1.0]) if abs(b[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(ref, b)
    x /= np.linalg.norm(x)
    y = np.cross(b, x)
    return np.stack([x, y, b], axis=1)


def check_beacons(key: str, ids: Array, pos: Array) -> None:
    """At least 4 beacons with distinct ids, not coplanar (a deterministic pose needs 4 non-coplanar)."""
    if len(pos) < 4:
        raise _fail(key, f"need at least 4 beacons for a deterministic pose, got {len(pos)}")
    if len(set(ids.tolist())) != len(ids):
        dup = sorted({int(i) for i in ids if (ids == i).sum() > 1})
        raise _fail(key, f"duplicate beacon id {dup[0]}")
    centred = pos - pos.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[2] <= 1e-6 * max(sv[0], 1e-300):
        raise _fail(key, f"the {len(pos)} beacons are coplanar (or collinear): no unique pose; "
                         "move one out of their plane")


# --- the scenario --------------------------------------------------------------------------------------------

def parse_scenario(doc: Mapping[str, Any]) -> Scenario:
    """Check a parsed scenario TOML and resolve its initial state; ValueError naming the key otherwise."""
    _check_keys("", doc)
    for table in ("master", "sensor", "beacons"):
        if table not in doc:
            raise _fail(table, "missing")
    m = _check_keys("master", doc["master"])
    el = OrbitElements(
        mu=_num("master.mu", m.get("mu", orbit.MU_EARTH), lo=0, lo_open=True),
        a_m=_num("master.a_m", _need("master", m, "a_m"), lo=0, lo_open=True),
        e=_num("master.e", _need("master", m, "e"), lo=0, hi=1, hi_open=True),
        i_deg=_num("master.i_deg", _need("master", m, "i_deg"), lo=0, hi=180),
        raan_deg=_num("master.raan_deg", m.get("raan_deg", 0.0)),
        argp_deg=_num("master.argp_deg", m.get("argp_deg", 0.0)),
        M_deg=_num("master.M_deg", m.get("M_deg", 0.0)),
    )
    if abs(el.mu - orbit.MU_EARTH) < 1e-6 * orbit.MU_EARTH and el.a_m * (1 - el.e) < EARTH_RADIUS_M:
        raise _fail("master.a_m", f"perigee {el.a_m * (1 - el.e) / 1e3:.0f} km is inside the Earth")
    inertia_m = _inertia("master.inertia_kgm2", m.get("inertia_kgm2", [100.0, 120.0, 130.0]))
    mode = m.get("attitude", "lvlh")
    if mode not in MASTER_ATTITUDES:
        raise _fail("master.attitude", f"must be one of {', '.join(MASTER_ATTITUDES)}, got {mode!r}"
                                       f"{choice_hint(mode, MASTER_ATTITUDES)}")
    n = 2 * math.pi / orbit.period(el.a_m, el.mu)

    s = _check_keys("secondary", doc.get("secondary", {}))
    inertia_s = _inertia("secondary.inertia_kgm2", s.get("inertia_kgm2", [100.0, 120.0, 130.0]))
    q0 = _vec("secondary.q0", s.get("q0", [0.0, 0.0, 0.0, 1.0]), 4)
    if abs(np.linalg.norm(q0) - 1) > 1e-6:
        raise _fail("secondary.q0", f"must be a unit quaternion [rho, q4] (norm {np.linalg.norm(q0):.6g})")
    q0 = q0 / np.linalg.norm(q0)
    p0, v0, how = _initial_state(s, el, n)

    a = _check_keys("attitude", doc.get("attitude", {}))
    model = a.get("model", "eq55")
    if model not in ATTITUDE_MODELS:
        raise _fail("attitude.model", f"must be one of {', '.join(ATTITUDE_MODELS)}, got {model!r}"
                                      f"{choice_hint(model, ATTITUDE_MODELS)}")
    w0 = np.radians(_vec("attitude.w0_deg_s", a.get("w0_deg_s", [0.065, 0.048, 0.03])))
    lam = _num("attitude.lambda", a.get("lambda", 0.02), lo=0)
    torque = _vec("attitude.torque_Nm", a.get("torque_Nm", [0.0, 0.0, 0.0]))

    t = _check_keys("sensor", doc["sensor"])
    C = check_rotation("sensor.C_focal_to_master", _need("sensor", t, "C_focal_to_master"))
    sensor = Sensor(
        focal_length_m=_num("sensor.focal_length_m", _need("sensor", t, "focal_length_m"), lo=0, lo_open=True),
        sigma_m=_num("sensor.sigma_m", _need("sensor", t, "sigma_m"), lo=0, lo_open=True),
        rate_hz=_num("sensor.rate_hz", _need("sensor", t, "rate_hz"), lo=0, lo_open=True),
        C_focal_to_master=C,
    )
    if sensor.sigma_m >= SIGMA_MAX_FRACTION * sensor.focal_length_m:
        raise _fail("sensor.sigma_m", f"{sensor.sigma_m:g} m of noise on a focal plane of f = "
                                      f"{sensor.focal_length_m:g} m is >= f/{1 / SIGMA_MAX_FRACTION:g} "
                                      f"({1 / SIGMA_MAX_FRACTION:g}x too noisy to be a sensor); the paper's is f/3000")
    fov = _num("sensor.fov_half_angle_deg", t.get("fov_half_angle_deg", 90.0), lo=0, lo_open=True, hi=90)

    beacons = doc["beacons"]
    if not isinstance(beacons, list) or not all(isinstance(b, Mapping) for b in beacons):
        raise _fail("beacons", "must be an array of tables [[beacons]] with id and position_m")
    ids, pos = [], []
    for i, b in enumerate(beacons):
        _check_keys("beacons", b, f"beacons[{i}]")
        bid = _need(f"beacons[{i}]", b, "id")
        if isinstance(bid, bool) or not isinstance(bid, int) or bid < 0:
            raise _fail(f"beacons[{i}].id", f"must be an integer >= 0, got {bid!r}")
        ids.append(bid)
        pos.append(_vec(f"beacons[{i}].position_m", _need(f"beacons[{i}]", b, "position_m")))
    ids_a, pos_a = np.array(ids, dtype=np.int64), np.array(pos, float).reshape(-1, 3)
    check_beacons("beacons", ids_a, pos_a)

    r = _check_keys("run", doc.get("run", {}))
    duration = _num("run.duration_s", r.get("duration_s", 600.0), lo=0, lo_open=True)
    seed = r.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _fail("run.seed", f"must be an integer >= 0, got {seed!r}")

    settings = doc.get("settings", {})
    if not isinstance(settings, Mapping) or not all(isinstance(v, Mapping) for v in settings.values()):
        raise _fail("settings", "must hold tables [settings.NAME] (estimator settings)")
    if "master" in settings:
        raise _fail("settings.master", "reserved: the case's [master] table records master.attitude")
    if "attitude" in settings:
        raise _fail("settings.attitude", "reserved: the case's [attitude] table records attitude.model and lambda")
    if "psd" in settings:
        raise _fail("settings.psd", "reserved: the case's [psd] table records the sensor model of simulate --psd")

    return Scenario(master=el, inertia_m=inertia_m, inertia_s=inertia_s, p0_m=p0, v0_mps=v0, q0=q0,
                    w0_radps=w0, attitude_model=model, lam=lam, torque_s_Nm=torque, sensor=sensor,
                    fov_half_angle_deg=fov, beacon_ids=ids_a, beacons_m=pos_a, duration_s=duration,
                    seed=seed, settings={k: dict(v) for k, v in settings.items()}, secondary_how=how,
                    master_attitude=mode)


def _initial_state(s: Mapping[str, Any], el: OrbitElements, n: float) -> tuple[Array, Array, str]:
    offset = s.get("elements_offset")
    if offset is not None:
        for k in ("position_m", "velocity_mps", "velocity_x_mps", "velocity_z_mps", "match_energy"):
            if k in s:
                raise _fail(f"secondary.{k}", "give either elements_offset or a relative state, not both")
        _check_keys("secondary.elements_offset", offset)
        d = {k: _num(f"secondary.elements_offset.{k}", offset.get(k, 0.0)) for k in ELEMENT_KEYS[1:]}
        el_s = OrbitElements(mu=el.mu, a_m=el.a_m + d["a_m"], e=el.e + d["e"], i_deg=el.i_deg + d["i_deg"],
                             raan_deg=el.raan_deg + d["raan_deg"], argp_deg=el.argp_deg + d["argp_deg"],
                             M_deg=el.M_deg + d["M_deg"])
        if not 0 <= el_s.e < 1:
            raise _fail("secondary.elements_offset.e", f"the secondary's e = {el_s.e:g} is not in [0, 1)")
        rm, vm = orbit.elements_to_state(el)
        rs, vs = orbit.elements_to_state(el_s)
        p0, v0 = orbit.inertial_to_lvlh(rm, vm, rs, vs)
        return p0, v0, "master elements + " + ", ".join(f"d{k} = {v:g}" for k, v in d.items() if v)
    p0 = _vec("secondary.position_m", _need("secondary", s, "position_m"))
    vspec = s.get("velocity_mps", "bounded")
    if isinstance(vspec, str):
        if vspec != "bounded":
            raise _fail("secondary.velocity_mps", f"must be 3 numbers or \"bounded\", got {vspec!r}")
        vx = _num("secondary.velocity_x_mps", s.get("velocity_x_mps", 0.0))
        vz = _num("secondary.velocity_z_mps", s.get("velocity_z_mps", 0.0))
        v0 = orbit.cw_bounded_velocity(p0, n, vx, vz)
        how = "CW no-drift velocity y' = -2 n x"
    else:
        for k in ("velocity_x_mps", "velocity_z_mps"):
            if k in s:
                raise _fail(f"secondary.{k}", "only with velocity_mps = \"bounded\"")
        v0 = _vec("secondary.velocity_mps", vspec)
        how = "given relative velocity"
    match = s.get("match_energy", False)
    if not isinstance(match, bool):
        raise _fail("secondary.match_energy", f"must be true or false, got {match!r}")
    if match:
        try:
            v0 = orbit.energy_matched_velocity(el, p0, v0)
        except ValueError as exc:
            raise _fail("secondary.match_energy", str(exc)) from None
        how += ", along-track velocity matched to the master's energy (periodic relative orbit)"
    return p0, v0, how
