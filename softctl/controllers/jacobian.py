"""The model-less Jacobian controller (Yip & Camarillo 2014, the paper's [14MY]; Sec. 2.1.1).

A forward Jacobian ``J`` (ds, da), ``ds = J da``, is measured by moving each
actuator alone by an increment, then used and re-estimated at every step:

- action, eq. 2.1, posed as a QP (:class:`softctl.solvers.ParametricQP`)::

      min_a  alpha1 |a|^2 + alpha2 |a - a_{t-1}|^2
      s.t.   J (a - a_{t-1}) = sd_{t+1} - s_t,  -1 <= a <= 1,  |a - a_{t-1}| <= rate_limit

  or, with ``form="inverse"``, eq. 2.2: ``a = a_{t-1} + J^+ (sd_{t+1} - s_t)``
  (``J^-1`` when square), clipped to the bounds and the rate limit;
- update, eq. 2.3, in closed form (its exact minimiser)::

      J <- J + beta1 (ds - J da) da^T / (beta1 |da|^2 + beta2),
      ds = s_t - s_{t-1},  da = a_{t-1} - a_{t-2},

  skipped inside a dead-band ``|da| <= deadband``, where ``ds`` is mostly the
  delayed response to older actions and would corrupt ``J``, and skipped where it would
  leave an entry of ``J`` infinite or NaN (a measurement so large that the step
  overflows, which the outlier gate, once :meth:`Jacobian.initialise` has set it, stops first).

When the QP is infeasible (the target is out of reach within the bounds or
the rate limit) or fails, the action is eq. 2.2 projected onto the bounds and
rate limit: the documented safe action.

A step with a measurement takes eq. 2.3 and the QP's parameters as one CasADi
function (:func:`_step_function`, its virtual machine: 40 instructions at 1-D), in
place of six numpy operations and a concatenation; ``fused=False`` keeps them,
and the two give the same numbers (``tests/test_baselines.py``, to 1e-12).
"""

from __future__ import annotations

import copy
import functools

import casadi as ca
import numpy as np

from softctl._buffers import bind
from softctl.solvers import ParametricQP, QPSolution

from ._common import JUMP_FACTOR, JumpGate, check_bounds, clipped, fit_clock, fitted, read_start
from .defaults import JACOBIAN_DEFAULTS

__all__ = ["Jacobian"]

# Defaults, with their sources: softctl.controllers.defaults.JACOBIAN_DEFAULTS; the values the
# tuning chose for the paper's comparison are softctl.experiment.TUNED[reading]["jacobian"].
D = JACOBIAN_DEFAULTS


