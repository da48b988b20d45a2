"""The VISNAV emulator's command channel and sample stream, byte for byte through a real pty."""

from __future__ import annotations

import time

import pytest
import serial

from drivers.emulators.clock import SimClock
from drivers.emulators.server import DeviceServer
from drivers.emulators.visnav import LINK_FRAMES_PER_S, VisnavEmulator
from drivers.psd_signals import Spot, fixed_light
from drivers.visnav_frames import (
    FLAG_LOW_SIGNAL,
    FLAG_OVERRUN,
    FLAG_SATURATED,
    FrameDecoder,
    Reply,
    Sample,
    encode_reply,
)

LIGHT = fixed_light({0: Spot(0.5, -0.25, 0.4), 1: Spot(0.9, 0.1, 1.5), 2: Spot(0.0, 0.0, 0.002)})


def emulator(**kw):
    return VisnavEmulator(LIGHT, clock=SimClock(origin=0.0), **kw)


def ask(emu, line: bytes, now: float = 0.0) -> list:
    return FrameDecoder().feed(emu.receive(line, now))


def test_exact_reply_bytes_over_a_pty():
    with DeviceServer(emulator()) as srv, serial.serial_for_url(srv.url, timeout=2) as port:
        port.write(b"@42 *IDN?\r\n")
        expect = encode_reply("@42 OK VISNAV,VBE-8,VBE8-000042,1.3.0")
        assert port.read(len(expect)) == expect
        port.write(b"rate 2000\n")
        expect = encode_reply("ERR 3 RATE 2000 NOT IN 1..1000")
        assert port.read(len(expect)) == expect


@pytest.mark.parametrize("line, reply", [
    (b"FW?\n", "OK 1.3.0"),
    (b"BEACONS?\n", "OK 0"),
    (b"FREQ? 3\n", "OK 12500.0"),
    (b"RATE?\n", "OK 100"),
    (b"GAIN?\n", "OK 1"),
    (b"STREAM?\n", "OK 0"),
    (b"@7 BEACONS 3,1\n", "@7 OK"),
    (b"FOO 1\n", "ERR 2 UNKNOWN COMMAND FOO"),
    (b"GAIN x\n", "ERR 1 GAIN NOT AN INTEGER: X"),
    (b"GAIN 4\n", "ERR 3 GAIN 4 NOT IN 0..3"),
    (b"BEACONS 1,1\n", "ERR 1 BEACONS NEEDS DISTINCT IDS 0..7"),
    (b"FREQ 0 500\n", "ERR 3 FREQUENCY 500.0 NOT IN 1000..100000"),
    (b"FREQ 1 5100\n", "OK"),  # beacon 1 is not enabled: no spacing conflict
    (b"\xff\xfe\n", "ERR 1 NON-ASCII INPUT"),
    (b"X" * 81 + b"\n", "ERR 1 LINE TOO LONG"),
])
def test_commands_and_errors(line, reply):
    assert ask(emulator(), line) == [Reply(reply)]


def test_limits_are_checked_against_the_whole_configuration():
    emu = emulator()
    assert ask(emu, b"BEACONS 0,1,2,3,4,5,6,7\n") == [Reply("OK")]
    assert ask(emu, b"RATE 400\n") == [Reply("ERR 5 FRAME RATE 3200 EXCEEDS 2900")]
    assert ask(emu, b"RATE 362\n") == [Reply("OK")]
    assert ask(emu, b"FREQ 1 5500\n") == [Reply("ERR 6 FREQUENCIES 5000.0 AND 5500.0 CLOSER THAN 724.0 HZ")]
    assert ask(emu, b"RATE?\n") == [Reply("OK 362")]  # refused settings change nothing
    assert ask(emu, b"START\n") == [Reply("OK")]
    out = ask(emu, b"GAIN 0\n")  # the 8 samples due at START come first, then the reply
    assert out[-1] == Reply("ERR 4 NOT ALLOWED WHILE STREAMING")
    assert [type(f) for f in out[:-1]] == [Sample] * 8


