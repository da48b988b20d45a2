"""One serial link opened by pyserial URL, with bounded reads, retries and reconnects.

Any URL ``serial.serial_for_url`` understands works: a device path
(/dev/ttyUSB0, a pty /dev/pts/N), ``socket://host:port``, ``loop://``,
``rfc2217://host:port``, ``spy://PORT`` (a traced port).  Every read has a
deadline, so a device that stops answering raises DeviceTimeout naming port
and command, never a hang.  The dialogue is logged at DEBUG level on the
``drivers.transport`` logger, one line per write or completed read.
"""

from __future__ import annotations

import dataclasses
import errno
import logging
import socket
import termios
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import serial

from drivers.errors import DeviceTimeout, DriverError, LinkLost, PortUnavailable, ProtocolError

LOG = logging.getLogger("drivers.transport")
T = TypeVar("T")

# Longest a single blocking pyserial call may wait; deadlines are checked between calls.
_SLICE_S = 0.05
_MODEM_LINE_ERRNOS = (errno.ENOTTY, errno.EINVAL)
# What a port that vanished raises.  termios.error is not an OSError: on a pty whose master
# closed, flush() (tcdrain) and reset_input_buffer() (tcflush) raise it.
_VANISHED = (serial.SerialException, OSError, termios.error)


