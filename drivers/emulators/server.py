"""Serve one emulated device on a real pty or TCP port, in a background thread.

The device is a plain object (EmulatedDevice) that turns host bytes into
reply bytes; the server owns the link, calls ``device.poll`` every
``poll_interval_s`` for streamed output, and applies a FaultPlan to the bytes
both ways.  Like real hardware it never blocks on output: what the host does
not read is dropped once a small buffer is full.  Devices are given the
wall-clock ``time.monotonic()``; each device scales it with its own SimClock.

``poll_interval_s`` (default 10 ms) bounds only unsolicited output: replies go out as soon as the
host's bytes arrive (``select`` wakes on them), streamed output leaves in batches of up to one
interval.  A shorter interval (1 ms: 1000 wake-ups/s per server) starves the client's own thread of
the GIL on a loaded machine, so replies miss their timeouts.
"""

from __future__ import annotations

import errno
import logging
import os
import select
import socket
import threading
import time
import tty
from typing import Protocol

from drivers.emulators.faults import FaultEvent, FaultPlan

LOG = logging.getLogger("drivers.emulators.server")
_PENDING_MAX = 4096      # bytes of unread output kept before dropping (a UART FIFO, roughly)
_ABSENT_NAP_S = 0.005    # nap while no client holds the link


class EmulatedDevice(Protocol):
    def receive(self, data: bytes, now: float) -> bytes:
        """Host bytes in; reply bytes out (may be b'')."""

    def poll(self, now: float) -> bytes:
        """Unsolicited output due by ``now`` (streaming); b'' if none."""

    def reset(self) -> None:
        """Power cycle: forget all state."""


class _Link:
    """Common output buffering: non-blocking writes that drop what nobody reads."""

    def __init__(self) -> None:
        self.pending = bytearray()
        self.dropped = 0

    def send(self, data: bytes) -> None:
        self.pending += data
        self.flush()
        if len(self.pending) > _PENDING_MAX:
            excess = len(self.pending) - _PENDING_MAX
            self.dropped += excess
            del self.pending[:excess]

    def flush(self) -> None:
        raise NotImplementedError


class _PtyLink(_Link):
    """A pty master; the slave path is what clients open.  With ``link_path`` a stable
    symlink points at the current slave, so a disconnect can replace the pty."""

    def __init__(self, link_path: str | None = None) -> None:
        super().__init__()
        self.link_path = link_path
        self.present = False
        self.master = -1
        self._reopen_at = 0.0
        self._open_pty()

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.master = master
        self.slave_path = os.ttyname(slave)
        os.close(slave)  # the client opens its own; EIO on the master until it does
        self.present = False
        if self.link_path:
            tmp = f"{self.link_path}.tmp{os.getpid()}"
            os.symlink(self.slave_path, tmp)
            os.replace(tmp, self.link_path)

    @property
    def url(self) -> str:
        return self.link_path or self.slave_path

    def recv(self, timeout: float) -> bytes:
        if self.master < 0:  # unplugged: the path reappears after the outage
            time.sleep(min(timeout, _ABSENT_NAP_S))
            if time.monotonic() >= self._reopen_at:
                self._open_pty()
            return b""
        if not self.present:
            time.sleep(_ABSENT_NAP_S)
        else:
            ready, _, _ = select.select([self.master], [], [], timeout)
            if not ready:
                return b""
        try:
            data = os.read(self.master, 4096)
        except BlockingIOError:
            self.present = True
            return b""
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            self.present = False  # no client holds the slave open
            return b""
        self.present = True
        return data

    def flush(self) -> None:
        if not self.pending:
            return
        if not self.present or self.master < 0:
            self.dropped += len(self.pending)
            self.pending.clear()
            return
        try:
            n = os.write(self.master, self.pending)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            self.present = False
            return
        del self.pending[:n]

    def disconnect(self, duration_s: float) -> bool:
        """Unplug: close the pty and remove the link path; a new pty appears there after
        ``duration_s``.  Without a stable link path this is impossible: return False."""
        if not self.link_path:
            return False
        self.close()
        self.pending.clear()
        self._reopen_at = time.monotonic() + duration_s
        return True

    def close(self) -> None:
        if self.master >= 0:
            os.close(self.master)
            self.master = -1
        if self.link_path and os.path.islink(self.link_path):
            os.unlink(self.link_path)


