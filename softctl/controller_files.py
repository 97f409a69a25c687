"""A fitted controller as a JSON file: fit it on the rig's data, run it in simulation, and back.

>>> import tempfile, pathlib, softctl
>>> from softctl.models import PseudoRigidFinger
>>> from softctl.controllers import AdapJ
>>> controller = AdapJ.fit(softctl.babble(PseudoRigidFinger(), 100, seed=0))
>>> path = pathlib.Path(tempfile.mkdtemp()) / "controller.json"
>>> _ = save_controller(controller, path)
>>> loaded = load_controller(path)      # the same matrices, options and limits
>>> bool((loaded.parameters == controller.parameters).all())
True

The file holds plain numbers only (nothing is unpickled)::

    {"format": "softctl-controller", "version": 1, "controller": "adapj" | "mpc" | "jacobian",
     "dt_s": ..., "n_fit_samples": ..., "fit_time_ms": ...,
     "matrices": {"A0": [[...]], ...},          # AdapJ: A0, A1, B0; MPC: Th1..Th4; Jacobian: J
     "options": {...},                           # the constructor's other keywords
     "gate": {"max_jump": ..., "max_offset": ...}}

The matrices are those the controller was built with (its starting point),
not where a run's adaptation left them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["save_controller", "load_controller", "controller_period", "check_fits", "controller_record", "SAVABLE"]

SAVABLE = ("adapj", "mpc", "jacobian")


# A horizon beyond this (100 s at 10 Hz) is a typo, not a plan: its QP would take minutes to build.
MAX_HORIZON = 1000


def controller_record(controller, dt: float | None = None) -> dict:
    """The JSON-ready record of ``controller`` (module docstring)."""
    from .controllers import AdapJ, IterativeMPC, Jacobian
    from .controllers.adapj import _split as adapj_split
    from .controllers.mpc import _split as mpc_split

    names: tuple[str, ...]
    if isinstance(controller, AdapJ):
        names, mats = ("A0", "A1", "B0"), adapj_split(controller._W0, controller.state_dim,
                                                      controller.state_order)
        options = {"learn": controller.learn, "action_bounds": list(controller.action_bounds),
                   **controller.update_options}
        kind = "adapj"
    elif isinstance(controller, IterativeMPC):
        names = ("Th1", "Th2", "Th3", "Th4")
        mats = mpc_split(controller._W0, controller.state_dim, controller.action_dim)
        options = {"horizon": controller.horizon, "r_weight": controller.r_weight,
                   "learn": controller.learn, "action_bounds": list(controller.action_bounds),
                   **controller._update_options}
        options.pop("rule")
        options["compiled_update"] = options.pop("compiled")     # the regression's name, the constructor's
        kind = "mpc"
    elif isinstance(controller, Jacobian):
        names, mats = ("J",), (controller._J0,)
        options = {"form": controller.form, "alpha": list(controller.alpha), "beta": list(controller.beta),
                   "rate_limit": controller.rate_limit, "deadband": controller.deadband,
                   "learn": controller.learn, "action_bounds": list(controller.action_bounds)}
        kind = "jacobian"
    else:
        raise ValueError(f"only {SAVABLE} controllers can be saved, not {type(controller).__name__}")
    gate = controller.gate
    return {"format": "softctl-controller", "version": 1, "controller": kind, "dt_s": dt,
            "n_fit_samples": controller.n_fit_samples, "fit_time_ms": controller.fit_time_ms,
            "matrices": {n: np.asarray(m).tolist() for n, m in zip(names, mats)},
            "options": {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                        for k, v in options.items()},
            "gate": {"max_jump": gate.max_jump, "max_offset": gate.max_offset}}


def save_controller(controller, path, dt: float | None = None) -> Path:
    path = Path(path)
    path.write_text(json.dumps(controller_record(controller, dt), indent=1) + "\n")
    return path


def load_controller(path):
    """The controller a :func:`save_controller` file describes; ValueError naming the file
    when it is not one."""
    from .controllers import AdapJ, IterativeMPC, Jacobian

    path = Path(path)
    record = _record(path)
    kind, mats = record.get("controller"), record.get("matrices", {})
    options = {k: (np.inf if v is None and k == "trust_radius" else v)
               for k, v in record.get("options", {}).items()}
    options.update(record.get("gate", {}))
    horizon = options.get("horizon")
    if horizon is not None and not (isinstance(horizon, int) and 1 <= horizon <= MAX_HORIZON):
        raise ValueError(f"{path}: horizon must be a whole number in [1, {MAX_HORIZON}], got {horizon!r}")
    try:
        for key in ("action_bounds", "alpha", "beta"):
            if key in options:
                options[key] = tuple(options[key])
        if kind == "adapj":
            A0 = np.asarray(mats["A0"], dtype=float)
            if A0.ndim != 2 or A0.shape[0] != A0.shape[1]:       # the others' shapes follow from it
                raise ValueError(f"A0 must be square, (ds, ds), got {A0.shape}")
            controller = AdapJ(mats["A0"], mats["A1"], mats["B0"], **options)
        elif kind == "mpc":
            controller = IterativeMPC(mats["Th1"], mats["Th2"], mats["Th3"], mats["Th4"], **options)
        elif kind == "jacobian":
            controller = Jacobian(mats["J"], **options)
        else:
            raise ValueError(f"unknown controller {kind!r}; a file holds one of {SAVABLE}")
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: a broken {kind} controller file ({exc})") from None
    controller.n_fit_samples = int(record.get("n_fit_samples") or 0)
    controller.fit_time_ms = float(record.get("fit_time_ms") or 0.0)
    return controller


def _record(path: Path) -> dict:
    """A controller file's JSON, its frame checked (format, version, the parts' types, ``dt_s``);
    ValueError naming the file. What the parts hold is checked by building the controller."""
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a controller file ({exc})") from None
    if not isinstance(record, dict) or record.get("format") != "softctl-controller":
        raise ValueError(f"{path}: not a controller file (no 'format': 'softctl-controller')")
    if record.get("version") != 1 or isinstance(record.get("version"), bool):
        raise ValueError(f"{path}: version {record.get('version')!r}; this softctl reads version 1")
    for key in ("matrices", "options", "gate"):
        value = record.get(key, {})
        if not isinstance(value, dict):
            raise ValueError(f"{path}: {key!r} must be an object of names and values, got {value!r}")
    dt = record.get("dt_s")
    if dt is not None and not (isinstance(dt, (int, float)) and not isinstance(dt, bool) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"{path}: dt_s must be a positive number of seconds or null, got {dt!r}")
    return record


def controller_period(path) -> float | None:
    """The control period (s) a controller file was fitted at (its ``dt_s``), or None where it
    does not say; ValueError naming the file when it is not one (the file is read, no
    controller is built)."""
    dt = _record(Path(path)).get("dt_s")
    return None if dt is None else float(dt)


def check_fits(controller, path, plant) -> None:
    """ValueError, naming both, unless the controller loaded from ``path`` has ``plant``'s
    dimensions and was fitted at its period (a file that does not say is taken at its word)."""
    dims = (controller.state_dim, controller.action_dim)
    if dims != (plant.state_dim, plant.action_dim):
        raise ValueError(f"{path}: the controller is {dims[0]}-D with {dims[1]} action(s), the plant "
                         f"{plant.state_dim}-D with {plant.action_dim}")
    fitted_at = controller_period(path)
    if fitted_at is not None and abs(fitted_at - plant.dt) > 1e-9 * plant.dt:
        raise ValueError(f"{path}: the controller was fitted at {fitted_at:g} s, the plant runs at {plant.dt:g} s")

