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

Every system is a discrete-time ``control.StateSpace`` with the plant's
``dt`` and named signals: ``s[i]`` (mm), ``sd_next[i]`` (mm), ``a[i]``,
``a_prev[i]``. Conventions follow :mod:`softctl` (``s[t]``, ``a[t]``,
``sd[t + 1]``).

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
           "adapj_function", "plant_function"]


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
    (python-control 0.10 raises on it).
    """
    def one(i, j):
        sub = ct.ss(system.A, system.B[:, j:j + 1], system.C[i:i + 1], system.D[i:i + 1, j:j + 1],
                    system.dt)
        if abs(ct.dcgain(sub)) < 1e-9:
            return None
        return ct.step_info(sub, T)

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
