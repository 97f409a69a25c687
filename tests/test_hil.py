"""The HIL path end to end: the rig emulator (a subprocess, over TCP and UDP on loopback), the
serial driver, the tracker, RigPlant, the log, and `softctl hil run` / `softctl replay`."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

import softctl
from softctl.experiment import make_controller
from softctl.hil import protocol as p
from softctl.hil.log import read_log
from softctl.hil.valves import ValveBoard, ValveBoardError
from softctl.models import PneumaticManipulator


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Emulator:
    """`softctl hil emulate` in a subprocess; ``serial`` is its socket:// address."""

    def __init__(self, *args):
        self.tracker_port = free_udp_port()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "softctl.cli", "hil", "emulate", "--serial", "tcp://127.0.0.1:0",
             "--tracker", f"udp://127.0.0.1:{self.tracker_port}", *args],
            stdout=subprocess.PIPE, text=True)
        self.serial = self.proc.stdout.readline().split()[-1]
        self.proc.stdout.readline()
        self.tracker = f"udp://127.0.0.1:{self.tracker_port}"

    def stop(self) -> dict:
        self.proc.send_signal(signal.SIGTERM)
        out, _ = self.proc.communicate(timeout=10)
        return json.loads(out.strip().splitlines()[-1])


@pytest.fixture
def emulator(request):
    emulators = []

    def start(*args):
        emulators.append(Emulator(*args))
        return emulators[-1]

    yield start
    for e in emulators:
        if e.proc.poll() is None:
            e.proc.kill()


# The emulated rig runs this many times faster than real time. A stall of the
# (shared, noisy) machine is stretched by the same factor in plant time, so
# the tracking comparison uses a small one.
FAST, TRACKING = "5", "2"


def hil_run(emu, out, *extra, wait=True, time_scale=FAST):
    cmd = [sys.executable, "-m", "softctl.cli", "hil", "run", "--serial", emu.serial, "--tracker",
           emu.tracker, "--controller", "adapj", "--task", "spiral", "--rate", "10", "--time-scale", time_scale,
           "--settle", "0.2", "--out", str(out), "--no-progress", *extra]
    if wait:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def test_adapj_on_the_emulated_rig_tracks_like_the_simulation(emulator, tmp_path):
    emu = emulator("--time-scale", TRACKING)     # 10 Hz of plant time = 20 Hz of wall clock
    done = hil_run(emu, tmp_path, time_scale=TRACKING)
    assert done.returncode == 0, done.stderr
    hil = json.loads((tmp_path / "result.json").read_text())
    timing = json.loads((tmp_path / "timing.json").read_text())
    plant = PneumaticManipulator(dt=0.1)       # the same scenario in pure simulation
    sim = softctl.run(plant, make_controller("adapj", plant), softctl.tasks.spiral())
    assert hil["mae_mm"] <= 1.3 * sim.mae, (hil["mae_mm"], sim.mae, timing)
    assert timing["steps"] == 100 + 600   # babbling, then the 60 s spiral at 10 Hz
    for name in ("tracking.png", "log.jsonl", "result.npz"):
        assert (tmp_path / name).exists()


def test_corrupted_frames_are_rejected_counted_and_the_loop_goes_on(emulator):
    emu = emulator("--corrupt", "0.2")
    board = ValveBoard(emu.serial, timeout=0.05, retries=4)
    for i in range(60):
        status = board.send([0.1 * (i % 5), 0, 0, 0.2])
    assert board.n_rejected > 0 and board.n_retries >= board.n_rejected
    assert np.allclose(status.setpoints, [0.4, 0, 0, 0.2], atol=1e-3)
    # a corrupted command is rejected by the board, counted, and flagged in its next reply
    raw = bytearray(p.encode_frame(p.SETPOINTS, 77, p.pack_setpoints([1, 1, 1, 1])))
    raw[3] ^= 0x21
    board._port.write(bytes(raw))
    time.sleep(0.05)
    emu_state = emu.stop()
    assert emu_state["rejected"] >= 1 and emu_state["corrupted"] > 0
    assert emu_state["setpoints"] != [1, 1, 1, 1]


def test_the_watchdog_vents_when_commands_stop(emulator):
    emu = emulator()
    board = ValveBoard(emu.serial)
    assert board.hello.watchdog_ms == 250
    status = board.send([0.6, 0, 0.3, 0])
    assert status.setpoints[0] > 0.59 and not status.watchdog_vented
    time.sleep(0.45)
    status = board.status()
    assert status.watchdog_vented and np.all(status.setpoints == 0)
    assert not board.send([0.2, 0, 0, 0]).watchdog_vented      # a command clears it
    state = emu.stop()
    assert state["watchdog_vents"] == 1


def test_a_vanished_port_raises_a_clear_error(emulator):
    emu = emulator()
    board = ValveBoard(emu.serial, timeout=0.05, retries=1)
    board.send([0.1, 0, 0, 0])
    emu.proc.kill()
    emu.proc.wait()
    with pytest.raises(ValveBoardError, match="vanished|no valid reply"):
        for _ in range(5):
            board.send([0.1, 0, 0, 0])


