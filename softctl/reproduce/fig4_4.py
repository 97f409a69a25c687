"""Fig. 4.4: AdapJ under a random disturbance and an obstacle, five Lissajous rounds (Sec. 4.2.3).

    softctl reproduce fig4.4 --out runs/fig4.4

AdapJ (100 babbling samples of Robot 1 at 10 Hz, the tuned options) follows
a 1:2 Lissajous figure five times without a reset (and, beside it, NMPC on the plant's own
model, the model-based reference, through the same rounds and the same disturbance draws): round 1 free; round 2
under a continuous random "pitch" (an external moment on both bending planes,
redrawn every 0.5 s, uniform within +-40 % of the full pressure moment);
round 3 free; round 4 with the obstacle near chamber III; round 5 with it
removed. The paper's finding: the error recovers in rounds 3 and 5, and AdapJ
uses a larger a_v in round 4.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from softctl import tasks
from softctl.experiment import make_controller, make_plant
from softctl.runner import run

__all__ = ["reproduce_fig4_4"]

DISTURBANCE_FRACTION = 0.4     # of the pressure gain
DISTURBANCE_HOLD_S = 0.5


CONDITIONS = ["free", "random disturbance", "free", "obstacle near chamber III", "obstacle removed"]


def _run(name: str, seed: int, progress: bool, preset: str | None):
    """One controller through the five rounds (the same disturbance draws for every controller);
    returns the run, the task, the rounds' windows, the per-round figures and the plant."""
    plant = make_plant("pneumatic", preset=preset, robot=1, dt=0.1, seed=seed)
    controller = make_controller(name, plant, seed=0)
    task = tasks.lissajous(dt=plant.dt)
    rounds = [task.marks[f"round {i}"] for i in range(1, 6)]
    step_of = lambda t_s: int(round(t_s / plant.dt))
    rng = np.random.default_rng(seed)
    scale = DISTURBANCE_FRACTION * plant.params["pressure_gain"]
    hold = step_of(DISTURBANCE_HOLD_S)

    def events(t, p):
        time_s = (t + 1) * p.dt          # the step about to be simulated ends here
        in_round = lambda i: rounds[i - 1][0] < time_s <= rounds[i - 1][1]
        if in_round(2):
            if t % hold == 0:
                dx, dy = rng.uniform(-scale, scale, size=2)
                p.set_params(disturbance_x=dx, disturbance_y=dy)
        else:
            p.set_params(disturbance_x=0.0, disturbance_y=0.0)
        p.set_params(obstacle=1.0 if in_round(4) else 0.0)

    result = run(plant, controller, task, seed=seed, progress=progress, before_step=events)
    t = task.time[1:]
    per_round: list[dict[str, Any]] = []
    for i, (start, end) in enumerate(rounds, 1):
        inside = (t > start) & (t <= end)
        per_round.append({"round": i, "condition": CONDITIONS[i - 1],
                          "mae_mm": float(result.error[inside].mean()),
                          "std_mm": float(result.error[inside].std()),
                          "mean_a_v": float(result.a[inside, 1].mean()),
                          "mean_positive_a_v": float(np.clip(result.a[inside, 1], 0, None).mean())})
    return result, task, rounds, per_round, plant


def _recovery(per_round) -> dict:
    base = per_round[0]["mae_mm"]
    return {"round3_over_round1": per_round[2]["mae_mm"] / base, "round5_over_round1": per_round[4]["mae_mm"] / base}


