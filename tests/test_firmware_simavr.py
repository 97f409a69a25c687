"""The real firmware, run in simavr (real time, USART0 on a pty), against the Python driver.

Needs gcc-avr, avr-libc, libsimavr-dev and libelf-dev (.ci/run installs them); skipped without.
"""

import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from softctl.hil import protocol as p
from softctl.hil.valves import ValveBoard

pytestmark = pytest.mark.realtime     # simavr runs the firmware on the wall clock

FIRMWARE = Path(__file__).resolve().parents[1] / "hil" / "firmware"


@pytest.fixture(scope="module")
def board_path(tmp_path_factory):
    if shutil.which("avr-gcc") is None or subprocess.run(
            ["pkg-config", "--exists", "simavr", "simavrparts"]).returncode != 0:
        pytest.skip("needs gcc-avr and libsimavr-dev")
    build = tmp_path_factory.mktemp("fw")
    subprocess.run(["make", "-C", str(FIRMWARE), f"BUILD={build}", "sim"], check=True,
                   capture_output=True)
    proc = subprocess.Popen([str(build / "run_firmware"), str(build / "firmware.elf")],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    path = ""
    while not path.startswith("/dev/"):       # simavr prints its own lines first
        path = proc.stdout.readline().strip()
        assert path or proc.poll() is None, "run_firmware exited"
    yield path
    proc.kill()
    proc.wait()


def test_the_firmware_handshakes_applies_and_echoes(board_path):
    board = ValveBoard(board_path, reset_wait=0.3, timeout=0.2)
    assert board.hello.version == (1, 1, 0) and board.hello.watchdog_ms == 250
    assert board.hello.limit == p.LIMIT_CEILING
    status = board.send([0.5, 0.0, 0.25, 1.0])
    # the 10-bit PWM applies s >> 6; the status echoes the set-points received
    assert np.allclose(status.setpoints, [0.5, 0.0, 0.25, 1.0], atol=1e-4) and status.faults == 0
    board.close(vent=False)


def test_the_firmware_rejects_a_bad_frame_and_counts_it(board_path):
    board = ValveBoard(board_path, reset_wait=0.1, timeout=0.2)
    before = board.status().rejected
    raw = bytearray(p.encode_frame(p.SETPOINTS, 9, p.pack_setpoints([1, 1, 1, 1])))
    raw[4] ^= 0x40
    board._port.write(bytes(raw))
    time.sleep(0.05)
    status = board.status()
    assert status.rejected == before + 1 and status.faults & p.FAULT_BAD_FRAME
    assert not np.allclose(status.setpoints, 1.0)
    board.close(vent=False)


def test_the_firmware_watchdog_and_vent(board_path):
    board = ValveBoard(board_path, reset_wait=0.1, timeout=0.2)
    board.send([0.7, 0, 0.3, 0])
    # no command for longer than 250 ms of the board's time. simavr may run slower than real
    # time on a loaded machine (so 1.5 s of wall time need not be 250 ms of the board's),
    # and any frame, a status request too, restarts the
    # board's count: so each try waits a longer silence than the last, 1.5 s to 12 s
    for silence in (1.5, 3.0, 6.0, 12.0):
        time.sleep(silence)
        status = board.status()
        if status.watchdog_vented:
            break
    assert status.watchdog_vented and np.all(status.setpoints == 0), status
    board.send([0.2, 0, 0, 0])
    status = board.vent()
    assert status.vented and np.all(status.setpoints == 0)
    board.close(vent=False)


def test_the_firmware_clamps_an_over_limit_setpoint_and_flags_it(board_path):
    board = ValveBoard(board_path, reset_wait=0.1, timeout=0.2)
    status = board.set_limit(0.5)
    assert not status.limit_refused and board.limit == pytest.approx(0.5, abs=1e-4)
    board._limit = p.LIMIT_CEILING          # the driver's own clamp off: the board's is tested
    status = board.send([0.9, 0.2, 0.0, 0.7])
    assert status.clamped
    assert np.allclose(status.setpoints, [0.5, 0.2, 0.0, 0.5], atol=1e-4)
    assert not board.send([0.4, 0.0, 0.0, 0.0]).clamped
    # a limit below one PWM step is refused by the board (the driver's check bypassed)
    frame = board._command(p.SET_LIMIT, (10).to_bytes(2, "little"), expect=p.STATUS_REPLY)
    assert p.unpack_status(frame.payload).limit_refused
    assert ValveBoard(board_path, reset_wait=0.1, timeout=0.2).hello.limit == round(0.5 * 65535)
    board.set_limit(1.0)
    board.close(vent=True)
