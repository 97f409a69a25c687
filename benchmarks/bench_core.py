"""Core speed figures, printed side by side in one run.

    python benchmarks/bench_core.py

- per-step ``act`` time in 1-D, with each controller's online update, on one
  recorded (s, sd) sequence of the finger's sine-steps task: AdapJ per update
  rule (goal <= 10 us median; the paper reports 0.04 ms on an i5-12500H),
  Jacobian with its QP (goal <= 50 us) and in the inverse form, MPC (goal
  <= 200 us; paper 1.89 ms), RNN and IFC (goal <= 100 us; paper 0.25 ms).
  The networks are trained for a few epochs only: inference time does not
  depend on how well they were trained;
- per-step ``act`` time in 2-D on the pneumatic manipulator's spiral: AdapJ
  (goal <= 10 us; paper 0.35 ms) and MPC (goal <= 300 us; paper 7.03 ms);
- the finger's simulation time for 500 s at 10 Hz step by step (goal <= 0.5 s),
  Radau (the default) against the CVODES reference.

The machine is shared and noisy: read the figures against each other within
the run (the ratio column), not against another day's.
"""

from __future__ import annotations

import time

import numpy as np

import softctl
from softctl.controllers import IFC, RNN, AdapJ, IterativeMPC, Jacobian
from softctl.experiment import make_controller
from softctl.models import PneumaticManipulator, PseudoRigidFinger
from softctl.protocols import Previewing


def act_times(controller, s, sd, steps: int = 10000, warm_up: int = 2000) -> np.ndarray:
    """Per-call wall time of ``controller.act`` (s) over a replayed trajectory, learning on.

    The first ``warm_up`` calls are not recorded (caches, branch predictors
    and the CPU's clock settle there).
    """
    controller.reset(s[0])
    if isinstance(controller, Previewing):
        task = softctl.tasks.Task("replay", sd, 1.0)
        controller.set_reference(task.targets)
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


def main() -> None:
    plant = PseudoRigidFinger()
    data = softctl.babble(plant, 5000, seed=0)
    task = softctl.tasks.sine_steps()
    recorded = softctl.run(plant, AdapJ.fit(data), task)   # a realistic (s, sd) sequence
    rnn = RNN.fit(data, 5000, max_epochs=3)
    controllers = {
        "adapj (lm)": (AdapJ.fit(data, rule="lm"), 10),
        "adapj (nlms)": (AdapJ.fit(data, rule="nlms"), 10),
        "adapj (rls)": (AdapJ.fit(data, rule="rls"), 10),
        "jacobian (qp)": (Jacobian.initialise(plant, form="qp"), 50),
        "jacobian (inverse)": (Jacobian.initialise(plant, form="inverse"), None),
        "mpc": (IterativeMPC.fit(data), 200),
        "rnn": (rnn, 100),
        "ifc": (IFC(rnn), 100),
    }
    print("act + online update, 1-D, on the finger's sine-steps trajectory (us per step)")
    print(f"{'controller':>20} {'median':>8} {'p99':>8} {'goal':>6} {'x adapj':>8}")
    base = None
    for name, (controller, goal) in controllers.items():
        t = act_times(controller, recorded.s, recorded.sd) * 1e6
        median = float(np.median(t))
        base = base or median
        print(f"{name:>20} {median:8.2f} {np.percentile(t, 99):8.2f} "
              f"{(f'<={goal}' if goal else '-'):>6} {median / base:8.1f}")
    print()
    print("act + online update, 2-D, on the pneumatic manipulator's spiral (us per step)")
    rig = PneumaticManipulator()
    spiral = softctl.tasks.spiral()
    recorded = softctl.run(rig, make_controller("adapj", rig), spiral)
    print(f"{'controller':>20} {'median':>8} {'p99':>8} {'goal':>6}")
    for name, goal in (("adapj", 10), ("mpc", 300)):
        t = act_times(make_controller(name, rig), recorded.s, recorded.sd) * 1e6
        print(f"{name:>20} {np.median(t):8.2f} {np.percentile(t, 99):8.2f} {f'<={goal}':>6}")
    print()
    print("Finger simulation, 500 s at 10 Hz step by step (s)")
    radau = finger_seconds("radau")
    cvodes = finger_seconds("cvodes", repeats=1)
    print(f"{'radau':>7} {radau:8.3f}   goal <= 0.5 s   ({5000 / radau:,.0f} steps/s)")
    print(f"{'cvodes':>7} {cvodes:8.3f}   reference      (radau is {cvodes / radau:.1f}x faster)")


if __name__ == "__main__":
    main()
