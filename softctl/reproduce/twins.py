"""Do softctl's twins predict a closed loop? Issue 34's check on simulated truths.

    softctl reproduce twins --out runs/twins

Not a result of the paper: the check a rig user makes before trusting a twin, made where the
truth is known. For each truth (the manipulator's ``"rig"`` reading as Robots 1, 2 and 3, and
its ``"smooth"`` reading):

1. babble 5000 random-walk samples on the truth (seed 0), as one would on a rig;
2. build the twins from those samples alone, as a user would, knowing nothing of the truth:
   ``calibrated`` (``softctl calibrate``: the default parameters from the default reading,
   Robot 1 ``"rig"``, then the noise by prediction error), ``arx`` (``softctl identify``,
   orders 1-4) and ``subspace`` (``identify --structure subspace``, orders 2-6);
3. fit each controller on the truth (the paper's initialisation: AdapJ, MPC and the Jacobian
   from their babbling; NMPC plans on the calibrated model) and save it as a controller file;
4. record one run of each on the truth (noise seed 100) on the spiral and the star, and
   ``softctl validate`` it on each twin over 5 noise draws.

The goal (issue 34): a predicted mean MAE within 15 % of the recorded one, on the calibrated
twin for every controller and on the identified twins for the linear ones (AdapJ, MPC,
Jacobian). ``twins.json`` holds every row; ``twins.md`` the table; ``twins.png`` the ratios.
A recorded run is one noise draw: its MAE itself moves by a few per cent from draw to draw
(``truth_mae_std_mm``, the truth's own spread over the same seeds, is beside it).
"""

from __future__ import annotations

import json
import tempfile
from functools import partial
from pathlib import Path

import numpy as np

__all__ = ["reproduce_twins", "TRUTHS", "CONTROLLERS", "TWINS", "GOAL"]

TRUTHS = {"Robot 1": ("rig", 1), "Robot 2": ("rig", 2), "Robot 3": ("rig", 3), "smooth": ("smooth", 1)}
CONTROLLERS = ("adapj", "mpc", "jacobian", "nmpc")
LINEAR = ("adapj", "mpc", "jacobian")
TWINS = ("calibrated", "arx", "subspace")
TASKS = ("spiral", "star")
GOAL = 0.15
RECORDING_SEED = 100


def _identified(model, seed: int):
    from softctl.models.identified import IdentifiedPlant
    return IdentifiedPlant(model, seed=seed)


def _twins(data, which, progress) -> dict:
    """``name -> (seed -> plant)`` for each twin in ``which`` built from ``data`` alone, their
    reports, and the calibrated twin's options (NMPC's model)."""
    from softctl.experiment import make_plant
    from softctl.identification import identify
    from softctl.models import calibrate

    factories, about, options = {}, {}, {}
    if "calibrated" in which or "nmpc" in which:
        start = make_plant("pneumatic")             # what a user starts from: Robot 1, "rig"
        cal = calibrate(start, data, noise=True)
        options = {**cal["params"], **(cal["noise"] or {}).get("plant_options", {})}
        if progress:
            progress(f"calibrated: {', '.join(f'{k}={v:.3g}' for k, v in options.items())}"
                     + (f"; on a bound: {[b['param'] for b in cal['at_bound']]}" if cal["at_bound"] else ""))
        factories["calibrated"] = lambda seed: make_plant("pneumatic", seed=seed, **options)
        about["calibrated"] = {"params": cal["params"], "noise": (cal["noise"] or {}).get("plant_options"),
                               "at_bound": [b["param"] for b in cal["at_bound"]],
                               "fit_percent_free_run": cal["fit_percent_free_run"],
                               "ipopt": f"{cal['solver']['status']}, {cal['solver']['iterations']} iterations"}
    for twin, orders, structure in (("arx", (1, 2, 3, 4), "arx"), ("subspace", (2, 3, 4, 5, 6), "subspace")):
        if twin in which:
            report = identify(data, orders=orders, structure=structure)
            factories[twin] = partial(_identified, report["innovations"])
            about[twin] = {"order": report["chosen"]["order"], "fit_percent_free_run": report["fit_percent_free_run"]}
    return {"factories": factories, "about": about, "calibrated_options": options}


