"""Named plants, tasks and controllers, and how each controller is initialised.

This is what the CLI (and scripts that want the paper's protocol) use to turn
names such as ``finger``, ``sine-steps`` and ``adapj`` into objects:

>>> plant = make_plant("finger")
>>> controller = make_controller("adapj", plant, seed=0)   # babbles, then fits
"""

from __future__ import annotations

import hashlib
import json
import time
from typing import Any

import numpy as np

from softctl.controllers import defaults as _defaults

from .dataset import babble
from .tasks import TASKS

__all__ = ["PLANTS", "PRESETS", "TASKS", "CONTROLLERS", "make_plant", "make_task", "make_controller",
           "reading", "tuned", "plant_for_preset", "babble_kind", "initial_kind", "tuned_kind", "model_plant", "twin_params"]


def _finger(**kw):
    from softctl.models import PseudoRigidFinger
    return PseudoRigidFinger(**kw)


def _pneumatic(robot=1, **kw):
    from softctl.models import PneumaticManipulator
    return PneumaticManipulator(robot, **kw)


PLANTS = {"finger": _finger, "pneumatic": _pneumatic}

# plant -> its readings (the models' PRESETS), the default first. The names are distinct
# across plants, so a preset's name alone says which plant it belongs to.
PRESETS = {"finger": ("default", "paper"), "pneumatic": ("rig", "smooth", "recorded")}


def plant_for_preset(preset: str) -> str:
    """The plant that has a preset of this name; ValueError naming every preset otherwise."""
    for plant, names in PRESETS.items():
        if preset in names:
            return plant
    raise ValueError(f"unknown preset {preset!r}; the presets are "
                     + ", ".join(f"{p}: {'/'.join(n)}" for p, n in PRESETS.items()))


# How each reading babbles when a controller is initialised (make_controller, the CLI,
# tuning, the reproductions): the manipulator's default reading, fitted to a real rig whose
# recording is a random walk, with a random walk; the others, and `softctl hil run` on the
# real rig (``"rig"``, whose timing tests were validated with it; --babble-kind walk is
# there), with the first release's held levels.
BABBLE_KIND = {"pneumatic": "walk"}


def babble_kind(plant) -> str:
    """``"walk"`` or ``"hold"``: the reading's default excitation (``BABBLE_KIND``), the one its
    controllers' hyperparameters are tuned under (:mod:`softctl.tuning`'s step 1)."""
    return BABBLE_KIND.get(reading(plant), "hold")


def initial_kind(name: str, plant, tuned_for: str | None = None) -> str:
    """The excitation ``name`` is initialised from on ``plant``: its tuned ``babble_kind`` on
    the reading ``tuned_for`` (default: the plant's; :mod:`softctl.tuning`'s step 4 chooses it;
    IFC's network is RNN's, so RNN's), else the reading's default (:func:`babble_kind`)."""
    return tuned_kind(tuned_for or reading(plant), name) or babble_kind(plant)


def reading(plant) -> str:
    """``"finger"``, ``"pneumatic"`` for a plant in its default reading, else ``"NAME:PRESET"``
    (``"finger:paper"``, ``"pneumatic:smooth"``): what ``TUNED`` is keyed by."""
    name, preset = getattr(plant, "name", ""), getattr(plant, "preset", None)
    if preset is None or preset == PRESETS.get(name, (None,))[0]:
        return name
    return f"{name}:{preset}"


def _adapj(plant, seed, n_samples, data, **options):
    from softctl.controllers import AdapJ
    return AdapJ.fit(data(), n_samples, **options)


def _jacobian(plant, seed, n_samples, data, **options):
    from softctl.controllers import Jacobian
    return Jacobian.initialise(plant, **{"seed": seed, **options})


def _mpc(plant, seed, n_samples, data, **options):
    from softctl.controllers import IterativeMPC
    return IterativeMPC.fit(data(), n_samples, **options)


# Trained networks' weights (RNN.export), by everything that determines them (training
# is seeded and deterministic): IFC and RNN share one, and tuning IFC's gain trains once.
# Each call builds a new controller from them: no two controllers share a history. Across
# processes and runs, softctl.cache keeps them on disk (its key: the data's bytes, the
# options, the seed, the versions); its fit_time_ms is the training's, when it trained.
_TRAINED: dict = {}


