"""The hyperparameter tuning procedure every controller goes through.

The procedure, the same for each controller:

1. A controller has a **search space**: a grid of candidate settings
   (``SEARCH_SPACES``). If the grid has more points than the **budget**
   (``BUDGET`` = 18 closed-loop runs, the same for every controller), a
   seeded random subset of ``BUDGET`` points is taken; a smaller grid is run
   whole.
2. Each candidate is initialised the paper's way on the **plant reading** tuned for
   (``softctl.experiment.reading``: a plant in one of its presets)
   (motor babbling with seed 0, the paper's number of samples) and run on the
   **tuning task** :func:`softctl.tasks.tuning` (1-D; 2-D:
   :func:`softctl.tasks.tuning_2d`), which is not a scored task (different
   shape, different levels, different length).
3. The candidate with the lowest MAE wins (ties: the first in grid order).
   Each candidate runs once, from seed 0; ``seeds`` (``softctl tune --seeds K``) runs it
   from K seeds and ranks by the mean, to show whether a winner wins by more than the
   seeds' spread (:func:`tune`).
   The winners are ``softctl.experiment.TUNED``, which ``make_controller``
   (and so the CLI and the reproductions) applies; ``softctl tune
   --controller NAME`` regenerates them. IFC is tuned on RNN's tuned network
   (its own hyperparameter is the gain); RNN_100 is tuned like RNN, on its
   100 samples; NMPC's twin (``nmpc-twin``) runs with NMPC's winners.
4. **The excitation** a controller is initialised from is a setting too (issue 34): step 1
   runs every candidate under the reading's default kind of babbling
   (``softctl.experiment.babble_kind``); then the winner runs once under each kind of
   ``KINDS`` (``"hold"``, ``"walk"``, ``"prbs"``, ``"multisine"``: three new runs, the default
   kind's being step 1's own, the same for every controller that babbles), and the lowest MAE's
   kind joins the winner as ``babble_kind``.
   The Jacobian (it probes the plant) and NMPC (it knows a model) do not babble and have no
   such stage; IFC's network is RNN's, so it takes RNN's kind.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import tasks
from .experiment import babble_kind, make_controller, make_plant, reading
from .runner import run

__all__ = ["BUDGET", "KINDS", "SEARCH_SPACES", "TuningResult", "candidates", "trial_run", "tune", "tune_kind"]

BUDGET = 18
# step 4: the excitations a winner is run under (softctl.babble's kinds)
KINDS = ("hold", "walk", "prbs", "multisine")
BABBLING = ("adapj", "mpc", "rnn", "rnn_100")

_RNN_SPACE = {"learning_rate": [1e-3, 3e-3, 1e-2], "batch_size": [32, 64, 128],
              "patience": [10, 30]}

SEARCH_SPACES: dict[str, dict[str, Any]] = {
    "adapj": {"rule": ["lm", "nlms", "rls"],
              "trust_radius": [1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 1e-2]},
    "jacobian": {"form": ["qp", "inverse"], "settle_steps": [1, 3, 10],
                 "beta": [(1.0, 1e-4), (1.0, 1e-2), (1.0, 1.0)]},
    "mpc": {"horizon": [3, 5, 10], "r_weight": [1.0, 10.0, 100.0], "window": [10, 50]},
    "rnn": _RNN_SPACE,
    "rnn_100": _RNN_SPACE,
    # the network is RNN's (tuned defaults); IFC's own hyperparameter is its gain
    "ifc": {"gain": [float(g) for g in np.round(np.geomspace(1e-3, 1.0, BUDGET), 5)]},
    # the model is the plant's; what is tuned is the horizon and the weights (the twin,
    # nmpc-twin, runs with nmpc's winners, as IFC with RNN's network)
    "nmpc": {"horizon": [5, 10, 20], "r_weight": [0.01, 0.1, 1.0, 10.0, 100.0], "disturbance": [True, False]},
}


@dataclass
class TuningResult:
    controller: str
    plant: str
    best: dict
    trials: list          # [{"params": {...}, "mae_mm": ..., "std_mm": ..., "seconds": ...}]
    seeds: int = 1        # each candidate's runs (tune's seeds)
    kind_trials: list | None = None   # step 4: [{"babble_kind", "mae_mm", "seconds"}], one per KINDS

    def to_dict(self) -> dict:
        record = {"controller": self.controller, "plant": self.plant, "best": self.best,
                  "budget": BUDGET, "task": "tuning" if self.plant.startswith("finger") else "tuning-2d",
                  "trials": self.trials}
        if self.kind_trials is not None:
            record["kind_trials"] = self.kind_trials
        return record if self.seeds == 1 else {**record, "seeds": self.seeds}

    def margin(self) -> tuple[float, float] | None:
        """With several seeds: the runner-up's mean MAE minus the winner's (mm), and the
        winner's standard deviation over the seeds (mm); None with one seed or one candidate."""
        if self.seeds == 1 or len(self.trials) < 2:
            return None
        first, second = sorted(self.trials, key=lambda t: t["mae_mm"])[:2]
        return second["mae_mm"] - first["mae_mm"], first["mae_sd_mm"]


def candidates(space: dict, budget: int = BUDGET, seed: int = 0) -> list[dict]:
    """The grid of ``space`` in order, or a seeded random ``budget`` of it."""
    keys = list(space)
    grid = [dict(zip(keys, values)) for values in itertools.product(*(space[k] for k in keys))]
    if len(grid) <= budget:
        return grid
    pick = np.sort(np.random.default_rng(seed).choice(len(grid), size=budget, replace=False))
    return [grid[i] for i in pick]


