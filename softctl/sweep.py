"""Sweeps: plant parameters x controllers x seeds, on local processes or a Dask cluster.

>>> cases = grid_cases(plant="finger", grid={"bending_stiffness": [0.2, 0.4, 0.8]},
...                    controllers=["adapj"], seeds=[0], task="sine-steps")
>>> results = run_sweep(cases, "runs/sweep", n_jobs=2, progress=False)   # joblib, both cores
>>> [r["status"] for r in results]
['ok', 'ok', 'ok']

On a Dask cluster instead (``softctl[dask]``)::

    results = run_sweep(cases, "runs/sweep", scheduler="tcp://host:8786")

A :class:`Case` is a small picklable description. The plant, the controller
and its solvers are built inside the worker that runs it (CasADi objects do
not pickle): the controller is initialised the paper's way on the plant
with its *default* parameters (``init_params``, by default none changed), then
run on the plant with the case's parameters -- "initialised on the default
plant, not re-trained". Runs are deterministic, so the same case gives the
same numbers on any backend.

Each finished case is written to ``OUT/cases/<case id>.json`` as soon as it
finishes (atomically: a temporary file, then a rename). A sweep started again
on the same folder skips the cases whose file records a success, so an
interrupted sweep resumes where it stopped; a case that raised is recorded
with its error (and tried again on the next start) and the sweep goes on.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ._optional import require
from .protocols import Inspectable

__all__ = ["Case", "grid_cases", "cases_from_config", "run_case", "run_sweep", "load_results", "tls_security"]


@dataclass(frozen=True)
class Case:
    """One run of a sweep.

    Attributes
    ----------
    plant : str
        A name of ``softctl.experiment.PLANTS``.
    params : dict
        Physical parameters of the plant for the run (``set_params`` names).
    controller : str
        A name of ``softctl.experiment.CONTROLLERS``.
    task : str
        A name of ``softctl.tasks.TASKS``.
    seed : int
        Babbling / initialisation and measurement-noise seed.
    plant_options : dict
        Constructor options of the plant (``dt``, ``noise_std``, ``robot``...).
    controller_options : dict
        Options of the controller (override the tuned ones).
    init_params : dict
        Plant parameters the controller is initialised with (default: none
        changed from the plant's defaults).
    """

    plant: str
    params: dict
    controller: str
    task: str
    seed: int = 0
    plant_options: dict = field(default_factory=dict)
    controller_options: dict = field(default_factory=dict)
    init_params: dict = field(default_factory=dict)

    @property
    def id(self) -> str:
        """A stable name for the case: a hash of its description."""
        text = json.dumps(asdict(self), sort_keys=True, default=str)
        return hashlib.sha1(text.encode()).hexdigest()[:16]


def grid_cases(*, plant: str, grid: dict, controllers, task: str, seeds=(0,), plant_options=None,
               controller_options=None) -> list[Case]:
    """The full grid ``grid`` (parameter -> values) x controllers x seeds."""
    names = list(grid)
    cases = []
    for values in itertools.product(*(grid[n] for n in names)):
        params = {n: float(v) for n, v in zip(names, values)}
        for controller in controllers:
            for seed in seeds:
                cases.append(Case(plant, params, controller, task, int(seed), dict(plant_options or {}),
                                  dict((controller_options or {}).get(controller, {}))))
    return cases


def cases_from_config(config: dict) -> list[Case]:
    """The cases a TOML sweep configuration describes (see ``examples/sweep_finger.toml``)."""
    from softctl.experiment import CONTROLLERS, PLANTS, TASKS, make_plant

    known = {"plant", "task", "controllers", "seeds", "grid", "plant_options", "controller_options"}
    unknown = set(config) - known
    if unknown:
        raise ValueError(f"unknown keys in the sweep configuration: {sorted(unknown)}; "
                         f"expected {sorted(known)}")
    for key in ("plant", "task", "controllers", "grid"):
        if key not in config:
            raise ValueError(f"the sweep configuration needs '{key}'")
    kinds = {"plant": (str, "a string"), "task": (str, "a string"),
             "controllers": (list, "a list of names"), "seeds": (list, "a list of integers"),
             "grid": (dict, "a table"), "plant_options": (dict, "a table"),
             "controller_options": (dict, "a table")}
    for key, (kind, what) in kinds.items():
        if key in config and not isinstance(config[key], kind):
            raise ValueError(f"'{key}' must be {what}, got {config[key]!r}")
    if not all(isinstance(c, str) for c in config["controllers"]):
        raise ValueError(f"'controllers' must be a list of names, got {config['controllers']!r}")
    seeds = config.get("seeds", [0])
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise ValueError(f"'seeds' must be a non-empty list of integers, got {seeds!r}")
    plant, task = config["plant"], config["task"]
    if plant not in PLANTS:
        raise ValueError(f"unknown plant {plant!r}; choose from {sorted(PLANTS)}")
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose from {sorted(TASKS)}")
    bad = [c for c in config["controllers"] if c not in CONTROLLERS]
    if bad:
        raise ValueError(f"unknown controllers {bad}; choose from {sorted(CONTROLLERS)}")
    defaults = make_plant(plant, **config.get("plant_options", {})).params
    grid = {}
    for name, values in config["grid"].items():
        if name not in defaults:
            raise ValueError(f"{plant} has no parameter {name!r}; it has {sorted(defaults)}")
        ratio = isinstance(values, dict)
        if ratio:
            if set(values) != {"ratio"}:
                raise ValueError(f"grid.{name}: give a list of values or {{ratio = [...]}}")
            values = values["ratio"]
        if not isinstance(values, list) or not values or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            raise ValueError(f"grid.{name} must be a non-empty list of numbers "
                             f"(or {{ratio = [...]}}), got {values!r}")
        grid[name] = [defaults[name] * r for r in values] if ratio else values
    return grid_cases(plant=plant, grid=grid, controllers=config["controllers"], task=task,
                      seeds=config.get("seeds", [0]), plant_options=config.get("plant_options"),
                      controller_options=config.get("controller_options"))


def run_case(case: Case) -> dict:
    """Build, initialise and run one case inside this process; its figures as a dict."""
    from softctl.experiment import make_controller, make_plant, make_task
    from softctl.runner import run

    start = time.perf_counter()
    plant = make_plant(case.plant, **case.plant_options)
    defaults = plant.params
    plant.set_params(**case.init_params)
    controller = make_controller(case.controller, plant, seed=case.seed, **case.controller_options)
    plant.set_params(**{**defaults, **case.params})
    result = run(plant, controller, make_task(case.task, plant.dt), seed=case.seed)
    out = {"case": asdict(case), "id": case.id, "status": "ok", **result.summary()}
    if result.parameters is not None and isinstance(controller, Inspectable):
        out["parameters_mean"] = result.parameters.mean(axis=0).tolist()
        out["parameters_final"] = result.parameters[-1].tolist()
    out["seconds"] = time.perf_counter() - start
    return out


def _safe_run(case: Case) -> dict:
    try:
        return run_case(case)
    except Exception as exc:   # recorded, not fatal
        return {"case": asdict(case), "id": case.id, "status": "failed",
                "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}


def _write(folder: Path, result: dict) -> None:
    path = folder / f"{result['id']}.json"
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(result, indent=1, default=float))
    os.replace(tmp, path)


_OK_FIELDS = ("mae_mm", "std_mm", "steps")


def _case_file_problem(path: Path, record) -> str | None:
    """Why a case file cannot be trusted, or None when it can."""
    if not isinstance(record, dict):
        return "not a JSON object"
    if record.get("id") != path.stem or not isinstance(record.get("case"), dict):
        return "no matching 'id' and 'case'"
    status = record.get("status")
    if status == "ok":
        missing = [k for k in _OK_FIELDS if not isinstance(record.get(k), (int, float))]
        return f"'ok' without {missing}" if missing else None
    if status == "failed":
        return None if isinstance(record.get("error"), str) else "'failed' without 'error'"
    return f"unknown status {status!r}"


def load_results(out_dir, problems: list | None = None) -> dict:
    """``case id -> result`` of every valid case file in ``out_dir/cases``.

    A file that cannot be read, is not UTF-8 JSON (cut short by a kill, say) or
    lacks what a result holds is left out -- its case runs again -- and, when
    ``problems`` is a list, named there as ``(path, reason)``.
    """
    folder = Path(out_dir) / "cases"
    results: dict[str, dict] = {}
    for path in sorted(folder.glob("*.json")):
        try:
            record = json.loads(path.read_bytes().decode("utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            reason = f"unreadable ({type(exc).__name__})"
        else:
            problem = _case_file_problem(path, record)
            if problem is None:
                results[path.stem] = record
                continue
            reason = problem
        if problems is not None:
            problems.append((path, reason))
    return results


def run_sweep(cases, out_dir, *, n_jobs: int = -1, scheduler: str | None = None,
              progress: bool = True, security=None) -> list[dict]:
    """Run every case not already finished in ``out_dir``; return all results in case order.

    ``n_jobs``: local worker processes (joblib; -1 = all cores). ``scheduler``:
    a Dask distributed scheduler address (``tcp://host:port``, ``tls://host:port``) instead;
    ``security``: its ``distributed.security.Security`` (TLS certificates), or None for
    Dask's configuration's (:func:`tls_security` builds one from files).
    """
    folder = Path(out_dir) / "cases"
    folder.mkdir(parents=True, exist_ok=True)
    problems: list[tuple[Path, str]] = []
    done = {k for k, v in load_results(out_dir, problems).items() if v.get("status") == "ok"}
    for path, reason in problems:
        print(f"sweep: {path} is {reason}: its case runs again", file=sys.stderr, flush=True)
    todo = [c for c in cases if c.id not in done]
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(cases), initial=len(cases) - len(todo), desc="sweep", unit="case")
    for result in (_dask(todo, scheduler, security) if scheduler else _joblib(todo, n_jobs)):
        _write(folder, result)
        if bar is not None:
            bar.update(1)
            if result["status"] != "ok":
                bar.write(f"case {result['id']} failed: {result['error']}")
    if bar is not None:
        bar.close()
    results = load_results(out_dir)
    return [results[c.id] for c in cases if c.id in results]


def _joblib(cases, n_jobs):
    if not cases:
        return
    from joblib import Parallel, delayed
    yield from Parallel(n_jobs=n_jobs, return_as="generator_unordered")(delayed(_safe_run)(c) for c in cases)


def tls_security(ca_file: str, cert: str, key: str | None = None):
    """A ``distributed.security.Security`` for a TLS cluster: the CA that signed the cluster's
    certificates, this client's certificate and its key (PEM files; ``key`` None when the
    certificate file holds it), encryption required."""
    for name, path in (("CA", ca_file), ("certificate", cert), ("key", key)):
        if path is not None and not Path(path).is_file():
            raise ValueError(f"the TLS {name} file {path} does not exist")
    security = require("distributed").security.Security
    return security(tls_ca_file=str(ca_file), tls_client_cert=str(cert),
                    tls_client_key=None if key is None else str(key), require_encryption=True)


def _dask(cases, scheduler, security=None):
    if not cases:
        return
    distributed = require("distributed")
    Client, as_completed = distributed.Client, distributed.as_completed
    with (Client(scheduler) if security is None else Client(scheduler, security=security)) as client:
        futures = client.map(_safe_run, cases, pure=False)
        for future in as_completed(futures):
            yield future.result()
