"""The ``softctl`` command line.

    softctl run --plant finger --controller adapj --task sine-steps --out runs/demo

Every command that produces numbers also writes them as JSON under ``--out``; ``run``,
``analyze`` and ``reproduce`` print them as one JSON object with ``--json`` (``-q``: nothing).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from ._optional import MissingExtra
from .dataset import BABBLE_KINDS, babble
from .experiment import CONTROLLERS, PLANTS, TASKS, TUNED, make_controller, make_plant, make_task
from .hil.rig import MAX_SPEED_MM_S, PACINGS, RigSafetyStop
from .hil.valves import ValveBoardError
from .solvers import UPDATE_RULES

__all__ = ["main"]

DEFAULT_TASKS = {"finger": "sine-steps", "pneumatic": "spiral"}
# calibrate warns above this many samples (issue 35: a million rows built for minutes, silently)
LARGE_CALIBRATION = 20000
_PRESET_HELP = ("the plant's reading: finger default (10 Hz) or paper (5 Hz, actuator lag: the "
                "paper's initial matrices); pneumatic rig (a real rig's signature), smooth "
                "(the first release's) or recorded (calibrated on a real rig's recording). "
                "Default: the first of each")


def _table(rows: list[dict]) -> str:
    """A plain-text table of ``rows`` (same keys), columns padded."""
    keys = list(rows[0])
    cells = [[str(r[k]) for k in keys] for r in rows]
    widths = [max(len(k), *(len(c[i]) for c in cells)) for i, k in enumerate(keys)]
    line = lambda vals: "  ".join(v.rjust(w) for v, w in zip(vals, widths))
    return "\n".join([line(keys), line(["-" * w for w in widths])] + [line(c) for c in cells])


def _twin_factory(args, dt: float | None):
    """``seed -> plant`` of ``--plant`` (with ``--preset``, ``--plant-params``, ``--noise-std``)
    or of ``--plant-model`` (an identified model, at its own period)."""
    if getattr(args, "plant_model", None) is not None:
        if args.plant_params is not None:
            raise ValueError("give --plant-params (a calibrated model) or --plant-model (an identified one), not both")
        from .models.identified import IdentifiedPlant, InnovationsModel
        model = InnovationsModel.load(args.plant_model)
        if dt is not None and abs(dt - model.dt) > 1e-9 * dt:
            raise ValueError(f"--plant-model {args.plant_model} runs at {model.dt:g} s, not at {dt:g} s")
        if getattr(args, "noise_std", None) is not None:
            raise ValueError("--noise-std does not apply to --plant-model: its noise is its innovations'")
        return lambda seed: IdentifiedPlant(model, seed=seed)
    options, preset = _plant_options(args)
    return lambda seed: make_plant(args.plant, preset=preset, dt=dt, seed=seed, **options)


def _plant_options(args) -> tuple[dict, str | None]:
    """The plant's options and preset from ``--preset``, ``--plant-params`` (a calibration's
    parameters, noise and preset) and ``--noise-std`` (over a calibration's)."""
    options, preset = {}, args.preset
    if args.plant_params is not None:
        params, recorded_preset = _plant_params(args.plant_params)
        options.update(params)
        preset = preset or recorded_preset
    if getattr(args, "noise_std", None) is not None:
        options["noise_std"] = args.noise_std
    return options, preset


def _cmd_run(args) -> int:
    plant = _twin_factory(args, args.dt)(args.seed)
    task = _task(args, plant.dt, DEFAULT_TASKS["finger" if plant.state_dim == 1 else "pneumatic"])
    data = None
    if args.controller_file is not None:
        from .controller_files import check_fits, load_controller
        controller = load_controller(args.controller_file)
        check_fits(controller, args.controller_file, plant)
        print(f"loaded {controller.name} from {args.controller_file}", file=sys.stderr)
    else:
        options = {}
        if args.controller == "adapj":
            for key in ("rule", "trust_radius"):
                if getattr(args, key) is not None:
                    options[key] = getattr(args, key)
        from .experiment import initial_kind
        n = args.fit_samples or CONTROLLERS[args.controller][1]
        kind = args.babble_kind or initial_kind(args.controller, plant)
        if not args.quiet:
            print(f"initialising {args.controller} on {getattr(plant, 'name', args.plant)} "
                  f"({n} {kind} babbling samples, seed {args.seed})", file=sys.stderr)
        if n and args.controller != "jacobian":      # the Jacobian probes the plant instead
            data = babble(plant, n, seed=args.seed, kind=kind)
        controller = make_controller(args.controller, plant, seed=args.seed, n_samples=n, data=data,
                                     **options)
    from .runner import run
    result = run(plant, controller, task, seed=args.seed,
                 progress=not (args.no_progress or args.json or args.quiet))
    draws = [result]
    if args.seeds > 1:     # the same controller (run resets it) against more of the plant's noise
        for seed in range(args.seed + 1, args.seed + args.seeds):
            draws.append(run(plant, controller, task, seed=seed))
        maes = [r.mae for r in draws]
        result.info["seeds"] = {"seeds": list(range(args.seed, args.seed + args.seeds)), "mae_mm": maes,
                                "mean_mm": float(np.mean(maes)), "std_mm": float(np.std(maes, ddof=1))}
    out = result.save(args.out)
    files = [out / "result.json", out / "result.npz", out / "tracking.png"]
    if len(draws) > 1:
        from .plots import seeds_figure
        seeds_figure(draws, out / "seeds.png")
        files.append(out / "seeds.png")
    if data is not None:
        data.save(out / "babble.npz")           # what softctl analyze identifies from
        files.append(out / "babble.npz")
    from .plots import tracking_figure
    tracking_figure(result, out / "tracking.png")
    summary = result.summary()
    if args.json or args.quiet:
        if args.json:
            print(json.dumps({"summary": summary, "files": [str(f) for f in files]}, default=_plain))
        return 0
    if "seeds" in summary:
        spread = summary["seeds"]
        print(f"{args.seeds} noise draws (seeds {spread['seeds'][0]}-{spread['seeds'][-1]}): MAE "
              f"{spread['mean_mm']:.3f} ± {spread['std_mm']:.3f} mm (mean ± std over draws); the table is seed {args.seed}'s")
    print(_table([{
        "controller": summary["controller"], "plant": summary["plant"], "task": summary["task"],
        "MAE ± std (mm)": f"{summary['mae_mm']:.3f} ± {summary['std_mm']:.3f}",
        "step median (us)": f"{summary['step_time_us_median']:.1f}",
        "params": summary["n_params"],
        "fit (ms)": f"{summary['fit_time_ms']:.2f}",
        "fit samples": summary["n_fit_samples"],
        "QP failures": f"{summary['qp_failures']} / {summary['qp_solves']}" if "qp_solves" in summary else "-",
        "outliers": summary.get("outliers_rejected", "-"),
    }]))
    if "matrices_final" in summary:
        for when in ("initial", "final"):
            mats = summary[f"matrices_{when}"]
            text = ", ".join(f"{k}={np.array2string(np.asarray(v), precision=4)}" for k, v in mats.items())
            print(f"{when:>7}: {text}")
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def _cmd_validate(args) -> int:
    from .controller_files import controller_period, load_controller
    from .validation import read_closed_loop, validate, write_validation

    recording = read_closed_loop(args.recording, s_columns=args.s_columns, a_columns=args.a_columns,
                                 sd_columns=args.sd_columns, time_column=args.time_column, dt=args.dt)
    fitted_at = controller_period(args.controller_file)
    if fitted_at is not None and abs(fitted_at - recording.dt) > 1e-9 * recording.dt:
        raise ValueError(f"the controller file {args.controller_file} was fitted at {fitted_at:g} s, "
                         f"the recording {args.recording} runs at {recording.dt:g} s")
    twin = _twin_factory(args, recording.dt)
    what = args.plant_model or args.plant_params or f"{args.plant}, preset {args.preset or 'default'}"
    print(f"replaying {len(recording.a)} steps of {args.recording} ({recording.dt:g} s) with "
          f"{args.controller_file} on the twin ({what}), {args.seeds} seeds", file=sys.stderr, flush=True)
    report = validate(recording, twin, lambda: load_controller(args.controller_file), seeds=args.seeds,
                      progress=None if args.quiet else (lambda line: print("  " + line, file=sys.stderr, flush=True)))
    files = write_validation(report, recording, args.out, plant=args.plant, preset=args.preset,
                             plant_params=None if args.plant_params is None else str(args.plant_params),
                             plant_model=None if args.plant_model is None else str(args.plant_model),
                             recording_file=str(args.recording), controller_file=str(args.controller_file))
    print(_table([{"measured MAE (mm)": f"{report['measured_mae_mm']:.3f}",
                   "predicted MAE (mm)": f"{report['predicted_mae_mm']:.3f} ± {report['predicted_mae_std_mm']:.3f}",
                   "ratio": f"{report['ratio']:.3f}",
                   "path fit (%)": ", ".join(f"{v:.1f}" for v in report["fit_percent"]),
                   "action rms diff": ", ".join(f"{v:.3f}" for v in report["action_rms_difference"])}]))
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def _pair(text: str, option: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{option} takes two numbers like 263,-49, got {text!r}") from None
    return x, y


def _plant_params(path: Path) -> tuple[dict, str | None]:
    """Physical parameters from a JSON file: ``{"params": {...}}`` (a calibration.json, whose
    ``preset`` comes too) or a flat ``{name: value}``."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"--plant-params {path}: {exc}") from None
    params = record.get("params", record) if isinstance(record, dict) else None
    if not isinstance(params, dict) or not all(isinstance(v, (int, float)) for v in params.values()):
        raise ValueError(f"--plant-params {path}: expected {{\"params\": {{name: number}}}}")
    preset = record.get("preset") if "params" in record else None
    # a stochastic calibration's noise: the plant's own options for it (noise_std, pressure_noise)
    noise = record.get("noise") if "params" in record else None
    if isinstance(noise, dict) and isinstance(noise.get("plant_options"), dict):
        options = noise["plant_options"]
        if not all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in options.values()):
            raise ValueError(f"--plant-params {path}: its noise options must be numbers >= 0, got {options}")
        params = {**params, **options}
    return params, preset if isinstance(preset, str) else None


def _add_output_options(parser) -> None:
    """How a command reports: a table (default), one JSON object (``--json``), or nothing."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--json", action="store_true",
                       help="print the summary as one JSON object on stdout, nothing else")
    group.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")


def _add_init_options(parser) -> None:
    """How a controller is initialised: the kind of babbling, or a saved controller instead."""
    parser.add_argument("--babble-kind", choices=BABBLE_KINDS, default=None,
                        help="babbling: 'hold' (random levels held 1-5 steps), 'walk' (a random "
                             "walk of +-0.14 per step, the rig-safe kind), 'prbs' (a random binary "
                             "signal, +-1 held 1-5 steps) or 'multisine' (10 sines with random phases, "
                             "peak 1; softctl.babble). Default: the controller's tuned kind on the "
                             "reading (softctl tune's step 4), else walk on the pneumatic "
                             "manipulator's rig reading and hold elsewhere; hil run: hold")
    parser.add_argument("--controller-file", type=Path, default=None,
                        help="a controller saved by `softctl fit --save`, run instead of fitting one")


# -- recorded data in: fit, identify --------------------------------------------------------
def _add_data_options(parser, required: bool = True) -> None:
    parser.add_argument("--data", type=Path, required=required,
                        help="a CSV file, a rig run's log.jsonl or a Dataset .npz")
    parser.add_argument("--s-columns", default=None, help="CSV: the measurement columns, e.g. x,y (mm)")
    parser.add_argument("--a-columns", default=None, help="CSV: the action columns, e.g. a_h,a_v")
    parser.add_argument("--dt", type=float, default=None, help="CSV: control period, s")
    parser.add_argument("--time-column", default=None, help="CSV: a regular time column, s (gives dt)")
    parser.add_argument("--action-scale", type=float, default=1.0,
                        help="CSV: actions are (value - offset) / scale (50 for a rig logging +-50)")
    parser.add_argument("--action-offset", type=float, default=0.0, help="CSV: see --action-scale")
    parser.add_argument("--s-origin", default="first",
                        help="CSV: 'first' (subtract the first row: a recording starts at rest), "
                             "'none', or x,y to subtract")
    parser.add_argument("--phase", default="babble", choices=("babble", "run"),
                        help="log.jsonl: which phase of the rig run")


def _add_task_file_options(parser) -> None:
    parser.add_argument("--task-file", type=Path, default=None,
                        help="a CSV file of targets instead of --task: row t (after the header) is sd_t, mm")
    parser.add_argument("--task-columns", default=None, help="--task-file's target columns, e.g. x,y")
    parser.add_argument("--task-time-column", default=None,
                        help="--task-file's time column, s (default: the rows are the plant's periods)")


def _task(args, dt: float, default: str):
    """The run's task: ``--task-file`` (its columns, its time or the plant's ``dt``) or the named
    ``--task`` (default ``default``)."""
    if args.task_file is None:
        if args.task_columns or args.task_time_column:
            raise ValueError("--task-columns and --task-time-column go with --task-file")
        return make_task(args.task or default, dt)
    if args.task is not None:
        raise ValueError("give --task or --task-file, not both")
    if not args.task_columns:
        raise ValueError("--task-file needs --task-columns (the target columns, e.g. x,y)")
    if not args.task_file.is_file():
        raise ValueError(f"--task-file {args.task_file}: no such file")
    from .recordings import read_targets
    task = read_targets(args.task_file, args.task_columns, time_column=args.task_time_column,
                        dt=None if args.task_time_column else dt)
    if abs(task.dt - dt) > 1e-9 * dt:
        raise ValueError(f"--task-file {args.task_file}: its rows are {task.dt:g} s apart, the plant's period is {dt:g} s")
    return task


def _load_data(args):
    from .recordings import load_dataset

    origin = args.s_origin
    if origin not in ("first", "none"):
        try:
            origin = [float(v) for v in origin.split(",")]
        except ValueError:
            raise ValueError(f"--s-origin must be first, none or numbers like 263,-49, got {origin!r}") from None
    if not args.data.is_file():
        raise ValueError(f"--data {args.data}: no such file")
    return load_dataset(args.data, s_columns=args.s_columns, a_columns=args.a_columns, phase=args.phase,
                        dt=args.dt, time_column=args.time_column, action_scale=args.action_scale,
                        action_offset=args.action_offset, s_origin=origin)


def _cmd_fit(args) -> int:
    from .controller_files import controller_record, save_controller
    from .experiment import tuned

    data = _load_data(args)
    n = args.samples or CONTROLLERS[args.controller][1]
    if len(data) < n:
        raise ValueError(f"--data {args.data} holds {len(data)} samples; {args.controller} fits on {n} "
                         "(give --samples)")
    plant_name = args.tuned_for or ("finger" if data.s.shape[1] == 1 else "pneumatic")
    builder = {"adapj": "AdapJ", "mpc": "IterativeMPC"}[args.controller]
    from . import controllers
    controller = getattr(controllers, builder).fit(data, n, **tuned(plant_name, args.controller))
    record = controller_record(controller, data.dt)
    fit = {"controller": args.controller, **record["matrices"], "n_fit_samples": controller.n_fit_samples,
           "fit_time_ms": controller.fit_time_ms, "data": str(args.data), "dt_s": data.dt,
           "tuned_for": plant_name}
    (args.out / "fit.json").write_text(json.dumps(fit, indent=2) + "\n")
    rows = [{"controller": args.controller, "samples": controller.n_fit_samples,
             "fit (ms)": f"{controller.fit_time_ms:.2f}", "matrices": ", ".join(
                 f"{k}={np.array2string(np.asarray(v), precision=4)}" for k, v in record["matrices"].items())}]
    print(_table(rows))
    print(f"wrote {args.out / 'fit.json'}")
    if args.save is not None:
        save_controller(controller, args.save, data.dt)
        print(f"wrote {args.save} (softctl run / hil run --controller-file {args.save})")
    return 0


def _cmd_identify(args) -> int:
    from .identification import identify, model_name, parse_orders
    from .report_identify import write_identification

    data = _load_data(args)
    report = identify(data, parse_orders(args.orders), args.holdout, structure=args.structure)
    files = write_identification(report, args.out)
    rows = [{"order": m["order"], "params": m["parameters"],
             "free-run fit (%)": ", ".join(f"{v:.1f}" for v in m["fit_percent_free_run"]),
             "one-step fit (%)": ", ".join(f"{v:.1f}" for v in m["fit_percent_one_step"]),
             "whiteness (%)": ", ".join(f"{v:.0f}" for v in m["whiteness_percent"]),
             "AIC": f"{m['aic']:.1f}", "chosen": "<-" if m["order"] == report["chosen"]["order"] else ""}
            for m in report["models"]]
    print(_table(rows))
    print(f"held-out: the last {report['samples'] - report['train_samples']} of {report['samples']} "
          f"samples; chosen {model_name(report)} by "
          f"held-out free-run fit (lowest AIC: order {report['chosen']['lowest_aic_order']})")
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def _named_values(text: str | None, option: str) -> dict | None:
    """``"a=1,b=2.5"`` -> ``{"a": 1.0, "b": 2.5}``; a malformed item is a usage error naming it."""
    if not text:
        return None
    values = {}
    for item in text.split(","):
        name, sep, value = item.partition("=")
        try:
            if not sep or not name.strip():
                raise ValueError
            values[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"{option} takes NAME=VALUE,..., got {item!r}") from None
    return values


def _strong_correlations(correlation: dict, limit: float = 0.95) -> list[str]:
    names, matrix = correlation["params"], np.asarray(correlation["matrix"], dtype=float)
    return [f"{names[i]} ~ {names[j]} ({matrix[i, j]:+.3f})" for i in range(len(names)) for j in range(i + 1, len(names))
            if np.isfinite(matrix[i, j]) and abs(matrix[i, j]) > limit]


def _cmd_calibrate(args) -> int:
    from .models import calibrate
    from .report_calibration import write_calibration

    data = _load_data(args)
    if args.max_samples is not None and len(data) > args.max_samples:
        print(f"calibrating on the first {args.max_samples} of {len(data)} samples (--max-samples)", file=sys.stderr)
        data = data.head(args.max_samples)
    elif len(data) > LARGE_CALIBRATION:
        # every sample is a node of the NLP: its size, its build and IPOPT's time grow with it
        print(f"warning: {len(data)} samples make an NLP of {len(data)} nodes; 5000 took about 3.5 minutes and "
              f"a few GB on a 2-core machine, and the time grows with the length: --max-samples N fits on the "
              f"first N", file=sys.stderr, flush=True)
    plant = make_plant(args.plant, preset=args.preset, dt=data.dt)
    params = args.params.split(",") if args.params else None
    print(f"calibrating {args.plant} ({getattr(plant, 'preset', '')}) on {len(data)} samples of "
          f"{args.data}, {args.holdout:.0%} held out", file=sys.stderr, flush=True)
    report = calibrate(plant, data, params, holdout=args.holdout, frame=not args.no_frame,
                       starts=args.starts, max_iter=args.max_iter,
                       lower=_named_values(args.lower, "--lower"), upper=_named_values(args.upper, "--upper"),
                       noise=not args.no_noise,
                       progress=lambda line: print("  " + line, file=sys.stderr, flush=True))
    files = write_calibration(report, args.out, preset=getattr(plant, "preset", None),
                              data=str(args.data), dt_s=data.dt)
    arx = report["arx_fit_percent_free_run"]
    rows = [{"parameter": k, "start": f"{report['start'][k]:.6g}", "estimate": f"{v:.6g}",
             "stderr": f"{report['stderr'][k]:.2g}"} for k, v in report["params"].items()]
    print(_table(rows))
    frame = report["frame"]
    print(f"tracker frame: offset {np.round(frame['offset_mm'], 3).tolist()} mm, "
          f"rotation {frame['rotation_rad']:.4f} rad")
    print("free-run fit (%): train " + ", ".join(f"{v:.1f}" for v in report["fit_percent_train"])
          + "; held out " + ", ".join(f"{v:.1f}" for v in report["fit_percent_free_run"])
          + ("; best ARX held out " + ", ".join(f"{v:.1f}" for v in arx) if arx else ""))
    if report["noise"]:
        found = report["noise"]
        print("noise (prediction error): measurement " + f"{found['measurement_noise_std_mm']:.3g} mm"
              + ("" if found["process_noise_std"] is None else f", process {found['process_noise_std']:.3g} per period")
              + "; the twin's options " + ", ".join(f"{k}={v:.3g}" for k, v in found["plant_options"].items()))
    for hit in report["at_bound"]:
        print(f"warning: {hit['param']} ended on its {hit['bound']} bound ({hit['value']:.6g}): the bound's "
              f"value, not the data's, and its standard error means nothing; {hit['try']}", file=sys.stderr)
    correlated = _strong_correlations(report["correlation"])
    if correlated:
        print("strongly correlated estimates (|r| > 0.95, the data hardly tell them apart): "
              + ", ".join(correlated), file=sys.stderr)
    solver = report["solver"]
    print(f"IPOPT: {solver['status']}, {solver['iterations']} iterations, {solver['seconds']:.1f} s")
    determined = report["identifiability"]["ok"]
    if not determined:
        print(f"warning: {report['identifiability']['message']}", file=sys.stderr)
    print("wrote " + ", ".join(str(f) for f in files)
          + (f"\nrun on the twin: softctl run --plant {args.plant} --plant-params {files[0]}" if determined and
             solver["success"] else "\nnot a twin to trust: see the warnings above"))
    return 0 if solver["success"] and determined else 1


def _cmd_tune(args) -> int:
    import json

    from .tuning import BUDGET, SEARCH_SPACES, check_seeds, tune

    def show(trial):
        params = ", ".join(f"{k}={v}" for k, v in trial["params"].items())
        spread = f" (mean; sd {trial['mae_sd_mm']:.4f} over the seeds)" if "mae_sd_mm" in trial else ""
        print(f"  {params:40s} MAE {trial['mae_mm']:.4f} mm{spread}  ({trial['seconds']:.1f} s)", flush=True)

    from .experiment import reading

    check_seeds(args.seeds)                 # before the first header line
    names = list(SEARCH_SPACES) if args.controller == "all" else args.controller.split(",")
    options, preset = _plant_options(args)      # a twin's parameters and noise, with --plant-params
    which = reading(make_plant(args.plant, preset=preset))
    if options:
        which += f"+{args.plant_params.parent.name or args.plant_params.stem}"
    out = args.out / which.replace(":", "_")
    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        seeds = f" of {args.seeds} seeds each" if args.seeds > 1 else ""
        print(f"tuning {name} on {which}'s tuning task, budget {BUDGET} runs{seeds}", flush=True)
        result = tune(name, plant=args.plant, preset=preset, seeds=args.seeds, progress=show, plant_options=options)
        path = out / f"tuning_{name}.json"
        path.write_text(json.dumps(result.to_dict(), indent=2) + "\n")
        print(f"best for {name}: {result.best}", flush=True)
        margin = result.margin()
        if margin is not None:
            print(f"  it beats the runner-up by {margin[0]:.4f} mm; its own sd over the seeds is "
                  f"{margin[1]:.4f} mm", flush=True)
        print(f"wrote {path}", flush=True)
    return 0


def _cmd_reproduce(args) -> int:
    from .experiment import plant_for_preset
    from .reproduce import PAPER, PLANTS, REPRODUCTIONS

    presets = {plant_for_preset(p): p for p in args.preset or []}
    names = list(PAPER) if args.name == "all" else [args.name]
    ON: dict[str, Any] = dict(PLANTS)
    if args.babble_kind is not None and args.name not in ("table4.1", "table4.2"):
        raise ValueError(f"--babble-kind applies to table4.1 and table4.2, not {args.name}")
    if args.name != "all" and presets and ON[args.name] is None:
        raise ValueError(f"{args.name} takes no --preset: it runs on no one plant reading")
    if args.name != "all" and presets and ON[args.name] not in presets:
        raise ValueError(f"{args.name} runs on the {ON[args.name]}; --preset {', '.join(presets.values())} "
                         "is another plant's")
    loud = not (args.json or args.quiet)
    say = print if loud else (lambda *a, **k: None)
    report = {}
    ahead = None
    if args.name == "all":                  # Table 4.2's network trains meanwhile (softctl.cache)
        from .reproduce.table4_2 import train_ahead
        ahead = train_ahead(presets.get(ON["table4.2"]))
    for name in names:
        out = args.out if len(names) == 1 else args.out / name
        options = {"preset": presets[ON[name]]} if ON[name] in presets else {}
        if args.babble_kind is not None:
            options["babble_kind"] = args.babble_kind
        if name == "table4.2" and ahead is not None:
            ahead.join()
        say(f"reproducing {name} -> {out}" + "".join(f" ({k.replace('_', ' ')} {v})" for k, v in options.items()),
            flush=True)
        import contextlib
        import io
        # with --json / -q, what a reproduction prints itself goes to stderr / nowhere
        sink = contextlib.nullcontext() if loud else contextlib.redirect_stdout(
            sys.stderr if args.json else io.StringIO())
        with sink:
            outcome = REPRODUCTIONS[name](out, progress=loud and not args.no_progress, **options)
        report[name] = {"rows": outcome["rows"], "files": outcome["files"]}
        if not outcome["rows"] or "mae_mm" not in outcome["rows"][0]:
            if name == "twins":
                say(Path(outcome["files"][1]).read_text().rstrip())
            say("wrote " + ", ".join(outcome["files"]))
            continue
        from .reproduce.report import comparison_cells
        say(_table(comparison_cells(outcome["rows"], outcome["paper"])))
        say("wrote " + ", ".join(outcome["files"]))
    claims = None
    if args.name == "all":
        from .reproduce.claims import write_claims
        files = write_claims(args.out)
        claims = json.loads(files[0].read_text())
        say(files[1].read_text().rstrip())
        say("wrote " + ", ".join(str(f) for f in files))
    if args.json:
        print(json.dumps({"reproductions": report, "claims": claims}, default=_plain))
    return 0


def _plain(value):
    """numpy scalars and arrays as JSON numbers and lists (json.dumps' ``default``)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _cmd_sweep(args) -> int:
    if sys.version_info >= (3, 11):
        import tomllib
    else:                 # Python 3.10
        import tomli as tomllib
    from .sweep import cases_from_config, run_sweep

    config = tomllib.loads(args.config.read_text())
    cases = cases_from_config(config)
    print(f"{len(cases)} cases -> {args.out / 'cases'}"
          + (f" on {args.scheduler}" if args.scheduler else f" on {args.n_jobs} local worker(s)"), flush=True)
    security = None
    if args.tls_ca_file or args.tls_cert:
        if not (args.tls_ca_file and args.tls_cert and args.scheduler):
            raise ValueError("TLS needs --scheduler tls://..., --tls-ca-file and --tls-cert "
                             "(and --tls-key unless the certificate file holds the key)")
        from .sweep import tls_security
        security = tls_security(args.tls_ca_file, args.tls_cert, args.tls_key)
    results = run_sweep(cases, args.out, n_jobs=args.n_jobs, scheduler=args.scheduler,
                        progress=not args.no_progress, security=security)
    rows = []
    for r in results:
        case = r["case"]
        params = ", ".join(f"{k}={v:g}" for k, v in case["params"].items())
        rows.append({"controller": case["controller"], "params": params, "seed": case["seed"],
                     "status": r["status"],
                     "MAE ± std (mm)": f"{r['mae_mm']:.3f} ± {r['std_mm']:.3f}" if r["status"] == "ok"
                     else r["error"][:60]})
    import json
    summary = args.out / "sweep.json"
    summary.write_text(json.dumps(results, indent=1, default=float) + "\n")
    print(_table(rows))
    print(f"wrote {summary}")
    return 0 if all(r["status"] == "ok" for r in results) else 1


def _cmd_analyze(args) -> int:
    from .report_analysis import analyze_data, analyze_run

    if (args.run_dir is None) == (args.data is None):
        raise ValueError("give a run folder or --data FILE (one of them)")
    if args.data is not None:
        report = analyze_data(_load_data(args), args.out, name=args.data.stem)
        failed = report["identification"][args.data.stem].get("error")
        if failed:           # the files say so too; the exit status must not say it worked
            print(f"softctl analyze: nothing could be identified from {args.data}: {failed}", file=sys.stderr)
            return 1
    else:
        analyze_run(args.run_dir, args.out)
    if args.json:
        print(json.dumps(json.loads((args.out / "analysis.json").read_text())))   # one line
        return 0
    if args.quiet:
        return 0
    print((args.out / "analysis.md").read_text())
    print(f"wrote {args.out / 'analysis.json'}, analysis.md and the figures in {args.out}")
    return 0


def _cmd_hil_emulate(args) -> int:
    import signal
    import time

    from .hil.emulator import RigEmulator

    def interrupt(signum, frame):   # SIGTERM stops the emulator as Ctrl-C does
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    emulator = RigEmulator(args.serial, args.tracker, robot=args.robot, time_scale=args.time_scale,
                           tracker_rate=args.tracker_rate, tracker_latency=args.tracker_latency_ms / 1e3,
                           tracker_clock_offset=args.tracker_clock_offset,
                           tracker_clock_drift=args.tracker_clock_drift_ppm * 1e-6,
                           tracker_origin=_pair(args.tracker_origin, "--tracker-origin"),
                           drop=args.drop, corrupt=args.corrupt, tracker_drop=args.tracker_drop,
                           latency=args.latency_ms / 1e3, seed=args.seed, noise_seed=args.noise_seed,
                           tracker_restart_at=args.tracker_restart_at,
                           tracker_glitch=None if args.tracker_glitch is None
                           else _pair(args.tracker_glitch, "--tracker-glitch"),
                           **({} if args.preset is None else {"preset": args.preset}))
    if args.realtime:       # after building the model (imports, JIT): its threads inherit the policy
        from .hil.realtime import enable_realtime
        refused = enable_realtime(priority=60, pin=False)
        if refused:
            print("realtime: not permitted here, running without: " + "; ".join(refused),
                  file=sys.stderr, flush=True)
    emulator.start()
    print(f"serial: {emulator.serial_address}", flush=True)
    print(f"tracker: streaming to {args.tracker}", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        emulator.stop()
        print(json.dumps(emulator.state()), flush=True)
    return 0


def _cmd_hil_run(args) -> int:
    from .hil.session import hil_run

    if not (np.isfinite(args.rate) and args.rate > 0):
        raise ValueError(f"--rate must be a positive number of Hz, got {args.rate:g}")
    task = _task(args, 1.0 / args.rate, "spiral")
    outcome = hil_run(args.serial, args.tracker, args.controller, task, args.rate, args.out,
                      babble_samples=args.babble, seed=args.seed, settle=args.settle,
                      progress=not args.no_progress, time_scale=args.time_scale,
                      slew_limit=args.slew_limit, pacing=args.pacing, realtime=args.realtime,
                      babble_kind=args.babble_kind, controller_file=args.controller_file,
                      tuned_for=args.tuned_for, setpoint_limit=args.setpoint_limit,
                      max_speed=None if args.max_speed == 0 else args.max_speed)
    summary, timing = outcome["result"].summary(), outcome["timing"]
    print(_table([{"controller": summary["controller"], "task": summary["task"],
                   "MAE ± std (mm)": f"{summary['mae_mm']:.3f} ± {summary['std_mm']:.3f}",
                   "pacing": timing["pacing"],
                   "jitter p99 (us)": f"{timing['jitter_us_p99']:.0f}", "overruns": timing["overruns"],
                   "age p99 (ms)": "-" if timing["age_ms_p99"] is None else f"{timing['age_ms_p99']:.1f}",
                   "dropouts": timing["tracker_dropouts"], "serial retries": timing["serial_retries"],
                   "QP failures": f"{summary['qp_failures']} / {summary['qp_solves']}" if "qp_solves" in summary else "-",
                   "outliers": summary.get("outliers_rejected", "-")}]))
    print(f"wrote {args.out}/result.json, result.npz, tracking.png, timing.json, log.jsonl")
    return 0


def _cmd_replay(args) -> int:
    from .hil.replay import replay

    summary = replay(args.log, args.out)
    print(_table([summary["table"]]))
    print(f"wrote {summary['figure']}")
    return 0



class _ExampleHelp(argparse.HelpFormatter):
    """argparse's help, but an epilog that starts ``example:`` is printed as written."""

    def _fill_text(self, text, width, indent):
        if text.startswith("example:"):
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)