def test_tracker_dropouts_are_counted_and_the_run_finishes(emulator, tmp_path):
    # one tracker frame per control period, 5 % of them dropped
    emu = emulator("--time-scale", FAST, "--tracker-rate", "10", "--tracker-drop", "0.05")
    done = hil_run(emu, tmp_path)
    assert done.returncode == 0, done.stderr
    timing = json.loads((tmp_path / "timing.json").read_text())
    assert 0.01 * timing["steps"] < timing["tracker_dropouts"] < 0.15 * timing["steps"]
    result = softctl.Result.load(tmp_path)
    assert np.isfinite(result.parameters).all()
    assert np.isnan(result.s).any(axis=1).sum() == timing["tracker_dropouts"] - _babble_dropouts(tmp_path)


def _babble_dropouts(out):
    log = read_log(out / "log.jsonl")
    steps = len(log["samples"])
    run_steps = softctl.Result.load(out).a.shape[0]
    return sum(1 for s in log["samples"][: steps - run_steps] if not s["valid"])


def wait_for_samples(log, n, proc, timeout=60):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if log.exists() and log.read_text().count('"kind":"sample"') >= n:
            return
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.05)
    raise AssertionError("the run produced no samples")


def test_sigkill_leaves_a_log_readable_to_its_last_sample(emulator, tmp_path):
    emu = emulator("--time-scale", FAST)
    proc = hil_run(emu, tmp_path, wait=False)
    wait_for_samples(tmp_path / "log.jsonl", 150, proc)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    log = read_log(tmp_path / "log.jsonl")
    assert log["summary"] is None and len(log["samples"]) >= 150
    assert [s["t"] for s in log["samples"][:5]] == [0, 1, 2, 3, 4]
    replay = subprocess.run([sys.executable, "-m", "softctl.cli", "replay", str(tmp_path / "log.jsonl")],
                            capture_output=True, text=True)
    assert replay.returncode == 0 and "cut short" in replay.stdout


def test_sigint_vents_the_chambers(emulator, tmp_path):
    emu = emulator("--time-scale", FAST)
    proc = hil_run(emu, tmp_path, wait=False)
    wait_for_samples(tmp_path / "log.jsonl", 150, proc)
    os.killpg(proc.pid, signal.SIGINT)
    proc.wait(timeout=20)
    state = emu.stop()
    assert state["vent_commands"] >= 1 and state["setpoints"] == [0, 0, 0, 0]
    log = read_log(tmp_path / "log.jsonl")
    assert log["summary"] is not None and log["summary"]["steps"] >= 150


class FakeValves:
    """Records what RigPlant sends (the serial path itself is tested against the emulator above)."""

    def __init__(self):
        self.sent, self.vented = [], 0

    def send(self, setpoints):
        self.sent.append(np.array(setpoints))
        return p.Status(np.array(setpoints), 0, 0)

    def close(self, vent=True):
        self.vented += 1


class FakeTracker:
    def __init__(self, positions):
        self.positions, self.i = positions, 0

    def read(self):
        from softctl.hil.tracker import TrackerSample
        pos = self.positions[min(self.i, len(self.positions) - 1)]
        self.i += 1
        return TrackerSample(np.array(pos, float), float(self.i), self.i, bool(np.isfinite(pos).all()),
                             "" if np.isfinite(pos).all() else "occluded")


def test_rig_slew_limit_bounds_and_babbling_records_applied_actions():
    from softctl.hil.rig import RigPlant
    valves = FakeValves()
    rig = RigPlant(valves, FakeTracker([[0.0, 0.0]] * 100), dt=0.005, slew_limit=0.3, settle=0.0)
    data = softctl.babble(rig, 20, seed=3)
    assert np.abs(np.diff(np.vstack([[0, 0], data.a]), axis=0)).max() <= 0.3 + 1e-12
    assert np.allclose(valves.sent[-1], [max(0, data.a[-1, 0]), max(0, -data.a[-1, 0]),
                                         max(0, data.a[-1, 1]), max(0, -data.a[-1, 1])])
    with pytest.raises(ValueError):
        rig.step([1.5, 0.0])
    rig.close()
    assert valves.vented == 1


def test_rig_stops_and_vents_on_leaving_the_workspace_or_losing_the_tracker():
    from softctl.hil.rig import RigPlant, RigSafetyStop
    valves = FakeValves()
    rig = RigPlant(valves, FakeTracker([[0, 0], [10, 0], [80, 0]]), dt=0.005, settle=0.0)
    rig.reset()
    assert rig.step([0.1, 0]).tolist() == [10, 0]
    with pytest.raises(RigSafetyStop, match="workspace"):
        rig.step([0.1, 0])
    assert valves.vented == 1
    valves = FakeValves()
    lost = [[0, 0]] + [[np.nan, np.nan]] * 10
    rig = RigPlant(valves, FakeTracker(lost), dt=0.005, settle=0.0, max_dropouts=3)
    rig.reset()
    for _ in range(3):
        assert np.isnan(rig.step([0, 0])).all()
    with pytest.raises(RigSafetyStop, match="dropouts"):
        rig.step([0, 0])
    assert valves.vented == 1 and rig.timing()["tracker_dropouts"] == 4
