"""Online linear regression with trust-region clipping (paper eq. 2.11-2.12).

The model is ``y = W^T phi`` with weights ``W`` of shape ``(p, m)``, a
regressor ``phi`` (p,) and a target ``y`` (m,). Each :meth:`update` takes one
new sample, proposes a step ``dW`` by the chosen rule and applies it inside a
trust region (eq. 2.11): a step whose Frobenius norm exceeds
``trust_radius`` is scaled back to that length.

>>> reg = OnlineLinearRegression(np.zeros((3, 1)), rule="lm", trust_radius=0.1)
>>> reg.update(np.array([1.0, 0.0, 2.0]), np.array([0.5]))    # the applied step's length
0.1

Rules (``rule=``):

``"lm"``  Levenberg-Marquardt: the damped Gauss-Newton step on the last
    ``window`` samples, ``dW = rho (Phi^T Phi + lambda I)^-1 Phi^T R`` with
    ``R = Y - Phi W`` the residuals. With ``window=1`` this is eq. 2.12
    (``dW = rho (phi phi^T)^-1 phi E``) made solvable: ``phi phi^T`` has rank
    one, and the damping ``lambda`` restores an inverse. By Sherman-Morrison
    that step is ``rho phi e^T / (lambda + |phi|^2)`` exactly.
``"nlms"``  normalised gradient (normalised LMS): the gradient of the window's
    squared error divided by its energy, ``dW = mu Phi^T R / (eps + |Phi|_F^2)``.
    Over one sample it coincides with ``"lm"`` (``mu = rho``, ``eps = lambda``);
    over a window they differ: LM whitens the directions, NLMS does not.
``"rls"``  recursive least squares with forgetting factor ``forgetting``:
    ``k = P phi / (f + phi^T P phi)``, ``dW = k e^T``, ``P <- (P - k phi^T P) / f``.
    The covariance is not inflated by ``1/f`` once its trace passes
    ``max_covariance_trace`` (anti-windup while the data are not exciting).

A sample with a non-finite ``phi`` or ``y``, or one whose step is not finite
(a finite but huge sample that overflows), is skipped: ``update`` returns 0
and ``W`` (and ``P``, and the window) are left exactly as they were.

The LM step over a full window is one compiled CasADi function (``compiled=True``, the
default; :func:`softctl._jit.jit`, with its fallback): the residuals, the normal equations,
their solve, the step's length, the trust region and the new weights in one call, where numpy
takes one call for each. A window whose normal
equations it cannot solve to a finite step, or a sample that may overflow them, goes to the
numpy path, which decides as it always has.
"""

from __future__ import annotations

import functools
import math

import casadi as ca
import numpy as np
from scipy.linalg.blas import dger
from scipy.linalg.lapack import dposv

from .._buffers import bind
from .._jit import NATIVE, jit

__all__ = ["OnlineLinearRegression", "UPDATE_RULES"]

UPDATE_RULES = ("lm", "rls", "nlms")


