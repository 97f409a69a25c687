"""The HIL path end to end: the rig emulator (a subprocess, over TCP and UDP on loopback), the
serial driver, the tracker, RigPlant, the log, and `softctl hil run` / `softctl replay`."""

import functools
import json
import math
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

pytestmark = pytest.mark.realtime     # live runs against the emulator, on the wall clock


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# The emulated manipulator's reading. These tests are about timing, and compare the rig loop
# with a pure simulation of the same plant: the smooth reading, without the default one's
# pressure fluctuations, keeps that comparison about the timing alone.
PRESET = "smooth"


class Emulator:
    """`softctl hil emulate` in a subprocess; ``serial`` is its socket:// address."""

    def __init__(self, *args):
        self.tracker_port = free_udp_port()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "softctl.cli", "hil", "emulate", "--serial", "tcp://127.0.0.1:0",
             "--tracker", f"udp://127.0.0.1:{self.tracker_port}", "--preset", PRESET, *args],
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


def hil_run(emu, out, *extra, wait=True, time_scale=FAST, rate=10):
    cmd = [sys.executable, "-m", "softctl.cli", "hil", "run", "--serial", emu.serial, "--tracker",
           emu.tracker, "--controller", "adapj", "--task", "spiral", "--rate", str(rate),
           "--time-scale", time_scale, "--settle", "0.2", "--out", str(out), "--no-progress",
           "--tuned-for", f"pneumatic:{PRESET}", *extra]
    if wait:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    # SIGINT at its default in the child, as a terminal's session has it: a suite started in the
    # background (`cmd &` in a script) hands its children SIGINT ignored, and Python then raises
    # no KeyboardInterrupt, so the signal tests would test nothing
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


class VentedManipulator:
    """The simulated manipulator as the rig behaves between babbling and the run: ``reset``
    after the first vents for ``settle`` s and keeps the state (a real manipulator cannot be
    put back to its initial state: its hysteresis remembers the babbling)."""

    state_dim = action_dim = 2
    name, preset = "pneumatic", PRESET   # initialised as `hil run --tuned-for pneumatic:smooth` is

    def __init__(self, dt, settle, lost=(), noise_seed=0):
        self.plant = PneumaticManipulator(dt=dt, seed=noise_seed, preset=PRESET)
        self.dt, self.settle, self.started = dt, settle, False
        self.lost, self.steps = list(lost), 0

    def reset(self, seed=None):
        if not self.started:            # the tracker noise is the constructor's (noise_seed)
            self.started = True
            return self.plant.reset()
        for _ in range(max(1, round(self.settle / self.dt))):
            s = self.plant.step(np.zeros(2))
        return s

    def step(self, a):
        s = self.plant.step(a)
        lost = self.steps < len(self.lost) and self.lost[self.steps]
        self.steps += 1
        return np.full(2, np.nan) if lost else s


# How many draws of the tracker noise the simulated reference averages over (below).
REALIZATIONS = 32


def simulated_mae(rate, settle, samples=None, realizations=REALIZATIONS):
    """The same scenario in pure simulation, its expected MAE: babble, vent, run the spiral,
    averaged over ``realizations`` draws of the tracker noise; with a rig run's log ``samples``,
    the same measurements lost at the same steps (babbling's, then the run's).

    Averaged so: at 10 Hz AdapJ's MAE alone spreads widely over noise draws (300 of them:
    mean 0.445 mm, sd 0.062, 0.298-0.577; 5 above 1.25x the mean, none above 1.3x). A live
    run is one more draw, its noise drawn in real time; held to 1.3x one other draw, a faithful
    run fails by the reference's luck (a CI run: 0.566 against one draw of 0.424, 1.33x). Held to
    1.3x the mean, none of the 300 draws would fail, and a stale frame taken for the response
    (1.37x at the mildest in issue 10's table) still does.

    Paired on the lost steps so: which steps lose their measurement moves AdapJ's MAE by more
    than the loop's timing does. With 5 % of frames dropped, a simulation drawing its own 5 %
    scored 0.849 mm while the rig runs scored 1.03-1.36 mm, their own drops' luck (a CI run
    failed the 1.5x bound so, with no other dropout in it)."""
    lost = tuple(not s["valid"] for s in samples) if samples is not None else None
    return _mean_simulated_mae(rate, settle, lost, realizations)


@functools.lru_cache(maxsize=None)
def _mean_simulated_mae(rate, settle, lost, realizations):
    """simulated_mae's (about 1.3 s for 32 draws at 10 Hz), once per pattern of lost steps:
    half of the rate test's runs lose none."""
    maes = []
    for k in range(realizations):
        plant = VentedManipulator(1 / rate, settle, lost or (), noise_seed=1000 + k)
        task = softctl.tasks.spiral(dt=1 / rate)
        maes.append(softctl.run(plant, make_controller("adapj", plant), task).mae)
        assert lost is None or plant.steps == len(lost), (plant.steps, len(lost))   # step for step
    return float(np.mean(maes))


# The tracker's own clock, as the emulator stamps its datagrams: far off the loop's and drifting,
# so that a loop that timed frames by the sender's stamps would fail.
CLOCK = ("--tracker-clock-offset", "1000", "--tracker-clock-drift-ppm", "50")
SETTLE = "0.5"


