"""Table 4.2 and Fig. 4.3: the rig's comparison, on the simulated pneumatic manipulator (Sec. 4.2.1-4.2.2).

    softctl reproduce table4.2 --out runs/table4.2

Protocol (the paper's): MPC, RNN, IFC and AdapJ x {spiral, star} x {Robot 1
at 10 Hz, 8 Hz, 15 Hz, Robot 2, Robot 3} x 3 trials = 120 runs; then, not in the paper,
NMPC on each scenario's own model (``nmpc``) and on the model calibrated on Robot 1 at 10 Hz
(``nmpc-twin``), 60 runs more. Every
controller is initialised once, on Robot 1 at 10 Hz (seed 0): AdapJ from 100
babbling samples, the others from 5000; none is re-trained per scenario
(AdapJ and MPC keep adapting online within each run, from their initial
fit). The trials differ in the tracker-noise seed. Hyperparameters: the
tuning procedure's choice on the pneumatic plant's tuning task
(``softctl.experiment.TUNED["pneumatic"]``).

The runs go to worker processes (joblib, both cores by default). Plants,
controllers and solvers are built inside each worker; only the trained RNN's
weights travel, as numbers (:meth:`softctl.controllers.RNN.export`).

How far the RNN's and IFC's rows hold from one build to another: their closed loops on the
perturbed manipulator amplify the last bits of the network's arithmetic. The compiled step
(C with ``-march=native -ffast-math``, so it depends on the compiler and the CPU) summing its
dot products in another order, 1e-14 of the finger's MAE, moved a trial here by up to 4.5 %
(2 % at the median) and a row's mean by up to 2.1 %, more than the trials of a row differ
from one another (1.3 % of the mean at the median). AdapJ's and MPC's rows did not move.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from softctl import tasks
from softctl.dataset import babble
from softctl.experiment import babble_kind as default_kind
from softctl.experiment import make_controller, make_plant, reading, tuned, twin_params
from softctl.runner import run

from .report import write_comparison

__all__ = ["reproduce_table4_2", "SCENARIOS", "CONTROLLERS", "PAPER_CONTROLLERS", "PAPER"]

# the paper's four, then the model-based reference (not in the paper)
PAPER_CONTROLLERS = ["mpc", "rnn", "ifc", "adapj"]
CONTROLLERS = PAPER_CONTROLLERS + ["nmpc", "nmpc-twin"]
SCENARIOS = {
    "10Hz": {"robot": 1, "dt": 0.1},
    "8Hz": {"robot": 1, "dt": 0.125},
    "15Hz": {"robot": 1, "dt": 1 / 15},
    "Robot 2": {"robot": 2, "dt": 0.1},
    "Robot 3": {"robot": 3, "dt": 0.1},
}
TASKS: dict[str, Callable[..., tasks.Task]] = {"spiral": tasks.spiral, "star": tasks.star}
TRIALS = (1, 2, 3)
COLOURS = {"mpc": "purple", "rnn": "tab:blue", "ifc": "tab:green", "adapj": "tab:red", "nmpc": "black",
           "nmpc-twin": "grey"}

# Table 4.2 of the paper; its "triangle" rows are our star task.
_PAPER_ERRORS = {
    "spiral-10Hz": [(1.16, .78), (1.26, .53), (1.13, .48), (0.79, .46)],
    "star-10Hz": [(1.38, .68), (1.16, .61), (1.06, .54), (0.92, .53)],
    "spiral-8Hz": [(1.57, .90), (5.24, 4.56), (5.27, 4.39), (0.89, .52)],
    "star-8Hz": [(1.80, .95), (6.65, 4.21), (6.43, 3.95), (1.09, .68)],
    "spiral-15Hz": [(1.28, .85), (1.75, .64), (1.49, .56), (1.23, .89)],
    "star-15Hz": [(1.27, .71), (1.76, .74), (1.43, .62), (1.22, .82)],
    "spiral-Robot 2": [(1.41, .86), (1.34, .64), (1.17, .57), (0.97, .61)],
    "star-Robot 2": [(1.26, .65), (1.31, .58), (1.11, .53), (0.93, .53)],
    "spiral-Robot 3": [(1.31, .89), (2.39, .85), (2.04, .75), (0.81, .49)],
    "star-Robot 3": [(1.43, .76), (2.39, 1.04), (2.01, .90), (0.98, .60)],
}
_PAPER_STEP_MS = {"mpc": 7.03, "rnn": 1.01, "ifc": 1.15, "adapj": 0.35}
PAPER = [{"scenario": scenario, "controller": name, "mae_mm": mae, "std_mm": std,
          "step_time_us_mean": _PAPER_STEP_MS[name] * 1e3}
         for scenario, cells in _PAPER_ERRORS.items()
         for name, (mae, std) in zip(PAPER_CONTROLLERS, cells)]

_WORKER: dict = {}   # per worker process: the controllers, built once


def _controller(name: str, rnn_export: dict, preset: str | None, scenario: str, twin: np.ndarray | None,
                kind: str | None = None):
    """The controller ``name`` as initialised on Robot 1 at 10 Hz (built once per process).

    NMPC knows a model, not data: ``nmpc`` plans on the scenario's own plant (its robot and
    period: the model-based reference), ``nmpc-twin`` on the model calibrated on Robot 1 at
    10 Hz (``twin``, the parameters), at the scenario's period; neither learns online."""
    if name in ("nmpc", "nmpc-twin"):
        key = (name, preset, scenario)
        if key not in _WORKER:
            spec = SCENARIOS[scenario]
            model = make_plant("pneumatic", preset=preset, robot=spec["robot"], dt=spec["dt"])
            controller = make_controller("nmpc", model, seed=0) if name == "nmpc" else \
                make_controller("nmpc", model, seed=0, params=twin)
            controller.name = name
            if name == "nmpc-twin":
                controller.n_fit_samples = 5000
            _WORKER[key] = controller
        return _WORKER[key]
    if (name, preset, kind) not in _WORKER:
        from softctl.controllers import IFC, RNN
        robot1 = make_plant("pneumatic", preset=preset, robot=1, dt=0.1)
        if name in ("rnn", "ifc"):
            rnn = RNN.from_export(rnn_export)
            gain = tuned(reading(robot1), "ifc").get("gain")
            controller = rnn if name == "rnn" else (IFC(rnn) if gain is None else IFC(rnn, gain))
        else:
            controller = make_controller(name, robot1, seed=0, babble_kind=kind)
        _WORKER[(name, preset, kind)] = controller
    return _WORKER[(name, preset, kind)]