class Jacobian:
    """Jacobian controller, eq. 2.1 / 2.2 with the update of eq. 2.3.

    Parameters
    ----------
    J : array, shape (ds, da)
        Initial Jacobian, mm per unit action.
    form : {"qp", "inverse"}
        Action by the eq. 2.1 QP or by eq. 2.2.
    alpha : (float, float)
        Eq. 2.1 weights on ``|a|^2`` and ``|a - a_{t-1}|^2`` (only matter when
        da > ds; Yip & Camarillo use (1, 0)).
    beta : (float, float)
        Eq. 2.3 weights (beta1 > 0 on the secant error, beta2 >= 0 on ``|dJ|^2``).
    rate_limit : float
        Largest ``|a_t - a_{t-1}|`` per step, per actuator.
    deadband : float
        No update while ``|a_{t-1} - a_{t-2}|`` is at most this.
    fused : bool
        Eq. 2.3 and the QP's parameters as one CasADi function (default; 4 us
        less a step at 1-D) or, False, in numpy; the same numbers either way.
    backend : str
        QP backend (``"osqp"``, ``"cvxpy"``, ``"qpsol"``).
    compiled_qp : bool
        With the OSQP backend, solve in OSQP's generated C, one call a step (default; the same
        numbers, :class:`softctl.solvers.ParametricQP`'s ``compiled``), or through OSQP's Python
        interface (False).
    max_jump, max_offset : float, optional
        The outlier gate's limits, mm per step and mm in all (:mod:`softctl.controllers._common`);
        :meth:`initialise` sets it, when not given, from the measured ``J``: ``JUMP_FACTOR``
        x the move of a full rate-limited step per step, twice the reach over the action box
        in all.
    """

    name = "jacobian"

    def __init__(self, J, *, form: str = D.form, alpha=D.alpha,
                 beta=D.beta, rate_limit: float = D.rate_limit,
                 deadband: float = D.deadband, backend: str = "osqp", learn: bool = True,
                 action_bounds=(-1.0, 1.0), max_jump: float | None = None,
                 max_offset: float | None = None, fused: bool = True, compiled_qp: bool = True):
        J = np.atleast_2d(np.asarray(J, dtype=float))
        if not np.isfinite(J).all():
            raise ValueError("J must be finite")
        if form not in ("qp", "inverse"):
            raise ValueError(f"form must be 'qp' or 'inverse', got {form!r}")
        beta1, beta2 = (float(b) for b in beta)
        if not (beta1 > 0 and beta2 >= 0):
            raise ValueError(f"beta must be (beta1 > 0, beta2 >= 0), got {beta}")
        if not rate_limit > 0 or deadband < 0:
            raise ValueError("rate_limit must be > 0 and deadband >= 0")
        self.state_dim, self.action_dim = J.shape
        self.form, self.alpha, self.beta = form, tuple(alpha), (beta1, beta2)
        self.rate_limit, self.deadband, self.learn = float(rate_limit), float(deadband), learn
        self.action_bounds = check_bounds(action_bounds)
        self._J0 = J.copy()
        self.fit_time_ms = 0.0
        self.compile_ms = 0.0        # C compiling within the fit (_common.fitted)
        self.n_fit_samples = 0
        self.qp = self._build_qp(backend, compiled_qp) if form == "qp" else None
        self.last_solution: QPSolution | None = None
        self.gate = JumpGate(max_jump, max_offset)
        self._fused = _FusedStep(self.state_dim, self.action_dim, (beta1, beta2, self.deadband**2),
                                 None if self.qp is None else self.qp.theta) if fused else None
        self.reset(np.zeros(self.state_dim))

    def _build_qp(self, backend: str, compiled: bool) -> ParametricQP:
        """Eq. 2.1 in the decision ``a``; parameters ``[vec(J), s_t, sd_{t+1}, a_{t-1}]``."""
        ds, da = self.state_dim, self.action_dim
        a = ca.SX.sym("a", da)
        J = ca.SX.sym("J", ds, da)
        s, sd, a_prev = ca.SX.sym("s", ds), ca.SX.sym("sd", ds), ca.SX.sym("a_prev", da)
        alpha1, alpha2 = self.alpha
        cost = alpha1 * ca.sumsqr(a) + alpha2 * ca.sumsqr(a - a_prev)
        low, high = self.action_bounds
        r = self.rate_limit
        constraints = ca.vertcat(J @ (a - a_prev) - (sd - s), a, a - a_prev)
        lower = ca.vertcat(ca.DM.zeros(ds), low * ca.DM.ones(da), -r * ca.DM.ones(da))
        upper = ca.vertcat(ca.DM.zeros(ds), high * ca.DM.ones(da), r * ca.DM.ones(da))
        theta = ca.vertcat(ca.vec(J), s, sd, a_prev)
        return ParametricQP(a, theta, cost, constraints, lower, upper, backend=backend, compiled=compiled)

    @classmethod
    def initialise(cls, plant, increment: float = D.increment, settle_steps: int = D.settle_steps, *,
                   seed: int = 0,
                   **options) -> Jacobian:
        """Measure ``J`` by moving each actuator alone by ``increment`` from rest.

        Column ``i`` is ``(s - s_0) / increment`` after holding ``increment e_i``
        for ``settle_steps`` control periods (1: the step response the update
        sees; more: closer to the static gain). Each probe resets the plant with
        ``seed + i``, so the same seed gives the same ``J`` on a noisy plant.
        """
        if not 0 < abs(increment) <= 1 or settle_steps < 1:
            raise ValueError("increment must be in (0, 1] in magnitude and settle_steps >= 1")
        start = fit_clock()
        J = np.empty((plant.state_dim, plant.action_dim))
        for i in range(plant.action_dim):
            s0 = plant.reset(seed=seed + i)
            a = np.zeros(plant.action_dim)
            a[i] = increment
            for _ in range(settle_steps):
                s = plant.step(a)
            J[:, i] = (s - s0) / increment
        controller = cls(J, **options)
        low, high = controller.action_bounds
        # the gate (controllers._common): J's move for a full rate-limited step, x JUMP_FACTOR,
        # per step; twice J's reach over the action box in all
        columns = float(np.linalg.norm(J, axis=0).sum())
        moves = (JUMP_FACTOR * controller.rate_limit * columns, 2.0 * (high - low) * columns) \
            if columns > 0 else None
        return fitted(controller, start, plant.action_dim * settle_steps, moves=moves)

    @property
    def n_params(self) -> int:
        return self._J0.size

    def __repr__(self) -> str:
        return (f"Jacobian(ds={self.state_dim}, da={self.action_dim}, form={self.form!r}, "
                f"beta={self.beta}, learn={self.learn})")

    @property
    def J(self) -> np.ndarray:
        """The current Jacobian (ds, da), mm per unit action; a copy."""
        return self._J.copy()

    @property
    def parameters(self) -> np.ndarray:
        return self._J.ravel().copy()

    def reset(self, s0) -> None:
        """Start a run at ``s0`` from the initial ``J``, at rest (``a_{-1} = a_{-2} = 0``)."""
        s0 = read_start(s0, self.state_dim)
        self._J = self._J0.copy()
        self._s_prev = s0.copy()
        self._a_prev = np.zeros(self.action_dim)
        self._a_prev2 = np.zeros(self.action_dim)
        self._pending = False    # s_prev is a measurement taken after a_prev2 was applied
        self.gate.reset(s0)
        if self.qp is not None:
            self.qp.reset()      # no warm start carried over from the last run

    def _update(self, s: np.ndarray) -> None:
        """Eq. 2.3 on ds = s_t - s_{t-1}, da = a_{t-1} - a_{t-2}."""
        da = self._a_prev - self._a_prev2
        dada = da @ da
        if dada <= self.deadband**2:
            return
        beta1, beta2 = self.beta
        residual = (s - self._s_prev) - self._J @ da
        learned = self._J + (beta1 / (beta1 * dada + beta2)) * residual[:, None] * da[None, :]   # the outer product
        if np.isfinite(learned).all():       # an update that overflows is skipped: J stays finite
            self._J = learned

    def _inverse_action(self, s, sd_next) -> np.ndarray:
        """Eq. 2.2, projected onto the rate limit and the bounds."""
        step = np.linalg.lstsq(self._J, sd_next - s, rcond=None)[0] if self.state_dim != self.action_dim \
            else np.linalg.solve(self._J, sd_next - s)
        return clipped(self._a_prev + clipped(step, -self.rate_limit, self.rate_limit), *self.action_bounds)

    def act(self, s, sd_next) -> np.ndarray:
        """``a_t`` for ``s_t`` and ``sd_{t+1}`` (mm); holds ``a_{t-1}`` if ``s_t`` is missing."""
        s, sd_next = self.gate.read(s, sd_next, self.state_dim)     # read_inputs, then the outlier gate
        if s is None:
            a = self._a_prev.copy()
            self._pending = False
        else:
            if self._fused is not None:      # eq. 2.3 and theta in one call
                self._J, theta = self._fused(self._J, self._s_prev, self._a_prev, self._a_prev2, s,
                                             sd_next, self._pending and self.learn)
            else:
                if self._pending and self.learn:
                    self._update(s)
                theta = np.concatenate([self._J.ravel(order="F"), s, sd_next, self._a_prev])
            if self.qp is not None:
                self.last_solution = self.qp.solve(theta)
            if self.qp is not None and self.last_solution is not None and self.last_solution.ok:
                a = clipped(self.last_solution.x, *self.action_bounds)
            else:
                try:
                    a = self._inverse_action(s, sd_next)
                except np.linalg.LinAlgError:   # a singular J: hold
                    a = self._a_prev.copy()
            self._s_prev = s
            self._pending = True
        self._a_prev2, self._a_prev = self._a_prev, a
        return a.copy()