def check_fresh(out, offset=1000.0, drift=50e-6):
    """From the log: every measurement was captured (by the emulator's own stamp) after its
    action was sent. Returns the log's samples."""
    samples = read_log(out / "log.jsonl")["samples"]
    valid = [s for s in samples if s["valid"]]
    assert len(valid) > 0.9 * len(samples)
    early = [(s["t"], (s["tracker_time"] - offset) / (1 + drift) - s["sent_time"]) for s in valid
             if (s["tracker_time"] - offset) / (1 + drift) < s["sent_time"]]
    assert not early, f"{out.name}: {len(early)} measurements captured before their action was sent: {early[:5]}"
    assert all(s["delay_ms"] >= 0 and s["age_ms"] >= 0 for s in valid)
    return samples


def test_every_tracker_rate_and_phase_gives_fresh_measurements_and_tracks_like_the_simulation(tmp_path):
    """AdapJ on the spiral with the default `hil run` options (pacing auto): loop at 10 Hz with
    trackers at 10, 15, 30 and 100 Hz, each at 3 seeded phases; loops at 8 and 15 Hz with a 100 Hz
    tracker; a 10 Hz tracker losing 5 % of its frames; a 10 Hz tracker 30 ms late (reported).
    A run over its bound runs once more at its phase with another noise draw (below)."""
    from concurrent.futures import ThreadPoolExecutor

    # 3 phases a tracker rate: four rounds of four runs, which keeps the suite's longest test
    # within the suite's budget (docs/performance.md has its time)
    scenarios = [(10, tracker, seed, ()) for tracker in (10, 15, 30, 100) for seed in (1, 2, 3)]
    scenarios += [(8, 100, 1, ()), (15, 100, 1, ()), (10, 10, 5, ("--tracker-drop", "0.05")),
                  (10, 10, 6, ("--tracker-latency-ms", "30"))]

    def one(case, noise_seed=None):
        rate, tracker, seed, faults = case
        out = tmp_path / f"r{rate}-t{tracker}-s{seed}{'-f' if faults else ''}{'-n' if noise_seed else ''}"
        noise = () if noise_seed is None else ("--noise-seed", str(noise_seed))
        emu = Emulator("--time-scale", TRACKING, "--tracker-rate", str(tracker), "--seed", str(seed),
                       "--realtime", *CLOCK, *faults, *noise)
        if "--tracker-latency-ms" in faults:     # the loop is told the tracker's latency (wall ms)
            latency = float(faults[faults.index("--tracker-latency-ms") + 1]) / float(TRACKING)
            emu.tracker += f"?latency_ms={latency:g}"
        try:
            done = hil_run(emu, out, "--settle", SETTLE, rate=rate, time_scale=TRACKING)
        finally:
            emu.stop()
        assert done.returncode == 0, (case, done.stderr)
        samples = check_fresh(out)
        timing = json.loads((out / "timing.json").read_text())
        return case, json.loads((out / "result.json").read_text())["mae_mm"], samples, timing

    def reference(run):         # after the live runs: their loops do not share the CPU with it
        case, mae, samples, timing = run
        return case, mae, simulated_mae(case[0], float(SETTLE) * float(TRACKING), samples), timing, len(samples)

    def limit(case):            # 30 ms late: reported, not bounded
        faults = case[3]
        return math.inf if "--tracker-latency-ms" in faults else 1.5 if "--tracker-drop" in faults else 1.3

    def line(case, mae, sim, t, _steps):
        return (f"loop {case[0]:>2} Hz tracker {case[1]:>3} Hz seed {case[2]} {' '.join(case[3]):<24} "
                f"rig {mae:.3f} sim {sim:.3f} ({mae / sim:.2f}x) pacing {t['pacing']} "
                f"dropouts {t['tracker_dropouts_by_reason']} age p99 {t['age_ms_p99']:.2f} ms")

    # 4 at once: 4 rounds of about 45 s, then the references (about 30 s). Each emulator and
    # loop pair takes about a tenth of a core on a fast machine, and more on a slow one, where
    # the test's own load shows: on a 2-core VM running at 1.6x its usual times, 7 at once
    # put 5-8 of the 18 bounded runs over 1.3x on their first run and failed a CI run (actions
    # later in their periods: measurement age p99 4-11 ms against 2-3 ms idle; the same with
    # the code before and after the change at hand). (Against one noise draw each, 7 at once
    # spread the rig/simulation ratios to 0.77-1.23x, 4 at once to 0.80-1.15x; against the mean
    # of 32 draws, 7 at once gave 0.87-1.17x on an unloaded machine.)
    with ThreadPoolExecutor(4) as pool:
        results = [reference(run) for run in list(pool.map(one, scenarios))]
        # A run over its bound runs once more at the same phase with an independent draw of the
        # tracker noise (--noise-seed), and the case passes only if that run is within it. One
        # run is one draw of a wide spread, whatever the loop does: AdapJ's error is set by the
        # initial model it fits on 100 noisy babbling samples (from the model a rig run fitted,
        # the simulated spiral's error spread 1-7 % over noise draws; from its own fits, 8-14 %).
        # In four runs of this test (one of them CI's) the 72 runs of the 1.3x cases were
        # 0.74-1.37x the mean: one over 1.3x, that CI run's failure; the 5 %-drop case was 1.21,
        # 1.24, 1.38 and 1.44x (bound 1.5), and 0.84x in a fifth. A loop at fault (a stale
        # frame taken for the response, a stall it does not catch) is at fault at that phase
        # in both runs; check_fresh holds for every run, the second included.
        over = [r for r in results if r[1] > limit(r[0]) * r[2]]
        again = {r[0]: reference(run) for r, run in
                 zip(over, pool.map(lambda r: one(r[0], noise_seed=1000 + r[0][2]), over))}
    rows = []
    for r in results:
        rows.append(line(*r))
        if r[0] in again:
            rows.append(f"  again with --noise-seed {1000 + r[0][2]}:\n" + line(*again[r[0]]))
    table = "\n".join(rows)
    print("\n" + table)
    for case, mae, sim, timing, steps in results:
        rate, tracker = case[0], case[1]
        assert steps == 100 + round(60 * rate), table        # babbling, then the 60 s spiral
        assert timing["pacing"] == ("tracker" if tracker % rate == 0 else "clock"), table
        if case in again:
            _, mae, sim, timing, steps = again[case]
            assert steps == 100 + round(60 * rate), table
        assert mae <= limit(case) * sim, table