def _run_one(name: str, task_name: str, scenario: str, trial: int, rnn_export: dict,
             preset: str | None = None, twin: np.ndarray | None = None, kind: str | None = None) -> dict:
    plant = make_plant("pneumatic", preset=preset, robot=SCENARIOS[scenario]["robot"],
                       dt=SCENARIOS[scenario]["dt"], seed=trial)
    task = TASKS[task_name](dt=plant.dt)
    result = run(plant, _controller(name, rnn_export, preset, scenario, twin, kind), task, seed=trial)
    return {"controller": name, "task": task_name, "scenario": scenario, "trial": trial,
            "error": result.error, "s": result.s, "step_time": result.step_time,
            "summary": result.summary()}


def initial_rnn(preset: str | None = None, rnn_options=None, kind: str | None = None):
    """The RNN every RNN and IFC run of the table starts from: fitted on 5000 babbling samples
    of Robot 1 at 10 Hz (seed 0), read from softctl's cache of trained networks when it is there."""
    robot1 = make_plant("pneumatic", preset=preset, robot=1, dt=0.1)
    return make_controller("rnn", robot1, seed=0, **(rnn_options or {}), babble_kind=kind)


def train_ahead(preset: str | None = None, rnn_options=None):
    """Start :func:`initial_rnn`'s training in a second process (spawned), so that the network
    is in softctl's cache when the table needs it: ``softctl reproduce all`` starts it before
    Table 4.1 and waits for it before this table, and the training then overlaps the other
    reproductions instead of running alone on one core. Returns the process, or None with the
    cache off (the network would not be passed on). Its failure costs nothing: the table then
    trains the network itself, as it would have."""
    import multiprocessing

    from softctl.cache import cache_dir
    if cache_dir() is None:
        return None
    process = multiprocessing.get_context("spawn").Process(target=_train_quietly, args=(preset, rnn_options),
                                                           daemon=True)
    process.start()
    return process


def _train_quietly(preset, rnn_options):
    import contextlib
    import os
    with open(os.devnull, "w") as sink, contextlib.redirect_stdout(sink):
        initial_rnn(preset, rnn_options)