def _truth_rows(truth: str, samples: int, controllers, tasks_, seeds: int, twins, progress) -> dict:
    from softctl.dataset import babble
    from softctl.experiment import make_plant

    preset, robot = TRUTHS[truth]
    say = (lambda line: print(f"  {truth}: {line}", flush=True)) if progress else None
    truth_plant = lambda seed: make_plant("pneumatic", preset=preset, robot=robot, seed=seed)
    data = babble(truth_plant(0), samples, seed=0, kind="walk")
    built = _twins(data, set(twins) | set(controllers), say)
    with tempfile.TemporaryDirectory(prefix="softctl-twins-") as folder:
        rows = _validated(truth, truth_plant, built, Path(folder), controllers, tasks_, seeds, twins, say)
    return {"rows": rows, "twins": built["about"]}


def _validated(truth, truth_plant, built, folder: Path, controllers, tasks_, seeds, twins, say) -> list:
    """Each controller recorded on the truth and validated on each twin (the module docstring's 3-4)."""
    from softctl import tasks as task_module
    from softctl.controller_files import load_controller, save_controller
    from softctl.experiment import make_controller, make_plant
    from softctl.runner import run
    from softctl.validation import validate

    rows = []
    for name in controllers:
        if name == "nmpc":          # plans on the calibrated model, as it would on the rig
            model = make_plant("pneumatic", **built["calibrated_options"])
            fresh = lambda model=model: make_controller("nmpc", model, seed=0)
        else:
            path = save_controller(make_controller(name, truth_plant(0), seed=0), folder / f"{name}.json")
            fresh = lambda path=path: load_controller(path)
        for task_name in tasks_:
            task = getattr(task_module, task_name)(dt=0.1)
            recording = run(truth_plant(RECORDING_SEED), fresh(), task, seed=RECORDING_SEED)
            truth_check = validate(recording, truth_plant, fresh, seeds=seeds)
            for twin in twins:
                report = validate(recording, built["factories"][twin], fresh, seeds=seeds)
                rows.append({"truth": truth, "controller": name, "task": task_name, "twin": twin,
                             "measured_mae_mm": report["measured_mae_mm"],
                             "predicted_mae_mm": report["predicted_mae_mm"],
                             "predicted_mae_std_mm": report["predicted_mae_std_mm"],
                             "ratio": report["ratio"], "fit_percent": report["fit_percent"],
                             "truth_mae_mm": truth_check["predicted_mae_mm"],
                             "truth_mae_std_mm": truth_check["predicted_mae_std_mm"],
                             "in_goal": bool(abs(report["ratio"] - 1) <= GOAL),
                             "goal_applies": twin == "calibrated" or name in LINEAR})
                if say:
                    say(f"{name} {task_name} on the {twin} twin: measured {report['measured_mae_mm']:.3f}, "
                        f"predicted {report['predicted_mae_mm']:.3f} mm (ratio {report['ratio']:.3f})")
    return rows


