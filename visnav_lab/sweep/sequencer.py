"""The engine that executes a sweep plan against a gimbal and a PSD.

Per point: check the angles against the plan's limits, move both axes, wait
for motion done, settle (a minimum time, then until two consecutive PSD
readings agree within the tolerance), take N samples, and append the point to
the session file (flushed: after that the point is safe).  Device errors are
retried; a device that keeps failing ends the sweep as aborted and
resumable.  ``pause``, ``resume`` and ``abort`` may be called from any thread
(a signal handler, a GUI button); abort stops the axes and discards the point
in progress.

The sequencer needs only the small device interfaces below, so live drivers,
emulators and the replay backend all run it unchanged.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from drivers.errors import DeviceTimeout, DriverError, MotorNotEnabled, ProtocolError
from drivers.psd_signals import PsdReading
from visnav_lab.errors import VisnavError
from visnav_lab.session.sweep_file import DiskFull, PointRow, SweepFile
from visnav_lab.session.validate import VOLTAGE_LIT_MAX
from visnav_lab.sweep.plan import Plan, move_time_s, within

MAX_ATTEMPTS = 5
MAX_SILENT_ATTEMPTS = 2
"""Consecutive timeouts that end a point: each already spent the driver's own retries, so a silent
device fails fast (a timeout after another kind of failure starts the count again)."""
SETTLE_READS = 12


class Gimbal(Protocol):
    """What the sequencer drives: set-up (``configure``, ``home``), moves and encoder angles."""

    def configure(self, *, velocity_deg_s: float, acceleration_deg_s2: float,
                  roll_limits_deg: tuple[float, float], pitch_limits_deg: tuple[float, float]) -> None:
        """Motors on, speed, acceleration, and the controller's own soft limits, verified (a driver
        raises a DriverError, e.g. SettingMismatch, rather than leave a value it cannot read back)."""
        ...

    def home(self, timeout_s: float = 120.0) -> None:
        """Re-establish the position reference (drive to the home switch, position 0) and wait."""
        ...

    def move_to(self, roll_deg: float | None = None, pitch_deg: float | None = None) -> None: ...
    def wait_done(self, timeout_s: float = 30.0, poll_s: float = 0.02) -> None: ...
    def position(self) -> tuple[float, float]: ...
    def stop(self) -> None: ...


class Psd(Protocol):
    """What the sequencer reads: ``read(n, beacon=)``.  A streaming readout (the VISNAV electronics)
    may also offer ``stream()``, a context that keeps its stream running over a point's reads, and
    ``read_each(n, beacons)``, every beacon's reading from the same stretch of the stream; the
    sequencer uses them when they exist."""

    def read(self, n: int = 1, *, beacon: int = 0) -> PsdReading: ...


class PositionMismatch(DriverError):
    """The encoder disagrees with the command after the move: the point is measured again."""


class LimitViolation(VisnavError):
    """A command outside the rig's limits was about to be sent: never sent (a one-line error
    whatever the plan's source: a rig's sweep or a replayed recording)."""


class NeedsOperator(RuntimeError):
    """The plan needs a person (turning the mount to another yaw) and none is there."""


class _Aborted(Exception):
    pass


@dataclass
class Progress:
    """What an operator wants to see: where the sweep is and how long it has left."""

    done: int
    total: int
    plan_index: int
    seconds_per_point: float
    eta_s: float
    row: dict[str, float] = field(default_factory=dict)


@dataclass
class Outcome:
    status: str  # complete | aborted
    recorded: int  # points in the file
    total: int
    reason: str = ""
    disk_full: int | None = None  # the plan point that did not fit on the disk (aborted for a full disk)


class Sequencer:
    """Runs ``plan`` into ``sweep_file``; ``time_scale`` > 1 shortens waits for emulated rigs."""

    def __init__(
        self,
        plan: Plan,
        gimbal: Gimbal,
        psd: Psd,
        sweep_file: SweepFile,
        *,
        time_scale: float = 1.0,
        on_progress: Callable[[Progress], None] | None = None,
        on_event: Callable[[str, str, int], None] | None = None,
        change_yaw: Callable[[float], None] | None = None,
    ) -> None:
        self.plan = plan
        self.gimbal = gimbal
        self.psd = psd
        self.file = sweep_file
        self.time_scale = time_scale
        self.on_progress = on_progress
        self.on_event = on_event
        self.change_yaw = change_yaw  # turn the sensor mount (an operator, or the virtual lab)
        s = plan.sweep
        self.samples = s.samples_per_point
        self.settle_s = s.settle_s
        self.tolerance = s.settle_tolerance
        self.low_signal_sum = s.low_signal_sum
        self.move_timeout_s = s.move_timeout_s
        self.state = "idle"
        self._run = threading.Event()
        self._run.set()
        self._abort_reason = ""
        self._lock = threading.Lock()
        self._last_target: tuple[float, float] | None = None

    # -- control, from any thread ------------------------------------------------------

    def pause(self) -> None:
        with self._lock:
            if self.state == "running" and not self._abort_reason:
                self._run.clear()

    def resume(self) -> None:
        self._run.set()

    def abort(self, reason: str = "abort requested") -> None:
        with self._lock:
            if not self._abort_reason:
                self._abort_reason = reason
        self._run.set()

    @property
    def aborting(self) -> bool:
        return bool(self._abort_reason)

    # -- engine --------------------------------------------------------------------------

    def _event(self, kind: str, message: str, plan_index: int = -1) -> None:
        self.file.log(kind, message, plan_index)
        if self.on_event:
            self.on_event(kind, message, plan_index)

    def _sleep(self, sim_seconds: float) -> None:
        end = time.monotonic() + sim_seconds / self.time_scale
        while not self.aborting:
            left = end - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(left, 0.05))
        raise _Aborted

    def _check(self) -> None:
        if self.aborting:
            raise _Aborted

    def _measure(self, k: int, attempt: int) -> list[PointRow]:
        roll, pitch = float(self.plan.roll_deg[k]), float(self.plan.pitch_deg[k])
        if not within(self.plan, roll, pitch):
            raise LimitViolation(f"plan point {k}: ({roll:g}, {pitch:g}) deg is outside the rig's limits")
        t_start = time.time()
        here = self._last_target
        self._check()
        self.gimbal.move_to(roll, pitch)
        self._check()
        if here is not None:  # sleep through most of the expected move instead of polling it
            s = self.plan.sweep
            expected = max(
                float(move_time_s(roll - here[0], s.velocity_deg_s, s.acceleration_deg_s2)),
                float(move_time_s(pitch - here[1], s.velocity_deg_s, s.acceleration_deg_s2)),
            )
            self._sleep(0.9 * expected)
        self.gimbal.wait_done(timeout_s=self.move_timeout_s / self.time_scale + 2.0, poll_s=0.005)
        self._last_target = (roll, pitch)
        self._check()
        t_done = time.monotonic()
        self._sleep(self.settle_s)
        stream = getattr(self.psd, "stream", None)  # one START/STOP per point, not one per read
        with stream() if stream is not None else contextlib.nullcontext():
            self._settle(k)
            settle = (time.monotonic() - t_done) * self.time_scale
            readings = self._read_beacons()
        for beacon, reading in readings:  # what the session's value rules would refuse: measure again
            lit = not (reading.low_signal or reading.sum < self.low_signal_sum)
            if lit and max(abs(reading.vx), abs(reading.vy)) > VOLTAGE_LIT_MAX:
                raise ProtocolError(f"beacon {beacon}: a lit reading with Vx {reading.vx:g}, Vy {reading.vy:g} "
                                    f"(an imbalance lies within +-1): a corrupted sample", command="read")
        roll_meas, pitch_meas = self._arrived(roll, pitch)
        t_end = time.time()
        return [
            PointRow(
                plan_index=k, grid_index=int(self.plan.grid_index[k]), beacon=beacon, roll_deg=roll,
                pitch_deg=pitch, yaw_deg=float(self.plan.yaw_deg[k]), vx=reading.vx, vy=reading.vy,
                sum=reading.sum, vx_std=reading.vx_std, vy_std=reading.vy_std, sum_std=reading.sum_std,
                n_samples=reading.n_samples, roll_meas_deg=roll_meas, pitch_meas_deg=pitch_meas,
                t_start=t_start, t_end=t_end, settle_s=settle,
                low_signal=bool(reading.low_signal or reading.sum < self.low_signal_sum),
                saturated=bool(reading.saturated), attempts=attempt, samples=tuple(reading.samples),
            )
            for beacon, reading in readings
        ]

    def _settle(self, k: int) -> None:
        """Read the first beacon until two consecutive readings agree within the tolerance (or dark)."""
        first = self.plan.beacons[0]
        prev = self.psd.read(1, beacon=first)
        for _ in range(SETTLE_READS):
            self._check()
            if prev.sum < self.low_signal_sum:
                return  # dark: nothing to settle on
            cur = self.psd.read(1, beacon=first)
            if abs(cur.vx - prev.vx) < self.tolerance and abs(cur.vy - prev.vy) < self.tolerance:
                return
            prev = cur
        self._event("settle", f"PSD did not settle within {SETTLE_READS} reads; recording anyway", k)

    def _read_beacons(self) -> list[tuple[int, PsdReading]]:
        """Each plan beacon's averaged reading (from one stretch of the stream where the PSD can)."""
        beacons = self.plan.beacons
        read_each = getattr(self.psd, "read_each", None)
        if read_each is not None and len(beacons) > 1:
            readings = list(zip(beacons, read_each(self.samples, beacons)))
            self._check()
            return readings
        readings = []
        for beacon in beacons:
            readings.append((beacon, self.psd.read(self.samples, beacon=beacon)))
            self._check()
        return readings

    def _arrived(self, roll: float, pitch: float) -> tuple[float, float]:
        """Encoder angles, which must agree with the command (an ASCII reply has no checksum:
        one disagreement is read again before the point is declared missed)."""
        tol = self.plan.sweep.position_tolerance_deg
        for _ in range(2):
            r, p = self.gimbal.position()
            if abs(r - roll) <= tol and abs(p - pitch) <= tol:
                return r, p
        raise PositionMismatch(f"encoder reads ({r:g}, {p:g}) deg after a move to ({roll:g}, {pitch:g}) deg")

    def setup(self, home: bool) -> None:
        """Configure the gimbal from the plan (motors, speeds, verified soft limits); ``home`` also
        re-establishes the position reference (after a controller reset), only inside the limits."""
        s = self.plan.sweep
        self.gimbal.configure(velocity_deg_s=s.velocity_deg_s, acceleration_deg_s2=s.acceleration_deg_s2,
                              roll_limits_deg=self.plan.roll_limits_deg, pitch_limits_deg=self.plan.pitch_limits_deg)
        if home:
            if not within(self.plan, 0.0, 0.0):
                raise NeedsOperator("the gimbal controller was reset and must be homed, but home (0, 0) deg is "
                                    "outside the rig's limits: home it by hand, then resume")
            self.gimbal.home(timeout_s=self.move_timeout_s * 2)

    def _point(self, k: int) -> list[PointRow]:
        """Measure point k, retrying device errors; a controller reset is set up again first."""
        needs_setup = False
        silent = 0
        for attempt in range(1, MAX_ATTEMPTS + 1):
            try:
                if needs_setup:
                    self._event("reset", "the gimbal controller lost its settings (motor off): set up and home", k)
                    self.setup(True)
                    needs_setup = False
                return self._measure(k, attempt)
            except DriverError as exc:
                silent = silent + 1 if isinstance(exc, DeviceTimeout) else 0
                if attempt == MAX_ATTEMPTS or silent >= MAX_SILENT_ATTEMPTS:
                    raise
                self._event("retry", f"attempt {attempt} failed: {exc}", k)
                self._sleep(0.2 * attempt)
                needs_setup = needs_setup or isinstance(exc, MotorNotEnabled)  # a controller reset: motors off
        raise AssertionError("unreachable")

    def _turn_mount(self, yaw: float, k: int) -> None:
        if self.change_yaw is None:
            raise NeedsOperator(f"plan point {k} needs the mount at yaw {yaw:g} deg and nothing can turn it")
        self._event("yaw", f"turning the sensor mount to yaw {yaw:g} deg", k)
        self.change_yaw(yaw)
        self._check()

    def _retrying(self, action: Callable[[], Any], what: str) -> Any:
        for attempt in range(1, MAX_ATTEMPTS + 1):
            try:
                return action()
            except DriverError as exc:
                if attempt == MAX_ATTEMPTS:
                    raise
                self._event("retry", f"{what}: attempt {attempt} failed: {exc}")
                self._sleep(0.2 * attempt)

    def _wait_while_paused(self, k: int) -> None:
        if self._run.is_set():
            return
        self.state = "paused"
        self.file.set_status("paused")
        self._event("pause", "paused by operator", k)
        while not self._run.wait(0.1) and not self.aborting:
            pass
        if not self.aborting:
            self.state = "running"
            self.file.set_status("running")
            self._event("resume", "resumed by operator", k)

    def run(self) -> Outcome:
        """Execute every plan point not yet in the file; returns how it ended."""
        done_before = self.file.done_plan_indices()
        todo = [k for k in range(len(self.plan)) if k not in done_before]
        total = len(self.plan)
        done = len(done_before)
        # A fresh sweep starts with the mount where the operator set it up (the plan's first yaw);
        # a resumed multi-yaw sweep cannot know where the mount was left.
        fresh = len(todo) == total
        yaw_now = float(self.plan.yaw_deg[todo[0]]) if todo and (fresh or len(self.plan.yaws) == 1) else None
        bad = self.plan.limit_problem()
        if bad:
            raise LimitViolation(f"{self.file.path}: plan outside the rig's limits: {bad}")
        self.state = "running"
        self.file.set_status("running")
        self._event("start" if len(todo) == total else "resume", f"{len(todo)} of {total} points to record")
        durations: list[float] = []
        try:
            self._retrying(lambda: self.setup(False), "set up the gimbal")
            for k in todo:
                self._wait_while_paused(k)
                self._check()
                yaw = float(self.plan.yaw_deg[k])
                if yaw != yaw_now:
                    self._turn_mount(yaw, k)
                    yaw_now = yaw
                t0 = time.monotonic()
                rows = self._point(k)
                self.file.append_point(rows)
                done += 1
                durations.append(time.monotonic() - t0)
                if self.on_progress:
                    per = float(np.mean(durations[-50:]))
                    self.on_progress(Progress(done, total, k, per, per * (total - done), rows[0].as_dict()))
        except _Aborted:
            return self._finish_aborted(self._abort_reason)
        except DiskFull as exc:
            return self._finish_aborted(str(exc), disk_full=exc.plan_index)
        except (DriverError, LimitViolation, NeedsOperator) as exc:
            return self._finish_aborted(f"{type(exc).__name__}: {exc}")
        except BaseException as exc:
            self._finish_aborted(f"{type(exc).__name__}: {exc}")
            raise
        self.state = "complete"
        self.file.set_status("complete")
        self._event("complete", f"{done} of {total} points recorded")
        return Outcome("complete", done, total)

    def _finish_aborted(self, reason: str, disk_full: int | None = None) -> Outcome:
        """Stop the axes first, then mark the file (on a full disk only what needs no new space)."""
        try:
            self.gimbal.stop()
        except DriverError as exc:
            reason += f"; stopping the axes also failed: {exc}"
        self.state = "aborted"
        self.file.set_status("aborted")
        self._event("abort", reason)
        return Outcome("aborted", len(self.file.done_plan_indices()), len(self.plan), reason, disk_full)


def format_eta(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = int(seconds)
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def identities(**devices: Any) -> dict[str, Any]:
    """``identify()`` of each device that has one (for the session's root attributes)."""
    out = {}
    for role, dev in devices.items():
        try:
            out[role] = dev.identify() if hasattr(dev, "identify") else {"device": type(dev).__name__}
        except DriverError as exc:
            out[role] = {"error": str(exc)}
    return out