def reproduce_table4_2(out: Path, *, n_jobs: int = 2, progress: bool = True, trials=TRIALS,
                       scenarios=None, rnn_options=None, preset: str | None = None, controllers=None,
                       babble_kind: str | None = None) -> dict:
    """Run the 120 runs; write ``table4.2.json``, ``table4.2.md`` and ``fig4.3.png``.

    ``trials``, ``scenarios`` (names of ``SCENARIOS``) and ``rnn_options``
    (e.g. ``{"max_epochs": 3}``) shrink the protocol for quick checks; the
    defaults are the paper's. ``preset``: the manipulator's reading (its default if None).
    ``controllers``: names of ``CONTROLLERS`` (default: all). ``babble_kind``: every controller
    initialised from this kind of babbling (default: each one's tuned kind).
    """
    scenarios = list(scenarios or SCENARIOS)
    controllers = list(controllers or CONTROLLERS)
    unknown = sorted(set(controllers) - set(CONTROLLERS))
    if unknown:
        raise ValueError(f"unknown controllers {unknown}; choose from {CONTROLLERS}")
    from joblib import Parallel, delayed

    out = Path(out)
    if progress:
        print("  initialising on Robot 1 at 10 Hz (RNN: 5000 samples)", flush=True)
    robot1 = make_plant("pneumatic", preset=preset, robot=1, dt=0.1)
    export = initial_rnn(preset, rnn_options, babble_kind).export()
    twin = None
    if "nmpc-twin" in controllers:
        if progress:
            print("  calibrating the twin on Robot 1's 5000 babbling samples", flush=True)
        twin = twin_params(robot1, 0, 5000, lambda: babble(robot1, 5000, seed=0, kind=default_kind(robot1)))
    jobs = [(name, task, scenario, trial, export, preset, twin, babble_kind)
            for task in TASKS for scenario in scenarios for name in controllers for trial in trials]
    if progress:
        print(f"  {len(jobs)} runs on {n_jobs} worker(s)", flush=True)
    runs = Parallel(n_jobs=n_jobs, verbose=5 if progress else 0)(delayed(_run_one)(*job) for job in jobs)

    rows = []
    for task in TASKS:
        for scenario in scenarios:
            for name in controllers:
                cell = [r for r in runs if (r["task"], r["scenario"], r["controller"]) == (task, scenario, name)]
                errors = np.concatenate([r["error"] for r in cell])
                steps = np.concatenate([r["step_time"] for r in cell])
                first = cell[0]["summary"]
                rows.append({"scenario": f"{task}-{scenario}", "controller": name,
                             "mae_mm": float(errors.mean()), "std_mm": float(errors.std()),
                             "trial_mae_mm": [float(r["error"].mean()) for r in cell],
                             "step_time_us_mean": float(steps.mean() * 1e6),
                             "step_time_us_median": float(np.median(steps) * 1e6),
                             "step_time_us_p99": float(np.percentile(steps, 99) * 1e6),
                             "n_params": first["n_params"], "fit_time_ms": first["fit_time_ms"],
                             "compile_ms": first.get("compile_ms"),
                             "n_fit_samples": first["n_fit_samples"]})
    wins = _lowest_per_row(rows)
    notes = [f"Ours: the simulated PneumaticManipulator, preset {robot1.preset} (tracker noise 0.1 mm), 3 trials per cell "
             "(noise seeds 1-3); MAE and std over the pooled samples of the 3 trials. "
             "Paper: Table 4.2, the real rig; its 'triangle' rows are our star task. Fit time is the first "
             "trial's fit alone, without the C compiling done in it (`compile_ms` in table4.2.json: once "
             "per worker process and shape, so only some cells show it).",
             "Lowest MAE per row, ours: " + ", ".join(f"{k}: {v}" for k, v in wins.items())]
    json_path, md_path = write_comparison(out, "table4.2", rows, PAPER, notes)
    figure(runs, scenarios, out / "fig4.3.png", preset)
    return {"rows": rows, "paper": PAPER, "files": [str(json_path), str(md_path), str(out / "fig4.3.png")]}


def _lowest_per_row(rows) -> dict:
    best: dict[str, tuple[str, float]] = {}
    for row in rows:
        if row["scenario"] not in best or row["mae_mm"] < best[row["scenario"]][1]:
            best[row["scenario"]] = (row["controller"], row["mae_mm"])
    return {k: v[0] for k, v in best.items()}


def figure(runs, scenarios, path: Path, preset: str | None = None) -> Path:
    """Fig. 4.3: per scenario (rows) and task (columns), target and first-trial trajectories."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(scenarios), len(TASKS), figsize=(9, 4.2 * len(scenarios)),
                             constrained_layout=True, squeeze=False)
    first_trial = min(r["trial"] for r in runs)
    for i, scenario in enumerate(scenarios):
        spec = SCENARIOS[scenario]
        plant = make_plant("pneumatic", preset=preset, robot=spec["robot"], dt=spec["dt"])
        workspace = babble(plant, 2000, seed=0).s
        for j, task_name in enumerate(TASKS):
            ax = axes[i, j]
            ax.scatter(workspace[:, 0], workspace[:, 1], s=2, color="lightblue", alpha=0.5, lw=0)
            task = TASKS[task_name](dt=spec["dt"])
            for r in runs:
                if (r["task"], r["scenario"], r["trial"]) == (task_name, scenario, first_trial):
                    ax.plot(r["s"][:, 0], r["s"][:, 1], color=COLOURS[r["controller"]], lw=0.9,
                            label=f"{r['controller']} ({r['error'].mean():.2f} mm)")
            ax.plot(task.sd[:, 0], task.sd[:, 1], "k--", lw=1.0, label="target")
            ax.set_aspect("equal")
            ax.set_title(f"{task_name}, {scenario}", fontsize=10)
            ax.set_xlabel("x (mm)")
            ax.set_ylabel("y (mm)")
            ax.legend(fontsize=6, loc="lower right")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
