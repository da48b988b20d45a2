"""The virtual lab through real pyserial and the real drivers: PSD readings follow the gimbal."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest
import serial

from drivers import registry
from drivers.emulators.esp301 import Esp301Emulator
from drivers.esp301 import DEFAULT_SETTINGS as ESP_SETTINGS
from drivers.esp301 import Esp301
from drivers.kpa101 import Kpa101
from drivers.visnav_psd import VisnavPsd
from visnav_lab.errors import VisnavError
from visnav_lab.geometry import beacon_direction
from visnav_lab.rig import load_rig, parse_rig
from visnav_lab.sensor_model import SensorModel
from visnav_lab.virtual_lab import VirtualLab, WorldModel, fault_plans, split_faults

SCALE = 50.0
MODEL = SensorModel()
THREE_BEACONS = """
[geometry]
focal_length_m = 0.01
beacon_m = [1.5716, 0.0, 0.0]
extra_beacons_m = [[1.5, 0.4, 0.0], [1.5, 0.0, -0.5]]
"""


def expected(rig, roll: float, pitch: float, beacon: int = 0, yaw: float = 0.0):
    """Noise-free (Vx, Vy, sum) and the per-sample voltage sigma, computed independently of the lab."""
    d = beacon_direction(rig.geometry.beacons_m[beacon], rig.geometry.sensor_m, math.radians(roll),
                         math.radians(pitch), math.radians(yaw))
    vx, vy, s = (float(a) for a in MODEL.ideal_response(d))
    return vx, vy, s, MODEL.noise_v * MODEL.peak_sum / s


def settle(gimbal: Esp301, roll: float, pitch: float) -> None:
    gimbal.move_to(roll, pitch)
    gimbal.wait_done()
    time.sleep(0.6 / SCALE)  # past the servo ring (12 x 40 ms simulated)


def assert_matches(reading, rig, roll, pitch, beacon=0, yaw=0.0):
    vx, vy, s, sigma = expected(rig, roll, pitch, beacon, yaw)
    n = reading.n_samples
    tol = 5 * sigma / math.sqrt(n) + 5e-5 / s  # noise of the mean + KPA101 16-bit quantisation
    assert abs(reading.vx - vx) < tol, (roll, pitch, reading.vx, vx, tol)
    assert abs(reading.vy - vy) < tol, (roll, pitch, reading.vy, vy, tol)
    assert abs(reading.sum - s) < 5 * 0.01 * s / math.sqrt(n) + 1e-3
    assert not reading.low_signal


def test_kpa101_reading_follows_the_gimbal_within_the_noise():
    rig = load_rig()
    with VirtualLab(rig, time_scale=SCALE, sensor=MODEL) as lab:
        with Esp301(lab.gimbal_url) as g, Kpa101(lab.psd_url) as psd:
            g.motor_on()
            stds = {}
            for roll, pitch in [(0.0, 0.0), (12.0, -7.0), (-25.0, 30.0)]:
                settle(g, roll, pitch)
                assert g.position() == pytest.approx((roll, pitch), abs=1e-3)
                reading = psd.read(30)
                assert_matches(reading, rig, roll, pitch)
                stds[roll] = reading.vx_std
            # the light falls off with angle, so the imbalance noise grows
            assert stds[-25.0] > 1.5 * stds[0.0]
            assert stds[0.0] == pytest.approx(expected(rig, 0, 0)[3], rel=0.5)
        assert lab.errors == []


def test_out_of_fov_and_behind_the_lens_are_dark():
    with VirtualLab(time_scale=SCALE, sensor=MODEL) as lab:
        with Esp301(lab.gimbal_url) as g, Kpa101(lab.psd_url) as psd:
            g.motor_on()
            settle(g, 0.0, 0.0)
            lit = psd.read(5)
            for roll, pitch in [(0.0, 60.0), (0.0, 120.0)]:  # outside the 45 deg field stop; behind
                settle(g, roll, pitch)
                dark = psd.read(20)
                assert dark.sum < 0.01 * lit.sum and dark.low_signal
                assert dark.vx_std > 0.1  # garbage, not a spot


def test_the_lab_reads_the_lateral_sensor_by_default_not_the_analytic_one():
    """No ``sensor=``: the lab's head is SensorModel() (the lateral PSD) with the rig's focal length."""
    rig = parse_rig("[geometry]\nfocal_length_m = 0.012\nbeacon_m = [1.5716, 0.0, 0.0]\n")
    with VirtualLab(rig, time_scale=SCALE) as lab:
        assert lab.world.sensor == SensorModel().with_focal_length(0.012) and lab.world.sensor.kind == "lateral"
        with Esp301(lab.gimbal_url) as g, Kpa101(lab.psd_url) as psd:
            g.motor_on()
            settle(g, 21.0, -14.0)
            time.sleep(2.0 / SCALE)  # well past the servo ring on a loaded machine
            assert g.position() == pytest.approx((21.0, -14.0), abs=1e-3)
            reading = psd.read(30)
    d = beacon_direction(rig.geometry.beacon_m, rig.geometry.sensor_m, math.radians(21.0), math.radians(-14.0), 0.0)
    *new, s = (float(a) for a in lab.world.sensor.ideal_response(d))
    old = [float(a) for a in SensorModel.analytic(focal_length_m=0.012).ideal_response(d)[:2]]
    sensor = lab.world.sensor
    tol = 5 * math.sqrt(2) * sensor.noise_v * sensor.peak_sum / s / math.sqrt(30) + 5e-5 / s  # noise of the mean + KPA101
    assert math.dist((reading.vx, reading.vy), new) < tol
    assert math.dist((reading.vx, reading.vy), old) > 20 * tol  # a different head, not a noise difference


def test_rig_yaw_turns_the_view():
    rig = parse_rig(THREE_BEACONS + "\n[sweep]\nyaw_deg = 8.0\n")
    with VirtualLab(rig, time_scale=SCALE, sensor=MODEL) as lab:
        assert lab.describe()["yaw_deg"] == 8.0
        with Esp301(lab.gimbal_url) as g, Kpa101(lab.psd_url) as psd:
            g.motor_on()
            settle(g, 20.0, -15.0)
            reading = psd.read(20)
            assert_matches(reading, rig, 20.0, -15.0, yaw=8.0)
            at_yaw_0 = expected(rig, 20.0, -15.0)[:2]  # yaw turns the spot about the boresight
            assert math.dist((reading.vx, reading.vy), at_yaw_0) > 0.03


def test_visnav_serves_every_rig_beacon_at_its_own_frequency():
    rig = parse_rig(THREE_BEACONS)
    with VirtualLab(rig, psd="visnav", time_scale=SCALE, sensor=MODEL) as lab:
        info = lab.describe()
        assert [b["id"] for b in info["beacons"]] == [0, 1, 2]
        assert len({b["freq_hz"] for b in info["beacons"]}) == 3
        with Esp301(lab.gimbal_url) as g, VisnavPsd(lab.psd_url) as psd:
            assert psd.identify()["model"] == "VBE-8"
            psd.configure(beacons=[0, 1, 2])
            g.motor_on()
            for roll, pitch in [(5.0, 3.0), (-10.0, 8.0)]:
                settle(g, roll, pitch)
                readings = [psd.read(20, beacon=b) for b in range(3)]
                for b, reading in enumerate(readings):
                    assert_matches(reading, rig, roll, pitch, beacon=b)
                spots = [(r.vx, r.vy) for r in readings]
                for i in range(3):
                    for j in range(i):
                        assert math.dist(spots[i], spots[j]) > 0.05
            # demodulating channel 1 away from LED 1's frequency sees nothing
            psd.configure(freqs_hz={1: 30000.0})
            assert psd.read(10, beacon=1).low_signal
            assert not psd.read(10, beacon=0).low_signal
        assert lab.errors == []


def _session(seed: int, psd_kind: str) -> list[tuple[float, float, float]]:
    """The readings of one fixed dialogue with a fresh lab."""
    out = []
    with VirtualLab(parse_rig(THREE_BEACONS), psd=psd_kind, time_scale=SCALE, seed=seed) as lab:
        driver = Kpa101 if psd_kind == "kpa101" else VisnavPsd
        with Esp301(lab.gimbal_url) as g, driver(lab.psd_url) as psd:
            g.motor_on()
            settle(g, 4.0, -2.0)
            if psd_kind == "kpa101":
                rs = [psd.read(1) for _ in range(8)]
            else:  # the first stream after power-up: its first samples are fixed by the seed
                rs = [psd.read(8)]
            out += [(r.vx, r.vy, r.sum) for r in rs]
    return out


@pytest.mark.parametrize("psd_kind", ["kpa101", "visnav"])
def test_same_seed_same_readings(psd_kind):
    a, b, c = _session(7, psd_kind), _session(7, psd_kind), _session(8, psd_kind)
    assert a == b
    assert a != c


def test_world_spot_k_depends_on_k_not_on_call_order():
    rig = parse_rig(THREE_BEACONS)
    worlds = [WorldModel(rig.geometry, Esp301Emulator(), MODEL, seed=5) for _ in range(2)]
    got: list[dict[int, list]] = [{0: [], 1: []}, {0: [], 1: []}]
    for ch in [0, 1] * 100:  # interleaved
        got[0][ch].append(worlds[0].spot(ch, 0.0))
    for ch in [0] * 100 + [1] * 100:  # one channel after the other
        got[1][ch].append(worlds[1].spot(ch, 0.0))
    assert got[0] == got[1]
    vx = np.array([s.vx for s in got[0][0]])
    assert vx.std() == pytest.approx(MODEL.noise_v, rel=0.3)  # one noisy sample per spot
    assert worlds[0].spot(5, 0.0).sum < 0.01  # no beacon 5 in the rig: dark


def test_tcp_mode():
    with VirtualLab(psd="visnav", tcp=True, time_scale=SCALE) as lab:
        info = lab.describe()
        for role in ("gimbal", "psd"):
            assert info[role]["url"].startswith("socket://127.0.0.1:")
        assert lab.psd_url == info["psd"]["url"]
        with Esp301(lab.gimbal_url) as g, VisnavPsd(lab.psd_url) as psd:
            assert g.identify()["model"] == "ESP301"
            g.motor_on()
            settle(g, 2.0, 1.0)
            assert g.position() == pytest.approx((2.0, 1.0), abs=1e-3)
            reading = psd.read(10)
            assert reading.sum > 0.5 and not reading.low_signal


def test_fault_spec_is_applied_and_the_drivers_recover():
    spec = "gimbal:drop@2/in;psd:garbage@9/out,drop@30/in"
    with VirtualLab(faults=spec, time_scale=SCALE, sensor=MODEL) as lab:
        assert lab.describe()["faults"] == {"gimbal": "drop@2/in", "psd": "garbage@9/out,drop@30/in"}
        fast = ESP_SETTINGS.replace(timeout_s=0.2)
        with Esp301(lab.gimbal_url, fast) as g, Kpa101(lab.psd_url, settings=Kpa101.DEFAULT_SETTINGS.replace(
                timeout_s=0.2)) as psd:
            assert g.identify()["model"] == "ESP301"
            assert psd.identify()["model"] == "KPA101"
            g.motor_on()
            settle(g, 6.0, 2.0)
            assert_matches(psd.read(20), load_rig(), 6.0, 2.0)
        for role in ("gimbal", "psd"):
            assert lab.plans[role] is not None and lab.plans[role].events, role
        assert lab.plans["psd"].count("garbage") == 1 and lab.plans["psd"].count("drop") == 1


def test_fault_spec_parts():
    assert split_faults("drop=0.1,stall=0.01:0.5") == {"gimbal": "drop=0.1,stall=0.01:0.5",
                                                       "psd": "drop=0.1,stall=0.01:0.5"}
    assert split_faults("gimbal:stall@4:0.2; psd:none") == {"gimbal": "stall@4:0.2", "psd": ""}
    assert split_faults("reset@9;psd:drop@3") == {"gimbal": "reset@9", "psd": "reset@9,drop@3"}
    assert fault_plans(None) == {"gimbal": None, "psd": None}
    with pytest.raises(VisnavError, match="unknown device 'gumbal'"):
        split_faults("gumbal:drop=0.1")
    with pytest.raises(VisnavError, match=r"\(psd\).*bad token 'drip=0.1'"):
        VirtualLab(faults="psd:drip=0.1")
    with pytest.raises(VisnavError, match="unknown PSD"):
        VirtualLab(psd="kpa102")
    with pytest.raises(VisnavError, match="time scale"):
        VirtualLab(time_scale=0)


def test_device_configs_and_describe_point_at_the_lab():
    with VirtualLab(psd="visnav") as lab:
        cfg = lab.device_configs()
        assert (cfg["gimbal"].driver, cfg["gimbal"].url) == ("esp301", lab.gimbal_url)
        assert (cfg["psd"].driver, cfg["psd"].url, cfg["psd"].role) == ("visnav", lab.psd_url, "psd")
        info = lab.describe()
        assert list(info)[:2] == ["gimbal", "psd"]
        assert info["gimbal"] == {"protocol": "esp301", "port": lab.gimbal_url}
        assert info["psd"]["protocol"] == "visnav" and os.path.exists(info["psd"]["port"])
        for c in cfg.values():
            assert registry.identify(c.driver, c.url)["serial"]


def test_device_configs_reply_timeouts_run_on_the_labs_clock():
    """At 50x a lost reply must cost 1 s of the lab's time (the floor: one round trip), not 1 s of wall time."""
    from drivers.emulators.faults import scaled_timeout_s
    with VirtualLab(time_scale=SCALE) as lab:
        cfg = lab.device_configs()
        want = scaled_timeout_s(1.0, lab.time_scale)
        assert want < 1.0
        assert cfg["gimbal"].timeout_s == want and cfg["psd"].timeout_s == want