def _rnn(plant, seed, n_samples, data, recorded=None, kind=None, **options):
    from softctl.controllers import RNN
    if recorded is not None:    # data recorded elsewhere: the data themselves are the key
        source = hashlib.sha1(np.ascontiguousarray(recorded.s).tobytes()
                              + np.ascontiguousarray(recorded.a).tobytes()).hexdigest()
    else:
        source = (type(plant).__name__, getattr(plant, "preset", None), getattr(plant, "pressure_noise", None),
                  tuple(plant.params.items()) if hasattr(plant, "params") else None, plant.dt)
    key = (source, kind, seed, n_samples, tuple(sorted(options.items())))
    if key not in _TRAINED:
        from softctl.controllers import rnn_cache as cache
        dataset = data()
        head = dataset.head(n_samples) if 0 < n_samples <= len(dataset) else None
        disk = None if head is None else cache.network_key(head.s, head.a, n_samples, seed, options)
        exported = None if disk is None else cache.load_network(disk)
        if exported is not None:
            try:                     # an entry that reads but does not make a network: train anew
                RNN.from_export(exported)
            except (KeyError, TypeError, ValueError, IndexError, RuntimeError):
                exported = None
        if exported is None:
            exported = RNN.fit(dataset, n_samples, seed=seed, **options).export()
            if disk is not None:
                cache.store_network(disk, exported)
        _TRAINED[key] = exported
    controller = RNN.from_export(_TRAINED[key])
    controller.name = "rnn" if n_samples == 5000 else f"rnn_{n_samples}"
    return controller


def _ifc(plant, seed, n_samples, data, recorded=None, kind=None, *, gain=None, **options):
    from softctl.controllers import IFC
    # IFC is RNN's trained network plus the gain: the same network, by default
    rnn_options = {**tuned(reading(plant), "rnn"), **options}
    rnn = _rnn(plant, seed, n_samples, data, recorded, kind, **rnn_options)
    return IFC(rnn) if gain is None else IFC(rnn, gain=gain)


def model_plant(plant):
    """The simulated plant whose model NMPC plans on: ``plant`` itself when it is simulated;
    for the rig (a :class:`softctl.Plant` with no model), the manipulator's default reading at
    the rig's period, the reading fitted to a real rig's signature (``nmpc-twin`` calibrates
    it on the rig's own babbling instead)."""
    from softctl.models import SimulatedPlant
    if isinstance(plant, SimulatedPlant):
        return plant
    if (plant.state_dim, plant.action_dim) != (2, 2):
        raise ValueError(f"NMPC needs a model: {type(plant).__name__} has none, and is not 2-D like the "
                         "pneumatic manipulator whose model the rig takes")
    return make_plant("pneumatic", dt=plant.dt)


def _model_knowledge(plant, seed: int) -> dict:
    """What NMPC assumes of a simulated plant besides its model: the noise it knows (the
    tracker's std, at least 0.05 mm so that the estimator never trusts a measurement
    outright; the manipulator's pressure fluctuations as the pressures' process noise), and
    the outlier gate's limits from 100 babbling samples, as the data-driven controllers get
    them from theirs."""
    from softctl.controllers._common import plausible_moves
    nx = plant.model.x.numel()
    process = np.full(nx, 1e-3)
    shape, kicks = plant.process_noise_shape, plant.process_noise_std
    if shape is not None and kicks > 0:
        process[shape > 0] = kicks * shape[shape > 0]
    max_jump, max_offset = plausible_moves(babble(plant, 100, seed=seed, kind=babble_kind(plant)).s)
    return {"measurement_noise": max(float(getattr(plant, "noise_std", 0.0)), 0.05), "process_noise": process,
            "max_jump": max_jump, "max_offset": max_offset}


def _nmpc(plant, seed, n_samples, data, **options):
    from softctl.controllers import NMPC
    model = model_plant(plant)
    return NMPC(model, **{**_model_knowledge(model, seed), **options})


# The twin's calibration starts this far from the plant's values (each estimated parameter
# times this): a twin started at the truth would only show that the optimiser stays there.
TWIN_START_FACTOR = 1.5
_CALIBRATED: dict = {}


def twin_params(plant, seed: int, n_samples: int, data) -> np.ndarray:
    """The parameter vector ``softctl calibrate`` estimates from ``data`` (the babbling the RNN
    gets) for ``plant``'s model, started ``TWIN_START_FACTOR`` away from the plant's values;
    calibrated once per process for each model, its values and the recording."""
    from softctl.models.calibration import calibrate, default_params
    recording = data().head(n_samples)
    digest = hashlib.sha1(np.ascontiguousarray(recording.s).tobytes() + np.ascontiguousarray(recording.a).tobytes())
    key = (plant.model.digest, tuple(plant.param_vector.tolist()), plant.dt, digest.hexdigest())
    if key not in _CALIBRATED:
        names = default_params(plant)
        start = {n: TWIN_START_FACTOR * plant.params[n] for n in names}
        report = calibrate(plant, recording, names, frame=False, start=start)
        p = plant.param_vector
        for name, value in report["params"].items():
            p[list(plant.params).index(name)] = value
        _CALIBRATED[key] = (p, report)
    return _CALIBRATED[key][0].copy()


def _nmpc_twin(plant, seed, n_samples, data, **options):
    from softctl.controllers import NMPC
    start = time.perf_counter()
    model = model_plant(plant)
    params = twin_params(model, seed, n_samples, data)
    controller = NMPC(model, params=params, **{**_model_knowledge(model, seed), **options})
    controller.name = "nmpc-twin"
    controller.fit_time_ms = (time.perf_counter() - start) * 1e3 - controller.compile_ms   # calibration included
    controller.n_fit_samples = n_samples
    return controller


