"""``target.toml``: the sensor, the master's orbit and the secondary's beacons of a navigation case.

Layout (DESIGN.md "The navigation case")::

    [sensor]     focal_length_m, sigma_m, rate_hz, C_focal_to_master (3 rows, orthonormal, det +1)
    [orbit]      mu, a_m, e, i_deg, raan_deg, argp_deg, M_deg      (optional: the master at t = 0)
    [[beacons]]  id (integer >= 0, distinct), position_m ([x, y, z], secondary frame)
    [master]     attitude = "lvlh" | "track"   (optional: the master body frame; "track": meas.csv
                 carries the master's attitude relative to LVLH, qm1..qm4, wmx..wmz; absent: not said,
                 the measurements decide, LVLH without those columns)
    [attitude]   model = "eq55" | "euler", lambda (>= 0, eq55 only)   (optional, written by ``simulate``: the
                 secondary's relative-rate model, eq. 55's lambda the paper tells its observer; kept in
                 Target.settings["attitude"]; absent (real data): not known, the estimators do not assume eq. 55)
    [psd]        sensor_model, sensor_model_digest   (optional, written by ``simulate --psd``: the sensor
                 model that produced meas_psd.csv's voltages -- its kind and :func:`sensor_model_digest`
                 of its parameters -- so a check can compare it with a calibration's source)
    [NAME]       any other table: estimator settings, kept raw in Target.settings[NAME]

Every problem is one VisnavError ``file:line: [section] key: what``.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import re
import tomllib
import weakref
from pathlib import Path
from typing import Any

import numpy as np

from visnav_lab.errors import VisnavError
from visnav_lab.files import read_text
from visnav_lab.nav.scenario import ATTITUDE_MODELS, MASTER_ATTITUDES, choice_hint, proper_rotation
from visnav_lab.nav.types import OrbitElements, Sensor, Target

SENSOR_KEYS = ("focal_length_m", "sigma_m", "rate_hz", "C_focal_to_master")
ORBIT_KEYS = ("mu", "a_m", "e", "i_deg", "raan_deg", "argp_deg", "M_deg")
BEACON_KEYS = ("id", "position_m")
RESERVED = ("sensor", "orbit", "beacons")
MASTER_KEYS = ("attitude",)
ATTITUDE_KEYS = ("model", "lambda")
PSD_KEYS = ("sensor_model", "sensor_model_digest")
DIGEST_HEX = 16


class _Where:
    """Line numbers of TOML keys in one file's text (tomllib gives none)."""

    _header = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-\"' ]+?)\s*\]\]?\s*(#.*)?$")
    _key = re.compile(r"^\s*([A-Za-z0-9_\-]+)\s*=")

    def __init__(self, path: str, text: str) -> None:
        self.path = path
        self.lines: dict[tuple[str, int, str], int] = {}
        self.headers: dict[tuple[str, int], int] = {}
        section, count = "", 0
        counts: dict[str, int] = {}
        for n, line in enumerate(text.splitlines(), start=1):
            m = self._header.match(line)
            if m:
                section = m.group(2).strip().strip("\"'")
                if m.group(1) == "[[":
                    count = counts.get(section, -1) + 1
                    counts[section] = count
                else:
                    count = 0
                self.headers.setdefault((section, count), n)
                continue
            k = self._key.match(line)
            if k:
                self.lines.setdefault((section, count, k.group(1)), n)

    def at(self, section: str, key: str | None = None, index: int = 0) -> str:
        """``file:line`` of a key (or of its section header; or just ``file``)."""
        n = self.lines.get((section, index, key)) if key else None
        n = n or self.headers.get((section, index))
        return f"{self.path}:{n}" if n else self.path

    def fail(self, section: str, key: str | None, message: str, index: int = 0) -> VisnavError:
        label = f"[[{section}]] #{index + 1}" if section == "beacons" else f"[{section}]"
        name = f" {key}" if key else ""
        return VisnavError(f"{self.at(section, key, index)}: {label}{name}: {message}")