def test_a_forged_frame_number_a_streamer_restart_and_a_glitch_neither_stop_nor_steer_the_run(tmp_path):
    """Four live runs at once (10 Hz loop, 10 Hz tracker): clean; one datagram with frame 2^32 - 1
    sent mid-run from a second socket; the streamer restarting its frame numbers mid-run; one
    frame displaced by 200 mm mid-run (issue 15)."""
    from concurrent.futures import ThreadPoolExecutor

    mid = "50"          # plant s: inside the run (babbling ends near 20 s, the run near 80 s)
    scenarios = {"clean": (), "forged": (), "restart": ("--tracker-restart-at", mid),
                 "glitch": ("--tracker-glitch", f"{mid},200")}

    def one(name, noise=()):
        out = tmp_path / (name + ("-again" if noise else ""))
        emu = Emulator("--time-scale", TRACKING, "--tracker-rate", "10", "--seed", "1", "--realtime",
                       *scenarios[name], *noise)
        try:
            proc = hil_run(emu, out, "--settle", SETTLE, time_scale=TRACKING, wait=False)
            if name == "forged":
                wait_for_samples(out / "log.jsonl", 100 + 300, proc, timeout=120)
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    from softctl.hil.tracker import pack_datagram
                    s.sendto(pack_datagram(2**32 - 1, 0.0, 0.0, 0.0), ("127.0.0.1", emu.tracker_port))
            _, err = proc.communicate(timeout=240)
        finally:
            emu.stop()
        assert proc.returncode == 0, (name, err)
        return name, softctl.Result.load(out), json.loads((out / "timing.json").read_text()), read_log(out / "log.jsonl")

    # Each run is held to 1.3x the same scenario in pure simulation (issue 10's bound), with
    # the same measurements lost, its mean over noise draws (simulated_mae), not to the clean
    # run: two live runs of one scenario are two noise draws; one clean run at 0.32 mm and a
    # forged one at 0.44 were seen. A run over 1.3x runs once more with an independent noise
    # draw (--noise-seed), and that run is the one every assertion below is about (the rate
    # test above says why).
    settle = float(SETTLE) * float(TRACKING)
    with ThreadPoolExecutor(4) as pool:
        runs = {name: (result, timing, log) for name, result, timing, log in pool.map(one, scenarios)}
        reference = {name: simulated_mae(10, settle, log["samples"]) for name, (_, _, log) in runs.items()}
        over = [name for name, (result, _, _) in runs.items() if result.mae > 1.3 * reference[name]]
        for name, result, timing, log in pool.map(lambda n: one(n, ("--noise-seed", "1001")), over):
            print(f"{name}: {runs[name][0].mae:.3f} mm against {reference[name]:.3f}: run again")
            runs[name] = (result, timing, log)
            reference[name] = simulated_mae(10, settle, log["samples"])
    report = {k: (round(r.mae, 3), round(reference[k], 3), t["tracker_dropouts_by_reason"],
                  t["tracker_rejected_datagrams"]) for k, (r, t, _) in runs.items()}
    print(report)
    assert runs["clean"][0].mae <= 1.3 * reference["clean"], report
    # the forged frame number: refused and counted, never a measurement, the run unchanged
    result, timing, log = runs["forged"]
    assert timing["tracker_rejected_datagrams"].get("out of order", 0) >= 1, report
    assert all(r["frame"] != 2**32 - 1 for r in log["samples"]), report
    assert result.mae <= 1.3 * reference["forged"], report
    # the restart: a new stream, logged, at most 2 dropouts around it
    result, timing, log = runs["restart"]
    events = log["events"]
    assert len(events) == 1 and "new stream" in events[0]["event"], report
    # (a "late" dropout is the loaded machine's stall, not the restart's: not counted here)
    lost = sum(n for reason, n in timing["tracker_dropouts_by_reason"].items() if reason != "late")
    assert timing["tracker_restarts"] == 1 and lost <= 2, report
    assert result.mae <= 1.3 * reference["restart"], report
    # the 200 mm glitch: one implausible dropout, in the run, and no parameter moved by it
    result, timing, log = runs["glitch"]
    assert timing["tracker_dropouts_by_reason"].get("implausible") == 1, report
    run_samples = log["samples"][len(log["samples"]) - result.a.shape[0]:]
    k = [i for i, r in enumerate(run_samples) if r["reason"] == "implausible"]
    assert len(k) == 1 and np.isnan(result.s[k[0] + 1]).all(), report
    assert k[0] + 2 < len(result.parameters)
    assert np.array_equal(result.parameters[k[0] + 2], result.parameters[k[0] + 1])
    assert result.mae <= 1.3 * reference["glitch"], report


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


