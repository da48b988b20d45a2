"""The session file of a running sweep (format v2): appended point by point, crash-proof,
checksummed, and stopped cleanly by a full disk.

The file is written in HDF5's single-writer / multiple-reader (SWMR) mode:
every object exists before writing starts, each point is appended to every
column and flushed, and HDF5 orders its metadata writes so that the file is
consistent for readers at every moment, including after the writer is killed
with SIGKILL.  Readers (``read_session``) open it in SWMR mode and count rows
up to the shortest column, so a point whose append was cut short is not read;
every point whose completion was reported (after its flush) is there.

Integrity: the file is written in HDF5's 1.10 format (``LIBVER``: HDF5 checksums its
own metadata; SWMR needs at least this), every dataset with the Fletcher-32 filter, and the root holds
the SHA-256 of the rig text (``rig_sha256``) beside the plan's digest.

A killed writer leaves the file flagged as open for writing, which only SWMR
readers accept.  ``SweepFile.resume`` therefore copies what the file holds
into a fresh file (written beside it and renamed over it) and continues there;
``copy_session`` is that copy step on its own (``visnav-lab repair``).

A full disk: before each append the writer checks that the filesystem can
take the point (the chunks it allocates and room for HDF5's metadata); when
it cannot, ``DiskFull`` is raised with nothing written, and the file is closed
cleanly.  A ballast file (``.NAME.reserve``) kept beside the session is given
back if another writer fills the disk between the check and the write, so
HDF5 always has room to finish its flush (a flush that fails for lack of
space otherwise leaves HDF5 unable to close the file, and the interpreter
crashing at exit).

Layout (besides v1's root attributes and /points columns, see store.py)::

    /plan/roll_deg, pitch_deg, yaw_deg, grid_index     the plan, in visiting order
          attrs: digest, order, yaw_deg (the first), beacons, grid_shape, roll_axis_deg, pitch_axis_deg
    /points/plan_index, grid_index, ...       the v2 sweep columns (SWEEP_COLUMNS)
    /events/t, plan_index, kind, message      the event log
    /state/status                             running | paused | complete | aborted (also the root attribute)
    root attrs: devices (JSON identities), source = "sweep", rig_sha256, checksums, resume_command
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import sys
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np
from h5py import h5s

from visnav_lab.errors import VisnavError
from visnav_lab.files import atomic_write, ensure_free_space, free_bytes, is_disk_full, sha256_text
from visnav_lab.rig import Rig, parse_recorded_rig
from visnav_lab.session.lock import lock_path, reserve_path, writer_alive
from visnav_lab.session.store import (
    ALL_COLUMNS,
    FORMAT_VERSION,
    H5_ERRORS,
    LIBVER,
    METADATA_SHA256,
    ImageDiskFull,
    Session,
    checksummed,
    file_image,
    memory_h5,
    metadata_problem,
    read_session,
    space_checks_off,
    utc_now,
    write_image,
    write_root_attrs,
)
from visnav_lab.sweep.plan import Plan

__all__ = ["DiskFull", "ResumeDiskFull", "SweepFile", "copy_session", "estimate_bytes", "files_left_open", "lock_path",
           "rig_changes", "writer_alive"]

STATUS_DTYPE = "S16"
KIND_DTYPE = "S16"
MESSAGE_DTYPE = "S240"
POINT_CHUNK = 256
EVENT_CHUNK = 16
SAMPLE_COLUMNS = ("vx", "vy", "sum")
METADATA_SLACK = 4 * 1024
"""Room kept free for HDF5's metadata writes at a flush and at close."""
BALLAST_MAX = 256 * 1024


class DiskFull(VisnavError):
    """The session's filesystem is full: nothing of the point was written; the file is intact."""

    def __init__(self, path: Path, plan_index: int, detail: str = "") -> None:
        self.path = path
        self.plan_index = plan_index
        super().__init__(f"disk full at point {plan_index} ({path})" + (f": {detail}" if detail else ""))


class ResumeDiskFull(VisnavError):
    """No room for the resume's copy of the session: the session is unchanged (exit 3)."""

    def __init__(self, path: Path, detail: str) -> None:
        self.path = path
        super().__init__(f"{path}: disk full while copying the session to resume it ({detail}); the session is "
                         "unchanged: free space and resume again")


_UNCLOSED: list[Path] = []
_KEEP_ALIVE: list[Any] = []  # h5py objects of files HDF5 could not close: never deallocated (that would crash)


def files_left_open() -> list[Path]:
    """Session files HDF5 could not close (a flush failed for lack of space even after the
    ballast was given back).  A process that has any should leave with ``os._exit`` after
    reporting: HDF5's own clean-up at exit would try that flush again and crash."""
    return list(_UNCLOSED)