@dataclass(frozen=True)
class LineSettings:
    """Serial line settings; ignored by socket:// and loop:// links, and by ptys."""

    baudrate: int = 9600
    bytesize: int = 8
    parity: str = "N"
    stopbits: float = 1
    rtscts: bool = False
    xonxoff: bool = False
    timeout_s: float = 1.0

    def __post_init__(self) -> None:
        if self.bytesize not in (5, 6, 7, 8):
            raise ValueError(f"line settings: bytesize must be 5..8, got {self.bytesize!r}")
        if self.parity not in ("N", "E", "O", "M", "S"):
            raise ValueError(f"line settings: parity must be one of N E O M S, got {self.parity!r}")
        if self.stopbits not in (1, 1.5, 2):
            raise ValueError(f"line settings: stopbits must be 1, 1.5 or 2, got {self.stopbits!r}")
        if not self.baudrate > 0 or not self.timeout_s > 0:
            raise ValueError("line settings: baudrate and timeout_s must be positive")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], base: LineSettings | None = None) -> LineSettings:
        """Settings from a mapping (e.g. a TOML table) over ``base``; unknown keys raise ValueError."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"line settings: unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(known))}")
        return dataclasses.replace(base or cls(), **dict(values))

    def replace(self, **changes: Any) -> LineSettings:
        return dataclasses.replace(self, **changes)


def show(data: bytes) -> str:
    """Bytes for a log line: escaped text when printable, hex otherwise."""
    printable = sum(32 <= b < 127 or b in (9, 10, 13) for b in data)
    if printable == len(data):
        return repr(data)[2:-1]
    return "hex " + data.hex(" ")


def with_retries(fn: Callable[[], T], *, attempts: int, backoff_s: float,
                 retry_on: tuple[type[BaseException], ...] = (DeviceTimeout,),
                 log: logging.Logger = LOG, what: str = "",
                 before_retry: Callable[[int, BaseException], None] | None = None) -> T:
    """Call ``fn`` up to ``attempts`` times, sleeping backoff_s * 2**k between tries.

    ``before_retry(attempt, error)``, if given, runs after the sleep at the start of each retry
    (a driver resynchronises its link there): ``attempt`` is the number of the try being made
    (2 for the first retry), ``error`` the exception that ended the one before.  It is part of
    that try: a ``retry_on`` error it raises fails the try like one from ``fn``.
    """
    last: BaseException | None = None
    for k in range(attempts):
        try:
            if last is not None and before_retry is not None:
                before_retry(k + 1, last)
            return fn()
        except retry_on as exc:
            if k == attempts - 1:
                raise
            last = exc
            log.info("retry %d/%d %s after: %s", k + 1, attempts - 1, what, exc)
            time.sleep(backoff_s * 2**k)
    raise AssertionError("unreachable")


class Transport:
    """One open pyserial port by URL (device path, pty, socket://, loop://, rfc2217://, spy://)."""

    def __init__(self, url: str, settings: LineSettings = LineSettings(), *, name: str = "",
                 log: logging.Logger | None = None, reconnect_attempts: int = 3,
                 backoff_s: float = 0.1) -> None:
        self.url = url
        self.settings = settings
        self.name = name
        self.label = f"{name} at {url}" if name else url
        self.log = log or LOG
        self.reconnect_attempts = reconnect_attempts
        self.backoff_s = backoff_s
        self.reconnects = 0
        self._port: serial.SerialBase | None = None
        self._buf = bytearray()

    # -- lifecycle ---------------------------------------------------------

    @property
    def is_open(self) -> bool:
        return self._port is not None and self._port.is_open

    def open(self) -> None:
        """Open the port (PortUnavailable if it cannot be opened)."""
        if self.is_open:
            return
        s = self.settings
        try:
            port = serial.serial_for_url(
                self.url, do_not_open=True, baudrate=s.baudrate, bytesize=s.bytesize,
                parity=s.parity, stopbits=s.stopbits, rtscts=s.rtscts, xonxoff=s.xonxoff,
                timeout=min(_SLICE_S, s.timeout_s), write_timeout=max(1.0, 2 * s.timeout_s))
            port.open()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise PortUnavailable(f"cannot open: {exc}", port=self.label) from exc
        sock = getattr(port, "_socket", None)
        if isinstance(sock, socket.socket):  # socket://: no Nagle delay between a command and its query
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._port = port
        self._buf.clear()
        self.log.debug("%s: open %s", self.label, s)

    def close(self) -> None:
        """Close the port; safe to call twice."""
        port, self._port = self._port, None
        self._buf.clear()
        if port is not None:
            try:
                close_port(port)
            except (serial.SerialException, OSError):
                pass
            self.log.debug("%s: closed", self.label)

    def __enter__(self) -> Transport:
        self.open()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def reconnect(self) -> None:
        """Close and reopen with exponential backoff; PortUnavailable if every attempt fails."""
        self.close()
        last: Exception | None = None
        for k in range(max(1, self.reconnect_attempts)):
            time.sleep(self.backoff_s * 2**k)
            try:
                self.open()
            except PortUnavailable as exc:
                last = exc
                continue
            self.reconnects += 1
            self.log.info("%s: reconnected (attempt %d)", self.label, k + 1)
            return
        raise PortUnavailable(f"port vanished and {self.reconnect_attempts} reconnect attempts failed: "
                              f"{last.detail if isinstance(last, DriverError) else last}", port=self.label)

    def _require(self) -> serial.SerialBase:
        if not self.is_open:
            self.open()
        assert self._port is not None
        return self._port

    # -- writing -----------------------------------------------------------

    def write(self, data: bytes, *, command: str = "") -> None:
        """Write all of ``data``; reconnects once if the port vanished."""
        for attempt in (1, 2):
            port = self._require()
            try:
                port.write(data)
                port.flush()
            except serial.SerialTimeoutException as exc:
                raise DeviceTimeout(self.label, command or _cmd(data), port.write_timeout or 0.0,
                                    reason="write blocked (flow control holding?)") from exc
            except _VANISHED as exc:
                if attempt == 2:
                    raise PortUnavailable(f"write failed after reconnect: {exc}", port=self.label,
                                          command=command or _cmd(data)) from exc
                self.log.info("%s: write failed (%s); reconnecting", self.label, exc)
                self.reconnect()
                continue
            if self.log.isEnabledFor(logging.DEBUG):  # show() is a per-byte loop: only when it is logged
                self.log.debug("%s > %s", self.label, show(data))
            return

    # -- reading -----------------------------------------------------------

    def _fill(self, want: int, command: str) -> bool:
        """Wait at most one slice for up to ``want`` bytes (more if already buffered); True if any arrived."""
        port = self._require()
        try:
            chunk = port.read(max(1, want))
            if chunk:
                extra = port.in_waiting
                if extra:
                    chunk += port.read(extra)
        except (serial.SerialException, OSError) as exc:
            self.log.info("%s: read failed (%s); reconnecting", self.label, exc)
            self.reconnect()
            raise LinkLost(self.label, command) from exc
        if chunk:
            self._buf += chunk
        return bool(chunk)

    def _deadline(self, timeout_s: float | None) -> tuple[float, float]:
        t = self.settings.timeout_s if timeout_s is None else timeout_s
        return t, time.monotonic() + t

    def read_exact(self, n: int, timeout_s: float | None = None, *, command: str = "") -> bytes:
        """Exactly ``n`` bytes, or DeviceTimeout (carrying the partial bytes) at the deadline."""
        t, deadline = self._deadline(timeout_s)
        while len(self._buf) < n:
            if time.monotonic() >= deadline:
                raise DeviceTimeout(self.label, command, t, got=bytes(self._buf))
            self._fill(n - len(self._buf), command)
        out = bytes(self._buf[:n])
        del self._buf[:n]
        if self.log.isEnabledFor(logging.DEBUG):
            self.log.debug("%s < %s", self.label, show(out))
        return out

    def read_until(self, terminator: bytes, timeout_s: float | None = None, *, command: str = "",
                   max_bytes: int = 4096) -> bytes:
        """Bytes up to and including ``terminator``; DeviceTimeout at the deadline, ProtocolError past max_bytes."""
        t, deadline = self._deadline(timeout_s)
        start = 0
        while True:
            i = self._buf.find(terminator, start)
            if i >= 0:
                end = i + len(terminator)
                out = bytes(self._buf[:end])
                del self._buf[:end]
                if self.log.isEnabledFor(logging.DEBUG):
                    self.log.debug("%s < %s", self.label, show(out))
                return out
            if len(self._buf) > max_bytes:
                junk = bytes(self._buf[:64])
                self._buf.clear()
                raise ProtocolError(f"no {terminator!r} within {max_bytes} bytes (starts {junk!r})",
                                    port=self.label, command=command)
            start = max(0, len(self._buf) - len(terminator) + 1)
            if time.monotonic() >= deadline:
                raise DeviceTimeout(self.label, command, t, got=bytes(self._buf))
            self._fill(1, command)

    def read_available(self, max_bytes: int = 1 << 16) -> bytes:
        """Whatever is buffered now, without waiting (b'' if nothing), at most about ``max_bytes`` read
        from the port: a device that streams faster than the host reads must not keep this call from
        returning (the caller's deadline is checked between calls)."""
        port = self._require()
        try:
            n = port.in_waiting
            taken = 0
            while n and taken < max_bytes:
                chunk = port.read(min(n, max_bytes - taken))
                if not chunk:
                    break
                self._buf += chunk
                taken += len(chunk)
                n = port.in_waiting
        except (serial.SerialException, OSError) as exc:
            self.log.info("%s: read failed (%s); reconnecting", self.label, exc)
            self.reconnect()
        out = bytes(self._buf)
        self._buf.clear()
        if out and self.log.isEnabledFor(logging.DEBUG):
            self.log.debug("%s < %s", self.label, show(out))
        return out

    def reset_input(self) -> None:
        """Discard everything received and not yet read."""
        self._buf.clear()
        port = self._require()
        try:
            port.reset_input_buffer()
        except _VANISHED as exc:
            self.log.info("%s: reset_input failed (%s); reconnecting", self.label, exc)
            self.reconnect()

    # -- helpers -----------------------------------------------------------

    def query_line(self, line: bytes, terminator: bytes = b"\r\n", timeout_s: float | None = None, *,
                   command: str = "", retries: int = 0) -> bytes:
        """Send ``line`` and return the reply line without ``terminator``; retries on timeout."""
        cmd = command or _cmd(line)

        def once() -> bytes:
            self.reset_input()
            self.write(line, command=cmd)
            return self.read_until(terminator, timeout_s, command=cmd)[: -len(terminator)]

        return with_retries(once, attempts=retries + 1, backoff_s=self.backoff_s, log=self.log,
                            what=f"{self.label} {cmd!r}")

    def set_modem_lines(self, *, rts: bool | None = None, dtr: bool | None = None) -> None:
        """Drive RTS/DTR; a pty (ENOTTY) or a socket that has no modem lines is tolerated."""
        port = self._require()
        try:
            if rts is not None:
                port.rts = rts
            if dtr is not None:
                port.dtr = dtr
        except OSError as exc:
            if exc.errno not in _MODEM_LINE_ERRNOS:
                raise PortUnavailable(f"cannot set modem lines: {exc}", port=self.label) from exc
            self.log.debug("%s: no modem lines (%s)", self.label, exc)
        except serial.SerialException as exc:
            self.log.debug("%s: no modem lines (%s)", self.label, exc)


def close_port(port: serial.SerialBase) -> None:
    """Close a port; for socket:// skip pyserial's fixed 0.3 s sleep after closing (pyserial 3.5)."""
    sock = getattr(port, "_socket", None)
    if isinstance(sock, socket.socket) and type(port).__module__.endswith("protocol_socket"):
        try:
            sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        sock.close()
        port._socket = None
        port.is_open = False
        return
    port.close()


def _cmd(data: bytes) -> str:
    """A short printable form of a request, for error messages."""
    text = data.decode("ascii", "backslashreplace").strip()
    return text[:40]