@functools.lru_cache(maxsize=None)
def _step_function(ds: int, da: int) -> ca.Function:
    """Eq. 2.3, then eq. 2.1's QP parameters, as one CasADi function (built once per shape).

    Inputs ``J`` (ds, da); ``z = [s_{t-1}, a_{t-1}, a_{t-2}, s_t, sd_{t+1}]``;
    ``p = [beta1, beta2, deadband^2, update]``, ``update`` 1 when eq. 2.3 is due (the last
    measurement was taken after ``a_{t-2}``, and learning is on). Outputs the new ``J`` (the
    old one outside the update, inside the dead-band, or where the update is not finite) and
    ``theta = [vec(J), s_t, sd_{t+1}, a_{t-1}]``, as :meth:`Jacobian._build_qp` orders it.
    """
    J = ca.SX.sym("J", ds, da)
    z = ca.SX.sym("z", 3 * ds + 2 * da)
    p = ca.SX.sym("p", 4)
    s_prev, a_prev, a_prev2, s, sd = ca.vertsplit(z, np.cumsum([0, ds, da, da, ds, ds]).tolist())
    beta1, beta2, deadband2, update = ca.vertsplit(p)
    da_ = a_prev - a_prev2
    dada = ca.dot(da_, da_)
    residual = (s - s_prev) - J @ da_
    learned = J + ((beta1 / (beta1 * dada + beta2)) * residual) @ da_.T      # eq. 2.3
    # every entry finite (a comparison: NaN < inf is false; CasADi's if_else_zero gives 0, not
    # NaN, on the branch not taken), as the numpy path tests with isfinite
    finite = ca.sum1(ca.vec(ca.fabs(learned) < np.inf)) == ds * da
    J_new = ca.if_else(ca.logic_and(ca.logic_and(update > 0, dada > deadband2), finite), learned, J)
    return ca.Function("jacobian_step", [J, z, p], [J_new, ca.vertcat(ca.vec(J_new), s, sd, a_prev)])


