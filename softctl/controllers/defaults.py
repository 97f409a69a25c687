"""Every controller's default settings, in one place, each with its source.

A default is what a controller uses when neither its caller nor a tuning
record says otherwise. The tuned values of the paper's comparison are not
defaults: they are data, per plant reading, in ``softctl.experiment.TUNED``
(each with the tuning record under ``docs/tuning/`` that chose it), applied
over these by ``softctl.experiment.make_controller``.

Each controller's defaults are one frozen dataclass; each field carries its
source in its metadata (``"source"``): the paper (by section or equation),
a tuning record, or the physical or numerical argument for the value.

>>> from softctl.controllers.defaults import MPC_DEFAULTS, sources
>>> MPC_DEFAULTS.horizon
5
>>> sources(MPC_DEFAULTS)["window"][1]
'softctl: a Gauss-Newton window of 1 s at the finger default 0.1 s period'
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from softctl._markdown import markdown_row

__all__ = ["ADAPJ_DEFAULTS", "JACOBIAN_DEFAULTS", "MPC_DEFAULTS", "RNN_DEFAULTS", "IFC_DEFAULTS",
           "sources", "table"]


def _default(value: Any, source: str) -> Any:
    """A dataclass field with a default and its source (read by :func:`sources`)."""
    return dataclasses.field(default=value, metadata={"source": source})


@dataclass(frozen=True)
class AdapJDefaults:
    """AdapJ's online update (eq. 2.12) options, :class:`softctl.solvers.OnlineLinearRegression`'s."""

    rule: str = _default("lm", "paper eq. 2.12 (Gauss-Newton step, as MPC's) with a "
                               "Levenberg-Marquardt damping")
    trust_radius: float = _default(1e-4, "tuning record docs/tuning/finger (the finger's best)")
    step_size: float = _default(1.0, "softctl: the full Gauss-Newton step")
    damping: float = _default(1.0, "softctl: LM damping on the regressor's scale (actions in [-1, 1], "
                                   "states of a few mm)")
    n_samples: int = _default(100, "paper sections 2.3 and 3.1: AdapJ is initialised on 100 babbling samples")


@dataclass(frozen=True)
class JacobianDefaults:
    """The Jacobian controller's options (eqs. 2.1-2.3) and its initial measurement."""

    form: str = _default("qp", "paper eq. 2.1 (the QP); 'inverse' is eq. 2.2")
    alpha: tuple = _default((1.0, 0.0), "paper section 2.1: alpha = (1, 0) in [14MY]")
    beta: tuple = _default((1.0, 1e-2), "softctl: mostly the secant error (paper: (1, 0) in [17KLb]), "
                                        "a little |dJ|^2 to keep J bounded")
    rate_limit: float = _default(1.0, "softctl: half the action range [-1, 1] per step")
    deadband: float = _default(1e-3, "softctl: no secant update from a move of < 0.1 % of the range")
    increment: float = _default(0.1, "softctl: a 10 % probe, inside the plants' linear range")
    settle_steps: int = _default(1, "softctl: the step response the update itself sees")


@dataclass(frozen=True)
class MPCDefaults:
    """Iterative-learning MPC's options."""

    horizon: int = _default(5, "softctl: 0.5 s ahead at the finger's 0.1 s period")
    r_weight: float = _default(1.0, "softctl: |da|^2 weighted as |s - sd|^2 in mm^2")
    window: int = _default(10, "softctl: a Gauss-Newton window of 1 s at the finger default 0.1 s period")
    damping: float = _default(1e-3, "softctl: a ridge that only matters for a rank-deficient window")
    trust_radius: float = _default(float("inf"), "paper section 5: MPC updates by Gauss-Newton; softctl adds no trust region")
    n_samples: int = _default(5000, "paper section 3.1: 5000 babbling samples for MPC, RNN and IFC")


@dataclass(frozen=True)
class RNNDefaults:
    """The RNN baseline's network and training (paper section 2.1, eq. 2.5)."""

    hidden: int = _default(32, "softctl: the paper gives no size; 32 LSTM units")
    layers: int = _default(2, "paper section 2.1 (RNN controller): recurrent layers, then a fully connected one")
    learning_rate: float = _default(1e-3, "Adam's own default (Kingma & Ba)")
    batch_size: int = _default(32, "softctl: a common mini-batch size")
    max_epochs: int = _default(300, "softctl: a bound that early stopping reaches first")
    patience: int = _default(30, "softctl: epochs without a better validation loss before stopping")
    validation_fraction: float = _default(0.2, "softctl: a seeded random 20 % of the sequences, for early stopping")
    n_samples: int = _default(5000, "paper section 3.1: 5000 babbling samples (RNN_100, section 4.1: 100)")
    trainer: str = _default("jax", "softctl (issue 16): the recipe's epochs compiled by XLA, ~5x PyTorch "
                                   "eager's speed on the CPU; 'torch' runs the same recipe in PyTorch")
    schedule: str = _default("constant", "softctl: Adam at the tuned constant rate; 'cosine' anneals it over "
                                         "max_epochs (issue 16; its time against its MAE: "
                                         "benchmarks/study_rnn_schedule.py)")


@dataclass(frozen=True)
class IFCDefaults:
    """IFC: the RNN plus an integral feedback compensation."""

    gain: float = _default(1e-3, "tuning record docs/tuning/finger (the finger's best; the manipulator's chose 0.00508)")


ADAPJ_DEFAULTS = AdapJDefaults()
JACOBIAN_DEFAULTS = JacobianDefaults()
MPC_DEFAULTS = MPCDefaults()
RNN_DEFAULTS = RNNDefaults()
IFC_DEFAULTS = IFCDefaults()


def sources(defaults) -> dict[str, tuple[Any, str]]:
    """``{name: (value, source)}`` of one controller's defaults."""
    return {f.name: (getattr(defaults, f.name), f.metadata["source"]) for f in dataclasses.fields(defaults)}


def table() -> str:
    """Every controller's defaults as a Markdown table (the documentation shows it)."""
    rows = ["| controller | option | default | source |", "|---|---|---|---|"]
    for name, defaults in (("adapj", ADAPJ_DEFAULTS), ("jacobian", JACOBIAN_DEFAULTS),
                           ("mpc", MPC_DEFAULTS), ("rnn", RNN_DEFAULTS), ("ifc", IFC_DEFAULTS)):
        rows += [markdown_row([name, f"`{k}`", f"`{v!r}`", s]) for k, (v, s) in sources(defaults).items()]
    return "\n".join(rows)
