"""softctl: an optimisation-centred control toolbox for soft manipulators.

>>> import softctl
>>> from softctl.models import PseudoRigidFinger
>>> from softctl.controllers import AdapJ
>>> plant = PseudoRigidFinger()
>>> controller = AdapJ.fit(softctl.babble(plant, n=100, seed=0))
>>> result = softctl.run(plant, controller, softctl.tasks.sine_steps())
>>> round(result.mae, 3), round(result.std, 3)                 # mm
(0.168, 3.476)

Time-series convention (used by every part of softctl)
------------------------------------------------------
Time is discrete, ``t = 0, 1, ..., T``, with the control period ``dt`` (s) of
the plant. Arrays are ``(T, d)``: one row per time step, one column per
dimension, even when ``d == 1``.

- ``s[t]``: the measurement at step ``t`` (mm); ``s`` has ``T + 1`` rows,
  ``s[0]`` being the state at reset.
- ``a[t]``: the action chosen from ``s[t]`` and held from ``t`` to ``t + 1``;
  ``a`` has ``T`` rows, each in ``[-1, 1]^da``.
- ``sd[t]``: the reference for ``s[t]`` (mm); ``sd`` has ``T + 1`` rows and
  the controller choosing ``a[t]`` is shown ``sd[t + 1]``, the reference the
  action is meant to reach.

So a plant maps ``a[t] -> s[t + 1]``; a controller maps ``(s[t], sd[t + 1])
-> a[t]``; the tracking error is ``s[t] - sd[t]`` for ``t = 1..T``.

Where things live: ``softctl.models`` (plants), ``softctl.controllers``,
``softctl.solvers`` (QPs, online regression), ``softctl.tasks``,
``softctl.hil`` (the rig), ``softctl.run`` / ``softctl.babble``.
"""

from importlib import metadata as _metadata

from . import tasks
from .dataset import Dataset, babble
from .protocols import Controller, Plant
from .runner import Result, run

try:                         # one version source: pyproject.toml, as installed
    __version__ = _metadata.version("softctl")
except _metadata.PackageNotFoundError:     # a source tree that was never installed
    __version__ = "0+unknown"
__all__ = ["Plant", "Controller", "Dataset", "Result", "babble", "run", "tasks", "__version__"]
