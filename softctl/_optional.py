"""softctl's optional dependencies, imported in one place.

PyTorch (only to train the RNN and IFC baselines) and cvxpy (only the QP
layer's cross-check backend) are extras, so that ``pip install softctl``
stays small: ``pip install 'softctl[rnn]'``, ``'softctl[cvxpy]'`` or
``'softctl[all]'``. Asking for a feature whose extra is missing raises
:class:`MissingExtra`, whose message is one line naming the extra.
"""
from __future__ import annotations

import importlib
from types import ModuleType

#: module -> (extra that installs it, what softctl uses it for)
EXTRAS = {
    "torch": ("rnn", "the RNN and IFC controllers are PyTorch networks"),
    "cvxpy": ("cvxpy", "the QP layer's cvxpy backend"),
    "distributed": ("dask", "sweeps on a Dask cluster (--scheduler)"),
    "pyvicon_datastream": ("vicon", "the Vicon tracker (vicon://)"),
}


class MissingExtra(ImportError):
    """An optional dependency is not installed; the message names the extra."""


def require(module: str) -> ModuleType:
    """Import ``module`` (a key of :data:`EXTRAS`) or raise :class:`MissingExtra`.

    >>> require("numpy")
    Traceback (most recent call last):
    ...
    KeyError: "'numpy' is not an optional dependency of softctl"
    """
    if module not in EXTRAS:
        raise KeyError(f"{module!r} is not an optional dependency of softctl")
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        extra, use = EXTRAS[module]
        raise MissingExtra(f"{use}, and {module} is not installed: "
                           f"pip install 'softctl[{extra}]'") from exc