def test_the_emulated_trackers_noise_is_one_draw_per_capture_seeded_on_its_own():
    """At rest (vented) every frame is the tracker's origin plus its noise: frame k carries row
    k - 1 of tracker_noise(noise seed); --noise-seed changes the noise and not the phase."""
    from softctl.hil.emulator import RigEmulator, tracker_noise
    from softctl.hil.tracker import DATAGRAM

    def frames(*args):          # 60 frames, whichever: each is known by its number
        emu = Emulator("--tracker-origin", "3,-4", "--time-scale", "5", *args)
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
                rx.bind(("127.0.0.1", emu.tracker_port))
                rx.settimeout(5)
                got = {}
                while len(got) < 60:
                    _, frame, _, x, y, _, _ = DATAGRAM.unpack(rx.recv(64))
                    got[frame] = (x, y)
        finally:
            emu.stop()
        return got

    plain, other = frames("--seed", "3"), frames("--seed", "3", "--noise-seed", "11")
    for got, seed in ((plain, 3), (other, 11)):
        k = np.array(sorted(got))
        xy = np.array([got[i] for i in k]) - [3.0, -4.0]
        noise = tracker_noise(seed, int(k.max()))[k - 1]
        assert np.allclose(xy, noise, rtol=0, atol=1e-5), (seed, np.abs(xy - noise).max())
        assert 0.05 < xy.std() < 0.2                    # noise_std 0.1 mm
    assert not np.allclose(tracker_noise(3, 60), tracker_noise(11, 60))
    phases = []
    for noise_seed in (None, 11):
        emu = RigEmulator("tcp://127.0.0.1:0", f"udp://127.0.0.1:{free_udp_port()}", seed=3,
                          noise_seed=noise_seed)
        phases.append(emu.tracker_phase)
        emu.stop()
    assert phases[0] == phases[1]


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
    # the runner, not the rig, gives the log each step's target and parameters
    samples = read_log(tmp_path / "log.jsonl")["samples"]
    run_samples = samples[len(samples) - result.a.shape[0]:]
    assert np.allclose([r["sd"] for r in run_samples], result.sd[1:])
    assert np.allclose([r["params"] for r in run_samples], result.parameters[1:])
    assert all(r["sd"] is None and r["params"] is None for r in samples[: len(samples) - len(run_samples)])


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


@pytest.mark.parametrize("sig, reason", [(signal.SIGINT, "SIGINT received (Ctrl-C)"), (signal.SIGTERM, "SIGTERM received")])
def test_a_signal_vents_the_chambers_and_the_log_says_why_the_run_ended(emulator, tmp_path, sig, reason):
    """Issue 35, defect 7: the summary had no ``stopped``, the replay said "ended normally" of a
    stub, and the CLI printed a KeyboardInterrupt traceback."""
    emu = emulator("--time-scale", FAST)
    proc = hil_run(emu, tmp_path, wait=False)
    wait_for_samples(tmp_path / "log.jsonl", 150, proc)
    (os.killpg if sig == signal.SIGINT else os.kill)(proc.pid, sig)    # SIGTERM: to the process, as a service manager does
    proc.wait(timeout=20)
    state = emu.stop()
    assert state["vent_commands"] >= 1 and state["setpoints"] == [0, 0, 0, 0]
    log = read_log(tmp_path / "log.jsonl")
    assert log["summary"] is not None and log["summary"]["steps"] >= 150
    assert log["summary"]["stopped"] == reason
    stderr = proc.stderr.read()
    assert proc.returncode == 130 and "Traceback" not in stderr, stderr
    assert [line for line in stderr.splitlines() if "stopped" in line] == \
        [f"softctl hil: stopped, {reason}; the rig was vented and the log says so"]
    replay = subprocess.run([sys.executable, "-m", "softctl.cli", "replay", str(tmp_path / "log.jsonl")],
                            capture_output=True, text=True)
    assert replay.returncode == 0 and reason in replay.stdout and "normally" not in replay.stdout


