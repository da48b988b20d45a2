"""VisnavPsd against the VISNAV emulator through real pyserial, on a pty and over TCP."""

from __future__ import annotations

import time

import pytest

from drivers.emulators.server import DeviceServer
from drivers.emulators.visnav import VisnavEmulator
from drivers.errors import DeviceErrorReply, DeviceTimeout
from drivers.psd_signals import Spot, fixed_light
from drivers.visnav_frames import Sample, encode_sample
from drivers.visnav_psd import VisnavPsd

SPOTS = {0: Spot(0.5, -0.25, 0.4), 1: Spot(-0.3, 0.6, 0.7), 5: Spot(0.0, -0.9, 0.05)}


class Recorder:
    """Wraps the real emulator and records what the host sent."""

    def __init__(self, device) -> None:
        self.device = device
        self.rx = bytearray()

    def receive(self, data: bytes, now: float) -> bytes:
        self.rx += data
        return self.device.receive(data, now)

    def poll(self, now: float) -> bytes:
        return self.device.poll(now)

    def reset(self) -> None:
        self.device.reset()


@pytest.fixture(params=["pty", "tcp"])
def psd(request):
    with DeviceServer(VisnavEmulator(fixed_light(SPOTS)), tcp=request.param == "tcp") as srv:
        with VisnavPsd(srv.url) as drv:
            yield drv


def test_driver_dialogue_bytes():
    rec = Recorder(VisnavEmulator(fixed_light(SPOTS)))
    with DeviceServer(rec) as srv, VisnavPsd(srv.url) as drv:
        drv.identify()
        drv.configure(rate_hz=250)
    assert bytes(rec.rx) == (b"@1 *IDN?\n" b"@2 RATE?\n" b"@3 RATE?\n" b"@4 RATE 250\n"
                             b"@5 RATE?\n" b"@6 GAIN?\n" b"@7 SESSION?\n")


def test_identify_and_configure_with_read_back(psd):
    ident = psd.identify()
    assert ident == {"vendor": "VISNAV", "model": "VBE-8", "serial": "VBE8-000042",
                     "firmware": "1.3.0", "protocol": "visnav", "port": psd.transport.url}
    psd.configure(beacons=[5, 0, 1], freqs_hz={5: 40000.0}, rate_hz=200, gain=0)
    assert psd.command("BEACONS?") == "0,1,5" and psd.command("FREQ? 5") == "40000.0"
    assert psd.command("RATE?") == "200" and psd.gain == 0
    assert len(psd.session) == 8


def test_readings_follow_the_light_and_the_gain(psd):
    psd.configure(beacons=[0, 1, 5], rate_hz=500)
    for k, spot in SPOTS.items():
        r = psd.read(20, beacon=k)
        assert r.n_samples == 20 and r.vx_std < 1e-9
        assert (r.vx, r.vy, r.sum) == pytest.approx((spot.vx, spot.vy, spot.sum), abs=1e-6)
    assert psd.read(5, beacon=5).low_signal is False
    psd.configure(gain=0)  # 10x larger full scale: the same light reads 10x smaller
    r = psd.read(5, beacon=1)
    assert r.sum == pytest.approx(0.07, abs=1e-6) and r.vy == pytest.approx(0.6, abs=1e-6)
    assert psd.read(5, beacon=5).low_signal is True
    assert not psd.streaming and psd.lost_frames == 0
    with pytest.raises(ValueError, match="beacon 4 is not enabled"):
        psd.read(5, beacon=4)
    assert not psd.streaming  # the stream was stopped again