def _number(where: _Where, section: str, key: str, value: Any, index: int = 0) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise where.fail(section, key, f"must be a finite number, got {value!r}", index)
    return float(value)


def _table(where: _Where, doc: dict, section: str, keys: tuple[str, ...]) -> dict[str, Any]:
    table = doc.get(section)
    if not isinstance(table, dict):
        raise VisnavError(f"{where.path}: missing section [{section}] (keys {', '.join(keys)})")
    _known(where, table, section, keys)
    for key in keys:
        if key not in table:
            raise where.fail(section, key, "missing required key")
    return table


def _known(where: _Where, table: dict, section: str, keys: tuple[str, ...], index: int = 0) -> None:
    for key in table:
        if key not in keys:
            close = difflib.get_close_matches(key, keys, n=1, cutoff=0.5)
            hint = f" (did you mean '{close[0]}'?)" if close else f" (valid: {', '.join(keys)})"
            raise where.fail(section, key, f"unknown key{hint}", index)


def check_rotation(C: Any) -> np.ndarray:
    """A proper rotation matrix (3x3, orthonormal to 1e-6, det +1), or ValueError saying what is wrong."""
    try:
        m = np.array(C, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("must be 3 rows of 3 numbers") from None
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ValueError("must be 3 rows of 3 finite numbers")
    return proper_rotation(m)


def _sensor(where: _Where, doc: dict) -> Sensor:
    t = _table(where, doc, "sensor", SENSOR_KEYS)
    values = {k: _number(where, "sensor", k, t[k]) for k in SENSOR_KEYS[:3]}
    for k in SENSOR_KEYS[:3]:
        if values[k] <= 0:
            raise where.fail("sensor", k, f"must be > 0, got {t[k]!r}")
    try:
        c = check_rotation(t["C_focal_to_master"])
    except ValueError as exc:
        raise where.fail("sensor", "C_focal_to_master", str(exc)) from None
    return Sensor(focal_length_m=values["focal_length_m"], sigma_m=values["sigma_m"],
                  rate_hz=values["rate_hz"], C_focal_to_master=c)


def _orbit(where: _Where, doc: dict) -> OrbitElements | None:
    if "orbit" not in doc:
        return None
    t = _table(where, doc, "orbit", ORBIT_KEYS)
    v = {k: _number(where, "orbit", k, t[k]) for k in ORBIT_KEYS}
    for k in ("mu", "a_m"):
        if v[k] <= 0:
            raise where.fail("orbit", k, f"must be > 0, got {t[k]!r}")
    if not 0 <= v["e"] < 1:
        raise where.fail("orbit", "e", f"must be in [0, 1) (a closed orbit), got {t['e']!r}")
    return OrbitElements(**v)


def _beacons(where: _Where, doc: dict) -> tuple[np.ndarray, np.ndarray]:
    table = doc.get("beacons")
    if not isinstance(table, list) or not table:
        raise VisnavError(f"{where.path}: no [[beacons]] tables (each: id, position_m)")
    ids: list[int] = []
    pos: list[list[float]] = []
    for k, b in enumerate(table):
        if not isinstance(b, dict):
            raise where.fail("beacons", None, "must be a table [[beacons]]", k)
        _known(where, b, "beacons", BEACON_KEYS, k)
        for key in BEACON_KEYS:
            if key not in b:
                raise where.fail("beacons", key, "missing required key", k)
        bid = b["id"]
        if isinstance(bid, bool) or not isinstance(bid, int) or bid < 0:
            raise where.fail("beacons", "id", f"must be an integer >= 0, got {bid!r}", k)
        if bid in ids:
            raise where.fail("beacons", "id", f"beacon id {bid} appears twice", k)
        p = b["position_m"]
        if not isinstance(p, list) or len(p) != 3:
            raise where.fail("beacons", "position_m", f"must be [x, y, z] in metres, got {p!r}", k)
        ids.append(bid)
        pos.append([_number(where, "beacons", "position_m", x, k) for x in p])
    return np.array(ids, dtype=int), np.array(pos, dtype=float)


def _master(where: _Where, table: dict) -> None:
    """``[master]``: only ``attitude``, one of MASTER_ATTITUDES (kept in Target.settings["master"])."""
    _known(where, table, "master", MASTER_KEYS)
    mode = table.get("attitude")
    if mode not in MASTER_ATTITUDES:
        raise where.fail("master", "attitude", f"must be one of {', '.join(repr(m) for m in MASTER_ATTITUDES)}, "
                                               f"got {mode!r}{choice_hint(mode, MASTER_ATTITUDES)}")


def _attitude(where: _Where, table: dict) -> None:
    """``[attitude]``: ``model`` (required, one of ATTITUDE_MODELS) and, for ``"eq55"`` only, ``lambda``
    (a finite number >= 0, eq. 55), kept in Target.settings["attitude"]."""
    _known(where, table, "attitude", ATTITUDE_KEYS)
    if "model" not in table:
        raise where.fail("attitude", "model", f"missing required key (one of "
                                              f"{', '.join(repr(m) for m in ATTITUDE_MODELS)})")
    model = table["model"]
    if model not in ATTITUDE_MODELS:
        raise where.fail("attitude", "model", f"must be one of {', '.join(repr(m) for m in ATTITUDE_MODELS)}, "
                                              f"got {model!r}{choice_hint(model, ATTITUDE_MODELS)}")
    if "lambda" in table:
        if model != "eq55":
            raise where.fail("attitude", "lambda", f"only with model = 'eq55' (eq. 55), not {model!r}")
        if _number(where, "attitude", "lambda", table["lambda"]) < 0:
            raise where.fail("attitude", "lambda", f"must be >= 0, got {table['lambda']!r}")


def _psd(where: _Where, table: dict) -> None:
    """``[psd]``: ``sensor_model`` (a non-empty string) and ``sensor_model_digest`` (DIGEST_HEX lowercase hex
    digits), both required when the table is there (kept in Target.settings["psd"])."""
    _known(where, table, "psd", PSD_KEYS)
    for key in PSD_KEYS:
        if key not in table:
            raise where.fail("psd", key, "missing required key")
    if not isinstance(table["sensor_model"], str) or not table["sensor_model"].strip():
        raise where.fail("psd", "sensor_model", f"must be a non-empty string, got {table['sensor_model']!r}")
    digest = table["sensor_model_digest"]
    if not (isinstance(digest, str) and re.fullmatch(f"[0-9a-f]{{{DIGEST_HEX}}}", digest)):
        raise where.fail("psd", "sensor_model_digest", f"must be {DIGEST_HEX} lowercase hex digits, got {digest!r}")


def sensor_model_digest(model: Any) -> str:
    """A short digest (DIGEST_HEX hex digits of SHA-256) of a sensor model's parameters: the JSON of
    ``dataclasses.asdict(model)`` with sorted keys (arrays as lists), so two models with the same fields
    give the same digest and any changed field another."""
    def plain(o: Any) -> Any:
        return o.tolist() if hasattr(o, "tolist") else repr(o)

    text = json.dumps({"class": type(model).__name__, **dataclasses.asdict(model)}, sort_keys=True, default=plain)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:DIGEST_HEX]


