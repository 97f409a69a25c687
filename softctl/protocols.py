"""The contracts of softctl's blocks: :class:`Plant` and :class:`Controller`, and
the optional ones a block may also meet.

A plant is a plant whether simulated (``softctl.models``) or the real rig
(``softctl.hil``); the runner never asks which.

Beyond the two contracts, a block may declare more, and the runner
(``softctl.run``), babbling (``softctl.babble``) and the reports use it
through these protocols only, read in one place (:func:`describe`):

====================  ==================================================  =========================
protocol              what it offers                                      met by
====================  ==================================================  =========================
:class:`Adaptive`     ``parameters``: flat, logged every step             AdapJ, Jacobian, MPC
:class:`Inspectable`  ``matrices()``: named, at the start and the end     AdapJ
:class:`Previewing`   ``set_reference(fn)``: the coming targets           MPC
:class:`Initialised`  ``name``, ``fit_time_ms``, ``n_fit_samples``        every softctl controller
:class:`Ordered`      ``state_order``, ``action_order``                   AdapJ
:class:`Annotated`    ``annotate(**fields)``: written with the next step  the rig (its log)
:class:`Actuated`     ``applied_action``: what the actuators took         the rig (its slew limit)
:class:`Solving`      ``qp``: its solves and failures are reported        Jacobian, MPC
:class:`Gated`        ``gate``: the outliers it rejected are reported     AdapJ, Jacobian, MPC, RNN
====================  ==================================================  =========================

>>> from softctl.models import PseudoRigidFinger
>>> isinstance(PseudoRigidFinger(), Plant), isinstance(PseudoRigidFinger(), Annotated)
(True, False)
"""

from __future__ import annotations

from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

__all__ = ["Plant", "Controller", "Adaptive", "Inspectable", "Previewing", "Initialised", "Ordered", "Annotated",
           "Actuated", "Solving", "Gated", "describe", "fault_counts", "matrices"]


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


@runtime_checkable
class Adaptive(Protocol):
    """A controller whose parameters change online; the runner logs them every step."""

    @property
    def parameters(self) -> np.ndarray:
        """Every adjustable parameter, flat, shape ``(n_params,)``."""


@runtime_checkable
class Inspectable(Protocol):
    """A controller whose parameters are named matrices (AdapJ's ``A0``, ``A1``, ``B0``, eq. 2.9):
    the runner records them at the start and the end of a run, for the analysis."""

    def matrices(self) -> dict:
        """``{name: array}``, copies."""


@runtime_checkable
class Previewing(Protocol):
    """A controller that plans ahead on the coming targets (as do-mpc's ``set_tvp_fun``)."""

    def set_reference(self, reference: Callable[[int, int], np.ndarray]) -> None:
        """``reference(t, N)`` -> ``(N, ds)``: the targets ``sd_{t+1} .. sd_{t+N}`` of step ``t``
        (the ``t``-th ``act`` since ``reset``), in mm."""


@runtime_checkable
class Initialised(Protocol):
    """A controller that reports its initialisation (Table 4.1's columns): ``fit_time_ms`` is the
    fit alone; C compiling done within it, once per process and shape, may be reported apart
    as ``compile_ms``."""

    name: str
    fit_time_ms: float
    n_fit_samples: int


@runtime_checkable
class Ordered(Protocol):
    """A controller with model orders (AdapJ's ``ns``, ``na``)."""

    state_order: int
    action_order: int


@runtime_checkable
class Annotated(Protocol):
    """A plant that keeps a log of its own (the rig) and takes the runner's fields for it."""

    def annotate(self, **fields) -> None:
        """Fields (``sd``, ``params``, ...) to write with the record of the next ``step``."""


@runtime_checkable
class Actuated(Protocol):
    """A plant whose actuators may take less than the action asked for (a slew limit)."""

    applied_action: np.ndarray


@runtime_checkable
class Solving(Protocol):
    """A controller posed as a QP (:class:`softctl.solvers.ParametricQP` in ``qp``): the runner
    reports its solves and failures."""

    qp: object


@runtime_checkable
class Gated(Protocol):
    """A controller with an outlier gate (``softctl.controllers._common.JumpGate`` in ``gate``):
    the runner reports the measurements it rejected."""

    gate: object


def describe(controller) -> dict:
    """What a controller declares of itself, by the optional protocols: ``controller``
    (its name), ``n_params``, ``fit_time_ms``, ``n_fit_samples``, ``compile_ms`` (the C
    compiling within the fit, where the controller records it: 0 otherwise) and, for an
    :class:`Ordered` one, ``orders``. JSON-ready."""
    info = {"controller": getattr(controller, "name", type(controller).__name__),
            "n_params": int(controller.n_params), "fit_time_ms": 0.0, "n_fit_samples": 0}
    if isinstance(controller, Initialised):
        info.update(fit_time_ms=float(controller.fit_time_ms), n_fit_samples=int(controller.n_fit_samples))
    info["compile_ms"] = float(getattr(controller, "compile_ms", 0.0))
    if isinstance(controller, Ordered):
        info["orders"] = [int(controller.state_order), int(controller.action_order)]
    return info


def fault_counts(controller) -> dict:
    """What a controller counts of its failures so far: QP solves and failed solves (each a
    fallback to its documented safe action) of a :class:`Solving` one, measurements the
    outlier gate of a :class:`Gated` one rejected."""
    counts: dict[str, int] = {}
    if isinstance(controller, Solving) and controller.qp is not None:
        qp: Any = controller.qp
        counts.update(qp_solves=qp.n_solves, qp_failures=qp.n_failures)
    if isinstance(controller, Gated) and controller.gate is not None:
        gate: Any = controller.gate
        counts["outliers_rejected"] = gate.n_rejected
    return counts


def matrices(controller) -> dict | None:
    """An :class:`Inspectable` controller's matrices as nested lists (JSON-ready), else None."""
    if not isinstance(controller, Inspectable):
        return None
    return {k: np.asarray(v).tolist() for k, v in controller.matrices().items()}