def test_many_labs_start_and_stop_without_leaking():
    def fds() -> int:
        return len(os.listdir("/proc/self/fd"))

    VirtualLab().stop()  # warm up imports
    before = fds()
    for k in range(10):
        with VirtualLab(psd="visnav" if k % 2 else "kpa101", seed=k) as lab:
            assert os.path.exists(lab.psd_url)
    assert fds() == before


def test_esp300_client_not_written_here_can_drive_the_gimbal():
    """ESP300 client style: raw pyserial, MO, PA, poll MD? until 1, then read TP."""
    with VirtualLab(time_scale=SCALE) as lab:
        port = serial.serial_for_url(lab.gimbal_url, baudrate=19200, rtscts=True, timeout=1.0)
        try:
            port.write(b"1MO\r")
            port.write(b"1PA10.5\r")
            deadline = time.monotonic() + 5.0
            while True:
                port.write(b"1MD?\r")
                if port.read_until(b"\r\n") == b"1\r\n":
                    break
                assert time.monotonic() < deadline, "MD? never said done"
                time.sleep(0.005)
            port.write(b"1TP\r")
            reply = port.read_until(b"\r\n")
            assert reply.endswith(b"\r\n")
            assert float(reply) == pytest.approx(10.5, abs=1e-3)
        finally:
            port.close()


