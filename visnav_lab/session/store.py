"""Read and write session files (HDF5 session format, documented in docs/session-format.md).

Layout of format version 1::

    /                    attrs: format="visnav-lab-session", format_version=1,
                                software_version, rig_toml, created_utc, status, source
    /points/<column>     one 1-D float64 dataset per column (chunked, resizable),
                         attr "unit"; all columns have the same length, one row per
                         gimbal point

Files are written to a temporary name beside the target and renamed into
place when complete, so a failed write never leaves a half-written session.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import h5py
import numpy as np

from visnav_lab import __version__
from visnav_lab.errors import VisnavError
from visnav_lab.files import atomic_write, is_disk_full, sha256_text
from visnav_lab.rig import Rig, parse_recorded_rig
from visnav_lab.session.hdf5_flags import superblock, unflagged_copy
from visnav_lab.session.lock import writer_alive
from visnav_lab.session.validate import plan_problems, point_problems

FORMAT_NAME = "visnav-lab-session"
FORMAT_VERSION = 2
STATIC_FORMAT_VERSION = 1  # what SessionWriter (imports) writes; sweeps write FORMAT_VERSION


@dataclass(frozen=True)
class Column:
    unit: str
    required: bool
    doc: str
    default: float = np.nan


COLUMNS: dict[str, Column] = {
    "roll_deg": Column("deg", True, "commanded gimbal roll (axis 1)"),
    "pitch_deg": Column("deg", True, "commanded gimbal pitch (axis 2)"),
    "yaw_deg": Column("deg", True, "yaw of the sensor mount"),
    "vx": Column("1", True, "mean normalised PSD x imbalance, in [-1, 1]"),
    "vy": Column("1", True, "mean normalised PSD y imbalance, in [-1, 1]"),
    "sum": Column("full scale", True, "mean PSD sum signal (light level)"),
    "vx_std": Column("1", False, "standard deviation of the vx samples"),
    "vy_std": Column("1", False, "standard deviation of the vy samples"),
    "n_samples": Column("1", False, "number of PSD samples averaged", default=1.0),
    "beacon": Column("1", False, "beacon id the row reads (0 = beacon_m, then extra_beacons_m)", default=0.0),
}
"""Per-point columns of format v1, declared once: unit, required, meaning."""

SWEEP_COLUMNS: dict[str, Column] = {
    "plan_index": Column("1", False, "position in the plan's visiting order", default=-1.0),
    "grid_index": Column("1", False, "roll-major index into the grid; -1 = reference revisit", default=-1.0),
    "roll_meas_deg": Column("deg", False, "encoder roll after settling"),
    "pitch_meas_deg": Column("deg", False, "encoder pitch after settling"),
    "sum_std": Column("full scale", False, "standard deviation of the sum samples (when the driver reports them)"),
    "t_start": Column("s", False, "UNIX time the move to the point began"),
    "t_end": Column("s", False, "UNIX time the point was recorded"),
    "settle_s": Column("s", False, "time from motion done to a stable PSD reading"),
    "low_signal": Column("1", False, "1 where the light level was below the rig's low_signal_sum", default=0.0),
    "saturated": Column("1", False, "1 where the PSD electronics reported saturation", default=0.0),
    "attempts": Column("1", False, "tries it took to record the point", default=1.0),
}
"""Columns format v2 adds for sweeps (absent in v1 files: read as their defaults)."""

ALL_COLUMNS: dict[str, Column] = {**COLUMNS, **SWEEP_COLUMNS}


@dataclass
class Session:
    """A session read from disk: the rig it was taken on and its per-point table."""

    path: Path
    rig: Rig
    points: dict[str, np.ndarray]
    attrs: dict[str, Any] = field(default_factory=dict)
    extras: dict[str, dict[str, Any]] = field(default_factory=dict)  # /plan and /events of sweeps

    @property
    def n_points(self) -> int:
        return len(self.points["vx"])


def utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


CHECKSUMS = "fletcher32+sha256"
"""Root attribute ``checksums`` of files that carry them: Fletcher-32 on every dataset, SHA-256 of
the rig text (``rig_sha256``) and of the plan (``/plan`` attribute ``digest``)."""

H5_ERRORS: tuple[type[BaseException], ...] = (
    OSError, RuntimeError, KeyError, ValueError, IndexError, TypeError, AttributeError, OverflowError,
    MemoryError, SystemError, UnicodeDecodeError, AssertionError,
)
"""What h5py raises on a corrupted file (HDF5 errors arrive as OSError/RuntimeError/KeyError,
damaged metadata as ValueError/IndexError/TypeError, bad attribute text as UnicodeDecodeError)."""

STATUSES = ("running", "paused", "complete", "aborted")

LIBVER = ("v110", "latest")
"""HDF5 format bounds of every file visnav-lab writes: the 1.10 format (superblock v3 with
metadata checksums; the minimum SWMR needs), readable by HDF5 1.10+ tools such as Debian's
h5dump 1.10.8.  ``libver="latest"`` would write HDF5 2.0's format, which 1.10 cannot open."""

