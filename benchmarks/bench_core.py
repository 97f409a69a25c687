"""Core speed figures, printed side by side in one run.

    python benchmarks/bench_core.py

- AdapJ ``act`` with its online update, 1-D, per rule: median and p99 per step
  (the paper reports 0.04 ms per step on an i5-12500H; goal here: <= 10 us median);
- the finger's simulation throughput: 500 s at 10 Hz step by step (goal <= 0.5 s),
  for the Radau integrator and the CVODES reference.

The machine is shared and noisy: read the figures against each other, within
the run (the ratio column), not against another day's.
"""

from __future__ import annotations

import time

import numpy as np

import softctl
from softctl.controllers import AdapJ
from softctl.models import PseudoRigidFinger


def act_times(rule: str, steps: int = 20000) -> np.ndarray:
    """Per-call time of AdapJ.act (s), on a recorded finger trajectory, learning on."""
    plant = PseudoRigidFinger()
    controller = AdapJ.fit(softctl.babble(plant, 100, seed=0), rule=rule)
    task = softctl.tasks.sine_steps()
    run = softctl.run(plant, controller, task)       # a realistic (s, sd) sequence
    s, sd = run.s, run.sd
    controller.reset(s[0])
    times = np.empty(steps)
    clock = time.perf_counter_ns
    T = task.steps
    for i in range(steps):
        t = i % T
        start = clock()
        controller.act(s[t], sd[t + 1])
        times[i] = clock() - start
    return times * 1e-9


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
    print("AdapJ act + online update, 1-D (us per step)")
    print(f"{'rule':>6} {'median':>8} {'p99':>8}   goal <= 10 us median")
    for rule in ("lm", "nlms", "rls"):
        t = act_times(rule) * 1e6
        print(f"{rule:>6} {np.median(t):8.2f} {np.percentile(t, 99):8.2f}")
    print()
    print("Finger simulation, 500 s at 10 Hz step by step (s)")
    radau = finger_seconds("radau")
    cvodes = finger_seconds("cvodes", repeats=1)
    print(f"{'radau':>7} {radau:8.3f}   goal <= 0.5 s   ({5000 / radau:,.0f} steps/s)")
    print(f"{'cvodes':>7} {cvodes:8.3f}   reference      (radau is {cvodes / radau:.1f}x faster)")


if __name__ == "__main__":
    main()
