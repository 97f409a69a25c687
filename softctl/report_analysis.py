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

A run of a simulated softctl plant (``finger``, ``pneumatic``) also gets the
plant's own model beside what AdapJ's matrices imply (the "linearisation"
section, ``linearisation.png``). The plant is rebuilt by name at the run's
``dt`` (:func:`softctl.experiment.make_plant`) in the recorded preset, or the
default one when the run records none (``result.json`` does not); the run's
actions replayed on the rebuilt model say whether it is the run's plant. Its
operating points are the task's holds (references constant for at least 2 s;
without any, the centre of the task's range and its extreme targets along each
axis). At each, the action that holds the target is found by a root search on
the steady state held from rest (:func:`softctl.analysis.holding_action`: the
model's definition, free of the controller's tracking error), the run's own
mean action over the second half of the hold beside it, and the model is
linearised there (:func:`softctl.analysis.linearise`): poles, the one-step gain
``C B`` (AdapJ's ``A0^-1``) and the DC gain, in mm per unit action, set beside
AdapJ's implied model with its initial and final matrices.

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
    report["linearisation"] = _linearisation(result, out)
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
        (out / "analysis.md").write_text(_markdown_identification(report["identification"])
                                         + _markdown_linearisation(report["linearisation"]))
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
    (out / "analysis.md").write_text(_markdown(report) + _markdown_identification(report["identification"])
                                     + _markdown_linearisation(report["linearisation"]))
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
        axes[1].loglog(omega, sv.magnitude.reshape(-1, omega.size).T, label="singular values of S")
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


# -- the plant's own model beside AdapJ's ------------------------------------------------------

HOLD_MIN_S = 2.0        # a reference constant this long is an operating point
MAX_OPERATING_POINTS = 8


def _operating_points(result, names) -> list[dict]:
    """The task's holds, ``{"label", "target_mm", "a_held_by_run"}``, in order of the first
    coordinate; without holds, the centre of the task's range and its extreme targets."""
    sd, a = result.sd, result.a
    shortest = max(10, int(round(HOLD_MIN_S / result.dt)))
    points: list[dict] = []
    start = 0
    for end in range(1, sd.shape[0] + 1):       # runs [start, end) of identical references
        if end < sd.shape[0] and np.array_equal(sd[end], sd[start]):
            continue
        if end - start >= shortest and not any(np.array_equal(p["target_mm"], sd[start]) for p in points):
            # a[t] is aimed at sd[t + 1]: the hold's actions are a[start - 1 .. end - 2]; the second half
            first, last = max(0, start - 1), min(end - 1, a.shape[0])
            held = a[(first + last) // 2: last]
            points.append({"label": "hold " + ", ".join(f"{v:.4g}" for v in sd[start]),
                           "target_mm": sd[start].copy(), "a_held_by_run": held.mean(axis=0) if held.size else None})
        start = end
    if points:
        points.sort(key=lambda p: p["target_mm"][0])
        keep = np.unique(np.linspace(0, len(points) - 1, min(len(points), MAX_OPERATING_POINTS)).round().astype(int))
        return [points[i] for i in keep]
    low, high = sd[1:].min(axis=0), sd[1:].max(axis=0)
    candidates = [("centre", (low + high) / 2)]
    for i, name in enumerate(names):
        candidates += [(f"{name} min", sd[1 + np.argmin(sd[1:, i])]), (f"{name} max", sd[1 + np.argmax(sd[1:, i])])]
    for label, target in candidates:
        if not any(np.allclose(p["target_mm"], target) for p in points):
            points.append({"label": label, "target_mm": np.array(target, dtype=float), "a_held_by_run": None})
    return points


def _replay_rms_mm(model, params, result) -> np.ndarray:
    """RMS difference (mm, per output) between the run's measurements and the model's noise-free
    response to the run's actions from rest."""
    T = result.a.shape[0]
    x = model.F.mapaccum(T)(model.model.x0, result.a.T, params)
    s = model.h.map(T)(x, params).full().T
    return np.sqrt(np.nanmean((s - result.s[1:]) ** 2, axis=0))


def _slowest_time_constant_s(poles, dt) -> float | None:
    """The longest ``-dt / ln |p|`` of the poles strictly inside the unit circle, s."""
    radii = np.abs(np.atleast_1d(poles))
    radii = radii[(radii > 1e-12) & (radii < 1 - 1e-8)]
    return float(np.max(-dt / np.log(radii))) if radii.size else None


def _system_record(system) -> dict:
    poles = system.poles()
    poles = poles[np.argsort(-np.abs(poles), kind="stable")]        # the slowest first
    at_one = int(np.sum(np.abs(poles - 1) < 1e-6)) if system.isdtime() else 0
    return {"poles": _complex(poles), "poles_at_one": at_one,
            "slowest_time_constant_s": _slowest_time_constant_s(poles, system.dt),
            "first_step_gain_mm_per_action": (np.asarray(system.C) @ np.asarray(system.B)).tolist(),
            "dc_gain_mm_per_action": analysis.dc_gain(system).tolist()}


def _linearisation(result, out: Path) -> dict:
    """The "linearisation" record of analysis.json (and linearisation.png); ``{"skipped": why}``
    for a run of another plant, or when the plant cannot be rebuilt."""
    from .experiment import PLANTS, PRESETS, make_plant

    info, dt = result.info, result.dt
    name = info.get("plant")
    if name not in PLANTS:
        return {"skipped": f"the run's plant {name!r} is not a simulated softctl plant "
                           f"({', '.join(sorted(PLANTS))}): no model to linearise"}
    preset = info.get("preset")
    try:
        plant = make_plant(name, preset=preset, dt=dt)
        model, params = plant.discrete(), plant.param_vector
        if (model.ny, model.na) != (result.s.shape[1], result.a.shape[1]):
            raise ValueError(f"it has {model.ny} outputs and {model.na} actions, the run "
                             f"{result.s.shape[1]} and {result.a.shape[1]}")
        replay = _replay_rms_mm(model, params, result)
    except (ValueError, TypeError, KeyError, RuntimeError) as exc:
        return {"skipped": f"rebuilding the {name} plant at dt = {dt:g} s failed: {exc}"}
    record: dict[str, Any] = {
        "plant": name, "preset": preset or PRESETS[name][0], "preset_recorded": preset is not None,
        "dt_s": dt, "replay_rms_error_mm": replay.tolist(),
        "states": list(model.model.state_names), "inputs": list(model.model.action_names),
        "outputs": list(model.model.output_names), "operating_points": []}
    systems = []
    for point in _operating_points(result, model.model.output_names):
        entry: dict[str, Any] = {"label": point["label"], "target_mm": point["target_mm"].tolist(),
                                 "a_held_by_run": None if point["a_held_by_run"] is None
                                 else point["a_held_by_run"].tolist()}
        try:
            a_op = analysis.holding_action((model, params), point["target_mm"])
            lin = analysis.linearise((model, params), a_op)
        except (ValueError, RuntimeError) as exc:
            entry["error"] = str(exc)
            record["operating_points"].append(entry)
            continue
        entry.update({"a_op": lin.a_op.tolist(), "s_op_mm": lin.s_op.tolist(),
                      "x_op": dict(zip(model.model.state_names, lin.x_op.tolist())),
                      "hold_steps": lin.hold_steps, **_system_record(lin.system),
                      "A": np.asarray(lin.system.A).tolist(), "B": np.asarray(lin.system.B).tolist(),
                      "C": np.asarray(lin.system.C).tolist()})
        record["operating_points"].append(entry)
        systems.append((point["label"], lin))
    implied = {}
    for when in ("initial", "final"):
        matrices = info.get(f"matrices_{when}")
        if matrices is None:
            continue
        try:
            implied[when] = analysis.implied_plant(tuple(np.asarray(matrices[k]) for k in ("A0", "A1", "B0")), dt)
        except np.linalg.LinAlgError as exc:
            record[f"implied_{when}"] = {"error": str(exc)}
            continue
        record[f"implied_{when}"] = _system_record(implied[when])
    if systems:
        _linearisation_figure(out / "linearisation.png", systems, implied, record)
        record["figure"] = "linearisation.png"
    return record


def _gain_text(matrix) -> str:
    g = np.asarray(matrix, dtype=float)
    return str(g.round(2).tolist()) if g.size > 1 else f"{g.item():.2f}"


def _markdown_linearisation(r: dict) -> str:
    lines = ["", "## The plant's own model beside AdapJ's", ""]
    if "skipped" in r:
        return "\n".join(lines + [f"Skipped: {r['skipped']}.", ""])
    reading = (f"preset \"{r['preset']}\" (recorded)" if r["preset_recorded"] else
               f"the run records no preset: the default, \"{r['preset']}\"")
    replay = ", ".join(f"{v:.4g}" for v in r["replay_rms_error_mm"])
    lines += [f"The {r['plant']} rebuilt at dt = {r['dt_s']:g} s, {reading}. The run's actions replayed on its "
              f"model from rest, without noise: rms {replay} mm from the run's measurements (near 0 for this "
              "plant without noise; measurement noise, the manipulator's pressure fluctuations, or another "
              "reading or parameters make it larger).", "",
              "Linearised (`softctl.analysis.linearise`: A = dF/dx, B = dF/da, C = dh/dx) at the steady state "
              "that holding the action from rest reaches; the action that holds each target by a root search "
              "on that steady state (`softctl.analysis.holding_action`), the run's mean action over the second "
              "half of the hold beside it. Gains in mm per unit action: one step (C B; AdapJ's A0^-1) and DC.", "",
              "| operating point | s (mm) | action: steady state / run | poles | slowest time constant (s) "
              "| one-step gain | DC gain |",
              "|---|---|---|---|---|---|---|"]
    at_one = 0
    for p in r["operating_points"]:
        if "error" in p:
            lines.append(f"| {p['label']} | {p['target_mm']} | {p['error']} | | | | |")
            continue
        run = "-" if p["a_held_by_run"] is None else str(np.round(p["a_held_by_run"], 4).tolist())
        tau = "-" if p["slowest_time_constant_s"] is None else f"{p['slowest_time_constant_s']:.3f}"
        lines.append(f"| {p['label']} | {(np.round(p['s_op_mm'], 2) + 0.0).tolist()} | "
                     f"{np.round(p['a_op'], 4).tolist()} / {run} | {_fmt_poles(p['poles'])} | {tau} | "
                     f"{_gain_text(p['first_step_gain_mm_per_action'])} | {_gain_text(p['dc_gain_mm_per_action'])} |")
        at_one = max(at_one, p["poles_at_one"])
    for when in ("initial", "final"):
        m = r.get(f"implied_{when}")
        if m is None:
            continue
        if "error" in m:
            lines.append(f"| AdapJ implied, {when} | | | {m['error']} | | | |")
            continue
        tau = "-" if m["slowest_time_constant_s"] is None else f"{m['slowest_time_constant_s']:.3f}"
        lines.append(f"| AdapJ implied, {when} matrices | | | {_fmt_poles(m['poles'])} | {tau} | "
                     f"{_gain_text(m['first_step_gain_mm_per_action'])} | {_gain_text(m['dc_gain_mm_per_action'])} |")
    if at_one:
        lines += ["", f"Up to {at_one} poles at 1: modes at rest that the input does not move (the hysteresis's "
                      "continuum of steady states); the DC gain leaves them out (`softctl.analysis.dc_gain`). With "
                      "hysteresis where a hold ends depends on the path: the action a run holds a target with "
                      "differs from the hold from rest's, and the small-signal gain at a hold from the slope of "
                      "the hold-from-rest map."]
    if "figure" in r:
        lines += ["", f"Figure: {r['figure']} (step responses, DC gain over the operating points, poles)."]
    return "\n".join(lines) + "\n"


def _linearisation_figure(path: Path, systems, implied: dict, record: dict) -> None:
    """Unit-step responses (mm per unit action) of the linearisations and of AdapJ's implied models,
    one panel per input-output channel; for a SISO plant the DC gain over the operating points;
    and the poles."""
    import matplotlib.pyplot as plt

    first = systems[0][1].system
    ny, na, dt = first.noutputs, first.ninputs, first.dt
    taus = [t for t in [_slowest_time_constant_s(lin.system.poles(), dt) for _, lin in systems]
            + [_slowest_time_constant_s(P.poles(), dt) for P in implied.values()] if t is not None]
    steps = int(np.clip(np.ceil(5 * max(taus, default=1.0) / dt), 10, 300))
    time = np.arange(steps + 1) * dt
    siso = ny == na == 1
    columns = na + (2 if siso else 1)
    fig = plt.figure(figsize=(4.6 * columns, 3.8 * ny), constrained_layout=True)
    grid = fig.add_gridspec(ny, columns)
    colours = plt.cm.viridis(np.linspace(0, 0.9, len(systems)))
    styles: dict[str, dict[str, Any]] = {"initial": dict(color="tab:orange", ls="--", lw=2),
                                         "final": dict(color="tab:red", lw=2)}
    inputs, outputs = record["inputs"], record["outputs"]
    for i in range(ny):
        for j in range(na):
            ax = fig.add_subplot(grid[i, j])
            for (label, lin), colour in zip(systems, colours):
                y = ct.step_response(lin.system, time, squeeze=False).outputs[i, j]
                ax.step(time, y, where="post", color=colour, lw=1.2, label=f"plant, {label}")
            for when, P in implied.items():
                y = ct.step_response(P, time, squeeze=False).outputs[i, j]
                ax.step(time, y, where="post", label=f"AdapJ implied, {when}", **styles[when])
            ax.set_title(f"step of {inputs[j]} -> {outputs[i]}", fontsize=10)
            ax.set_xlabel("time (s)")
            ax.set_ylabel("mm per unit action")
            ax.grid(alpha=0.3)
            if i == j == 0:
                ax.legend(fontsize=7, loc="lower right")
    if siso:
        ax = fig.add_subplot(grid[0, na])
        levels = [lin.s_op[0] for _, lin in systems]
        gains = [lin.dc_gain[0, 0] for _, lin in systems]
        ax.plot(levels, gains, "o-", color="tab:blue", label="plant's linearisation")
        for when, P in implied.items():
            ax.axhline(analysis.dc_gain(P)[0, 0], label=f"AdapJ implied, {when}", **styles[when])
        ax.set_xlabel(f"{outputs[0]} at the operating point (mm)")
        ax.set_ylabel("DC gain (mm per unit action)")
        ax.set_title("steady-state gain over the operating points", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    ax = fig.add_subplot(grid[:, columns - 1])
    entries = [(f"plant, {label}", lin.system.poles(), dict(marker="x", s=60, color=colour))
               for (label, lin), colour in zip(systems, colours)]
    entries += [(f"AdapJ implied, {when}", P.poles(),
                 dict(marker="o", s=70, facecolors="none", edgecolors=styles[when]["color"], lw=1.5))
                for when, P in implied.items()]
    # the slowest poles, where the plant and AdapJ's model differ by little: a zoomed inset
    slow = [p[np.argmax(np.where(np.abs(p) < 1 - 1e-6, np.abs(p), -1))] for _, p, _ in entries if p.size]
    zoom = ax.inset_axes((0.2, 0.56, 0.34, 0.34))
    theta = np.linspace(0, 2 * np.pi, 400)
    for axis in (ax, zoom):
        axis.plot(np.cos(theta), np.sin(theta), "k:", lw=0.8)
        for label, poles, style in entries:
            axis.scatter(poles.real, poles.imag, label=label, **style)
        axis.grid(alpha=0.3)
    centre = np.mean(slow)
    half = max(0.01, 1.3 * np.max(np.abs(np.asarray(slow) - centre)))
    zoom.set_xlim(centre.real - half, centre.real + half)
    zoom.set_ylim(centre.imag - half, centre.imag + half)
    zoom.set_title("slowest poles", fontsize=8, pad=3)
    zoom.tick_params(labelsize=7)
    zoom.xaxis.set_major_locator(plt.MaxNLocator(3))
    zoom.yaxis.set_major_locator(plt.MaxNLocator(3))
    ax.indicate_inset_zoom(zoom, edgecolor="0.5")
    ax.set_xlim(-1.1, 1.1)
    ax.set_ylim(-1.1, 1.1)
    ax.set_aspect("equal")
    ax.set_xlabel("Re")
    ax.set_ylabel("Im")
    ax.set_title("poles (discrete time)", fontsize=10)
    ax.legend(fontsize=7, loc="lower left")
    fig.savefig(path, dpi=110)
    plt.close(fig)