NO_SPACE_CHECK_ENV = "VISNAV_NO_SPACE_CHECK"
"""Set to 1 to skip the free-space checks before writes (tests of the ENOSPC recovery paths)."""

WRITE_SLACK = 4096
"""Bytes kept free beyond a file image's own size when it is written."""


class ImageDiskFull(VisnavError):
    """A file image did not fit on its disk: nothing was left behind at its path."""

    def __init__(self, path: Path, detail: str) -> None:
        self.path = path
        self.detail = detail
        super().__init__(f"{path}: disk full: {detail}")


def space_checks_off() -> bool:
    return os.environ.get(NO_SPACE_CHECK_ENV, "") in ("1", "true", "yes")


def memory_h5(name: str | Path) -> h5py.File:
    """A new HDF5 file built in memory (nothing touches the disk until ``write_image``): a full
    disk then fails a plain Python write, never an HDF5 flush (which leaves HDF5 unable to
    close the file and the interpreter crashing at exit)."""
    return h5py.File(str(name), "w", driver="core", backing_store=False, libver=LIBVER)


def file_image(f: h5py.File) -> bytes:
    """The bytes of an in-memory file (``memory_h5``), complete; the file is closed."""
    f.flush()
    image = f.id.get_file_image()
    f.close()
    return image


def write_image(path: Path, image: bytes, what: str = "the file") -> None:
    """Write ``image`` to ``path`` (a temporary name the caller renames), checking the free space
    first; on a full disk the partial file is removed and ``ImageDiskFull`` raised."""
    from visnav_lab.files import free_bytes, human_bytes

    path = Path(path)
    try:
        free = None if space_checks_off() else free_bytes(path)
    except OSError:
        free = None
    if free is not None and free < len(image) + WRITE_SLACK:
        raise ImageDiskFull(path, f"{what} needs {human_bytes(len(image))} and only {human_bytes(free)} "
                                  "are free (nothing written)")
    try:
        with path.open("wb") as out:
            out.write(image)
            out.flush()
            os.fsync(out.fileno())
    except OSError as exc:
        with contextlib.suppress(OSError):
            path.unlink()
        if is_disk_full(exc):
            raise ImageDiskFull(path, f"{what} ({human_bytes(len(image))}) did not fit (nothing written)") from None
        raise


def write_root_attrs(attrs: Any, rig: Rig, format_version: int, created_utc: str, source: str) -> None:
    """The root attributes every session file starts with: format, versions, the rig text and its SHA-256."""
    attrs["format"] = FORMAT_NAME
    attrs["format_version"] = format_version
    attrs["software_version"] = __version__
    attrs["rig_toml"] = rig.text
    attrs["rig_sha256"] = sha256_text(rig.text)
    attrs["checksums"] = CHECKSUMS
    attrs["created_utc"] = created_utc
    attrs["source"] = source


def checksummed(**kwargs: Any) -> dict[str, Any]:
    """``create_dataset`` options of every dataset visnav-lab writes: chunked, Fletcher-32."""
    return {"fletcher32": True, **kwargs}


