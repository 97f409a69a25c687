"""Iterative-learning model predictive control (Tang et al. 2019, the paper's [19ZT]).

A linear forward model (4 parameters in 1-D, matrices in n-D)::

    s_{t+1} = Th1 s_t + Th2 s_{t-1} + Th3 a_t + Th4 a_{t-1}

is fitted by least squares on babbling data and updated online by damped
Gauss-Newton over a sliding window of the latest samples
(:class:`softctl.solvers.OnlineLinearRegression` with ``rule="lm"``; for a
model linear in its parameters one Gauss-Newton step is the window's least
squares). The action is the first of a receding-horizon plan, a QP over the
next ``horizon`` actions::

    min  sum_k  |s_{t+k} - sd_{t+k}|^2 + r |a_{t+k-1} - a_{t+k-2}|^2,  k = 1..N
    s.t. the model's predictions,  -1 <= a <= 1

posed once by the OCP layer (:class:`softctl.solvers.OCP`, its QP a
:class:`softctl.solvers.ParametricQP`), its model, state and references passed as numbers
each step. The references are the
task's next ``N`` when the runner gives the controller a reference function
(:meth:`IterativeMPC.set_reference`, the :class:`softctl.protocols.Previewing`
protocol); without one, ``sd_{t+1}`` is held over the horizon. A failed solve holds the last action.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from softctl.solvers import OCP, OnlineLinearRegression, ParametricQP, QPSolution

from ._common import (
    JumpGate,
    check_bounds,
    clipped,
    finite_rows,
    fit_clock,
    fitted,
    read_start,
    row_blocks,
    write_preview,
)
from .defaults import MPC_DEFAULTS

__all__ = ["IterativeMPC"]

# Defaults, with their sources: softctl.controllers.defaults.MPC_DEFAULTS; the values the
# tuning chose for the paper's comparison are softctl.experiment.TUNED[reading]["mpc"].
D = MPC_DEFAULTS


def _split(W: np.ndarray, ds: int, da: int) -> tuple:
    """The regression's weights ``[Th1 Th2 Th3 Th4]^T`` -> (Th1, Th2, Th3, Th4)."""
    return tuple(row_blocks(W, [ds, ds, da, W.shape[0] - 2 * ds - da]))


