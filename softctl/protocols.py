"""The two contracts every block of softctl meets: :class:`Plant` and :class:`Controller`.

A plant is a plant whether simulated (``softctl.models``) or the real rig
(``softctl.hil``); the runner never asks which.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Plant", "Controller"]


@runtime_checkable
class Plant(Protocol):
    """Something that takes actions in ``[-1, 1]^da`` and reports ``s`` in mm.

    Attributes
    ----------
    dt : float
        Control period, s.
    state_dim, action_dim : int
        ``ds`` and ``da``.
    """

    dt: float
    state_dim: int
    action_dim: int

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Return to the start; ``s_0``, shape ``(ds,)``."""

    def step(self, a: np.ndarray) -> np.ndarray:
        """Hold ``a`` (da,) for ``dt``; return ``s_{t+1}``, shape ``(ds,)``."""


@runtime_checkable
class Controller(Protocol):
    """Maps ``(s_t, sd_{t+1})`` to ``a_t``, learning from each new ``s_t``.

    Attributes
    ----------
    n_params : int
        Number of adjustable parameters (the paper's "parameter number").
    """

    n_params: int

    def reset(self, s0: np.ndarray) -> None:
        """Start a run from the measurement ``s0`` (ds,)."""

    def act(self, s: np.ndarray, sd_next: np.ndarray) -> np.ndarray:
        """Return ``a_t`` (da,) in the action bounds for ``s_t`` and target ``sd_{t+1}``."""