# The hyperparameters softctl.tuning chose for each controller, per plant reading
# (``reading``), on that reading's tuning task: data, in softctl/tuned.json beside this module
# (`softctl tune --plant P [--preset R] --controller all` regenerates them, with every trial,
# into runs/tuning/READING/; the records of the runs that chose these are docs/tuning/READING/,
# and a test holds the file to them). make_controller applies them unless the caller overrides them.
def _load_tuned() -> dict[str, dict[str, dict[str, Any]]]:
    from importlib.resources import files
    record = json.loads(files("softctl").joinpath("tuned.json").read_text(encoding="utf-8"))
    return {reading: {name: {k: (tuple(v) if isinstance(v, list) else v) for k, v in options.items()}
                      for name, options in controllers.items()}
            for reading, controllers in record["readings"].items()}


TUNED: dict[str, dict[str, dict[str, Any]]] = _load_tuned()


def tuned(plant_name: str, controller: str) -> dict:
    """The tuned options of ``controller`` on the reading ``plant_name`` (``reading``; {} if never
    tuned there): its constructor's keywords. The excitation it is initialised from, which
    ``TUNED`` holds beside them, is :func:`tuned_kind`'s.

    The real rig (``"rig"``) takes the simulated manipulator's default reading's.
    """
    options = _tuned_entry(plant_name, controller)
    options.pop("babble_kind", None)
    return options


def tuned_kind(plant_name: str, controller: str) -> str | None:
    """The babbling kind ``controller`` was tuned to be initialised from on ``plant_name``
    (:mod:`softctl.tuning`'s step 4; IFC's network is RNN's, so RNN's); None if none was."""
    return _tuned_entry(plant_name, "rnn" if controller == "ifc" else controller).get("babble_kind")


def _tuned_entry(plant_name: str, controller: str) -> dict:
    plant_name = "pneumatic" if plant_name == "rig" else plant_name
    return dict(TUNED.get(plant_name, {}).get(controller, {}))

# name -> (builder, the paper's number of babbling samples); Jacobian babbles
# nothing: it moves each actuator once.
CONTROLLERS = {
    "jacobian": (_jacobian, 0),
    "mpc": (_mpc, _defaults.MPC_DEFAULTS.n_samples),
    "rnn": (_rnn, _defaults.RNN_DEFAULTS.n_samples),
    "ifc": (_ifc, _defaults.RNN_DEFAULTS.n_samples),
    "rnn_100": (_rnn, 100),                 # the paper's RNN_100 (section 4.1): its name is its size
    "adapj": (_adapj, _defaults.ADAPJ_DEFAULTS.n_samples),
    "nmpc": (_nmpc, 0),                     # the plant's own model (100 babbling samples set its outlier gate alone)
    "nmpc-twin": (_nmpc_twin, _defaults.RNN_DEFAULTS.n_samples),   # calibrated on the RNN's data
}


def _pick(table: dict, name: str, what: str):
    if name not in table:
        raise KeyError(f"unknown {what} {name!r}; choose from {sorted(table)}")
    return table[name]


def make_plant(name: str, preset: str | None = None, **options):
    """A plant by name (``PLANTS``) in a reading (``PRESETS``; its default if None); ``options``
    (None values left out) go to its constructor."""
    builder = _pick(PLANTS, name, "plant")
    if preset is not None and preset not in PRESETS[name]:
        raise ValueError(f"{name} has presets {list(PRESETS[name])}, not {preset!r}")
    options = {k: v for k, v in options.items() if v is not None}
    return builder(**options) if preset is None else builder(preset=preset, **options)


def make_task(name: str, dt: float):
    """A task by name (``TASKS``) at the plant's ``dt``."""
    return _pick(TASKS, name, "task")(dt=dt)


def make_controller(name: str, plant, *, seed: int = 0, n_samples: int | None = None,
                    data=None, tuned_for: str | None = None, babble_kind: str | None = None, **options):
    """A controller by name, initialised the paper's way on babbling data from ``plant``.

    ``n_samples`` defaults to the paper's amount for that controller (AdapJ: 100);
    the babbling is of ``babble_kind`` (default: the controller's tuned kind, else the
    reading's, :func:`initial_kind`); ``data``, a
    :class:`~softctl.Dataset` already recorded (on the rig, say), replaces it; ``tuned_for`` names the reading whose tuned
    hyperparameters apply (default: the plant's own, ``reading(plant)``); ``options`` override
    them (``TUNED``).
    """
    builder, paper_samples = _pick(CONTROLLERS, name, "controller")
    tuned_as = "nmpc" if name == "nmpc-twin" else name       # the twin runs with NMPC's winners
    options = {**tuned(tuned_for or reading(plant), tuned_as), **options}
    kind = babble_kind or initial_kind(tuned_as, plant, tuned_for)
    n = n_samples or paper_samples
    source = (lambda: data) if data is not None else (lambda: babble(plant, n, seed=seed, kind=kind))
    if builder in (_rnn, _ifc):
        return builder(plant, seed, n, source, data, None if data is not None else kind, **options)
    return builder(plant, seed, n, source, **options)

