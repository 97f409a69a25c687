"""The RNN's training time against its accuracy, by Adam's learning-rate schedule (issue 16).

    python benchmarks/study_rnn_schedule.py [--seeds K]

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
"""

from __future__ import annotations

import argparse
import os

import numpy as np

import softctl
from softctl.experiment import make_controller, make_plant
from softctl.tuning import tuning_task

# (name, options over the finger's tuned ones)
VARIANTS = [
    ("tuned: constant 1e-3", {}),
    ("cosine 1e-2, 40 epochs", {"schedule": "cosine", "learning_rate": 1e-2, "max_epochs": 40}),
    ("cosine 3e-3, 40 epochs", {"schedule": "cosine", "learning_rate": 3e-3, "max_epochs": 40}),
    ("cosine 1e-2, 60 epochs", {"schedule": "cosine", "learning_rate": 1e-2, "max_epochs": 60}),
    ("cosine 5e-3, 60 epochs", {"schedule": "cosine", "learning_rate": 5e-3, "max_epochs": 60}),
    ("cosine 1e-2, 80 epochs", {"schedule": "cosine", "learning_rate": 1e-2, "max_epochs": 80}),
]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=1, metavar="K", help="seeds 0 .. K-1 (default 1: seed 0)")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error("--seeds must be at least 1")
    os.environ["SOFTCTL_NO_CACHE"] = "1"        # train every row, not softctl.cache's copy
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
