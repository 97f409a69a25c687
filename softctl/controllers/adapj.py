"""AdapJ, the adaptive extended Jacobian controller (paper Sec. 2.2-2.3).

The action is linear in the target, the current state and the last action,
with three independent matrices (eq. 2.9)::

    a_t = A0 sd_{t+1} + A1 s_t + B0 a_{t-1}

initialised by batch least squares on motor-babbling data (eq. 2.10) and
updated online as an inverse model: once ``s_{t+1}`` is measured, the sample
``([s_{t+1}, s_t, a_{t-1}], a_t)`` is one step of an online regression with a
trust region (eq. 2.11-2.12, :class:`softctl.solvers.OnlineLinearRegression`).

>>> import softctl
>>> from softctl.models import PseudoRigidFinger
>>> controller = AdapJ.fit(softctl.babble(PseudoRigidFinger(), 100, seed=0))      # eq. 2.10
>>> {k: v.shape for k, v in controller.matrices().items()}   # (da, ds), (da, ds ns), (da, da na)
{'A0': (1, 1), 'A1': (1, 1), 'B0': (1, 1)}

Orders: with ``state_order = ns`` and ``action_order = na`` the law uses
``s_t .. s_{t-ns+1}`` and ``a_{t-1} .. a_{t-na}``; ``A1`` is then the block row
``[A1 A2 .. A_ns]`` (da, ds ns) and ``B0`` the block row ``[B0 B1 ..]``
(da, da na). The paper's orders are one and one.
"""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np

from softctl._buffers import bind
from softctl.solvers import OnlineLinearRegression

from ._common import (
    JumpGate,
    check_bounds,
    finite_rows,
    fit_clock,
    fitted,
    read_start,
    row_blocks,
)
from .defaults import ADAPJ_DEFAULTS, sources

__all__ = ["AdapJ"]


def _split(W: np.ndarray, ds: int, state_order: int) -> tuple:
    """omega = ``[A0 A1 B0]^T`` (eq. 2.12) -> (A0, A1, B0)."""
    return tuple(row_blocks(W, [ds, ds * state_order, W.shape[0] - ds * (1 + state_order)]))

# AdapJ's update defaults, with their sources: softctl.controllers.defaults.ADAPJ_DEFAULTS.
DEFAULT_UPDATE = {k: v for k, (v, _) in sources(ADAPJ_DEFAULTS).items() if k != "n_samples"}

_STEPS: dict = {}


def _step_function(ds: int, da: int, state_order: int, action_order: int, rls: bool) -> ca.Function:
    """One learning control step, the common one, as a CasADi function (built once per shape
    and process, evaluated in CasADi's virtual machine through bound buffers)::

        (phi, W, a_prev[, P], s, sd, params) -> (phi', W', a[, P'], [length, clipped])

    ``phi`` (p,) is the regressor of the last action (its first ``ds`` entries are replaced by
    ``s``, the state that action reached); one step of the rule on the sample ``(phi, a_prev)``
    inside the trust region (eq. 2.11) gives ``W'`` (p, da): the rank-one step of eq. 2.12
    (``lm`` or ``nlms`` over one sample; ``params = [rho, lambda, dw_max, low, high]``) or,
    with ``rls``, recursive least squares with its covariance ``P`` (p, p; ``params =
    [forgetting, max_trace, dw_max, low, high]``). The histories move up a step (``phi'``)
    and eq. 2.9 gives ``a``, clipped to the bounds. ``length`` is NaN for a skipped
    (non-finite) step, and then ``W' = W`` and ``P' = P``. The same arithmetic as
    :meth:`softctl.solvers.OnlineLinearRegression.update` and :meth:`AdapJ.act`'s numpy path;
    ``tests/test_adapj.py`` checks the two to 1e-12.
    """
    key = (ds, da, state_order, action_order, rls)
    if key not in _STEPS:
        k = ds * (1 + state_order)
        p = k + da * action_order
        phi, W, a_prev = ca.SX.sym("phi", p), ca.SX.sym("W", p, da), ca.SX.sym("a_prev", da)
        s, sd = ca.SX.sym("s", ds), ca.SX.sym("sd", ds)
        params = ca.SX.sym("params", 3 + 2 * da)
        radius, low, high = params[2], params[3: 3 + da], params[3 + da:]
        x = ca.vertcat(s, phi[ds:])                      # the sample (phi, a_{t-1})
        e = a_prev - W.T @ x                             # eq. 2.12's E
        if rls:
            # P arrives in numpy's row-major memory, which CasADi reads as its transpose
            P_in = ca.SX.sym("P", p, p)
            P = P_in.T
            forgetting, max_trace = params[0], params[1]
            Px = P @ x
            gain = Px / (forgetting + ca.dot(x, Px))
            length = ca.sqrt(ca.dot(gain, gain) * ca.dot(e, e))
            step_dir, scale = gain, 1.0
        else:
            rho, damping = params[0], params[1]
            pp = ca.dot(x, x)
            scale = rho / (damping + pp)
            length = scale * ca.sqrt(pp * ca.dot(e, e))
            step_dir = x
        finite = ca.fabs(length) < np.inf                # false for NaN too
        clipped = length > radius                                              # eq. 2.11
        scale = ca.if_else(clipped, scale * (radius / length), scale)
        W_new = ca.if_else(finite, W + (scale * step_dir) @ e.T, W)
        parts = [sd, s]                                  # the histories move up a step
        if state_order > 1:
            parts.append(x[ds: k - ds])
        parts.append(a_prev)
        if action_order > 1:
            parts.append(x[k: p - da])
        phi_next = ca.vertcat(*parts)
        a = ca.fmin(ca.fmax(W_new.T @ phi_next, low), high)                   # eq. 2.9
        info = ca.vertcat(ca.if_else(finite, length, np.nan), ca.logic_and(finite, clipped))
        inputs, outputs = [phi, W, a_prev], [phi_next, W_new, a]
        if rls:
            P1 = P - gain @ Px.T
            P1 = ca.if_else(ca.trace(P1) < max_trace, P1 / forgetting, P1)
            inputs.append(P_in)
            outputs.append(ca.if_else(finite, P1, P).T)
        _STEPS[key] = ca.Function("adapj_step", [*inputs, s, sd, params], [*outputs, info])
    return _STEPS[key]


