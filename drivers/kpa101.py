"""Thorlabs KPA101 beam position aligner over APT: payload codecs and the driver.

Link: 115200 baud 8N1 with RTS/CTS, never XON/XOFF (binary data). Host 0x01,
device 0x50. Readings come from QUAD_REQ_PARAMS (0x0871, param1 = sub-id 3)
answered by QUAD_GET_PARAMS (0x0872, data ``<H`` sub-id + ``<hhHhh``), or as
QUAD_GET_STATUSUPDATE (0x0881, ``<hhHhhL``) while HW_START_UPDATEMSGS is in force.

Scaling (as public drivers use it): xdiff, ydiff, xpos, ypos = raw / 32767 x 10 V;
sum = raw / 32767 x 20 V. Normalised imbalances: ``Vx = xdiff / sum``,
``Vy = ydiff / sum`` (volts over volts), positive when the spot sits toward the
detector's +X / +Y, the same sign convention as ``drivers.psd_signals``.
(One public driver scales sum as raw / 65535 x 10 V instead; only the ratio
matters for Vx, Vy, and ``sum`` in ``PsdReading`` is sum_V / 10 V.)

APT carries no checksum. The driver resynchronises on plausible headers (known
id, addresses, length), starts every request from an empty buffer, and distrusts
a message followed by bytes that do not start another plausible header; a byte
lost or inserted while status updates stream can still go unnoticed.
"""

from __future__ import annotations

import struct
import time
from collections import deque
from dataclasses import dataclass

from drivers import apt
from drivers.apt import AptDecoder, AptMessage, long_message, short_message
from drivers.errors import DeviceTimeout, ProtocolError
from drivers.instrument import Instrument
from drivers.psd_signals import PsdReading
from drivers.transport import LineSettings, with_retries

DIFF_FULL_SCALE_V = 10.0
SUM_FULL_SCALE_V = 20.0
RAW_FULL_SCALE = 32767
LIGHT_FULL_SCALE_V = 10.0
"""The sum voltage that a light level of 1.0 (full scale) stands for: the 0-10 V SUM output."""
LOW_SIGNAL_FRACTION = 0.01

SUB_LOOP_PARAMS = 0x01
SUB_READINGS = 0x03
SUB_POSITION_DEMAND = 0x05
SUB_OPERATING_MODE = 0x07
MODE_MONITOR, MODE_OPEN_LOOP, MODE_CLOSED_LOOP, MODE_AUTO = 1, 2, 3, 4
MODES = {MODE_MONITOR: "monitor", MODE_OPEN_LOOP: "open loop", MODE_CLOSED_LOOP: "closed loop",
         MODE_AUTO: "auto"}

HW_INFO_FMT = "<l8sH4B48s12sHHH"
READINGS_FMT = "<hhHhh"
STATUS_FMT = "<hhHhhL"
LOOP_FMT = "<HHH"
POSITION_DEMAND_FMT = "<hhhhHHhh"
SUB_FORMATS = {SUB_LOOP_PARAMS: LOOP_FMT, SUB_READINGS: READINGS_FMT,
               SUB_POSITION_DEMAND: POSITION_DEMAND_FMT, SUB_OPERATING_MODE: "<H"}
SUB_LENGTHS = {sub: 2 + struct.calcsize(fmt) for sub, fmt in SUB_FORMATS.items()}

# What the device sends the host, with the data lengths that make a header plausible.
FROM_DEVICE: dict[int, frozenset[int] | None] = {
    apt.HW_GET_INFO: frozenset({struct.calcsize(HW_INFO_FMT)}),
    apt.QUAD_GET_PARAMS: frozenset(SUB_LENGTHS.values()),
    apt.QUAD_GET_STATUSUPDATE: frozenset({struct.calcsize(STATUS_FMT)}),
    apt.HW_RICHRESPONSE: frozenset({68}),
    apt.HW_RESPONSE: apt.SHORT,
}
# What a host sends the device.
TO_DEVICE: dict[int, frozenset[int] | None] = {
    apt.HW_REQ_INFO: apt.SHORT, apt.HW_START_UPDATEMSGS: apt.SHORT,
    apt.HW_STOP_UPDATEMSGS: apt.SHORT, apt.HW_NO_FLASH_PROGRAMMING: apt.SHORT,
    apt.HW_DISCONNECT: apt.SHORT, apt.MOD_IDENTIFY: apt.SHORT,
    apt.QUAD_REQ_PARAMS: apt.SHORT, apt.QUAD_REQ_STATUSUPDATE: apt.SHORT,
    apt.QUAD_ACK_STATUSUPDATE: apt.SHORT,
    apt.QUAD_SET_PARAMS: frozenset(SUB_LENGTHS.values()),
}


