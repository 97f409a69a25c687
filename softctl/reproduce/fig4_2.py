"""Fig. 4.2: stiffness and damping sweeps on the finger, and how AdapJ's matrices adapt (Sec. 4.1.2).

    softctl reproduce fig4.2 --out runs/fig4.2

All six controllers of Table 4.1 are initialised on the default finger (ratio
1) and not re-trained; each then runs the sine-steps task on a finger whose
bending stiffness, or damping, is the default times a ratio (seven ratios,
0.5 to 2, evenly spaced in log). The actuation gain stays the default's, so a
stiffer finger bends less. The runs are a :mod:`softctl.sweep` on both cores;
its case files make an interrupted reproduction resume.

The report checks the paper's claims about the trends of AdapJ's matrices
(run averages, and at the end of the run) with Spearman's rank correlation.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import spearmanr

from softctl._markdown import markdown_row
from softctl.sweep import Case, run_sweep

# the paper's six: a sweep builds its controllers on the default plant, where NMPC would plan on
# the wrong parameters at every swept value (a study of model mismatch, not the paper's figure)
from .table4_1 import COLOURS
from .table4_1 import PAPER_ORDER as ORDER

__all__ = ["reproduce_fig4_2", "RATIOS", "CLAIMS"]

RATIOS = [float(r) for r in np.round(np.geomspace(0.5, 2.0, 7), 4)]
SWEPT = {"stiffness": ("bending_stiffness", 0.4), "damping": ("damping", 1.0)}
# Sec. 4.1.2: (quantity, swept property, expected sign of the trend)
CLAIMS = [
    ("A0", "stiffness", +1, "A0 rises with stiffness"),
    ("A0", "damping", +1, "A0 rises with damping"),
    ("|A1|", "stiffness", -1, "|A1| falls with stiffness"),
    ("|A1|", "damping", +1, "|A1| rises with damping"),
    ("|B0|", "stiffness", +1, "|B0| rises with stiffness"),
    ("|B0|", "damping", -1, "|B0| falls with damping"),
]


def cases(seed: int = 0, preset: str | None = None) -> list[Case]:
    out = []
    options = {} if preset is None else {"preset": preset}
    for param, default in SWEPT.values():
        for ratio in RATIOS:
            for name in ORDER:
                out.append(Case("finger", {param: default * ratio}, name, "sine-steps", seed,
                                plant_options=dict(options)))
    return out


def _matrices(row, which):
    A0, A1, B0 = row[f"parameters_{which}"][:3]
    return {"A0": A0, "|A1|": abs(A1), "|B0|": abs(B0), "A1": A1, "B0": B0}


def reproduce_fig4_2(out: Path, *, n_jobs: int = 2, progress: bool = True, preset: str | None = None) -> dict:
    """The sweeps on the finger in reading ``preset`` (its default if None)."""
    out = Path(out)
    all_cases = cases(preset=preset)
    results = run_sweep(all_cases, out, n_jobs=n_jobs, progress=progress)
    by_id = {r["id"]: r for r in results}
    failed = [r for r in results if r["status"] != "ok"]
    if failed:
        raise RuntimeError(f"{len(failed)} sweep cases failed, e.g. {failed[0]['error']}; "
                           f"their files are in {out / 'cases'}")
    rows: list[dict] = []
    curves: dict[str, dict[str, list]] = {s: {n: [] for n in ORDER} for s in SWEPT}
    adapj: dict[str, dict[str, list]] = {s: {"mean": [], "final": []} for s in SWEPT}
    for case in all_cases:
        r = by_id[case.id]
        sweep = "stiffness" if "bending_stiffness" in case.params else "damping"
        param, default = SWEPT[sweep]
        ratio = round(case.params[param] / default, 4)
        rows.append({"scenario": f"{sweep} x{ratio:g}", "controller": case.controller,
                     "ratio": ratio, "sweep": sweep, "mae_mm": r["mae_mm"], "std_mm": r["std_mm"]})
        curves[sweep][case.controller].append((ratio, r["mae_mm"]))
        if case.controller == "adapj":
            for which in ("mean", "final"):
                adapj[sweep][which].append((ratio, _matrices(r, which)))
    trends: list[dict[str, Any]] = []
    for quantity, sweep, sign, text in CLAIMS:
        for which in ("mean", "final"):
            ratios = [x for x, _ in adapj[sweep][which]]
            values = [m[quantity] for _, m in adapj[sweep][which]]
            rho = float(spearmanr(ratios, values).statistic)
            trends.append({"claim": text, "matrices": which, "spearman_rho": rho,
                           "agrees": bool(np.sign(rho) == sign and abs(rho) >= 0.5)})
    worst = max(r["mae_mm"] for r in rows if r["controller"] == "adapj")
    trends.append({"claim": "AdapJ's error stays below 5 mm for every ratio", "matrices": "-",
                   "spearman_rho": None, "worst_mae_mm": worst, "agrees": bool(worst < 5.0)})
    doc = {"ratios": RATIOS, "rows": rows, "trends": trends,
           "adapj_matrices": {s: {w: [{"ratio": x, **{k: m[k] for k in ("A0", "A1", "B0")}}
                                      for x, m in adapj[s][w]] for w in adapj[s]} for s in adapj},
           "paper": {"rows": [], "claims": [c[3] for c in CLAIMS] + ["AdapJ error < 5 mm for all ratios"]}}
    (out / "fig4.2.json").write_text(json.dumps(doc, indent=2) + "\n")
    lines = ["| claim (Sec. 4.1.2) | matrices | Spearman rho | ours agrees |", "|---|---|---|---|"]
    for t in trends:
        shown = "–" if t["spearman_rho"] is None else f"{t['spearman_rho']:+.2f}"
        extra = f" (worst {t['worst_mae_mm']:.2f} mm)" if "worst_mae_mm" in t else ""
        lines.append(markdown_row([t["claim"] + extra, t["matrices"], shown, "yes" if t["agrees"] else "no"]))
    (out / "fig4.2.md").write_text("\n".join(lines) + "\n")
    figure(curves, adapj, out / "fig4.2.png")
    if progress:
        print("\n".join(lines))
    return {"rows": rows, "paper": [], "trends": trends,
            "files": [str(out / "fig4.2.json"), str(out / "fig4.2.md"), str(out / "fig4.2.png")]}


def figure(curves, adapj, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8), constrained_layout=True)
    for col, sweep in enumerate(SWEPT):
        ax = axes[0, col]
        for name, points in curves[sweep].items():
            x, y = zip(*sorted(points))
            ax.plot(x, y, "o-", color=COLOURS[name], label=name, ms=4)
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xlabel(f"{sweep} ratio")
        ax.set_ylabel("MAE (mm)")
        ax.set_title(f"({'A' if col == 0 else 'C'}) error against {sweep} ratio")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
        ax = axes[1, col]
        for which, style in (("final", "-"), ("mean", "--")):
            points = sorted(adapj[sweep][which], key=lambda p: p[0])
            ratios = [p[0] for p in points]
            for key, colour in (("A0", "tab:red"), ("A1", "tab:blue"), ("B0", "tab:green")):
                ax.plot(ratios, [p[1][key] for p in points], style, color=colour, marker="o", ms=3,
                        label=f"{key} ({'end of run' if which == 'final' else 'run average'})")
        ax.set_xscale("log", base=2)
        ax.set_xlabel(f"{sweep} ratio")
        ax.set_ylabel("AdapJ matrices (1/mm, 1/mm, -)")
        ax.set_title(f"({'B' if col == 0 else 'D'}) AdapJ's A0, A1, B0 against {sweep} ratio")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
