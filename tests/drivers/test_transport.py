"""Transport over real pyserial: loop://, spy://, ptys and TCP sockets served by DeviceServer."""

from __future__ import annotations

import logging
import os
import pickle
import time

import pytest

from drivers.emulators import DeviceServer, FaultPlan
from drivers.errors import DeviceErrorReply, DeviceTimeout, LinkLost, PortUnavailable, ProtocolError
from drivers.transport import LineSettings, Transport, show, with_retries

FAST = LineSettings(timeout_s=0.3)


def test_line_settings_validate_and_read_from_mapping():
    s = LineSettings.from_mapping({"baudrate": 19200, "rtscts": True})
    assert (s.baudrate, s.rtscts, s.xonxoff, s.parity) == (19200, True, False, "N")
    with pytest.raises(ValueError, match="unknown key 'baud'.*valid keys: baudrate"):
        LineSettings.from_mapping({"baud": 19200})
    with pytest.raises(ValueError, match="parity"):
        LineSettings(parity="X")


def test_loop_url_reads_exact_until_and_available():
    with Transport("loop://", FAST, name="loop") as t:
        t.write(b"abc\r\ndef\r\n")
        assert t.read_until(b"\r\n") == b"abc\r\n"
        assert t.read_exact(3) == b"def"
        time.sleep(0.05)
        assert t.read_available() == b"\r\n"
        assert t.read_available() == b""


def test_timeout_is_bounded_and_names_port_and_command():
    with Transport("loop://", FAST, name="gimbal") as t:
        t.write(b"par")
        start = time.monotonic()
        with pytest.raises(DeviceTimeout) as info:
            t.read_until(b"\r\n", timeout_s=0.2, command="1TP?")
        elapsed = time.monotonic() - start
    assert 0.2 <= elapsed < 0.4
    msg = str(info.value)
    assert "gimbal at loop://" in msg and "'1TP?'" in msg and "0.2 s" in msg and "b'par'" in msg
    assert info.value.got == b"par" and info.value.timeout_s == 0.2


def test_read_until_refuses_endless_garbage():
    with Transport("loop://", FAST) as t:
        t.write(b"x" * 200)
        with pytest.raises(ProtocolError, match="within 100 bytes"):
            t.read_until(b"\r\n", max_bytes=100)


def test_errors_pickle_and_carry_fields():
    err = pickle.loads(pickle.dumps(DeviceErrorReply(106, "AXIS 1 COMMAND DOES NOT EXIST", port="p", command="1XX")))
    assert (err.code, err.message, err.port) == (106, "AXIS 1 COMMAND DOES NOT EXIST", "p")
    assert "device error 106" in str(err) and "'1XX'" in str(err)


def test_spy_url_traces_a_pty_dialogue(echo, tmp_path):
    trace = tmp_path / "spy.txt"
    with DeviceServer(echo) as srv, Transport(f"spy://{srv.port}?file={trace}", FAST) as t:
        assert t.query_line(b"hi\n", b"\n") == b"HI"
    assert "68 69 0A" in trace.read_text()  # the TX line of the trace


def test_debug_log_has_one_line_per_write_and_read(caplog):
    caplog.set_level(logging.DEBUG, logger="drivers.transport")
    with Transport("loop://", FAST, name="psd") as t:
        t.write(b"\x02\x00\xff")
        t.read_exact(3)
    lines = [r.getMessage() for r in caplog.records]
    assert "psd at loop:// > hex 02 00 ff" in lines
    assert "psd at loop:// < hex 02 00 ff" in lines
    assert show(b"1TP?\r\n") == "1TP?\\r\\n"


def test_pty_query_with_rtscts_and_modem_lines_tolerated(echo):
    with DeviceServer(echo) as srv, Transport(srv.url, FAST.replace(rtscts=True, baudrate=19200)) as t:
        assert srv.port.startswith("/dev/pts/") and srv.url == srv.port
        t.set_modem_lines(rts=True, dtr=False)  # ENOTTY on a pty: tolerated
        assert t.query_line(b"hello\n", b"\n") == b"HELLO"


