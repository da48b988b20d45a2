"""Driver for the VISNAV beacon electronics (protocol: ``visnav_protocol.md``).

Commands go out as tagged ASCII lines; every byte coming back is a frame
(``visnav_frames``), so replies and streamed samples share one stream without
ambiguity. The driver resynchronises after garbage (the frame decoder), never
accepts a frame whose CRC fails, counts lost frames from the sequence counter,
retries commands after a timeout or a garbled line, verifies settings by reading
them back, and after a device reset (a new SESSION id) re-applies its settings.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections import deque
from collections.abc import Iterator, Sequence
from typing import Any, NamedTuple

from drivers import visnav_commands as vc
from drivers.errors import DeviceErrorReply, DeviceTimeout, DriverError, ProtocolError
from drivers.instrument import Instrument
from drivers.psd_signals import PsdReading
from drivers.transport import LineSettings
from drivers.visnav_commands import ErrorCode, format_command, parse_reply
from drivers.visnav_frames import (
    FLAG_LOW_SIGNAL,
    FLAG_SATURATED,
    FrameDecoder,
    Reply,
    Sample,
    SequenceTracker,
    TimestampUnwrapper,
)


class BeaconSample(NamedTuple):
    """One accepted sample in physical terms."""

    beacon: int
    seq: int
    t_s: float
    """device time since START (s), unwrapped"""
    vx: float
    vy: float
    sum: float
    """total current / full scale of the gain in force"""
    currents_A: tuple[float, float, float, float]
    flags: int


class VisnavPsd(Instrument):
    """The VISNAV beacon electronics on any pyserial URL."""

    DEFAULT_SETTINGS = LineSettings(baudrate=vc.BAUDRATE, bytesize=8, parity="N", stopbits=1,
                                    rtscts=False, xonxoff=False, timeout_s=0.5)
    DEFAULT_NAME = "visnav"
    DEFAULT_RETRIES = 3
    BINARY_LINK = "frame"
    MAX_QUEUED_SAMPLES = 100_000
    _RETRY_CODES = (ErrorCode.SYNTAX, ErrorCode.UNKNOWN_COMMAND)

    def setup(self) -> None:
        self.decoder = FrameDecoder()
        self.sequence = SequenceTracker()
        self._clock = TimestampUnwrapper()
        self.samples: deque[BeaconSample] = deque(maxlen=self.MAX_QUEUED_SAMPLES)
        self._replies: deque[str] = deque(maxlen=64)
        self._tag = 0
        self.streaming = False
        self.gain = vc.DEFAULT_GAIN
        self.rate_hz = vc.DEFAULT_RATE_HZ
        self.beacons: tuple[int, ...] = (0,)
        self.settings_wanted: dict[str, Any] = {}
        self.session = ""
        self.stale_replies = 0
        self._fresh_after = ""
        """Tag prefix of the START reply awaited: samples decoded before it are dropped (taken before
        START, e.g. by a stream a failed STOP left running), the sequence and clock restart at it."""

    # -- lifecycle -------------------------------------------------------------------------
    def quiesce(self) -> None:
        if self.streaming:
            self.stop()

    @property
    def lost_frames(self) -> int:
        """Sample frames lost on the way, counted from sequence gaps."""
        return self.sequence.lost

    @property
    def full_scale_A(self) -> float:
        return vc.GAIN_FULL_SCALE_A[self.gain]

    # -- the byte stream ---------------------------------------------------------------------
    def _pump(self, deadline: float, command: str) -> None:
        """Wait (up to one slice, not past ``deadline``) for bytes and decode what came."""
        left = deadline - time.monotonic()
        if left <= 0:
            raise DeviceTimeout(self.transport.label, command, self.timeout_s)
        try:
            first = self.transport.read_exact(1, timeout_s=min(left, 0.05), command=command)
        except DeviceTimeout as exc:
            if type(exc) is not DeviceTimeout:  # LinkLost: reopened, bytes lost
                raise
            return
        self._decode(first + self.transport.read_available())

    def decode(self, data: bytes) -> None:
        """Take bytes received by other means (a recording, a benchmark) as if read from the port."""
        self._decode(data)

    def _decode(self, data: bytes) -> None:
        fs = self.full_scale_A
        for frame in self.decoder.feed(data):
            if isinstance(frame, Reply):
                self._replies.append(frame.text)
                if self._fresh_after and frame.text.startswith(self._fresh_after):
                    self._fresh_after = ""  # START's reply: what follows was sampled after START
                    self.samples.clear()
                    self.sequence.reset()
                    self._clock.reset()
            else:
                self._accept(frame, fs)

    def _accept(self, s: Sample, fs: float) -> None:
        self.sequence.update(s.seq)
        spot = s.spot(fs)
        self.samples.append(BeaconSample(s.beacon, s.seq, self._clock.seconds(s.timestamp_us),
                                         spot.vx, spot.vy, spot.sum, s.currents_A, s.flags))

    # -- commands --------------------------------------------------------------------------
    def _next_tag(self) -> int:
        self._tag = self._tag % 99999 + 1
        return self._tag

    def _tag_for(self, text: str) -> int:
        """The next tag for ``text``; a START's marks where fresh samples begin (``_fresh_after``)."""
        tag = self._next_tag()
        if text == "START":
            self._fresh_after = f"@{tag} "
        return tag

    def _write(self, data: bytes, command: str) -> None:
        """Write one request (the transport reconnects a vanished port, termios.error included)."""
        self.transport.write(data, command=command)

    def _await_reply(self, tag: int, deadline: float, command: str) -> str:
        prefix = f"@{tag} "
        while True:
            while self._replies:
                text = self._replies.popleft()
                if text.startswith(prefix):
                    return text
                self.stale_replies += 1
            self._pump(deadline, command)

    def _await_replies(self, tags: Sequence[int], deadline: float, command: str) -> dict[int, str]:
        """The replies to ``tags`` that arrive by ``deadline`` (any order; others are stale)."""
        want = {f"@{t} ": t for t in tags}
        got: dict[int, str] = {}
        while True:
            while self._replies:
                text = self._replies.popleft()
                tag = want.get(text[:text.find(" ") + 1])
                if tag is None or tag in got:
                    self.stale_replies += 1
                else:
                    got[tag] = text
            if len(got) == len(want):
                return got
            try:
                self._pump(deadline, command)
            except DeviceTimeout as exc:
                if type(exc) is not DeviceTimeout:
                    raise
                return got

    def commands(self, texts: Sequence[str]) -> list[str]:
        """Several commands in one write, their replies collected together: one round trip.

        The protocol accepts commands at any time and answers each line once with its tag, so
        commands may be pipelined.  A command whose reply is missing, garbled or ``ERR 1``/``ERR 2``
        is sent again on its own (``command``, with its retries), in order, after the batch; so use
        this only for commands that may run twice (queries, ``START``).  Other ``ERR`` replies raise
        DeviceErrorReply, as ``command`` does.
        """
        tags = [self._tag_for(t) for t in texts]
        label = "; ".join(texts)
        replies: dict[int, str] = {}
        try:
            self._write(b"".join(format_command(t, tag) for t, tag in zip(texts, tags)), label)
            replies = self._await_replies(tags, time.monotonic() + self.timeout_s, label)
        except DeviceTimeout as exc:  # the link was lost mid-batch: every command goes again alone
            self.transport.log.info("%s: %s (batch)", self.transport.label, exc)
        out: list[str] = []
        for text, tag in zip(texts, tags):
            reply = replies.get(tag)
            parsed = None
            if reply is not None:
                try:
                    parsed = parse_reply(reply)
                except ValueError as exc:
                    raise ProtocolError(str(exc), port=self.transport.label, command=text) from None
                if not parsed.ok and parsed.code not in self._RETRY_CODES:
                    raise DeviceErrorReply(parsed.code, parsed.message, port=self.transport.label, command=text)
            if parsed is not None and parsed.ok:
                out.append(parsed.value)
            else:
                self.recoveries["command retried"] += 1
                out.append(self.command(text))
        return out

    def command(self, text: str) -> str:
        """Send one command; return the reply value after ``OK``.

        Retries after a timeout, a lost link or a syntax/unknown-command error (a
        garbled line); raises DeviceErrorReply for any other ``ERR`` reply and
        DeviceTimeout when every attempt went unanswered.
        """
        last: DriverError | None = None
        for attempt in range(self.retries + 1):
            if attempt:
                self.recoveries["command retried"] += 1
            tag = self._tag_for(text)
            try:
                self._write(format_command(text, tag), text)
                reply = self._await_reply(tag, time.monotonic() + self.timeout_s, text)
            except DeviceTimeout as exc:
                last = exc
                self.transport.log.info("%s: %s (attempt %d)", self.transport.label, exc, attempt + 1)
                continue
            try:
                parsed = parse_reply(reply)
            except ValueError as exc:
                raise ProtocolError(str(exc), port=self.transport.label, command=text) from None
            if parsed.ok:
                return parsed.value
            last = DeviceErrorReply(parsed.code, parsed.message, port=self.transport.label,
                                    command=text)
            if parsed.code not in self._RETRY_CODES:
                raise last
        assert last is not None
        raise last

    # -- instrument functions ------------------------------------------------------------------
    def identify(self) -> dict:
        """Vendor, model, serial and firmware from ``*IDN?``."""
        parts = self.command("*IDN?").split(",")
        if len(parts) != 4:
            raise ProtocolError(f"*IDN? reply has {len(parts)} fields, expected 4",
                                port=self.transport.label, command="*IDN?")
        vendor, model, serial, firmware = (p.strip() for p in parts)
        return {"vendor": vendor, "model": model, "serial": serial, "firmware": firmware,
                "protocol": "visnav", "port": self.transport.url}

    def configure(self, *, beacons: tuple[int, ...] | list[int] | None = None,
                  freqs_hz: dict[int, float] | None = None, rate_hz: int | None = None,
                  gain: int | None = None) -> None:
        """Set what is given (streaming must be stopped), verify by read-back, remember it."""
        w = self.settings_wanted
        if beacons is not None:
            w["beacons"] = tuple(sorted(int(b) for b in beacons))
        if freqs_hz is not None:
            w["freqs_hz"] = {**w.get("freqs_hz", {}), **{int(k): float(f) for k, f in freqs_hz.items()}}
        if rate_hz is not None:
            w["rate_hz"] = int(rate_hz)
        if gain is not None:
            w["gain"] = int(gain)
        given = {k for k, v in (("beacons", beacons), ("freqs_hz", freqs_hz), ("rate_hz", rate_hz),
                                ("gain", gain)) if v is not None}
        self._apply(given)
        self.session = self.command("SESSION?")

    def _apply(self, keys: set[str]) -> None:
        """Send the remembered settings named in ``keys``, each verified by read-back."""
        w = self.settings_wanted
        keys = keys & set(w)
        # Lower the rate before adding beacons, and spread frequencies before raising it,
        # so that no intermediate state breaks the link-rate or spacing limits.
        if "rate_hz" in keys and int(self.command("RATE?")) > w["rate_hz"]:
            self._set_verified("RATE", str(w["rate_hz"]), "RATE?")
        if "freqs_hz" in keys:
            for k, f in sorted(w["freqs_hz"].items()):
                self._set_verified(f"FREQ {k}", f"{f:.1f}", f"FREQ? {k}")
        if "beacons" in keys:
            self._set_verified("BEACONS", ",".join(str(b) for b in w["beacons"]), "BEACONS?")
        if "rate_hz" in keys:
            self._set_verified("RATE", str(w["rate_hz"]), "RATE?")
        if "gain" in keys:
            self._set_verified("GAIN", str(w["gain"]), "GAIN?")
        self.gain = int(self.command("GAIN?"))

    def _set_verified(self, command: str, value: str, query: str, attempts: int = 3) -> None:
        """Set and read back; a garbled line could have set something else."""
        for _ in range(attempts):
            if self.command(query) == value:
                return
            self.command(f"{command} {value}")
        got = self.command(query)
        if got != value:
            raise ProtocolError(f"read back {got!r} after setting {value!r}",
                                port=self.transport.label, command=command)

    def _reapply_if_reset(self) -> bool:
        """After a power cycle (a new SESSION id) restore the remembered settings."""
        session = self.command("SESSION?")
        if self.session and session != self.session:
            self._restore_after_reset(session)
            return True
        self.session = session
        return False

    def _restore_after_reset(self, session: str) -> None:
        """The device came back with ``session`` (a reset): not streaming, settings re-applied."""
        self.transport.log.info("%s: device reset (session %s -> %s); re-applying settings",
                                self.transport.label, self.session, session)
        self.recoveries["settings re-applied after a reset"] += 1
        self.streaming = False
        self._apply(set(self.settings_wanted))
        self.session = self.command("SESSION?")

    def start(self) -> None:
        """Start streaming (restores settings first if the device was reset).

        One round trip: ``SESSION?``, ``RATE?``, ``BEACONS?`` and ``START`` go out together.  If the
        session id shows a reset, the stream that START began on the power-on defaults is stopped,
        the settings are re-applied and the stream is started again.
        """
        self.samples.clear()
        session, rate, beacons, _ = self.commands(["SESSION?", "RATE?", "BEACONS?", "START"])
        self.streaming = True
        if self.session and session != self.session:
            self.stop()  # the START above ran on the power-on defaults
            self._restore_after_reset(session)
            self.samples.clear()
            self._start_stream()
            return
        self.session = session
        self.rate_hz = int(rate)
        self.beacons = tuple(int(b) for b in beacons.split(","))

    def _start_stream(self) -> None:
        self.rate_hz = int(self.command("RATE?"))
        self.beacons = tuple(int(b) for b in self.command("BEACONS?").split(","))
        self.command("START")  # its reply restarts the sequence tracker and the clock (_decode)
        self.streaming = True

    def stop(self) -> None:
        """Stop streaming; samples that arrived before the reply stay queued.

        If ``STOP`` fails (unanswered: DeviceTimeout, raised) the device may still stream; the driver
        then counts itself not streaming, so the next ``start`` sends START and drops every sample
        decoded before its reply, rather than reading on from a stream that ran meanwhile.
        """
        try:
            self.command("STOP")
        finally:
            self.streaming = False

    @contextlib.contextmanager
    def stream(self) -> Iterator[None]:
        """Keep the stream running over a block of reads: one START and one STOP for all of them
        instead of one pair per ``read`` (nothing is started if the stream already runs).

        The stream is stopped at the block's end, normal or by an error.  If STOP goes unanswered
        the driver forgets it was streaming either way (``stop``), so the next ``stream`` or ``read``
        begins a fresh stream (samples before its START reply are dropped).  After a normal end the
        STOP's DeviceTimeout propagates; after an error the block's own exception does.
        """
        if self.streaming:
            yield
            return
        self.start()
        try:
            yield
        except BaseException:
            with contextlib.suppress(DriverError):
                self.stop()
            raise
        self.stop()

    def read_samples(self, n: int, *, beacon: int | None = None,
                     timeout_s: float | None = None) -> list[BeaconSample]:
        """The next ``n`` queued or arriving samples (of ``beacon``, if given), while streaming.

        The default timeout allows 1.5 x the time ``n`` samples of one beacon take at the
        rate in force. If samples stop coming, checks once for a device reset and
        restarts the stream.
        """
        return self._collect(n, None if beacon is None else (beacon,), timeout_s)[beacon]

    def _collect(self, n: int, beacons: Sequence[int] | None,
                 timeout_s: float | None) -> dict[int | None, list[BeaconSample]]:
        """``n`` queued or arriving samples of each of ``beacons`` (None: of any beacon, under key None)."""
        if beacons is not None and self.streaming:
            for beacon in beacons:
                if beacon not in self.beacons:
                    raise ValueError(f"beacon {beacon} is not enabled (enabled: {self.beacons})")
        timeout = self.timeout_s + 1.5 * n / self.rate_hz if timeout_s is None else timeout_s
        out: dict[int | None, list[BeaconSample]] = (
            {None: []} if beacons is None else {int(b): [] for b in beacons})
        short = len(out)  # how many lists still hold fewer than n
        recovered = False
        deadline = time.monotonic() + timeout
        while True:
            queue = self.samples
            while queue and short:
                s = queue.popleft()
                got = out.get(s.beacon if beacons is not None else None)
                if got is not None and len(got) < n:
                    got.append(s)
                    short -= len(got) == n
            if not short:
                return out
            try:
                self._pump(deadline, "read samples")
            except DeviceTimeout:
                if recovered or not self.streaming:
                    have = min(len(v) for v in out.values())
                    raise DeviceTimeout(self.transport.label, "read samples", timeout,
                                        reason=f"got {have} of {n} samples within {timeout:g} s"
                                        ) from None
                recovered = True
                if self._reapply_if_reset() or self.command("STREAM?") != "1":
                    self._start_stream()
                deadline = time.monotonic() + timeout

    def read(self, n: int = 10, *, beacon: int = 0, timeout_s: float | None = None) -> PsdReading:
        """Average ``n`` fresh samples of one beacon (starting and stopping the stream if idle)."""
        return self.read_each(n, (beacon,), timeout_s=timeout_s)[0]

    def read_each(self, n: int, beacons: Sequence[int], *,
                  timeout_s: float | None = None) -> list[PsdReading]:
        """Average ``n`` fresh samples of each of ``beacons``, all from one stretch of the stream
        (the electronics sample every enabled beacon at each instant), so reading k beacons takes
        as long as reading one; the stream is started and stopped around it if idle."""
        fresh = not self.streaming  # a new stream holds only samples taken after its START
        with self.stream():
            if not fresh:
                self.samples.clear()
            got = self._collect(n, beacons, timeout_s)
        return [average(got[int(b)]) for b in beacons]


def average(ss: list[BeaconSample]) -> PsdReading:
    """Mean and standard deviation of Vx, Vy; mean sum; any saturated / low-signal flag."""
    n = len(ss)
    mx = math.fsum(s.vx for s in ss) / n
    my = math.fsum(s.vy for s in ss) / n
    sx = math.sqrt(math.fsum((s.vx - mx) ** 2 for s in ss) / (n - 1)) if n > 1 else 0.0
    sy = math.sqrt(math.fsum((s.vy - my) ** 2 for s in ss) / (n - 1)) if n > 1 else 0.0
    ms = math.fsum(s.sum for s in ss) / n
    s_sum = math.sqrt(math.fsum((s.sum - ms) ** 2 for s in ss) / (n - 1)) if n > 1 else math.nan
    return PsdReading(mx, my, ms, n, sx, sy,
                      saturated=any(s.flags & FLAG_SATURATED for s in ss),
                      low_signal=any(s.flags & FLAG_LOW_SIGNAL for s in ss), sum_std=s_sum,
                      samples=tuple((s.vx, s.vy, s.sum) for s in ss))
