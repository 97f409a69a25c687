"""The RNN's training time against its accuracy, by Adam's learning-rate schedule (issue 16).

    python benchmarks/study_rnn_schedule.py

Trains the RNN of Table 4.1 (the finger's 5000 babbling samples, seed 0) with the tuned recipe
(Adam at a constant 1e-3, early stopping with patience 30), then with the rate annealed over
a fixed number of epochs (``schedule="cosine"``, :func:`softctl.controllers.rnn_training.learning_rate_at`),
and prints, side by side in one run: the training time (the fit alone, as the benchmark's row;
the compiling apart), the epochs, the best validation loss, and the MAE on Table 4.1's
sine-steps task and on the tuning task the recipe was chosen on. softctl's cache is off: every
row trains. About two minutes on a 2-core CPU.

The tuned recipe stays the default: a schedule fast enough for ``bench_core.py``'s 3 s goal
scores a higher MAE on both tasks here.
"""

from __future__ import annotations

import os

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


def main() -> None:
    os.environ["SOFTCTL_NO_CACHE"] = "1"        # train every row, not softctl.cache's copy
    finger = make_plant("finger")
    data = softctl.babble(finger, 5000, seed=0)
    print("RNN, finger, 5000 samples, seed 0: training (s; compiling apart) against MAE (mm)")
    print(f"{'variant':>24} {'training':>9} {'compile':>8} {'epochs':>7} {'best':>5} {'val loss':>9} "
          f"{'Table 4.1':>10} {'tuning':>8}")
    for name, options in VARIANTS:
        rnn = make_controller("rnn", finger, data=data, **options)
        table = softctl.run(make_plant("finger"), rnn, softctl.tasks.sine_steps(dt=finger.dt), seed=0)
        plant = make_plant("finger")
        tuning = softctl.run(plant, rnn, tuning_task(plant, plant.dt), seed=0)
        report = rnn.report
        print(f"{name:>24} {rnn.fit_time_ms / 1e3:9.2f} {rnn.compile_ms / 1e3:8.2f} {report.epochs:7d} "
              f"{report.best_epoch:5d} {report.validation_loss:9.2e} {table.mae:10.4f} {tuning.mae:8.4f}",
              flush=True)


if __name__ == "__main__":
    main()