class SessionWriter:
    """Write a session to ``path`` via a temporary file renamed on ``commit()``.

    Use as a context manager: leaving the block normally commits; an exception
    removes the temporary file and leaves ``path`` untouched.  Every dataset
    carries a Fletcher-32 checksum and the root the SHA-256 of the rig text.
    """

    def __init__(self, path: str | Path, rig: Rig, *, source: str = "", status: str = "complete"):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = memory_h5(self.path)  # built in memory (nothing on disk), written whole at commit
        a = self._file.attrs
        write_root_attrs(a, rig, STATIC_FORMAT_VERSION, utc_now(), source)
        a["status"] = status
        grp = self._file.create_group("points")
        for name, col in COLUMNS.items():
            ds = grp.create_dataset(name, shape=(0,), maxshape=(None,), dtype="f8", **checksummed(chunks=(1024,)))
            ds.attrs["unit"] = col.unit
            ds.attrs["doc"] = col.doc

    def append(self, rows: Mapping[str, np.ndarray]) -> None:
        """Append rows given as equal-length column arrays (optional columns may be absent)."""
        missing = [c for c, spec in COLUMNS.items() if spec.required and c not in rows]
        if missing:
            raise ValueError(f"missing required columns {missing}")
        n = len(np.atleast_1d(rows["vx"]))
        grp = self._file["points"]  # in memory: a full disk cannot fail these writes (see commit)
        for name, spec in COLUMNS.items():
            values = np.asarray(rows.get(name, np.full(n, spec.default)), dtype=float).reshape(-1)
            ds = grp[name]
            start = ds.shape[0]
            ds.resize((start + n,))
            ds[start:] = values

    def commit(self) -> Path:
        """Write the file image to a temporary name and rename it to ``path``.

        The only disk writes are ``write_image``'s (a full disk: ``ImageDiskFull``) and
        ``atomic_write``'s rename (which turns any disk-full or other OSError into a VisnavError
        naming ``path``); ``file_image`` works in memory."""
        try:
            with atomic_write(self.path) as tmp:
                write_image(tmp, file_image(self._file), "the session")
        except ImageDiskFull:
            self.discard()
            raise VisnavError(f"{self.path}: disk full while writing it (nothing written)") from None
        except (VisnavError, *H5_ERRORS):  # atomic_write's (naming self.path), or HDF5's own
            self.discard()
            raise
        return self.path

    def discard(self) -> None:
        """Drop the in-memory file (``atomic_write`` has removed any temporary file already)."""
        with contextlib.suppress(*H5_ERRORS):
            if self._file.id.valid:
                self._file.close()

    def __enter__(self) -> "SessionWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


def open_h5_for_reading(p: Path) -> h5py.File:
    """Open an HDF5 file read-only, also while (or after) a sweep writes it in SWMR mode.

    A file flagged open for writing is opened as an SWMR reader only while its writer is
    alive (it holds the session's lock) and the file is not shorter than its superblock says;
    a killed writer's file is read from a copy with the flags cleared (``hdf5_flags``): an
    SWMR reader retries every metadata checksum failure with growing waits, which on a
    damaged file looks like a hang.
    """
    try:
        return h5py.File(p, "r")
    except H5_ERRORS as exc:
        plain_error = exc
    if "already open for write" not in str(plain_error):
        raise plain_error
    with p.open("rb") as f:
        sb = superblock(f.read(48))
    if sb is not None and p.stat().st_size < sb[2]:
        raise OSError(f"truncated file: eof = {p.stat().st_size}, stored_eof = {sb[2]}")
    if not writer_alive(p):
        copy = unflagged_copy(p)
        if copy is not None:
            try:
                return h5py.File(copy, "r")
            finally:
                copy.unlink(missing_ok=True)  # the open file stays readable
    try:  # a sweep writing it now: its file is flagged as open for SWMR writing
        return h5py.File(p, "r", swmr=True)
    except H5_ERRORS:
        raise plain_error from None


