"""Nonlinear MPC on a plant's own model: the model-based reference of the comparison.

One :class:`~softctl.models.SymbolicModel` gives the simulator, the estimator and this
controller (as do-mpc's ``Model`` -> ``Simulator``, ``EKF``, ``MPC``). Each step:

1. the estimator (:class:`softctl.estimators.EKF` by default, or :class:`~softctl.estimators.MHE`)
   takes the action held since the last step and the new measurement ``s_t``, and gives the
   state ``x_t`` and, for offset-free control, an integrating output disturbance ``d_t``;
2. the OCP (:class:`softctl.solvers.OCP`) over ``horizon`` steps is solved from ``x_t``::

       min  sum_k |h(x_k) + d_t - sd_{t+k}|^2 + r_weight |a_k - a_{k-1}|^2 + a_weight |a_k|^2
       s.t. x_{k+1} = F(x_k, a_k, p),  action bounds,  |a_k - a_{k-1}| <= rate_limit,
            soft output bounds (an exact L1 penalty)

   by the real-time iteration (``solver="rti"``, one Gauss-Newton SQP step a sample, acados's
   control default), SQP to convergence (``"sqp"``) or IPOPT (``"ipopt"``);
3. ``a_t`` is the first planned action.

The targets ``sd_{t+1} .. sd_{t+N}`` are the task's preview when the runner gives one
(:meth:`NMPC.set_reference`, the :class:`softctl.protocols.Previewing` protocol), else
``sd_{t+1}`` held. A missing or implausible measurement (the outlier gate,
:mod:`softctl.controllers._common`) makes the estimator predict only and the controller hold
its last action, as every softctl controller does. A failed solve, or an estimator whose model failed, holds the last action
(the documented safe action) and starts the next solve cold; failures are counted
(``qp.n_failures``).

>>> from softctl.models import PseudoRigidFinger
>>> import softctl
>>> plant = PseudoRigidFinger()
>>> controller = NMPC(plant, horizon=10)
>>> result = softctl.run(plant, controller, softctl.tasks.holds([40.0, -60.0], hold=3.0))
>>> result.mae < 10.0
True
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from softctl.solvers import OCP

from ._common import JumpGate, check_bounds, clipped, fit_clock, fitted, read_start, write_preview

__all__ = ["NMPC", "ESTIMATORS"]

ESTIMATORS = ("ekf", "mhe")


class NMPC:
    """Nonlinear MPC with a state estimator, on a :class:`~softctl.models.DiscreteModel`.

    Parameters
    ----------
    model : SimulatedPlant or DiscreteModel
        A plant gives its model over its own period and, unless ``params`` says otherwise,
        its current parameters (the plant's own model: the model-based reference).
    integrator : {"irk", "radau"}, optional
        With a plant: how its model is discretised (:class:`~softctl.models.DiscreteModel`).
        ``"irk"`` solves the plant's own Radau IIA equations by a fixed number of Newton steps,
        with Jacobians from the last Newton matrix: the same equations (how closely, by the
        number of steps: ``docs/model_based.md``), a few times faster to linearise (the default
        of ``"rti"`` and ``"sqp"``); ``"radau"`` is
        the simulator's own rootfinder (the default of ``"ipopt"``, whose exact Hessian
        differentiates the step twice: through the rootfinder by the implicit function theorem,
        where through Newton steps it would differentiate each solve).
    newton_steps : int
        ``"irk"``'s Newton steps per period.
    horizon : int
        N, steps.
    q_weight : float
        Weight of the output error, per mm^2.
    r_weight : float
        Weight of the action's change per step, per unit action^2 (mm^2 per unit action^2
        against ``q_weight`` 1).
    a_weight : float
        Weight of the action itself (0: none).
    solver : {"rti", "sqp", "ipopt"}
        The OCP's solver (:meth:`softctl.solvers.OCP.solver`).
    estimator : {"ekf", "mhe"}
    params : array or dict, optional
        The model's parameters: a vector, or name -> value over the model's defaults (the
        plant's current ones for a plant).
    measurement_noise : float
        The measurements' noise std the estimator assumes, mm.
    process_noise : float or array
        The std of the state's random walk per period the estimator assumes, in the states'
        units (a number for every state, or one per state).
    disturbance : bool
        Estimate an integrating output disturbance and subtract it in the OCP (offset-free
        control under model mismatch).
    disturbance_noise : float, optional
        Its random walk's std per period, mm (default: the EKF's, ``measurement_noise / 3``).
    action_bounds : (float, float)
    rate_limit : float, optional
        ``|a_k - a_{k-1}|`` at most this per step (hard; None: no limit).
    output_bounds : (lower, upper), optional
        Soft bounds on the model's output ``h(x)``, mm (each ``(ds,)`` or a number), with
        ``penalty`` per mm; the disturbance estimate is not added to it.
    mhe_horizon : int
        The MHE's window (``estimator="mhe"``).
    max_jump, max_offset : float, optional
        The outlier gate's limits (mm per step, mm in all); None: no gate.
    solver_options : dict, optional
        For the OCP's solver (:meth:`softctl.solvers.OCP.solver`).
    """

    name = "nmpc"

    def __init__(self, model, *, horizon: int = 10, q_weight: float = 1.0, r_weight: float = 1.0,
                 a_weight: float = 0.0, solver: str = "rti", estimator: str = "ekf", params=None,
                 measurement_noise: float = 0.1, process_noise=1e-3, disturbance: bool = True,
                 disturbance_noise: float | None = None, action_bounds=(-1.0, 1.0), rate_limit: float | None = None,
                 output_bounds=None, penalty: float = 1e3, mhe_horizon: int = 10,
                 max_jump: float | None = None, max_offset: float | None = None, solver_options: dict | None = None,
                 integrator: str | None = None, newton_steps: int = 3):
        from softctl.estimators import EKF, MHE
        from softctl.models.plant import DiscreteModel, SimulatedPlant
        start = fit_clock()
        if isinstance(model, SimulatedPlant):
            integrator = integrator or ("radau" if solver == "ipopt" else "irk")
            if integrator not in ("irk", "radau"):
                raise ValueError(f"integrator must be 'irk' or 'radau', got {integrator!r}")
            discrete = model.discrete(method=integrator, newton_steps=newton_steps)
            # a dict names what differs from the plant's current values
            params = model.param_vector if params is None else \
                {**model.params, **params} if isinstance(params, dict) else params
        elif isinstance(model, DiscreteModel):
            discrete = model
        else:
            raise TypeError(f"NMPC takes a SimulatedPlant or a DiscreteModel, got {type(model).__name__}")
        p = discrete.params(params) if isinstance(params, dict) or params is None else np.asarray(params, float)
        if p.shape != (discrete.n_params,) or not np.isfinite(p).all():
            raise ValueError(f"params must be {discrete.n_params} finite numbers")
        for label, value in (("q_weight", q_weight), ("r_weight", r_weight), ("a_weight", a_weight)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{label} must be >= 0, got {value}")
        if estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
        if not (np.isfinite(measurement_noise) and measurement_noise > 0):
            raise ValueError(f"measurement_noise must be > 0 mm, got {measurement_noise}")
        self.model, self.params = discrete, p
        self.state_dim, self.action_dim = discrete.ny, discrete.na
        self.horizon, self.solver_name, self.estimator_name = int(horizon), solver, estimator
        self.q_weight, self.r_weight, self.a_weight = float(q_weight), float(r_weight), float(a_weight)
        self.action_bounds = check_bounds(action_bounds)
        self.disturbance = bool(disturbance)

        ocp = OCP(discrete, self.horizon)
        d = ocp.parameter("disturbance", discrete.ny)
        ocp.least_squares(ocp.y + d - ocp.ref, self.q_weight)
        ocp.least_squares(ocp.y + d - ocp.ref, self.q_weight, terminal=True)     # sd_{t+N}, x_N's target
        if self.r_weight > 0:
            ocp.least_squares(ocp.u - ocp.u_prev, self.r_weight)
        if self.a_weight > 0:
            ocp.least_squares(ocp.u, self.a_weight)
        ocp.bound_input(*self.action_bounds)
        if rate_limit is not None:
            if not rate_limit > 0:
                raise ValueError(f"rate_limit must be > 0, got {rate_limit}")
            ocp.bound_rate(-rate_limit, rate_limit)
        if output_bounds is not None:
            ocp.soft_bound_output(*output_bounds, penalty=penalty)
        self.ocp = ocp
        self.qp = ocp.solver(solver, **(solver_options or {}))      # its solves and failures are reported
        self.qp.set(p=p)
        R = measurement_noise ** 2
        Q = np.broadcast_to(np.asarray(process_noise, float) ** 2, (discrete.nx,))
        q_d = None if disturbance_noise is None or not self.disturbance else disturbance_noise ** 2
        options: dict[str, Any] = {"params": p, "disturbance": self.disturbance, "disturbance_q": q_d}
        self.estimator = EKF(discrete, Q, R, **options) if estimator == "ekf" else \
            MHE(discrete, mhe_horizon, Q, R, **options)
        self.gate = JumpGate(max_jump, max_offset)
        self._reference = None
        self.last_solution = None
        self.fit_time_ms = self.compile_ms = 0.0
        self.n_fit_samples = 0
        fitted(self, start, 0, moves=(max_jump, max_offset))
        self.reset(np.zeros(self.state_dim))

    @property
    def n_params(self) -> int:
        """The model's physical parameters, which it knows and does not adapt."""
        return int(self.params.size)

    def __repr__(self) -> str:
        return (f"NMPC(nx={self.model.nx}, da={self.action_dim}, horizon={self.horizon}, solver={self.solver_name!r}, "
                f"estimator={self.estimator_name!r}, disturbance={self.disturbance})")

    def set_reference(self, reference) -> None:
        """Plan on the coming targets (:class:`softctl.protocols.Previewing`): ``reference(t, N)``
        -> ``(N, ds)``, ``sd_{t+1} .. sd_{t+N}`` of the ``t``-th ``act`` since ``reset``, mm.
        ``None``: hold ``sd_{t+1}`` over the horizon."""
        if reference is not None and not callable(reference):
            raise TypeError("set_reference takes a function reference(t, N) -> (N, ds), or None")
        self._reference = reference

    def reset(self, s0) -> None:
        """Start a run from the model's rest state, its first measurement ``s0`` (ds,) to come
        with the first :meth:`act`; the reference function is kept."""
        s0 = read_start(s0, self.state_dim)
        self.estimator.reset()
        self.qp.reset()
        self.gate.reset(s0)
        self._a_prev = clipped(np.zeros(self.action_dim), *self.action_bounds)   # at rest, within the bounds
        self._t = 0
        self._ref = np.zeros((self.horizon + 1, self.state_dim))

    def _references(self, sd_next: np.ndarray) -> np.ndarray:
        """The OCP's reference (N + 1, ds): row k the target of x_k (:func:`write_preview` for
        rows 1 .. N); row 0 (x_t's, which no action changes) is ``sd_next`` too. A non-finite
        target from the reference function raises ``ValueError`` here, before the estimator
        has taken the step's measurement."""
        ref = self._ref
        write_preview(ref[1:], self._reference, self._t, sd_next)
        ref[0] = sd_next
        if not math.isfinite(sum(ref.ravel().tolist())):      # Python's sum: a third of numpy's here
            raise ValueError(f"the reference function gave non-finite targets at step {self._t}")
        return ref

    def act(self, s, sd_next) -> np.ndarray:
        """``a_t`` for ``s_t`` and ``sd_{t+1}`` (mm); see the module docstring for missing
        measurements and failures."""
        s, sd_next = self.gate.read(s, sd_next, self.state_dim)
        ref = self._references(sd_next)
        a = self._a_prev
        try:
            x_hat = self.estimator.step(self._a_prev if self._t > 0 else None, s)
        except FloatingPointError:            # the model failed at the estimate: hold, start afresh
            self.estimator.reset()
            self.qp.reset()
        else:
            if s is not None:                 # missing: the estimate follows the model, the action holds
                solution = self.last_solution = self.qp.solve(x_hat, self._a_prev, ref,
                                                              disturbance=self.estimator.d)
                if solution.ok:
                    a = clipped(solution.u[0], *self.action_bounds)
        self._a_prev = a
        self._t += 1
        return a.copy()