def test_world_directions_are_the_pinhole_to_beacon_rays_with_sensor_offset_lever_arm_and_yaw():
    """Pinned against a ray built here from scipy's rotations (not geometry.py): the pinhole at
    s + C^T l, C = R3(yaw) R2(pitch) R1(roll) C0 (passive), every beacon, several yaws."""
    from scipy.spatial.transform import Rotation

    rig = parse_rig(THREE_BEACONS + "sensor_m = [0.01, -0.02, 0.005]\nlever_m = [0.003, -0.002, 0.025]\n")
    g = rig.geometry
    world = WorldModel(g, Esp301Emulator(), MODEL)
    c0 = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])

    def passive(axis: str, deg: float) -> np.ndarray:
        return Rotation.from_euler(axis, deg, degrees=True).as_matrix().T

    for yaw in (0.0, 30.0, -75.0):
        world.set_yaw(yaw)
        for roll, pitch in ((0.0, 0.0), (25.0, -10.0), (-40.0, 35.0)):
            c = passive("z", yaw) @ passive("y", pitch) @ passive("x", roll) @ c0
            pinhole = np.asarray(g.sensor_m) + c.T @ np.asarray(g.lever_m)
            for beacon, b in enumerate(g.beacons_m):
                ray = c @ (np.asarray(b) - pinhole)
                want = ray / np.linalg.norm(ray)
                assert np.allclose(world.directions(roll, pitch)[beacon], want, rtol=0, atol=1e-14)
                assert np.allclose(world.ideal(beacon, roll, pitch), MODEL.ideal_response(want), rtol=0,
                                   atol=1e-12, equal_nan=True)