def test_a_board_that_vanishes_mid_run_ends_it_with_the_reason_logged(emulator, tmp_path):
    """Issue 35, defect 7: the board vanishing left a summary without ``stopped``, which the
    replay read as a normal end."""
    emu = emulator("--time-scale", FAST)
    proc = hil_run(emu, tmp_path, wait=False)
    wait_for_samples(tmp_path / "log.jsonl", 100, proc)
    emu.proc.kill()                       # the board and the tracker with it
    emu.proc.wait()
    proc.wait(timeout=30)
    stderr = proc.stderr.read()
    assert proc.returncode == 1 and "Traceback" not in stderr, (proc.returncode, stderr)
    log = read_log(tmp_path / "log.jsonl")
    assert log["summary"] is not None, "no summary line"
    stopped = log["summary"].get("stopped", "")
    assert stopped.startswith("valve board:") or "tracker" in stopped, log["summary"]
    replay = subprocess.run([sys.executable, "-m", "softctl.cli", "replay", str(tmp_path / "log.jsonl")],
                            capture_output=True, text=True)
    assert replay.returncode == 0 and "normally" not in replay.stdout, replay.stdout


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
    rig = RigPlant(valves, FakeTracker([[0, 0], [10, 0], [80, 0]]), dt=0.005, settle=0.0, max_speed=None)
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


class ClockedTracker:
    """A tracker written here: frames at ``rate`` Hz of the monotonic clock from a given phase,
    each captured ``age`` s before it can be read; ``read`` gives the newest since the last."""

    def __init__(self, rate, phase=0.0, age=0.0, position=(1.0, 2.0)):
        self.rate, self.phase, self.age, self.position = rate, phase, age, np.array(position)
        self.start, self.last = time.monotonic(), -1

    def read(self):
        from softctl.hil.tracker import TrackerSample, _no_data
        n = int((time.monotonic() - self.start - self.age - self.phase) * self.rate)
        if n <= self.last:
            return _no_data("no data")
        self.last = n
        captured = self.start + self.phase + n / self.rate
        return TrackerSample(self.position.copy(), captured * 3.0 + 7.0, n, True, "", captured)

    def wait(self, timeout):
        time.sleep(min(timeout, 0.0005))


@pytest.mark.parametrize("tracker_rate, rate, pacing, per_step", [
    (100, 10, "tracker", 10), (100, 20, "tracker", 5), (50, 50, "tracker", 1),
    (100, 15, "clock", None), (100, 8, "clock", None), (75, 50, "clock", None)])
def test_auto_pacing_follows_the_measured_tracker_rate(tracker_rate, rate, pacing, per_step):
    from softctl.hil.rig import RigPlant
    rig = RigPlant(FakeValves(), ClockedTracker(tracker_rate, phase=0.0037), dt=1 / rate, settle=0.2)
    rig.reset()
    for _ in range(int(rate * 0.3)):
        s = rig.step([0.1, 0.0])
    timing = rig.timing()
    rig.close()
    assert (rig.pacing, rig.frames_per_step) == (pacing, per_step), timing
    assert timing["tracker_rate_hz"] == pytest.approx(tracker_rate, rel=0.02), timing
    assert np.allclose(s, [0, 0]) and timing["tracker_dropouts"] == 0, timing    # (1, 2) is the rest
    assert timing["delay_ms_min"] >= 0, timing      # every measurement captured after its action


def test_tracker_pacing_that_does_not_divide_and_a_slow_tracker_are_clear_errors():
    from softctl.hil.rig import RigPlant, RigSafetyStop
    with pytest.raises(RigSafetyStop, match="divide the tracker's rate"):
        RigPlant(FakeValves(), ClockedTracker(100), dt=1 / 15, settle=0.2, pacing="tracker").reset()
    with pytest.raises(RigSafetyStop, match="below the control rate"):
        RigPlant(FakeValves(), ClockedTracker(20), dt=1 / 50, settle=0.3).reset()


class QueuedTracker(ClockedTracker):
    """ClockedTracker with a queue, as UdpTracker has: ``read_all`` gives every frame since the
    last read, oldest first. Each frame's position is its capture instant (ms since the
    tracker started, twice), so a measurement says which frame it was."""

    def read_all(self):
        from softctl.hil.tracker import TrackerSample
        n = int((time.monotonic() - self.start - self.age - self.phase) * self.rate)
        frames = []
        for i in range(self.last + 1, n + 1):
            captured = self.start + self.phase + i / self.rate
            t_ms = (captured - self.start) * 1e3
            frames.append(TrackerSample(np.array([t_ms, t_ms]), captured, i, True, "", captured))
        self.last = max(self.last, n)
        return frames

    def read(self):
        frames = self.read_all()
        from softctl.hil.tracker import _no_data
        return frames[-1] if frames else _no_data("no data")