def psd_record(model: Any) -> dict[str, str]:
    """The ``[psd]`` table for voltages made by ``model``: its kind (``SensorModel.kind``, else the class
    name) and :func:`sensor_model_digest`."""
    kind = getattr(model, "kind", None)
    return {"sensor_model": f"{type(model).__name__}(kind={kind!r})" if kind else type(model).__name__,
            "sensor_model_digest": sensor_model_digest(model)}


ESTIMATOR_TABLES = ("mekf", "observer", "glsdc")
"""Tables of estimator settings: each key checked here, by the estimator's own rules, so that an unknown key or a
value out of range is refused naming its line (combinations of keys are checked when the estimator runs)."""


def _estimator_settings(where: _Where, name: str, table: dict[str, Any]) -> None:
    """Each key of ``[mekf]``, ``[observer]`` or ``[glsdc]`` on its own: unknown, wrong type or out of range."""
    from visnav_lab.nav import mekf, observer, pose

    for key, value in table.items():
        try:
            if name == "glsdc":
                pose.Settings.from_mapping({key: value})
            else:
                mod = mekf if name == "mekf" else observer
                rng = {key: mod.RANGES[key]} if key in mod.RANGES else None
                observer.merge_settings(mod.DEFAULTS, {key: value}, name, rng)
        except (ValueError, TypeError) as exc:
            raise where.fail(name, key, str(exc)) from None


