"""The rig's links: who may speak to the loop, authenticated datagrams, frame numbers that
cannot be weaponised, implausible positions, and the valve board's own set-point limit.

Everything on loopback: real UDP sockets, the real UdpTracker. The end-to-end runs (a forged
frame number, a streamer restart, a 200 mm glitch in a live run) are in tests/test_hil.py.
"""

import os
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softctl.hil import protocol as p
from softctl.hil.tracker import FrameOrder, UdpTracker, open_tracker, pack_datagram

# UDP on loopback read until 50 ms of quiet (_drain), the emulated board over TCP: a stalled
# reader would miss frames, so these run with the live runs, not at SCHED_IDLE (tests/conftest.py)
pytestmark = pytest.mark.realtime


def _socket():
    import socket
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _drain(tracker, seconds=0.05):
    """Read until nothing has come for ``seconds``; the valid samples read."""
    got, quiet_since = [], time.monotonic()
    while time.monotonic() - quiet_since < seconds:
        sample = tracker.read()
        if sample.is_frame:
            got.append(sample)
            quiet_since = time.monotonic()
        else:
            tracker.wait(0.005)
    return got


def _send_all(sock, to, datagrams, tracker):
    """Send in batches, reading between them, so that the kernel's buffer never drops one."""
    got = []
    for i in range(0, len(datagrams), 200):
        for d in datagrams[i:i + 200]:
            sock.sendto(d, to)
        got += _drain(tracker, 0.01)
    return got + _drain(tracker)


def test_only_the_configured_sender_is_heard():
    tracker_socket, intruder = _socket(), _socket()
    tracker = UdpTracker("127.0.0.1", 0, senders=[f"127.0.0.1:{tracker_socket.getsockname()[1]}"])
    forged = [pack_datagram(k, float(k), 500.0, 500.0) for k in range(1, 10_001)]
    got = _send_all(intruder, tracker.address, forged, tracker)
    assert got == [] and tracker.rejected["sender"] == 10_000 and tracker.n_frames == 0
    tracker_socket.sendto(pack_datagram(1, 0.0, 1.0, 2.0), tracker.address)
    got = _drain(tracker)
    assert [s.position.tolist() for s in got] == [[1.0, 2.0]]


def test_all_interfaces_without_from_is_refused_with_the_option_named():
    with pytest.raises(ValueError, match=r"from=ADDR\[:PORT\]"):
        open_tracker("udp://0.0.0.0:0")
    with pytest.raises(ValueError, match="from="):
        UdpTracker("", 0)                                      # "" is every interface too
    open_tracker("udp://0.0.0.0:0?from=127.0.0.1").close()     # a sender named: fine
    open_tracker("udp://127.0.0.1:0").close()                  # loopback: only local processes


KEY = "a test key of thirty-two bytes!!"