def _text(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("ascii", "replace").strip()


@dataclass(frozen=True)
class HwInfo:
    """HW_GET_INFO payload (84 bytes ``<l8sH4B48s12sHHH``).

    ``firmware`` holds the four version bytes as sent: (minor, interim, major, unused)
    as public drivers read them; ``firmware_text`` is ``major.interim.minor``.
    """

    serial: int
    model: str
    hw_type: int
    firmware: tuple[int, int, int, int]
    notes: str
    hw_version: int
    mod_state: int
    channels: int

    @property
    def firmware_text(self) -> str:
        minor, interim, major, _ = self.firmware
        return f"{major}.{interim}.{minor}"

    def pack(self) -> bytes:
        return struct.pack(HW_INFO_FMT, self.serial, self.model.encode("ascii"), self.hw_type,
                           *self.firmware, self.notes.encode("ascii"), b"", self.hw_version,
                           self.mod_state, self.channels)

    @classmethod
    def unpack(cls, data: bytes) -> HwInfo:
        f = struct.unpack(HW_INFO_FMT, data)
        return cls(f[0], _text(f[1]), f[2], (f[3], f[4], f[5], f[6]), _text(f[7]), f[9], f[10], f[11])


def diff_volts(raw: int) -> float:
    return raw / RAW_FULL_SCALE * DIFF_FULL_SCALE_V


def sum_volts(raw: int) -> float:
    return raw / RAW_FULL_SCALE * SUM_FULL_SCALE_V


def diff_raw(volts: float) -> int:
    return max(-32768, min(32767, round(volts / DIFF_FULL_SCALE_V * RAW_FULL_SCALE)))


def sum_raw(volts: float) -> int:
    return max(0, min(65535, round(volts / SUM_FULL_SCALE_V * RAW_FULL_SCALE)))


@dataclass(frozen=True)
class QuadReadings:
    """Readings in raw counts (``<hhHhh``) with volt and normalised views; ``status`` from 0x0881."""

    xdiff: int
    ydiff: int
    sum: int
    xpos: int
    ypos: int
    status: int = 0

    @property
    def xdiff_V(self) -> float:
        return diff_volts(self.xdiff)

    @property
    def ydiff_V(self) -> float:
        return diff_volts(self.ydiff)

    @property
    def sum_V(self) -> float:
        return sum_volts(self.sum)

    @property
    def xpos_V(self) -> float:
        return diff_volts(self.xpos)

    @property
    def ypos_V(self) -> float:
        return diff_volts(self.ypos)

    @property
    def vx(self) -> float:
        """xdiff / sum in volts over volts; 0 when the sum is 0."""
        return self.xdiff_V / self.sum_V if self.sum else 0.0

    @property
    def vy(self) -> float:
        return self.ydiff_V / self.sum_V if self.sum else 0.0

    def pack(self) -> bytes:
        return struct.pack(READINGS_FMT, self.xdiff, self.ydiff, self.sum, self.xpos, self.ypos)

    def pack_status(self) -> bytes:
        return struct.pack(STATUS_FMT, self.xdiff, self.ydiff, self.sum, self.xpos, self.ypos,
                           self.status)

    @classmethod
    def unpack(cls, data: bytes) -> QuadReadings:
        return cls(*struct.unpack(READINGS_FMT, data))

    @classmethod
    def unpack_status(cls, data: bytes) -> QuadReadings:
        return cls(*struct.unpack(STATUS_FMT, data))


def quad_params(sub_id: int, payload: bytes) -> bytes:
    """The data of a QUAD_SET/GET_PARAMS message: ``<H`` sub-id then the payload."""
    return struct.pack("<H", sub_id) + payload


PLAUSIBLE_IMBALANCE = 1.5
"""|xdiff|, |ydiff| <= this x sum on a lit detector (an imbalance lies within +-1; margin for nonlinearity)."""
DARK_DIFF_V = 0.2
"""Differences up to this (2 % of full scale) pass whatever the sum: noise on a dark detector."""


def plausible(r: QuadReadings) -> bool:
    """Whether a reading can come from the detector: each difference within ``PLAUSIBLE_IMBALANCE``
    times the sum, or within dark noise (``DARK_DIFF_V``).  A lit reading whose sum was corrupted
    towards zero fails it (its Vx = xdiff / sum would be huge)."""
    bound = max(PLAUSIBLE_IMBALANCE * r.sum_V, DARK_DIFF_V)
    return abs(r.xdiff_V) <= bound and abs(r.ydiff_V) <= bound


PARSER_FLUSH = apt.HEADER_LEN + 255
"""Zero bytes that complete any long message a corrupted header announced (APT data is at most 255 here)."""


class Kpa101(Instrument):
    """Driver for a KPA101 on any pyserial URL: identify, readings, modes, status updates.

    Requests are retried (``retries`` times) after a timeout; replies are picked out
    of a stream that may also carry status updates, garbage or unknown messages.
    """

    DEFAULT_SETTINGS = LineSettings(baudrate=115200, bytesize=8, parity="N", stopbits=1,
                                    rtscts=True, xonxoff=False, timeout_s=0.5)
    DEFAULT_NAME = "kpa101"
    DEFAULT_RETRIES = 3
    BINARY_LINK = "APT"
    MAX_QUEUED_UPDATES = 10000

    def setup(self) -> None:
        self.decoder = AptDecoder(dest=apt.HOST, source=apt.DEVICE, lengths=FROM_DEVICE,
                                  lookahead=True)
        self.suspect_replies = 0
        self.updates: deque[QuadReadings] = deque(maxlen=self.MAX_QUEUED_UPDATES)
        self.streaming = False
        self._last_ack = 0.0

    # -- lifecycle -----------------------------------------------------------------------
    def quiesce(self) -> None:
        if self.streaming:
            self.stop_updates()

    # -- message exchange -------------------------------------------------------------------
    def send(self, data: bytes, command: str) -> None:
        """Write one request (the transport reconnects a vanished port, termios.error included)."""
        self.transport.write(data, command=command)

    def _receive(self, deadline: float, command: str) -> list[AptMessage]:
        """Messages arriving before ``deadline`` (at least one, or DeviceTimeout)."""
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeviceTimeout(self.transport.label, command, self.timeout_s)
            try:
                chunk = self.transport.read_exact(1, timeout_s=min(left, 0.05), command=command)
            except DeviceTimeout as exc:
                if exc.got or type(exc) is not DeviceTimeout:
                    raise
                continue
            msgs = self.decoder.feed(chunk + self.transport.read_available())
            if msgs:
                return msgs

    def _take_update(self, msg: AptMessage) -> bool:
        if msg.msg_id == apt.QUAD_GET_STATUSUPDATE and msg.data is not None:
            self.updates.append(QuadReadings.unpack_status(msg.data))
            return True
        return False

    def request(self, data: bytes, reply_id: int, command: str, *, sub_id: int | None = None) -> AptMessage:
        """Send a request and wait for its reply (status updates meanwhile are queued).

        Each attempt starts from an empty input buffer, so a reply cut short by a
        lost byte cannot be completed by the next one. APT has no checksum: a reply
        followed by stray bytes (a byte inserted into it) is distrusted and the
        request repeated; after ``retries`` repeats the last error is raised.  A retry after an
        unanswered request first flushes the device's parser (``flush_device_parser``).
        """

        def once() -> AptMessage:
            self._drain_to_updates()
            self.send(data, command)
            # DeviceTimeout includes LinkLost: the transport reopened the port
            msg = self._await(reply_id, sub_id, time.monotonic() + self.timeout_s, command)
            self._decode_updates(self.transport.read_available())
            if self.decoder.pending and not self.streaming:
                self.suspect_replies += 1
                raise ProtocolError(f"reply 0x{reply_id:04X} followed by {self.decoder.pending} "
                                    "stray bytes", port=self.transport.label, command=command)
            return msg

        def before_retry(attempt: int, error: BaseException) -> None:
            self.recoveries["request retried"] += 1
            if type(error) is DeviceTimeout:  # unanswered (not LinkLost: the port was reopened)
                self.flush_device_parser()

        return with_retries(once, attempts=self.retries + 1, backoff_s=0.0,
                            retry_on=(DeviceTimeout, ProtocolError), log=self.transport.log,
                            what=f"{self.transport.label} {command!r}", before_retry=before_retry)

    def flush_device_parser(self) -> None:
        """After an unanswered request: send ``PARSER_FLUSH`` zero bytes.  A byte lost or inserted on
        the way in can make the device read a long-message header whose data length (up to 255) then
        swallows the requests that follow; the zeros complete such a message, and zeros never start a
        plausible header (no source address), so the device skips them."""
        self.recoveries["device parser flushed"] += 1
        self.transport.write(bytes(PARSER_FLUSH), command="(parser flush)")

    def _drain_to_updates(self) -> None:
        """Keep the status updates already received; forget every other byte."""
        self._decode_updates(self.transport.read_available())
        self.decoder.clear()

    def _decode_updates(self, data: bytes) -> None:
        for msg in self.decoder.feed(data):
            self._take_update(msg)

    def _await(self, reply_id: int, sub_id: int | None, deadline: float, command: str) -> AptMessage:
        found: AptMessage | None = None
        while found is None:
            for msg in self._receive(deadline, command):
                if found is None and msg.msg_id == reply_id and (
                        sub_id is None or (msg.data is not None and len(msg.data) >= 2 and
                                           struct.unpack_from("<H", msg.data)[0] == sub_id)):
                    found = msg
                else:
                    self._take_update(msg)
        return found

    def _get_params(self, sub_id: int, name: str) -> bytes:
        msg = self.request(short_message(apt.QUAD_REQ_PARAMS, sub_id), apt.QUAD_GET_PARAMS,
                           f"QUAD_REQ_PARAMS {name}", sub_id=sub_id)
        assert msg.data is not None
        if len(msg.data) != SUB_LENGTHS[sub_id]:
            raise ProtocolError(f"QUAD_GET_PARAMS {name}: {len(msg.data)} data bytes, "
                                f"expected {SUB_LENGTHS[sub_id]}", port=self.transport.label)
        return msg.data[2:]

    def _set_params(self, sub_id: int, payload: bytes, name: str) -> None:
        self.send(long_message(apt.QUAD_SET_PARAMS, quad_params(sub_id, payload)),
                  f"QUAD_SET_PARAMS {name}")

    # -- instrument functions ---------------------------------------------------------------
    def hw_info(self) -> HwInfo:
        msg = self.request(short_message(apt.HW_REQ_INFO), apt.HW_GET_INFO, "HW_REQ_INFO")
        assert msg.data is not None
        return HwInfo.unpack(msg.data)

    def identify(self) -> dict:
        """Model, serial, firmware and the rest of HW_GET_INFO."""
        info = self.hw_info()
        return {"model": info.model, "serial": str(info.serial), "firmware": info.firmware_text,
                "hardware_version": info.hw_version, "notes": info.notes,
                "channels": info.channels, "protocol": "apt", "port": self.transport.url}

    def readings(self) -> QuadReadings:
        """One QUAD_REQ_PARAMS readings exchange.  APT has no checksum: a reply whose bytes were
        corrupted to the right length can carry an impossible reading (a difference larger than
        ``PLAUSIBLE_IMBALANCE`` times a lit sum); it is read again (``retries`` times), then refused."""
        for attempt in range(self.retries + 1):
            r = QuadReadings.unpack(self._get_params(SUB_READINGS, "readings"))
            if plausible(r):
                return r
            self.recoveries["implausible reading read again"] += 1
            self.transport.log.info("%s: implausible reading %s (attempt %d): reading again",
                                    self.transport.label, r, attempt + 1)
        raise ProtocolError(f"implausible readings (xdiff {r.xdiff_V:g} V, ydiff {r.ydiff_V:g} V, sum {r.sum_V:g} V) "
                            f"{self.retries + 1} times: corrupted replies", port=self.transport.label,
                            command="QUAD_REQ_PARAMS readings")

    def status(self) -> QuadReadings:
        """One QUAD_REQ_STATUSUPDATE exchange: the readings plus the status bits."""
        msg = self.request(short_message(apt.QUAD_REQ_STATUSUPDATE), apt.QUAD_GET_STATUSUPDATE,
                           "QUAD_REQ_STATUSUPDATE")
        assert msg.data is not None
        return QuadReadings.unpack_status(msg.data)

    def read(self, n: int = 1, *, beacon: int = 0) -> PsdReading:
        """Average ``n`` readings: Vx, Vy and sum in full-scale units (sum_V / 10 V).

        A KPA101 sees whatever single beacon is lit: ``beacon`` must be 0.
        """
        if beacon != 0:
            raise ValueError(f"KPA101 reads one beacon (0), not beacon {beacon}")
        rs = [self.readings() for _ in range(max(1, n))]
        return _average(rs)

    def operating_mode(self) -> int:
        return struct.unpack("<H", self._get_params(SUB_OPERATING_MODE, "operating mode"))[0]

    def set_operating_mode(self, mode: int) -> None:
        if mode not in MODES:
            raise ValueError(f"KPA101 operating mode must be one of {sorted(MODES)}, got {mode!r}")
        self._set_params(SUB_OPERATING_MODE, struct.pack("<H", mode), "operating mode")

    def loop_params(self) -> tuple[int, int, int]:
        """(P, I, D) gains, raw."""
        return struct.unpack(LOOP_FMT, self._get_params(SUB_LOOP_PARAMS, "loop params"))

    def set_loop_params(self, p: int, i: int, d: int) -> None:
        self._set_params(SUB_LOOP_PARAMS, struct.pack(LOOP_FMT, p, i, d), "loop params")

    def position_demand(self) -> tuple[int, ...]:
        """(x min, y min, x max, y max, LV out route, open-loop demand, x sense, y sense), raw."""
        return struct.unpack(POSITION_DEMAND_FMT,
                             self._get_params(SUB_POSITION_DEMAND, "position demand"))

    # -- status updates -------------------------------------------------------------------
    def start_updates(self) -> None:
        self.updates.clear()
        self.send(short_message(apt.HW_START_UPDATEMSGS), "HW_START_UPDATEMSGS")
        self.streaming = True
        self._last_ack = time.monotonic()

    def stop_updates(self) -> None:
        self.send(short_message(apt.HW_STOP_UPDATEMSGS), "HW_STOP_UPDATEMSGS")
        self.streaming = False

    def read_update(self, timeout_s: float | None = None) -> QuadReadings:
        """The next status update; re-sends HW_START_UPDATEMSGS once if they stop (device reset)."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        for attempt in range(2):
            deadline = time.monotonic() + timeout
            try:
                while not self.updates:
                    for msg in self._receive(deadline, "status update"):
                        self._take_update(msg)
                break
            except DeviceTimeout:
                if attempt == 1 or not self.streaming:
                    raise
                self.send(short_message(apt.HW_START_UPDATEMSGS), "HW_START_UPDATEMSGS")
        if time.monotonic() - self._last_ack > 1.0:
            self.send(short_message(apt.QUAD_ACK_STATUSUPDATE), "QUAD_ACK_STATUSUPDATE")
            self._last_ack = time.monotonic()
        return self.updates.popleft()


def _average(rs: list[QuadReadings]) -> PsdReading:
    n = len(rs)
    vx = [r.vx for r in rs]
    vy = [r.vy for r in rs]
    mx, my = sum(vx) / n, sum(vy) / n
    sx = (sum((v - mx) ** 2 for v in vx) / (n - 1)) ** 0.5 if n > 1 else 0.0
    sy = (sum((v - my) ** 2 for v in vy) / (n - 1)) ** 0.5 if n > 1 else 0.0
    s = sum(r.sum_V for r in rs) / n / LIGHT_FULL_SCALE_V
    ss = (sum((r.sum_V / LIGHT_FULL_SCALE_V - s) ** 2 for r in rs) / (n - 1)) ** 0.5 if n > 1 else float("nan")
    return PsdReading(mx, my, s, n, sx, sy,
                      saturated=any(r.sum_V >= 0.999 * LIGHT_FULL_SCALE_V for r in rs),
                      low_signal=s < LOW_SIGNAL_FRACTION, sum_std=ss,
                      samples=tuple((r.vx, r.vy, r.sum_V / LIGHT_FULL_SCALE_V) for r in rs))