@dataclass(frozen=True)
class PointRow:
    """One recorded row of a sweep (one beacon at one plan point): the /points columns, typed, plus
    the raw samples (kept in /samples when the rig asks).  The sequencer makes them, the file stores them."""

    plan_index: int
    grid_index: int
    beacon: int
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    vx: float
    vy: float
    sum: float
    vx_std: float
    vy_std: float
    sum_std: float
    n_samples: int
    roll_meas_deg: float
    pitch_meas_deg: float
    t_start: float
    t_end: float
    settle_s: float
    low_signal: bool
    saturated: bool
    attempts: int
    samples: tuple[tuple[float, float, float], ...] = ()

    def as_dict(self) -> dict[str, Any]:
        """Column name -> value (numbers as the file stores them: floats), ``samples`` as given."""
        out: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        for name in ALL_COLUMNS:
            out[name] = float(out[name])
        return out


def estimate_bytes(plan: Plan) -> int:
    """Bytes the plan's session file will take (measured layout: a fixed part, the columns
    and the chunks they allocate, the event log, raw samples when kept)."""
    rows = len(plan) * len(plan.beacons)
    chunks = -(-rows // POINT_CHUNK) if rows else 0
    per_chunk = POINT_CHUNK * 8 * len(ALL_COLUMNS)
    spp = plan.sweep.samples_per_point if plan.sweep.keep_samples else 0
    samples = chunks * POINT_CHUNK * spp * 8 * len(SAMPLE_COLUMNS)
    plan_bytes = len(plan) * 8 * 4
    events = 2 * EVENT_CHUNK * (8 + 8 + 16 + 240)
    return 48 * 1024 + chunks * (per_chunk + 512) + samples + plan_bytes + events


def check_space(out: Path, plan: Plan, *, resume: bool, override: bool, what: str = "the sweep's session") -> None:
    """Refuse (or, overridden, warn) before anything moves when the session will not fit on its disk."""
    need = estimate_bytes(plan)
    if resume and out.exists():
        need = max(need - out.stat().st_size, 0) + out.stat().st_size  # the resume copy, then the rest
    ensure_free_space(out, need, f"{what} ({len(plan)} points)", override=override)


def _create(path: Path, rig: Rig, plan: Plan, devices: dict[str, Any], rows: Mapping[str, np.ndarray],
            events: Mapping[str, np.ndarray], created_utc: str,
            samples: Mapping[str, np.ndarray] | None = None, *, status: str = "running",
            resume_command: str = "", extra_attrs: Mapping[str, Any] | None = None) -> None:
    """Write a complete, closed file at ``path`` (the caller renames it into place).  Built in
    memory and written whole: a full disk raises ``ImageDiskFull`` with nothing left at ``path``."""
    samples = samples or {}
    f = memory_h5(path)
    try:
        _fill(f, rig, plan, devices, rows, events, created_utc, samples, status, resume_command, extra_attrs)
        image = file_image(f)
    finally:
        if f.id.valid:
            f.close()
    write_image(path, image, "the session copy")


def _fill(f: h5py.File, rig: Rig, plan: Plan, devices: dict[str, Any], rows: Mapping[str, np.ndarray],
          events: Mapping[str, np.ndarray], created_utc: str, samples: Mapping[str, np.ndarray],
          status: str, resume_command: str, extra_attrs: Mapping[str, Any] | None) -> None:
    a = f.attrs
    write_root_attrs(a, rig, FORMAT_VERSION, created_utc, "sweep")
    a["status"] = np.array(status.encode(), dtype=STATUS_DTYPE)  # fixed size: updated in place under SWMR
    a["devices"] = json.dumps(devices, default=str)
    a["resume_command"] = resume_command
    for k, v in (extra_attrs or {}).items():
        a[k] = v
    if METADATA in a:  # operator, sensor id, notes: checksummed like the rig text
        a[METADATA_SHA256] = sha256_text(str(a[METADATA]))
    pg = f.create_group("plan")
    n_plan = max(len(plan), 1)
    for name, data in (("roll_deg", plan.roll_deg), ("pitch_deg", plan.pitch_deg),
                       ("grid_index", plan.grid_index), ("yaw_deg", plan.yaw_deg)):
        pg.create_dataset(name, data=data, **checksummed(chunks=(min(n_plan, 4096),)))
    pg.attrs["digest"] = plan.digest()
    pg.attrs["order"] = plan.order
    pg.attrs["yaw_deg"] = float(plan.yaw_deg[0]) if len(plan) else 0.0  # the first yaw; per visit: /plan/yaw_deg
    pg.attrs["beacons"] = np.array(plan.beacons)
    pg.attrs["grid_shape"] = np.array(plan.grid_shape)
    pg.attrs["roll_axis_deg"] = plan.roll_axis_deg
    pg.attrs["pitch_axis_deg"] = plan.pitch_axis_deg
    n = len(rows.get("vx", ()))
    points = f.create_group("points")
    for name, col in ALL_COLUMNS.items():
        data = np.asarray(rows.get(name, np.full(n, col.default)), float)
        ds = points.create_dataset(name, data=data, maxshape=(None,), fillvalue=np.nan,
                                   **checksummed(chunks=(POINT_CHUNK,)))
        ds.attrs["unit"] = col.unit
        ds.attrs["doc"] = col.doc
    ev = f.create_group("events")
    for name, dtype in (("t", "f8"), ("plan_index", "i8"), ("kind", KIND_DTYPE), ("message", MESSAGE_DTYPE)):
        ev.create_dataset(name, data=np.asarray(events.get(name, []), dtype=dtype), maxshape=(None,),
                          **checksummed(chunks=(EVENT_CHUNK,)))
    if plan.sweep.keep_samples:
        spp = plan.sweep.samples_per_point
        sg = f.create_group("samples")
        sg.attrs["doc"] = "every PSD sample of each /points row: rows x samples_per_point (NaN-padded)"
        for name in SAMPLE_COLUMNS:
            old = np.asarray(samples.get(name, np.empty((0, spp))), float).reshape(-1, spp)[:n]
            sg.create_dataset(name, data=old, maxshape=(None, spp), fillvalue=np.nan,
                              **checksummed(chunks=(POINT_CHUNK, spp)))
    st = f.create_group("state")
    st.create_dataset("status", data=np.array([status.encode()], dtype=STATUS_DTYPE), **checksummed(chunks=(1,)))
    st.create_dataset("updated_utc", data=np.array([utc_now().encode()], dtype="S32"), **checksummed(chunks=(1,)))


# -- the writer's lock ------------------------------------------------------------------------------

def ballast_path(path: Path) -> Path:
    return reserve_path(path)


def _take_lock(path: Path):
    """An exclusive lock beside the session, held for the writer's life (the kernel drops it if
    killed; a clean close removes the file).  A lock file removed by its holder between our open
    and our lock is not a lock: taken again on the file now there."""
    lp = lock_path(path)
    for _ in range(20):
        handle = lp.open("a")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            raise VisnavError(f"{path}: another sweep is writing this session now; refusing to touch it") from None
        try:
            same = os.stat(lp).st_ino == os.fstat(handle.fileno()).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return handle
        handle.close()
    raise VisnavError(f"{path}: could not take the writer's lock {lp}")


def _release_lock(path: Path, handle: Any) -> None:
    """Remove the lock file while holding it, then drop the lock: nothing is left beside a closed session."""
    with contextlib.suppress(OSError):
        lock_path(path).unlink()
    handle.close()


# -- what a resume may differ in -------------------------------------------------------------------

def rig_changes(recorded: Rig, now: Rig) -> tuple[list[str], list[str]]:
    """(accepted, refused) differences between the rig a session was recorded with and today's.

    What determines the data must be the same: every ``[geometry]`` and ``[sweep]`` key (with
    defaults filled in) and each device's driver and line settings.  Accepted: a device's
    ``url`` (an emulator or a USB adapter back on another port), ``[session]`` metadata,
    comments and formatting.
    """
    accepted: list[str] = []
    refused: list[str] = []
    for key in recorded.geometry.__dataclass_fields__:
        a, b = getattr(recorded.geometry, key), getattr(now.geometry, key)
        if a != b:
            refused.append(f"[geometry] {key}: recorded {_show(a)}, now {_show(b)}")
    old_sweep, new_sweep = _sweep_values(recorded), _sweep_values(now)
    for key in sorted(set(old_sweep) | set(new_sweep)):
        a, b = old_sweep.get(key), new_sweep.get(key)
        if a != b:
            refused.append(f"[sweep] {key}: recorded {_show(a)}, now {_show(b)}")
    for role in sorted(set(recorded.devices) | set(now.devices)):
        a, b = recorded.devices.get(role), now.devices.get(role)
        if a is None or b is None:
            accepted.append(f"[devices.{role}] {'added' if a is None else 'removed'}")
            continue
        for key in a.__dataclass_fields__:
            va, vb = getattr(a, key), getattr(b, key)
            if va == vb:
                continue
            line = f"[devices.{role}] {key}: recorded {_show(va)}, now {_show(vb)}"
            (accepted if key == "url" else refused).append(line)
    for key in recorded.session.__dataclass_fields__:  # metadata: who and what, not the data
        a, b = getattr(recorded.session, key), getattr(now.session, key)
        if a != b:
            accepted.append(f"[session] {key}: recorded {_show(a)}, now {_show(b)}")
    if not accepted and not refused and recorded.text != now.text:
        accepted.append("rig text differs in comments or formatting only")
    return accepted, refused


def _axis(values: Any) -> str:
    """An axis as ``[first, last] step S (N values)``."""
    v = np.asarray(values, float).reshape(-1)
    if len(v) == 0:
        return "(none)"
    step = f" step {float(np.median(np.diff(v))):g}" if len(v) > 1 else ""
    return f"[{v[0]:g}, {v[-1]:g}]{step} ({len(v)} values)"


def plan_changes(recorded: Mapping[str, Any], now: Plan) -> list[str]:
    """What differs between a session's recorded /plan and today's plan, each with both values."""
    a = recorded.get("attrs", {})
    out: list[str] = []
    for name, mine in (("roll_axis_deg", now.roll_axis_deg), ("pitch_axis_deg", now.pitch_axis_deg)):
        old, new = _axis(a.get(name, [])), _axis(mine)
        if old != new:
            out.append(f"{name.split('_')[0]} axis: recorded {old}, now {new}")
    n_old, n_new = len(np.asarray(recorded["roll_deg"]).reshape(-1)), len(now)
    if n_old != n_new:
        out.append(f"points: recorded {n_old}, now {n_new}")
    if str(a.get("order", "")) != now.order:
        out.append(f"order: recorded {a.get('order', '')!r}, now {now.order!r}")
    old_b = [int(b) for b in np.atleast_1d(a.get("beacons", [0]))]
    if old_b != list(now.beacons):
        out.append(f"beacons: recorded {old_b}, now {list(now.beacons)}")
    old_yaw = sorted({float(y) for y in np.asarray(recorded["yaw_deg"], float).reshape(-1)})
    new_yaw = sorted({float(y) for y in now.yaw_deg})
    if old_yaw != new_yaw:
        out.append(f"yaw visits: recorded {_show(tuple(old_yaw))} deg, now {_show(tuple(new_yaw))} deg")
    if not out:
        for name in ("roll_deg", "pitch_deg", "yaw_deg", "grid_index"):
            old_v = np.asarray(recorded[name], float).reshape(-1)
            new_v = np.asarray(getattr(now, name), float)
            bad = np.flatnonzero(old_v != new_v)
            if len(bad):
                k = int(bad[0])
                out.append(f"visit {k} {name}: recorded {old_v[k]:g}, now {new_v[k]:g}")
                break
    return out or ["the plan's SHA-256 digest (its visiting sequence)"]


def _sweep_values(rig: Rig) -> dict[str, Any]:
    return rig.sweep.as_dict()


def _show(v: Any) -> str:
    if isinstance(v, tuple):
        return "[" + ", ".join(_show(x) for x in v) + "]"
    return repr(v) if isinstance(v, str) else f"{v}"


def instrument_changes(before: dict[str, Any], now: dict[str, Any]) -> list[str]:
    """One line per role whose model or serial differs between the devices a session was last
    recorded with and the ones connected now (a role only one side has is not compared)."""
    out = []
    for role in sorted(set(before) & set(now)):
        old = {k: before[role].get(k) for k in ("model", "serial")}
        new = {k: now[role].get(k) for k in ("model", "serial")}
        if old != new:
            out.append(f"{role} {old['model']} serial {old['serial']}, now connected to {new['model']} "
                       f"serial {new['serial']}")
    return out


ACCEPT_NEW_DEVICES = "--accept-new-devices"

DEVICE_HISTORY = "device_history"
"""Root attribute: JSON list with one entry per start and per resume of a sweep, oldest first:
``{"at": "start" | "resume", "utc", "points_before", "emulated", "devices": {role: {"driver", "model",
"serial"}}}`` (``devices`` is only the last; this is every instrument the points came from)."""


def device_entry(devices: Mapping[str, Any], at: str, points_before: int, emulated: bool | None) -> dict[str, Any]:
    """The ``DEVICE_HISTORY`` entry of the ``identities()`` a start or resume connected to."""
    ids = {role: {k: (ident.get(k) if isinstance(ident, Mapping) else None) for k in ("driver", "model", "serial")}
           for role, ident in devices.items()}
    return {"at": at, "utc": utc_now(), "points_before": int(points_before), "emulated": emulated, "devices": ids}


def device_history(attrs: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Every start's and resume's instruments (``DEVICE_HISTORY``); for an older file without it,
    one entry made from its ``devices`` attribute; [] when neither is readable."""
    try:
        got = json.loads(str(attrs.get(DEVICE_HISTORY, "")) or "null")
        if isinstance(got, list):
            return got
        devices = json.loads(str(attrs.get("devices", "")) or "{}")
    except ValueError:
        return []
    return [device_entry(devices, "start", 0, None) | {"utc": ""}] if isinstance(devices, dict) and devices else []


METADATA = "metadata"
"""Root attribute: JSON ``{"operator", "sensor_id", "notes": [...]}`` from the rig's ``[session]`` and
``sweep --note`` (written at creation, kept by a resume; a resume's own notes are ``note`` events)."""

RIG_HISTORY = "rig_history"
"""Root attribute: JSON list of the rig texts a resume replaced (an accepted url or comment change),
oldest first, each ``{"rig_toml", "rig_sha256", "replaced_utc"}``."""


def resumed_metadata(attrs: Mapping[str, Any], rig: Rig, points_before: int) -> str | None:
    """The ``METADATA`` text after a resume whose rig's ``[session]`` changed the operator or sensor id:
    today's values, each earlier one in ``history`` as ``{key: old value, "until_point": n}``; None when
    nothing changed (or the file has no metadata)."""
    if METADATA not in attrs:
        return None
    meta = json.loads(str(attrs[METADATA]) or "{}")  # metadata_problem() was checked first
    changed = {k: meta.get(k, "") for k in ("operator", "sensor_id") if meta.get(k, "") != getattr(rig.session, k)}
    if not changed:
        return None
    history = [*meta.get("history", []), {**changed, "until_point": int(points_before)}]
    return json.dumps({**meta, **{k: getattr(rig.session, k) for k in changed}, "history": history})


def rig_history(attrs: Mapping[str, Any]) -> list[dict[str, str]]:
    """The earlier rig texts of a session (``RIG_HISTORY``); [] when none (or unreadable)."""
    try:
        got = json.loads(str(attrs.get(RIG_HISTORY, "[]")) or "[]")
    except ValueError:
        return []
    return got if isinstance(got, list) else []


def _old_rig(old: Session) -> Rig:
    return parse_recorded_rig(str(old.attrs.get("rig_toml", "")), source=f"{old.path}:/rig_toml")


def copy_session(old: Session, dst: Path, rig: Rig, plan: Plan, devices: dict[str, Any], *,
                 status: str | None = None, resume_command: str | None = None,
                 device_hist: list[dict[str, Any]] | None = None, metadata: str | None = None) -> None:
    """Write what ``old`` holds (verified rows, events, samples) into a fresh, closed file ``dst``:
    the resume copy step, which also clears a killed writer's open-for-write flag."""
    ev = {k: v for k, v in old.extras.get("events", {}).items() if k != "attrs"}
    keep = {k: old.attrs[k] for k in ("replay_of", "replay_of_sha256", "replay_speed", RIG_HISTORY, METADATA,
                                      DEVICE_HISTORY)
            if k in old.attrs}
    old_text = str(old.attrs.get("rig_toml", ""))
    if old_text and old_text != rig.text:  # an accepted change (a url, comments): the old text is kept
        history = rig_history(old.attrs) + [{"rig_toml": old_text, "rig_sha256": sha256_text(old_text),
                                             "replaced_utc": utc_now()}]
        keep[RIG_HISTORY] = json.dumps(history)
    if metadata is not None:  # a resume's: today's operator / sensor id, the earlier ones in its history
        keep[METADATA] = metadata
    elif metadata_problem(old.attrs):  # damaged (a repair's source): dropped, never signed as if intact
        keep.pop(METADATA, None)
    if device_hist is not None:  # a resume's: every start's and resume's instruments
        keep[DEVICE_HISTORY] = json.dumps(device_hist, default=str)
    _create(dst, rig, plan, devices, old.points, ev, str(old.attrs.get("created_utc", "")),
            old.extras.get("samples"), status=status or str(old.attrs.get("status", "aborted")),
            resume_command=resume_command if resume_command is not None else str(old.attrs.get("resume_command", "")),
            extra_attrs=keep)


def _value(row: PointRow | Mapping[str, Any], name: str, default: Any) -> Any:
    """A row's ``name`` (a PointRow's field or a mapping's key; ``default`` when a mapping has none)."""
    return getattr(row, name) if isinstance(row, PointRow) else row.get(name, default)


def _file_space(extent: tuple[int, ...], n: int, m: int) -> Any:
    """The dataspace of a dataset grown to ``extent`` with rows ``n .. n+m`` selected (every column
    of a point has the same extent: one space serves them all)."""
    space = h5s.create_simple(extent, (h5s.UNLIMITED,) + extent[1:])
    space.select_hyperslab((n,) + (0,) * (len(extent) - 1), (m,) + extent[1:])
    return space


class SweepFile:
    """Append-only writer of one sweep's session file."""

    def __init__(self, path: Path, lock=None):
        self.path = path
        self._lock = lock
        try:
            self._f = h5py.File(path, "a", libver=LIBVER)
            self._f.swmr_mode = True
        except H5_ERRORS as exc:
            if is_disk_full(exc):
                raise VisnavError(f"{path}: disk full opening the session for writing (nothing recorded); "
                                  "free space and run again") from None
            raise
        self._points = {name: self._f["points"][name] for name in ALL_COLUMNS}
        self._events = {name: self._f["events"][name] for name in ("t", "plan_index", "kind", "message")}
        self._samples = {name: self._f["samples"][name] for name in SAMPLE_COLUMNS} if "samples" in self._f else {}
        # The append's fast path (h5py's low-level calls the high-level ``resize`` + slice write make):
        # each column's dataset id and default, each sample column's (index, id, samples per point).
        self._point_ids = [(name, ds.id, ALL_COLUMNS[name].default) for name, ds in self._points.items()]
        self._sample_ids = [(j, self._samples[name].id, self._samples[name].shape[1])
                            for j, name in enumerate(SAMPLE_COLUMNS) if name in self._samples]
        self._memory_spaces: dict[tuple[int, ...], Any] = {}
        self.n_points = min(ds.shape[0] for ds in self._points.values())
        self.n_events = min(ds.shape[0] for ds in self._events.values())
        self.disk_full = False
        self._check_space = not space_checks_off()
        self._ballast = self._make_ballast()

    @classmethod
    def create(cls, path: str | Path, rig: Rig, plan: Plan, devices: dict[str, Any], *,
               resume_command: str = "", attrs: Mapping[str, Any] | None = None,
               emulated: bool | None = None) -> "SweepFile":
        """A new session file; refuses to overwrite one (that is what --resume is for)."""
        p = Path(path)
        attrs = {**(attrs or {}), DEVICE_HISTORY: json.dumps([device_entry(devices, "start", 0, emulated)], default=str)}
        if p.exists():
            raise VisnavError(f"{p}: exists; resume it with --resume or choose another --out")
        p.parent.mkdir(parents=True, exist_ok=True)
        lock = _take_lock(p)
        try:
            with atomic_write(p) as tmp:
                try:
                    _create(tmp, rig, plan, devices, {}, {}, utc_now(), resume_command=resume_command,
                            extra_attrs=attrs)
                except ImageDiskFull:
                    raise VisnavError(f"{p}: disk full before the sweep started (nothing recorded); "
                                      "free space and run again") from None
            return cls(p, lock)
        except BaseException:
            _release_lock(p, lock)
            raise

    @classmethod
    def resume(cls, path: str | Path, rig: Rig, plan: Plan, devices: dict[str, Any], *,
               resume_command: str | None = None, emulated: bool | None = None,
               accept_new_devices: bool = False) -> "SweepFile":
        """Reopen an aborted or killed sweep after checking that what determines the data matches.
        Other instruments (a changed model or serial) are refused unless ``accept_new_devices``;
        then each change is an event, and every start's and resume's instruments stay in ``DEVICE_HISTORY``."""
        p = Path(path)
        lock = _take_lock(p)
        try:
            return cls._resume_locked(p, rig, plan, devices, lock, resume_command, emulated, accept_new_devices)
        except BaseException:
            _release_lock(p, lock)
            raise

    @classmethod
    def _resume_locked(cls, p: Path, rig: Rig, plan: Plan, devices: dict[str, Any], lock,
                       resume_command: str | None, emulated: bool | None = None,
                       accept_new_devices: bool = False) -> "SweepFile":
        old = read_session(p)
        if old.attrs.get("source") != "sweep" or "plan" not in old.extras:
            raise VisnavError(f"{p}: not a sweep session (cannot resume an imported file)")
        accepted, refused = rig_changes(_old_rig(old), rig)
        if refused:
            more = f" (and {len(refused) - 1} more: {'; '.join(refused[1:3])})" if len(refused) > 1 else ""
            raise VisnavError(f"{p}: {rig.source} differs from the rig it was recorded with in what determines "
                              f"the data: {refused[0]}{more}; refusing to resume")
        digest = old.extras["plan"]["attrs"].get("digest")
        if digest != plan.digest():
            diff = plan_changes(old.extras["plan"], plan)
            more = f" (and {len(diff) - 1} more: {'; '.join(diff[1:3])})" if len(diff) > 1 else ""
            raise VisnavError(f"{p}: the plan differs from the one recorded: {diff[0]}{more}; refusing to resume")
        if old.attrs.get("status") == "complete":
            raise VisnavError(f"{p}: the sweep is already complete")
        damaged = metadata_problem(old.attrs)
        if damaged:  # a resume would sign the damaged text as if it were intact
            raise VisnavError(f"{p}: root attribute 'metadata' {damaged}; refusing to resume "
                              f"(visnav-lab check {p} says what else is damaged)")
        previous = json.loads(old.attrs.get("devices", "{}") or "{}")
        swapped = instrument_changes(previous, devices)
        if swapped and not accept_new_devices:
            more = f" (and {'; '.join(swapped[1:])})" if len(swapped) > 1 else ""
            raise VisnavError(f"{p}: recorded with {swapped[0]}{more}; refusing to resume "
                              f"(pass {ACCEPT_NEW_DEVICES} to continue with these instruments)")
        done = len(np.unique(old.points["plan_index"])) if old.n_points else 0
        hist = device_history(old.attrs) + [device_entry(devices or previous, "resume", done, emulated)]
        metadata = resumed_metadata(old.attrs, rig, done)
        # Copy what is there into a clean file (clears a killed writer's open-for-write flag).
        with atomic_write(p) as tmp:
            try:
                copy_session(old, tmp, rig, plan, devices or previous, status="aborted", resume_command=resume_command,
                             device_hist=hist, metadata=metadata)
            except ImageDiskFull as exc:
                raise ResumeDiskFull(p, exc.detail) from None
        out = cls(p, lock)
        for change in swapped:
            out.log("devices", f"accepted on resume ({ACCEPT_NEW_DEVICES}) after {done} points: recorded with {change}")
        for change in accepted:
            out.log("rig", f"accepted on resume: {change}")
        if accepted:
            out.log("rig", f"the rig text recorded before this resume is kept in the root attribute {RIG_HISTORY}")
        return out

    # -- space ------------------------------------------------------------------------------------

    def _make_ballast(self) -> Path | None:
        """Set aside space HDF5 can be given back if the disk fills between our check and its write."""
        bp = ballast_path(self.path)
        try:
            size = min(BALLAST_MAX, free_bytes(self.path) // 8) // 4096 * 4096
            if size < 4096:
                return None
            with bp.open("wb") as f:  # written (not sparse): the filesystem reserves its blocks at once
                f.write(b"\0" * size)
            return bp
        except OSError:
            with contextlib.suppress(OSError):
                bp.unlink()
            return None

    def _give_back_ballast(self) -> bool:
        if self._ballast is None:
            return False
        with contextlib.suppress(OSError):
            self._ballast.unlink()
        self._ballast = None
        return True

    def _room(self, new_bytes: int) -> bool:
        """True when the filesystem can take ``new_bytes`` of new chunks and HDF5's metadata."""
        if not self._check_space:
            return True
        try:
            return free_bytes(self.path) >= new_bytes + METADATA_SLACK
        except OSError:
            return True

    def _point_bytes(self, m: int) -> int:
        """Bytes of the chunks that appending ``m`` rows allocates (0 inside the current chunks)."""
        n = self.n_points
        new_chunks = (n + m + POINT_CHUNK - 1) // POINT_CHUNK - (n + POINT_CHUNK - 1) // POINT_CHUNK
        per = POINT_CHUNK * 8 * len(self._points)
        per += sum(POINT_CHUNK * ds.shape[1] * 8 for ds in self._samples.values())
        return new_chunks * (per + 512)

    def _event_bytes(self) -> int:
        n = self.n_events
        return EVENT_CHUNK * (8 + 8 + 16 + 240) + 512 if n % EVENT_CHUNK == 0 else 0

    def _write(self, action, plan_index: int, undo=None) -> None:
        """Run an HDF5 write; a full disk gives the ballast back, undoes the half-done write
        (``undo``: shrink the columns back), flushes again and raises DiskFull."""
        try:
            action()
        except H5_ERRORS as exc:
            if not is_disk_full(exc):
                raise
            self.disk_full = True
            self._give_back_ballast()
            with contextlib.suppress(*H5_ERRORS):
                if undo is not None:
                    undo()
                self._f.flush()
            raise DiskFull(self.path, plan_index) from None

    # -- writing ------------------------------------------------------------------------------------

    def done_plan_indices(self) -> set[int]:
        n = self.n_points
        return {int(i) for i in self._points["plan_index"][:n]}

    def append_point(self, rows: PointRow | Mapping[str, Any] | list[PointRow] | list[Mapping[str, Any]]) -> None:
        """Append one point (one row per beacon read) to every column and flush:
        after this returns, the point is safe.  DiskFull (nothing written) when it would not fit.

        Each dataset is grown and written with the two HDF5 calls h5py's ``ds.resize(...)`` and
        ``ds[n:] = ...`` end in (``H5Dset_extent``, ``H5Dwrite``), in the same order, without the
        high-level selection machinery around them (about a quarter of the time): the file's
        datasets, shapes and contents after each point are the same (tests/test_session_append.py)."""
        rows = [rows] if isinstance(rows, (Mapping, PointRow)) else rows
        n, m = self.n_points, len(rows)
        k = int(_value(rows[0], "plan_index", -1)) if rows else -1
        if self.disk_full or not self._room(self._point_bytes(m)):
            self.disk_full = True
            raise DiskFull(self.path, k)
        values = np.array([[float(_value(r, name, default)) for r in rows] for name, _, default in self._point_ids],
                          dtype=np.float64).reshape(len(self._point_ids), m)
        blocks = [self._sample_block(rows, j, spp) for j, _, spp in self._sample_ids]

        def write() -> None:
            if m:  # the samples before the points: a row counts once its columns are in
                for (_, dsid, spp), block in zip(self._sample_ids, blocks):
                    dsid.set_extent((n + m, spp))
                    dsid.write(self._memory_space((m, spp)), _file_space((n + m, spp), n, m), block)
                fspace, mspace = _file_space((n + m,), n, m), self._memory_space((m,))
                for (_, dsid, _), column in zip(self._point_ids, values):
                    dsid.set_extent((n + m,))
                    dsid.write(mspace, fspace, column)
            self._f.flush()

        def undo() -> None:
            for ds in list(self._points.values()) + list(self._samples.values()):
                ds.resize((n,) + ds.shape[1:])

        self._write(write, k, undo)
        self.n_points = n + m

    def _memory_space(self, shape: tuple[int, ...]) -> Any:
        """The in-memory dataspace of a block of ``shape`` (made once per shape)."""
        space = self._memory_spaces.get(shape)
        if space is None:
            space = self._memory_spaces[shape] = h5s.create_simple(shape)
        return space

    @staticmethod
    def _sample_block(rows: list[Any], j: int, spp: int) -> np.ndarray:
        """Sample column ``j`` of each row, rows x samples per point, NaN-padded (extra samples dropped)."""
        block = np.full((len(rows), spp), np.nan)
        for i, r in enumerate(rows):
            vals = [smp[j] for smp in _value(r, "samples", ())][:spp]
            block[i, : len(vals)] = vals
        return block

    def log(self, kind: str, message: str, plan_index: int = -1) -> bool:
        """Append an event (retry, fault, pause, resume, abort ...) and flush.  On a full disk the
        event is dropped (False): the points matter more than the log."""
        if not self._room(self._event_bytes()):
            self.disk_full = True
            return False
        n = self.n_events
        values = {"t": time.time(), "plan_index": plan_index, "kind": kind.encode()[:16],
                  "message": message.encode("utf-8", "replace")[:240]}

        def write() -> None:
            for name, ds in self._events.items():
                ds.resize((n + 1,))
                ds[n] = values[name]
            self._f.flush()

        def undo() -> None:
            for ds in self._events.values():
                ds.resize((n,))

        try:
            self._write(write, plan_index, undo)
        except DiskFull:
            return False
        self.n_events = n + 1
        return True

    def set_status(self, status: str) -> None:
        """running | paused | complete | aborted: rewritten in place (needs no new space)."""
        def write() -> None:
            self._f["state/status"][0] = status.encode()
            self._f.attrs.modify("status", np.array(status.encode(), dtype=STATUS_DTYPE))
            self._f["state/updated_utc"][0] = utc_now().encode()
            self._f.flush()

        try:
            self._write(write, -1)
        except DiskFull:
            if status != "aborted":
                raise

    def close(self) -> None:
        """Close the file and drop the lock and the ballast.  If HDF5 cannot close it (its last
        flush failed for lack of space) the path is kept in ``files_left_open()``."""
        try:
            if self._f.id.valid:
                self._f.close()
        except H5_ERRORS as exc:
            if not is_disk_full(exc):
                raise
            if self.path not in _UNCLOSED:
                _UNCLOSED.append(self.path)
            _KEEP_ALIVE.append((self._f, self._points, self._events, self._samples))
            print(f"visnav-lab: {self.path}: HDF5 could not finish its last write (disk full); "
                  "the points reported recorded are in the file", file=sys.stderr)
        finally:
            self._give_back_ballast()
            if self._lock is not None:
                _release_lock(self.path, self._lock)
                self._lock = None