class _TcpLink(_Link):
    """A listening TCP socket; one client at a time, a newcomer replaces the old client."""

    def __init__(self, host: str, port: int) -> None:
        super().__init__()
        self.listener = socket.create_server((host, port), backlog=4)
        self.listener.setblocking(False)
        self.host, self.port = self.listener.getsockname()[:2]
        self.client: socket.socket | None = None
        self._refuse_until = 0.0

    @property
    def url(self) -> str:
        return f"socket://{self.host}:{self.port}"

    def _drop_client(self) -> None:
        if self.client is not None:
            try:
                self.client.close()
            except OSError:
                pass
        self.client = None
        self.pending.clear()

    def recv(self, timeout: float) -> bytes:
        watch = [self.client] if self.client else []
        if time.monotonic() >= self._refuse_until:
            watch.append(self.listener)
        if not watch:
            time.sleep(min(timeout, _ABSENT_NAP_S))
            return b""
        ready, _, _ = select.select(watch, [], [], timeout)
        if self.listener in ready:
            try:
                conn, _ = self.listener.accept()
            except BlockingIOError:
                conn = None
            if conn is not None:
                self._drop_client()
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.client = conn
                return b""
        if self.client is not None and self.client in ready:
            try:
                data = self.client.recv(4096)
            except BlockingIOError:
                return b""
            except OSError:
                data = b""
            if not data:
                self._drop_client()
            return data
        return b""

    def flush(self) -> None:
        if not self.pending:
            return
        if self.client is None:
            self.dropped += len(self.pending)
            self.pending.clear()
            return
        try:
            n = self.client.send(self.pending)
        except BlockingIOError:
            return
        except OSError:
            self._drop_client()
            return
        del self.pending[:n]

    def disconnect(self, duration_s: float) -> bool:
        """Close the client socket and accept nobody for ``duration_s``."""
        self._drop_client()
        self._refuse_until = time.monotonic() + duration_s
        return True

    def close(self) -> None:
        self._drop_client()
        self.listener.close()


class DeviceServer:
    """One device served on a pty (default) or a TCP port in a background thread."""

    def __init__(self, device: EmulatedDevice, *, faults: FaultPlan | None = None, tcp: bool = False,
                 host: str = "127.0.0.1", port: int = 0, poll_interval_s: float = 0.01,
                 link_path: str | None = None, name: str = "") -> None:
        self.device = device
        self.faults = faults
        self.tcp = tcp
        self.host, self.tcp_port = host, port
        self.poll_interval_s = poll_interval_s
        self.link_path = link_path
        self.name = name or type(device).__name__
        self.errors: list[BaseException] = []   # exceptions raised by the device model
        self.silences: list[tuple[float, float]] = []
        self._link: _PtyLink | _TcpLink | None = None
        self._silent_until = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> str:
        """The pty slave path clients open ('' for TCP)."""
        return self._link.slave_path if isinstance(self._link, _PtyLink) else ""

    @property
    def url(self) -> str:
        """What a client passes to serial_for_url: the pty (or its stable link), or socket://host:port."""
        if self._link is None:
            raise RuntimeError("server not started")
        return self._link.url

    @property
    def dropped_out(self) -> int:
        """Output bytes dropped because nobody read them."""
        return self._link.dropped if self._link else 0

    def start(self) -> DeviceServer:
        if self._thread is not None:
            return self
        self._link = _TcpLink(self.host, self.tcp_port) if self.tcp else _PtyLink(self.link_path)
        self._thread = threading.Thread(target=self._run, name=f"emulator-{self.name}", daemon=True)
        self._thread.start()
        LOG.debug("%s serving on %s", self.name, self.url)
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        if self._link is not None:
            self._link.close()

    def __enter__(self) -> DeviceServer:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # -- the loop ------------------------------------------------------------

    def _run(self) -> None:
        link = self._link
        assert link is not None
        while not self._stop.is_set():
            try:
                data = link.recv(self.poll_interval_s)
                now = time.monotonic()
                if data and now >= self._silent_until:
                    self._take(data, now)
                self._emit(self.device.poll(now), now)
                link.flush()
            except Exception as exc:  # a model bug must not kill the link silently
                LOG.exception("%s: emulator error", self.name)
                self.errors.append(exc)
                time.sleep(0.01)

    def _take(self, data: bytes, now: float) -> None:
        event = None
        if self.faults is not None:
            data, event = self.faults.process(data, "in", now)
        if data:
            self._emit(self.device.receive(data, now), now)
        if event is not None:
            self._apply(event, now)

    def _emit(self, out: bytes, now: float) -> None:
        if not out or now < self._silent_until:
            return
        event = None
        if self.faults is not None:
            out, event = self.faults.process(out, "out", now)
        assert self._link is not None
        if out:
            self._link.send(out)
        if event is not None:
            self._apply(event, now)

    def _apply(self, event: FaultEvent, now: float) -> None:
        assert self._link is not None
        LOG.info("%s: injecting %s (%g s)", self.name, event.kind, event.duration_s)
        if event.kind == "reset":
            self.device.reset()
            return
        if event.kind == "disconnect" and self._link.disconnect(event.duration_s):
            if not self.tcp:
                self._silent_until = now  # a fresh pty answers at once
            return
        self._silent_until = now + event.duration_s
        self.silences.append((now, self._silent_until))