def test_a_late_wake_up_does_not_move_the_measurement_instant():
    """Clock pacing, a fast tracker (500 Hz, 20 Hz loop): every other tick the loop wakes 6 ms
    late. Each measurement is still the first frame captured at or after its tick, so the
    measurement instants stay a period apart (to the 2 ms frame grid) instead of following
    the wake-ups (which would give intervals of 44 and 56 ms)."""
    from softctl.hil.rig import RigPlant
    rig = RigPlant(FakeValves(), QueuedTracker(500, phase=0.0013), dt=0.05, settle=0.2, pacing="clock",
                   origin=(0.0, 0.0), max_speed=None, workspace=(-1e6, 1e6))
    rig.reset()
    assert rig.fast_tracker
    wait, late = rig._wait, iter([0.0, 0.006] * 20)
    rig._wait = lambda until: wait(until + next(late))       # oversleeps by 0, 6, 0, 6, ... ms
    captured = np.array([rig.step([0.0, 0.0])[0] for _ in range(16)])
    timing = rig.timing()
    rig.close()
    assert timing["jitter_us_max"] > 5500, timing          # the wake-ups were late
    intervals = np.diff(captured)
    assert np.all(np.abs(intervals - 50.0) <= 2.0 + 0.5), intervals
    assert timing["tracker_dropouts"] == 0, timing


def test_an_action_sent_late_gives_a_late_dropout_and_the_loop_goes_on():
    """An action that follows its measurement by more than max_lateness (half a period):
    the measurement it gets is a dropout "late", never a response to it; the next is valid."""
    from softctl.hil.rig import RigPlant
    for pacing in ("clock", "tracker"):
        rig = RigPlant(FakeValves(), QueuedTracker(100, phase=0.0021), dt=0.05, settle=0.2,
                       pacing=pacing, origin=(0.0, 0.0), max_speed=None, workspace=(-1e6, 1e6))
        rig.reset()
        assert np.isfinite(rig.step([0.0, 0.0])).all()
        time.sleep(0.035)                           # the controller stalls for 0.7 of a period
        assert np.isnan(rig.step([0.1, 0.0])).all(), pacing
        assert np.isfinite(rig.step([0.1, 0.0])).all(), pacing
        timing = rig.timing()
        rig.close()
        assert timing["tracker_dropouts_by_reason"] == {"late": 1}, (pacing, timing)
        assert timing["lateness_ms_p99"] > 0.5 * 50.0, timing     # beyond max_lateness
    with pytest.raises(ValueError, match="max_lateness"):
        RigPlant(FakeValves(), QueuedTracker(100), dt=0.05, max_lateness=0.0)


