"""``softctl analyze RUN_DIR``: the linear-systems report of a run, from its own recorded data.

The data are the run's own, for simulated and rig runs alike: the run's
closed-loop samples (``result.npz``) and its babbling (``babble.npz`` written
by ``softctl run``, or the ``babble`` phase of a rig run's ``log.jsonl``).
ARX models of orders 1-3 are identified from each by
:func:`softctl.identification.identify` (the last 20 % held out, scored by
free-run simulation); the one chosen on the run's data is the plant model of
the closed-loop analysis. For an AdapJ run the report also holds the final
matrices and the parameter trajectory: the controller as a system, its
implied forward model, the closed loop with the ARX model (poles, step
response, margins), the distance from the Jacobian manifold. Files:
``analysis.json``, ``analysis.md``, the pole-zero map, the closed-loop step
response with the loop's Bode plot (SISO) or singular values (MIMO), the
parameter trajectories, and each identification's ``identify_*`` files.
``softctl analyze --data FILE`` does the data part for any recording.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import control as ct
import numpy as np

from . import analysis
from .runner import Result

__all__ = ["analyze_run", "analyze_data"]


def _complex(values):
    return [[float(np.real(v)), float(np.imag(v))] for v in np.atleast_1d(values)]


def _recorded_babbling(run_dir: Path):
    """The run's babbling: babble.npz (softctl run) or the rig log's babble phase; else None."""
    from .dataset import Dataset
    from .recordings import read_rig_log

    if (run_dir / "babble.npz").exists():
        return Dataset.load(run_dir / "babble.npz")
    if (run_dir / "log.jsonl").exists():
        try:
            return read_rig_log(run_dir / "log.jsonl", "babble")
        except ValueError:
            return None
    return None


def _identified(name: str, data, out: Path) -> tuple[dict, dict | None]:
    """Identify ARX(1..3) on ``data``; write its files with prefix ``identify_<name>``."""
    from .identification import identify
    from .report_identify import identification_record, write_identification

    try:
        report = identify(data, (1, 2, 3), 0.2)
    except ValueError as exc:
        return {"error": str(exc), "samples": len(data)}, None
    write_identification(report, out / f"identify_{name}")
    return identification_record(report), report


def analyze_data(data, out, name: str = "data") -> dict:
    """The data part alone (``softctl analyze --data``): identification, its files, analysis.json."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    record, _ = _identified(name, data, out)
    report: dict[str, Any] = {"data": name, "identification": {name: record}}
    (out / "analysis.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    (out / "analysis.md").write_text(_markdown_identification(report["identification"]))
    return report


def analyze_run(run_dir, out) -> dict:
    from .dataset import Dataset

    run_dir, out = Path(run_dir), Path(out)
    if not (run_dir / "result.json").exists():
        raise ValueError(f"{run_dir} holds no result.json: give a folder written by `softctl run` "
                         "or `softctl hil run`")
    result = Result.load(run_dir)
    info = result.info
    out.mkdir(parents=True, exist_ok=True)
    dt = result.dt
    report: dict[str, Any] = {"run": str(run_dir), "controller": info.get("controller"), "plant": info.get("plant"),
              "dt_s": dt, "identification": {}}
    identified = {}
    sources = {"run": Dataset(result.s, result.a, dt), "babbling": _recorded_babbling(run_dir)}
    for name, data in sources.items():
        if data is not None:
            report["identification"][name], identified[name] = _identified(name, data, out)
    chosen = identified.get("run") or identified.get("babbling")
    if "matrices_final" not in info or chosen is None:
        report["note"] = ("the run is not AdapJ's: only its data are analysed" if "matrices_final" not in info
                          else "no identification succeeded: no closed-loop analysis")
        (out / "analysis.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
        (out / "analysis.md").write_text(_markdown_identification(report["identification"]))
        return report
    final = {k: np.asarray(v) for k, v in info["matrices_final"].items()}
    matrices = (final["A0"], final["A1"], final["B0"])
    K = analysis.controller_system(matrices, dt)
    report.update({"matrices_final": info["matrices_final"], "matrices_initial": info.get("matrices_initial"),
                   "controller_poles": _complex(K.poles()), "controller_stable": analysis.is_stable(K)})
    try:
        P = analysis.implied_plant(matrices, dt)
        report["implied_model"] = {"poles": _complex(P.poles()), "zeros": _complex(P.zeros()),
                                   "dc_gain": np.atleast_2d(ct.dcgain(P)).tolist()}
    except np.linalg.LinAlgError as exc:
        P, report["implied_model"] = None, {"error": str(exc)}
    distance, nearest = analysis.jacobian_distance(matrices)
    report["jacobian_manifold"] = {"distance": distance,
                                   "nearest": {k: v.tolist() for k, v in nearest.items()}}
    arx = SimpleNamespace(ss=chosen["ss"])
    k = chosen["chosen"]["order"]
    report["arx"] = {"orders": [k, k], "from": "run" if "run" in identified else "babbling",
                     "fit_percent_free_run": chosen["fit_percent_free_run"],
                     "fit_percent_one_step": chosen["fit_percent_one_step"],
                     "poles": _complex(arx.ss.poles()), "zeros": _complex(arx.ss.zeros()),
                     "dc_gain": np.atleast_2d(ct.dcgain(arx.ss)).tolist()}
    loop = analysis.closed_loop(matrices, arx.ss)
    report["closed_loop"] = {"poles": _complex(loop.poles), "stable": loop.stable,
                             "step_info": loop.step_info, "margins": loop.margins}
    traj = analysis.parameter_trajectories(result)
    _figures(out, K, P, arx, loop, traj)
    (out / "analysis.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    (out / "analysis.md").write_text(_markdown(report) + _markdown_identification(report["identification"]))
    return report


def _markdown_identification(identification: dict) -> str:
    lines = ["", "## ARX identification (last 20 % held out)", "",
             "| data | samples | order | free-run fit (%) | one-step fit (%) | whiteness (%) |",
             "|---|---|---|---|---|---|"]
    for name, r in identification.items():
        if "error" in r:
            lines.append(f"| {name} | {r['samples']} | - | {r['error']} | | |")
            continue
        for m in r["models"]:
            mark = " (chosen)" if m["order"] == r["chosen"]["order"] else ""
            lines.append(f"| {name} | {r['samples']} | {m['order']}{mark} | "
                         f"{', '.join(f'{v:.1f}' for v in m['fit_percent_free_run'])} | "
                         f"{', '.join(f'{v:.1f}' for v in m['fit_percent_one_step'])} | "
                         f"{', '.join(f'{v:.0f}' for v in m['whiteness_percent'])} |")
    return "\n".join(lines) + "\n"


def _fmt_poles(poles):
    return ", ".join(f"{re:.4f}" + (f"{im:+.4f}j" if abs(im) > 1e-12 else "") for re, im in poles) or "none"


def _markdown(r) -> str:
    lines = [f"# Analysis of {r['run']}", "",
             f"{r['controller']} on {r['plant']}, dt = {r['dt_s']} s.", "",
             "| | |", "|---|---|",
             "| final A0, A1, B0 | " + ", ".join(
                 str(np.round(r["matrices_final"][k], 4).tolist()) for k in ("A0", "A1", "B0")) + " |",
             f"| controller poles (eig B0) | {_fmt_poles(r['controller_poles'])} ({'stable' if r['controller_stable'] else 'unstable'}) |"]
    im = r["implied_model"]
    if "error" in im:
        lines.append(f"| implied forward model | {im['error']} |")
    else:
        lines += [f"| implied model poles | {_fmt_poles(im['poles'])} |",
                  f"| implied model zeros | {_fmt_poles(im['zeros'])} |",
                  f"| implied model DC gain (mm per unit a) | {np.round(im['dc_gain'], 3).tolist()} |"]
    a = r["arx"]
    lines += [f"| ARX({a['orders'][0]}, {a['orders'][1]}) from the {a['from']} data, held-out fit: "
              f"free run / one step | {np.round(a['fit_percent_free_run'], 1).tolist()} / "
              f"{np.round(a['fit_percent_one_step'], 1).tolist()} % |",
              f"| ARX poles / zeros | {_fmt_poles(a['poles'])} / {_fmt_poles(a['zeros'])} |",
              f"| ARX DC gain | {np.round(a['dc_gain'], 3).tolist()} |",
              f"| closed loop (AdapJ + ARX) poles | {_fmt_poles(r['closed_loop']['poles'])} "
              f"({'stable' if r['closed_loop']['stable'] else 'unstable'}) |",
              f"| distance from the Jacobian manifold | {r['jacobian_manifold']['distance']:.4f} |"]
    m = r["closed_loop"]["margins"]
    if m:
        lines.append(f"| loop margins | gain {m['gain_margin']:.2f}, phase {m['phase_margin_deg']:.1f} deg "
                     f"at {m['gain_crossover_rad_s']:.2f} rad/s |")
    info = r["closed_loop"]["step_info"]
    if isinstance(info, dict) and info:
        lines.append(f"| closed-loop step | rise {info['RiseTime']:.2f} s, settling {info['SettlingTime']:.2f} s, "
                     f"overshoot {info['Overshoot']:.1f} % |")
    lines += ["", "Figures: pole_zero.png, closed_loop.png, parameters.png.", ""]
    return "\n".join(lines)


def _figures(out, K, P, arx, loop, traj):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6), constrained_layout=True)
    theta = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(theta), np.sin(theta), "k:", lw=0.8)
    entries = [("controller (eig B0)", K.poles(), [], "tab:red"),
               ("implied model", P.poles() if P is not None else [], P.zeros() if P is not None else [], "tab:blue"),
               ("ARX model", arx.ss.poles(), arx.ss.zeros(), "tab:green"),
               ("closed loop", loop.poles, [], "k")]
    for name, poles, zeros, colour in entries:
        poles, zeros = np.atleast_1d(poles), np.atleast_1d(zeros)
        ax.scatter(np.real(poles), np.imag(poles), marker="x", s=60, color=colour, label=f"{name} poles")
        if zeros.size:
            ax.scatter(np.real(zeros), np.imag(zeros), marker="o", s=50, facecolors="none",
                       edgecolors=colour, label=f"{name} zeros")
    ax.set_aspect("equal")
    ax.set_xlabel("Re")
    ax.set_ylabel("Im")
    ax.set_title("pole-zero map (discrete time)")
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)
    fig.savefig(out / "pole_zero.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), constrained_layout=True)
    y = np.atleast_3d(loop.step.outputs) if loop.step.outputs.ndim == 3 else loop.step.outputs[None, None]
    for i in range(y.shape[0]):
        for j in range(y.shape[1]):
            axes[0].step(loop.step.time, y[i, j], where="post", label=f"sd_next[{j}] -> s[{i}]")
    axes[0].set_xlabel("time (s)")
    axes[0].set_ylabel("s (mm per mm of step)")
    axes[0].set_title("closed-loop step response (AdapJ + ARX model)")
    axes[0].legend(fontsize=8)
    axes[0].grid(alpha=0.3)
    omega = np.logspace(-2, np.log10(0.999 * np.pi / loop.loop.dt), 300)   # up to Nyquist
    if loop.loop.ninputs == 1:
        response = ct.frequency_response(loop.loop, omega)
        axes[1].loglog(omega, np.abs(response.complex).ravel(), label="|L| (loop at the plant input)")
        s_resp = ct.frequency_response(loop.sensitivity, omega)
        axes[1].loglog(omega, np.abs(s_resp.complex).ravel(), label="|S| sensitivity")
    else:
        sv = ct.singular_values_response(loop.sensitivity, omega)
        axes[1].loglog(omega, np.asarray(sv.fresp).reshape(-1, omega.size).T, label="singular values of S")
    axes[1].set_xlabel("frequency (rad/s)")
    axes[1].set_title("loop and sensitivity")
    axes[1].legend(fontsize=8)
    axes[1].grid(alpha=0.3, which="both")
    fig.savefig(out / "closed_loop.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), constrained_layout=True)
    for ax, key in zip(axes, ("A0", "A1", "B0")):
        values = traj[key].reshape(traj[key].shape[0], -1)
        ax.plot(traj["time"], values, lw=1)
        ax.set_title(f"{key} over the run")
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
    fig.savefig(out / "parameters.png", dpi=110)
    plt.close(fig)
