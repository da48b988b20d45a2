"""Newport ESP300/ESP301 motion controller driver: the two-axis gimbal (axis 1 roll, axis 2 pitch, degrees).

Each axis property is declared once, with its set and query commands, its
validation and its unit side by side (``Control``).  Set commands are silent
on this controller, so after each one the driver reads the error FIFO with
``TB?`` and raises DeviceErrorReply carrying the controller's code and text
(MotorNotEnabled, a subclass, for axis error 13: the motor is off).
Queries are retried on timeouts and malformed replies (they are idempotent),
after a resynchronisation: a bare CR ends whatever partial line the
controller holds (a lost CR would glue it to the next command) and its answer
is discarded.  An absolute set command is re-sent when the controller says it
never understood a line (codes 6, 7, 9, 37, 38: corruption on the wire, also
of an earlier line whose error is still in the FIFO); a relative move (PR) is
never re-sent.  ``configure`` reads every value it sets back and raises
SettingMismatch before anything moves if one differs.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from drivers.errors import DeviceErrorReply, DeviceTimeout, MotorNotEnabled, ProtocolError, SettingMismatch
from drivers.instrument import Instrument
from drivers.transport import LineSettings, with_retries

DEFAULT_SETTINGS = LineSettings(baudrate=19200, bytesize=8, parity="N", stopbits=1, rtscts=True,
                                timeout_s=1.0)
USB_SETTINGS = DEFAULT_SETTINGS.replace(baudrate=921600)
# Codes that mean "the controller did not understand a line" (no such command, an unparsable or
# missing parameter, a mangled axis number): an absolute set command is safe to resend.
_GARBLED = {6, 7, 9, 37, 38}
RESYNC_WAIT_S = 0.01
"""After a failed exchange: how long a stray answer to the line the resync CR ended may take."""
READBACK_TOLERANCE = 1e-6
"""A set value and its read-back agree within this (the controller prints 6 decimals)."""
_TB = re.compile(r"^\s*(\d+)\s*,\s*(\d+)\s*,\s*(.*?)\s*$")
_VE = re.compile(r"^\s*(\S+)\s+Version\s+(\S+)\s*(.*?)\s*$", re.IGNORECASE)


def in_range(lo: float, hi: float) -> Callable[[float], None]:
    """A validator: ValueError unless lo <= value <= hi."""

    def check(value: float) -> None:
        if not lo <= value <= hi:
            raise ValueError(f"{value!r} is outside [{lo:g}, {hi:g}]")

    return check


def positive(value: float) -> None:
    if not value > 0:
        raise ValueError(f"{value!r} must be positive")


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ProtocolError(f"expected a number, got {text!r}") from None


def _flag(text: str) -> bool:
    if text.strip() not in ("0", "1"):
        raise ProtocolError(f"expected 0 or 1, got {text!r}")
    return text.strip() == "1"


@dataclass(frozen=True)
class Control:
    """One axis property: ``set_cmd`` value / ``get_cmd`` query, parsed, validated, with its unit."""

    set_cmd: str | None
    get_cmd: str
    parse: Callable[[str], Any] = _float
    validator: Callable[[Any], None] | None = None
    unit: str = ""
    doc: str = ""

    def __set_name__(self, owner: type, name: str) -> None:
        object.__setattr__(self, "name", name)

    def __get__(self, axis: Axis | None, owner: type) -> Any:
        if axis is None:
            return self
        return axis.query(self.get_cmd, self.parse)

    def __set__(self, axis: Axis, value: Any) -> None:
        if self.set_cmd is None:
            raise AttributeError(f"{getattr(self, 'name', self.get_cmd)} is read-only")
        if self.validator is not None:
            try:
                self.validator(value)
            except ValueError as exc:
                raise ValueError(f"{axis.label}.{getattr(self, 'name', self.set_cmd)} "
                                 f"({self.unit or 'no unit'}): {exc}") from None
        axis.command(f"{self.set_cmd}{_num(value)}")


def _num(value: float) -> str:
    """A parameter as the controller reads it (plain decimal, no exponent)."""
    text = f"{float(value):.6f}".rstrip("0").rstrip(".")
    return text if text not in ("", "-0") else "0"


class Axis:
    """One axis of the controller; commands are sent with its number as prefix."""

    velocity = Control("VA", "VA?", _float, positive, "deg/s", "slew velocity")
    acceleration = Control("AC", "AC?", _float, positive, "deg/s^2", "acceleration")
    deceleration = Control("AG", "AG?", _float, positive, "deg/s^2", "deceleration")
    left_limit = Control("SL", "SL?", _float, in_range(-1e6, 1e6), "deg", "negative software travel limit")
    right_limit = Control("SR", "SR?", _float, in_range(-1e6, 1e6), "deg", "positive software travel limit")
    units = Control(None, "SN?", lambda s: int(_float(s)), None, "", "unit code (7 = degree)")
    motor_enabled = Control(None, "MO?", _flag, None, "", "motor power")
    target = Control(None, "DP?", _float, None, "deg", "desired (commanded) position")

    def __init__(self, controller: Esp301, number: int, name: str) -> None:
        self.controller = controller
        self.number = number
        self.name = name
        self.label = f"{name} (axis {number})"

    def query(self, mnemonic: str, parse: Callable[[str], Any] = str) -> Any:
        return self.controller.query(f"{self.number}{mnemonic}", parse)

    def command(self, mnemonic: str, *, resend: bool = True) -> None:
        self.controller.command(f"{self.number}{mnemonic}", resend=resend)

    def motor_on(self) -> None:
        self.command("MO")

    def motor_off(self) -> None:
        self.command("MF")

    def home(self, mode: int = 1) -> None:
        """Start a home search (OR mode 0-6); wait with wait_done()."""
        if mode not in range(7):
            raise ValueError(f"{self.label}: home mode must be 0..6, got {mode!r}")
        self.command(f"OR{mode}")

    def define_home(self, position_deg: float = 0.0) -> None:
        self.command(f"DH{_num(position_deg)}")

    def move_to(self, position_deg: float, *, verify: bool = True) -> None:
        """Absolute move (PA); with ``verify`` the commanded target is read back (DP?) and resent once."""
        self.command(f"PA{_num(position_deg)}")
        if verify and abs(self.target - position_deg) > 1e-6 + 1e-9 * abs(position_deg):
            self.command(f"PA{_num(position_deg)}")
            got = self.target
            if abs(got - position_deg) > 1e-6:
                raise ProtocolError(f"{self.label}: target reads {got} after PA{_num(position_deg)}",
                                    port=self.controller.transport.label, command=f"{self.number}DP?")

    def move_by(self, delta_deg: float) -> None:
        """Relative move (PR); never resent blindly (it is not idempotent)."""
        self.command(f"PR{_num(delta_deg)}", resend=False)

    def position(self) -> float:
        """Encoder position (TP), degrees."""
        return self.query("TP?", _float)

    def is_done(self) -> bool:
        return self.query("MD?", _flag)

    def wait_done(self, timeout_s: float = 30.0, poll_s: float = 0.02) -> None:
        self.controller._wait(lambda: self.is_done(), timeout_s, poll_s, f"{self.number}MD?")

    def stop(self) -> None:
        self.command("ST")

    def set_soft_limits(self, lo_deg: float, hi_deg: float) -> None:
        """Software travel limits (SL, SR): the controller refuses moves beyond them."""
        if not lo_deg < hi_deg:
            raise ValueError(f"{self.label}: soft limits need lo < hi, got {lo_deg!r}, {hi_deg!r}")
        # order so that lo <= hi holds after each command
        if lo_deg > self.right_limit:
            self.right_limit = hi_deg
            self.left_limit = lo_deg
        else:
            self.left_limit = lo_deg
            self.right_limit = hi_deg

    def identify(self) -> dict[str, str]:
        """Stage model and serial (ID?)."""
        text = self.query("ID?")
        model, _, serial = text.partition(",")
        return {"model": model.strip(), "serial": serial.strip()}


class Esp301(Instrument):
    """The ESP300/ESP301 controller with the gimbal's two axes: ``roll`` (1) and ``pitch`` (2)."""

    DEFAULT_SETTINGS = DEFAULT_SETTINGS
    DEFAULT_NAME = "gimbal"
    DEFAULT_RETRIES = 4
    """Query attempts after the first: an ASCII link with lost or inserted bytes fails several
    exchanges in a row now and then (drop=0.05,garbage=0.02 per message: about 1 in 8 each)."""
    AXES = {"roll": 1, "pitch": 2}
    check_errors = True
    """Read the error FIFO after each set command (``command``)."""

    def setup(self) -> None:
        self.axes = {n: Axis(self, k, n) for n, k in self.AXES.items()}
        self.roll = self.axes["roll"]
        self.pitch = self.axes["pitch"]

    # -- dialogue --------------------------------------------------------------

    def query(self, command: str, parse: Callable[[str], Any] = str) -> Any:
        """Send one query line and parse its reply (CR LF stripped); retried on timeout or a malformed reply."""
        line = command.encode("ascii") + b"\r"

        def once() -> Any:
            reply = self.transport.query_line(line, b"\r\n", command=command)
            try:
                text = reply.decode("ascii").strip()
                if not text:
                    raise ProtocolError("empty reply")
                return parse(text)
            except (UnicodeDecodeError, ValueError, ProtocolError) as exc:
                detail = exc.detail if isinstance(exc, ProtocolError) else f"malformed reply {reply!r}"
                raise ProtocolError(detail, port=self.transport.label, command=command) from None

        def before_retry(attempt: int, error: BaseException) -> None:
            self.recoveries["query retried"] += 1
            self.resync()

        return with_retries(once, attempts=self.retries + 1, backoff_s=self.transport.backoff_s,
                            retry_on=(DeviceTimeout, ProtocolError), log=self.transport.log,
                            what=f"{self.transport.label} {command!r}", before_retry=before_retry)

    def resync(self) -> None:
        """End any partial line the controller holds (bare CR) and discard what it answers."""
        self.transport.write(b"\r", command="(resync)")
        time.sleep(RESYNC_WAIT_S)
        self.transport.reset_input()

    def command(self, command: str, *, resend: bool = True) -> None:
        """Send a silent set command, then raise DeviceErrorReply if the controller logged an error.

        Errors that only say a line was not understood (``_GARBLED``) make an absolute command be sent
        again (``resend``); any other code is raised (the first one, MotorNotEnabled for x13)."""
        for attempt in range(self.retries + 1):
            self.transport.write(command.encode("ascii") + b"\r", command=command)
            if not self.check_errors:
                return
            errors = self.read_errors()
            if not errors:
                return
            real = [e for e in errors if not garbled(e[0])]
            code, _, message = (real or errors)[0]
            if not real and resend and attempt < self.retries:
                self.recoveries["command re-sent"] += 1
                self.transport.log.info("%s: %r or a line before it garbled on the wire (error %d); resending",
                                        self.transport.label, command, code)
                continue
            raise controller_error(code, message, port=self.transport.label, command=command)

    def read_errors(self) -> list[tuple[int, int, str]]:
        """Drain the controller's error FIFO (TB?): [(code, timestamp, message)], oldest first."""
        out: list[tuple[int, int, str]] = []
        for _ in range(10):
            code, stamp, message = self.query("TB?", _parse_tb)
            if code == 0:
                break
            out.append((code, stamp, message))
        return out

    def last_error_code(self) -> int:
        """TE?: the oldest error code (0 = none), removed from the FIFO."""
        return self.query("TE?", lambda s: int(_float(s)))

    # -- whole controller ---------------------------------------------------------

    def identify(self) -> dict[str, Any]:
        """Model, firmware and stage serials: VE? and each axis's ID?."""
        version = self.query("VE?")
        m = _VE.match(version)
        if not m:
            raise ProtocolError(f"unrecognised VE? reply {version!r}", port=self.transport.label, command="VE?")
        stages = {name: ax.identify() for name, ax in self.axes.items()}
        return {"driver": "esp301", "protocol": "esp300", "port": self.transport.url, "model": m.group(1),
                "firmware": m.group(2), "firmware_date": m.group(3), "version": version,
                "serial": ", ".join(s["serial"] for s in stages.values()), "stages": stages}

    def motor_on(self) -> None:
        for ax in self.axes.values():
            ax.motor_on()

    def motor_off(self) -> None:
        for ax in self.axes.values():
            ax.motor_off()

    def home(self, mode: int = 1, timeout_s: float = 120.0) -> None:
        """Home both axes and wait for them."""
        for ax in self.axes.values():
            ax.home(mode)
        self.wait_done(timeout_s)

    def move_to(self, roll_deg: float | None = None, pitch_deg: float | None = None) -> None:
        """Start absolute moves of either or both axes (they run together)."""
        if roll_deg is not None:
            self.roll.move_to(roll_deg)
        if pitch_deg is not None:
            self.pitch.move_to(pitch_deg)

    def move_by(self, roll_deg: float = 0.0, pitch_deg: float = 0.0) -> None:
        if roll_deg:
            self.roll.move_by(roll_deg)
        if pitch_deg:
            self.pitch.move_by(pitch_deg)

    def position(self) -> tuple[float, float]:
        """(roll, pitch) encoder positions, degrees."""
        return self.roll.position(), self.pitch.position()

    def is_done(self) -> bool:
        return all(ax.is_done() for ax in self.axes.values())

    def wait_done(self, timeout_s: float = 30.0, poll_s: float = 0.02) -> None:
        """Poll MD? until every axis is done; DeviceTimeout after ``timeout_s``."""
        self._wait(self.is_done, timeout_s, poll_s, "MD?")

    def stop(self) -> None:
        """Decelerate every axis to a stop (ST)."""
        self.command("ST")

    def abort(self) -> None:
        """Emergency stop: every axis stops at once and its motor is turned off (AB)."""
        self.command("AB")

    def set_soft_limits(self, roll_deg: tuple[float, float], pitch_deg: tuple[float, float]) -> None:
        self.roll.set_soft_limits(*roll_deg)
        self.pitch.set_soft_limits(*pitch_deg)

    def configure(self, *, velocity_deg_s: float, acceleration_deg_s2: float,
                  roll_limits_deg: tuple[float, float], pitch_limits_deg: tuple[float, float]) -> None:
        """Motors on, slew velocity, acceleration = deceleration, and the soft limits (SL, SR) of
        both axes, every value read back.  A value that still reads differently after being set
        again raises SettingMismatch (nothing has moved): a set command has no checksum, so a
        digit lost on the wire would otherwise leave, say, a limit at -5 instead of -55 deg."""
        limits = {"roll": tuple(roll_limits_deg), "pitch": tuple(pitch_limits_deg)}
        wanted = {(name, prop): value for name in self.AXES
                  for prop, value in (("velocity", velocity_deg_s), ("acceleration", acceleration_deg_s2),
                                      ("deceleration", acceleration_deg_s2),
                                      ("left_limit", limits[name][0]), ("right_limit", limits[name][1]))}
        self.motor_on()
        for name, ax in self.axes.items():
            for prop in ("velocity", "acceleration", "deceleration"):
                setattr(ax, prop, wanted[(name, prop)])
            ax.set_soft_limits(*limits[name])
        for again in (True, False):
            bad = [(key, got) for key, got in ((k, getattr(self.axes[k[0]], k[1])) for k in wanted)
                   if abs(got - wanted[key]) > READBACK_TOLERANCE * max(1.0, abs(wanted[key]))]
            if not bad:
                break
            if not again:
                (name, prop), got = bad[0]
                control = getattr(Axis, prop)
                raise SettingMismatch(f"{self.axes[name].label} {control.doc} ({control.get_cmd[:2]})",
                                      wanted[(name, prop)], got, port=self.transport.label,
                                      command=f"{self.AXES[name]}{control.get_cmd}")
            self.recoveries["setting set again"] += len(bad)
            self.transport.log.info("%s: %s read back differently; setting again", self.transport.label,
                                    ", ".join(f"{n}.{p} = {g:g}" for (n, p), g in bad))
            for (name, prop), _ in bad:
                if prop.endswith("_limit"):
                    self.axes[name].set_soft_limits(*limits[name])
                else:
                    setattr(self.axes[name], prop, wanted[(name, prop)])
        if not all(ax.motor_enabled for ax in self.axes.values()):
            self.motor_on()

    def _wait(self, done: Callable[[], bool], timeout_s: float, poll_s: float, command: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() >= deadline:
                raise DeviceTimeout(self.transport.label, command, timeout_s,
                                    reason=f"motion not done within {timeout_s:g} s")
            time.sleep(poll_s)


def controller_error(code: int, message: str, *, port: str = "", command: str = "") -> DeviceErrorReply:
    """The typed error for a controller error code: MotorNotEnabled for axis error 13, else DeviceErrorReply."""
    if code >= 100 and code % 100 == MotorNotEnabled.CODE:
        return MotorNotEnabled(code, message, port=port, command=command)
    return DeviceErrorReply(code, message, port=port, command=command)


def garbled(code: int) -> bool:
    """A code that says a line was not understood: ``_GARBLED``, or an axis's x01 (parameter out of
    range) for a value the driver validated before sending (a digit lost on the wire: "1VA10" -> "1VA0")."""
    return code in _GARBLED or (code >= 100 and code % 100 == 1)


def _parse_tb(text: str) -> tuple[int, int, str]:
    """``code, timestamp, MESSAGE``; a code that contradicts its message is a corrupted reply."""
    m = _TB.match(text)
    if not m:
        raise ProtocolError(f"unrecognised TB? reply {text!r}")
    code, stamp, message = int(m.group(1)), int(m.group(2)), m.group(3)
    if (code == 0) != (message == "NO ERROR DETECTED"):
        raise ProtocolError(f"TB? code {code} contradicts its message {message!r}")
    return code, stamp, message