def test_the_udp_tracker_reads_every_frame_in_order_and_read_gives_the_newest():
    from softctl.hil.tracker import UdpTracker, pack_datagram
    tracker = UdpTracker("127.0.0.1", 0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for frame in (1, 2, 3):
            s.sendto(pack_datagram(frame, 0.1 * frame, frame, -frame, occluded=frame == 2), tracker.address)
        time.sleep(0.05)
        frames = tracker.read_all()
        assert [f.frame for f in frames] == [1, 2, 3]
        assert [f.valid for f in frames] == [True, False, True] and frames[1].reason == "occluded"
        assert np.array_equal(frames[2].position, [3.0, -3.0])
        assert frames[0].capture_time < frames[2].capture_time <= time.monotonic()
        assert tracker.read_all() == [] and not tracker.read().valid      # nothing is handed out twice
        for frame in (4, 5):
            s.sendto(pack_datagram(frame, 0.0, frame, 0.0), tracker.address)
        time.sleep(0.05)
        assert tracker.read().frame == 5
    tracker.close()


@pytest.mark.parametrize("pacing", ["clock", "tracker"])
def test_a_frame_older_than_the_action_is_a_stale_dropout_never_a_measurement(pacing):
    from softctl.hil.rig import RigPlant
    from softctl.hil.tracker import TrackerSample

    class Late(ClockedTracker):      # every frame is read 0.5 s after its capture
        def read(self):
            sample = super().read()
            return sample if not sample.valid else TrackerSample(
                sample.position, sample.timestamp, sample.frame, True, "", sample.capture_time - 0.5)

    rig = RigPlant(FakeValves(), Late(100), dt=0.05, settle=0.2, pacing=pacing, max_dropouts=100)
    rig.reset()
    for _ in range(5):
        assert np.isnan(rig.step([0.0, 0.0])).all()
    assert rig.timing()["tracker_dropouts_by_reason"] == {"stale": 5}
    rig.close()


def test_heavy_work_inside_a_realtime_run_runs_at_normal_priority():
    """hil.realtime.normal_priority: SCHED_OTHER inside the block (a thread started there
    keeps it), the real-time policy back after it. In a subprocess, so that the test
    process itself never becomes real-time; skipped where SCHED_FIFO is not permitted."""
    code = """
import os, threading
from softctl.hil.realtime import enable_realtime, normal_priority
refused = enable_realtime(priority=10, pin=False)
if any("SCHED_FIFO" in r for r in refused):
    print("refused"); raise SystemExit
inside = []
with normal_priority():
    inside.append(os.sched_getscheduler(0))
    t = threading.Thread(target=lambda: inside.append(os.sched_getscheduler(0)))
    t.start(); t.join()
print(inside == [os.SCHED_OTHER, os.SCHED_OTHER], os.sched_getscheduler(0) == os.SCHED_FIFO)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    if out.stdout.strip() == "refused":
        pytest.skip("SCHED_FIFO is not permitted here")
    assert out.stdout.split() == ["True", "True"], out.stdout


def _stream_with_stalls(rng, rate, n, offset, drift, held):
    """A sender's frames: capture instants (this clock), their stamps (the sender's clock:
    ``offset``, ``drift``) and arrivals, each a little after its capture (the wire) except
    the frames in ``held``, which a stall holds until its end ({first frame: end, s after
    that frame's capture}; the frames between then come out together)."""
    captures = 5.0 + np.arange(n) / rate
    arrivals = captures + rng.exponential(0.0002, n)
    for first, hold in held.items():
        until = captures[first] + hold
        stalled = (captures >= captures[first]) & (captures < until)
        arrivals[stalled] = np.maximum(arrivals[stalled], until)
    return captures, offset + (1 + drift) * captures, arrivals


@pytest.mark.parametrize("seed", range(6))
def test_the_capture_clock_times_held_back_frames_by_their_stamps(seed):
    """Frames at 10-200 Hz, stamped on a clock 1000 s off this one and drifting by up to
    +-500 ppm, a few in bursts held back 5-120 ms by stalls: once the stamps are learned
    (1 s), every capture is found to within 0.6 ms, and never later than the arrival."""
    from softctl.hil.tracker import CaptureClock
    rng = np.random.default_rng(seed)
    rate = float(rng.choice([10, 30, 100, 200]))
    n = int(20 * rate)
    held = {int(i): float(rng.uniform(0.005, 0.12)) for i in rng.choice(np.arange(int(rate) + 5, n), 8)}
    drift = float(rng.uniform(-500e-6, 500e-6))
    captures, stamps, arrivals = _stream_with_stalls(rng, rate, n, 1000.0 + rng.uniform(-1, 1), drift, held)
    clock = CaptureClock()
    found = np.array([clock.capture(tau, r) for tau, r in zip(stamps, arrivals)])
    assert np.all(found <= arrivals)
    learned = captures >= captures[0] + 1.0 + 1.0 / rate
    error = found[learned] - captures[learned]
    assert np.abs(error).max() <= 0.6e-3, (rate, drift, np.abs(error).max())
    assert (arrivals - captures)[learned].max() > 5e-3           # the stalls were there to be found
    assert clock.trusted and clock.n_resets == 0 and clock.n_delayed > 0


@pytest.mark.parametrize("stamp", ["frozen", "frame numbers", "milliseconds", "nan"])
def test_stamps_that_do_not_keep_pace_leave_each_frame_timed_by_its_arrival(stamp):
    from softctl.hil.tracker import CaptureClock
    rng = np.random.default_rng(1)
    captures, _, arrivals = _stream_with_stalls(rng, 100, 1000, 0.0, 0.0, {300: 0.05, 600: 0.1})
    stamps = {"frozen": np.full(1000, 7.0), "frame numbers": np.arange(1000.0),
              "milliseconds": 1e3 * captures, "nan": np.full(1000, np.nan)}[stamp]
    clock = CaptureClock()
    found = np.array([clock.capture(tau, r) for tau, r in zip(stamps, arrivals)])
    assert np.array_equal(found, arrivals)
    assert not clock.trusted or stamp == "milliseconds"     # ms stamps: every frame is its own minimum


def test_a_sender_clock_stepped_back_costs_at_most_a_quarter_second_of_early_frames():
    """Stepped back 0.1 s: frames seem delayed by 0.1 s (timed early: stale, never a stale frame
    taken for fresh) for at most max_delay, then the stamps are learned again; stepped forward
    0.1 s: nothing is timed wrong."""
    from softctl.hil.tracker import CaptureClock
    rng = np.random.default_rng(2)
    captures, stamps, arrivals = _stream_with_stalls(rng, 100, 2000, 1000.0, 0.0, {})
    for step, early in ((-0.1, 26), (0.1, 0)):
        shifted = stamps + step * (captures >= captures[900])
        clock = CaptureClock()
        found = np.array([clock.capture(tau, r) for tau, r in zip(shifted, arrivals)])
        assert np.all(found <= arrivals)
        assert np.sum(found - captures < -1e-3) <= early, step
        assert np.abs(found - captures)[1300:].max() <= 0.6e-3 and clock.trusted, step


def test_a_frame_a_stalled_rig_held_back_past_the_action_is_never_its_response(tmp_path):
    """Live, over UDP loopback: a 20 Hz streamer stamping on its own clock, and a valve board,
    stall together, as one emulator process starved of CPU does (the CI run of issue 10's
    failure): frame H-1 comes out 20 ms after its capture, H 40 ms after its own, H+1 16 ms
    after its own, and the board's reply to the action sent on H takes 15 ms. That action
    goes out 55 ms after H's
    capture, after H+1's; timed by arrival alone, H and H+1 would seem captured 39 and 15 ms
    later than they were, the action not late, and H+1 its fresh response. Timed by their
    stamps: H+1 is stale, and the next frame answers a late action (a dropout); by the
    streamer's own record no measurement was captured before its action."""
    import threading

    from softctl.hil.rig import RigPlant
    from softctl.hil.tracker import UdpTracker, pack_datagram

    period, n, h = 0.05, 80, 50

    def run(folder):
        folder.mkdir()
        tracker = UdpTracker("127.0.0.1", 0)
        t0 = time.monotonic() + 0.05
        captures = t0 + period * np.arange(n)
        sends = captures + 0.0002
        sends[h - 1], sends[h], sends[h + 1] = captures[h - 1] + 0.020, captures[h] + 0.040, captures[h] + 0.066
        stall = (captures[h] + 0.035, captures[h] + 0.048)      # when the board is slow to reply

        def stream():
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for i in range(n):
                    while time.monotonic() < sends[i]:
                        time.sleep(max(0.0, min(sends[i] - time.monotonic() - 0.001, 0.01)))
                    s.sendto(pack_datagram(i + 1, 1000.0 + captures[i], 1.0, 2.0), tracker.address)

        class SlowValves(FakeValves):
            def send(self, setpoints):
                if stall[0] < time.monotonic() < stall[1]:
                    time.sleep(0.015)
                return super().send(setpoints)

        thread = threading.Thread(target=stream, daemon=True)
        thread.start()
        rig = RigPlant(SlowValves(), tracker, dt=period, settle=0.4, pacing="tracker", max_dropouts=100,
                       origin=(0.0, 0.0), max_speed=None, workspace=(-1e6, 1e6), log=folder / "log.jsonl")
        rig.reset()
        while time.monotonic() < captures[-1] - 2 * period:
            rig.step([0.0, 0.0])
        timing = rig.timing()
        rig.close()
        thread.join()
        tracker.close()
        samples = read_log(folder / "log.jsonl")["samples"]
        return captures, samples, timing

    # The scenario leaves the loop itself 5 ms: its action on H-1 goes out 20 ms after H-1's
    # capture (H-1's own delay), and half a period (25 ms) would make it late, by the rig's rule.
    # A stall of this machine's beyond that (one CI run: H a "late" dropout too) is the rule at
    # work, not the fault this test is about, and the run is made again, up to three times in all;
    # the last run's is checked whatever it was, so a loop at fault fails.
    for attempt in range(3):
        captures, samples, timing = run(tmp_path / f"run{attempt}")
        own = [s["frame"] for s in samples if s["frame"] != h + 3 and (s["lateness_ms"] or 0) > 0.5 * period * 1e3]
        if not own:
            break
    valid = [s for s in samples if s["valid"]]
    early = [(s["frame"], s["sent_time"] - captures[s["frame"] - 1]) for s in valid
             if captures[s["frame"] - 1] < s["sent_time"]]
    assert not early, (early, timing)
    assert [s["frame"] for s in samples if not s["valid"]] == [h + 3], timing   # H+2, answering late
    assert timing["tracker_dropouts_by_reason"] == {"late": 1}, timing
    assert timing["tracker_stamps_trusted"] and timing["tracker_delayed_frames"] >= 3, timing
    assert 38 <= timing["tracker_delivery_delay_ms_max"] <= 42, timing


def _simulated_nmpc_mae(rate, settle, realizations=4):
    """NMPC on the vented manipulator in pure simulation (VentedManipulator, as the rig run
    sees it: no babbling, then the spiral), averaged over ``realizations`` draws of the tracker
    noise. Built as `hil run --controller nmpc` builds it for the rig: its model the
    manipulator's default reading at the loop's period (softctl.experiment.model_plant)."""
    maes, controller = [], None
    for k in range(realizations):
        plant = VentedManipulator(1 / rate, settle, noise_seed=2000 + k)
        plant.reset()            # the rig rests before its run: the run's reset then vents
        controller = controller or make_controller("nmpc", plant)      # built once; each run resets it
        maes.append(softctl.run(plant, controller, softctl.tasks.spiral(dt=1 / rate)).mae)
    return float(np.mean(maes))


def test_nmpc_on_the_emulated_rig_at_10_hz_has_no_overrun_and_tracks_like_the_simulation(tmp_path):
    """`hil run --controller nmpc` (RTI + EKF on the model, the issue's row) against the emulator
    at 10 Hz: no overrun, fresh measurements, and an MAE within 1.3x of the same scenario
    simulated."""
    emu = Emulator("--time-scale", FAST, "--seed", "1", *CLOCK)
    try:
        done = hil_run(emu, tmp_path, "--settle", SETTLE, "--controller", "nmpc", time_scale=FAST)
    finally:
        emu.stop()
    assert done.returncode == 0, done.stderr
    samples = check_fresh(tmp_path)
    timing = json.loads((tmp_path / "timing.json").read_text())
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["controller"] == "nmpc" and len(samples) == 600
    assert timing["overruns"] == 0, timing
    assert result["qp_failures"] == 0, result
    sim = _simulated_nmpc_mae(10, float(SETTLE) * float(FAST))
    print(f"nmpc: rig {result['mae_mm']:.3f} mm, simulation {sim:.3f} mm ({result['mae_mm'] / sim:.2f}x), "
          f"step p99 {result['step_time_us_p99']:.0f} us")
    assert result["mae_mm"] <= 1.3 * sim, (result["mae_mm"], sim)
