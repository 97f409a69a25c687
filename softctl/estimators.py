"""State estimation on a :class:`~softctl.models.plant.DiscreteModel`: the EKF and MHE.

Both estimate the model's state from the plant's actions and measurements, with the
package's time-series convention: ``s[t]`` measured at step ``t``, ``a[t]`` held over
``[t, t + 1)``, so ``x[t + 1] = F(x[t], a[t], p) + w[t]`` and ``s[t] = h(x[t], p) + v[t]``,
``w ~ N(0, Q)``, ``v ~ N(0, R)``. Each takes one step at a time, ``x_hat = step(a_prev, s)``
with the action applied since the last step (``None`` for the first measurement):

>>> from softctl.models import PseudoRigidFinger
>>> plant = PseudoRigidFinger(noise_std=0.5, seed=0)
>>> ekf = EKF(plant.discrete(), Q=[1e-6, 1e-4], R=[0.5**2])     # rad^2, (rad/s)^2; mm^2
>>> x_hat = ekf.step(None, plant.reset())
>>> for t in range(30):
...     x_hat = ekf.step([0.5], plant.step([0.5]))
>>> bool(abs(x_hat[0] - plant.state[0]) < 0.01)                     # q, rad
True

- :class:`EKF`: the discrete extended Kalman filter, its whole step one compiled CasADi
  function (Jacobians by CasADi's AD through the model's collocation rootfinder).
- :class:`MHE`: moving-horizon estimation, a least-squares fit of the last ``horizon``
  steps by IPOPT on a multiple-shooting transcription (:mod:`softctl.solvers.shooting`),
  with an arrival cost from an EKF run alongside.

With ``disturbance=True`` both add an integrating output disturbance ``d`` (one per output,
mm): ``s = h(x, p) + d``, ``d[t + 1] = d[t] + w_d``, estimated with the state; the offset an
offset-free MPC subtracts when the model and the plant disagree (Pannocchia & Rawlings 2003,
"Disturbance models for offset-free model-predictive control", AIChE J. 49(2)).
"""

from __future__ import annotations

import math
from collections import deque

import casadi as ca
import numpy as np

from softctl._buffers import bind
from softctl._checks import as_vector, symmetric_matrix
from softctl._jit import NATIVE, jit
from softctl.models.plant import DiscreteModel, _inlined
from softctl.solvers.shooting import defects

__all__ = ["EKF", "MHE"]

# (model digest, dt, method, disturbance, compiled) -> the EKF's step function: built, and
# compiled, once per process for each model.
_FUNCTIONS: dict = {}


def _parameters(model: DiscreteModel, params) -> np.ndarray:
    """The model's parameter vector: its defaults, a dict of values over them, or a vector."""
    if params is None or isinstance(params, dict):
        return model.params(params)
    vector = np.array(as_vector(params, model.n_params, "params"), dtype=float)
    if not np.isfinite(vector).all():
        raise ValueError(f"params must be finite, got {vector}")
    return vector


def _augmented(model: DiscreteModel, disturbance: bool):
    """The estimators' model of ``z = [x; d]`` (``d`` only with ``disturbance``): symbols
    ``(z, a, p)`` and the output ``s = h(x, p) + d``; each estimator writes ``z+ = [F(x, a, p);
    d]`` its own way (the EKF with the model's linearisation, the MHE by differentiating ``F``)."""
    n = model.nx + (model.ny if disturbance else 0)
    z, a, p = ca.MX.sym("z", n), ca.MX.sym("a", model.na), ca.MX.sym("p", model.n_params)
    x, d = z[: model.nx], z[model.nx:]
    s = model.h(x, p)
    return z, a, p, (s + d if disturbance else s)