class _CompiledStep:
    """:func:`_step_function` over two sets of state arrays (``phi``, ``W``, ``a``, and RLS's
    ``P``) used in turn: each call reads one set and writes the other, so no state is copied
    on the way in or out; ``s`` and ``sd`` are copied into bound inputs. A step taken by the
    numpy path in between (a hold, a skipped update) leaves the state in other arrays:
    :meth:`__call__` copies it in first."""

    def __init__(self, ds, da, state_order, action_order, rls, params):
        f = _step_function(ds, da, state_order, action_order, rls)
        p = ds * (1 + state_order) + da * action_order
        shapes = [((p,), "C"), ((p, da), "F"), ((da,), "C")] + ([((p, p), "C")] if rls else [])
        self.state = [[np.zeros(shape, order=order) for shape, order in shapes] for _ in (0, 1)]
        self.rls = rls
        self.s, self.sd = np.zeros(ds), np.zeros(ds)
        self.params = np.asarray(params, dtype=float)
        self.info = np.zeros(2)
        self._buffers, self._calls = [], []
        for k in (0, 1):
            buffer, evaluate = bind(f, [*self.state[k], self.s, self.sd, self.params],
                                    [*self.state[1 - k], self.info])
            self._buffers.append(buffer)
            self._calls.append(evaluate)
        self.k = 0

    def __call__(self, phi, W, a_prev, P, s, sd) -> tuple[float, bool]:
        """One step from the state given (``P`` None but for RLS): ``(length, clipped)``. The
        new state is :attr:`current`: this object's arrays, which hold until the call after
        next."""
        k = self.k
        mine = self.state[k]
        if phi is not mine[0]:
            mine[0][:] = phi
        if W is not mine[1]:
            mine[1][...] = W
        if a_prev is not mine[2]:
            mine[2][:] = a_prev
        if P is not None and P is not mine[3]:
            mine[3][...] = P
        self.s[:] = s
        self.sd[:] = sd
        self._calls[k]()
        self.k = 1 - k
        length, clipped = self.info.tolist()
        return length, clipped > 0

    @property
    def current(self) -> list:
        """``[phi, W, a(, P)]`` after the last call."""
        return self.state[self.k]