class _FusedStep:
    """:func:`_step_function` through bound buffers, ``J`` in two arrays used in turn (each call
    reads one and writes the other: no copy of ``J`` in or out, unless the caller hands in
    another array, as after a reset); ``theta`` is written into the QP's own parameter buffer
    (:attr:`ParametricQP.theta`) when given."""

    def __init__(self, ds: int, da: int, params, theta: np.ndarray | None = None):
        self._args = (ds, da, tuple(params))
        f = _step_function(ds, da)
        self.J = [np.zeros((ds, da), order="F") for _ in (0, 1)]
        self.z = np.zeros(3 * ds + 2 * da)
        self.p = np.array([*params, 0.0])
        self.theta = np.zeros(ds * da + 2 * ds + da) if theta is None else theta
        self._calls = [bind(f, (self.J[k], self.z, self.p), (self.J[1 - k], self.theta)) for k in (0, 1)]
        self.k = 0

    def __deepcopy__(self, memo):
        """A copy with buffers of its own (CasADi's cannot be copied), bound to the copy of
        ``theta`` (the copied QP's, when the controller's copy holds one)."""
        new = _FusedStep(*self._args, theta=copy.deepcopy(self.theta, memo))
        memo[id(self)] = new
        for mine, theirs in zip(new.J, self.J):
            mine[...] = theirs
            memo.setdefault(id(theirs), mine)     # the controller's J is one of these arrays
        new.k = self.k
        return new

    def __call__(self, J, s_prev, a_prev, a_prev2, s, sd, update: bool):
        """``(J_new, theta)``: arrays of this object's, valid until the call after next."""
        k = self.k
        if J is not self.J[k]:
            self.J[k][...] = J
        np.concatenate((s_prev, a_prev, a_prev2, s, sd), out=self.z)
        self.p[3] = 1.0 if update else 0.0
        self._calls[k][1]()
        self.k = 1 - k
        return self.J[1 - k], self.theta