def _ekf_function(model: DiscreteModel, disturbance: bool, compiled: bool) -> ca.Function:
    """The EKF's step as one CasADi function::

        step(z, P, a, y, p, Q, R, flags) -> (z+, P+, e, S, nis, check)

    ``flags = [predict, update]`` (each 0 or 1) choose the predict, the update, or both: one
    function for every kind of step, compiled once (the update costs little beside ``F``, and
    a branch not taken does not reach the outputs: ``if_else`` is ``c ? a : 0``, NaN-safe).
    ``check`` is the sum of the state's and the covariance's entries and the NIS: finite if
    and only if they all are, one number for Python to test. Built once per process for each
    model; ``compiled`` JIT-compiles it to C (:func:`softctl._jit.jit`, with its fallback)."""
    key = (model.model.digest, model.dt, model.method, model.newton_steps, disturbance, compiled)
    if key in _FUNCTIONS:
        return _FUNCTIONS[key]
    z, a, p, s = _augmented(model, disturbance)
    n, ny = z.numel(), model.ny
    P, Q, R, y = ca.MX.sym("P", n, n), ca.MX.sym("Q", n, n), ca.MX.sym("R", ny, ny), ca.MX.sym("y", ny)
    flags = ca.MX.sym("flags", 2)
    predicted, measured = flags[0], flags[1]

    # F and dF/dx by the model's own linearisation (for "irk", from its last Newton matrix)
    x_next, A_x, _ = model.linearisation(z[: model.nx], a, p)
    z_next = ca.vertcat(x_next, z[model.nx:])
    A = ca.diagcat(A_x, ca.MX.eye(n - model.nx)) if n > model.nx else A_x
    z_prior = ca.if_else(predicted, z_next, z)
    P_prior = ca.if_else(predicted, A @ P @ A.T + Q, P)

    H = ca.densify(ca.jacobian(s, z))
    e = y - s
    S = H @ P @ H.T + R
    gain = ca.solve(S, H @ P).T                       # P H^T S^-1, S symmetric
    nis = ca.dot(e, ca.solve(S, e))
    joseph = ca.MX.eye(n) - gain @ H
    P_new = joseph @ P @ joseph.T + gain @ R @ gain.T   # Joseph form: stays PSD in rounding
    P_new = 0.5 * (P_new + P_new.T)                    # and exactly symmetric
    update = ca.Function("ekf_update", [z, P, y, p, R], [z + gain @ e, P_new, e, S, nis])

    z_post, P_post, e, S, nis = update(z_prior, P_prior, y, p, R)
    z_new, P_new = ca.if_else(measured, z_post, z_prior), ca.if_else(measured, P_post, P_prior)
    check = ca.sum1(z_new) + ca.sum1(ca.sum2(P_new)) + ca.if_else(measured, nis, 0)
    step = ca.Function("ekf_step", [z, P, a, y, p, Q, R, flags], [z_new, P_new, e, S, nis, check])
    if compiled:
        step = jit(step, NATIVE, "the EKF's step", stacklevel=4)
    _FUNCTIONS[key] = step
    return step