class AdapJ:
    """Adaptive extended Jacobian controller, eq. 2.9.

    Parameters
    ----------
    A0 : array, shape (da, ds)
        Gain on the target ``sd_{t+1}``, 1/mm.
    A1 : array, shape (da, ds * state_order)
        Gains on ``s_t, s_{t-1}, ...``, 1/mm.
    B0 : array, shape (da, da * action_order)
        Gains on ``a_{t-1}, a_{t-2}, ...`` (dimensionless).
    learn : bool
        Update the matrices online (default True); False freezes them.
    action_bounds : (float, float)
        Actions are clipped to ``[low, high]`` (the plants' ``[-1, 1]``).
    fused : bool
        Take the common step (a measurement, an update, an action) as one CasADi function
        (:func:`_step_function`; a third to a half of the numpy path's time) when the rule
        is ``rls`` or a one-sample ``lm`` or ``nlms`` (``window=1``). False: the numpy path
        alone.
        Both give the same numbers (to 1e-12).
    max_jump, max_offset : float, optional
        The outlier gate's limits, mm per step and mm in all
        (:mod:`softctl.controllers._common`); :meth:`fit` sets them from the
        babbling when not given.
    **update
        Options of :class:`softctl.solvers.OnlineLinearRegression` (``rule``,
        ``trust_radius``, ``step_size``, ``damping``, ``window``,
        ``forgetting``, ...); defaults in
        :data:`softctl.controllers.defaults.ADAPJ_DEFAULTS`.

    Notes
    -----
    ``reset(s0)`` starts a run from the matrices the controller was built (or
    fitted) with, so runs are independent; one long task is one adaptation.

    A measurement that is ``None`` or not finite skips the update and leaves
    the matrices unchanged; the action is then held (``a_t = a_{t-1}``), and the
    next update waits until the regressor holds measured values only. A target
    or measurement of the wrong shape raises ``ValueError``; so does a
    non-finite target.
    """

    name = "adapj"

    def __init__(self, A0, A1, B0, *, learn: bool = True, action_bounds=(-1.0, 1.0),
                 fused: bool = True, max_jump: float | None = None,
                 max_offset: float | None = None, **update):
        A0, A1, B0 = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (A0, A1, B0))
        da, ds = A0.shape
        if A1.shape[0] != da or A1.shape[1] % ds or A1.shape[1] == 0:
            raise ValueError(f"A1 must be (da, ds * state_order) = ({da}, {ds}k), got {A1.shape}")
        if B0.shape[0] != da or B0.shape[1] % da or B0.shape[1] == 0:
            raise ValueError(f"B0 must be (da, da * action_order) = ({da}, {da}k), got {B0.shape}")
        for name, m in (("A0", A0), ("A1", A1), ("B0", B0)):
            if not np.isfinite(m).all():
                raise ValueError(f"{name} must be finite")
        low, high = check_bounds(action_bounds)
        self.state_dim, self.action_dim = ds, da
        self.state_order = A1.shape[1] // ds
        self.action_order = B0.shape[1] // da
        self.learn = bool(learn)
        self.action_bounds = (low, high)
        self.update_options = {**DEFAULT_UPDATE, **update}
        # W = [A0 A1 B0]^T, shape (p, da): the paper's omega (eq. 2.12).
        self._W0 = np.vstack([A0.T, A1.T, B0.T])
        reg = OnlineLinearRegression(self._W0, **self.update_options)  # validate the options now
        self._low = np.full(da, low)
        self._high = np.full(da, high)
        rls = reg.rule == "rls"
        params = [reg.forgetting, reg.max_covariance_trace] if rls else [reg.step_size, reg.damping]
        self._fused = _CompiledStep(ds, da, self.state_order, self.action_order, rls,
                                    [*params, reg.trust_radius, *self._low, *self._high]) \
            if fused and reg.fusable else None
        self.fit_time_ms = 0.0
        self.compile_ms = 0.0        # C compiling within the fit (_common.fitted)
        self.n_fit_samples = 0
        self.gate = JumpGate(max_jump, max_offset)
        self.reset(np.zeros(ds))

    # -- construction from data (eq. 2.10) -----------------------------------------------
    @classmethod
    def fit(cls, dataset, n_samples: int = ADAPJ_DEFAULTS.n_samples, *, state_order: int = 1, action_order: int = 1,
            **options) -> AdapJ:
        """Batch least squares on the first ``n_samples`` of ``dataset`` (eq. 2.10).

        Solves ``min || A0 s_{t+1} + A1 s_t + B0 a_{t-1} - a_t ||^2`` over every
        ``t`` the data allow (eq. 2.10 with its ``B0 s_{t-1}`` read as the
        ``B0 a_{t-1}`` of eq. 2.9), and returns ``AdapJ(A0, A1, B0, **options)``
        with ``fit_time_ms`` and ``n_fit_samples`` set. Rows that hold a missing
        (NaN) measurement -- a tracker dropout on the rig -- are left out.
        """
        if len(dataset) < n_samples:
            raise ValueError(f"fit needs {n_samples} samples, the dataset has {len(dataset)}")
        if state_order < 1 or action_order < 1:
            raise ValueError("state_order and action_order must be >= 1")
        start = fit_clock()
        data = dataset.head(n_samples)
        s, a = data.s, data.a
        n = len(data)
        first = max(state_order - 1, action_order)
        if n - first < 1:
            raise ValueError(f"{n} samples are too few for orders ({state_order}, {action_order})")
        t = np.arange(first, n)
        columns = [s[t + 1]] + [s[t - k] for k in range(state_order)] \
            + [a[t - 1 - k] for k in range(action_order)]
        Phi, target = finite_rows(np.hstack(columns), a[t])
        W, _, rank, _ = np.linalg.lstsq(Phi, target, rcond=None)
        if rank < Phi.shape[1]:
            warnings.warn(f"babbling data are rank deficient ({rank} < {Phi.shape[1]}): "
                          "the fit is the minimum-norm one", stacklevel=2)
        return fitted(cls(*_split(W, s.shape[1], state_order), **options), start, n, s=s)

    # -- what it has learned ---------------------------------------------------------------
    @property
    def n_params(self) -> int:
        return self._W0.size

    @property
    def parameters(self) -> np.ndarray:
        """The current ``[A0 A1 B0]^T`` flattened, shape (n_params,); a copy."""
        return self._reg.weights.ravel()

    def matrices(self) -> dict:
        """Current ``{"A0", "A1", "B0"}`` (shapes in the class docstring); copies."""
        return dict(zip(("A0", "A1", "B0"), _split(self._reg.weights, self.state_dim, self.state_order)))

    @property
    def A0(self) -> np.ndarray:
        return self.matrices()["A0"]

    @property
    def A1(self) -> np.ndarray:
        return self.matrices()["A1"]

    @property
    def B0(self) -> np.ndarray:
        return self.matrices()["B0"]

    @property
    def regression(self) -> OnlineLinearRegression:
        """The online regression doing the updates (counts of updates, clips, skips)."""
        return self._reg

    # -- the control loop ------------------------------------------------------------------
    def reset(self, s0) -> None:
        """Start a run at measurement ``s0`` (ds,), from the initial matrices; ``a_{-1} = 0``."""
        s0 = read_start(s0, self.state_dim)
        ds, da = self.state_dim, self.action_dim
        self._reg = OnlineLinearRegression(self._W0, **self.update_options)
        # phi = [target | s_t .. s_{t-ns+1} | a_{t-1} .. a_{t-na}], rebuilt in place.
        self._phi = np.concatenate([np.tile(s0, 1 + self.state_order),
                                    np.zeros(da * self.action_order)])
        self._actions_at = ds * (1 + self.state_order)
        self._a_prev = np.zeros(da)
        self._valid_states = self.state_order  # consecutive measured states in phi
        self._pending = False                  # phi holds a valid regressor for a_prev
        self.gate.reset(s0)

    def act(self, s, sd_next) -> np.ndarray:
        """``a_t`` for measurement ``s_t`` (ds,) and target ``sd_{t+1}`` (ds,), mm; shape (da,).

        First learns from ``s_t`` (the response to ``a_{t-1}``), then applies eq. 2.9.
        """
        ds, phi, k = self.state_dim, self._phi, self._actions_at
        s, sd_next = self.gate.read(s, sd_next, ds)     # read_inputs, then the outlier gate
        measured = s is not None
        if measured and self._pending and self.learn:
            fused = self._fused
            if fused is not None:
                # the common step in one call (eq. 2.12, the shift, eq. 2.9); the regressors
                # stay valid and the next step learns from this one
                reg, rls = self._reg, fused.rls
                length, clipped = fused(phi, reg._W, self._a_prev, reg._P if rls else None, s, sd_next)
                new = fused.current
                reg._adopt(new[1], length, clipped, new[3] if rls else None)
                self._phi, a = new[0], new[2]
                self._a_prev = a
                return a.copy()
            phi[:ds] = s                     # the state a_{t-1} actually reached
            self._reg.update(phi, self._a_prev)
        # shift the histories by one step: s_t and a_{t-1} enter
        if self.state_order > 1:
            phi[2 * ds: k] = phi[ds: k - ds]
        if self.action_order > 1:
            phi[k + self.action_dim:] = phi[k: -self.action_dim]
        phi[k: k + self.action_dim] = self._a_prev
        if measured:
            phi[ds: 2 * ds] = s
            self._valid_states = min(self._valid_states + 1, self.state_order)
        else:
            phi[ds: 2 * ds] = np.nan
            self._valid_states = 0
        phi[:ds] = sd_next
        if self._valid_states >= self.state_order and measured:
            a = self._reg.predict(phi).clip(self._low, self._high)                      # eq. 2.9
            self._pending = True
        else:
            a = self._a_prev.copy()          # hold: no valid regressor for this step
            self._pending = False
        self._a_prev = a
        return a.copy()

    def __repr__(self) -> str:
        return (f"AdapJ(ds={self.state_dim}, da={self.action_dim}, orders=({self.state_order}, "
                f"{self.action_order}), rule={self.update_options['rule']!r})")