def h5_reason(exc: BaseException) -> str:
    """One short line for what HDF5 said about a damaged object."""
    text = " ".join(str(exc).split())
    low = text.lower()
    if "checksum" in low or "filter returned failure" in low or "fletcher" in low:
        return "fails its checksum: corrupted"
    if isinstance(exc, MemoryError):
        return "its stored size is absurd (corrupted metadata)"
    if isinstance(exc, UnicodeDecodeError):
        return "its text is not valid UTF-8 (corrupted)"
    return f"unreadable ({type(exc).__name__}: {text[:160]})"


def unopenable(exc: BaseException) -> str:
    """Why HDF5 would not open a file, for a user."""
    text = str(exc).lower()
    if "truncated file" in text:
        return "the file is truncated (shorter than HDF5's own record of its end): it was cut short or damaged"
    if "file signature not found" in text:
        return "not an HDF5 file (expected a visnav-lab session or calibration file)"
    return f"HDF5 cannot open it: its superblock or root group is damaged ({h5_reason(exc)})"


class Findings:
    """Problems met while reading one file: the first is raised (strict) or all are kept (check)."""

    def __init__(self, path: Path, strict: bool) -> None:
        self.path = path
        self.strict = strict
        self.problems: list[str] = []
        self.intact: list[str] = []
        self.notes: list[str] = []

    def fail(self, where: str, what: str) -> None:
        line = f"{self.path}: {where}: {what}"
        if self.strict:
            raise VisnavError(line)
        self.problems.append(line)

    def get(self, where: str, read: Callable[[], Any]) -> Any:
        """``read()``, or BAD after recording why the object at ``where`` cannot be read."""
        try:
            return read()
        except VisnavError:
            raise
        except H5_ERRORS as exc:
            self.fail(where, h5_reason(exc))
            return BAD


BAD: Any = object()
"""What ``Findings.get`` returns for an object that could not be read."""


def _attr_text(f: Findings, obj: Any, where: str, name: str, default: Any = None) -> Any:
    def read() -> Any:
        return _text(obj.attrs[name]) if name in obj.attrs else default

    return f.get(f"{where} attribute '{name}'", read)


def _column(f: Findings, ds: Any, where: str, n_rows: int, file_size: int) -> Any:
    """Rows 0..n_rows of a 1-D numeric dataset, refused when its shape cannot be real."""
    def read() -> np.ndarray:
        if not isinstance(ds, h5py.Dataset) or ds.ndim != 1 or ds.dtype.kind not in "biuf":
            raise VisnavError(f"{f.path}: {where}: not a 1-D numeric column")
        return np.asarray(ds[:n_rows], dtype=float)

    return f.get(where, read)


def _lengths(f: Findings, grp: Any, names: list[str], where: str, file_size: int) -> dict[str, int] | Any:
    def read() -> dict[str, int]:
        out = {}
        for name in names:
            ds = grp[name]
            if not isinstance(ds, h5py.Dataset) or ds.ndim < 1:
                raise VisnavError(f"{f.path}: {where}/{name}: not a dataset of rows")
            rows = int(ds.shape[0])
            row_bytes = ds.dtype.itemsize * int(np.prod(ds.shape[1:], dtype=np.int64))
            # shapes come from (possibly corrupted) metadata: rows the file cannot hold are not real
            if rows < 0 or rows * max(row_bytes, 1) > file_size + (1 << 20):
                raise VisnavError(f"{f.path}: {where}/{name}: claims {rows} rows, more than the "
                                  f"{file_size}-byte file can hold (corrupted metadata)")
            out[name] = rows
        return out

    return f.get(where, read)


def inspect_session(path: str | Path, *, strict: bool = True, validate: bool = True) -> tuple[Session | None, Findings]:
    """Read and verify a session file.

    ``strict``: the first problem is raised as a one-line VisnavError naming the
    file and the dataset or attribute; otherwise every problem found is kept in
    the returned ``Findings`` (for ``visnav-lab check``) and the session is
    None when any was found.  Verified: HDF5's own metadata checksums (files
    written in the 1.10 format, ``LIBVER``), Fletcher-32 of every dataset, the
    SHA-256 of the rig text and of the plan, and the values
    (``visnav_lab.session.validate``).
    """
    p = Path(path)
    f = Findings(p, strict)
    if not p.exists():
        raise VisnavError(f"{p}: session file not found")
    try:
        h5 = open_h5_for_reading(p)
    except H5_ERRORS as exc:
        raise VisnavError(f"{p}: {unopenable(exc)}") from None
    try:
        with h5:
            session = _read(f, h5, validate)
    except VisnavError:
        raise
    except H5_ERRORS as exc:  # anything the guarded steps did not expect
        f.fail("/", h5_reason(exc))
        session = None
    if f.problems:
        session = None
    return session, f