class _DefaultsHelp(_ExampleHelp, argparse.ArgumentDefaultsHelpFormatter):
    """Each option's default beside its help, unless the help already says it or there is none
    to say (a default of None means "decided at run time", which the help explains)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default is None or "default" in text:
            return text
        return super()._get_help_string(action)


# The last line of each command's --help: one command to copy (tests/test_cli.py parses each, and
# docs/cli.md shows them through the parser itself, so neither can drift from the options).
EXAMPLES = {
    "run": "softctl run --plant pneumatic --controller mpc --out runs/mpc",
    "fit": "softctl fit --controller adapj --data rig.csv --s-columns x,y --a-columns a_h,a_v "
           "--time-column t --action-scale 50 --save runs/adapj.json",
    "identify": "softctl identify --data rig.csv --s-columns x,y --a-columns a_h,a_v --time-column t "
                "--action-scale 50 --orders 1:3 --out runs/identify",
    "calibrate": "softctl calibrate --plant pneumatic --data rig.csv --s-columns x,y --a-columns a_h,a_v "
                 "--time-column t --action-scale 50 --out runs/calibrate",
    "validate": "softctl validate --plant-params runs/calibrate/calibration.json --run runs/rig/log.jsonl "
                "--controller-file runs/adapj.json --seeds 5 --out runs/validate",
    "reproduce": "softctl reproduce table4.1 --out runs/table4.1",
    "analyze": "softctl analyze runs/demo --out runs/analysis",
    "hil": "softctl hil emulate --serial pty --tracker udp://127.0.0.1:9000",
    "hil emulate": "softctl hil emulate --serial pty --tracker udp://127.0.0.1:9000",
    "hil run": "softctl hil run --serial /dev/ttyACM0 --tracker udp://127.0.0.1:9000 --controller adapj "
               "--task spiral --rate 10 --out runs/rig",
    "replay": "softctl replay runs/rig/log.jsonl",
    "sweep": "softctl sweep examples/sweep_finger.toml --out runs/sweep",
    "tune": "softctl tune --controller all --out runs/tuning",
}


def _with_examples(parser: argparse.ArgumentParser, path: str = "") -> argparse.ArgumentParser:
    """Each subcommand's epilog: its line of ``EXAMPLES``, kept as written (not reflowed)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                command = f"{path} {name}".strip()
                sub.epilog = f"example:\n  {EXAMPLES[command]}"
                if not issubclass(sub.formatter_class, _ExampleHelp):
                    sub.formatter_class = _ExampleHelp
                _with_examples(sub, command)
    return parser


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="softctl",
        description="Optimisation-centred control of soft manipulators: AdapJ and its "
                    "baselines on simulated plants and on the pneumatic rig.",
        epilog="Run 'softctl COMMAND --help' for a command's options.")
    parser.add_argument("--version", action="version", version=f"softctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    run = sub.add_parser(
        "run", help="run one controller on one plant and task; write result.json and tracking.png",
        description="Initialise a controller the paper's way (motor babbling on the plant, "
                    "then its own fit), close the loop on a task, print MAE ± std (mm), "
                    "compute time per step, parameter count and fit time, and write "
                    "OUT/result.json, OUT/result.npz and OUT/tracking.png.",
        formatter_class=_DefaultsHelp)
    run.add_argument("--plant", default="finger", choices=sorted(PLANTS), help="plant model")
    run.add_argument("--controller", default="adapj", choices=sorted(CONTROLLERS), help="controller")
    run.add_argument("--task", default=None, choices=sorted(TASKS),
                     help="reference trajectory (default: sine-steps on the finger, spiral on the pneumatic plant)")
    _add_task_file_options(run)
    run.add_argument("--out", type=Path, default=Path("runs/latest"), help="output folder")
    run.add_argument("--seed", type=int, default=0, help="seeds babbling and measurement noise")
    run.add_argument("--seeds", type=_positive_int, default=1,
                     help="run K noise draws of the plant (seeds SEED .. SEED+K-1) with the same "
                          "controller: result.json's \"seeds\" and seeds.png")
    run.add_argument("--dt", type=float, default=None,
                     help="control period, s (default: the plant's: 0.1, finger paper 0.2)")
    run.add_argument("--preset", default=None, help=_PRESET_HELP)
    run.add_argument("--noise-std", type=float, default=None,
                     help="measurement noise, mm (default: the plant's: 0 finger, 0.1 pneumatic)")
    run.add_argument("--fit-samples", type=_positive_int, default=None,
                     help="babbling samples for the fit (default: the paper's, 100 for adapj)")
    run.add_argument("--rule", choices=UPDATE_RULES, default=None,
                     help="AdapJ online update rule (default lm)")
    run.add_argument("--trust-radius", type=float, default=None,
                     help="AdapJ's largest parameter step per update (eq. 2.11)")
    _add_init_options(run)
    run.add_argument("--plant-params", type=Path, default=None,
                     help="a JSON file of the plant's physical parameters ({\"params\": {...}})")
    run.add_argument("--plant-model", type=Path, default=None,
                     help="an identified model to run instead of --plant (softctl identify's model.json)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_output_options(run)
    run.add_argument("--no-cache", action="store_true",
                         help="train every network anew: read nothing from, and write nothing to, softctl's cache of trained networks (softctl.cache)")
    run.set_defaults(handler=_cmd_run)

    fit = sub.add_parser(
        "fit", help="fit AdapJ or MPC on recorded data (CSV, rig log, .npz); write fit.json",
        description="Fit a controller the paper's way (AdapJ: eq. 2.10 on the first 100 samples; "
                    "MPC: least squares on 5000) on a recording, write OUT/fit.json and, with "
                    "--save, a controller file that `softctl run` and `softctl hil run` take with "
                    "--controller-file.",
        formatter_class=_DefaultsHelp)
    _add_data_options(fit)
    fit.add_argument("--controller", default="adapj", choices=("adapj", "mpc"),
                     help="the controller whose model is fitted")
    fit.add_argument("--samples", type=_positive_int, default=None,
                     help="samples to fit on (default: the paper's, 100 for adapj, 5000 for mpc)")
    fit.add_argument("--tuned-for", choices=sorted(PLANTS), default=None,
                     help="whose tuned update options to use (default: finger for 1-D data, "
                          "pneumatic for 2-D)")
    fit.add_argument("--save", type=Path, default=None, help="also write the controller to this JSON file")
    fit.add_argument("--out", type=Path, default=Path("runs/fit"), help="output folder")
    fit.set_defaults(handler=_cmd_fit)

    ident = sub.add_parser(
        "identify", help="ARX or subspace models of recorded data, scored by held-out free-run simulation",
        description="Fit ARX(k, k) for each order (or, with --structure subspace, a state space of "
                    "each state dimension, its noise model estimated) on the first part of a recording "
                    "and score them on the held-out rest: free-run simulation fit (per output), one-step fit, "
                    "residual whiteness, AIC; choose an order and write OUT/identify.json, the "
                    "model (model.json: state space and transfer function) and plots.",
        formatter_class=_DefaultsHelp)
    _add_data_options(ident)
    ident.add_argument("--structure", choices=["arx", "subspace"], default="arx",
                       help="arx: ARX(k, k), its noise model fixed by the structure; subspace: a minimal "
                            "state space whose noise model (the Kalman gain K) is estimated too")
    ident.add_argument("--orders", default="1:3", help="orders to try: 1:3 or 1,2,4 (ARX's k; subspace: "
                       "the state dimension, e.g. 2:6)")
    ident.add_argument("--holdout", type=float, default=0.2, help="fraction held out at the end")
    ident.add_argument("--out", type=Path, default=Path("runs/identify"), help="output folder")
    ident.set_defaults(handler=_cmd_identify)

    cal = sub.add_parser(
        "calibrate", help="fit a plant model's physical parameters to a recording (CasADi + IPOPT)",
        description="Estimate the named physical parameters of the simulated plant, and the "
                    "tracker frame's offset and rotation, from a recording: multiple shooting "
                    "with the plant's own step function, solved by IPOPT. Write "
                    "OUT/calibration.json (params, standard errors, free-run fits of the model and "
                    "of the best ARX on the held-out part) and plots.",
        formatter_class=_DefaultsHelp)
    _add_data_options(cal)
    cal.add_argument("--plant", required=True, choices=sorted(PLANTS), help="the model to calibrate")
    cal.add_argument("--preset", default=None, help=_PRESET_HELP)
    cal.add_argument("--params", default=None,
                     help="comma-separated parameter names (default: pneumatic pressure_gain,"
                          "damping,fill_time,vent_time; finger actuation_gain,damping)")
    cal.add_argument("--holdout", type=float, default=0.2, help="fraction held out at the end")
    cal.add_argument("--starts", type=int, default=1, help="IPOPT starts (the others random within bounds)")
    cal.add_argument("--max-iter", type=int, default=100, help="IPOPT iterations per start")
    cal.add_argument("--lower", default=None, metavar="NAME=VALUE,...",
                     help="lower bounds by name (default: 0.2x each start)")
    cal.add_argument("--upper", default=None, metavar="NAME=VALUE,...",
                     help="upper bounds by name (default: 5x each start)")
    cal.add_argument("--no-frame", action="store_true", help="do not estimate the tracker frame")
    cal.add_argument("--max-samples", type=_positive_int, default=None,
                     help="fit on the first N samples (each sample is a node of the NLP: 5000 take minutes)")
    cal.add_argument("--no-noise", action="store_true",
                     help="do not estimate the noise (measurement and process, by the EKF's prediction error)")
    cal.add_argument("--out", type=Path, default=Path("runs/calibrate"), help="output folder")
    cal.set_defaults(handler=_cmd_calibrate)

    val = sub.add_parser(
        "validate", help="replay a recorded closed-loop run on a twin: does it predict the rig's error?",
        description="Run the recorded run's controller (a controller file) on the twin towards the "
                    "same targets over --seeds noise draws, and compare with the recording: "
                    "measured and predicted MAE, their ratio, the paths' fit and the actions' rms "
                    "difference. Write OUT/validation.json and OUT/validation.png. The recording "
                    "is a rig run's log.jsonl (its run phase) or a CSV file whose row t holds s_t, "
                    "a_t (chosen for the next row's target) and sd_t.",
        formatter_class=_DefaultsHelp)
    val.add_argument("--plant", default="pneumatic", choices=sorted(PLANTS), help="the twin's model")
    val.add_argument("--preset", default=None, help=_PRESET_HELP)
    val.add_argument("--plant-params", type=Path, default=None,
                     help="the twin's parameters: a calibration.json ({\"params\": {...}})")
    val.add_argument("--plant-model", type=Path, default=None,
                     help="or an identified twin: softctl identify's model.json")
    val.add_argument("--run", dest="recording", type=Path, required=True,
                     help="the recorded run: a rig's log.jsonl, a softctl run's result.npz, or CSV")
    val.add_argument("--s-columns", default=None, help="CSV: the measurement columns, mm")
    val.add_argument("--a-columns", default=None, help="CSV: the action columns, in [-1, 1]")
    val.add_argument("--sd-columns", default=None, help="CSV: the target columns, mm")
    val.add_argument("--time-column", default=None, help="CSV: a regular time column, s (gives dt)")
    val.add_argument("--dt", type=float, default=None, help="CSV: control period, s")
    val.add_argument("--controller-file", type=Path, required=True,
                     help="the controller the run used (softctl fit --save)")
    val.add_argument("--seeds", type=_positive_int, default=5, help="noise draws of the twin")
    val.add_argument("--quiet", action="store_true", help="no line per seed")
    val.add_argument("--out", type=Path, default=Path("runs/validate"), help="output folder")
    val.set_defaults(handler=_cmd_validate)

    from .reproduce import REPRODUCTIONS
    reproduce = sub.add_parser(
        "reproduce", help="regenerate one of the paper's results in simulation",
        description="Regenerate a table or figure of the paper in simulation, print our numbers "
                    "beside the paper's, and write OUT/NAME.json, OUT/NAME.md and the figure.",
        formatter_class=_DefaultsHelp)
    reproduce.add_argument("name", choices=sorted(REPRODUCTIONS) + ["all"],
                           help="what to reproduce: a table or figure of the paper, all of them, or twins "
                                "(softctl's own check that its twins predict closed loops; not in all)")
    reproduce.add_argument("--out", type=Path, default=Path("runs/reproduce"), help="output folder")
    reproduce.add_argument("--no-progress", action="store_true", help="no progress output")
    _add_output_options(reproduce)
    reproduce.add_argument("--preset", action="append", default=None,
                           help="a plant reading, for the reproductions on that plant; repeat for "
                                "both (e.g. --preset paper --preset smooth). " + _PRESET_HELP)
    reproduce.add_argument("--babble-kind", choices=BABBLE_KINDS, default=None,
                           help="Tables 4.1 and 4.2: initialise every controller from this kind of "
                                "babbling (default: each controller's tuned kind)")
    reproduce.add_argument("--no-cache", action="store_true",
                               help="train every network anew: read nothing from, and write nothing to, softctl's cache of trained networks (softctl.cache)")
    reproduce.set_defaults(handler=_cmd_reproduce)

    analyze = sub.add_parser(
        "analyze", help="linear-systems report of a run, or of any recording, from its own data",
        description="Read a run written by `softctl run` or `softctl hil run`, identify ARX models "
                    "from its own recorded data (its run and its babbling; free-run fit on held-out "
                    "data), and for an AdapJ run analyse the controller, its implied model and the "
                    "closed loop; write OUT/analysis.json, OUT/analysis.md and plots. With --data "
                    "FILE instead of a run: the identification of that recording alone.",
        formatter_class=_DefaultsHelp)
    analyze.add_argument("run_dir", type=Path, nargs="?", default=None,
                         help="a folder written by softctl run or softctl hil run")
    _add_data_options(analyze, required=False)
    analyze.add_argument("--out", type=Path, default=Path("runs/analysis"), help="output folder")
    _add_output_options(analyze)
    analyze.set_defaults(handler=_cmd_analyze)

    hil = sub.add_parser("hil", help="hardware in the loop: run on the rig, or emulate it",
                         description="Run a controller on the pneumatic rig, or emulate the rig "
                                     "(firmware protocol + tracker) for tests without hardware.")
    hil_sub = hil.add_subparsers(dest="hil_command", metavar="HIL_COMMAND", required=True)
    emulate = hil_sub.add_parser(
        "emulate", help="emulate the rig: the firmware on a pty or TCP port, the tracker on UDP",
        description="Speak the valve firmware's protocol on a pseudo-terminal (--serial pty) or a "
                    "TCP port (--serial tcp://127.0.0.1:PORT), with the simulated manipulator behind "
                    "it, and stream its end position over UDP. Prints the serial address to connect to.",
        formatter_class=_DefaultsHelp)
    emulate.add_argument("--serial", default="pty", help="pty, or tcp://host:port")
    emulate.add_argument("--tracker", default="udp://127.0.0.1:9000",
                         help="where to send tracker frames; ?key_env=NAME signs them (format v2) "
                              "with the key in the environment variable NAME")
    emulate.add_argument("--robot", type=int, default=1, choices=(1, 2, 3),
                         help="which of the paper's three manipulators is simulated")
    emulate.add_argument("--preset", default=None, choices=("rig", "smooth", "recorded"),
                         help="the simulated manipulator's reading (default: rig)")
    emulate.add_argument("--time-scale", type=float, default=1.0,
                         help="simulated seconds per wall-clock second")
    emulate.add_argument("--tracker-rate", type=float, default=100.0,
                         help="tracker frames per simulated second")
    emulate.add_argument("--drop", type=float, default=0.0, help="probability a command is lost")
    emulate.add_argument("--corrupt", type=float, default=0.0, help="probability a reply is corrupted")
    emulate.add_argument("--tracker-drop", type=float, default=0.0, help="probability a tracker frame is lost")
    emulate.add_argument("--latency-ms", type=float, default=0.0, help="added reply latency, ms")
    emulate.add_argument("--tracker-latency-ms", type=float, default=0.0,
                         help="tracker frames' capture-to-delivery latency, ms of simulated time")
    emulate.add_argument("--tracker-clock-offset", type=float, default=0.0,
                         help="offset of the tracker's clock (its datagram stamps) from the monotonic one, s")
    emulate.add_argument("--tracker-clock-drift-ppm", type=float, default=0.0,
                         help="drift of the tracker's clock, parts per million")
    emulate.add_argument("--tracker-origin", default="0,0",
                         help="where the rest position lies in the tracker's frame, x,y mm")
    emulate.add_argument("--realtime", action="store_true",
                         help="SCHED_FIFO and mlockall where permitted, so that the emulated rig "
                              "keeps its timing on a loaded machine (it stands for hardware)")
    emulate.add_argument("--tracker-restart-at", type=float, default=None, metavar="S",
                         help="the tracker streamer restarts at S s of plant time (frame numbers from 0)")
    emulate.add_argument("--tracker-glitch", default=None, metavar="S,MM",
                         help="the first frame at or after S s of plant time reports x off by MM mm")
    emulate.add_argument("--seed", type=int, default=0,
                         help="seeds the faults, the noise and the tracker's phase against the loop")
    emulate.add_argument("--noise-seed", type=int, default=None,
                         help="seeds the tracker's noise alone (default: --seed): the same phase "
                              "with an independent draw of the noise")
    emulate.set_defaults(handler=_cmd_hil_emulate)
    hil_run_parser = hil_sub.add_parser(
        "run", help="babble, initialise and run a controller on the rig",
        description="Open the valve board (--serial: /dev/ttyACM0, socket://..., a pty) and the "
                    "tracker (--tracker udp://host:port or vicon://host/subject), babble on the rig, "
                    "initialise the controller, run the task at --rate Hz, and write the result "
                    "files of `softctl run` plus timing.json and the sample log log.jsonl. "
                    "Every chamber is vented on any exit (end, error, Ctrl-C, SIGTERM).",
        formatter_class=_DefaultsHelp)
    hil_run_parser.add_argument("--serial", required=True, help="the valve board's serial URL")
    hil_run_parser.add_argument("--tracker", required=True,
                                help="udp://host:port[?from=ADDR[:PORT]&key_env=NAME&latency_ms=L] or "
                                     "vicon://host/subject; listening beyond loopback needs from= "
                                     "(see docs/hil.md, Security)")
    hil_run_parser.add_argument("--controller", default="adapj", choices=sorted(CONTROLLERS),
                                help="controller")
    hil_run_parser.add_argument("--tuned-for", default=None, choices=sorted(TUNED),
                                help="whose tuned options the controller takes (default: pneumatic, "
                                     "the manipulator's rig reading; pneumatic:smooth for an "
                                     "emulator on --preset smooth)")
    hil_run_parser.add_argument("--task", default=None, choices=sorted(TASKS),
                                help="reference trajectory, sampled at --rate (default: spiral)")
    _add_task_file_options(hil_run_parser)
    hil_run_parser.add_argument("--rate", type=float, default=10.0, help="control rate, Hz (of plant time)")
    hil_run_parser.add_argument("--time-scale", type=float, default=1.0,
                                help="plant seconds per wall second: 1 on the rig; match an emulator's")
    hil_run_parser.add_argument("--out", type=Path, default=Path("runs/rig"), help="output folder")
    hil_run_parser.add_argument("--babble", type=_positive_int, default=None,
                                help="babbling samples (default: the paper's for the controller)")
    hil_run_parser.add_argument("--settle", type=float, default=1.0, help="seconds vented before the run")
    hil_run_parser.add_argument("--slew-limit", type=float, default=2.0,
                                help="largest action change per step (2: none inside [-1, 1])")
    hil_run_parser.add_argument("--pacing", choices=PACINGS, default="auto",
                                help="what times each measurement: 'tracker' = every k-th tracker "
                                     "frame (the rate must divide the tracker's), 'clock' = fixed "
                                     "ticks, 'auto' = 'tracker' when the measured tracker rate is a "
                                     "whole multiple of --rate, else 'clock'")
    hil_run_parser.add_argument("--realtime", action="store_true",
                                help="SCHED_FIFO priority, mlockall and a pinned CPU where permitted "
                                     "(one line says what was refused; the run goes on)")
    hil_run_parser.add_argument("--setpoint-limit", type=float, default=None, metavar="F",
                                help="the valve board clamps every chamber set-point to F of full "
                                     "scale (firmware 1.1; default: the board's own limit)")
    hil_run_parser.add_argument("--max-speed", type=float, default=MAX_SPEED_MM_S, metavar="MM_S",
                                help="a tracker position farther from the last one than this speed "
                                     "allows is a dropout ('implausible'); 0 checks nothing")
    _add_init_options(hil_run_parser)
    hil_run_parser.add_argument("--seed", type=int, default=0, help="seeds the babbling and the controller's fit")
    hil_run_parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    hil_run_parser.add_argument("--no-cache", action="store_true",
                                    help="train every network anew: read nothing from, and write nothing to, softctl's cache of trained networks (softctl.cache)")
    hil_run_parser.set_defaults(handler=_cmd_hil_run)

    replay_parser = sub.add_parser(
        "replay", help="summarise and plot a rig run's sample log",
        description="Read a log.jsonl written by `softctl hil run` (complete or cut short by a "
                    "crash), print its summary and draw its plots.",
        formatter_class=_DefaultsHelp)
    replay_parser.add_argument("log", type=Path)
    replay_parser.add_argument("--out", type=Path, default=None,
                               help="folder for the plot (default: next to the log)")
    replay_parser.set_defaults(handler=_cmd_replay)

    sweep = sub.add_parser(
        "sweep", help="run a user-defined sweep (TOML): plant parameters x controllers x seeds",
        description="Run every case of a sweep configuration (see examples/sweep_finger.toml) "
                    "on local processes or a Dask cluster. Each finished case is written to "
                    "OUT/cases/ at once; running the same command again resumes.",
        formatter_class=_DefaultsHelp)
    sweep.add_argument("config", type=Path, help="the sweep's TOML file")
    sweep.add_argument("--out", type=Path, default=Path("runs/sweep"), help="output folder")
    sweep.add_argument("--n-jobs", type=int, default=-1, help="local worker processes (-1: all cores)")
    sweep.add_argument("--scheduler", default=None,
                       help="a Dask distributed scheduler address, tcp://host:port or tls://host:port, "
                            "instead of local workers (needs softctl[dask])")
    sweep.add_argument("--tls-ca-file", default=None, help="TLS: the CA certificate of the cluster (PEM)")
    sweep.add_argument("--tls-cert", default=None, help="TLS: this client's certificate (PEM)")
    sweep.add_argument("--tls-key", default=None, help="TLS: this client's private key (PEM)")
    sweep.add_argument("--no-progress", action="store_true", help="no progress bar")
    sweep.add_argument("--no-cache", action="store_true",
                           help="train every network anew: read nothing from, and write nothing to, softctl's cache of trained networks (softctl.cache)")
    sweep.set_defaults(handler=_cmd_sweep)

    from .tuning import SEARCH_SPACES
    tune = sub.add_parser(
        "tune", help="tune a controller's hyperparameters on the tuning task (not the scored one)",
        description="The tuning procedure of softctl.tuning: the same budget of closed-loop "
                    "runs for every controller, on softctl.tasks.tuning(), lowest MAE wins. "
                    "Writes OUT/tuning_NAME.json with every trial.",
        formatter_class=_DefaultsHelp)
    tune.add_argument("--controller", default="all",
                      help=f"one of {sorted(SEARCH_SPACES)}, several joined by commas, or all")
    tune.add_argument("--plant", default="finger", choices=sorted(PLANTS), help="plant model")
    tune.add_argument("--preset", default=None, help=_PRESET_HELP)
    tune.add_argument("--plant-params", type=Path, default=None,
                      help="tune on a twin: a calibration.json (its parameters, noise and preset)")
    tune.add_argument("--out", type=Path, default=Path("runs/tuning"), help="output folder")
    tune.add_argument("--seeds", type=int, default=1,
                      help="run each candidate from this many seeds and rank by the mean MAE (K times the "
                           "runs): shows whether the winner wins by more than the seeds' spread")
    tune.add_argument("--no-cache", action="store_true",
                          help="train every network anew: read nothing from, and write nothing to, softctl's cache of trained networks (softctl.cache)")
    tune.set_defaults(handler=_cmd_tune)
    return _with_examples(parser)


# Paths a command reads: the argument's name -> what it must be.
_INPUTS = {"config": "file", "log": "file", "run_dir": "folder", "recording": "file", "controller_file": "file",
           "plant_params": "file", "plant_model": "file", "task_file": "file"}


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"a whole number >= 1, got {value}")
    return value


