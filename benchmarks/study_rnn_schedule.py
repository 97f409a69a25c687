"""The RNN's training time against its accuracy, by Adam's learning-rate schedule (issue 16).

    python benchmarks/study_rnn_schedule.py [--seeds K | --grid]

Trains the RNN of Table 4.1 (the finger's 5000 babbling samples, seed 0) with the tuned recipe
(Adam at a constant 1e-3, early stopping with patience 30), then with the rate annealed over
a fixed number of epochs (``schedule="cosine"``, :func:`softctl.controllers.rnn_training.learning_rate_at`),
and prints, side by side in one run: the training time (the fit alone, as the benchmark's row;
the compiling apart), the epochs, the best validation loss, and the MAE on Table 4.1's
sine-steps task and on the tuning task the recipe was chosen on. softctl's cache is off: every
row trains. About 40 s on a 2-core CPU. ``--seeds K`` repeats it from seeds 0 .. K-1 (the
babbling, the network's start and split: ``make_controller``'s seed) and prints each variant's
mean over them, to show whether a difference is larger than the seeds' spread.

Measured here (``--seeds 4``): annealed from 1e-2 over 40 epochs, the training takes 2.3 s
against 8.3 s, and Table 4.1's MAE is higher at 3 of 4 seeds (mean 0.185 against 0.175 mm). Over
80 epochs it takes 4.9 s, and its mean over the four seeds is lower (0.168 mm, the tuning
task's too), but not at seed 0, Table 4.1's and the tuning procedure's (0.177 against 0.168
mm), which is why the constant rate stays the default: the procedure, not this study, decides.

``--grid`` asks the procedure's own question instead: it runs the RNN's whole search space
(:data:`softctl.tuning.SEARCH_SPACES`, 18 points) three times over, with the tuned constant
rate (early stopping within 300 epochs) and annealed over 40 and over 80 epochs (the 3 s goal's
and twice it), each point as the procedure runs a candidate (:func:`softctl.tuning.trial_run`:
the finger, seed 0, the tuning task), and prints the 54 ranked by the tuning task's MAE with
their training time and Table 4.1's MAE beside; then which 18 the procedure's seeded draw
would take from that grid (:func:`softctl.tuning.candidates`, budget 18) and that draw's
winner. About 5 minutes. Measured here: the tuned recipe ranks first (tuning 0.6614 mm, Table
4.1 0.1678, 9.4 s), the best annealed point second (0.01, batch 64, over 80 epochs: 0.6637,
0.1760, 4.4 s), the best within 3 s seventh (0.003, batch 32, over 40: 0.6683, 0.1808, 2.4 s);
the draw of 18 keeps the tuned recipe, so the procedure's winner would not move.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

import softctl
from softctl.experiment import make_controller, make_plant
from softctl.tuning import BUDGET, SEARCH_SPACES, candidates, trial_run, tuning_task

# (name, options over the finger's tuned ones)
VARIANTS = [
    ("tuned: constant 1e-3", {}),
    ("cosine 1e-2, 40 epochs", {"schedule": "cosine", "learning_rate": 1e-2, "max_epochs": 40}),
    ("cosine 3e-3, 40 epochs", {"schedule": "cosine", "learning_rate": 3e-3, "max_epochs": 40}),
    ("cosine 1e-2, 60 epochs", {"schedule": "cosine", "learning_rate": 1e-2, "max_epochs": 60}),
    ("cosine 5e-3, 60 epochs", {"schedule": "cosine", "learning_rate": 5e-3, "max_epochs": 60}),
    ("cosine 1e-2, 80 epochs", {"schedule": "cosine", "learning_rate": 1e-2, "max_epochs": 80}),
]

# --grid: the rate's course over the epochs, as one more dimension of the RNN's search space
ANNEALING = {"constant": {}, "cosine, 40 epochs": {"schedule": "cosine", "max_epochs": 40},
             "cosine, 80 epochs": {"schedule": "cosine", "max_epochs": 80}}


def grid() -> None:
    """The RNN's search space with ``ANNEALING`` as a dimension, run whole on the tuning task."""
    space = {**SEARCH_SPACES["rnn"], "annealing": list(ANNEALING)}
    every = candidates(space, budget=10**9)
    print(f"RNN, finger, seed 0: the search space x the rate's course, {len(every)} points, each as the "
          "tuning procedure runs a candidate; training (s; compiling apart) and Table 4.1's MAE beside")
    rows = []
    for k, point in enumerate(every, 1):
        params = {key: value for key, value in point.items() if key != "annealing"}
        tuning, rnn = trial_run("rnn", {**params, **ANNEALING[point["annealing"]]}, plant="finger", seed=0)
        table = softctl.run(make_plant("finger"), rnn, softctl.tasks.sine_steps(dt=tuning.dt), seed=0)
        rows.append((point, tuning.mae, table.mae, rnn.fit_time_ms / 1e3, rnn.report.epochs))
        print(f"  [{k:2d}/{len(every)}] {_describe(point)}: tuning {tuning.mae:.4f}, Table 4.1 {table.mae:.4f}, "
              f"{rnn.fit_time_ms / 1e3:.2f} s, {rnn.report.epochs} epochs", flush=True)
    print("\nranked by the tuning task's MAE (mm), as the procedure ranks:")
    print(f"{'rank':>4} {'learning rate, batch, patience, course':>44} {'tuning':>8} {'Table 4.1':>10} "
          f"{'training':>9} {'epochs':>7}")
    for rank, (point, tuning_mae, table_mae, seconds, epochs) in enumerate(sorted(rows, key=lambda r: r[1]), 1):
        print(f"{rank:4d} {_describe(point):>44} {tuning_mae:8.4f} {table_mae:10.4f} {seconds:9.2f} {epochs:7d}")
    drawn = candidates(space, BUDGET, seed=0)
    winner = min((row for row in rows if row[0] in drawn), key=lambda r: r[1])
    print(f"\nthe procedure's draw of {BUDGET} of these {len(every)} (seed 0) has "
          f"{sum(p['annealing'] == 'constant' for p in drawn)} constant-rate points; its winner: "
          f"{_describe(winner[0])}, tuning {winner[1]:.4f}, Table 4.1 {winner[2]:.4f}, {winner[3]:.2f} s")