def test_with_a_key_no_tampered_datagram_is_accepted(monkeypatch):
    monkeypatch.setenv("SOFTCTL_TEST_TRACKER_KEY", KEY)
    tracker = open_tracker("udp://127.0.0.1:0?key_env=SOFTCTL_TEST_TRACKER_KEY")
    sender = _socket()
    rng = np.random.default_rng(0)
    tampered = []
    for k in range(1, 10_001):
        good = pack_datagram(k, float(k), 3.0, 4.0, key=KEY.encode())
        kind = k % 4
        if kind == 0:                               # one bit flipped anywhere
            raw = bytearray(good)
            i = int(rng.integers(0, len(raw) * 8))
            raw[i // 8] ^= 1 << (i % 8)
            tampered.append(bytes(raw))
        elif kind == 1:                             # signed with another key
            tampered.append(pack_datagram(k, float(k), 3.0, 4.0, key=b"another key, also 32 bytes long!"))
        elif kind == 2:                             # no tag: v1
            tampered.append(pack_datagram(k, float(k), 3.0, 4.0))
        else:                                       # a v2 datagram cut short or with a forged tag
            tampered.append(good[:-1] if k % 8 == 3 else good[:-16] + bytes(16))
    got = _send_all(sender, tracker.address, tampered, tracker)
    assert got == [] and sum(tracker.rejected.values()) == 10_000
    assert tracker.rejected["tag"] > 0 and tracker.rejected["unauthenticated"] > 0
    sender.sendto(pack_datagram(10_001, 0.0, 3.0, 4.0, key=KEY.encode()), tracker.address)
    assert [s.frame for s in _drain(tracker)] == [10_001]


def test_a_key_must_be_set_and_long_enough(monkeypatch):
    monkeypatch.delenv("SOFTCTL_NO_SUCH_KEY", raising=False)
    with pytest.raises(ValueError, match="not set"):
        open_tracker("udp://127.0.0.1:0?key_env=SOFTCTL_NO_SUCH_KEY")
    monkeypatch.setenv("SOFTCTL_SHORT_KEY", "short")
    with pytest.raises(ValueError, match="at least 16 bytes"):
        open_tracker("udp://127.0.0.1:0?key_env=SOFTCTL_SHORT_KEY")


# -- the frame-number rule ---------------------------------------------------------------
def stream(order, first, n, rate=100.0, t0=0.0):
    """Feed ``n`` consecutive frames from ``first`` at ``rate``; the verdicts."""
    return [order.check((first + i) % 2**32, t0 + i / rate) for i in range(n)]


def test_frame_numbers_wrap_at_two_to_the_32():
    order = FrameOrder()
    assert all(ok for ok, _ in stream(order, 2**32 - 50, 100))
    assert order.last == 49 and order.n_restarts == 0


@settings(max_examples=200, deadline=None)
@given(start=st.integers(0, 2**32 - 1), ahead=st.integers(2_000, 2**31 - 1))
def test_a_far_jump_is_refused_and_never_becomes_the_reference(start, ahead):
    order = FrameOrder()
    stream(order, start, 50)
    last, now = order.last, 0.5
    ok, reason = order.check((last + ahead) % 2**32, now)        # > 10 s of frames at 100 Hz ahead
    assert not ok and reason == "jump" and order.last == last
    assert order.check((last + 1) % 2**32, now + 0.01) == (True, "")   # the stream goes on at once


@settings(max_examples=200, deadline=None)
@given(start=st.integers(0, 2**32 - 1), back=st.integers(0, 2**31))
def test_a_replayed_or_older_frame_is_refused_while_the_stream_lives(start, back):
    order = FrameOrder()
    stream(order, start, 50)
    last = order.last
    ok, reason = order.check((last - back) % 2**32, 0.5)
    assert not ok and reason == "out of order" and order.last == last
    assert order.check((last + 1) % 2**32, 0.51)[0]


def test_the_frame_two_to_the_32_minus_one_does_not_stop_the_stream():
    order = FrameOrder()
    stream(order, 1, 100)
    assert order.check(2**32 - 1, 1.0) == (False, "out of order")
    assert all(ok for ok, _ in stream(order, 101, 100, t0=1.0))


def test_a_restarted_streamer_is_a_new_stream_after_one_frame():
    order = FrameOrder()
    stream(order, 1, 500)                          # frames 1..500, 5 s
    verdicts = stream(order, 0, 5, t0=5.0)         # the streamer restarts at 0, without a pause
    assert verdicts[0] == (False, "out of order") and verdicts[1] == (True, "restart")
    assert all(v == (True, "") for v in verdicts[2:]) and order.n_restarts == 1


def test_after_a_silence_any_frame_begins_a_new_stream():
    order = FrameOrder()
    stream(order, 1000, 10)
    assert order.check(3, 10.0) == (True, "restart")


def test_the_tracker_reports_a_restart_with_its_first_frame():
    sender = _socket()
    tracker = UdpTracker("127.0.0.1", 0)
    for k in list(range(1, 51)) + [0, 1, 2]:
        sender.sendto(pack_datagram(k, 0.0, 1.0, 1.0), tracker.address)
        time.sleep(0.002)
    got = _drain(tracker)
    events = [s.event for s in got if s.event]
    assert len(events) == 1 and "new stream at frame 1" in events[0]
    assert tracker.n_restarts == 1 and tracker.rejected["out of order"] == 1


# -- plausibility ------------------------------------------------------------------------
def test_the_default_speed_limit_is_twice_the_manipulators_top_speed():
    """MAX_SPEED_MM_S against the model: full-range action steps, each robot, the default
    (rig) reading at 100 Hz; the fastest tip speed seen is about half the limit."""
    from softctl.hil.rig import MAX_SPEED_MM_S
    from softctl.models import PneumaticManipulator
    fastest = 0.0
    for robot in (1, 2, 3):
        plant = PneumaticManipulator(robot, dt=0.01, seed=0, noise_std=0.0, pressure_noise=0.0)
        s = plant.reset(seed=0)
        for a in ([1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [-1, -1], [1, -1], [0, 0]):
            for _ in range(60):
                s_next = plant.step(np.array(a, float))
                fastest = max(fastest, float(np.linalg.norm(s_next - s)) / plant.dt)
                s = s_next
    assert 0.4 * MAX_SPEED_MM_S < fastest <= 0.5 * MAX_SPEED_MM_S, fastest


# -- the valve board's own limit (the emulator, over TCP; the C and simavr checks are in
# tests/test_firmware*.py) --------------------------------------------------------------
def test_the_emulated_board_clamps_flags_and_range_checks_its_limit():
    from softctl.hil.emulator import RigEmulator
    from softctl.hil.valves import ValveBoard
    emulator = RigEmulator("tcp://127.0.0.1:0", f"udp://127.0.0.1:{_socket().getsockname()[1]}",
                           preset="smooth", setpoint_ceiling=52428).start()
    try:
        board = ValveBoard(emulator.serial_address)
        assert board.hello.version == (1, 1, 0) and board.limit == pytest.approx(0.8, abs=1e-4)
        board._limit = p.LIMIT_CEILING                  # the driver's own clamp off: the board's is tested
        status = board.send([1.0, 0.0, 0.5, 0.0])
        assert status.clamped and np.allclose(emulator.setpoints, [0.8, 0.0, 0.5, 0.0], atol=2e-3)
        with pytest.raises(ValueError, match="refused"):
            board.set_limit(0.9)                        # above the build's ceiling
        with pytest.raises(ValueError, match="minimum"):
            board.set_limit(1e-4)                       # refused by the driver, nothing sent
        board.set_limit(0.3)
        assert emulator.setpoints.max() <= 0.3 + 1e-3  # a lower limit applies at once
        status = board.send([0.2, 0.0, 0.0, 0.0])
        assert not status.clamped
        status = board.send([0.6, 0.0, 0.0, 0.0])        # the driver clamps too (defence in depth)
        assert status.setpoints.max() <= 0.3 + 1e-4 and board.n_clamped >= 2
        board.close()
    finally:
        emulator.stop()


def test_nothing_softctl_reads_back_is_a_pickle():
    """Result, case, controller and calibration files are JSON (or .npz without objects)."""
    import subprocess
    root = os.path.join(os.path.dirname(__file__), "..")
    found = subprocess.run(["grep", "-rnE", r"pickle\.load|allow_pickle=True|joblib\.load|torch\.load",
                            "softctl", "models", "solvers", "hil"], cwd=root, capture_output=True, text=True)
    assert found.stdout == "", found.stdout


def test_the_sender_example_signs_what_the_loop_accepts(monkeypatch):
    import subprocess
    import sys
    monkeypatch.setenv("SOFTCTL_TEST_TRACKER_KEY", KEY)
    tracker = open_tracker("udp://127.0.0.1:0?key_env=SOFTCTL_TEST_TRACKER_KEY")
    example = os.path.join(os.path.dirname(__file__), "..", "examples", "tracker_sender.py")
    lines = "".join(f"{k}.0,{-k}.0\n" for k in range(20)) + "nan,nan\n"
    subprocess.run([sys.executable, example, "--to", f"127.0.0.1:{tracker.address[1]}",
                    "--key-env", "SOFTCTL_TEST_TRACKER_KEY"], input=lines, text=True, check=True)
    got = _drain(tracker, 0.2)
    assert got and got[-1].frame == 21          # a read gives the newest frame since the last
    assert tracker.n_frames == 21 and sum(tracker.rejected.values()) == 0
    assert got[-1].reason == "occluded"
