"""File helpers shared by the tasks: content digests, all-or-nothing writes and result
directories, and the free-space check every writer makes before it starts."""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import shutil
import sys
from pathlib import Path
from typing import Iterator

from visnav_lab.errors import VisnavError

ENOSPC_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


def read_text(path: str | os.PathLike[str], what: str, encoding: str = "utf-8") -> str:
    """The text of a user's input file; one-line VisnavErrors "PATH: WHAT not found" and
    "PATH: not a UTF-8 text file" (or the OS's reason) instead of tracebacks."""
    p = Path(path)
    try:
        return p.read_text(encoding=encoding)
    except FileNotFoundError:
        raise VisnavError(f"{p}: {what} not found") from None
    except UnicodeDecodeError:
        raise VisnavError(f"{p}: not a UTF-8 text file") from None
    except OSError as exc:
        raise VisnavError(f"{p}: cannot read {what}: {exc.strerror or exc}") from None


def sha256_of(path: Path) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def sha256_text(text: str) -> str:
    """Hex SHA-256 of a text's UTF-8 bytes (the rig text stored in sessions and calibrations)."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def check_result_dir(out_dir: Path, marker: str) -> Path:
    """The (absolute) result directory, refused if it holds anything but an earlier result.

    A directory may be replaced only when it is empty or holds ``marker``
    (the file every result of this kind has): never a folder of other files.
    """
    out = Path(out_dir).resolve()
    if out.exists():
        if not out.is_dir():
            raise VisnavError(f"{out_dir}: exists and is not a directory")
        if any(out.iterdir()) and not (out / marker).exists():
            raise VisnavError(f"{out_dir}: exists and holds other files (no {marker}); choose another --out")
    return out


def temp_beside(path: str | os.PathLike[str], pid: int | None = None) -> Path:
    """The temporary name a file or result directory is written under before it is renamed to
    ``path``: ``.NAME.tmp-PID`` beside it (``pid``: the writing process, default this one)."""
    p = Path(path)
    return p.with_name(f".{p.name}.tmp-{os.getpid() if pid is None else pid}")


def aside_beside(path: str | os.PathLike[str], pid: int | None = None) -> Path:
    """Where ``replace_dir`` moves an earlier result while the new one is renamed into place:
    ``.NAME.old-PID`` beside it."""
    p = Path(path)
    return p.with_name(f".{p.name}.old-{os.getpid() if pid is None else pid}")


def replace_dir(tmp: Path, out_dir: Path) -> None:
    """Move the finished ``tmp`` to ``out_dir`` (checked by ``check_result_dir``), replacing an
    earlier result only after success."""
    old = aside_beside(out_dir)
    if out_dir.exists():
        os.replace(out_dir, old)
    os.replace(tmp, out_dir)
    shutil.rmtree(old, ignore_errors=True)


# -- full disks ------------------------------------------------------------------------------------

def is_disk_full(exc: BaseException) -> bool:
    """True for an error that says the filesystem is full (also HDF5's, which arrive as
    RuntimeError/OSError with ``errno = 28`` in the text)."""
    if isinstance(exc, OSError) and exc.errno in ENOSPC_ERRNOS:
        return True
    text = str(exc)
    return "errno = 28" in text or "No space left on device" in text or "Disk quota exceeded" in text


def nearest_existing(path: str | os.PathLike[str]) -> Path:
    """``path`` (absolute) or its nearest parent that exists."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def free_bytes(path: str | os.PathLike[str]) -> int:
    """Bytes an unprivileged writer may still use on the filesystem that holds ``path``
    (or would hold it: the nearest existing parent is asked)."""
    st = os.statvfs(nearest_existing(path))
    return int(st.f_bavail) * int(st.f_frsize)


def human_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if abs(n) < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


OVERRIDE_FLAG = "--ignore-free-space"


def ensure_free_space(path: str | os.PathLike[str], needed_bytes: float, what: str, *,
                      override: bool = False, margin: float = 1.2, warn=None) -> None:
    """Refuse to start writing ``what`` at ``path`` when its filesystem cannot hold
    ``needed_bytes`` (times ``margin``): a one-line VisnavError naming the path, the estimate,
    the free space and the override flag.  With ``override`` it only warns (on stderr, or
    through ``warn(line)``).  Call it before anything is written or moved.
    """
    free = free_bytes(path)
    need = float(needed_bytes) * margin
    if free >= need:
        return
    line = (f"{path}: {what} needs about {human_bytes(need)} and only {human_bytes(free)} are free "
            f"on its filesystem")
    if not override:
        raise VisnavError(f"{line}; free some space, choose another output, or pass {OVERRIDE_FLAG}")
    (warn or (lambda text: print(f"visnav-lab: warning: {text}", file=sys.stderr, flush=True)))(
        f"{line} ({OVERRIDE_FLAG}: going ahead)")


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` when the block succeeds,
    remove it when the block fails, so ``path`` is either the old file or the whole new one.
    A full disk becomes a one-line VisnavError naming ``path``."""
    p = Path(path)
    tmp = temp_beside(p)
    try:
        yield tmp
        os.replace(tmp, p)
    except VisnavError:
        raise
    except Exception as exc:
        if is_disk_full(exc):
            raise VisnavError(f"{p}: cannot write it: disk full (nothing written; free space and run again)") from None
        if isinstance(exc, OSError):  # name the user's path, not the temporary one
            raise VisnavError(f"{p}: cannot write it: {exc.strerror or exc}") from None
        raise
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` all or nothing (``atomic_write``); errors name ``path``."""
    p = Path(path)
    with atomic_write(p) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return p


def write_json(path: str | os.PathLike[str], doc: object) -> Path:
    """Write ``doc`` as indented JSON to ``path`` all or nothing (values JSON cannot hold become strings)."""
    import json

    return write_text_atomic(path, json.dumps(doc, indent=2, default=str) + "\n")
