"""The fit after a replay in the live view, in a child process so that it can be cancelled.

``calib``'s fit has no cancel point, and a thread cannot be stopped, so ``FitChild.run`` (on
the live view's worker thread) starts ``tasks.fit.fit_session`` in a spawned child process and
waits for its result on a pipe; ``cancel`` (from the GUI thread or a signal) kills the child and
removes what it left: ``fit_session`` writes into ``files.temp_beside`` of the result directory
and renames it (``files.replace_dir``, which moves an earlier result to ``files.aside_beside`` first),
so after the kill the temp directory is deleted and an earlier result moved back.  A cancelled
fit leaves the result directory as it was before.
"""

from __future__ import annotations

import multiprocessing
import shutil
import signal
import threading
from pathlib import Path
from typing import Any

from visnav_lab.errors import VisnavError
from visnav_lab.files import aside_beside, temp_beside

POLL_S = 0.05


class FitCancelled(Exception):
    """The fit was cancelled; nothing of it was written."""


def _fit_in_child(session: str, out_dir: str, options: Any, conn: Any) -> None:
    # Ctrl-C reaches the whole process group: the live view decides (it cancels the fit by a kill).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    from visnav_lab.tasks.fit import fit_session

    try:
        conn.send(("ok", fit_session(session, out_dir, options)))
    except VisnavError as exc:
        conn.send(("error", str(exc)))
    except BaseException as exc:  # noqa: BLE001 (said in the parent, as the fit's failure)
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


def _die_with_parent() -> None:
    """Linux: the child gets SIGKILL when the live view's process ends, however it ends."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def clean_after_kill(out_dir: Path, pid: int) -> None:
    """What a killed ``fit_session`` of process ``pid`` may leave beside ``out_dir``: its temp
    directory (deleted) and an earlier result it had moved aside (moved back)."""
    shutil.rmtree(temp_beside(out_dir, pid), ignore_errors=True)
    old = aside_beside(out_dir, pid)
    if old.exists():
        if out_dir.exists():  # killed after the new result was in place: it stays, the old one goes
            shutil.rmtree(old, ignore_errors=True)
        else:
            old.replace(out_dir)


class FitChild:
    """``FitChild(session, out_dir, options).run()`` -> ``(FitResult, out_dir)``; ``cancel()`` from any thread."""

    def __init__(self, session: Path, out_dir: Path, options: Any) -> None:
        self.session, self.out_dir, self.options = Path(session), Path(out_dir), options
        self.pid: int | None = None
        self._cancelled = threading.Event()
        self._lock = threading.Lock()
        self._proc: Any = None

    def run(self) -> tuple[Any, Path]:
        ctx = multiprocessing.get_context("spawn")  # no fork of a process with Qt and threads
        receive, send = ctx.Pipe(duplex=False)
        with self._lock:
            if self._cancelled.is_set():
                raise FitCancelled("the fit was cancelled before it started")
            self._proc = ctx.Process(target=_fit_in_child, name="visnav-fit", daemon=True,
                                     args=(str(self.session), str(self.out_dir), self.options, send))
            self._proc.start()
            self.pid = self._proc.pid
        send.close()
        try:
            message = None
            while not self._cancelled.is_set():
                if receive.poll(POLL_S):
                    try:
                        message = receive.recv()
                    except EOFError:  # died without a word
                        message = ("error", f"the fit process ended with status {self._proc.exitcode}")
                    break
            if (message is None or message[0] != "ok") and self._cancelled.is_set():
                self._kill()  # (a result that arrived first is kept: the fit had finished)
                raise FitCancelled("the fit was cancelled; nothing of it was written")
            self._proc.join(10)
        finally:
            receive.close()
        kind, value = message
        if kind != "ok":
            raise VisnavError(f"{self.session}: the fit failed: {value}")
        return value

    def cancel(self) -> None:
        """Stop the fit now (the child is killed and its temp files removed by ``run``'s thread)."""
        self._cancelled.set()
        with self._lock:
            if self._proc is not None and self._proc.is_alive():
                self._proc.kill()

    def _kill(self) -> None:
        proc = self._proc
        if proc.is_alive():
            proc.kill()
        proc.join(10)
        clean_after_kill(self.out_dir, proc.pid)