class OnlineLinearRegression:
    """Online least squares for ``y = W^T phi`` with a trust region (eq. 2.11).

    Parameters
    ----------
    weights : array, shape (p, m)
        Initial ``W`` (for AdapJ, the batch fit of eq. 2.10).
    rule : {"lm", "rls", "nlms"}
        Update rule; see the module docstring.
    trust_radius : float
        Largest Frobenius norm of one step, the paper's ``dw_max`` (> 0; ``inf``
        turns the trust region off).
    step_size : float
        ``rho`` (LM) or ``mu`` (NLMS), in (0, 2).
    damping : float
        LM's ``lambda`` and NLMS's ``eps``, in the units of ``|phi|^2`` (> 0).
    window : int
        Samples the LM / NLMS step looks at (>= 1).
    forgetting : float
        RLS forgetting factor in (0, 1].
    covariance : float
        RLS initial covariance ``P = covariance * I``, in units of ``1/|phi|^2``.
    max_covariance_trace : float
        RLS anti-windup bound on ``trace(P)``.
    compiled : bool
        LM over a full window (``window > 1``) by the compiled step (see the module
        docstring); False keeps every step in numpy.
    """

    def __init__(self, weights, *, rule: str = "lm", trust_radius: float = 0.05,
                 step_size: float = 1.0, damping: float = 1.0, window: int = 1,
                 forgetting: float = 0.99, covariance: float = 1e-3,
                 max_covariance_trace: float = 1.0, compiled: bool = True):
        W = np.array(weights, dtype=float)
        if W.ndim != 2 or not np.isfinite(W).all():
            raise ValueError(f"weights must be a finite (p, m) array, got shape {W.shape}")
        if rule not in UPDATE_RULES:
            raise ValueError(f"rule must be one of {UPDATE_RULES}, got {rule!r}")
        if not trust_radius > 0:
            raise ValueError(f"trust_radius must be > 0, got {trust_radius}")
        if not 0 < step_size < 2:
            raise ValueError(f"step_size must lie in (0, 2), got {step_size}")
        if not damping > 0:
            raise ValueError(f"damping must be > 0, got {damping}")
        if int(window) != window or window < 1:
            raise ValueError(f"window must be an integer >= 1, got {window}")
        if not 0 < forgetting <= 1:
            raise ValueError(f"forgetting must lie in (0, 1], got {forgetting}")
        if not (covariance > 0 and max_covariance_trace > 0):
            raise ValueError("covariance and max_covariance_trace must be > 0")
        # Fortran order: the rank-one steps are BLAS dger updates in place
        # (0.6 us; numpy's outer product and add take 2.4 us).
        self._W = np.asfortranarray(W)
        self.rule = rule
        self.trust_radius = float(trust_radius)
        self.step_size = float(step_size)
        self.damping = float(damping)
        self.window = int(window)
        self.forgetting = float(forgetting)
        self.covariance = float(covariance)
        self.max_covariance_trace = float(max_covariance_trace)
        p, m = W.shape
        self._P = np.eye(p) * self.covariance
        self._Phi = np.zeros((self.window, p))   # ring buffer of regressors
        self._damping_eye = self.damping * np.eye(p)
        self._Y = np.zeros((self.window, m))     # and of targets
        self._filled = 0
        self._lm_step = _LMWindowStep.make(self._Phi, self._Y, self.damping) \
            if compiled and rule == "lm" and self.window > 1 else None
        self.n_updates = 0
        self.n_clipped = 0
        self.n_skipped = 0

    @property
    def weights(self) -> np.ndarray:
        """Current ``W``, shape (p, m); a copy."""
        return self._W.copy()

    @property
    def covariance_matrix(self) -> np.ndarray:
        """RLS's ``P``, shape (p, p); a copy."""
        return self._P.copy()

    def predict(self, phi) -> np.ndarray:
        """``W^T phi``, shape (m,)."""
        return (phi if type(phi) is np.ndarray else np.asarray(phi, dtype=float)) @ self._W

    def update(self, phi: np.ndarray, y: np.ndarray) -> float:
        """Learn from one sample; return the length of the step taken (0 if skipped).

        ``phi`` (p,) and ``y`` (m,) are float arrays; no copy is kept of them.
        """
        if self.window > 1 and self.rule != "rls":
            return self._window_step(phi, y)
        e = y - phi @ self._W                     # the prediction error E of eq. 2.12
        if self.rule == "rls":
            Pphi = self._P @ phi
            k = Pphi / (self.forgetting + phi @ Pphi)
            length = math.sqrt((k @ k) * (e @ e))
            if not math.isfinite(length):
                return self._skip()
            self._P -= np.outer(k, Pphi)
            if np.trace(self._P) < self.max_covariance_trace:
                self._P /= self.forgetting
            return self._apply(k, e, length)
        # eq. 2.12 damped, in closed form: rho phi e^T / (lambda + |phi|^2)
        # (LM and NLMS coincide over one sample).
        pp = phi @ phi
        gain = self.step_size / (self.damping + pp)
        length = gain * math.sqrt(pp * (e @ e))
        if not math.isfinite(length):
            return self._skip()
        return self._apply(phi, e, length, gain)

    def _skip(self) -> float:
        self.n_skipped += 1
        return 0.0

    @property
    def fusable(self) -> bool:
        """Whether :meth:`update` is a one-sample step (``rls``, or ``lm`` or ``nlms`` with
        ``window=1``), the steps :class:`softctl.controllers.AdapJ`'s compiled path computes
        itself."""
        return self.window == 1 or self.rule == "rls"

    def _adopt(self, W: np.ndarray, length: float, clipped: bool, P: np.ndarray | None = None) -> float:
        """Take a step computed elsewhere by this rule (AdapJ's compiled path): ``W`` (p, m),
        Fortran order, becomes the weights and, for RLS, ``P`` (p, p) the covariance (the arrays
        themselves, not copies; the caller does not write them while they are); ``length`` is
        the step's, NaN for a skipped sample (then nothing is taken). The counters move as
        :meth:`update`'s would."""
        if not math.isfinite(length):
            return self._skip()
        self._W = W
        if P is not None:
            self._P = P
        self.n_clipped += bool(clipped)
        self.n_updates += 1
        return length

    def _window_step(self, phi, y) -> float:
        """The LM / NLMS step over the window with the new sample in it. The sample enters the
        window only if the step is finite: a huge (finite) sample that overflows the normal
        equations is skipped and leaves no trace."""
        norm = math.hypot(*phi.tolist(), *y.tolist())      # Python floats: no warnings; 0.6 us
        energy = norm * norm                                # inf where it overflows, as a sum would
        if not math.isfinite(energy):
            return self._skip()
        i = self.n_updates % self.window
        old_phi, old_y = self._Phi[i].copy(), self._Y[i].copy()
        self._Phi[i] = phi
        self._Y[i] = y
        filled = min(self._filled + 1, self.window)
        taken = None
        if self._lm_step is not None and filled == self.window and energy < 1e100:
            taken = self._lm_step(self._W, self.step_size, self.trust_radius)
        if taken is None:                          # numpy's path decides
            taken = self._numpy_window_step(filled, energy)
        if taken is None:
            self._Phi[i], self._Y[i] = old_phi, old_y
            return self._skip()
        self._W, length, clipped = taken
        self._filled = filled
        self.n_clipped += clipped
        self.n_updates += 1
        return self.trust_radius if clipped else length

    def _numpy_window_step(self, filled: int, energy: float):
        """``(W_new, length, clipped)`` as :class:`_LMWindowStep` gives it, in numpy (``W`` moved
        in place), or None where the step is not finite."""
        if energy < 1e100:
            step = self._window_proposal(filled)
        else:                      # a sample that may overflow the normal equations: numpy's
            with np.errstate(over="ignore", invalid="ignore"):
                step = self._window_proposal(filled)
        length = math.nan if step is None else math.sqrt(np.vdot(step, step))   # |step|_F; 0.8 us
        if not math.isfinite(length):
            return None
        clipped = length > self.trust_radius
        if clipped:
            step *= self.trust_radius / length
        self._W += step
        return self._W, length, clipped

    def _window_proposal(self, filled: int):
        """The rule's step over the first ``filled`` window rows, in numpy, or None if it cannot
        be solved."""
        Phi, Y = (self._Phi, self._Y) if filled == self.window else (self._Phi[:filled], self._Y[:filled])
        R = Y - Phi @ self._W
        if self.rule == "nlms":
            return self.step_size * (Phi.T @ R) / (self.damping + np.sum(Phi * Phi))
        H = Phi.T @ Phi
        H += self._damping_eye                             # + lambda I (0.6 us; H.flat[::p+1] 1.8)
        G = Phi.T @ R
        # Cholesky through LAPACK's dposv (~2 us at these sizes, np.linalg.solve ~15 us); a
        # matrix that is not positive definite (no damping, a rank-deficient window) goes to
        # the general solver, which refuses a singular one
        _, step, info = dposv(H, G, lower=0, overwrite_a=1, overwrite_b=0)
        if info == 0:
            return step if self.step_size == 1.0 else self.step_size * step     # x * 1.0 is x
        try:
            return self.step_size * np.linalg.solve(Phi.T @ Phi + self.damping * np.eye(H.shape[0]), G)
        except (np.linalg.LinAlgError, ValueError):
            return None

    def _apply(self, u: np.ndarray, v: np.ndarray, length: float, scale: float = 1.0) -> float:
        """``W += scale u v^T`` scaled into the trust region (eq. 2.11); ``length = |scale u v^T|_F``."""
        if length > self.trust_radius:
            scale *= self.trust_radius / length
            length = self.trust_radius
            self.n_clipped += 1
        self._W = dger(scale, u, v, a=self._W, overwrite_a=True)
        self.n_updates += 1
        return length


