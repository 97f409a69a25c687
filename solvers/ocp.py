"""Optimal control over a horizon of any discrete CasADi step: the OCP layer.

The problem (acados's shape: a model, a cost, constraints, then a solver)::

    min   sum_{k=0}^{N-1} l(x_k, u_k, u_{k-1}, r_k) + l_N(x_N, r_N) + rho * sum(slacks)
    s.t.  x_0 = x_hat,                        (the estimate; a parameter)
          x_{k+1} = F(x_k, u_k, p),           k = 0 .. N-1 (multiple shooting)
          u_lo <= u_k <= u_hi,                du_lo <= u_k - u_{k-1} <= du_hi  (u_{-1}: the last action)
          y_lo - s <= h(x_k, p) <= y_hi + s,  x_lo - s <= x_k <= x_hi + s,  s >= 0   (soft, k = 1 .. N)

written once from CasADi expressions of the symbols the OCP gives (``ocp.x``, ``ocp.u``,
``ocp.u_prev``, ``ocp.y``, ``ocp.ref``, ``ocp.p`` and named parameters), then solved each
sample with numbers only::

    ocp = OCP(plant.discrete(), horizon=10)
    ocp.least_squares(ocp.y - ocp.ref, weight=1.0)           # tracking of a reference preview
    ocp.least_squares(ocp.u - ocp.u_prev, weight=10.0)        # action rate
    ocp.bound_input(-1, 1)
    ocp.soft_bound_output(-40, 40, penalty=1e3)
    solver = ocp.solver("rti")                                # or "sqp", "ipopt"
    sol = solver.solve(x_hat, u_prev, reference)              # reference: (N + 1, ny)
    sol.u[0]

Least-squares terms ``|r|^2_W`` get a Gauss-Newton Hessian (``J^T W J``); other cost terms
(:meth:`OCP.cost`) their exact Hessian, so they must be convex in ``(x, u)``. Soft bounds are
exact L1 penalties (Fletcher's): with ``penalty`` above the constraint's multiplier the slacks
are zero whenever the bounds can hold, and the problem is feasible whatever they are.

Solvers (:meth:`OCP.solver`):

- ``"rti"``: the real-time iteration (Diehl, Bock & Schloeder 2005; acados's control
  default), one SQP step a sample. The last trajectory is shifted by one step, the step ``F``
  is linearised along it (its Jacobians by CasADi's AD, in one compiled function), and one QP
  is solved by OSQP through :class:`~softctl.solvers.ParametricQP`, warm-started.
- ``"sqp"``: the same Gauss-Newton SQP iterated to convergence (full steps) each sample.
- ``"ipopt"``: the whole NLP by IPOPT (exact Hessian), warm-started from the shifted last
  solution: the reference the two others are checked against.

Time series: ``x`` (N + 1, nx), ``u`` (N, nu), ``reference`` (N + 1, ny) with row ``k`` the
target of ``y_k`` (row 0 is the current output's, which no action changes).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .._buffers import bind
from .._checks import symmetric_matrix
from .._jit import NATIVE, jit
from .qp import ParametricQP
from .shooting import defects

__all__ = ["OCP", "OCPSolver", "OCPSolution", "OCP_SOLVERS"]

OCP_SOLVERS = ("rti", "sqp", "ipopt")


@dataclass
class OCPSolution:
    """One solve. ``u`` (N, nu) the planned actions, ``x`` (N + 1, nx) the predicted states;
    ``ok`` and the solver's ``status``; ``iterations`` (SQP steps or IPOPT's); ``solve_time``
    (s, wall, the whole solve); ``qp_time`` (s, the QP solver's own clock, summed). :attr:`y`
    evaluates the outputs on demand (a control step needs only ``u[0]``)."""

    u: np.ndarray
    x: np.ndarray
    ok: bool
    status: str
    iterations: int
    solve_time: float
    qp_time: float = 0.0
    output: object = None          # h(X, p) over the nodes, for y

    @property
    def y(self) -> np.ndarray:
        """The predicted outputs, (N + 1, ny)."""
        return np.asarray(self.output(self.x.T).full()).T  # type: ignore[operator]


def _bounds(lower, upper, n: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    lo = np.broadcast_to(np.asarray(lower, dtype=float), (n,)).copy()
    hi = np.broadcast_to(np.asarray(upper, dtype=float), (n,)).copy()
    if np.isnan(lo).any() or np.isnan(hi).any() or (lo > hi).any():
        raise ValueError(f"{what}: lower {lo} and upper {hi} must be numbers (or +-inf) with lower <= upper")
    return lo, hi


class OCP:
    """A finite-horizon optimal control problem on ``x+ = F(x, u, p)``, ``y = h(x, p)``.

    The symbols to write costs and bounds with: ``x`` (nx), ``u`` (nu), ``u_prev`` (nu, the
    previous stage's action; at stage 0 the last applied action), ``y`` (= h(x, p)),
    ``ref`` (ny, the stage's reference row), ``p`` (the model's parameters) and those made by
    :meth:`parameter`.

    Parameters
    ----------
    model : softctl.models.DiscreteModel, optional
        Gives ``F``, ``h`` and the names and default values of ``p``.
    horizon : int
        N, steps.
    F, h : casadi.Function, optional
        Instead of ``model``: ``F(x, u[, p]) -> x_next`` (its first output) and
        ``h(x[, p]) -> y``. ``h`` must be expandable to SX (no rootfinder inside).
    parameter_values : array, optional
        With ``F``, ``h``: the default ``p``.
    """

    def __init__(self, model=None, horizon: int = 10, *, F: ca.Function | None = None,
                 h: ca.Function | None = None, parameter_values=None):
        # the model's own linearisation (x, u, p) -> (x_next, A, B), where it has one
        self.linearisation: ca.Function | None = getattr(model, "linearisation", None)
        if model is not None:
            F, h = model.F, model.h
            names = list(model.parameter_names)
            defaults = model.params()
        elif F is None or h is None:
            raise ValueError("OCP needs a DiscreteModel, or both F and h")
        else:
            names, defaults = None, None
        if int(horizon) != horizon or horizon < 1:
            raise ValueError(f"horizon must be a whole number >= 1, got {horizon!r}")
        self.horizon = int(horizon)
        self.nx = F.sparsity_in(0).numel()
        self.nu = F.sparsity_in(1).numel()
        self.n_params = F.sparsity_in(2).numel() if F.n_in() > 2 else 0
        if h.sparsity_in(0).numel() != self.nx:
            raise ValueError(f"h takes {h.sparsity_in(0).numel()} states, F {self.nx}")
        # one form for every solver: F(x, u, p) -> x_next, its first output alone
        x_in, u_in, p_in = ca.MX.sym("x", self.nx), ca.MX.sym("u", self.nu), ca.MX.sym("p", self.n_params)
        outputs = F.call([x_in, u_in, p_in] if F.n_in() > 2 else [x_in, u_in])
        self.F = F if F.n_in() > 2 and F.n_out() == 1 else ca.Function("F", [x_in, u_in, p_in], [outputs[0]])
        self.x, self.u, self.u_prev = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu), ca.SX.sym("u_prev", self.nu)
        self.p = ca.SX.sym("p", self.n_params)
        h_sx = h.expand() if h.is_a("MXFunction") else h
        self.y = h_sx(self.x, self.p) if h.n_in() > 1 else h_sx(self.x)
        self.ny = self.y.numel()
        self.h = ca.Function("h", [self.x, self.p], [self.y], ["x", "p"], ["y"])
        self.ref = ca.SX.sym("ref", self.ny)
        self.parameter_names = names or [f"p[{i}]" for i in range(self.n_params)]
        values = defaults if defaults is not None else parameter_values
        self.parameter_values = np.zeros(self.n_params) if values is None else np.asarray(values, float).copy()
        if self.parameter_values.shape != (self.n_params,):
            raise ValueError(f"parameter_values must have {self.n_params} entries")
        self._extra: dict[str, ca.SX] = {}
        self._extra_values: dict[str, np.ndarray] = {}
        self._least_squares: list[tuple[ca.SX, np.ndarray, bool]] = []
        self._costs: list[tuple[ca.SX, bool]] = []
        inf = np.full(self.nu, np.inf)
        self.input_bounds = (-inf, inf.copy())
        self.rate_bounds = (-inf.copy(), inf.copy())
        self.output_bounds: tuple | None = None      # (lo, hi, penalty)
        self.state_bounds: tuple | None = None

    # -- the problem ------------------------------------------------------------------------
    def parameter(self, name: str, size: int = 1, value=0.0) -> ca.SX:
        """A named parameter of ``size`` entries (default ``value``), for costs and bounds; set
        it by name at each solve (:meth:`OCPSolver.solve`'s ``parameters``)."""
        if name in self._extra or name in self.parameter_names or name in ("p", "x0", "u_prev", "reference"):
            raise ValueError(f"a parameter named {name!r} exists already")
        symbol = ca.SX.sym(name, int(size))
        self._extra[name] = symbol
        self._extra_values[name] = np.broadcast_to(np.asarray(value, float), (int(size),)).copy()
        return symbol

    def _check_expression(self, expr, terminal: bool, what: str) -> ca.SX:
        expr = expr if isinstance(expr, ca.SX) else ca.SX(expr)
        stage = [self.x, self.u, self.u_prev, self.ref, self.p, *self._extra.values()]
        allowed = ca.symvar(ca.vertcat(*[ca.vec(s) for s in stage]))
        for v in ca.symvar(expr):
            if not any(ca.is_equal(v, a) for a in allowed):
                raise ValueError(f"{what} uses the symbol {v.name()!r}, which is not the OCP's (x, u, u_prev, y, ref, p, "
                                 "or made by parameter())")
        if terminal and ca.depends_on(expr, ca.vertcat(self.u, self.u_prev)):
            raise ValueError(f"a terminal {what} cannot depend on u or u_prev")
        return expr

    def least_squares(self, residual, weight=1.0, *, terminal: bool = False) -> None:
        """Add ``r^T W r`` to every stage's cost (``terminal``: to the last node's only);
        ``residual`` an expression of the OCP's symbols, ``weight`` a number, a diagonal or a
        matrix (symmetric positive semi-definite)."""
        r = ca.vec(self._check_expression(residual, terminal, "residual"))
        self._least_squares.append((r, symmetric_matrix(weight, r.numel(), "weight"), terminal))

    def cost(self, expression, *, terminal: bool = False) -> None:
        """Add a scalar cost expression to every stage (``terminal``: to the last node); its
        exact Hessian enters the QPs, so it must be convex in ``(x, u, u_prev)``."""
        c = self._check_expression(expression, terminal, "cost")
        if c.numel() != 1:
            raise ValueError(f"a cost must be scalar, got {c.shape}")
        self._costs.append((c, terminal))

    def bound_input(self, lower, upper) -> None:
        """``lower <= u_k <= upper`` (hard)."""
        self.input_bounds = _bounds(lower, upper, self.nu, "input bounds")

    def bound_rate(self, lower, upper) -> None:
        """``lower <= u_k - u_{k-1} <= upper`` per step (hard; ``u_{-1}`` the last action)."""
        lo, hi = _bounds(lower, upper, self.nu, "rate bounds")
        if (lo > 0).any() or (hi < 0).any():
            raise ValueError("rate bounds must admit no change (lower <= 0 <= upper)")
        self.rate_bounds = (lo, hi)

    def soft_bound_output(self, lower, upper, penalty: float = 1e3) -> None:
        """``lower <= y_k <= upper`` for k = 1 .. N, soft: each violation costs ``penalty`` per
        unit (an exact L1 penalty: above the bound's multiplier it is met where it can be)."""
        self.output_bounds = (*_bounds(lower, upper, self.ny, "output bounds"), _penalty(penalty))

    def soft_bound_state(self, lower, upper, penalty: float = 1e3) -> None:
        """``lower <= x_k <= upper`` for k = 1 .. N, soft (as :meth:`soft_bound_output`)."""
        self.state_bounds = (*_bounds(lower, upper, self.nx, "state bounds"), _penalty(penalty))

    def solver(self, method: str = "rti", **options) -> OCPSolver:
        """The problem's solver: ``"rti"``, ``"sqp"`` (:class:`GaussNewtonSQP`'s options:
        ``backend``, ``settings``, ``compiled``, ``condensed``, ``regularisation``, ``max_iter``,
        ``tol``) or ``"ipopt"`` (``ipopt_options``)."""
        if method not in OCP_SOLVERS:
            raise ValueError(f"method must be one of {OCP_SOLVERS}, got {method!r}")
        if not self._least_squares and not self._costs:
            raise ValueError("the OCP has no cost: add least_squares or cost terms first")
        if method == "ipopt":
            return IpoptSolver(self, **options)
        return GaussNewtonSQP(self, iterate=(method == "sqp"), **options)

    # -- pieces the solvers share -------------------------------------------------------------
    def _soft_rows(self):
        """``[(expression of x, lo, hi, penalty)]`` of the soft bounds, finite rows only."""
        rows = []
        for expr, bounds in ((self.y, self.output_bounds), (self.x, self.state_bounds)):
            if bounds is None:
                continue
            lo, hi, penalty = bounds
            keep = np.isfinite(lo) | np.isfinite(hi)
            if keep.any():
                idx = np.flatnonzero(keep)
                rows.append((ca.vertcat(*[expr[i] for i in idx]), lo[idx], hi[idx], penalty))
        return rows

    def _extra_vector(self) -> ca.SX:
        return ca.vertcat(*[ca.vec(s) for s in self._extra.values()]) if self._extra else ca.SX(0, 1)

    def _stage_cost(self, terminal: bool) -> ca.Function:
        """The exact stage (or terminal) cost, ``(x, u, u_prev, ref, p, e) -> l``."""
        total = ca.SX(0)
        for r, W, term in self._least_squares:
            if term == terminal:
                total += ca.bilin(ca.DM(W), r, r)
        for c, term in self._costs:
            if term == terminal:
                total += c
        return ca.Function("l", [self.x, self.u, self.u_prev, self.ref, self.p, self._extra_vector()], [total])

    def _quadratic_model(self, terminal: bool) -> ca.Function:
        """The QP's model of a stage's cost at a point ``(x, u, u_prev)`` for a step ``d``:
        Gauss-Newton for the least-squares terms, ``|r + J d|^2_W``, and the second-order
        expansion of the others. ``(x, u, u_prev, ref, p, e, dx, du, du_prev) -> q``."""
        z = ca.vertcat(self.x, self.u, self.u_prev)
        d = ca.SX.sym("d", z.numel())
        q = ca.SX(0)
        for r, W, term in self._least_squares:
            if term == terminal:
                lin = r + ca.jacobian(r, z) @ d
                q += ca.bilin(ca.DM(W), lin, lin)
        for c, term in self._costs:
            if term == terminal:
                g = ca.gradient(c, z)
                H = ca.hessian(c, z)[0]
                q += c + ca.dot(g, d) + 0.5 * ca.bilin(H, d, d)
        n = self.nx, self.nu
        dx, du, dup = d[: n[0]], d[n[0]: n[0] + n[1]], d[n[0] + n[1]:]
        return ca.Function("q", [self.x, self.u, self.u_prev, self.ref, self.p, self._extra_vector(), dx, du, dup], [q])


def _expanded(F: ca.Function) -> ca.Function | None:
    """``F`` as an SX function of plain operations, or None where it is not one (a rootfinder or
    an integrator inside: CasADi's SX keeps those as calls, which the QP's expressions cannot
    differentiate twice)."""
    try:
        F_sx = F if F.is_a("SXFunction") else F.expand()
    except RuntimeError:
        return None
    calls = any(F_sx.instruction_id(k) == ca.OP_CALL for k in range(F_sx.n_instructions()))
    return None if calls else F_sx


def _penalty(value: float) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"penalty must be a positive number, got {value}")
    return value


class OCPSolver:
    """What the three solvers share: the parameters by name, the warm start, the answer.

    :meth:`solve` takes the estimate ``x0`` (nx,), the last applied action ``u_prev`` (nu,),
    the ``reference`` ((N + 1, ny), or (ny,) held over the horizon) and named parameters
    (the model's by name, ``p`` for all of them, and the OCP's own); it returns an
    :class:`OCPSolution`. Parameters set by name stay set for later solves.
    """

    def __init__(self, ocp: OCP):
        self.ocp = ocp
        self.N = ocp.horizon
        self._p = ocp.parameter_values.copy()
        self._extra = {k: v.copy() for k, v in ocp._extra_values.items()}
        self._X = np.zeros((ocp.nx, self.N + 1), order="F")     # the warm start
        self._U = np.zeros((ocp.nu, self.N), order="F")
        self._guessed = self._given = False
        self._outputs = ocp.h.map(self.N + 1)
        self.n_solves = 0
        self.n_failures = 0

    def set(self, **values) -> None:
        """Set parameters by name: a model parameter (``damping=...``), ``p`` (all of them) or
        one made by :meth:`OCP.parameter`."""
        ocp = self.ocp
        for name, value in values.items():
            target = self._extra.get(name)
            if target is not None:         # the common case, each sample: checked in Python floats
                given = np.asarray(value, float).ravel()
                if given.size not in (1, target.size) or not math.isfinite(sum(given.tolist())):
                    raise ValueError(f"parameter {name} must be {target.size} finite number(s), got {value}")
                target[:] = given
            elif name == "p":
                p = np.asarray(value, float).ravel()
                if p.shape != self._p.shape or not np.isfinite(p).all():
                    raise ValueError(f"p must be {self._p.size} finite numbers")
                self._p[:] = p
            elif name in ocp.parameter_names:
                v = float(value)
                if not np.isfinite(v):
                    raise ValueError(f"parameter {name} must be finite, got {value}")
                self._p[ocp.parameter_names.index(name)] = v
            else:
                raise KeyError(f"unknown parameter {name!r}; the OCP has {ocp.parameter_names + list(self._extra)}")

    @property
    def parameters(self) -> dict:
        """Every parameter's current value, by name."""
        return {**dict(zip(self.ocp.parameter_names, self._p.tolist())),
                **{k: v.copy() for k, v in self._extra.items()}}

    def reset(self) -> None:
        """Forget the warm start (an :meth:`initial_guess` too): the next solve starts from
        ``x0`` and ``u_prev`` held."""
        self._guessed = self._given = False

    def initial_guess(self, x, u) -> None:
        """Start the next solve from the trajectory ``x`` (N + 1, nx) and ``u`` (N, nu), as given
        (not shifted); later solves shift their last solution as usual."""
        x, u = np.asarray(x, float), np.asarray(u, float)
        if x.shape != (self.N + 1, self.ocp.nx) or u.shape != (self.N, self.ocp.nu):
            raise ValueError(f"x must be ({self.N + 1}, {self.ocp.nx}) and u ({self.N}, {self.ocp.nu})")
        if not (np.isfinite(x).all() and np.isfinite(u).all()):
            raise ValueError("the initial guess must be finite")
        self._X[:], self._U[:] = x.T, u.T
        self._guessed, self._given = True, True

    def _begin(self, x0, u_prev, reference, parameters: dict):
        """A solve's start, the same for every solver: the named parameters set, the inputs
        checked (:meth:`_inputs`), the warm start shifted; returns the checked inputs."""
        if parameters:
            self.set(**parameters)
        x0, u_prev, ref = self._inputs(x0, u_prev, reference)
        self._warm_start(x0, u_prev)
        return x0, u_prev, ref

    def _inputs(self, x0, u_prev, reference):
        ocp = self.ocp
        x0 = np.asarray(x0, float).ravel()
        u_prev = np.asarray(u_prev, float).ravel()
        if x0.shape != (ocp.nx,) or u_prev.shape != (ocp.nu,):
            raise ValueError(f"x0 must be ({ocp.nx},) and u_prev ({ocp.nu},); got {x0.shape}, {u_prev.shape}")
        ref = np.asarray(reference, float)
        if ref.shape != (self.N + 1, ocp.ny):
            if ref.shape == (ocp.ny,) or (ref.ndim == 0 and ocp.ny == 1):
                ref = np.tile(ref.reshape(1, ocp.ny), (self.N + 1, 1))
            else:
                raise ValueError(f"reference must be ({self.N + 1}, {ocp.ny}) or ({ocp.ny},), got {ref.shape}")
        # a sum is finite if every entry is, short of an overflow that the check then refuses
        # too; Python's sum of these few floats costs a fraction of three numpy reductions
        if not math.isfinite(sum(x0.tolist()) + sum(u_prev.tolist()) + sum(ref.ravel().tolist())):
            raise ValueError("x0, u_prev and reference must be finite")
        return x0, u_prev, ref

    def _warm_start(self, x0, u_prev) -> None:
        """Shift the last solution by one step (the last node's state and action held), or start
        from ``x0`` and ``u_prev`` held."""
        lo, hi = self.ocp.input_bounds
        if self._given:                    # initial_guess: as given
            self._given = False
            return
        if not self._guessed:
            self._X[:] = x0[:, None]
            self._U[:] = np.clip(u_prev, lo, hi)[:, None]
            self._guessed = True
            return
        self._X[:, :-1] = self._X[:, 1:]        # overlapping: numpy copies through a buffer
        self._U[:, :-1] = self._U[:, 1:]

    def _answer(self, ok: bool, status: str, iterations: int, start: float, qp_time: float = 0.0) -> OCPSolution:
        self.n_solves += 1
        if not ok:
            self.n_failures += 1
            self._guessed = False          # a failed iterate is no start for the next sample
        p = self._p.copy()
        outputs = self._outputs
        return OCPSolution(self._U.T.copy(), self._X.T.copy(), ok, status, iterations,
                           time.perf_counter() - start, qp_time, lambda X: outputs(X, p))

    def solve(self, x0, u_prev, reference, **parameters) -> OCPSolution:  # pragma: no cover - abstract
        raise NotImplementedError


class GaussNewtonSQP(OCPSolver):
    """``"rti"`` (one step a sample) and ``"sqp"`` (``iterate``: to convergence): see the module
    docstring.

    The QP is written once in the steps ``(dX, dU, slacks)`` with the linearisation point and
    the step's Jacobians as its parameters (:class:`ParametricQP`, OSQP by default, compiled
    with ``compiled``); the Jacobians come from one function of the trajectory (``F`` and its
    AD Jacobians mapped over the horizon), compiled to C where a compiler works
    (``compiled``), written straight into the QP's parameter buffer.

    Parameters
    ----------
    backend, settings : str, dict
        :class:`ParametricQP`'s (``"osqp"``, ``"qpsol"`` or ``"cvxpy"``).
    compiled : bool
        Compile the linearisation and, with OSQP, the QP solve to C (default True).
    regularisation : float
        A Levenberg-Marquardt term ``regularisation |dU|^2`` in the QP's cost (acados's
        ``levenberg_marquardt``): shorter steps where the model's Jacobians change fast along
        the trajectory (a step that is nearly a switch); 0 (default) is the plain Gauss-Newton
        step. It changes the path to the solution, not the solution: a converged SQP has dU = 0.
    condensed : bool
        Eliminate the states from the QP through its linearised dynamics (default): a dense QP
        in the actions and slacks, which OSQP solves to its tolerance in a few iterations,
        where the sparse QP in states and actions (False) has equality constraints that ADMM
        converges on slowly. The NLP's transcription is multiple shooting either way: the
        defects enter the QP.
    max_iter, tol : int, float
        ``"sqp"``: at most ``max_iter`` steps, until ``max |dw| < tol``.

    Attributes
    ----------
    qp : ParametricQP
        The QP; ``qp.theta`` its parameter buffer.
    slices, views : dict
        That buffer by part, as slices of it and as views into it: ``X`` and ``U`` (the linearisation point, vec of
        (nx, N + 1) and (nu, N)), ``x0``, ``u_prev``, ``ref`` (vec of (ny, N + 1)), ``p``,
        ``e`` (the named parameters, in their order). A controller with a fixed linearisation
        point (a linear model: IterativeMPC) writes its numbers into them and calls
        ``qp.solve(qp.theta)`` itself; the plan's first action is then ``U[:nu] + x[:nu]``.
    """

    def __init__(self, ocp: OCP, *, iterate: bool = False, backend: str = "osqp", settings: dict | None = None,
                 compiled: bool = True, condensed: bool = True, regularisation: float = 0.0,
                 max_iter: int = 50, tol: float = 1e-9):
        super().__init__(ocp)
        self.iterate, self.max_iter, self.tol = iterate, int(max_iter), float(tol)
        nx, nu, ny, N, npar = ocp.nx, ocp.nu, ocp.ny, self.N, ocp.n_params
        extra = ocp._extra_vector()
        ne = extra.numel()
        # A step that expands to SX (no rootfinder inside: an explicit or discrete-time model) is
        # linearised inside the QP's own data function; another (the plants' Radau step) by a
        # function of its own, which writes into the QP's parameters.
        F_sx = _expanded(ocp.F) if ocp.linearisation is None else None
        self.symbolic = F_sx is not None
        # theta: the linearisation point, the sample's numbers, then what the linearisation writes
        sizes = {"X": nx * (N + 1), "U": nu * N, "x0": nx, "u_prev": nu, "ref": ny * (N + 1), "p": npar, "e": ne}
        if not self.symbolic:
            sizes.update({"Fk": nx * N, "Ak": nx * nx * N, "Bk": nx * nu * N})
        edges = np.cumsum([0, *sizes.values()])
        self.slices = {k: slice(int(a), int(b)) for k, a, b in zip(sizes, edges[:-1], edges[1:])}
        theta = ca.SX.sym("theta", int(edges[-1]))
        part = {k: theta[sl] for k, sl in self.slices.items()}
        Xb, Ub = ca.reshape(part["X"], nx, N + 1), ca.reshape(part["U"], nu, N)
        ref = ca.reshape(part["ref"], ny, N + 1)
        p, e, x0, u_prev = part["p"], part["e"], part["x0"], part["u_prev"]
        soft = ocp._soft_rows()
        n_soft = sum(expr.numel() for expr, *_ in soft)
        dU = ca.SX.sym("dU", nu, N)
        S = ca.SX.sym("S", n_soft, N)
        if self.symbolic:
            assert F_sx is not None
            xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
            x_next = F_sx(xs, us, ocp.p)
            stage_lin = ca.Function("linearise", [xs, us, ocp.p],
                                    [x_next, ca.jacobian(x_next, xs), ca.jacobian(x_next, us)])
            pieces = [stage_lin(Xb[:, k], Ub[:, k], p) for k in range(N)]
            Fs, As, Bs = ([piece[i] for piece in pieces] for i in range(3))
        else:
            Fs = [part["Fk"][k * nx:(k + 1) * nx] for k in range(N)]
            As = [ca.reshape(part["Ak"][k * nx * nx:(k + 1) * nx * nx], nx, nx) for k in range(N)]
            Bs = [ca.reshape(part["Bk"][k * nx * nu:(k + 1) * nx * nu], nx, nu) for k in range(N)]
        gaps = [Fs[k] - Xb[:, k + 1] for k in range(N)]      # the shooting defects at the point
        rows, lower, upper = [], [], []
        if condensed:
            # the linearised dynamics eliminate the states: dX_0 = x0 - X_0,
            # dX_{k+1} = A_k dX_k + B_k dU_k + gap_k, so the QP is in dU and the slacks alone
            dX_cols = [x0 - Xb[:, 0]]
            for k in range(N):
                dX_cols.append(As[k] @ dX_cols[k] + Bs[k] @ dU[:, k] + gaps[k])
            dX = ca.horzcat(*dX_cols)
            decision = ca.vertcat(ca.vec(dU), ca.vec(S))
            self._states = ca.Function("states", [theta, ca.vec(dU)], [ca.densify(ca.vec(dX))])
        else:
            dX = ca.SX.sym("dX", nx, N + 1)
            rows, lower, upper = [dX[:, 0]], [x0 - Xb[:, 0]], [x0 - Xb[:, 0]]
            for k in range(N):
                rows.append(dX[:, k + 1] - As[k] @ dX[:, k] - Bs[k] @ dU[:, k])
                lower.append(gaps[k])
                upper.append(gaps[k])
            decision = ca.vertcat(ca.vec(dX), ca.vec(dU), ca.vec(S))
        stage, terminal = ocp._quadratic_model(False), ocp._quadratic_model(True)
        cost = ca.SX(0)
        u_lo, u_hi = ocp.input_bounds
        r_lo, r_hi = ocp.rate_bounds
        zero_u = ca.SX.zeros(nu)
        for k in range(N):
            up, dup = (u_prev, zero_u) if k == 0 else (Ub[:, k - 1], dU[:, k - 1])
            cost += stage(Xb[:, k], Ub[:, k], up, ref[:, k], p, e, dX[:, k], dU[:, k], dup)
            rows.append(dU[:, k])
            lower.append(u_lo - Ub[:, k])
            upper.append(u_hi - Ub[:, k])
            if np.isfinite(r_lo).any() or np.isfinite(r_hi).any():
                rows.append(Ub[:, k] + dU[:, k] - up - dup)
                lower.append(ca.DM(r_lo))
                upper.append(ca.DM(r_hi))
        cost += terminal(Xb[:, N], zero_u, zero_u, ref[:, N], p, e, dX[:, N], zero_u, zero_u)
        if not (np.isfinite(regularisation) and regularisation >= 0):
            raise ValueError(f"regularisation must be >= 0, got {regularisation}")
        cost += regularisation * ca.sumsqr(dU)             # Levenberg-Marquardt: shorter steps
        for k in range(1, N + 1):                          # soft bounds, linearised, k = 1 .. N
            offset = 0
            for expr, lo, hi, penalty in soft:
                n = expr.numel()
                value = ca.Function("g", [ocp.x, ocp.p], [expr])
                jac = ca.Function("G", [ocp.x, ocp.p], [ca.jacobian(expr, ocp.x)])
                lin = value(Xb[:, k], p) + jac(Xb[:, k], p) @ dX[:, k]
                s = S[offset: offset + n, k - 1]
                rows += [lin + s, lin - s]
                lower += [ca.DM(lo), -np.inf * ca.DM.ones(n)]
                upper += [np.inf * ca.DM.ones(n), ca.DM(hi)]
                cost += penalty * ca.sum1(s)
                offset += n
        if n_soft:
            rows.append(ca.vec(S))
            lower.append(ca.DM.zeros(n_soft * N))
            upper.append(np.inf * ca.DM.ones(n_soft * N))
        self.condensed = condensed
        self.qp = ParametricQP(decision, theta, cost, ca.vertcat(*rows), ca.vertcat(*lower), ca.vertcat(*upper),
                               backend=backend, settings=settings, compiled=compiled and backend == "osqp")
        self._n_x, self._n_u = nx * (N + 1), nu * N
        t = self.qp.theta
        self.views = {k: t[sl] for k, sl in self.slices.items()}
        # the named parameters live in theta itself: set() writes them where the QP reads them
        offset = 0
        for name, value in self._extra.items():
            view = self.views["e"][offset: offset + value.size]
            view[:] = value
            self._extra[name] = view
            offset += value.size
        if condensed:          # the states of a step in the actions, through bound buffers
            self._du, self._dx = np.zeros(self._n_u), np.zeros(self._n_x)
            self._states_buffer, self._states_evaluate = bind(self._states, (t, self._du), (self._dx,))
        if not self.symbolic:
            self._bind_linearisation(compiled)

    def _bind_linearisation(self, compiled: bool) -> None:
        """The linearisation: F and its Jacobians at the first N nodes, written into theta's Fk,
        Ak and Bk (compiled where a compiler works)."""
        ocp, nx, nu, N, npar = self.ocp, self.ocp.nx, self.ocp.nu, self.N, self.ocp.n_params
        stage_lin = ocp.linearisation
        if stage_lin is None:
            x, u, pm = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("p", npar)
            x_next = ocp.F(x, u, pm)
            # one Jacobian in (x, u): two would each evaluate the step (a rootfinder) again
            J = ca.jacobian(x_next, ca.vertcat(x, u))
            stage_lin = ca.Function("linearise", [x, u, pm], [x_next, J[:, :nx], J[:, nx:]])
        Xs, Us, P = ca.MX.sym("X", nx, N), ca.MX.sym("U", nu, N), ca.MX.sym("p", npar)
        lin = stage_lin.map(N)(Xs, Us, ca.repmat(P, 1, N))
        # dense: a bound output buffer holds the nonzeros alone, and a Jacobian has structural zeros
        outputs = [ca.densify(ca.vec(m)) for m in lin]
        # and their sum: finite if every entry is (one float to test, not 10 x (nx + nx^2 + nx nu))
        outputs.append(ca.sum1(ca.vertcat(*outputs)))
        linearise = ca.Function("ocp_linearise", [Xs, Us, P], outputs)
        if compiled:
            linearise = jit(linearise, NATIVE, "the OCP's linearisation", stacklevel=4)
        self._linearise = linearise
        t = self.qp.theta
        self._lin_sum = np.zeros(1)
        self._lin_buffer, self._lin_evaluate = bind(
            linearise, (t[self.slices["X"]][: nx * N], self.views["U"], self.views["p"]),
            (self.views["Fk"], self.views["Ak"], self.views["Bk"], self._lin_sum))

    def solve(self, x0, u_prev, reference, **parameters) -> OCPSolution:
        """One RTI step (or, iterating, the SQP to convergence) from the shifted last solution."""
        start = time.perf_counter()
        x0, u_prev, ref = self._begin(x0, u_prev, reference, parameters)
        v = self.views
        v["x0"][:] = x0
        v["u_prev"][:] = u_prev
        v["ref"][:] = ref.ravel()              # row after row: (ny, N + 1) column-major
        v["p"][:] = self._p
        qp_time, status, ok, steps = 0.0, "", False, 0
        while steps < (self.max_iter if self.iterate else 1):
            steps += 1
            v["X"][:] = self._X.ravel(order="F")
            v["U"][:] = self._U.ravel(order="F")
            if not self.symbolic:
                self._lin_evaluate()
            if not self.symbolic and not math.isfinite(self._lin_sum[0]):   # Fk, Ak, Bk
                ok, status = False, "the model's step is not finite along the trajectory"
                break
            solution = self.qp.solve(self.qp.theta)
            qp_time += solution.solver_time
            ok, status = solution.ok, solution.status
            if not ok:
                break
            if self.condensed:
                du = self._du
                du[:] = solution.x[: self._n_u]
                self._states_evaluate()
                dx = self._dx
            else:
                dx, du = solution.x[: self._n_x], solution.x[self._n_x: self._n_x + self._n_u]
            self._X += dx.reshape((self.ocp.nx, self.N + 1), order="F")
            self._U += du.reshape((self.ocp.nu, self.N), order="F")
            if self.iterate and max(np.abs(dx).max(), np.abs(du).max()) < self.tol:
                break
        else:
            if self.iterate and ok:
                ok, status = False, f"{status}; not converged in {self.max_iter} SQP steps"
        return self._answer(ok, status, steps, start, qp_time)


class IpoptSolver(OCPSolver):
    """``"ipopt"``: the whole NLP (multiple shooting, exact Hessian), built once, solved each
    sample from the shifted last solution. ``ipopt_options`` are IPOPT's own (``tol``, ...)."""

    def __init__(self, ocp: OCP, *, ipopt_options: dict | None = None):
        super().__init__(ocp)
        nx, nu, ny, N, npar = ocp.nx, ocp.nu, ocp.ny, self.N, ocp.n_params
        extra = ocp._extra_vector()
        soft = ocp._soft_rows()
        n_soft = sum(expr.numel() for expr, *_ in soft)
        X, U, S = ca.MX.sym("X", nx, N + 1), ca.MX.sym("U", nu, N), ca.MX.sym("S", n_soft, N)
        x0, u_prev = ca.MX.sym("x0", nx), ca.MX.sym("u_prev", nu)
        ref, p, e = ca.MX.sym("ref", ny, N + 1), ca.MX.sym("p", npar), ca.MX.sym("e", extra.numel())
        stage, terminal = ocp._stage_cost(False), ocp._stage_cost(True)
        U_prev = ca.horzcat(u_prev, U[:, : N - 1])
        cost = ca.sum2(stage.map(N)(X[:, :N], U, U_prev, ref[:, :N], ca.repmat(p, 1, N), ca.repmat(e, 1, N)))
        zero = ca.MX.zeros(nu)
        cost += terminal(X[:, N], zero, zero, ref[:, N], p, e)
        g = [X[:, 0] - x0, defects(ocp.F, X, U, ca.repmat(p, 1, N))]
        lbg, ubg = [np.zeros(nx), np.zeros(nx * N)], [np.zeros(nx), np.zeros(nx * N)]
        r_lo, r_hi = ocp.rate_bounds
        if np.isfinite(r_lo).any() or np.isfinite(r_hi).any():
            g.append(ca.vec(U - U_prev))
            lbg.append(np.tile(r_lo, N))
            ubg.append(np.tile(r_hi, N))
        offset = 0
        for expr, lo, hi, penalty in soft:
            n = expr.numel()
            value = ca.Function("g", [ocp.x, ocp.p], [expr]).map(N)(X[:, 1:], ca.repmat(p, 1, N))
            s = S[offset: offset + n, :]
            g += [ca.vec(value + s), ca.vec(value - s)]
            lbg += [np.tile(lo, N), np.full(n * N, -np.inf)]
            ubg += [np.full(n * N, np.inf), np.tile(hi, N)]
            cost += penalty * ca.sum1(ca.sum2(s))
            offset += n
        w = ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(S))
        theta = ca.vertcat(x0, u_prev, ca.vec(ref), p, e)
        options = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
                   "ipopt.max_iter": 500}
        options.update({k if k.startswith("ipopt.") else f"ipopt.{k}": v for k, v in (ipopt_options or {}).items()})
        self._nlp = ca.nlpsol("ocp", "ipopt", {"x": w, "p": theta, "f": cost, "g": ca.vertcat(*g)}, options)
        u_lo, u_hi = ocp.input_bounds
        self._lbw = np.concatenate([np.full(nx * (N + 1), -np.inf), np.tile(u_lo, N), np.zeros(n_soft * N)])
        self._ubw = np.concatenate([np.full(nx * (N + 1), np.inf), np.tile(u_hi, N), np.full(n_soft * N, np.inf)])
        self._lbg, self._ubg = np.concatenate(lbg), np.concatenate(ubg)
        self._n_soft = n_soft

    def solve(self, x0, u_prev, reference, **parameters) -> OCPSolution:
        """The NLP to IPOPT's tolerance from the shifted last solution."""
        start = time.perf_counter()
        x0, u_prev, ref = self._begin(x0, u_prev, reference, parameters)
        extra = np.concatenate([v for v in self._extra.values()]) if self._extra else np.zeros(0)
        theta = np.concatenate([x0, u_prev, ref.ravel(), self._p, extra])     # ref: (ny, N + 1) column-major
        w0 = np.concatenate([self._X.ravel(order="F"), self._U.ravel(order="F"), np.zeros(self._n_soft * self.N)])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = self._nlp(x0=w0, p=theta, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg)
        stats = self._nlp.stats()
        ok = bool(stats.get("success", False))
        w = sol["x"].full().ravel()
        if ok and np.isfinite(w).all():
            n_x, n_u = self.ocp.nx * (self.N + 1), self.ocp.nu * self.N
            self._X[:] = w[:n_x].reshape(self._X.shape, order="F")
            self._U[:] = w[n_x: n_x + n_u].reshape(self._U.shape, order="F")
        else:
            ok = False
        return self._answer(ok, str(stats.get("return_status")), int(stats.get("iter_count", 0)), start)
