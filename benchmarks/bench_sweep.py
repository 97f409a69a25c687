"""Sweep scaling: 64 cases on 1 and on 2 local workers, in one run.

    python benchmarks/bench_sweep.py

The cases are the finger's MPC on the sine-steps task over 32 stiffness values x 2
seeds (about 0.8 s each). Goal: 2 workers at least 1.7x faster than 1. Each
measurement starts from an empty output folder (nothing resumed) and
includes the workers' start-up (imports, JIT compilation of the plant).
"""

from __future__ import annotations

import tempfile
import time

import numpy as np

from softctl.sweep import grid_cases, run_sweep


def main() -> None:
    cases = grid_cases(plant="finger", grid={"bending_stiffness": np.linspace(0.3, 0.6, 32).tolist()},
                       controllers=["mpc"], task="sine-steps", seeds=[0, 1])
    assert len(cases) == 64
    times = {}
    for n_jobs in (1, 2):
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            results = run_sweep(cases, out, n_jobs=n_jobs, progress=False)
            times[n_jobs] = time.perf_counter() - start
            assert all(r["status"] == "ok" for r in results)
    print("64-case sweep on local workers (s)")
    print(f"  1 worker : {times[1]:7.2f}")
    print(f"  2 workers: {times[2]:7.2f}   speed-up {times[1] / times[2]:.2f}x (goal >= 1.7x)")


if __name__ == "__main__":
    main()