def parse_target(text: str, source: str = "<string>") -> Target:
    """Parse target TOML text; errors name ``source``, the line, section and key."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise VisnavError(f"{source}: not valid TOML: {exc}") from None
    where = _Where(source, text)
    settings: dict[str, dict] = {}
    for name, value in doc.items():
        if name in RESERVED:
            continue
        close = difflib.get_close_matches(name, RESERVED, n=1, cutoff=0.75)
        if close:
            raise VisnavError(f"{where.at(name)}: unknown section [{name}] (did you mean [{close[0]}]?)")
        if not isinstance(value, dict):
            raise VisnavError(f"{where.at('', name)}: top-level key '{name}': expected a table "
                              f"[sensor], [orbit], [[beacons]] or estimator settings [{name}]")
        if name == "master":
            _master(where, value)
        elif name == "attitude":
            _attitude(where, value)
        elif name == "psd":
            _psd(where, value)
        elif name in ESTIMATOR_TABLES:
            _estimator_settings(where, name, value)
        settings[name] = value
    sensor = _sensor(where, doc)
    orbit = _orbit(where, doc)
    ids, positions = _beacons(where, doc)
    target = Target(sensor=sensor, orbit=orbit, beacon_ids=ids, beacons_m=positions, settings=settings)
    if source != "<string>":
        _ORIGINS[id(target)] = where.at("master", "attitude") if "master" in settings else source
        weakref.finalize(target, _ORIGINS.pop, id(target), None)
    return target


_ORIGINS: dict[int, str] = {}
"""Where each parsed Target came from (``file:line`` of its ``[master] attitude``, else the file), by id,
dropped when the Target is: Target (nav.types) has no field for it."""


def target_origin(target: Target) -> str | None:
    """``file:line`` of the ``[master] attitude`` of a Target read from a file (or the file when it has no
    ``[master]``); None for a Target built in code or from a string, or copied with dataclasses.replace."""
    return _ORIGINS.get(id(target))


def read_target(path: str | Path) -> Target:
    """Read ``target.toml``: VisnavError naming the file, line and key on any problem."""
    p = Path(path)
    return parse_target(read_text(p, "target file"), str(p))


# -- writing ---------------------------------------------------------------------------------

def _toml_value(v: Any) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return repr(f)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_\-]+", k) else _toml_value(str(k))


def target_to_toml(target: Target, comment: str = "") -> str:
    """The TOML text of a target (``parse_target`` of it gives the same target back)."""
    s, lines = target.sensor, []
    if comment:
        lines += [f"# {line}" for line in comment.splitlines()] + [""]
    c = np.asarray(s.C_focal_to_master, float)
    lines += ["[sensor]", f"focal_length_m = {_toml_value(s.focal_length_m)}",
              f"sigma_m = {_toml_value(s.sigma_m)}", f"rate_hz = {_toml_value(s.rate_hz)}",
              "C_focal_to_master = [" + ", ".join(_toml_value(row) for row in c) + "]", ""]
    if target.orbit is not None:
        lines.append("[orbit]")
        lines += [f"{k} = {_toml_value(getattr(target.orbit, k))}" for k in ORBIT_KEYS]
        lines.append("")
    for bid, pos in zip(target.beacon_ids, np.asarray(target.beacons_m, float)):
        lines += ["[[beacons]]", f"id = {int(bid)}", f"position_m = {_toml_value(pos)}", ""]
    for name, table in (target.settings or {}).items():
        lines.append(f"[{_toml_key(name)}]")
        lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items()]
        lines.append("")
    return "\n".join(lines)
