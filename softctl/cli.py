"""The ``softctl`` command line.

    softctl run --plant finger --controller adapj --task sine-steps --out runs/demo

Every command that produces numbers also writes them as JSON under ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from . import __version__
from .experiment import CONTROLLERS, PLANTS, TASKS, make_controller, make_plant, make_task
from .solvers import UPDATE_RULES

__all__ = ["main"]


def _table(rows: list[dict]) -> str:
    """A plain-text table of ``rows`` (same keys), columns padded."""
    keys = list(rows[0])
    cells = [[str(r[k]) for k in keys] for r in rows]
    widths = [max(len(k), *(len(c[i]) for c in cells)) for i, k in enumerate(keys)]
    line = lambda vals: "  ".join(v.rjust(w) for v, w in zip(vals, widths))
    return "\n".join([line(keys), line(["-" * w for w in widths])] + [line(c) for c in cells])


def _cmd_run(args) -> int:
    plant = make_plant(args.plant, dt=args.dt, noise_std=args.noise_std, seed=args.seed)
    task = make_task(args.task, plant.dt)
    options = {}
    if args.controller == "adapj":
        for key in ("rule", "trust_radius"):
            if getattr(args, key) is not None:
                options[key] = getattr(args, key)
    print(f"initialising {args.controller} on {args.plant} "
          f"({args.fit_samples or CONTROLLERS[args.controller][1]} babbling samples, seed {args.seed})",
          file=sys.stderr)
    controller = make_controller(args.controller, plant, seed=args.seed,
                                 n_samples=args.fit_samples, **options)
    from .runner import run
    result = run(plant, controller, task, seed=args.seed, progress=not args.no_progress)
    out = result.save(args.out)
    from .plots import tracking_figure
    tracking_figure(result, out / "tracking.png")
    summary = result.summary()
    print(_table([{
        "controller": summary["controller"], "plant": summary["plant"], "task": summary["task"],
        "MAE ± std (mm)": f"{summary['mae_mm']:.3f} ± {summary['std_mm']:.3f}",
        "step median (us)": f"{summary['step_time_us_median']:.1f}",
        "params": summary["n_params"],
        "fit (ms)": f"{summary['fit_time_ms']:.2f}",
        "fit samples": summary["n_fit_samples"],
    }]))
    if "matrices_final" in summary:
        for when in ("initial", "final"):
            mats = summary[f"matrices_{when}"]
            text = ", ".join(f"{k}={np.array2string(np.asarray(v), precision=4)}" for k, v in mats.items())
            print(f"{when:>7}: {text}")
    print(f"wrote {out / 'result.json'}, {out / 'result.npz'}, {out / 'tracking.png'}")
    return 0


def _cmd_tune(args) -> int:
    import json
    from .tuning import BUDGET, SEARCH_SPACES, tune

    def show(trial):
        params = ", ".join(f"{k}={v}" for k, v in trial["params"].items())
        print(f"  {params:40s} MAE {trial['mae_mm']:.4f} mm  ({trial['seconds']:.1f} s)", flush=True)

    names = list(SEARCH_SPACES) if args.controller == "all" else args.controller.split(",")
    out = args.out / args.plant
    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        print(f"tuning {name} on {args.plant}'s tuning task, budget {BUDGET} runs", flush=True)
        result = tune(name, plant=args.plant, progress=show)
        path = out / f"tuning_{name}.json"
        path.write_text(json.dumps(result.to_dict(), indent=2) + "\n")
        print(f"best for {name}: {result.best}\nwrote {path}", flush=True)
    return 0


def _cmd_reproduce(args) -> int:
    from .reproduce import REPRODUCTIONS

    names = list(REPRODUCTIONS) if args.name == "all" else [args.name]
    for name in names:
        out = args.out if len(names) == 1 else args.out / name
        print(f"reproducing {name} -> {out}", flush=True)
        outcome = REPRODUCTIONS[name](out, progress=not args.no_progress)
        paper = {(r["scenario"], r["controller"]): r for r in outcome["paper"]}
        if not outcome["rows"] or "mae_mm" not in outcome["rows"][0]:
            print("wrote " + ", ".join(outcome["files"]))
            continue
        table = []
        for row in outcome["rows"]:
            ref = paper.get((row["scenario"], row["controller"]), {})
            line = {"scenario": row["scenario"], "controller": row["controller"],
                    "MAE ± std (mm)": f"{row['mae_mm']:.2f} ± {row['std_mm']:.2f}",
                    "paper (mm)": f"{ref['mae_mm']:.2f} ± {ref['std_mm']:.2f}" if ref else "-"}
            if "step_time_us_mean" in row:
                line["step (ms)"] = f"{row['step_time_us_mean'] / 1e3:.3f}"
                line["paper (ms)"] = f"{ref['step_time_us_mean'] / 1e3:.2f}" if ref.get("step_time_us_mean") else "-"
            if row.get("n_params") is not None:
                line["params"] = row["n_params"]
            if row.get("fit_time_ms") is not None:
                line["fit (ms)"] = f"{row['fit_time_ms']:.1f}"
                line["paper fit (ms)"] = f"{ref['fit_time_ms']:.2f}" if ref.get("fit_time_ms") else "-"
            table.append(line)
        print(_table(table))
        print("wrote " + ", ".join(outcome["files"]))
    return 0


def _cmd_sweep(args) -> int:
    try:
        import tomllib
    except ImportError:   # Python 3.10
        import tomli as tomllib
    from .sweep import cases_from_config, run_sweep

    config = tomllib.loads(args.config.read_text())
    cases = cases_from_config(config)
    print(f"{len(cases)} cases -> {args.out / 'cases'}"
          + (f" on {args.scheduler}" if args.scheduler else f" on {args.n_jobs} local worker(s)"), flush=True)
    results = run_sweep(cases, args.out, n_jobs=args.n_jobs, scheduler=args.scheduler,
                        progress=not args.no_progress)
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
    from .report_analysis import analyze_run

    report = analyze_run(args.run_dir, args.out)
    print((args.out / "analysis.md").read_text())
    print(f"wrote {args.out / 'analysis.json'}, analysis.md, pole_zero.png, closed_loop.png, parameters.png")
    return 0 if report else 1


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="softctl",
        description="Optimisation-centred control of soft manipulators: AdapJ and its "
                    "baselines on simulated plants (and, later, the pneumatic rig).",
        epilog="Run 'softctl COMMAND --help' for a command's options.")
    parser.add_argument("--version", action="version", version=f"softctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    run = sub.add_parser(
        "run", help="run one controller on one plant and task; write result.json and tracking.png",
        description="Initialise a controller the paper's way (motor babbling on the plant, "
                    "then its own fit), close the loop on a task, print MAE ± std (mm), "
                    "compute time per step, parameter count and fit time, and write "
                    "OUT/result.json, OUT/result.npz and OUT/tracking.png.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    run.add_argument("--plant", default="finger", choices=sorted(PLANTS), help="plant model")
    run.add_argument("--controller", default="adapj", choices=sorted(CONTROLLERS), help="controller")
    run.add_argument("--task", default="sine-steps", choices=sorted(TASKS), help="reference trajectory")
    run.add_argument("--out", type=Path, default=Path("runs/latest"), help="output folder")
    run.add_argument("--seed", type=int, default=0, help="seeds babbling and measurement noise")
    run.add_argument("--dt", type=float, default=0.1, help="control period, s")
    run.add_argument("--noise-std", type=float, default=0.0, help="measurement noise, mm")
    run.add_argument("--fit-samples", type=int, default=None,
                     help="babbling samples for the fit (default: the paper's, 100 for adapj)")
    run.add_argument("--rule", choices=UPDATE_RULES, default=None,
                     help="AdapJ online update rule (default lm)")
    run.add_argument("--trust-radius", type=float, default=None,
                     help="AdapJ's largest parameter step per update (eq. 2.11)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.set_defaults(handler=_cmd_run)

    from .reproduce import REPRODUCTIONS
    reproduce = sub.add_parser(
        "reproduce", help="regenerate one of the paper's results in simulation",
        description="Regenerate a table or figure of the paper in simulation, print our numbers "
                    "beside the paper's, and write OUT/NAME.json, OUT/NAME.md and the figure.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    reproduce.add_argument("name", choices=sorted(REPRODUCTIONS) + ["all"], help="what to reproduce")
    reproduce.add_argument("--out", type=Path, default=Path("runs/reproduce"), help="output folder")
    reproduce.add_argument("--no-progress", action="store_true", help="no progress output")
    reproduce.set_defaults(handler=_cmd_reproduce)

    analyze = sub.add_parser(
        "analyze", help="linear-systems report of an AdapJ run (poles, implied model, ARX, closed loop)",
        description="Read a run written by `softctl run` (AdapJ), identify an ARX model of its "
                    "plant from fresh babbling, and write OUT/analysis.json, OUT/analysis.md and "
                    "plots: pole-zero map, closed-loop step response and loop/sensitivity, "
                    "parameter trajectories.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    analyze.add_argument("run_dir", type=Path, help="a folder written by softctl run")
    analyze.add_argument("--out", type=Path, default=Path("runs/analysis"), help="output folder")
    analyze.set_defaults(handler=_cmd_analyze)

    sweep = sub.add_parser(
        "sweep", help="run a user-defined sweep (TOML): plant parameters x controllers x seeds",
        description="Run every case of a sweep configuration (see examples/sweep_finger.toml) "
                    "on local processes or a Dask cluster. Each finished case is written to "
                    "OUT/cases/ at once; running the same command again resumes.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sweep.add_argument("config", type=Path, help="the sweep's TOML file")
    sweep.add_argument("--out", type=Path, default=Path("runs/sweep"), help="output folder")
    sweep.add_argument("--n-jobs", type=int, default=-1, help="local worker processes (-1: all cores)")
    sweep.add_argument("--scheduler", default=None,
                       help="a Dask distributed scheduler address, tcp://host:port, instead of local workers")
    sweep.add_argument("--no-progress", action="store_true", help="no progress bar")
    sweep.set_defaults(handler=_cmd_sweep)

    from .tuning import SEARCH_SPACES
    tune = sub.add_parser(
        "tune", help="tune a controller's hyperparameters on the tuning task (not the scored one)",
        description="The tuning procedure of softctl.tuning: the same budget of closed-loop "
                    "runs for every controller, on softctl.tasks.tuning(), lowest MAE wins. "
                    "Writes OUT/tuning_NAME.json with every trial.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    tune.add_argument("--controller", default="all",
                      help=f"one of {sorted(SEARCH_SPACES)}, several joined by commas, or all")
    tune.add_argument("--plant", default="finger", choices=sorted(PLANTS))
    tune.add_argument("--out", type=Path, default=Path("runs/tuning"), help="output folder")
    tune.set_defaults(handler=_cmd_tune)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return args.handler(args)
    except (ValueError, KeyError) as exc:
        print(f"softctl {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