def test_pty_client_can_close_and_reopen(echo):
    with DeviceServer(echo) as srv:
        for word in (b"one", b"two", b"three"):
            with Transport(srv.url, FAST) as t:
                assert t.query_line(word + b"\n", b"\n") == word.upper()


def test_tcp_reconnecting_clients_and_newcomer_replaces_old(echo):
    with DeviceServer(echo, tcp=True) as srv:
        assert srv.url.startswith("socket://127.0.0.1:") and srv.port == ""
        first = Transport(srv.url, FAST)
        assert first.query_line(b"a\n", b"\n") == b"A"
        second = Transport(srv.url, FAST)
        assert second.query_line(b"b\n", b"\n") == b"B"
        # the old client was dropped: its next read sees the link lost, reopens, and then works
        with pytest.raises(DeviceTimeout):
            first.query_line(b"c\n", b"\n")
        assert first.query_line(b"d\n", b"\n") == b"D"
        first.close()
        second.close()


def test_open_missing_port_is_port_unavailable():
    with pytest.raises(PortUnavailable, match="/dev/does-not-exist.*cannot open"):
        Transport("/dev/does-not-exist", FAST).open()


def test_vanished_pty_write_fails_clearly_within_bounded_time(echo):
    srv = DeviceServer(echo).start()
    t = Transport(srv.url, FAST, reconnect_attempts=2, backoff_s=0.05)
    t.open()
    srv.stop()
    start = time.monotonic()
    with pytest.raises((PortUnavailable, DeviceTimeout)) as info:
        t.write(b"x\n", command="ping")
        t.read_until(b"\n")
    assert time.monotonic() - start < 2.0
    assert srv.url in str(info.value)
    t.close()


def test_reconnect_after_pty_unplugged_and_replugged(echo, tmp_path):
    path = str(tmp_path / "ttyGIMBAL")
    plan = FaultPlan()
    with DeviceServer(echo, faults=plan, link_path=path) as srv:
        assert srv.url == path and os.path.realpath(path) == srv.port
        old = srv.port
        t = Transport(srv.url, FAST, backoff_s=0.1)
        assert t.query_line(b"a\n", b"\n") == b"A"
        plan.trigger("disconnect", 0.15)
        with pytest.raises(LinkLost):
            t.query_line(b"b\n", b"\n")
        assert t.reconnects == 1
        assert t.query_line(b"c\n", b"\n") == b"C"
        assert srv.port != old or os.path.exists(path)
        assert plan.count("disconnect") == 1
        t.close()


def test_with_retries_backs_off_then_succeeds():
    calls = []

    def flaky():
        calls.append(time.monotonic())
        if len(calls) < 3:
            raise DeviceTimeout("p", "c", 0.1)
        return "ok"

    assert with_retries(flaky, attempts=3, backoff_s=0.02) == "ok"
    assert calls[2] - calls[1] >= 0.04 > 0.0  # doubled backoff
    with pytest.raises(DeviceTimeout):
        with_retries(lambda: (_ for _ in ()).throw(DeviceTimeout("p", "c", 0.1)), attempts=2, backoff_s=0.0)


def test_with_retries_calls_before_retry_with_the_attempt_and_the_error_before_each_retry():
    errors = [DeviceTimeout("p", "c", 0.1), ProtocolError("garbled", port="p")]
    events: list[tuple] = []

    def flaky():
        events.append(("try",))
        if errors:
            raise errors.pop(0)
        return "ok"

    def hook(attempt, error):
        events.append(("hook", attempt, type(error).__name__))

    got = with_retries(flaky, attempts=4, backoff_s=0.0, retry_on=(DeviceTimeout, ProtocolError),
                       before_retry=hook)
    assert got == "ok"
    assert events == [("try",), ("hook", 2, "DeviceTimeout"), ("try",), ("hook", 3, "ProtocolError"), ("try",)]

    # no hook after the last try, and none when the first try succeeds
    events.clear()
    with pytest.raises(DeviceTimeout):
        with_retries(lambda: (_ for _ in ()).throw(DeviceTimeout("p", "c", 0.1)), attempts=2,
                     backoff_s=0.0, before_retry=hook)
    assert events == [("hook", 2, "DeviceTimeout")]
    events.clear()
    assert with_retries(lambda: 1, attempts=3, backoff_s=0.0, before_retry=hook) == 1 and events == []