def _check_paths(args) -> None:
    """Every input exists and the output folder can be made, before any work (ValueError)."""
    for name, kind in _INPUTS.items():
        path = getattr(args, name, None)
        if path is None:
            continue
        if not path.exists():
            raise ValueError(f"{path}: no such {kind}")
        if (kind == "file") != path.is_file():
            raise ValueError(f"{path}: not a {kind}")
    out = getattr(args, "out", None)
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"--out {out}: cannot be made a folder ({exc.strerror or exc})") from None
        try:                     # an existing folder that cannot be written: now, not after the work
            import tempfile
            with tempfile.NamedTemporaryFile(dir=out, prefix=".softctl-probe-"):
                pass
        except OSError as exc:
            raise ValueError(f"--out {out}: cannot be written ({exc.strerror or exc})") from None


def main(argv: list[str] | None = None) -> int:
    import matplotlib
    matplotlib.use("Agg")            # the CLI writes figures to files; no screen needed
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if getattr(args, "no_cache", False):
        os.environ["SOFTCTL_NO_CACHE"] = "1"      # read by softctl.cache, here and in workers
    try:
        _check_paths(args)
        return args.handler(args)
    except BrokenPipeError:          # `softctl ... | head`: the reader left; nothing to report
        sys.stderr.close()
        return 0
    except MissingExtra as exc:      # one line naming the extra to install
        print(f"softctl {args.command}: {exc}", file=sys.stderr)
        return 2
    except (ValueError, KeyError) as exc:
        print(f"softctl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:    # Ctrl-C, or SIGTERM on hil run (vent_on_signals): vented, logged
        from .hil.rig import stop_reason
        print(f"softctl {args.command}: stopped, {stop_reason(exc)}"
              + ("; the rig was vented and the log says so" if args.command == "hil" else ""), file=sys.stderr)
        return 130
    except (RigSafetyStop, ValveBoardError) as exc:     # the rig was vented; the log is complete
        print(f"softctl {args.command}: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:                              # a file or device failed mid-run
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"softctl {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
