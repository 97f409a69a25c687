"""Linear-systems analysis of what the controllers identify, with python-control.

>>> import softctl
>>> from softctl import analysis
>>> from softctl.models import PseudoRigidFinger
>>> from softctl.controllers import AdapJ
>>> dataset = softctl.babble(PseudoRigidFinger(), 500, seed=0)
>>> adapj = AdapJ.fit(dataset, 100)
>>> K = analysis.controller_system(adapj, dt=0.1)      # a_t from (sd_{t+1}, s_t); state a_{t-1}
>>> K.poles().round(3), analysis.is_stable(K)
(array([-0.008+0.j]), True)
>>> P = analysis.implied_plant(adapj, dt=0.1)          # s_{t+1} = A0^-1 (a_t - A1 s_t - B0 a_{t-1})
>>> model = analysis.identify_arx(dataset)             # ARX by least squares; .ss, .tf, .fit_percent
>>> loop = analysis.closed_loop(adapj, model.ss)       # poles, step response, margins
>>> loop.stable, loop.poles.shape
(True, (3,))

The plant's own model, linearised at the steady state that holding an action
from rest reaches (``A = dF/dx``, ``B = dF/da``, ``C = dh/dx``), to set beside
what AdapJ's matrices imply:

>>> lin = analysis.linearise(PseudoRigidFinger(), [0.3])   # a Linearisation
>>> lin.system.state_labels, lin.system.input_labels, lin.system.output_labels
(['q', 'qdot'], ['a_h'], ['tip_x'])

Every system is a discrete-time ``control.StateSpace`` with the plant's
``dt`` and named signals: ``s[i]`` (mm), ``sd_next[i]`` (mm), ``a[i]``,
``a_prev[i]``; a linearisation has the model's own names. Conventions
follow :mod:`softctl` (``s[t]``, ``a[t]``, ``sd[t + 1]``).

AdapJ's law with ``state_order = ns`` and ``action_order = na`` is the
system with state ``x_t = [a_{t-1} .. a_{t-na}, s_{t-1} .. s_{t-ns+1}]``::

    a_t     = A0 sd_{t+1} + A1_1 s_t + sum_k A1_k s_{t-k+1} + sum_k B0_k a_{t-k}
    x_{t+1} = shift(x_t) with a_t and s_t entering.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import casadi as ca
import control as ct
import numpy as np

__all__ = ["controller_system", "implied_plant", "is_stable", "identify_arx", "ArxModel",
           "closed_loop", "ClosedLoop", "jacobian_distance", "parameter_trajectories",
           "adapj_function", "plant_function", "linearise", "Linearisation", "holding_action",
           "dc_gain"]


def _split(adapj_or_matrices):
    """(A0, A1 blocks, B0 blocks) from an AdapJ or a (A0, A1, B0) triple."""
    if hasattr(adapj_or_matrices, "matrices"):
        m = adapj_or_matrices.matrices()
        A0, A1, B0 = m["A0"], m["A1"], m["B0"]
    else:
        A0, A1, B0 = (np.atleast_2d(np.asarray(x, dtype=float)) for x in adapj_or_matrices)
    da, ds = A0.shape
    if A1.shape[0] != da or A1.shape[1] % ds or B0.shape[0] != da or B0.shape[1] % da:
        raise ValueError(f"A1 must be (da, ds k) and B0 (da, da k); got {A1.shape}, {B0.shape}")
    A1s = [A1[:, k * ds:(k + 1) * ds] for k in range(A1.shape[1] // ds)]
    B0s = [B0[:, k * da:(k + 1) * da] for k in range(B0.shape[1] // da)]
    return A0, A1s, B0s


def _names(prefix, n):
    return [f"{prefix}[{i}]" for i in range(n)]


def controller_system(adapj, dt: float) -> ct.StateSpace:
    """AdapJ's law as a discrete-time system: inputs ``[sd_next, s]``, output ``a``.

    Its poles are the eigenvalues of ``B0`` at the default orders; see the
    module docstring for higher orders.
    """
    A0, A1s, B0s = _split(adapj)
    da, ds = A0.shape
    na, ns = len(B0s), len(A1s)
    n = da * na + ds * (ns - 1)
    # output row: a_t = A0 sd + A1_1 s + [B0_1 .. B0_na, A1_2 .. A1_ns] x
    Cx = np.hstack(B0s + A1s[1:]) if n else np.zeros((da, 0))
    Du = np.hstack([A0, A1s[0]])
    A = np.zeros((n, n))
    B = np.zeros((n, 2 * ds))
    # the action history: a_t enters at the top, the rest shifts down
    A[:da, :] = Cx
    B[:da, :] = Du
    for k in range(1, na):
        A[k * da:(k + 1) * da, (k - 1) * da:k * da] = np.eye(da)
    # the state history: s_t enters first, the rest shifts down
    off = da * na
    if ns > 1:
        B[off:off + ds, ds:] = np.eye(ds)
        for k in range(1, ns - 1):
            A[off + k * ds: off + (k + 1) * ds, off + (k - 1) * ds: off + k * ds] = np.eye(ds)
    states = [f"a_prev{k + 1}[{i}]" for k in range(na) for i in range(da)] + \
             [f"s_prev{k + 1}[{i}]" for k in range(ns - 1) for i in range(ds)]
    return ct.ss(A, B, Cx, Du, dt, inputs=_names("sd_next", ds) + _names("s", ds),
                 outputs=_names("a", da), states=states, name="adapj")


def is_stable(system) -> bool:
    """All poles strictly inside the unit circle (discrete time)."""
    return is_stable_poles(system.poles())


def implied_plant(adapj, dt: float) -> ct.StateSpace:
    """The forward model AdapJ implies, ``s_{t+1} = A0^-1 (a_t - A1 s_t - B0 a_{t-1})``.

    An ARX system (:func:`arx_system`): state ``[s_t, a_{t-1}]`` (default
    orders; higher orders extend both histories), input ``a``, output ``s``. A singular ``A0`` raises
    ``numpy.linalg.LinAlgError``; a non-square one uses the pseudo-inverse,
    with a warning.
    """
    A0, A1s, B0s = _split(adapj)
    da, ds = A0.shape
    if da == ds:
        if abs(np.linalg.det(A0)) < 1e-12 * max(1.0, np.abs(A0).max()) ** ds:
            raise np.linalg.LinAlgError("A0 is singular: AdapJ implies no forward model")
        A0inv = np.linalg.inv(A0)
    else:
        warnings.warn(f"A0 is {da}x{ds}, not square: using its pseudo-inverse", stacklevel=2)
        A0inv = np.linalg.pinv(A0)
    # an ARX model: s_{t+1} = sum_i (-A0^-1 A1_i) s_{t-i+1} + A0^-1 a_t + sum_j (-A0^-1 B0_j) a_{t-j}
    Theta = [-A0inv @ A1 for A1 in A1s]
    Psi = [A0inv] + [-A0inv @ B0 for B0 in B0s]
    system = arx_system(Theta, Psi, dt)
    return ct.ss(system.A, system.B, system.C, system.D, dt, inputs=_names("a", da),
                 outputs=_names("s", ds), states=system.nstates, name="implied_plant")


@dataclass
class ArxModel:
    """``s_{t+1} = sum_i Th_i s_{t-i} + sum_j Ps_j a_{t-j}`` identified by least squares.

    Attributes
    ----------
    Theta : list of (ds, ds) arrays, Psi : list of (ds, da) arrays
    ss : control.StateSpace (input ``a``, output ``s``)
    tf : control.TransferFunction
    fit_percent : numpy.ndarray (ds,)
        On the held-out data, one-step-ahead: ``100 (1 - |s - s_hat| / |s - mean s|)``.
    """

    Theta: list
    Psi: list
    ss: ct.StateSpace
    tf: ct.TransferFunction
    fit_percent: np.ndarray


def _arx_regressors(s, a, ns, na):
    first = max(ns, na) - 1
    t = np.arange(first, a.shape[0])
    Phi = np.hstack([s[t - i] for i in range(ns)] + [a[t - j] for j in range(na)])
    return Phi, s[t + 1]


def identify_arx(dataset, *, state_order: int = 1, action_order: int = 2,
                 holdout: float = 0.3) -> ArxModel:
    """ARX by least squares on the first ``1 - holdout`` of ``dataset``; fit on the rest."""
    if not 0 < holdout < 1:
        raise ValueError("holdout must lie in (0, 1)")
    s, a, dt = dataset.s, dataset.a, dataset.dt
    ds, da = s.shape[1], a.shape[1]
    n_train = int(round((1 - holdout) * len(dataset)))
    Phi, Y = _arx_regressors(s[: n_train + 1], a[:n_train], state_order, action_order)
    W = np.linalg.lstsq(Phi, Y, rcond=None)[0]
    Theta = [W[i * ds:(i + 1) * ds].T for i in range(state_order)]
    Psi = [W[state_order * ds + j * da: state_order * ds + (j + 1) * da].T for j in range(action_order)]
    Phi_v, Y_v = _arx_regressors(s[n_train:], a[n_train:], state_order, action_order)
    err = np.linalg.norm(Y_v - Phi_v @ W, axis=0)
    spread = np.linalg.norm(Y_v - Y_v.mean(axis=0), axis=0)
    fit = 100 * (1 - err / np.where(spread > 0, spread, np.inf))
    system = arx_system(Theta, Psi, dt)
    return ArxModel(Theta, Psi, system, ct.ss2tf(system), fit)


def arx_system(Theta, Psi, dt) -> ct.StateSpace:
    """The ARX model as a state-space system, state ``[s_t .. s_{t-ns+1}, a_{t-1} .. a_{t-na+1}]``."""
    ds, da = Psi[0].shape
    ns, na = len(Theta), len(Psi)
    n = ds * ns + da * (na - 1)
    A = np.zeros((n, n))
    B = np.zeros((n, da))
    A[:ds, :ds * ns] = np.hstack(Theta)
    if na > 1:
        A[:ds, ds * ns:] = np.hstack(Psi[1:])
    B[:ds] = Psi[0]
    for k in range(1, ns):
        A[k * ds:(k + 1) * ds, (k - 1) * ds:k * ds] = np.eye(ds)
    off = ds * ns
    if na > 1:
        B[off:off + da] = np.eye(da)
        for k in range(1, na - 1):
            A[off + k * da: off + (k + 1) * da, off + (k - 1) * da: off + k * da] = np.eye(da)
    # y_t = s_t: the first block, delayed by the one-step map above
    C = np.zeros((ds, n))
    C[:, :ds] = np.eye(ds)
    return ct.ss(A, B, C, np.zeros((ds, da)), dt, inputs=_names("a", da), outputs=_names("s", ds),
                 states=n, name="arx")


@dataclass
class ClosedLoop:
    """AdapJ in feedback with a plant model: reference ``sd_next`` -> measurement ``s``."""

    system: ct.StateSpace
    poles: np.ndarray
    stable: bool
    step: object               # control.TimeResponseData
    step_info: dict | list
    loop: ct.StateSpace         # the loop broken at the plant input, negative feedback
    sensitivity: ct.StateSpace
    margins: dict | None        # SISO: gain margin, phase margin (deg), crossovers (rad/s)


def closed_loop(adapj, plant: ct.StateSpace, steps: int = 60) -> ClosedLoop:
    """Close the loop of AdapJ (``controller_system``) around ``plant`` (input ``a``, output ``s``).

    ``sd_next`` drives the controller at step t and ``s_{t+1}`` answers, so
    the closed loop from ``sd_next`` to ``s`` has one step of delay; a
    deadbeat pair (plant = AdapJ's implied model) gives ``s_{t+1} = sd_{t+1}``.
    """
    dt = plant.dt
    K = controller_system(adapj, dt)
    ds, da = plant.noutputs, plant.ninputs
    if (da, ds) != (K.noutputs, K.ninputs // 2):
        raise ValueError(f"the plant is {da} in, {ds} out; the controller is {K.noutputs} out, "
                         f"{K.ninputs // 2} measurements")
    plant = ct.ss(plant.A, plant.B, plant.C, plant.D, dt, inputs=_names("a", da),
                  outputs=_names("s", ds), name="plant")
    system = ct.interconnect([K, plant], inplist=_names("sd_next", ds), outlist=_names("s", ds),
                             name="closed_loop")
    system = ct.ss(system.A, system.B, system.C, system.D, dt, inputs=_names("sd_next", ds),
                   outputs=_names("s", ds))
    poles = system.poles()
    # the loop at the plant input: a = K_sd sd + K_s s; with negative feedback L = -K_s P
    K_s = ct.ss(K.A, K.B[:, ds:], K.C, K.D[:, ds:], dt)
    loop = ct.ss(-K_s * ct.ss(plant.A, plant.B, plant.C, plant.D, dt))
    identity = ct.ss([], [], [], np.eye(loop.ninputs), dt)
    sensitivity = ct.feedback(identity, loop)
    margins = None
    if loop.ninputs == loop.noutputs == 1:
        gm, pm, _, wcg, wcp, _ = ct.stability_margins(loop)
        margins = {"gain_margin": float(gm), "phase_margin_deg": float(pm),
                   "phase_crossover_rad_s": float(wcg), "gain_crossover_rad_s": float(wcp)}
    T = np.arange(steps + 1) * dt
    step = ct.step_response(system, T)
    info = _step_info(system, T) if is_stable_poles(poles) else {}
    return ClosedLoop(system, poles, is_stable_poles(poles), step, info, loop, sensitivity, margins)


def _step_info(system, T):
    """``control.step_info`` per channel: a dict for SISO, else a list of lists.

    A channel whose step settles at (numerically) zero, such as an
    off-diagonal one of a decoupled loop, has no rise time: ``None`` there
    (python-control 0.10 raises on it). So is a stable channel too slow to
    reach 90 % of its final value within ``T`` (a pole at 0.999 over 10
    steps; python-control 0.10 raises IndexError): ``None``, not a crash of
    the whole analysis (seen on a live rig run's identified loop).
    """
    def one(i, j):
        sub = ct.ss(system.A, system.B[:, j:j + 1], system.C[i:i + 1], system.D[i:i + 1, j:j + 1],
                    system.dt)
        if abs(ct.dcgain(sub)) < 1e-9:
            return None
        try:
            return ct.step_info(sub, T)
        except IndexError:          # no sample past the rise threshold within T
            return None

    if system.ninputs == system.noutputs == 1:
        return one(0, 0)
    return [[one(i, j) for j in range(system.ninputs)] for i in range(system.noutputs)]


def is_stable_poles(poles) -> bool:
    return bool(np.all(np.abs(poles) < 1)) if np.size(poles) else True


def jacobian_distance(adapj) -> tuple[float, dict]:
    """Frobenius distance of ``(A0, A1, B0)`` from the Jacobian manifold, and its nearest point.

    The manifold (eq. 2.4) is ``A0 = -A1 = M``, ``B0 = I`` (M = J^-1). The
    nearest point has ``M = (A0 - A1) / 2``, so the distance is
    ``sqrt(|A0 + A1|^2 / 2 + |B0 - I|^2)``. Returns the distance and
    ``{"A0", "A1", "B0", "J"}`` of the nearest Jacobian controller (``J`` is
    ``M^-1``, or its pseudo-inverse).
    """
    A0, A1s, B0s = _split(adapj)
    if len(A1s) > 1 or len(B0s) > 1:
        raise ValueError("the Jacobian manifold is defined for orders (1, 1)")
    A1, B0 = A1s[0], B0s[0]
    M = (A0 - A1) / 2
    distance = float(np.sqrt(np.sum((A0 + A1) ** 2) / 2 + np.sum((B0 - np.eye(B0.shape[0])) ** 2)))
    J = np.linalg.pinv(M)
    return distance, {"A0": M, "A1": -M, "B0": np.eye(B0.shape[0]), "J": J}


def parameter_trajectories(result, state_order: int = 1, action_order: int = 1) -> dict:
    """``A0``, ``A1``, ``B0`` over a run, from ``result.parameters``: arrays (T + 1, da, ...)."""
    if result.parameters is None:
        raise ValueError("this run recorded no controller parameters")
    ds, da = result.s.shape[1], result.a.shape[1]
    orders = result.info.get("orders", [state_order, action_order])
    ns, na = orders
    p = ds * (1 + ns) + da * na
    W = result.parameters.reshape(-1, p, da)
    return {"A0": np.transpose(W[:, :ds], (0, 2, 1)),
            "A1": np.transpose(W[:, ds:ds * (1 + ns)], (0, 2, 1)),
            "B0": np.transpose(W[:, ds * (1 + ns):], (0, 2, 1)),
            "time": result.time}


def adapj_function(adapj) -> ca.Function:
    """AdapJ's law as a ``casadi.Function(sd_next, s_hist, a_hist) -> a``, matrices baked in.

    ``s_hist`` is ``[s_t, .., s_{t-ns+1}]`` and ``a_hist`` ``[a_{t-1}, .., a_{t-na}]``,
    stacked; clipped to [-1, 1]. It can be saved (``f.save(path)``) and
    code-generated (``f.generate("adapj.c")``) for embedding.
    """
    A0, A1s, B0s = _split(adapj)
    da, ds = A0.shape
    sd = ca.SX.sym("sd_next", ds)
    s_hist = ca.SX.sym("s_hist", ds * len(A1s))
    a_hist = ca.SX.sym("a_hist", da * len(B0s))
    a = ca.DM(A0) @ sd + ca.DM(np.hstack(A1s)) @ s_hist + ca.DM(np.hstack(B0s)) @ a_hist
    return ca.Function("adapj", [sd, s_hist, a_hist], [ca.fmin(ca.fmax(a, -1), 1)],
                       ["sd_next", "s_hist", "a_hist"], ["a"])


def plant_function(plant) -> ca.Function:
    """A simulated plant's discretised dynamics, ``casadi.Function(x, a, p, dt) -> [x_next; s_next]``,
    with the same Radau step the plant itself runs (savable, code-generatable)."""
    from softctl.models.plant import _cached_step
    return _cached_step(plant.model, "radau", jit=False)


# -- the plant's own model, linearised -----------------------------------------------------------

@dataclass(frozen=True)
class Linearisation:
    """A model linearised at an operating point: ``dx+ = A dx + B da``, ``ds = C dx``.

    Deviations from the operating point: ``x = x_op + dx``, ``a = a_op + da``,
    ``s = s_op + ds``.

    Attributes
    ----------
    system : control.StateSpace
        Discrete time, ``system.dt`` the period (s); ``A = dF/dx`` (nx, nx), ``B = dF/da``
        (nx, da), ``C = dh/dx`` (ds, nx) in mm per unit of each state, ``D = 0``. States,
        inputs and outputs are named by the model (``state_names``, ``action_names``,
        ``output_names``).
    x_op : numpy.ndarray, (nx,)
        The state, in the model's units.
    a_op : numpy.ndarray, (da,)
        The action, in ``[-1, 1]``.
    s_op : numpy.ndarray, (ds,)
        The output ``h(x_op)``, mm.
    hold_steps : int
        Periods of holding ``a_op`` from rest it took to reach ``x_op`` (0: ``x_op`` was given).
    """

    system: ct.StateSpace
    x_op: np.ndarray
    a_op: np.ndarray
    s_op: np.ndarray
    hold_steps: int

    @property
    def dc_gain(self) -> np.ndarray:
        """The steady-state gain ``ds / da``, (ds, da), mm per unit action (:func:`dc_gain`)."""
        return dc_gain(self.system)


def dc_gain(system, unit_tol: float = 1e-8) -> np.ndarray:
    """The steady-state gain of a state-space system, (noutputs, ninputs).

    ``C (I - A)^-1 B + D`` in discrete time, ``D - C A^-1 B`` in continuous time, except
    for modes at rest (a pole at 1, or at 0 in continuous time: a singular value of
    ``I - A``, or ``A``, below ``unit_tol`` of the largest). A model with hysteresis has
    them: the rest state a hold reaches depends on the path, a continuum of steady
    states. The input does not move such a mode, so the transfer function has no pole
    there and its gain is finite: this returns it, the limit at ``z = 1`` (``s = 0``),
    which ``control.dcgain`` does not (it inverts the near-singular matrix as it is). A
    mode at rest that the input does move is an integrator: the gain is ``inf``.

    >>> import control as ct
    >>> hysteretic = ct.ss([[0.5, 0.0], [0.0, 1.0]], [[1.0], [0.0]], [[1.0, 1.0]], 0, 0.1)
    >>> float(dc_gain(hysteretic)[0, 0])                          # 1 / (1 - 0.5); the mode at 1 left out
    2.0
    """
    A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in
                  (system.A, system.B, system.C, system.D))
    n = system.nstates
    if n == 0:
        return D.copy()
    M = np.eye(n) - A if system.isdtime() else -A
    U, singular, _ = np.linalg.svd(M)
    at_rest = singular <= unit_tol * max(1.0, singular[0])
    if not at_rest.any():
        return C @ np.linalg.solve(M, B) + D
    W = U[:, at_rest]                 # left null vectors of M: w^T (x+ - x) does not change
    if np.abs(W.T @ B).max() > 1e-6 * max(np.abs(B).max(), np.finfo(float).tiny):
        return np.full(D.shape, np.inf)
    # the steady state of the other modes: M x = B with x free of the modes at rest (W^T x = 0)
    stacked = np.vstack([M, W.T])
    X = np.linalg.lstsq(stacked, np.vstack([B, np.zeros((W.shape[1], B.shape[1]))]), rcond=None)[0]
    return C @ X + D


def _discrete_model(plant, dt):
    """``(DiscreteModel, params)`` of a simulated plant (its model and current parameters) or of
    a ``(DiscreteModel, params)`` pair, over ``dt`` (s; default: its own period)."""
    from softctl.models.plant import DiscreteModel

    if isinstance(plant, tuple) and len(plant) == 2 and isinstance(plant[0], DiscreteModel):
        model, params = plant
        if dt is not None and dt != model.dt:
            model = model.model.discrete(dt, model.method)
    elif hasattr(plant, "discrete") and hasattr(plant, "param_vector"):
        model, params = plant.discrete(dt), plant.param_vector
    else:
        raise TypeError(f"expected a simulated plant (with discrete() and param_vector) or a "
                        f"(DiscreteModel, params) pair, got {type(plant).__name__}")
    params = np.asarray(params, dtype=float).ravel()
    if params.shape != (model.n_params,) or not np.isfinite(params).all():
        raise ValueError(f"params must be {model.n_params} finite numbers, got {params}")
    return model, params


def _action(a, na: int, what: str = "a_op") -> np.ndarray:
    from softctl._checks import as_vector

    a = as_vector(a, na, what)
    if not np.isfinite(a).all():
        raise ValueError(f"{what} must be finite, got {a}")
    if np.abs(a).max() > 1.0:
        raise ValueError(f"{what} must lie in [-1, 1], got {a}")
    return a


def _hold_from_rest(model, params, a, tol: float, max_steps: int) -> tuple[np.ndarray, int]:
    """Hold ``a`` from ``model.model.x0`` with the model's own step until no state changes by more
    than ``tol (1 + |x_i|)`` over a period: ``(x_ss, steps)``; RuntimeError if it does not."""
    x = np.array(model.model.x0, dtype=float)
    change = np.inf
    for step in range(1, max_steps + 1):
        x_next = model.F(x, a, params).full().ravel()
        if not np.isfinite(x_next).all():
            raise RuntimeError(f"holding a = {a} from rest: the state became non-finite after {step} steps")
        change = np.max(np.abs(x_next - x) / (1.0 + np.abs(x)))
        x = x_next
        if change <= tol:
            return x, step
    raise RuntimeError(f"holding a = {a} from rest reached no steady state in {max_steps} steps of "
                       f"{model.dt:g} s (the last step still changed a state by {change:.3g} of it): "
                       "give x_op, or a larger max_steps")


def linearise(plant, a_op, *, dt: float | None = None, x_op=None, tol: float = 1e-10,
              max_steps: int = 10_000) -> Linearisation:
    """The plant's own model linearised at the steady state that holding ``a_op`` reaches.

    The steady state is that of the model's step ``F`` (the simulator's own, see
    :class:`softctl.models.plant.DiscreteModel`) holding ``a_op`` from the rest state
    ``model.x0`` until no state changes by more than ``tol (1 + |x_i|)`` over a period.
    From rest is part of the definition: with hysteresis (the pneumatic manipulator's
    Bouc-Wen elements) where a hold ends depends on the path, and the linearisation has a
    pole at 1 per such state (:func:`dc_gain` leaves them out). ``x_op`` replaces the hold
    (it is not checked to be a steady state). At a kink of the model (``max(0, a)`` of the
    antagonistic units at ``a = 0``) the Jacobian is CasADi's, the mean of the two sides'.

    Parameters
    ----------
    plant : SimulatedPlant or tuple
        A simulated plant, or a pair ``(DiscreteModel, params)``.
        A simulated plant (its model and current :attr:`param_vector`), or a discrete model
        and its parameter vector (np,).
    a_op : array_like, (da,)
        The held action, in ``[-1, 1]``.
    dt : float, optional
        The period, s (default: the plant's or the model's).
    x_op : array_like, (nx,), optional
        The operating state, instead of the hold from rest.
    tol : float
        Relative change per period at which the hold has arrived.
    max_steps : int
        Periods of holding before giving up (RuntimeError).

    Returns
    -------
    Linearisation
        ``system`` (discrete, named signals), ``x_op``, ``a_op``, ``s_op`` (mm), ``hold_steps``.

    Raises
    ------
    ValueError
        ``a_op`` or ``x_op`` of the wrong shape, not finite, or ``|a_op| > 1``.
    RuntimeError
        The hold reaches no steady state within ``max_steps``.

    >>> from softctl.models import PseudoRigidFinger
    >>> lin = linearise(PseudoRigidFinger(), [0.3])
    >>> lin.s_op.round(2), lin.hold_steps                     # mm; periods of 0.1 s from rest
    (array([49.26]), 94)
    >>> lin.system.poles().real.round(4)       # bending, d / k = 0.5 s: ~e^-0.2; inertia, damped by Radau
    array([0.8187, 0.0015])
    >>> lin.dc_gain.round(2)                                   # mm per unit action
    array([[157.23]])
    """
    model, params = _discrete_model(plant, dt)
    a_op = _action(a_op, model.na)
    if x_op is None:
        x_op, steps = _hold_from_rest(model, params, a_op, tol, max_steps)
    else:
        from softctl._checks import as_vector

        x_op, steps = np.array(as_vector(x_op, model.nx, "x_op")), 0
        if not np.isfinite(x_op).all():
            raise ValueError(f"x_op must be finite, got {x_op}")
    x, a, p = ca.MX.sym("x", model.nx), ca.MX.sym("a", model.na), ca.MX.sym("p", model.n_params)
    # dF/dx and dF/da through the collocation's rootfinder (implicit function theorem)
    x_next, s = model.F(x, a, p), model.h(x, p)
    jacobians = ca.Function("jacobians", [x, a, p],
                            [ca.jacobian(x_next, x), ca.jacobian(x_next, a), ca.jacobian(s, x), s])
    A, B, C, s_op = (m.full() for m in jacobians(x_op, a_op, params))
    names = model.model
    system = ct.ss(A, B, C, np.zeros((model.ny, model.na)), model.dt, states=list(names.state_names),
                   inputs=list(names.action_names), outputs=list(names.output_names), name="linearisation")
    return Linearisation(system, x_op, a_op.copy(), s_op.ravel(), steps)


def holding_action(plant, s_target, *, dt: float | None = None, tol_mm: float = 1e-4,
                   tol: float = 1e-10, max_steps: int = 10_000) -> np.ndarray:
    """The action whose hold from rest ends at ``s_target``: ``h(x_ss(a)) = s_target``.

    ``x_ss(a)`` is :func:`linearise`'s steady state; the root is found by bounded least
    squares on ``a`` in ``[-1, 1]^da`` (SciPy's ``least_squares``, central differences of
    1e-4), started from the rest linearisation's inverse gain.

    Parameters
    ----------
    plant : SimulatedPlant or tuple
        A simulated plant, or a pair ``(DiscreteModel, params)``.
    s_target : array_like, (ds,)
        The output to hold, mm.
    tol_mm : float
        How close the hold must end to ``s_target``, mm.

    Returns
    -------
    numpy.ndarray, (da,)

    Raises
    ------
    ValueError
        ``s_target`` of the wrong shape or not finite, or out of reach: no action in
        ``[-1, 1]^da`` holds it (the message gives the nearest steady state).

    >>> from softctl.models import PseudoRigidFinger
    >>> holding_action(PseudoRigidFinger(), [78.0]).round(4)   # mm -> a_h
    array([0.4925])
    """
    from scipy.optimize import least_squares

    from softctl._checks import as_vector

    model, params = _discrete_model(plant, dt)
    target = np.array(as_vector(s_target, model.ny, "s_target"))
    if not np.isfinite(target).all():
        raise ValueError(f"s_target must be finite, got {target}")

    def steady_output(a):
        x, _ = _hold_from_rest(model, params, np.clip(a, -1.0, 1.0), tol, max_steps)
        return model.h(x, params).full().ravel()

    rest = linearise((model, params), np.zeros(model.na), tol=tol, max_steps=max_steps)
    gain = rest.dc_gain
    start = np.zeros(model.na)
    if np.isfinite(gain).all():
        start = np.clip(np.linalg.pinv(gain) @ (target - rest.s_op), -1.0, 1.0)
    found = least_squares(lambda a: steady_output(a) - target, start, bounds=(-1.0, 1.0),
                          method="trf", jac="3-point", diff_step=1e-4, x_scale=1.0,
                          xtol=1e-12, ftol=1e-12, gtol=1e-12)
    miss = np.abs(found.fun).max()
    if miss > tol_mm:
        reached = found.fun + target
        raise ValueError(f"s_target {target} mm is out of reach: the nearest steady state held from rest "
                         f"is {reached.round(3)} mm, at a = {found.x.round(4)}")
    return found.x