def test_stream_schedule_sequence_flags_and_stop():
    emu = emulator()
    ask(emu, b"BEACONS 0,1,2\n")
    ask(emu, b"RATE 100\n")
    assert ask(emu, b"START\n", now=10.0) == [Reply("OK")]
    frames = FrameDecoder().feed(emu.poll(10.0451))  # periods 0..4 due
    assert [f.seq for f in frames] == list(range(15))
    assert [f.beacon for f in frames] == [0, 1, 2] * 5
    assert [f.timestamp_us for f in frames[::3]] == [0, 10000, 20000, 30000, 40000]
    b0, b1, b2 = frames[:3]
    assert b0.flags == 0 and b1.flags == FLAG_SATURATED and b2.flags == FLAG_LOW_SIGNAL
    assert b0.spot(2e-7) == Spot(pytest.approx(0.5), pytest.approx(-0.25), pytest.approx(0.4))
    assert b0.currents_A == pytest.approx((0.25 * 0.4 * 2e-7 * 0.5, 0.25 * 0.4 * 2e-7 * 1.5,
                                           0.25 * 0.4 * 2e-7 * 1.25, 0.25 * 0.4 * 2e-7 * 0.75))
    assert max(b1.currents_A) == pytest.approx(1e-7)  # clipped at the channel range, FS / 2
    out = FrameDecoder().feed(emu.receive(b"STOP\n", 10.0651))
    assert [type(f) for f in out] == [Sample] * 6 + [Reply] and out[-1] == Reply("OK")
    assert emu.poll(11.0) == b""


def test_backlog_is_dropped_with_overrun_and_the_sequence_advances():
    emu = emulator(max_backlog_s=0.05)
    ask(emu, b"START\n")
    frames = FrameDecoder().feed(emu.poll(1.0))  # 101 periods due, 5 kept
    assert [f.seq for f in frames] == [96, 97, 98, 99, 100]
    assert frames[0].flags & FLAG_OVERRUN and not frames[1].flags & FLAG_OVERRUN


def test_reset_forgets_everything_and_changes_the_session():
    emu = emulator()
    session = ask(emu, b"SESSION?\n")[0].text
    ask(emu, b"GAIN 3\n")
    ask(emu, b"START\n")
    emu.reset()
    assert ask(emu, b"GAIN?\n") == [Reply("OK 1")] and ask(emu, b"STREAM?\n") == [Reply("OK 0")]
    assert ask(emu, b"SESSION?\n")[0].text != session
    ask(emu, b"*RST\n")
    assert len({ask(emu, b"SESSION?\n")[0].text, session}) == 2


def test_time_scale_speeds_up_the_sample_clock():
    with DeviceServer(VisnavEmulator(LIGHT, clock=SimClock(time_scale=5.0))) as srv, \
            serial.serial_for_url(srv.url, timeout=0.5) as port:
        port.write(b"START\n")
        time.sleep(1.0)  # long enough that a loaded machine's start-up latency is a small part of it
        port.write(b"STOP\n")
        time.sleep(0.1)
        frames = FrameDecoder().feed(port.read(1000000))
    n = sum(isinstance(f, Sample) for f in frames)
    assert 400 <= n <= 700  # 1.0 s wall x 5 x 100 Hz ~= 500 (at time scale 1: ~100)


def test_the_link_carries_no_more_frames_than_921600_baud_allow_in_wall_time():
    """Time-scaled, the schedule outruns the link: the newest samples go, older ones are dropped with
    OVERRUN; at time scale 1 the link's limit (2900 frames/s) always fits and nothing is dropped."""
    fast = VisnavEmulator(LIGHT, clock=SimClock(time_scale=400.0, origin=0.0))
    ask(fast, b"BEACONS 0,1,2\n")
    ask(fast, b"START\n")
    frames = FrameDecoder().feed(b"".join(fast.poll(k * 0.001) for k in range(1, 1001)))  # 1 s wall
    fifo = 25 * 3  # 0.25 s of 3 beacons at 100 Hz, sent at once after START
    assert len(frames) <= LINK_FRAMES_PER_S + fifo + 3
    assert len(frames) >= 0.9 * LINK_FRAMES_PER_S  # the link is kept busy
    assert frames[-1].timestamp_us == 400 * 1_000_000  # the last one sent is the newest sample due
    assert any(f.flags & FLAG_OVERRUN for f in frames)
    real = emulator()
    ask(real, b"BEACONS 0,1,2,3,4,5,6,7\n")
    ask(real, b"RATE 362\n")
    ask(real, b"START\n")
    frames = FrameDecoder().feed(b"".join(real.poll(k * 0.001) for k in range(1, 2001)))  # 2 s
    assert [f.seq for f in frames] == list(range(len(frames))) and len(frames) == 8 * 725
    assert not any(f.flags & FLAG_OVERRUN for f in frames)