class IterativeMPC:
    """Iterative-learning MPC with an online-updated linear model.

    Parameters
    ----------
    Th1, Th2 : array, shape (ds, ds)
    Th3, Th4 : array, shape (ds, da)
        The forward model (mm, mm per unit action).
    horizon : int
        Prediction horizon N, steps.
    r_weight : float
        Weight of ``|Delta a|^2`` against ``|s - sd|^2`` (mm^2 per unit action^2).
    window : int
        Samples in the Gauss-Newton window.
    damping, trust_radius : float
        Of the model update (see :class:`~softctl.solvers.OnlineLinearRegression`).
    backend : str
        QP backend.
    compiled_qp : bool
        With the OSQP backend, solve in OSQP's generated C, one call a step (default; the same
        numbers, :class:`softctl.solvers.ParametricQP`'s ``compiled``), or through OSQP's Python
        interface (False).
    compiled_update : bool
        The LM window step of the online refit in compiled C (default, where a compiler works),
        or numpy's (False; :class:`softctl.solvers.OnlineLinearRegression`'s ``compiled``). The
        two agree to 1e-12 a step, but a closed loop amplifies the last bits, so two runs part
        as two noise draws of the plant would while their means over draws agree;
        ``tests/test_reliability.py`` bounds both (the measured sizes: ``docs/performance.md``).
    max_jump, max_offset : float, optional
        The outlier gate's limits, mm per step and mm in all
        (:mod:`softctl.controllers._common`); :meth:`fit` sets them from the
        babbling when not given.
    """

    name = "mpc"

    def __init__(self, Th1, Th2, Th3, Th4, *, horizon: int = D.horizon,
                 r_weight: float = D.r_weight, window: int = D.window,
                 damping: float = D.damping, trust_radius: float = D.trust_radius, backend: str = "osqp",
                 learn: bool = True, action_bounds=(-1.0, 1.0), max_jump: float | None = None,
                 max_offset: float | None = None, compiled_qp: bool = True, compiled_update: bool = True):
        Th = [np.atleast_2d(np.asarray(m, dtype=float)) for m in (Th1, Th2, Th3, Th4)]
        ds, da = Th[0].shape[0], Th[2].shape[1]
        if Th[0].shape != (ds, ds) or Th[1].shape != (ds, ds) or Th[3].shape != (ds, da):
            raise ValueError("Th1, Th2 must be (ds, ds) and Th3, Th4 (ds, da)")
        if horizon < 1 or not r_weight >= 0:
            raise ValueError("horizon must be >= 1 and r_weight >= 0")
        self.state_dim, self.action_dim = ds, da
        self.horizon, self.r_weight, self.learn = int(horizon), float(r_weight), learn
        self.action_bounds = check_bounds(action_bounds)
        self._W0 = np.vstack([m.T for m in Th])    # (2 ds + 2 da, ds)
        self._update_options = {"rule": "lm", "window": window, "damping": damping,
                                "trust_radius": trust_radius, "compiled": bool(compiled_update)}
        OnlineLinearRegression(self._W0, **self._update_options)   # validate now
        self.qp = self._build_qp(backend, compiled_qp)
        # act writes the QP's parameters in place, into views of its buffer (the OCP layer's
        # parts: the state [s, s_prev, a_prev], the last action, the reference rows, the model):
        # no concatenation and no copy in solve
        parts, p = self._parts, 2 * ds + 2 * da
        self._theta_W = parts["p"].reshape((p, ds), order="F")
        x0 = parts["x0"]
        self._theta_s, self._theta_s_prev, self._theta_a_prev = x0[:ds], x0[ds: 2 * ds], x0[2 * ds:]
        self._theta_u_prev = parts["u_prev"]
        self._theta_sd = parts["ref"].reshape(self.horizon + 1, ds)[1:]      # row k: sd_{t+1+k}
        self.fit_time_ms = 0.0
        self.compile_ms = 0.0        # C compiling within the fit (_common.fitted)
        self.n_fit_samples = 0
        self._reference = None
        self.last_solution: QPSolution | None = None
        self.gate = JumpGate(max_jump, max_offset)
        self.reset(np.zeros(ds))

    def _build_qp(self, backend: str, compiled: bool) -> ParametricQP:
        """The horizon's QP, by the OCP layer (:class:`softctl.solvers.OCP`): the forward model as
        a discrete step of the state ``[s_t, s_{t-1}, a_{t-1}]``, its weights the parameters.
        The model is linear, so one QP at the linearisation point 0 is the exact plan, in the
        actions ``a_t .. a_{t+N-1}`` (the condensed QP): ``act`` never moves that point."""
        ds, da, N = self.state_dim, self.action_dim, self.horizon
        x, u = ca.SX.sym("x", 2 * ds + da), ca.SX.sym("a", da)
        W = ca.SX.sym("W", (2 * ds + 2 * da) * ds)    # the model, as the regression holds it
        Wm = ca.reshape(W, 2 * ds + 2 * da, ds)
        Th1, Th2 = Wm[:ds, :].T, Wm[ds: 2 * ds, :].T
        Th3, Th4 = Wm[2 * ds: 2 * ds + da, :].T, Wm[2 * ds + da:, :].T
        s, s_prev, a_prev = x[:ds], x[ds: 2 * ds], x[2 * ds:]
        step = ca.Function("arx", [x, u, W], [ca.vertcat(Th1 @ s + Th2 @ s_prev + Th3 @ u + Th4 @ a_prev, s, u)])
        output = ca.Function("s", [x, W], [s])
        ocp = OCP(F=step, h=output, horizon=N, parameter_values=self._W0.ravel(order="F"))
        # sum_k |s_{t+k} - sd_{t+k}|^2 (k = 1 .. N; stage 0's s_t is given) + r |a_k - a_{k-1}|^2
        ocp.least_squares(ocp.y - ocp.ref, 1.0)
        ocp.least_squares(ocp.y - ocp.ref, 1.0, terminal=True)
        if self.r_weight > 0:
            ocp.least_squares(ocp.u - ocp.u_prev, self.r_weight)
        ocp.bound_input(*self.action_bounds)
        self.ocp_solver = solver = ocp.solver("rti", backend=backend, compiled=compiled)
        self._parts = solver.views
        return solver.qp

    @classmethod
    def fit(cls, dataset, n_samples: int = D.n_samples, **options) -> IterativeMPC:
        """Least squares of the forward model on the first ``n_samples`` of ``dataset``
        (rows holding a missing, NaN, measurement are left out)."""
        if len(dataset) < n_samples:
            raise ValueError(f"fit needs {n_samples} samples, the dataset has {len(dataset)}")
        start = fit_clock()
        data = dataset.head(n_samples)
        s, a = data.s, data.a
        t = np.arange(1, len(data))
        Phi, target = finite_rows(np.hstack([s[t], s[t - 1], a[t], a[t - 1]]), s[t + 1])
        W = np.linalg.lstsq(Phi, target, rcond=None)[0]
        return fitted(cls(*_split(W, s.shape[1], a.shape[1]), **options), start, len(data), s=s)

    @property
    def n_params(self) -> int:
        return self._W0.size

    def __repr__(self) -> str:
        return (f"IterativeMPC(ds={self.state_dim}, da={self.action_dim}, horizon={self.horizon}, "
                f"r_weight={self.r_weight:g}, window={self._update_options['window']}, learn={self.learn})")

    @property
    def parameters(self) -> np.ndarray:
        return self._model.weights.ravel()

    def model(self) -> dict:
        """The current forward model ``{"Th1", "Th2", "Th3", "Th4"}``; copies."""
        return dict(zip(("Th1", "Th2", "Th3", "Th4"),
                        _split(self._model.weights, self.state_dim, self.action_dim)))

    def set_reference(self, reference) -> None:
        """Plan on the coming targets (:class:`softctl.protocols.Previewing`):
        ``reference(t, N)`` -> ``(N, ds)``, the targets ``sd_{t+1} .. sd_{t+N}`` of step ``t``,
        the ``t``-th ``act`` since ``reset`` (``softctl.run`` gives its task's
        :meth:`~softctl.tasks.Task.targets`). ``None``: hold ``sd_{t+1}`` over the horizon."""
        if reference is not None and not callable(reference):
            raise TypeError("set_reference takes a function reference(t, N) -> (N, ds), or None")
        self._reference = reference

    def reset(self, s0) -> None:
        """Start a run at ``s0`` from the fitted model, at rest; the reference function is kept."""
        s0 = read_start(s0, self.state_dim)
        self._model = OnlineLinearRegression(self._W0, **self._update_options)
        self._s, self._s_prev = s0.copy(), s0.copy()
        self._a_prev, self._a_prev2 = np.zeros(self.action_dim), np.zeros(self.action_dim)
        self._t = 0
        self._pending = False
        self.gate.reset(s0)
        self.qp.reset()          # no warm start carried over from the last run

    def _write_references(self, sd_next: np.ndarray) -> None:
        """sd_{t+1} .. sd_{t+N} into the QP's parameters (:func:`write_preview`). Their
        finiteness is checked after a solve that failed (:meth:`_check_references`): non-finite
        targets make non-finite QP data, which the QP refuses before solving."""
        write_preview(self._theta_sd, self._reference, self._t, sd_next)

    def _check_references(self) -> None:
        if not np.isfinite(self._theta_sd).all():
            raise ValueError(f"the reference function gave non-finite targets at step {self._t}")

    def act(self, s, sd_next) -> np.ndarray:
        """``a_t`` for ``s_t`` and ``sd_{t+1}`` (mm); holds ``a_{t-1}`` if ``s_t`` is missing."""
        s, sd_next = self.gate.read(s, sd_next, self.state_dim)     # read_inputs, then the outlier gate
        if s is None:
            a = self._a_prev.copy()
            self._pending = False
        else:
            if self._pending and self.learn:   # the sample (s_t; s_{t-1}, s_{t-2}, a_{t-1}, a_{t-2})
                phi = np.concatenate([self._s, self._s_prev, self._a_prev, self._a_prev2])
                self._model.update(phi, s)
            # after a missing measurement, s_{t-1} is unknown: take s_t for it
            self._s_prev, self._s = (self._s if self._pending or self._t == 0 else s), s
            self._theta_W[...] = self._model._W          # the model's own weights (.weights copies)
            self._theta_s[:] = s
            self._theta_s_prev[:] = self._s_prev
            self._theta_a_prev[:] = self._theta_u_prev[:] = self._a_prev
            self._write_references(sd_next)
            solution = self.last_solution = self.qp.solve(self.qp.theta)
            if solution.ok:            # within the bounds to OSQP's tolerance: onto them
                a = clipped(solution.x[: self.action_dim], *self.action_bounds)
            else:
                self._check_references()
                a = self._a_prev.copy()          # the documented safe action
            self._pending = True
        self._a_prev2, self._a_prev = self._a_prev, a
        self._t += 1
        return a.copy()