class EKF:
    """The discrete extended Kalman filter on a :class:`DiscreteModel`.

    Predict with the action held since the last step, ``z- = F(z, a)``,
    ``P- = A P A^T + Q`` (``A = dF/dz``, the model's own :attr:`~DiscreteModel.linearisation`);
    update with the measurement ``y``,
    ``e = y - h(z-)``, ``S = H P- H^T + R``, ``K = P- H^T S^-1``, ``z = z- + K e`` and the
    Joseph form ``P = (I - K H) P- (I - K H)^T + K R K^T`` (``H = dh/dz``, by CasADi's AD).
    ``z`` is the model's state ``x``, followed by
    the output disturbance ``d`` with ``disturbance=True``.

    Parameters
    ----------
    model : DiscreteModel
        ``F`` and ``h``, as ``plant.discrete()`` gives them.
    Q : array_like, (nx, nx) or (nx,) or float
        Process noise covariance (of ``w`` in ``x+ = F(x, a) + w``), in the states' units
        squared per period; a vector is its diagonal, a number times the identity.
    R : array_like, (ny, ny) or (ny,) or float
        Measurement noise covariance, mm^2; positive definite.
    params : array_like or dict, optional
        The model's parameters: a vector in the model's order, or name -> value over the
        model's defaults (:meth:`DiscreteModel.params`). Default: the model's defaults.
    x0 : array_like (nx,), optional
        The state estimate at reset (default: the model's rest state ``model.model.x0``);
        ``d`` starts at 0.
    P0 : array_like, (n, n) or (n,) or float, optional
        Its covariance, ``n = nx`` (+ ``ny`` with the disturbance). Default: ``Q`` (with
        ``disturbance_q``): the state at reset known to about one period's process noise,
        right for a plant reset to rest; give a larger ``P0`` when it is not.
    disturbance : bool
        Estimate an integrating output disturbance ``d`` (ny,), mm.
    disturbance_q : float or array_like (ny,), optional
        The variance of its random walk per period, mm^2 (default: ``diag(R) / 9``, a third
        of the measurement noise's std: for a disturbance alone, a gain of about 0.3, a time
        constant of about three periods, what offset-free control needs of it).
    compiled : bool
        Evaluate the filter's compiled C (default), or CasADi's virtual machine (the same
        numbers to rounding; slower).

    Attributes
    ----------
    x : numpy.ndarray (nx,)
        The state estimate. ``d`` (ny,): the disturbance estimate (zeros without one), mm.
    P : numpy.ndarray (n, n)
        The covariance of ``[x; d]``.
    innovation, innovation_covariance, nis : numpy.ndarray (ny,), (ny, ny), float
        ``e``, ``S`` and the normalised innovation squared ``e^T S^-1 e`` of the last step's
        update (chi-square with ny degrees of freedom when ``Q`` and ``R`` are right); NaN
        after a step without one.
    Q, R : numpy.ndarray
        The covariances in use, ``Q`` of ``[x; d]``.
    params : numpy.ndarray
        The model's parameters in use, shape ``(np,)``.

    Missing and bad data: a measurement that is None or has a NaN is missing: the step
    predicts only (the state follows ``F``, the covariance is the prediction's, no
    measurement narrows it). A wrong shape, an
    infinite measurement or a non-finite action raises ``ValueError``. A step whose result
    is not finite (the model failed: a state or action outside its range) raises
    ``FloatingPointError``. Either way nothing changes: the estimate stays as it was.
    """

    def __init__(self, model: DiscreteModel, Q, R, *, params=None, x0=None, P0=None,
                 disturbance: bool = False, disturbance_q=None, compiled: bool = True):
        self.model = model
        nx, ny = model.nx, model.ny
        self.disturbance = bool(disturbance)
        self.n = nx + (ny if self.disturbance else 0)
        self._R = symmetric_matrix(R, ny, "R", definite=True)
        Q = symmetric_matrix(Q, nx, "Q")
        if self.disturbance:
            q_d = np.diag(self._R) / 9 if disturbance_q is None else disturbance_q
            Q = np.block([[Q, np.zeros((nx, ny))], [np.zeros((ny, nx)), symmetric_matrix(q_d, ny, "disturbance_q")]])
        elif disturbance_q is not None:
            raise ValueError("disturbance_q is given but disturbance=False")
        self._Q = np.asfortranarray(Q)
        self._params = _parameters(model, params)
        self._x0_default = self._initial_state(x0)
        self._P0_default = self._Q.copy() if P0 is None else symmetric_matrix(P0, self.n, "P0")

        # The state and every input and output live in arrays bound once to the functions'
        # buffers (softctl._buffers.bind): a step writes numbers and calls C.
        n = self.n
        self._z, self._P = np.zeros(n), np.zeros((n, n), order="F")
        self._a, self._y = np.zeros(model.na), np.zeros(ny)
        self._z_new, self._P_new = np.zeros(n), np.zeros((n, n), order="F")
        self._e, self._S = np.full(ny, np.nan), np.full((ny, ny), np.nan, order="F")
        self._nis, self._check, self._flags = np.full(1, np.nan), np.zeros(1), np.zeros(2)
        self._buffer, self._evaluate = bind(
            _ekf_function(model, self.disturbance, compiled),
            (self._z, self._P, self._a, self._y, self._params, self._Q, self._R, self._flags),
            (self._z_new, self._P_new, self._e, self._S, self._nis, self._check))
        self.reset()

    def _initial_state(self, x0) -> np.ndarray:
        nx = self.model.nx
        x0 = self.model.model.x0 if x0 is None else np.array(as_vector(x0, nx, "x0"), dtype=float)
        if not np.isfinite(x0).all():
            raise ValueError(f"x0 must be finite, got {x0}")
        return np.concatenate([x0, np.zeros(self.n - nx)])

    # -- the estimate -------------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        return self._z[: self.model.nx].copy()

    @property
    def d(self) -> np.ndarray:
        return self._z[self.model.nx:].copy() if self.disturbance else np.zeros(self.model.ny)

    @property
    def P(self) -> np.ndarray:
        return self._P.copy()

    @property
    def Q(self) -> np.ndarray:
        return self._Q.copy()

    @property
    def R(self) -> np.ndarray:
        return self._R.copy()

    @property
    def params(self) -> np.ndarray:
        return self._params.copy()

    @property
    def innovation(self) -> np.ndarray:
        return self._e.copy()

    @property
    def innovation_covariance(self) -> np.ndarray:
        return self._S.copy()

    @property
    def nis(self) -> float:
        return float(self._nis[0])

    # -- stepping -----------------------------------------------------------------------
    def reset(self, x0=None, P0=None) -> None:
        """Start again from ``x0`` (nx,) and ``P0`` (default: the constructor's)."""
        z0 = self._x0_default if x0 is None else self._initial_state(x0)
        P0 = self._P0_default if P0 is None else symmetric_matrix(P0, self.n, "P0")
        self._z[:], self._P[:] = z0, P0
        self._no_update()

    def step(self, a_prev, y) -> np.ndarray:
        """One period: predict with ``a_prev`` (da,), the action held since the last step
        (None: no prediction, for the first measurement), then update with the measurement
        ``y`` (ny,) in mm (None or NaN: missing, no update). Returns the state estimate (nx,)."""
        measured = self._measurement(y)
        if a_prev is not None:
            self._action(a_prev)
        self._run(a_prev is not None, measured)
        return self._z[: self.model.nx].copy()

    def predict(self, a) -> np.ndarray:
        """The prediction alone, with ``a`` (da,) held over one period; returns ``x`` (nx,)."""
        self._action(a)
        self._run(True, False)
        return self._z[: self.model.nx].copy()

    def update(self, y) -> np.ndarray:
        """The update alone, with ``y`` (ny,) in mm (None or NaN: nothing); returns ``x`` (nx,)."""
        self._run(False, self._measurement(y))
        return self._z[: self.model.nx].copy()

    # The checks below test one number, the squared norm, before looking at the entries: it
    # is finite when they all are (or they are beyond 1e154), in a fraction of numpy's isfinite.
    def _action(self, a) -> None:
        a = as_vector(a, self.model.na, "action")
        if not (math.isfinite(a.dot(a)) or np.isfinite(a).all()):
            raise ValueError(f"action must be finite, got {a}")
        self._a[:] = a

    def _measurement(self, y) -> bool:
        """Validate ``y`` into the bound array; False if it is missing (None or a NaN)."""
        if y is None:
            return False
        y = as_vector(y, self.model.ny, "measurement")
        if not math.isfinite(y.dot(y)):
            if np.isnan(y).any():
                return False
            if not np.isfinite(y).all():
                raise ValueError(f"measurement must be finite or NaN (missing), got {y}")
        self._y[:] = y
        return True

    def _run(self, predicted: bool, measured: bool) -> None:
        """Evaluate the step into the scratch outputs; keep them only if all are finite."""
        if predicted or measured:
            self._flags[0], self._flags[1] = predicted, measured
            self._evaluate()
            if not math.isfinite(self._check[0]):
                self._no_update()
                raise FloatingPointError("the EKF's step gave a non-finite result (the model failed at "
                                         f"x = {self.x}, a = {self._a}); the estimate is unchanged")
            self._z[:], self._P[:] = self._z_new, self._P_new
        if not measured:
            self._no_update()

    def _no_update(self) -> None:
        self._e[:], self._S[:], self._nis[:] = np.nan, np.nan, np.nan

    def __repr__(self) -> str:
        return f"EKF({self.model!r}, disturbance={self.disturbance})"


