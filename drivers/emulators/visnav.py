"""Emulator of the VISNAV beacon electronics: ASCII commands in, framed replies and samples out.

Implements the server's ``EmulatedDevice`` protocol (``receive``, ``poll``,
``reset``). What the PSD sees comes from an injected ``LightSource``; the
emulator adds only what the electronics do: the gain's full scale, saturation
and low-signal flags, femtoampere quantisation, the sample schedule and the
sequence counter. See ``drivers/visnav_protocol.md``.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from drivers import visnav_commands as vc
from drivers.emulators.clock import SimClock
from drivers.psd_signals import LightSource, currents_from_spot, linear_light
from drivers.visnav_commands import ErrorCode
from drivers.visnav_frames import (
    FLAG_LOW_SIGNAL,
    FLAG_OVERRUN,
    FLAG_SATURATED,
    SAMPLE_FRAME_LEN,
    SEQ_MODULUS,
    TIMESTAMP_MODULUS,
    Sample,
    encode_reply,
    encode_sample,
)

LINK_FRAMES_PER_S = vc.BAUDRATE / (10 * SAMPLE_FRAME_LEN)
"""SAMPLE frames a 921600-baud 8N1 link carries per second of wall time (2972.9)."""

MODEL = "VBE-8"
VENDOR = "VISNAV"
FIRMWARE = "1.3.0"


class CommandError(Exception):
    """A refused command: becomes ``ERR <code> <message>``."""

    def __init__(self, code: ErrorCode, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


@dataclass
class VisnavConfig:
    """The settable state; power-on defaults."""

    beacons: tuple[int, ...] = (0,)
    freqs_hz: list[float] = field(
        default_factory=lambda: [vc.default_frequency_hz(k) for k in range(vc.MAX_BEACONS)])
    rate_hz: int = vc.DEFAULT_RATE_HZ
    gain: int = vc.DEFAULT_GAIN

    def validate(self) -> None:
        """Raise CommandError if the combination cannot run."""
        if self.rate_hz * len(self.beacons) > vc.MAX_FRAME_RATE:
            raise CommandError(ErrorCode.LINK_RATE,
                               f"FRAME RATE {self.rate_hz * len(self.beacons)} EXCEEDS {vc.MAX_FRAME_RATE}")
        fs = sorted(self.freqs_hz[k] for k in self.beacons)
        min_sep = vc.MIN_SEPARATION_PER_RATE * self.rate_hz
        for a, b in zip(fs, fs[1:]):
            if b - a < min_sep:
                raise CommandError(ErrorCode.FREQ_SPACING,
                                   f"FREQUENCIES {a:.1f} AND {b:.1f} CLOSER THAN {min_sep:.1f} HZ")


def _int(text: str, lo: int, hi: int, what: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise CommandError(ErrorCode.SYNTAX, f"{what} NOT AN INTEGER: {text[:16]}") from None
    if not lo <= v <= hi:
        raise CommandError(ErrorCode.OUT_OF_RANGE, f"{what} {v} NOT IN {lo}..{hi}")
    return v


class VisnavEmulator:
    """The beacon electronics. The server passes wall time; ``clock`` maps it to simulated
    seconds, which drive the sample schedule, the timestamps and the light source.

    The link is not time-scaled: frames leave at most at the 921600-baud link's rate of wall time
    (``LINK_FRAMES_PER_S``, the device's output FIFO holding ``max_backlog_s`` of samples), so with a
    time scale above ~10 (3 beacons at 100 Hz) the sample schedule outruns the link and older samples
    are dropped with OVERRUN, as a real device's overflowing FIFO would; at time scale 1 every
    allowed RATE x beacons (<= 2900 frames/s) fits.  A frame is computed only if it is sent."""

    def __init__(self, light: LightSource | None = None, *, clock: SimClock | None = None,
                 serial: str = "VBE8-000042", max_backlog_s: float = 0.25, seed: int = 0) -> None:
        self.light = light or linear_light()
        self._rng = random.Random(seed)
        self.clock = clock or SimClock()
        self.serial = serial
        self.max_backlog_s = max_backlog_s
        self.reset()

    # -- EmulatedDevice ---------------------------------------------------------------------
    def reset(self) -> None:
        """Power cycle: defaults, not streaming, input forgotten, a new session id."""
        self.config = VisnavConfig()
        self.session = f"{self._rng.getrandbits(32):08X}"
        self.streaming = False
        self._line = bytearray()
        self._t0 = 0.0
        self._next_period = 0
        self._seq = 0
        self._overrun = False
        self._link_t: float | None = None  # wall time the link's frame credit was last counted
        self._link_credit = 0.0

    def receive(self, data: bytes, now: float) -> bytes:
        """Host bytes in; samples due by now, then the replies of any complete lines."""
        out = [self.poll(now)]
        now = self.clock.sim(now)
        self._line += data
        while True:
            cut = min((i for i in (self._line.find(b"\n"), self._line.find(b"\r")) if i >= 0),
                      default=-1)
            if cut < 0:
                break
            raw = bytes(self._line[:cut])
            del self._line[:cut + 1]
            if raw.strip():
                out.append(encode_reply(self._execute(raw, now)))
        if len(self._line) > 4 * vc.MAX_LINE:
            self._line.clear()
            out.append(encode_reply(f"ERR {ErrorCode.SYNTAX:d} LINE TOO LONG"))
        return b"".join(out)

    def poll(self, now: float) -> bytes:
        """Every sample frame due by ``now`` that the link can carry; older ones beyond the backlog
        (``max_backlog_s``) or beyond what the link carried since the last frames are dropped."""
        if not self.streaming:
            return b""
        wall = now
        now = self.clock.sim(now)
        cfg = self.config
        due = math.floor((now - self._t0) * cfg.rate_hz + 1e-9) + 1
        if due <= self._next_period:
            return b""
        n_beacons = len(cfg.beacons)
        max_periods = max(1, int(self.max_backlog_s * cfg.rate_hz))
        fifo = max_periods * n_beacons
        if self._link_t is None:
            credit = float(fifo)
        else:
            credit = min(float(fifo), self._link_credit + (wall - self._link_t) * LINK_FRAMES_PER_S)
        self._link_t = wall
        sendable = min(max_periods, int(credit // n_beacons))
        if sendable == 0:  # the link is still busy with the last frames
            self._link_credit = credit
            return b""
        if due - self._next_period > sendable:
            skipped = due - self._next_period - sendable
            self._next_period += skipped
            self._seq = (self._seq + skipped * n_beacons) % SEQ_MODULUS
            self._overrun = True
        self._link_credit = credit - (due - self._next_period) * n_beacons
        frames = []
        for j in range(self._next_period, due):
            t_rel = j / cfg.rate_hz
            ts = round(t_rel * 1e6) % TIMESTAMP_MODULUS
            for b in cfg.beacons:
                frames.append(encode_sample(self._sample(b, self._t0 + t_rel, ts)))
        self._next_period = due
        return b"".join(frames)

    # -- the electronics ----------------------------------------------------------------------
    def _sample(self, beacon: int, t: float, ts_us: int) -> Sample:
        fs = vc.GAIN_FULL_SCALE_A[self.config.gain]
        currents = currents_from_spot(self.light(beacon, t), vc.NOMINAL_FULL_SCALE_A)
        total = sum(currents)
        flags = 0
        if total > fs or max(currents) > fs / 2:
            flags |= FLAG_SATURATED
        if total < vc.LOW_SIGNAL_FRACTION * fs:
            flags |= FLAG_LOW_SIGNAL
        if self._overrun:
            flags |= FLAG_OVERRUN
            self._overrun = False
        lim = fs / 2
        fa = [round(max(-lim, min(lim, c)) * 1e15) for c in currents]
        s = Sample(self._seq, beacon, flags, ts_us, *fa)
        self._seq = (self._seq + 1) % SEQ_MODULUS
        return s

    # -- the command channel -----------------------------------------------------------------
    def _execute(self, raw: bytes, now: float) -> str:
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            return f"ERR {ErrorCode.SYNTAX:d} NON-ASCII INPUT"
        tag = None
        m = vc.TAG_RE.match(line)
        if m:
            tag = m.group(1)
            line = line[m.end():].strip()
        try:
            if len(line) > vc.MAX_LINE:
                raise CommandError(ErrorCode.SYNTAX, "LINE TOO LONG")
            body = self._dispatch(line.upper(), now)
        except CommandError as e:
            body = f"ERR {e.code:d} {e.message}"
        return vc.format_reply(tag, body)

    def _settable(self) -> VisnavConfig:
        if self.streaming:
            raise CommandError(ErrorCode.BUSY_STREAMING, "NOT ALLOWED WHILE STREAMING")
        return VisnavConfig(self.config.beacons, list(self.config.freqs_hz),
                            self.config.rate_hz, self.config.gain)

    def _commit(self, cfg: VisnavConfig) -> str:
        cfg.validate()
        self.config = cfg
        return "OK"

    def _dispatch(self, line: str, now: float) -> str:
        name, _, arg = line.partition(" ")
        arg = arg.strip()
        cfg = self.config
        if name == "*IDN?":
            return f"OK {VENDOR},{MODEL},{self.serial},{FIRMWARE}"
        if name == "FW?":
            return f"OK {FIRMWARE}"
        if name == "SESSION?":
            return f"OK {self.session}"
        if name == "*RST":
            self.reset()  # settings back to defaults: a new session id, as at power-up
            return "OK"
        if name == "BEACONS?":
            return "OK " + ",".join(str(b) for b in cfg.beacons)
        if name == "RATE?":
            return f"OK {cfg.rate_hz}"
        if name == "GAIN?":
            return f"OK {cfg.gain}"
        if name == "STREAM?":
            return f"OK {int(self.streaming)}"
        if name == "FREQ?":
            k = _int(arg, 0, vc.MAX_BEACONS - 1, "BEACON")
            return f"OK {cfg.freqs_hz[k]:.1f}"
        if name == "BEACONS":
            new = self._settable()
            parts = [p.strip() for p in arg.split(",")] if arg else []
            ids = [_int(p, 0, vc.MAX_BEACONS - 1, "BEACON") for p in parts]
            if not ids or len(set(ids)) != len(ids):
                raise CommandError(ErrorCode.SYNTAX, "BEACONS NEEDS DISTINCT IDS 0..7")
            new.beacons = tuple(sorted(ids))
            return self._commit(new)
        if name == "FREQ":
            new = self._settable()
            k_text, _, f_text = arg.partition(" ")
            k = _int(k_text, 0, vc.MAX_BEACONS - 1, "BEACON")
            try:
                f = float(f_text)
            except ValueError:
                raise CommandError(ErrorCode.SYNTAX, "FREQ NEEDS: FREQ <beacon> <hz>") from None
            lo, hi = vc.FREQ_RANGE_HZ
            if not lo <= f <= hi:
                raise CommandError(ErrorCode.OUT_OF_RANGE, f"FREQUENCY {f:.1f} NOT IN {lo:.0f}..{hi:.0f}")
            new.freqs_hz[k] = f
            return self._commit(new)
        if name == "RATE":
            new = self._settable()
            new.rate_hz = _int(arg, *vc.RATE_RANGE_HZ, "RATE")
            return self._commit(new)
        if name == "GAIN":
            new = self._settable()
            new.gain = _int(arg, 0, len(vc.GAIN_FULL_SCALE_A) - 1, "GAIN")
            return self._commit(new)
        if name == "START":
            if not self.streaming:
                self.streaming = True
                self._t0 = now
                self._next_period = 0
                self._seq = 0
                self._overrun = False
                self._link_t = None
            return "OK"
        if name == "STOP":
            self.streaming = False
            return "OK"
        raise CommandError(ErrorCode.UNKNOWN_COMMAND, f"UNKNOWN COMMAND {name[:16]}")