@functools.lru_cache(maxsize=None)
def _lm_window_function(w: int, p: int, m: int) -> ca.Function | None:
    """LM's step over a full window of ``w`` samples, ``dW = rho (Phi^T Phi + lambda I)^-1
    Phi^T (Y - Phi W)``, in the trust region (eq. 2.11), compiled once per process per shape.
    Inputs: ``Phi^T`` (p, w) and ``Y^T`` (m, w) (the ring buffers' C-order memory as CasADi
    reads it), ``W`` (p, m), and ``[lambda, rho, trust_radius]``; outputs ``W + c dW`` (p, m),
    ``c = min(1, trust_radius / |dW|_F)``, and ``[|dW|_F, clipped]`` (``clipped`` 1 where
    ``c < 1``). At MPC's 2-D size (w 50, p 8, m 2) numpy took about 7 us over its five calls
    for the step alone, this 2.9 us (compiled in 0.15 s; as one unrolled SX expression with
    its own Cholesky, 3.0 us compiled in 1.2 s); the length, the clipping and the new weights
    in it save 3 us of numpy calls more. The solve is CasADi's LDL^T factorisation (``ldl``,
    which generates C): a singular ``H`` gives a length that is not finite, and numpy's path
    then takes the sample. None where it cannot be compiled: CasADi's virtual machine would
    be slower than numpy."""
    PhiT, YT = ca.MX.sym("PhiT", p, w), ca.MX.sym("YT", m, w)
    W, par = ca.MX.sym("W", p, m), ca.MX.sym("par", 3)
    R = YT.T - PhiT.T @ W
    H = PhiT @ PhiT.T + par[0] * ca.MX.eye(p)
    step = par[1] * ca.solve(H, PhiT @ R, "ldl")
    length = ca.sqrt(ca.sumsqr(step))
    clipped = length > par[2]
    # numpy's path: step *= radius / length, then W += step (the same operations, in that order)
    W_new = W + ca.if_else(clipped, step * (par[2] / length), step)
    f = ca.Function("lm_window", [PhiT, YT, W, par], [W_new, ca.vertcat(length, clipped)])
    # NATIVE: the same numbers as -O2 (with FMA contraction MPC's finger MAE moved by 2e-5 of
    # itself, its closed loop amplifying the ulps)
    compiled = jit(f, NATIVE,
                   "the LM window step", stacklevel=6, instead="stays in numpy (slower)")
    return compiled if compiled is not f else None