def _read(f: Findings, h5: h5py.File, validate: bool) -> Session | None:
    p = f.path
    file_size = p.stat().st_size
    fmt = _attr_text(f, h5, "/", "format")
    if fmt is BAD:
        return None
    if fmt != FORMAT_NAME:
        raise VisnavError(f"{p}: not a visnav-lab session (root attribute 'format' is {fmt!r})")
    version = f.get("/ attribute 'format_version'", lambda: int(h5.attrs.get("format_version", -1)))
    if version is BAD:
        return None
    if version < 1 or version > FORMAT_VERSION:
        raise VisnavError(
            f"{p}: session format version {version} is not supported "
            f"(this visnav-lab {__version__} reads versions 1..{FORMAT_VERSION})"
        )
    attrs: dict[str, Any] = {}
    names = f.get("/ attributes", lambda: list(h5.attrs.keys()))
    if names is BAD:
        return None
    for k in names:
        v = _attr_text(f, h5, "/", k)
        if v is not BAD:
            attrs[k] = v
    checks = attrs.get("checksums")
    why = signed_by(version, attrs)
    if checks is None and why:
        f.fail("/ attribute 'checksums'", f"missing, but the file carries checksums ({why}): "
                                          "deleted or damaged; its checksums are verified anyway")
    elif checks is None:
        f.notes.append("no checksums (older file): values checked, bytes cannot be verified")
    elif checks != CHECKSUMS:
        f.fail("/ attribute 'checksums'", f"is {checks!r}, expected {CHECKSUMS!r}")
    checks = checks if checks is not None or not why else CHECKSUMS  # verify whatever checksums exist
    rig_text = attrs.get("rig_toml")
    if not isinstance(rig_text, str):
        f.fail("/ attribute 'rig_toml'", "missing or not text")
        return None
    if checks is not None:
        want = attrs.get("rig_sha256")
        got = sha256_text(rig_text)
        if want != got:
            f.fail("/ attribute 'rig_toml'", f"SHA-256 is {got[:12]}..., the stored rig_sha256 says "
                                             f"{str(want)[:12]}...: the rig text is corrupted")
            return None
        f.intact.append("rig text (SHA-256 verified)")
    if "rig_history" in attrs:
        _check_rig_history(f, attrs["rig_history"])
    if "metadata" in attrs or METADATA_SHA256 in attrs:
        _check_metadata(f, attrs)
    rig = parse_recorded_rig(rig_text, source=f"{p}:/rig_toml") if f.strict else _lenient_rig(f, rig_text)
    if rig is None:
        return None
    if rig.ignored:
        f.notes.append(f"rig keys this version no longer knows (ignored): {', '.join(rig.ignored)}")
    status = attrs.get("status")
    has = f.get("/ links", lambda: {g: g in h5 for g in ("points", "plan", "events", "samples", "state")})
    if has is BAD:
        return None
    if not has["points"]:
        f.fail("/points", "missing: the session has no points table")
        return None
    grp = f.get("/points", lambda: h5["points"])
    if grp is BAD:
        return None
    members = f.get("/points members", lambda: set(grp.keys()))
    if members is BAD:
        return None
    for name, spec in COLUMNS.items():
        if spec.required and name not in members:
            f.fail(f"/points/{name}", "required column missing")
            return None
    present = [name for name in ALL_COLUMNS if name in members]
    lengths = _lengths(f, grp, present, "/points", file_size)
    if lengths is BAD:
        return None
    n = min(lengths.values())
    longest = max(lengths.values())
    sweep_file = has["plan"]
    allowed_short = 0 if not sweep_file else 8  # a killed writer: one point's rows cut short
    if longest - n > allowed_short:
        short = min(lengths, key=lengths.get)
        f.fail(f"/points/{short}", f"has {n} rows, other columns {longest}: the columns disagree")
    points: dict[str, np.ndarray] = {}
    for name in present:
        col = _column(f, grp[name], f"/points/{name}", n, file_size)
        if col is not BAD:
            points[name] = col
    if checks is not None:
        _require_fletcher(f, grp, present, "/points")
    if len(points) != len(present):
        broken = [name for name in present if name not in points]
        f.intact.append(f"/points: {len(points)} of {len(present)} columns x {n} rows"
                        + (" (Fletcher-32 verified)" if checks else "") + f"; damaged: {', '.join(broken)}")
        return None
    f.intact.append(f"/points: {len(present)} columns x {n} rows" + (" (Fletcher-32 verified)" if checks else ""))
    for name, spec in ALL_COLUMNS.items():
        if name not in points:
            points[name] = np.full(n, spec.default)
    extras: dict[str, dict[str, Any]] = {}
    for group in ("plan", "events"):
        if has[group]:
            got = _group(f, h5, group, file_size, checks is not None)
            if got is BAD:
                return None
            extras[group] = got
    if has["samples"]:
        got = _group(f, h5, "samples", file_size, checks is not None, rows=n)
        if got is BAD:
            return None
        extras["samples"] = got
    if "events" in extras:
        ev = extras["events"]
        cols = [k for k in ev if k != "attrs"]
        m = min(len(ev[k]) for k in cols) if cols else 0
        if cols and max(len(ev[k]) for k in cols) - m > 1:
            f.fail("/events", "its columns disagree in length by more than the one event being written")
        for k in cols:
            ev[k] = ev[k][:m]
    if has["state"]:
        st = f.get("/state/status", lambda: _text(h5["state/status"][0]))
        if st is BAD:
            return None
        status = st
        attrs["status"] = st
    if status not in STATUSES:
        f.fail("/ attribute 'status'", f"is {status!r}, not one of {', '.join(STATUSES)}")
    if "devices" in attrs:
        try:
            json.loads(attrs["devices"] or "{}")
        except (ValueError, TypeError):
            f.fail("/ attribute 'devices'", "not valid JSON (corrupted)")
    session = Session(path=p, rig=rig, points=points, attrs=attrs, extras=extras)
    if "plan" in extras:
        plan = extras["plan"]
        if not all(k in plan for k in ("roll_deg", "pitch_deg", "yaw_deg", "grid_index")):
            f.fail("/plan", "a plan dataset is missing")
            return None
        digest = plan["attrs"].get("digest")
        for where, what in plan_problems(rig, plan, str(digest)):
            f.fail(where, what)
        if not f.problems:
            f.intact.append(f"/plan: {len(plan['roll_deg'])} visits (SHA-256 digest verified)")
    if validate and not f.problems:
        for where, what in point_problems(rig, points, extras.get("plan")):
            f.fail(where, what)
        if not f.problems:
            f.intact.append(f"values: {n} rows within the rig's limits and the format's ranges")
    return session


