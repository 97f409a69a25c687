"""Named plants, tasks and controllers, and how each controller is initialised.

This is what the CLI (and scripts that want the paper's protocol) use to turn
names such as ``finger``, ``sine-steps`` and ``adapj`` into objects:

>>> plant = make_plant("finger")
>>> controller = make_controller("adapj", plant, seed=0)   # babbles, then fits
"""

from __future__ import annotations

from .dataset import babble
from .tasks import TASKS

__all__ = ["PLANTS", "TASKS", "CONTROLLERS", "make_plant", "make_task", "make_controller"]


def _finger(**kw):
    from softctl.models import PseudoRigidFinger
    return PseudoRigidFinger(**kw)


PLANTS = {"finger": _finger}


def _adapj(plant, seed, n_samples, **options):
    from softctl.controllers import AdapJ
    return AdapJ.fit(babble(plant, n_samples, seed=seed), n_samples, **options)


# name -> (builder, the paper's number of babbling samples)
CONTROLLERS = {"adapj": (_adapj, 100)}


def _pick(table: dict, name: str, what: str):
    if name not in table:
        raise KeyError(f"unknown {what} {name!r}; choose from {sorted(table)}")
    return table[name]


def make_plant(name: str, **options):
    """A plant by name (``PLANTS``); ``options`` go to its constructor."""
    return _pick(PLANTS, name, "plant")(**options)


def make_task(name: str, dt: float):
    """A task by name (``TASKS``) at the plant's ``dt``."""
    return _pick(TASKS, name, "task")(dt=dt)


def make_controller(name: str, plant, *, seed: int = 0, n_samples: int | None = None, **options):
    """A controller by name, initialised the paper's way on babbling data from ``plant``.

    ``n_samples`` defaults to the paper's amount for that controller (AdapJ: 100).
    """
    builder, paper_samples = _pick(CONTROLLERS, name, "controller")
    return builder(plant, seed, n_samples or paper_samples, **options)