class _LMWindowStep:
    """:func:`_lm_window_function` bound to a regression's ring buffers ``Phi`` (w, p) and
    ``Y`` (w, m), C order (their own memory, read at each call), and to buffers of its own for
    ``W`` (copied in: the regression may replace its array), ``[lambda, rho, trust_radius]``,
    the new weights (two arrays, written in turn) and ``[length, clipped]``."""

    @classmethod
    def make(cls, Phi: np.ndarray, Y: np.ndarray, damping: float) -> _LMWindowStep | None:
        """The step over these buffers, or None where it could not be compiled."""
        (w, p), m = Phi.shape, Y.shape[1]
        f = _lm_window_function(w, p, m)
        return None if f is None else cls(Phi, Y, damping, f)

    def __init__(self, Phi: np.ndarray, Y: np.ndarray, damping: float, f: ca.Function):
        p, m = Phi.shape[1], Y.shape[1]
        self.W = np.zeros((p, m), order="F")
        self.par = np.array([damping, 1.0, np.inf])
        self.info = np.zeros(2)
        self.new = [np.zeros((p, m), order="F") for _ in (0, 1)]
        self._bound = [bind(f, (Phi, Y, self.W, self.par), (new, self.info)) for new in self.new]
        self._k = 0

    def __call__(self, W: np.ndarray, step_size: float, trust_radius: float):
        """``(W_new, length, clipped)`` of the step from the window now and weights ``W``
        (``W_new`` is this object's array, valid until the call after next; ``length`` the
        step's before the trust region), or None where the length is not finite."""
        self.W[...] = W
        par = self.par
        par[1], par[2] = step_size, trust_radius
        k = self._k
        self._bound[k][1]()
        length, clipped = self.info.tolist()
        if not math.isfinite(length):
            return None
        self._k = 1 - k
        return self.new[k], length, clipped > 0
