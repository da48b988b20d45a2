"""The virtual lab's world: the light each PSD channel sees at the emulated gimbal's true angles.

``WorldModel`` is a ``LightSource`` ``(channel, simulated t) -> Spot``: the ESP301
emulator's true (roll, pitch) at the sample instant, the mount's yaw and the
rig's beacons (lever arm included) give each beacon's focal-frame direction,
and the SensorModel turns it into what the PSD sees.  Noise is drawn in blocks
of ``BLOCK`` from ``default_rng([seed, channel, k // BLOCK])``, so spot k of a
channel depends only on the seed, the channel, k and the direction.  Its own
module so that the virtual lab and the replay's ``RecordedWorld`` (a subclass)
both import it without importing each other.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.emulators.esp301 import Esp301Emulator
from drivers.psd_signals import Spot
from visnav_lab.rig import Geometry
from visnav_lab.sensor_model import SensorModel

BLOCK = 64
"""Spots drawn per noise block (per channel)."""
_BEHIND = np.array([0.0, 0.0, -1.0])  # a direction behind the lens: dark sum, garbage voltages


class WorldModel:
    """The light the PSD sees: a ``LightSource`` ``(channel, simulated t) -> Spot``."""

    def __init__(self, geometry: Geometry, gimbal: Esp301Emulator, sensor: SensorModel, *,
                 yaw_deg: float = 0.0, seed: int = 0) -> None:
        self.geometry = geometry
        self.gimbal = gimbal
        self.clock = gimbal.clock
        self.sensor = sensor
        self.yaw_deg = float(yaw_deg)
        self.seed = seed
        self.beacons_m = np.asarray(geometry.beacons_m, float)
        self.channel: Callable[[int], int | None] = self._same_beacon
        """Which beacon LED a PSD channel sees (None: none, dark); the lab sets it per PSD."""
        self.counts: dict[int, int] = {}
        self._blocks: dict[int, tuple[Any, int, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._dirs_key: tuple[float, float] | None = None
        self._dirs = np.empty((0, 3))
        self._lock = threading.Lock()

    def set_yaw(self, yaw_deg: float) -> None:
        """Turn the sensor mount (what an operator does between the yaws of a sweep)."""
        with self._lock:
            self.yaw_deg = float(yaw_deg)
            self._dirs_key = None

    def _same_beacon(self, channel: int) -> int | None:
        return channel if 0 <= channel < len(self.beacons_m) else None

    def angles_deg(self, t: float) -> tuple[float, float]:
        """True gimbal (roll, pitch) at simulated time ``t`` (never later than now)."""
        wall = min(self.clock.origin + t / self.clock.time_scale, time.monotonic())
        return self.gimbal.positions_deg(wall)

    def directions(self, roll_deg: float, pitch_deg: float) -> np.ndarray:
        """Unit directions of every beacon in the focal frame, shape (n_beacons, 3): the rig's
        ``Geometry.directions`` (lever arm included) at the mount's yaw, kept for the last angles."""
        key = (roll_deg, pitch_deg)
        if key != self._dirs_key:
            self._dirs = self.geometry.directions(roll_deg, pitch_deg, self.yaw_deg, None)
            self._dirs_key = key
        return self._dirs

    def ideal(self, beacon: int, roll_deg: float, pitch_deg: float) -> tuple[float, float, float]:
        """Noise-free (Vx, Vy, sum) of ``beacon`` at gimbal angles (NaN voltages when unlit)."""
        vx, vy, s = self.sensor.ideal_response(self.geometry.directions(roll_deg, pitch_deg, self.yaw_deg, beacon))
        return float(vx), float(vy), float(s)

    def spot(self, channel: int, t: float) -> Spot:
        """One noisy sample of what PSD channel ``channel`` sees at simulated time ``t``."""
        with self._lock:
            led = self.channel(channel)
            if led is None:
                key: Any = None
                direction = _BEHIND
            else:
                roll, pitch = self.angles_deg(t)
                key = (led, roll, pitch)
                direction = self.directions(roll, pitch)[led]
            k = self.counts.get(channel, 0)
            self.counts[channel] = k + 1
            block, i = divmod(k, BLOCK)
            cached = self._blocks.get(channel)
            if cached is None or cached[0] != key or cached[1] != block:
                rng = np.random.default_rng([self.seed, channel, block])
                vx, vy, s = self.sensor.sample(direction, rng, BLOCK)
                cached = (key, block, vx, vy, s)
                self._blocks[channel] = cached
            _, _, vx, vy, s = cached
            return Spot(float(vx[i]), float(vy[i]), float(s[i]))

    __call__ = spot