def _describe(point: dict) -> str:
    return f"{point['learning_rate']:g}, {point['batch_size']}, {point['patience']}, {point['annealing']}"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=1, metavar="K", help="seeds 0 .. K-1 (default 1: seed 0)")
    parser.add_argument("--grid", action="store_true",
                        help="the search space x the rate's course, run as the tuning procedure runs it (~5 min)")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error("--seeds must be at least 1")
    if args.grid and args.seeds != 1:
        parser.error("--grid runs seed 0, as the procedure does; it takes no --seeds")
    os.environ["SOFTCTL_NO_CACHE"] = "1"        # train every row, not softctl.cache's copy
    if args.grid:
        grid()
        return
    print("RNN, finger, 5000 samples: training (s; compiling apart) against MAE (mm)")
    print(f"{'seed':>4} {'variant':>24} {'training':>9} {'compile':>8} {'epochs':>7} {'best':>5} "
          f"{'val loss':>9} {'Table 4.1':>10} {'tuning':>8}")
    scores: dict[str, list[tuple[float, float, float]]] = {name: [] for name, _ in VARIANTS}
    for seed in range(args.seeds):
        finger = make_plant("finger")
        for name, options in VARIANTS:      # babbling of the finger's kind, from seed (as Table 4.1's)
            rnn = make_controller("rnn", finger, seed=seed, **options)
            table = softctl.run(make_plant("finger"), rnn, softctl.tasks.sine_steps(dt=finger.dt), seed=seed)
            plant = make_plant("finger")
            tuning = softctl.run(plant, rnn, tuning_task(plant, plant.dt), seed=seed)
            report = rnn.report
            scores[name].append((rnn.fit_time_ms / 1e3, table.mae, tuning.mae))
            print(f"{seed:4d} {name:>24} {rnn.fit_time_ms / 1e3:9.2f} {rnn.compile_ms / 1e3:8.2f} "
                  f"{report.epochs:7d} {report.best_epoch:5d} {report.validation_loss:9.2e} "
                  f"{table.mae:10.4f} {tuning.mae:8.4f}", flush=True)
    if args.seeds > 1:
        print(f"\nmeans over seeds 0 .. {args.seeds - 1} (Table 4.1's MAE: min - max)")
        for name, rows in scores.items():
            seconds, table_mae, tuning_mae = np.array(rows).T
            print(f"     {name:>24} {seconds.mean():9.2f} {'':>8} {'':>7} {'':>5} {'':>9} "
                  f"{table_mae.mean():10.4f} {tuning_mae.mean():8.4f}   ({table_mae.min():.4f} - {table_mae.max():.4f})")


if __name__ == "__main__":
    main()