def test_a_retry_on_error_raised_by_before_retry_fails_that_try():
    """The hook is part of the retry: its timeout uses up that try (fn is not called), and the
    next try's hook sees it; any other error from it is raised at once."""
    seen: list[tuple] = []
    calls = []

    def hook(attempt, error):
        seen.append((attempt, str(error)))
        if attempt == 2:
            raise DeviceTimeout("p", "(resync)", 0.1)

    def fn():
        calls.append(1)
        if len(calls) == 1:
            raise DeviceTimeout("p", "c", 0.1)
        return "ok"

    assert with_retries(fn, attempts=3, backoff_s=0.0, before_retry=hook) == "ok"
    assert len(calls) == 2 and [a for a, _ in seen] == [2, 3] and "(resync)" in seen[1][1]

    def bad_hook(attempt, error):
        raise ValueError("not retried")

    with pytest.raises(ValueError):
        with_retries(lambda: (_ for _ in ()).throw(DeviceTimeout("p", "c", 0.1)), attempts=3,
                     backoff_s=0.0, before_retry=bad_hook)


def test_vanished_pty_termios_error_reconnects_on_write_and_reset_input(echo, tmp_path):
    """On a pty whose master closed, flush() (tcdrain) and reset_input_buffer() (tcflush) raise
    termios.error, which is not an OSError: the transport must treat it as the port vanishing."""
    path = str(tmp_path / "ttyPSD")
    plan = FaultPlan()
    with DeviceServer(echo, faults=plan, link_path=path) as srv:
        t = Transport(srv.url, FAST, backoff_s=0.1)
        assert t.query_line(b"a\n", b"\n") == b"A"
        for k, action in enumerate((lambda: t.write(b""), t.reset_input), start=1):
            plan.trigger("disconnect", 0.15)
            t.write(b"x\n")  # crosses the link and unplugs it
            deadline = time.monotonic() + 2.0
            while plan.count("disconnect") < k and time.monotonic() < deadline:
                time.sleep(0.005)
            time.sleep(0.02)  # the server closes the master right after counting
            action()  # b"": no write(2), so only flush()'s tcdrain meets the dead pty
            assert t.reconnects == k
            assert t.query_line(b"c\n", b"\n") == b"C"
        t.close()


FLOOD = """
import socket
srv = socket.create_server(("127.0.0.1", 0))
print(srv.getsockname()[1], flush=True)
client, _ = srv.accept()
block = bytes(65536)
while True:
    client.sendall(block)
"""


def test_read_available_returns_while_a_device_streams_faster_than_it_is_read():
    """A device that never pauses (an emulator at 50x streaming samples over TCP) must not keep
    ``read_available`` looping (it did: a client of ``emulate --tcp --psd visnav`` at 50x hung for minutes):
    it returns with at most
    ``max_bytes`` and the caller's deadline rules."""
    import subprocess
    import sys

    flood = subprocess.Popen([sys.executable, "-c", FLOOD], stdout=subprocess.PIPE, text=True)
    try:
        port = int(flood.stdout.readline())
        with Transport(f"socket://127.0.0.1:{port}", FAST) as t:
            time.sleep(0.1)
            for _ in range(20):
                t0 = time.monotonic()
                got = t.read_available(max_bytes=4096)
                assert time.monotonic() - t0 < 1.0
                assert 0 < len(got) <= 4096
    finally:
        flood.kill()
        flood.wait(timeout=5)
        flood.stdout.close()