def signed_by(version: Any, attrs: Mapping[str, Any]) -> str:
    """Why a file must carry checksums ("" for an older file that has none): format version 2,
    or any checksum attribute present.  Deleting ``checksums`` never turns the checks off."""
    try:
        v2 = int(version) >= 2
    except (TypeError, ValueError):
        v2 = False
    if v2:
        return f"format_version {version}"
    if "rig_sha256" in attrs:
        return "it has rig_sha256"
    return ""


METADATA_SHA256 = "metadata_sha256"
"""Root attribute: hex SHA-256 of the root ``metadata`` text (operator, sensor id, notes), written with it."""


def metadata_problem(attrs: Mapping[str, Any]) -> str:
    """What is wrong with the root ``metadata`` attribute ("" when intact or absent): deleted while its
    ``metadata_sha256`` is there, failing that checksum, or not a JSON object."""
    text, want = attrs.get("metadata"), attrs.get(METADATA_SHA256)
    if text is None:
        return f"missing, but the file carries its {METADATA_SHA256} (deleted)" if want is not None else ""
    if not isinstance(text, str):
        return "not text (corrupted)"
    if want is not None and sha256_text(text) != want:
        return f"fails its SHA-256 ({METADATA_SHA256}): corrupted"
    try:
        meta = json.loads(text or "{}")
    except ValueError:
        return "not JSON (corrupted)"
    return "" if isinstance(meta, dict) else "not a JSON object (corrupted)"