def test_streaming_with_commands_interleaved(psd):
    psd.configure(beacons=[0, 1], rate_hz=1000)
    psd.start()
    first = psd.read_samples(300)
    assert psd.command("STREAM?") == "1"  # replies find their way between sample frames
    more = psd.read_samples(300)
    psd.stop()
    ss = first + more
    assert [s.seq for s in ss] == list(range(600))
    assert [s.beacon for s in ss] == [0, 1] * 300
    assert ss[-1].t_s == pytest.approx(0.299)
    assert psd.lost_frames == 0 and psd.decoder.crc_errors == 0
    tail = psd.read_samples  # after STOP's reply no sample follows
    psd.samples.clear()
    with pytest.raises(Exception, match="got 0 of 1"):
        tail(1, timeout_s=0.2)


def test_device_errors_are_typed_and_name_port_and_command(psd):
    with pytest.raises(DeviceErrorReply) as err:
        psd.configure(rate_hz=5000)
    assert err.value.code == 3 and "RATE 5000" in err.value.message
    assert psd.transport.url in str(err.value) and "RATE 5000" in str(err.value)
    psd.configure(beacons=[0, 1, 2, 3, 4, 5, 6, 7])
    with pytest.raises(DeviceErrorReply) as err:
        psd.configure(rate_hz=1000)
    assert err.value.code == 5


def test_stale_replies_are_ignored(psd):
    psd.transport.write(b"@500 FW?\n")  # as if an earlier command's reply arrived late
    assert psd.command("RATE?") == "100"
    assert psd.stale_replies == 1


def test_line_settings():
    s = VisnavPsd.DEFAULT_SETTINGS
    assert (s.baudrate, s.bytesize, s.parity, s.stopbits, s.rtscts, s.xonxoff) == (
        921600, 8, "N", 1, False, False)
    with pytest.raises(ValueError, match="xonxoff"):
        VisnavPsd("loop://", settings=s.replace(xonxoff=True))


def test_lost_frames_across_the_sequence_wrap_and_corrupt_frames_dropped():
    """Bytes fed to the driver directly (as from a recording): wrap-around gaps are counted."""
    drv = VisnavPsd("loop://")
    seqs = [65533, 65534, 65535, 0, 3, 4]
    frames = [encode_sample(Sample(q, 0, 0, i * 1000, 10, 30, 20, 20)) for i, q in enumerate(seqs)]
    bad = bytearray(frames[1])
    bad[12] ^= 0x40
    drv.decode(b"junk" + frames[0] + bytes(bad) + b"".join(frames[2:]))
    assert [s.seq for s in drv.samples] == [65533, 65535, 0, 3, 4]
    assert drv.lost_frames == 1 + 2 and drv.decoder.crc_errors == 1
    assert drv.samples[0].vx == pytest.approx(0.5) and drv.samples[-1].t_s == pytest.approx(0.005)


def test_registry_probe_identifies_both_psds_and_the_wrong_one_fails_clearly():
    from drivers import registry
    from drivers.emulators.kpa101 import Kpa101Emulator

    with DeviceServer(VisnavEmulator()) as vis, DeviceServer(Kpa101Emulator(), tcp=True) as kpa:
        info, err = registry.probe("visnav", vis.url)
        assert err == "" and info["model"] == "VBE-8" and info["driver"] == "visnav"
        info, err = registry.probe("kpa101", kpa.url)
        assert err == "" and info["model"] == "KPA101" and info["serial"] == "69000042"
        for name, url in (("kpa101", vis.url), ("visnav", kpa.url)):
            info, err = registry.probe(name, url, registry.line_settings(name, timeout_s=0.1))
            assert info is None and url in err and "no reply" in err


class ChunkRecorder(Recorder):
    """Also keeps each chunk the emulator received (one host write arrives as one chunk)."""

    def __init__(self, device) -> None:
        super().__init__(device)
        self.chunks: list[bytes] = []

    def receive(self, data: bytes, now: float) -> bytes:
        self.chunks.append(bytes(data))
        return super().receive(data, now)