def tuning_task(plant, dt: float):
    """The plant's tuning task: :func:`tasks.tuning` in 1-D, :func:`tasks.tuning_2d` in 2-D."""
    return tasks.tuning(dt=dt) if plant.state_dim == 1 else tasks.tuning_2d(dt=dt)


def trial_run(controller: str, params: dict, *, plant: str = "finger", preset: str | None = None,
              seed: int = 0, plant_options: dict | None = None):
    """One candidate's run in the procedure (step 2 of this module's docstring): ``controller``
    with ``params`` over its defaults, initialised on a fresh ``plant`` (in ``preset``) from
    ``seed``, then run on the tuning task from ``seed``; returns the run's
    :class:`softctl.runner.Result` and the controller (trained, for a study to run further).
    ``plant_options``: the plant's parameters and noise over the reading's (a twin's)."""
    p = make_plant(plant, preset=preset, **(plant_options or {}))
    # step 1 runs under the reading's default excitation, whatever kind TUNED holds now; IFC's
    # network is RNN's tuned one, its kind included (make_controller)
    if controller in BABBLING:
        params = {"babble_kind": babble_kind(p), **params}
    c = make_controller(controller, p, seed=seed, **params)
    return run(p, c, tuning_task(p, p.dt), seed=seed), c


def check_seeds(seeds) -> int:
    """``seeds`` as an int, or a ValueError unless it is a whole number >= 1."""
    if int(seeds) != seeds or seeds < 1:
        raise ValueError(f"seeds must be a whole number >= 1, got {seeds!r}")
    return int(seeds)


def tune(controller: str, *, plant: str = "finger", preset: str | None = None, budget: int = BUDGET,
         seed: int = 0, seeds: int = 1, progress=None, plant_options: dict | None = None) -> TuningResult:
    """Run the procedure of this module's docstring for one controller on one plant reading
    (``preset``: one of ``softctl.experiment.PRESETS[plant]``, the default if None).

    ``seeds`` > 1 runs each candidate from ``seeds`` seeds (``seed``, ``seed + 1``, ...: the
    babbling, the controller's own and the plant's noise) and ranks the candidates by their
    mean MAE; each trial then also has ``mae_mm_by_seed`` and ``mae_sd_mm`` (the sample standard
    deviation over the seeds). It costs ``seeds`` times the runs, and shows whether a winner
    wins by more than the seeds' spread: on the manipulator, the Jacobian's candidates spread
    by 5-10 mm (sd over 8 seeds) where the best three means lie within 1 mm. The records in
    ``docs/tuning`` and ``softctl.experiment.TUNED`` are the one-seed procedure's.
    ``plant_options`` (a twin's parameters and noise, as ``--plant-params`` gives them) tune on
    a twin, as a user would before going to the rig."""
    space = SEARCH_SPACES.get(controller)
    if space is None:
        raise KeyError(f"no search space for {controller!r}; have {sorted(SEARCH_SPACES)}")
    seeds = check_seeds(seeds)
    trials: list[dict[str, Any]] = []
    for params in candidates(space, budget, seed):
        start = time.perf_counter()
        results = [trial_run(controller, params, plant=plant, preset=preset, seed=seed + k,
                             plant_options=plant_options)[0]
                   for k in range(seeds)]
        by_seed = [r.mae for r in results]
        trial = {"params": params, "mae_mm": float(np.mean(by_seed)),
                 "std_mm": float(np.mean([r.std for r in results])), "seconds": time.perf_counter() - start}
        if seeds > 1:
            trial["mae_mm_by_seed"], trial["mae_sd_mm"] = by_seed, float(np.std(by_seed, ddof=1))
        trials.append(trial)
        if progress:
            progress(trials[-1])
    winner = min(trials, key=lambda t: t["mae_mm"])
    best, kind_trials = winner["params"], None
    if controller in BABBLING:
        kind, kind_trials = tune_kind(controller, best, winner["mae_mm"], plant=plant, preset=preset, seed=seed,
                                      seeds=seeds, progress=progress, plant_options=plant_options)
        best = {**best, "babble_kind": kind}
    which = reading(make_plant(plant, preset=preset)) + ("+twin" if plant_options else "")
    return TuningResult(controller, which, best, trials, seeds, kind_trials)


def tune_kind(controller: str, best: dict, best_mae: float, *, plant: str = "finger", preset: str | None = None,
              seed: int = 0, seeds: int = 1, progress=None, plant_options: dict | None = None) -> tuple[str, list]:
    """Step 4 of the procedure: ``best`` (step 1's winner, ``best_mae`` its MAE under the
    reading's default kind) run under each kind of ``KINDS``; returns the kind with the lowest
    MAE (ties: the first in ``KINDS``) and the trials. The default kind's run is step 1's."""
    default = babble_kind(make_plant(plant, preset=preset))
    trials: list[dict[str, Any]] = []
    for kind in KINDS:
        start = time.perf_counter()
        if kind == default:
            mae = best_mae
        else:
            mae = float(np.mean([trial_run(controller, {**best, "babble_kind": kind}, plant=plant, preset=preset,
                                           seed=seed + k, plant_options=plant_options)[0].mae
                                 for k in range(seeds)]))
        trials.append({"babble_kind": kind, "mae_mm": mae, "seconds": time.perf_counter() - start,
                       "step_1": kind == default})
        if progress:
            progress({"params": {**best, "babble_kind": kind}, "mae_mm": mae, "seconds": trials[-1]["seconds"]})
    return str(min(trials, key=lambda t: t["mae_mm"])["babble_kind"]), trials