def _inverse_root(P: np.ndarray) -> np.ndarray:
    """``L`` with ``L^T L = P^-1`` for a PSD ``P`` (eigenvalues floored at 1e-12 of the largest:
    a direction without uncertainty is weighted 1e12 times the least certain one)."""
    values, vectors = np.linalg.eigh(0.5 * (P + P.T))
    floor = 1e-12 * max(values.max(), np.finfo(float).tiny)
    return (vectors / np.sqrt(np.maximum(values, floor))).T


class MHE:
    """Moving-horizon estimation on a :class:`DiscreteModel`, by IPOPT.

    At step ``t`` the window holds the nodes ``k = t0 .. t`` (``t0 = max(0, t - horizon)``),
    and IPOPT solves::

        min  |x_t0 - x_bar|^2_{P_bar^-1}  +  sum_k |w_k|^2  +  sum_{k measured} |y_k - h(x_k)|^2_{R^-1}
        s.t. x_{k+1} = F(x_k, a_k, p) + G w_k          (multiple shooting, G G^T = Q)

    over the states at the nodes and the process noise (one ``w`` per rank of ``Q``: a state
    without process noise follows ``F`` exactly). The estimate is the last node's state. The
    arrival cost's ``x_bar``, ``P_bar`` are the prior (the prediction before its
    measurement) of an :class:`EKF` run alongside on the same data, at the window's first
    node: the "filtering update" of the arrival cost (Rao, Rawlings & Lee 2001,
    "Constrained linear state estimation -- a moving horizon approach", Automatica 37(10);
    with an EKF for a nonlinear model: Rao, Rawlings & Mayne 2003, IEEE TAC 48(2);
    Rawlings, Mayne & Diehl 2017, *Model Predictive Control*, Ch. 4). For a linear model
    with Gaussian noise the MHE's estimate is then the Kalman filter's.

    The NLP is built once. Until the window is full (the first ``horizon`` steps) it starts at
    the reset state with the prior ``(x0, P_arrival)``, and the nodes after the last
    measurement are predictions (no measurement: at the optimum their ``w`` is zero and they
    change nothing). A missing measurement (None or a NaN) is masked out of the cost: only
    numbers change, never the problem. Each solve is warm-started from the last solution,
    shifted, with the EKF's estimate at the new node. IPOPT runs on the Gauss-Newton Hessian
    of the cost (the constraints' curvature left out: Bock's generalised Gauss-Newton), and
    stops at its ``tol`` or at the first iterate within its ``acceptable_tol``.

    Parameters
    ----------
    model : DiscreteModel
    horizon : int
        Steps in the window (``horizon + 1`` nodes), >= 1.
    Q, R, params, x0, disturbance, disturbance_q
        As :class:`EKF`'s.
    P_arrival : array_like, optional
        The prior's covariance at reset (:class:`EKF`'s ``P0``, of ``[x; d]``; default ``Q``).
    solver_options : dict, optional
        IPOPT options (``{"tol": 1e-10}``) over the defaults (silent: ``print_level`` 0,
        ``sb`` yes, no timing printed).

    Attributes
    ----------
    x : numpy.ndarray (nx,)
        The state estimate at the last node; ``d`` (ny,) the disturbance estimate.
    success : bool
        Whether the last solve succeeded. A solve that fails (or gives a non-finite point)
        is not used: the estimate is the EKF's for that step, and the next solve starts
        from the EKF's estimate.
    ekf : EKF
        The filter run alongside (its estimate is the fallback).
    """

    def __init__(self, model: DiscreteModel, horizon: int, Q, R, *, P_arrival=None, params=None, x0=None,
                 disturbance: bool = False, disturbance_q=None, solver_options: dict | None = None):
        if int(horizon) != horizon or horizon < 1:
            raise ValueError(f"horizon must be an integer >= 1, got {horizon!r}")
        self.model, self.horizon = model, int(horizon)
        self.ekf = EKF(model, Q, R, params=params, x0=x0, P0=P_arrival, disturbance=disturbance,
                       disturbance_q=disturbance_q)
        self._solver, self._noise_dim = self._build(solver_options or {})
        self.reset()

    def _build(self, solver_options: dict):
        model, ekf, M = self.model, self.ekf, self.horizon
        z, a, p, s = _augmented(model, ekf.disturbance)
        # one graph: its Jacobian from the rootfinder's solution (softctl.models.plant._inlined)
        z_next = ca.vertcat(_inlined(model.F, [z[: model.nx], a, p], [z, a, p])[0], z[model.nx:])
        n, ny = ekf.n, model.ny
        step = ca.Function("step", [z, a, p], [z_next])
        output = ca.Function("output", [z, p], [s]).map(M + 1)
        values, vectors = np.linalg.eigh(ekf._Q)
        keep = values > 1e-12 * max(values.max(), 0.0)
        G = vectors[:, keep] * np.sqrt(values[keep])          # G G^T = Q, one column per rank
        r = G.shape[1]

        X, W = ca.MX.sym("X", n, M + 1), ca.MX.sym("W", r, M)
        x_bar, L_bar = ca.MX.sym("x_bar", n), ca.MX.sym("L_bar", n, n)
        A, Y, mask, p_value = ca.MX.sym("A", model.na, M), ca.MX.sym("Y", ny, M + 1), \
            ca.MX.sym("mask", 1, M + 1), ca.MX.sym("p", model.n_params)
        L_R = np.linalg.inv(np.linalg.cholesky(ekf._R))         # L_R^T L_R = R^-1
        measured = ca.DM(L_R) @ (Y - output(X, p_value)) * ca.repmat(mask, ny, 1)    # mask is 0 or 1
        residuals = ca.vertcat(L_bar @ (X[:, 0] - x_bar), ca.vec(W), ca.vec(measured))
        w = ca.vertcat(ca.vec(X), ca.vec(W))
        values = ca.vertcat(x_bar, ca.vec(L_bar), ca.vec(A), ca.vec(Y), ca.vec(mask), p_value)
        gaps = defects(step, X, A, p_value) - ca.vec(ca.DM(G) @ W)
        # The Gauss-Newton Hessian 2 J^T J of the least-squares cost, the constraints' curvature
        # left out (Bock's generalised Gauss-Newton for multiple shooting): positive
        # semi-definite, so IPOPT needs no inertia correction, and no second derivatives of the
        # collocation's rootfinder (the exact Hessian's cost and its ill-conditioning).
        J = ca.jacobian(residuals, w)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", gaps.numel())
        hessian = ca.Function("gauss_newton", [w, values, lam_f, lam_g], [ca.triu(2 * lam_f * (J.T @ J))],
                              ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        nlp = {"x": w, "f": ca.sumsqr(residuals), "g": gaps, "p": values}
        # IPOPT stops at tol (1e-8), or at the first iterate within acceptable_tol (1e-6): a
        # window that fits its data to rounding (noise-free data, a warm start already at the
        # optimum) sits on the floor the collocation's Newton tolerance leaves in the gradients,
        # where a line search can only fail.
        ipopt = {"print_level": 0, "sb": "yes", "acceptable_iter": 1, **solver_options}
        solver = ca.nlpsol("mhe", "ipopt", nlp, {"ipopt": ipopt, "print_time": False, "hess_lag": hessian,
                                                          "calc_lam_p": False})
        return solver, r

    @property
    def x(self) -> np.ndarray:
        return self._estimate[: self.model.nx].copy()

    @property
    def d(self) -> np.ndarray:
        nx = self.model.nx
        return self._estimate[nx:].copy() if self.ekf.disturbance else np.zeros(self.model.ny)

    def reset(self, x0=None, P_arrival=None) -> None:
        """Start again from ``x0`` (nx,) and ``P_arrival`` (default: the constructor's)."""
        self.ekf.reset(x0, P_arrival)
        M = self.horizon
        self._nodes = 1                                   # nodes of data in the window
        self._measured_first = False
        self._A = np.zeros((self.model.na, M))
        self._Y, self._mask = np.zeros((self.model.ny, M + 1)), np.zeros(M + 1)
        self._priors = deque([(self.ekf._z.copy(), self.ekf._P.copy())])   # one per node
        self._X = np.tile(self.ekf._z, (M + 1, 1)).T
        self._W = np.zeros((self._noise_dim, M))
        self._estimate = self.ekf._z.copy()
        self.success = True

    def step(self, a_prev, y) -> np.ndarray:
        """One period: the action ``a_prev`` (da,) held since the last step, then the
        measurement ``y`` (ny,) in mm (None or NaN: missing). ``a_prev`` is None only for
        the first measurement, of the reset state. Returns the state estimate (nx,)."""
        ekf = self.ekf
        measured = ekf._measurement(y)                   # validated before anything changes
        if a_prev is None:
            if self._nodes > 1 or self._measured_first:
                raise ValueError("a_prev may be None only for the first measurement after reset")
            ekf.update(y if measured else None)
            self._measured_first = True
            self._X[:] = ekf._z[:, None]
        else:
            saved = ekf._z.copy(), ekf._P.copy()
            try:
                ekf.predict(a_prev)
                prior = ekf._z.copy(), ekf._P.copy()
                ekf.update(y if measured else None)
            except FloatingPointError:
                ekf._z[:], ekf._P[:] = saved
                raise
            self._append(ekf._a, prior)
        last = self._nodes - 1
        self._Y[:, last] = ekf._y if measured else 0.0
        self._mask[last] = float(measured)
        self._solve(last)
        return self.x

    def _append(self, a: np.ndarray, prior) -> None:
        """A node more: the window slides by one once full (the arrival is the prior of its new
        first node); the warm start shifts with it."""
        M = self.horizon
        if self._nodes == M + 1:
            self._A[:, :-1], self._Y[:, :-1], self._mask[:-1] = self._A[:, 1:], self._Y[:, 1:], self._mask[1:]
            self._X[:, :-1], self._W[:, :-1] = self._X[:, 1:], self._W[:, 1:]
            self._priors.popleft()
            self._nodes -= 1
        k = self._nodes                                   # the new node's index
        self._A[:, k - 1] = a
        self._W[:, k - 1] = 0.0
        self._X[:, k:] = self.ekf._z[:, None]             # the new node and the predictions after it
        self._priors.append(prior)
        self._nodes += 1

    def _solve(self, last: int) -> None:
        x_bar, P_bar = self._priors[0]
        values = np.concatenate([x_bar, _inverse_root(P_bar).ravel(order="F"), self._A.ravel(order="F"),
                                 self._Y.ravel(order="F"), self._mask, self.ekf._params])
        guess = np.concatenate([self._X.ravel(order="F"), self._W.ravel(order="F")])
        solution = self._solver(x0=guess, p=values, lbg=0, ubg=0)
        w = solution["x"].full().ravel()
        self.success = bool(self._solver.stats()["success"]) and bool(np.isfinite(w).all())
        n, M = self.ekf.n, self.horizon
        if self.success:
            self._X[:] = w[: n * (M + 1)].reshape((n, M + 1), order="F")
            self._W[:] = w[n * (M + 1):].reshape((self._noise_dim, M), order="F")
            self._estimate = self._X[:, last].copy()
        else:
            self._X[:, last:] = self.ekf._z[:, None]
            self._estimate = self.ekf._z.copy()

    def __repr__(self) -> str:
        return f"MHE({self.model!r}, horizon={self.horizon}, disturbance={self.ekf.disturbance})"