def test_a_read_costs_two_round_trips_and_every_beacon_is_read_from_one_stream():
    rec = ChunkRecorder(VisnavEmulator(fixed_light(SPOTS)))
    with DeviceServer(rec) as srv, VisnavPsd(srv.url) as drv:
        drv.configure(beacons=[0, 1, 5], rate_hz=500)
        rec.chunks.clear()
        readings = drv.read_each(20, [5, 0, 1])
        assert not drv.streaming
        for r, k in zip(readings, (5, 0, 1)):
            assert r.n_samples == 20 and (r.vx, r.vy, r.sum) == pytest.approx(
                (SPOTS[k].vx, SPOTS[k].vy, SPOTS[k].sum), abs=1e-6)
        # the start's four commands pipelined in one write, then STOP
        first = rec.chunks[0].decode()
        assert [line.split(" ", 1)[1] for line in first.splitlines()] == ["SESSION?", "RATE?", "BEACONS?", "START"]
        assert b"".join(rec.chunks).count(b"START") == 1 and rec.chunks[-1].endswith(b"STOP\n")
        with drv.stream():  # several reads, one START and one STOP
            assert drv.streaming
            a = drv.read(5, beacon=0)
            b = drv.read_each(5, [1])[0]
        assert not drv.streaming and a.vx == pytest.approx(0.5, abs=1e-6) and b.vy == pytest.approx(0.6, abs=1e-6)
        assert b"".join(rec.chunks).count(b"START") == 2 and b"".join(rec.chunks).count(b"STOP") == 2


def test_samples_before_the_start_reply_are_never_read():
    """A stream a failed STOP left running: what it sent before START's reply is dropped, not read."""
    import time

    with DeviceServer(VisnavEmulator(fixed_light(SPOTS))) as srv, VisnavPsd(srv.url) as drv:
        drv.command("START")  # the device streams; the driver does not know (as after a lost STOP)
        time.sleep(0.3)  # 30 samples wait unread on the link
        drv.start()  # START is a no-op on a streaming device: timestamps keep counting from the first
        ss = drv.read_samples(10)
        drv.stop()
    assert min(s.t_s for s in ss) >= 0.29  # every sample read was taken after this START
    assert [s.seq for s in ss] == list(range(ss[0].seq, ss[0].seq + 10))


class LosesStop(Recorder):
    """While ``deaf``, STOP lines are lost on the way: the device streams on, the STOP goes unanswered."""

    deaf = False

    def receive(self, data: bytes, now: float) -> bytes:
        if self.deaf and b"STOP" in data:
            self.rx += data
            return b""
        return super().receive(data, now)


@pytest.mark.parametrize("where", ["normal end", "error in block"])
def test_an_unanswered_stop_leaves_the_driver_not_streaming_and_the_next_block_fresh(where):
    """Both ends of a ``stream()`` block: a lost STOP must not let the next block read on from the
    stream that kept running (stale samples from during the next move) nor skip its START."""
    rec = LosesStop(VisnavEmulator(fixed_light(SPOTS)))
    with DeviceServer(rec) as srv, VisnavPsd(srv.url, retries=1) as drv:
        with pytest.raises(DeviceTimeout if where == "normal end" else RuntimeError):
            with drv.stream():
                last = max(s.t_s for s in drv.read_samples(3, beacon=0))
                rec.deaf = True
                if where == "error in block":
                    raise RuntimeError("an abort inside the point")
        assert not drv.streaming and rec.device.streaming  # the device streams on; the driver knows it not
        rec.deaf = False
        time.sleep(0.5)  # the next move: the stream keeps running
        starts, stops = rec.rx.count(b"START"), rec.rx.count(b"STOP")
        with drv.stream():
            ss = drv.read_samples(5, beacon=0)
        assert rec.rx.count(b"START") == starts + 1 and rec.rx.count(b"STOP") == stops + 1
        assert not drv.streaming and not rec.device.streaming
    # between the last sample read and the new START: two unanswered STOPs (2 x 0.5 s) and the move
    assert min(s.t_s for s in ss) >= last + 1.4
    assert [s.seq for s in ss] == list(range(ss[0].seq, ss[0].seq + 5))
