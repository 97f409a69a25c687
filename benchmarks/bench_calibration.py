"""Calibration time: the manipulator's default parameters from 2000 and 4000 samples, in one run.

    python benchmarks/bench_calibration.py [--sizes 2000,4000]

Data: Robot 1 in its default ("rig") reading, random-walk babbling (seed 7) with 0.1 mm
tracker noise, twice: without its pressure fluctuations (the model's own dynamics: the
parameters are recoverable) and with them (a recording that no deterministic model fits
exactly, as a real rig's). Calibrated by :func:`softctl.models.calibrate` with its default
parameters (pressure_gain, damping, fill_time, vent_time) started 30 % off, the tracker
frame free, 20 % held out, its default compilation (JIT above 300 samples with the cache on:
the first run on a machine compiles the step's derivatives, later runs copy the objects from
softctl's cache, ``c/objects/``; with ``SOFTCTL_NO_CACHE=1``, JIT above 1000 samples and each
process compiles, as the build column then shows). Goal (issue 13): 4000 samples in <= 60 s on this machine.
Printed per size: the whole call, its parts (problem build, IPOPT and the share of the
exact Hessian in it, then standard errors / free-run fits / ARX), iterations, held-out fit.
Run it on an idle machine.
"""

from __future__ import annotations

import argparse
import time

import softctl
from softctl.models import PneumaticManipulator, calibrate
from softctl.models.calibration import default_params


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="2000,4000")
    args = parser.parse_args()
    sizes = [int(v) for v in args.sizes.split(",")]
    names = default_params(PneumaticManipulator())
    rows = []
    for kind, noise in (("model's own", 0.0), ("with fluctuations", None)):
        recording = softctl.babble(PneumaticManipulator(seed=7, pressure_noise=noise), max(sizes),
                                   seed=7, kind="walk")
        for n in sizes:
            plant = PneumaticManipulator(pressure_noise=noise)
            start = {k: 1.3 * plant.params[k] for k in names}
            began = time.perf_counter()
            report = calibrate(plant, recording.head(n), names, start=start)
            total = time.perf_counter() - began
            rows.append((kind, n, total, report["solver"]["seconds_by_part"], report))
    truth = PneumaticManipulator().params
    print(f"calibration of {', '.join(names)} (+ tracker frame), started 30 % off")
    print(f"{'data':>18} {'samples':>8} {'total s':>8} {'build':>6} {'ipopt':>7} {'hess':>6} {'after':>6} "
          f"{'iters':>6} {'s/iter':>7} {'worst param err':>16} {'held-out fit %':>16} {'ARX %':>12}  goal")
    for kind, n, total, parts, r in rows:
        worst = max(abs(v / truth[k] - 1) for k, v in r["params"].items())
        iters = r["solver"]["iterations"] or 0
        fit = ", ".join(f"{v:.1f}" for v in r["fit_percent_free_run"])
        arx = ", ".join(f"{v:.1f}" for v in r["arx_fit_percent_free_run"])
        goal = f"<= 60 s: {'met' if total <= 60 else 'not met'}" if n == 4000 else ""
        print(f"{kind:>18} {n:>8} {total:>8.1f} {parts['build']:>6.1f} {parts['ipopt']:>7.1f} "
              f"{parts['of_which_hessian']:>6.1f} {parts['after (stderr, fits, ARX)']:>6.1f} {iters:>6} "
              f"{parts['ipopt'] / max(iters, 1):>7.2f} {100 * worst:>15.1f}% {fit:>16} {arx:>12}  {goal}")


if __name__ == "__main__":
    main()