def reproduce_twins(out: Path, *, truths=None, controllers=None, tasks=TASKS, samples: int = 5000,
                    seeds: int = 5, twins=TWINS, n_jobs: int = 2, progress: bool = True) -> dict:
    """Run the check (module docstring); write ``twins.json``, ``twins.md`` and ``twins.png``.

    ``truths`` (names of ``TRUTHS``), ``controllers``, ``tasks``, ``samples``, ``seeds`` and
    ``twins`` shrink it for quick checks; the defaults are the full table."""
    from joblib import Parallel, delayed

    truths = list(truths or TRUTHS)
    controllers = list(controllers or CONTROLLERS)
    for given, known, what in ((truths, TRUTHS, "truths"), (controllers, CONTROLLERS, "controllers"),
                               (list(tasks), TASKS, "tasks"), (list(twins), TWINS, "twins")):
        unknown = sorted(set(given) - set(known))
        if unknown:
            raise ValueError(f"unknown {what} {unknown}; choose from {list(known)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if progress:
        print(f"  {len(truths)} truths x {len(controllers)} controllers x {len(tasks)} tasks, "
              f"{len(twins)} twins each, {seeds} seeds; a calibration per truth takes minutes", flush=True)
    done = Parallel(n_jobs=min(n_jobs, len(truths)), verbose=10 if progress else 0)(
        delayed(_truth_rows)(truth, samples, controllers, list(tasks), seeds, list(twins), progress)
        for truth in truths)
    rows = [row for d in done for row in d["rows"]]
    about = {truth: d["twins"] for truth, d in zip(truths, done)}
    applies = [r for r in rows if r["goal_applies"]]
    summary = {"goal": f"|ratio - 1| <= {GOAL:.0%} (calibrated twin: every controller; identified: "
                       f"{', '.join(LINEAR)})",
               "met": sum(r["in_goal"] for r in applies), "of": len(applies)}
    (out / "twins.json").write_text(json.dumps({"rows": rows, "twins": about, "summary": summary,
                                                "samples": samples, "seeds": seeds}, indent=2) + "\n")
    (out / "twins.md").write_text(markdown(rows, about, summary))
    figure(rows, out / "twins.png")
    return {"rows": rows, "twins": about, "summary": summary,
            "files": [str(out / "twins.json"), str(out / "twins.md"), str(out / "twins.png")]}


def markdown(rows, about, summary) -> str:
    from softctl._markdown import markdown_row

    twins = list(dict.fromkeys(r["twin"] for r in rows))
    lines = [markdown_row(["truth", "controller", "task", "measured (mm)", "truth's mean ± std (mm)"]
                          + [f"{t}: predicted (ratio)" for t in twins]),
             "|" + "---|" * (5 + len(twins))]
    keys = list(dict.fromkeys((r["truth"], r["controller"], r["task"]) for r in rows))
    for key in keys:
        cell = {r["twin"]: r for r in rows if (r["truth"], r["controller"], r["task"]) == key}
        first = next(iter(cell.values()))
        lines.append(markdown_row(list(key) + [f"{first['measured_mae_mm']:.3f}",
                                               f"{first['truth_mae_mm']:.3f} ± {first['truth_mae_std_mm']:.3f}"]
                                  + [f"{cell[t]['predicted_mae_mm']:.3f} ({cell[t]['ratio']:.2f})"
                                     + ("" if cell[t]["in_goal"] or not cell[t]["goal_applies"] else " ✗")
                                     for t in twins]))
    lines.append("")
    lines.append(f"- Goal: {summary['goal']}; met in {summary['met']} of {summary['of']} cells (✗: missed).")
    for truth, twins_of in about.items():
        cal = twins_of.get("calibrated", {})
        lines.append(f"- {truth}: calibrated {', '.join(f'{k} {v:.3g}' for k, v in cal.get('params', {}).items())}"
                     + (f" (on a bound: {', '.join(cal['at_bound'])})" if cal.get("at_bound") else "")
                     + (f", IPOPT {cal['ipopt']}" if cal.get("ipopt") else "")
                     + "".join(f"; {t} order {twins_of[t]['order']}" for t in ("arx", "subspace") if t in twins_of))
    return "\n".join(lines) + "\n"


def figure(rows, path: Path) -> Path:
    """The ratio predicted / measured of each cell, per twin, with the goal's band."""
    import matplotlib.pyplot as plt

    twins = list(dict.fromkeys(r["twin"] for r in rows))
    keys = list(dict.fromkeys((r["truth"], r["controller"], r["task"]) for r in rows))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.32 * len(keys) + 2), 4), constrained_layout=True)
    ax.axhspan(1 - GOAL, 1 + GOAL, color="0.9", label=f"goal: within {GOAL:.0%}")
    for j, twin in enumerate(twins):
        ratios = [next(r["ratio"] for r in rows if (r["truth"], r["controller"], r["task"]) == k and r["twin"] == twin)
                  for k in keys]
        ax.plot(np.arange(len(keys)) + (j - 1) * 0.2, ratios, "o", ms=4, label=f"{twin} twin")
    ax.set_xticks(range(len(keys)), [f"{t} {c} {k}" for t, c, k in keys], rotation=90, fontsize=6)
    ax.set_ylabel("predicted / measured MAE")
    ax.axhline(1, color="k", lw=0.6)
    ax.legend(fontsize=7)
    ax.set_title("does the twin predict the closed loop? (recorded on the truth, replayed on each twin)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
