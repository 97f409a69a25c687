"""Core speed figures against issue 16's goals, printed side by side in one run.

    python benchmarks/bench_core.py            # per-step rows, training, the finger simulation
    python benchmarks/bench_core.py --long     # also `softctl reproduce all` and `softctl tune`

Per-step rows: the median wall time of ``act`` (with each controller's online
update) over a recorded trajectory (the median of three rounds' medians, the rounds
taken in turn over the floor and the rows), each controller built the CLI's way
(``softctl.experiment.make_controller``, the tuned options of the reading), 1-D
on the finger's sine-steps task and 2-D on the pneumatic manipulator's spiral.
Each QP controller's "python" row is the same controller with its QP solved
through OSQP's Python interface (``compiled_qp=False``) instead of OSQP's generated C.
MPC's 2-D goal row is the issue's horizon-5 QP (the manipulator's tuned horizon was 5 when the
goal was set); the tuned horizon's row (10 since the tuning was run again) is printed beside it.

**The Python floor**, measured in the same run by the same harness: one empty
method call plus one small numpy mat-vec (a (2, 4) @ (4,) product). Every
per-step figure is also given as a multiple of it and of AdapJ (lm, 1-D).

Training rows: the RNN's full training on 5000 finger samples and RNN_100's
on 100, as ``softctl run`` trains them (seeded; the tuned options).

The machine is shared and noisy: read the figures against each other within
the run (the ratio columns), not against another day's.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

import softctl
from softctl.experiment import make_controller, tuned
from softctl.models import PneumaticManipulator, PseudoRigidFinger
from softctl.protocols import Previewing


def _start(controller, s, sd) -> None:
    """Reset at ``s[0]`` and, for a controller that plans ahead, give it the replayed targets."""
    controller.reset(s[0])
    if isinstance(controller, Previewing):
        controller.set_reference(softctl.tasks.Task("replay", sd, 1.0).targets)


def act_times(controller, s, sd, steps: int = 10000, warm_up: int = 2000) -> np.ndarray:
    """Per-call wall time of ``controller.act`` (s) over a replayed trajectory, learning on.

    The first ``warm_up`` calls are not recorded (caches, branch predictors
    and the CPU's clock settle there).
    """
    _start(controller, s, sd)
    T = sd.shape[0] - 1
    times = np.empty(warm_up + steps)
    clock = time.perf_counter_ns
    for i in range(warm_up + steps):
        t = i % T
        if t == 0:
            controller.reset(s[0])
        start = clock()
        controller.act(s[t], sd[t + 1])
        times[i] = clock() - start
    return times[warm_up:] * 1e-9


class _Floor:
    """An empty method call and one small numpy mat-vec: what no Python controller goes below."""

    def __init__(self):
        self.M = np.ones((2, 4))

    def act(self, s, sd_next):
        return self.M @ s


def floor_time(steps: int = 10000, repeats: int = 5) -> float:
    """The floor's per-call time (s): the median of ``repeats`` medians of ``steps`` calls (one
    median alone once read 2.49 us where the others read 1.48-1.51)."""
    floor = _Floor()
    s, sd = np.ones((101, 4)), np.ones((101, 4))
    clock = time.perf_counter_ns
    medians = []
    for _ in range(repeats):
        times = np.empty(steps)
        for i in range(steps):
            start = clock()
            floor.act(s[i % 100], sd[i % 100 + 1])
            times[i] = clock() - start
        medians.append(float(np.median(times)))
    return float(np.median(medians)) * 1e-9


def finger_seconds(method: str, repeats: int = 3) -> float:
    """Best wall time (s) to simulate 500 s of the finger at 10 Hz, step by step."""
    plant = PseudoRigidFinger(method=method)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(5000, 1))
    best = np.inf
    for _ in range(repeats):
        plant.reset()
        start = time.perf_counter()
        for a in actions:
            plant.step(a)
        best = min(best, time.perf_counter() - start)
    return best


def _command_seconds(*argv: str, cache: str) -> float:
    """Wall time of a softctl command in a subprocess (its own output discarded), with softctl's
    cache on, in the folder ``cache``."""
    exe = shutil.which("softctl") or os.path.join(os.path.dirname(sys.executable), "softctl")
    env = {k: v for k, v in os.environ.items() if k != "SOFTCTL_NO_CACHE"}
    env["SOFTCTL_CACHE_DIR"] = cache
    start = time.perf_counter()
    subprocess.run([exe, *argv], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    return time.perf_counter() - start


def _solver_us(controller, run, steps: int = 2000) -> float:
    """Median of the QP solver's own time per step (ParametricQP's ``solver_time``), us."""
    _start(controller, run.s, run.sd)
    times = []
    for k in range(min(steps, run.sd.shape[0] - 1)):
        controller.act(run.s[k], run.sd[k + 1])
        if controller.last_solution is not None:
            times.append(controller.last_solution.solver_time)
    return float(np.median(times)) * 1e6


ROUNDS = 3          # per-step rounds over every row (main)

# (row, goal in the row's unit)
GOALS_US = {"adapj lm, 1-D": 5, "adapj nlms, 1-D": 5, "adapj rls, 1-D": 8, "adapj lm, 2-D": 5,
            "adapj nlms, 2-D": 5, "jacobian qp, 1-D": 15, "mpc, 1-D": 40, "mpc, 2-D": 50,
            "rnn, 1-D": 20, "ifc, 1-D": 20}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--long", action="store_true",
                        help="also time `softctl reproduce all` and `softctl tune --plant pneumatic "
                             "--controller all` (minutes)")
    args = parser.parse_args(argv)

    finger = PseudoRigidFinger()
    data = softctl.babble(finger, 5000, seed=0)
    task = softctl.tasks.sine_steps()
    recorded = softctl.run(finger, make_controller("adapj", finger, data=data), task)
    rig = PneumaticManipulator()
    rig_data = softctl.babble(rig, 5000, seed=0, kind="walk")
    spiral = softctl.tasks.spiral()
    rig_recorded = softctl.run(rig, make_controller("adapj", rig, data=rig_data), spiral)

    # training, not softctl.cache's copy of an earlier training (which `softctl run` would load)
    os.environ["SOFTCTL_NO_CACHE"] = "1"
    start = time.perf_counter()
    rnn = make_controller("rnn", finger, data=data)
    rnn_seconds = time.perf_counter() - start
    start = time.perf_counter()
    rnn_100 = make_controller("rnn_100", finger, data=data)
    rnn_100_seconds = time.perf_counter() - start

    rows = {
        "adapj lm, 1-D": (make_controller("adapj", finger, data=data, rule="lm"), recorded),
        "adapj nlms, 1-D": (make_controller("adapj", finger, data=data, rule="nlms"), recorded),
        "adapj rls, 1-D": (make_controller("adapj", finger, data=data, rule="rls"), recorded),
        "adapj lm, 2-D": (make_controller("adapj", rig, data=rig_data, rule="lm"), rig_recorded),
        "adapj nlms, 2-D": (make_controller("adapj", rig, data=rig_data, rule="nlms"), rig_recorded),
        "jacobian qp, 1-D": (make_controller("jacobian", finger, form="qp"), recorded),
        "jacobian qp, python": (make_controller("jacobian", finger, form="qp", compiled_qp=False), recorded),
        "jacobian inverse, 1-D": (make_controller("jacobian", finger, form="inverse"), recorded),
        "mpc, 1-D": (make_controller("mpc", finger, data=data), recorded),
        "mpc 1-D, python": (make_controller("mpc", finger, data=data, compiled_qp=False), recorded),
        # the goal's row is issue 16's horizon-5 QP; the manipulator's tuned horizon is 10 since the
        # tuning was run again (docs/tuning/pneumatic), its row beside it
        "mpc, 2-D": (make_controller("mpc", rig, data=rig_data, horizon=5), rig_recorded),
        "mpc 2-D, python": (make_controller("mpc", rig, data=rig_data, horizon=5, compiled_qp=False), rig_recorded),
        f"mpc 2-D, tuned h={tuned('pneumatic', 'mpc')['horizon']}": (make_controller("mpc", rig, data=rig_data),
                                                                     rig_recorded),
        "rnn, 1-D": (rnn, recorded),
        "ifc, 1-D": (make_controller("ifc", finger, data=data), recorded),
    }
    # ROUNDS rounds over the floor and every row, each figure the median of its rounds' medians: a
    # disturbance of a few seconds (this machine's: one row read 83 us in a run where the rounds
    # around it read 47-50) moves one round of a row, not its figure
    times: dict[str, list[np.ndarray]] = {name: [] for name in rows}
    floors = []
    for _ in range(ROUNDS):
        floors.append(floor_time() * 1e6)
        for name, (controller, run) in rows.items():
            times[name].append(act_times(controller, run.s, run.sd) * 1e6)
    floor = float(np.median(floors))
    print(f"Per step: act + online update (us, the median of {ROUNDS} rounds' medians of 10 000 calls, the rounds "
          f"taken in turn over the floor and the rows); Python floor {floor:.2f} us (rounds: "
          f"{' '.join(f'{f:.2f}' for f in floors)}; each the median of 5 medians) "
          "(an empty method call + a (2, 4) @ (4,) mat-vec, same harness)")
    print(f"{'row':>22} {'median':>8} {'p99':>8} {'goal':>7} {'x floor':>8} {'x adapj':>8}  met  rounds")
    base = None
    for name, (controller, run) in rows.items():
        medians = [float(np.median(t)) for t in times[name]]
        t = np.concatenate(times[name])
        median = float(np.median(medians))
        base = base or median
        goal = GOALS_US.get(name)
        met = "-" if goal is None else ("yes" if median <= goal else "no")
        print(f"{name:>22} {median:8.2f} {np.percentile(t, 99):8.2f} "
              f"{(f'<={goal}' if goal else '-'):>7} {median / floor:8.1f} {median / base:8.1f}  {met:<3}  "
              + " ".join(f"{m:.2f}" for m in medians))
        if getattr(controller, "qp", None) is not None:
            print(f"{'':>22} of which the QP solver's own clock: {_solver_us(controller, run):.2f} us")
    print()
    print("Training (s, seeded, the tuned options, as `softctl run --no-cache` trains): the"
          " training itself (fit_time_ms; the goal's), the compiling in it apart (XLA's epochs,"
          " the control step's C; once per process and shape, and compiled anew here: this"
          " bench turns softctl's cache off), and the wall clock of the whole build, the"
          " trainer's import included")
    print(f"{'row':>22} {'training':>8} {'goal':>7}  met {'compile':>8} {'wall':>8}  trainer, epochs")
    for name, controller, wall, goal in (("rnn, 5000 samples", rnn, rnn_seconds, 3.0),
                                         ("rnn_100, 100 samples", rnn_100, rnn_100_seconds, 0.3)):
        seconds, report = controller.fit_time_ms / 1e3, controller.report
        print(f"{name:>22} {seconds:8.2f} {f'<={goal:g}':>7}  {'yes' if seconds <= goal else 'no ':>3} "
              f"{controller.compile_ms / 1e3:8.2f} {wall:8.2f}  {report.trainer}, {report.epochs} "
              f"(best at {report.best_epoch})")
    print()
    print("Finger simulation, 500 s at 10 Hz step by step (s)")
    radau = finger_seconds("radau")
    cvodes = finger_seconds("cvodes", repeats=1)
    print(f"{'radau':>7} {radau:8.3f}   goal <= 0.5 s   ({5000 / radau:,.0f} steps/s)")
    print(f"{'cvodes':>7} {cvodes:8.3f}   reference      (radau is {cvodes / radau:.1f}x faster)")
    if args.long:
        print()
        print("Whole commands (s, wall clock, in a subprocess), each from an empty cache folder of"
              " its own, as after a fresh install (nothing compiled or trained before)")
        with tempfile.TemporaryDirectory() as out:
            seconds = _command_seconds("reproduce", "all", "--out", os.path.join(out, "r"), "-q",
                                       cache=os.path.join(out, "cache-r"))
            print(f"{'reproduce all':>22} {seconds:8.1f} {'<=90':>7}  {'yes' if seconds <= 90 else 'no'}")
            seconds = _command_seconds("tune", "--plant", "pneumatic", "--controller", "all",
                                       "--out", os.path.join(out, "t"), cache=os.path.join(out, "cache-t"))
            print(f"{'tune pneumatic all':>22} {seconds:8.1f} {'<=300':>7}  {'yes' if seconds <= 300 else 'no'}")


if __name__ == "__main__":
    main()
