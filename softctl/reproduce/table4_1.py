"""Table 4.1 and Fig. 4.1: six controllers on the simulated finger's sine-steps task (Sec. 4.1.1),
and NMPC, the model-based reference (not in the paper).

    softctl reproduce table4.1 --out runs/table4.1

Protocol: the default :class:`~softctl.models.PseudoRigidFinger` (noise-free),
:func:`softctl.tasks.sine_steps`, seed 0. Each controller is initialised the
paper's way with the paper's amount of data (AdapJ and RNN_100: the first 100
babbling samples; MPC, RNN and IFC: 5000; Jacobian: one increment per
actuator) and runs with the hyperparameters the tuning procedure
(:mod:`softctl.tuning`, on the tuning task) chose for the finger's reading
(``softctl.experiment.TUNED``, applied by ``make_controller``). IFC uses the RNN's trained network, so its training time is the
RNN's, as in the paper. Then NMPC on the plant's own model (``nmpc``) and on the model
``softctl calibrate`` estimates from the RNN's 5000 babbling samples (``nmpc-twin``): how far
AdapJ, which knows nothing of the plant, stands from a controller that knows it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from softctl import tasks
from softctl.experiment import make_controller, make_plant
from softctl.runner import run

from .report import write_comparison

__all__ = ["reproduce_table4_1", "PAPER", "ORDER", "PAPER_ORDER", "COLOURS"]

# the paper's six, then the model-based reference (not in the paper): NMPC on the plant's own
# model, and on the model calibrated from the RNN's 5000 babbling samples
PAPER_ORDER = ["jacobian", "mpc", "rnn", "ifc", "rnn_100", "adapj"]
ORDER = PAPER_ORDER + ["nmpc", "nmpc-twin"]
SINE_END_S = 250.0   # sine_steps(): the sinusoid, then the holds
# Fig. 4.1's colours.
COLOURS = {"jacobian": "gold", "mpc": "magenta", "rnn": "tab:blue", "ifc": "tab:green",
           "rnn_100": "cyan", "adapj": "tab:red", "nmpc": "black", "nmpc-twin": "grey"}

# Table 4.1 of the paper: error (mm), computational time (ms), parameters, training time (ms).
_PAPER = {
    "jacobian": (7.31, 13.31, 0.01, 1, 1.36),
    "mpc": (7.48, 11.02, 1.89, 4, 2.62),
    "rnn": (2.34, 6.81, 0.25, 13089, 219.17),
    "ifc": (1.99, 6.87, 0.26, 13090, 219.17),
    "rnn_100": (8.48, 10.84, 0.25, 13089, 78.29),
    "adapj": (0.30, 0.56, 0.04, 3, 2.02),
}
PAPER = [{"scenario": "sine-steps", "controller": name, "mae_mm": mae, "std_mm": std,
          "step_time_us_mean": ms * 1e3, "n_params": n, "fit_time_ms": fit}
         for name, (mae, std, ms, n, fit) in _PAPER.items()]


def reproduce_table4_1(out: Path, *, seed: int = 0, progress: bool = True, preset: str | None = None,
                       babble_kind: str | None = None) -> dict:
    """Run the comparison on the finger in reading ``preset`` (its default if None); write
    ``table4.1.json``, ``table4.1.md``, ``fig4.1.png`` and each run. ``babble_kind``: every
    controller initialised from this kind of babbling (default: each one's tuned kind)."""
    out = Path(out)
    plant = make_plant("finger", preset=preset)
    task = tasks.sine_steps(dt=plant.dt)
    results, rows = {}, []
    for name in ORDER:
        if progress:
            print(f"  {name}: initialising", flush=True)
        controller = make_controller(name, plant, seed=seed, babble_kind=babble_kind)
        result = run(plant, controller, task, seed=seed, progress=progress)
        result.save(out / "runs" / name)
        results[name] = result
        row = {"scenario": "sine-steps", **result.summary()}
        row["controller"] = name
        # where the error comes from: the sinusoid, and the holds with their steps
        sine = task.time[1:] <= SINE_END_S
        row["mae_sine_mm"] = float(result.error[sine].mean())
        row["mae_holds_mm"] = float(result.error[~sine].mean())
        rows.append(row)
        if progress:
            print(f"  {name}: MAE {result.mae:.3f} ± {result.std:.3f} mm, "
                  f"{row['step_time_us_mean']:.1f} us/step, fit {row['fit_time_ms']:.1f} ms", flush=True)
    notes = [
        f"Ours: noise-free PseudoRigidFinger (preset {plant.preset}, {1 / plant.dt:g} Hz), sine-steps task, seed 0; "
        "paper: Table 4.1 (i5-12500H PC). Step time is the mean wall time of `act`. Fit time is the fit "
        "alone; the compiling within it (a compiled path's C, the RNN trainer's XLA; once per process and "
        "shape) is apart, "
        "`compile_ms` in table4.1.json: "
        + ", ".join(f"{r['controller']} {r.get('compile_ms') or 0:.0f} ms" for r in rows) + ".",
        "MAE over the sinusoid (0-250 s) / over the holds and their steps (250-500 s), mm: "
        + ", ".join(f"{r['controller']} {r['mae_sine_mm']:.3f} / {r['mae_holds_mm']:.3f}" for r in rows),
    ]
    json_path, md_path = write_comparison(out, "table4.1", rows, PAPER, notes)
    figure(results, task, out / "fig4.1.png")
    return {"rows": rows, "paper": PAPER, "files": [str(json_path), str(md_path), str(out / "fig4.1.png")]}


def figure(results: dict, task, path: Path) -> Path:
    """Fig. 4.1: (A) the whole task, (B) the hold at 26 mm, (C) the transition -52 -> 78 mm."""
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(14, 8), constrained_layout=True)
    grid = fig.add_gridspec(2, 2, height_ratios=[1.1, 1])
    panels = {"A": fig.add_subplot(grid[0, :]), "B": fig.add_subplot(grid[1, 0]),
              "C": fig.add_subplot(grid[1, 1])}
    windows = {"B": task.marks["hold 26"], "C": task.marks["transition -52 -> 78"]}
    t = task.time
    for key, ax in panels.items():
        for name, result in results.items():
            ax.plot(t, result.s[:, 0], color=COLOURS.get(name), lw=1.0 if key == "A" else 1.4,
                    label=f"{name} ({result.mae:.2f} mm)")
        ax.plot(t, task.sd[:, 0], "k:", lw=1.5, label="target")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("tip x (mm)")
        ax.grid(alpha=0.3)
        if key in windows:
            start, end = windows[key]
            if key == "B":
                start, end = start - 2.0, start + 20.0
            ax.set_xlim(start, end)
            inside = (t >= start) & (t <= end)
            values = np.concatenate([r.s[inside, 0] for r in results.values()] + [task.sd[inside, 0]])
            pad = 0.08 * (np.ptp(values) + 1.0)
            ax.set_ylim(values.min() - pad, values.max() + pad)
            panels["A"].axvspan(start, end, color="red", alpha=0.08)
    panels["A"].legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    panels["A"].set_title("(A) sine-steps task, all controllers")
    panels["B"].set_title("(B) holding 26 mm")
    panels["C"].set_title("(C) abrupt transition from -52 mm to 78 mm")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