def _check_metadata(f: Findings, attrs: Mapping[str, Any]) -> None:
    """``check`` reports damaged metadata; a read goes on (the data do not depend on it) and ``info``
    says "metadata unreadable"."""
    why = metadata_problem(attrs)
    if why and not f.strict:
        f.fail("/ attribute 'metadata'", why)
    elif not why and METADATA_SHA256 in attrs:
        f.intact.append("session metadata (SHA-256 verified)")


def _check_rig_history(f: Findings, text: Any) -> None:
    """The rig texts earlier resumes replaced: each against its own SHA-256."""
    where = "/ attribute 'rig_history'"
    try:
        entries = json.loads(str(text))
        assert isinstance(entries, list)
        pairs = [(str(e["rig_toml"]), str(e["rig_sha256"])) for e in entries]
    except (ValueError, TypeError, KeyError, AssertionError):
        f.fail(where, "not a JSON list of {rig_toml, rig_sha256} (corrupted)")
        return
    for k, (old_text, want) in enumerate(pairs):
        if sha256_text(old_text) != want:
            f.fail(where, f"entry {k}: the rig text fails its SHA-256 (corrupted)")
            return
    if pairs:
        f.intact.append(f"rig history: {len(pairs)} earlier rig text(s) (SHA-256 verified)")


def _lenient_rig(f: Findings, text: str) -> Rig | None:
    try:
        return parse_recorded_rig(text, source=f"{f.path}:/rig_toml")
    except VisnavError as exc:
        f.problems.append(str(exc))
        return None


def _require_fletcher(f: Findings, grp: Any, names: list[str], where: str) -> None:
    for name in names:
        ok = f.get(f"{where}/{name}", lambda: bool(grp[name].fletcher32))
        if ok is False:
            f.fail(f"{where}/{name}", "written without its Fletcher-32 checksum in a file that claims checksums")


def _group(f: Findings, h5: h5py.File, group: str, file_size: int, checks: bool, rows: int | None = None) -> Any:
    """Every dataset of /plan, /events or /samples (``rows``: only the first rows) and the group's attributes."""
    g = f.get(f"/{group}", lambda: h5[group])
    if g is BAD:
        return BAD
    names = f.get(f"/{group} members", lambda: list(g.keys()))
    if names is BAD:
        return BAD
    lengths = _lengths(f, g, names, f"/{group}", file_size)
    if lengths is BAD:
        return BAD
    out: dict[str, Any] = {}
    for name in names:
        def read(name: str = name) -> Any:
            ds = g[name]
            return ds[()] if rows is None else ds[:rows]

        v = f.get(f"/{group}/{name}", read)
        if v is BAD:
            return BAD
        out[name] = v
    if checks:
        _require_fletcher(f, g, names, f"/{group}")
    attrs = {}
    keys = f.get(f"/{group} attributes", lambda: list(g.attrs.keys()))
    if keys is BAD:
        return BAD
    for k in keys:
        v = _attr_text(f, g, f"/{group}", k)
        if v is BAD:
            return BAD
        attrs[k] = v
    out["attrs"] = attrs
    return out


def read_session(path: str | Path) -> Session:
    """Open and verify a session file; any problem is a one-line VisnavError naming the file and the
    dataset or attribute (a missing, foreign, too-new, corrupted or implausible file).

    Works on a session being written by a sweep (SWMR) and on one whose writer
    was killed: rows are counted up to the shortest column, so a point whose
    write was cut short is not read.
    """
    session, _ = inspect_session(path, strict=True)
    assert session is not None
    return session


def _text(v: Any) -> Any:
    return v.decode() if isinstance(v, bytes) else v