def reproduce_fig4_4(out: Path, *, seed: int = 1, progress: bool = True, preset: str | None = None,
                     reference: bool = True) -> dict:
    """Fig. 4.4 on Robot 1 in reading ``preset`` (its default if None); with ``reference``, NMPC
    on the plant's own model (not in the paper) runs the same five rounds beside AdapJ, its
    figures under ``"nmpc"`` in ``fig4.4.json``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    result, task, rounds, per_round, plant = _run("adapj", seed, progress, preset)
    doc = {"rounds": per_round, "recovery": _recovery(per_round),
           "paper": {"finding": "errors recover in rounds 3 and 5; a larger a_v in round 4 (Fig. 4.4 C)"},
           "matrices_initial": result.info.get("matrices_initial"),
           "matrices_final": result.info.get("matrices_final")}
    others = {}
    if reference:
        nmpc, _task, _rounds, nmpc_rounds, _plant = _run("nmpc", seed, progress, preset)
        others["nmpc"] = (nmpc, nmpc_rounds)
        doc["nmpc"] = {"rounds": nmpc_rounds, "recovery": _recovery(nmpc_rounds),
                       "qp_failures": nmpc.info.get("qp_failures")}
        nmpc.save(out / "run-nmpc")
    (out / "fig4.4.json").write_text(json.dumps(doc, indent=2) + "\n")
    result.save(out / "run")
    figure(result, task, rounds, per_round, plant.params["obstacle_y"], out / "fig4.4.png", others)
    rows = [{"scenario": f"round {r['round']}", "controller": "adapj", "mae_mm": r["mae_mm"],
             "std_mm": r["std_mm"]} for r in per_round]
    for name, (_result, rounds_of) in others.items():
        rows += [{"scenario": f"round {r['round']}", "controller": name, "mae_mm": r["mae_mm"],
                  "std_mm": r["std_mm"]} for r in rounds_of]
    if progress:
        for r in per_round:
            print(f"  round {r['round']} ({r['condition']}): MAE {r['mae_mm']:.2f} ± {r['std_mm']:.2f} mm, "
                  f"mean a_v {r['mean_a_v']:+.3f}, mean positive a_v {r['mean_positive_a_v']:.3f}")
        for name, (_result, rounds_of) in others.items():
            print(f"  {name}: " + ", ".join(f"round {r['round']} {r['mae_mm']:.2f} mm" for r in rounds_of))
    return {"rows": rows, "paper": [], "files": [str(out / "fig4.4.json"), str(out / "fig4.4.png")]}


def figure(result, task, rounds, per_round, obstacle_y, path: Path, others: dict | None = None) -> Path:
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(15, 6.5), constrained_layout=True)
    grid = fig.add_gridspec(2, 5, height_ratios=[1.3, 1])
    t = task.time
    for i, (start, end) in enumerate(rounds):
        ax = fig.add_subplot(grid[0, i])
        inside = (t >= start) & (t <= end)
        ax.plot(task.sd[inside, 0], task.sd[inside, 1], color="tab:red", lw=1.2, label="target")
        ax.plot(result.s[inside, 0], result.s[inside, 1], color="purple", lw=0.8, label="measured")
        ax.set_aspect("equal")
        ax.set_title(f"round {i + 1}: {per_round[i]['condition']}\nMAE {per_round[i]['mae_mm']:.2f} mm",
                     fontsize=9)
        ax.set_xlabel("x (mm)")
        if i == 0:
            ax.set_ylabel("y (mm)")
            ax.legend(fontsize=7)
        if i == 3:
            ax.axhline(obstacle_y, color="grey", ls=":", lw=1, label="obstacle")
    ax = fig.add_subplot(grid[1, :3])
    ax.plot(t[1:], result.error, lw=0.7, label="AdapJ")
    for name, (other, _rounds) in (others or {}).items():
        ax.plot(t[1:], other.error, lw=0.7, color="black", alpha=0.6, label=f"{name} (the plant's own model)")
    if others:
        ax.legend(fontsize=7, loc="upper right")
    for start, end in rounds[1:2] + rounds[3:4]:
        ax.axvspan(start, end, color="orange", alpha=0.15)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|error| (mm)")
    ax.set_title("(A) tracking error; shaded: disturbance (round 2), obstacle (round 4)", fontsize=9)
    ax = fig.add_subplot(grid[1, 3:])
    colours = ["tab:red", "tab:blue", "tab:red", "purple", "tab:red"]
    ax.bar(range(1, 6), [r["mean_positive_a_v"] for r in per_round], color=colours)
    ax.set_xticks(range(1, 6))
    ax.set_xlabel("round")
    ax.set_ylabel("mean of max(0, a_v)")
    ax.set_title("(C) average a_v (chamber III) per round", fontsize=9)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
