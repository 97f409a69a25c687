"""Parametric QPs written once from CasADi expressions, solved by OSQP, cvxpy or CasADi.

A controller states its problem symbolically, once, in its constructor::

    a = ca.SX.sym("a", da)                     # decision
    theta = ca.SX.sym("theta", k)              # whatever changes each step
    qp = ParametricQP(a, theta, cost, constraints, lower, upper, backend="osqp")

and in its loop only passes numbers: ``sol = qp.solve(theta_value, fallback=a_safe)``.

The problem is ``min_x cost(x, theta)`` subject to
``lower(theta) <= constraints(x, theta) <= upper(theta)``, with ``cost``
quadratic and ``constraints`` affine in ``x`` (checked). Its standard-form
data ``0.5 x^T P x + q^T x``, ``l <= A x <= u`` come from CasADi (``hessian``,
``gradient``, ``jacobian``) as one compiled ``casadi.Function`` of ``theta``;
the sparsity of ``P`` and ``A`` is fixed at construction.

Backends (``backend=``):

``"osqp"``   the fast path: OSQP set up once, then ``update`` with the new
    ``P``, ``q``, ``A``, ``l``, ``u`` values and ``solve``, warm-started from
    the last solution (not polished: see ``_osqp_settings``). An update OSQP
    refuses, or a failed solve, is a failure, and the next solve sets OSQP up
    afresh (its iterates may be anything then). With ``compiled=True`` the same
    solve runs in OSQP's generated C, in one call (:mod:`softctl.solvers._osqp_compiled`).
``"cvxpy"``  built once per pattern of finite bounds with ``cp.Parameter`` data
    (DPP: cvxpy compiles it on the first solve, then only fills in numbers) and
    solved by Clarabel (an interior-point method: an independent cross-check,
    slower). Needs the ``cvxpy`` extra: ``pip install 'softctl[cvxpy]'``.
``"qpsol"``  CasADi's ``conic`` (qpsol) interface to qpOASES, an active-set
    method (a third, independent one); after a failed solve it is rebuilt,
    so that its hot start never starts from an unsolved problem.

Data beyond ``max_magnitude`` (1e10) fail as badly scaled, and bounds beyond
it are infinite or infeasible (see :class:`ParametricQP`), the same for every
backend. Caller errors raise at once, with a clear message: an unknown or invalid
solver setting (checked at construction), a ``theta`` of the wrong size or
shape (a scalar is not broadcast). Solver failures never raise: a solve that
fails, is infeasible or meets non-finite data returns ``ok=False`` with
``x`` set to the ``fallback`` the caller gave (its documented safe action)
and the solver's status, and is counted (``n_solves``, ``n_failures``).
:meth:`ParametricQP.reset` forgets the warm start, so that a run started
again gives the same numbers.
Every solution reports ``solver_time`` (the solver's own clock) and
``wall_time`` (data evaluation + update + solve, as seen from Python) apart.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sparse

from .._buffers import bind
from .._jit import NATIVE, jit
from .._optional import require

__all__ = ["ParametricQP", "QPSolution", "QP_BACKENDS"]

QP_BACKENDS = ("osqp", "cvxpy", "qpsol")


@dataclass
class QPSolution:
    """One solve. ``x`` (n,), ``status`` as the solver says it, times in s."""

    x: np.ndarray
    ok: bool
    status: str
    solver_time: float
    wall_time: float


class ParametricQP:
    """A QP in decision ``x`` with parameters ``theta``, built once.

    Parameters
    ----------
    x, theta : casadi.SX
        Column vectors of decision variables and parameters.
    cost : casadi.SX
        Scalar, quadratic in ``x`` (any function of ``theta``).
    constraints : casadi.SX, optional
        Affine in ``x``; ``lower <= constraints <= upper`` elementwise.
    lower, upper : casadi.SX or array, optional
        Bounds, functions of ``theta`` or numbers; ``-inf`` / ``inf`` allowed,
        ``lower == upper`` makes an equality.
    backend : {"osqp", "cvxpy", "qpsol"}
    settings : dict, optional
        Extra solver settings (OSQP's, Clarabel's via cvxpy, or qpOASES's
        through CasADi), checked at construction: an unknown name raises.
    max_magnitude : float
        The largest ``|value|`` of ``P``, ``q``, ``A`` a solve accepts (default
        1e10): beyond it a double-precision solver's answer cannot be trusted
        to 1e-4, so the solve fails ("badly scaled data"). A bound beyond it
        is infinite on its open side (``lower < -max_magnitude``,
        ``upper > max_magnitude``) and infeasible on the other.
    compiled : bool
        With the OSQP backend: evaluate the data and solve in C, one call a solve: the data
        function generated as C by CasADi, the solver by OSQP's own code generation
        (:mod:`softctl.solvers._osqp_compiled`; built at construction, ~2 s for the solver, then
        kept in softctl's cache folder for every problem of the same sparsity and settings). The
        same numbers as the Python path (a test: bit for bit) in about half its time around
        OSQP's own; where it cannot be built, the Python path with a warning. The controllers'
        QPs use it; off by default, because each new sparsity costs a build.
    """

    def __init__(self, x, theta, cost, constraints=None, lower=None, upper=None, *,
                 backend: str = "osqp", settings: dict | None = None, max_magnitude: float = 1e10,
                 compiled: bool = False):
        if backend not in QP_BACKENDS:
            raise ValueError(f"backend must be one of {QP_BACKENDS}, got {backend!r}")
        if not max_magnitude > 0:
            raise ValueError(f"max_magnitude must be > 0, got {max_magnitude}")
        self.max_magnitude = float(max_magnitude)
        if constraints is None:
            constraints, lower, upper = ca.SX(0, 1), ca.SX(0, 1), ca.SX(0, 1)
        constraints = ca.vec(ca.SX(constraints))
        m = constraints.numel()
        lower = _column(-np.inf * np.ones(m) if lower is None else lower)
        upper = _column(np.inf * np.ones(m) if upper is None else upper)
        if lower.numel() != m or upper.numel() != m:
            raise ValueError(f"lower and upper need {m} entries, like constraints")
        H = ca.hessian(cost, x)[0]
        if ca.depends_on(H, x):
            raise ValueError("cost is not quadratic in x")
        A = ca.jacobian(constraints, x)
        if ca.depends_on(A, x):
            raise ValueError("constraints are not affine in x")
        zero = ca.DM.zeros(x.numel())
        q = ca.substitute(ca.gradient(cost, x), x, zero)
        offset = ca.substitute(constraints, x, zero)
        H = ca.densify(H) if H.nnz() == 0 else H
        P = ca.triu(H)
        self.n, self.m = x.numel(), m
        self.backend = backend
        self._P_sparsity, self._H_sparsity, self._A_sparsity = P.sparsity(), H.sparsity(), A.sparsity()
        l, u = lower - offset, upper - offset
        values = ca.vertcat(P.nz[:], H.nz[:], q, A.nz[:], l, u)
        # what _refusal's common case needs, computed with the data: the largest |value|
        # (fmax passes over a NaN), their sum (NaN or infinite if any value is not finite,
        # and if a huge sum overflows: then the numpy checks decide) and max(l - u), > 0
        # exactly when some l > u
        gap = ca.mmax(l - u) if m else ca.SX(-1.0)
        self._data_vm = ca.Function("qp_data", [theta], [values, ca.vertcat(ca.mmax(ca.fabs(values)),
                                                                            ca.sum1(values), gap)])
        ends = np.cumsum([P.nnz(), H.nnz(), self.n, A.nnz(), m, m])
        self._slices = dict(zip(("Px", "Hx", "q", "Ax", "l", "u"),
                                (slice(a, b) for a, b in zip([0, *ends[:-1]], ends))))
        self._finite_end = int(ends[3])   # P, H, q, A must be finite; l, u may be +-inf
        self._theta = np.zeros(theta.numel())       # theta, bound to both buffers below
        # Every backend's answer is checked against the constraints before it is called
        # solved (Clarabel, through cvxpy, has answered "optimal" 1e31 outside a bound): at
        # (x, theta), through one buffer, |x|_inf (inf if an entry is not finite) and the
        # smallest of constraints - lower and upper - constraints (NaN if one is). CasADi's fmax
        # and fmin pass over a NaN, and it simplifies v == v away, so NaN is found by
        # comparisons: NaN <= inf is false.
        margins = ca.vertcat(constraints - lower, upper - constraints)
        x_max = ca.if_else(ca.sum1(ca.fabs(x) < np.inf) == self.n, ca.mmax(ca.fabs(x)), np.inf)
        smallest = ca.SX(0.0) if m == 0 else \
            ca.if_else(ca.sum1(margins <= np.inf) == 2 * m, ca.mmin(margins), np.nan)
        self._check = ca.Function("qp_check", [x, theta], [ca.vertcat(x_max, smallest)])
        self._check_x, self._check_stats = np.zeros(self.n), np.zeros(2)
        self._check_buffer, self._check_evaluate = bind(self._check, (self._check_x, self._theta),
                                                        (self._check_stats,))
        self._values_out = np.zeros(int(ends[-1]))
        self._stats = np.zeros(3)
        # the views of each part into that buffer, made once (the buffer is never reallocated)
        self._views = {k: self._values_out[sl] for k, sl in self._slices.items()}
        self.settings = dict(settings or {})
        self.n_theta = int(theta.numel())
        self._solver = None
        self._cvxpy_problems: dict = {}      # cvxpy's DPP problems by bound pattern
        self._infinite_bounds = True         # set by _refusal for each solve
        self._backend_solve = getattr(self, f"_solve_{backend}")
        self._last_Px = self._last_Ax = b""       # the bytes of the P, A values OSQP holds
        self.n_solves = 0
        self.n_failures = 0
        getattr(self, f"_check_settings_{backend}")()
        self._compiled_osqp: Any = self._compile_osqp() if compiled and backend == "osqp" else None
        self._last_out: list = []
        # The data function, for the solves C does not evaluate it for (and data()), through
        # CasADi's buffer interface: arrays bound once, no per-call conversion (0.1 us instead of
        # ~15 us a call); compiled where it is long, unless the compiled solve evaluates it.
        self._data = self._data_vm if self._compiled_osqp is not None else _compiled(self._data_vm)
        self._buffer, self._evaluate = bind(self._data, (self._theta,), (self._values_out, self._stats))

    # -- settings, checked once ------------------------------------------------------------
    def _check_settings_osqp(self) -> None:
        import osqp
        one = sparse.csc_matrix(np.ones((1, 1)))
        try:     # OSQP validates names and values in setup: a 1 x 1 problem costs ~50 us
            osqp.OSQP().setup(one, np.zeros(1), one, -np.ones(1), np.ones(1),
                              **{"verbose": False, **self.settings})
        except (ValueError, TypeError, osqp.OSQPException) as exc:
            raise ValueError(f"invalid OSQP settings {self.settings}: {exc}") from None

    def _check_settings_cvxpy(self) -> None:
        require("cvxpy")                   # Clarabel comes with it
        import clarabel
        known = {n for n in dir(clarabel.DefaultSettings()) if not n.startswith("_")}
        known |= {"solver", "verbose", "warm_start"}
        unknown = sorted(set(self.settings) - known)
        if unknown:
            raise ValueError(f"unknown cvxpy/Clarabel settings {unknown}")

    def _check_settings_qpsol(self) -> None:
        try:
            self._solver = self._qpsol()
        except RuntimeError as exc:
            raise ValueError(f"invalid qpOASES settings {self.settings}: {str(exc).splitlines()[-1]}") from None

    def _qpsol(self):
        # qpOASES (active set). Not CasADi's own qrqp: it reported success on
        # a point outside the bounds on one of the tests' random instances.
        opts = {"printLevel": "none", "error_on_fail": False, **self.settings}
        with _quiet_stdout():     # qpOASES prints its copyright notice whatever printLevel says
            return ca.conic("qp", "qpoases", {"h": self._H_sparsity, "a": self._A_sparsity}, opts)

    def _compile_osqp(self):
        """OSQP's generated C for this problem (:mod:`softctl.solvers._osqp_compiled`), its solves
        then made by :meth:`_solve_osqp_compiled`; None, with a warning, where it cannot be
        built (the Python path, :meth:`_solve_osqp`, solves then)."""
        from ._osqp_compiled import Buffers, compiled_osqp
        try:
            offsets = {k.lower(): self._slices[k].start for k in ("Px", "q", "Ax", "l", "u")}
            solver = compiled_osqp(self._data_vm, self._P_sparsity, self._A_sparsity, self.n, self.m,
                                   offsets, _osqp_settings(self.settings),
                                   Buffers(self._values_out, self._theta, self._stats, self.max_magnitude))
        except Exception as exc:      # no compiler, OSQP's code generation or the build failed
            error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            warnings.warn(f"the QP is solved through OSQP's Python interface (slower): compiling "
                          f"OSQP's generated C failed ({error})", RuntimeWarning, stacklevel=4)
            return None
        _osqp_statuses()
        self._backend_solve = self._solve_osqp_compiled
        self._measure = self._measured_in_c
        return solver

    def reset(self) -> None:
        """Forget the warm start (and any solver state): the next solve starts cold."""
        if self.backend == "osqp":
            self._solver = None
            if self._compiled_osqp is not None:
                self._compiled_osqp.reset()
        self._last_Px = self._last_Ax = b""

    # -- data ------------------------------------------------------------------------------
    def data(self, theta) -> dict:
        """The standard-form numbers at ``theta``: ``q``, ``l``, ``u``, the nonzeros
        ``Px`` (upper triangle of P), ``Hx`` (all of it) and ``Ax``, and ``P``,
        ``H``, ``A`` as ``scipy.sparse`` CSC matrices."""
        d = {k: v.copy() for k, v in self._values(theta).items()}
        d.update(P=_csc(self._P_sparsity, d["Px"]), H=_csc(self._H_sparsity, d["Hx"]),
                 A=_csc(self._A_sparsity, d["Ax"]))
        return d

    @property
    def theta(self) -> np.ndarray:
        """The parameter buffer, shape (n_theta,), that the data function reads. A caller may
        write ``theta`` into it (or bind a CasADi function's output to its memory) and pass it
        to :meth:`solve`: that skips one conversion and copy (~0.7 us)."""
        return self._theta

    def _values(self, theta) -> dict:
        """Views into one internal buffer, valid until the next call."""
        if theta is not self._theta:
            self._set_theta(theta)
        self._evaluate()
        return self._views

    def _set_theta(self, theta) -> None:
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (self.n_theta,) and theta.shape != (self.n_theta, 1):
            raise ValueError(f"theta must have shape ({self.n_theta},), got {theta.shape}")
        self._theta[:] = theta.ravel()

    # -- solving ---------------------------------------------------------------------------
    def solve(self, theta, fallback=None) -> QPSolution:
        """Solve at ``theta``; on any failure return ``fallback`` (default zeros) with ``ok=False``."""
        start = time.perf_counter()
        if theta is not self._theta:
            self._set_theta(theta)       # a wrong theta is the caller's error: it raises
        self.n_solves += 1
        try:
            solver = self._compiled_osqp
            if solver is not None:               # the data, its test and the solve, in one C call
                code = solver.solve_theta()      # (looked up: a reset reloads it)
                out = self._last_out = solver.out.tolist()
                n = self.n
                if code == 0 and out[n + 6]:     # a success, checked in C: x, its status, its time
                    return QPSolution(solver.x.copy(), True, solver.status(int(out[n])), out[n + 1],
                                      time.perf_counter() - start)
                answer = None if code == 2 else self._compiled_answer(code, out)
            else:
                self._evaluate()
                answer = None
            # answer: the compiled solve's, where C found the data the common case and solved it
            x, ok, status, solver_time = None, False, None if answer else self._refusal(self._views), 0.0
            if status is None:
                x, ok, status, solver_time = answer or self._backend_solve(self._views)
                if ok:
                    x_max, violation = self._measure(x)
                    if not x_max < np.inf:                       # NaN or inf
                        ok, status = False, f"{status} (non-finite x)"
                    elif violation > 0:
                        ok, status = False, f"{status}, but a constraint is violated by {violation:.3g}"
        except Exception as exc:  # a solver's own error must not end a control loop
            x, ok, status, solver_time = None, False, f"error: {exc}", 0.0
        if not ok:
            self.n_failures += 1
            x = np.zeros(self.n) if fallback is None else np.array(fallback, dtype=float)
        return QPSolution(np.asarray(x), ok, status, solver_time, time.perf_counter() - start)

    def _refusal(self, d: dict) -> str | None:
        """Why the data at hand cannot be solved (non-finite, badly scaled, infeasible bounds),
        or None; bounds beyond ``max_magnitude`` on their open side become infinite, in place
        (``self._infinite_bounds`` says whether any is). The common case (every number finite
        and within the limit) costs one max-reduction over the buffer and one comparison."""
        v, fe, limit = self._values_out, self._finite_end, self.max_magnitude
        largest, total, gap = self._stats.tolist()
        if largest <= limit and math.isfinite(total):          # all of it finite and in range
            self._infinite_bounds = False
            return "infeasible (lower > upper)" if gap > 0 else None
        self._infinite_bounds = True
        data_max = float(np.abs(v[:fe]).max(initial=0.0))      # NaN or inf fails the test below
        if not data_max <= limit:
            return "non-finite data" if not np.isfinite(data_max) else \
                f"badly scaled data (|value| > {limit:g})"
        l, u = d["l"], d["u"]
        bound_max = float(np.abs(v[fe:]).max(initial=0.0))
        if bound_max != bound_max:
            return "non-finite data"
        if bound_max > limit:                      # rare: an infinite or huge bound
            if (l > limit).any() or (u < -limit).any():
                return f"infeasible (a bound beyond {limit:g})"
            l[l < -limit] = -np.inf                # beyond the limit on the open side: none
            u[u > limit] = np.inf
        if (l > u).any():
            return "infeasible (lower > upper)"
        return None

    def _measure(self, x: np.ndarray) -> tuple[float, float]:
        """``(|x|_inf, violation)``: how far ``x`` lies outside the constraints beyond the
        tolerance, 1e-6 (1 + |x|_inf) (0 if inside); ``|x|_inf`` is inf if an entry is not
        finite."""
        self._check_x[:] = x
        self._check_evaluate()
        return _violation(*self._check_stats.tolist())

    def _measured_in_c(self, x: np.ndarray) -> tuple[float, float]:
        """:meth:`_measure`, from the numbers the compiled solve computed for ``x`` (its check is
        ``qp_check``'s, in C)."""
        return _violation(self._last_out[self.n + 3], self._last_out[self.n + 4])

    def _solve_osqp(self, d):
        l, u = d["l"], d["u"]
        if self._infinite_bounds:                      # to OSQP's own infinity, 1e30
            l, u = np.maximum(l, -_OSQP_INF), np.minimum(u, _OSQP_INF)
        Px, Ax = d["Px"].tobytes(), d["Ax"].tobytes()
        if self._solver is None:
            import osqp
            wrapper = osqp.OSQP()
            wrapper.setup(_csc(self._P_sparsity, d["Px"]), d["q"], _csc(self._A_sparsity, d["Ax"]),
                          l, u, **_osqp_settings(self.settings))
            self._solver = _osqp_fast_solver(wrapper)
        else:
            # positional: pybind's keyword matching costs ~0.2 us a call
            failed = self._solver.update_data_vec(d["q"], l, u)
            # matrices only when they changed: a new P or A costs a refactorisation. Compared
            # as bytes (0.2 us; == and all() take 1 us): stricter than ==, so a -0.0 for 0.0
            # only costs an update
            new_P, new_A = Px != self._last_Px, Ax != self._last_Ax
            if not failed and (new_P or new_A):
                failed = self._solver.update_data_mat(d["Px"] if new_P else None, None,   # P_x, P_i
                                                      d["Ax"] if new_A else None, None)   # A_x, A_i
            if failed:        # OSQP kept its old data: never solve that again as if it were new
                self.reset()
                return None, False, f"update refused by OSQP (error {failed})", 0.0
        self._last_Px, self._last_Ax = Px, Ax
        self._solver.solve()
        info = self._solver.info
        ok = info.status_val in _OSQP_SOLVED
        x = self._solver.solution.x     # a new array each time, its own data (tests/test_qp.py)
        if not ok and info.status_val not in _OSQP_INFEASIBLE:
            self.reset()      # out of iterations or worse: its iterates may be anything
        return x, ok, info.status, float(info.run_time)

    def _solve_osqp_compiled(self, d):
        """:meth:`_solve_osqp`'s solve in OSQP's generated C (one call; the same warm starts,
        resets and statuses), which also checks ``x`` (:meth:`_measured_in_c`)."""
        code = self._compiled_osqp.solve()
        out = self._last_out = self._compiled_osqp.out.tolist()
        return self._compiled_answer(code, out)

    def _compiled_answer(self, code: int, out: list):
        """What the compiled solve that returned ``code`` gives (:meth:`_solve_osqp`'s tuple), from
        ``out``, its output as a list."""
        solver, n = self._compiled_osqp, self.n
        if code:              # OSQP kept its old data; the next solve starts afresh
            return None, False, f"update refused by OSQP (error {int(out[n + 5])})", 0.0
        status = int(out[n])
        ok, name = status in _OSQP_SOLVED, solver.status(status)    # read before a reset
        if not ok and status not in _OSQP_INFEASIBLE:
            solver.reset()    # out of iterations or worse: its iterates may be anything
        return solver.x.copy(), ok, name, out[n + 1]

    def _solve_cvxpy(self, d):
        cp = require("cvxpy")
        A, l, u = _csc(self._A_sparsity, d["Ax"]).toarray(), d["l"], d["u"]
        eq = np.isfinite(l) & (l == u)
        lo, hi = np.isfinite(l) & ~eq, np.isfinite(u) & ~eq
        problem, x, params = self._cvxpy_problem(cp, eq, lo, hi)
        H = _csc(self._H_sparsity, d["Hx"]).toarray()
        w, V = np.linalg.eigh(0.5 * (H + H.T))
        params["F"].value = np.sqrt(np.maximum(w, 0.0))[:, None] * V.T     # 0.5 x'Hx = 0.5 |F x|^2
        params["q"].value = d["q"]
        for name, rows, bound in (("eq", eq, l), ("lo", lo, l), ("hi", hi, u)):
            if rows.any():
                params["A_" + name].value, params["b_" + name].value = A[rows], bound[rows]
        settings = {"solver": cp.CLARABEL, "tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11,
                    "tol_feas": 1e-11, "tol_ktratio": 1e-9}
        settings.update(self.settings)
        problem.solve(**settings)
        ok = problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
        solve_time = problem.solver_stats.solve_time if problem.solver_stats else 0.0
        return (x.value if ok else None), ok, problem.status, float(solve_time or 0.0)

    def _cvxpy_problem(self, cp, eq, lo, hi):
        """The cvxpy problem for one pattern of equality / lower / upper rows, built
        once with ``cp.Parameter`` data (DPP: compiled on its first solve, then only
        re-filled); a new pattern of finite bounds builds, and caches, another."""
        key = (eq.tobytes(), lo.tobytes(), hi.tobytes())
        if key not in self._cvxpy_problems:
            x = cp.Variable(self.n)
            params = {"F": cp.Parameter((self.n, self.n)), "q": cp.Parameter(self.n)}
            cons = []
            for name, rows in (("eq", eq), ("lo", lo), ("hi", hi)):
                k = int(rows.sum())
                if k:
                    A_, b_ = cp.Parameter((k, self.n)), cp.Parameter(k)
                    params["A_" + name], params["b_" + name] = A_, b_
                    cons.append({"eq": A_ @ x == b_, "lo": A_ @ x >= b_, "hi": A_ @ x <= b_}[name])
            objective = 0.5 * cp.sum_squares(params["F"] @ x) + params["q"] @ x
            problem = cp.Problem(cp.Minimize(objective), cons)
            assert problem.is_dpp()
            self._cvxpy_problems[key] = (problem, x, params)
        return self._cvxpy_problems[key]

    def _solve_qpsol(self, d):
        if self._solver is None:
            self._solver = self._qpsol()
        h = ca.DM(self._H_sparsity, d["Hx"])
        a = ca.DM(self._A_sparsity, d["Ax"])
        out = self._solver(h=h, g=d["q"], a=a, lba=d["l"], uba=d["u"])
        stats = self._solver.stats()
        ok = bool(stats.get("success", False))
        if not ok:        # qpOASES hot-starts from the last problem: never from an unsolved one
            self._solver = None
        return (out["x"].full().ravel(), ok, str(stats.get("return_status", "unknown")),
                float(stats.get("t_wall_total", 0.0)))


# Through OSQP's Python interface (and the other backends), a data function this long is
# compiled to C (plain -O2: IEEE arithmetic, which the refusal
# test's NaN and infinity rely on), once per process for each problem (the key is the
# function's serialisation): MPC's 2-D horizon-5 QP has 2200 instructions, 3.8 us in CasADi's
# virtual machine and 1.1 us compiled (0.3 s to compile); below this length the virtual
# machine costs under ~1.5 us and compiling is not worth its time.
JIT_MIN_INSTRUCTIONS = 1000
_COMPILED: dict[str, ca.Function] = {}


def _compiled(f: ca.Function) -> ca.Function:
    """``f`` JIT-compiled (:func:`softctl._jit.jit`) if it has ``JIT_MIN_INSTRUCTIONS`` or more,
    else ``f``; compiled once per process per function."""
    if f.n_instructions() < JIT_MIN_INSTRUCTIONS:
        return f
    key = hashlib.sha256(f.serialize().encode()).hexdigest()
    if key not in _COMPILED:
        _COMPILED[key] = jit(f, NATIVE, "the QP's data function", stacklevel=5)
    return _COMPILED[key]


_OSQP_SOLVED: Any = None                   # status values, read from osqp.SolverStatus
_OSQP_INFEASIBLE: Any = None
_OSQP_INF = 1e30                           # osqp.constant("OSQP_INFTY"), checked by _osqp_fast_solver


def _violation(x_max: float, smallest: float) -> tuple[float, float]:
    """``(|x|_inf, violation)`` from ``|x|_inf`` and the smallest constraint margin: how far
    beyond the tolerance, 1e-6 (1 + |x|_inf), the margin is negative (0 if it is not)."""
    excess = -smallest - 1e-6 * (1.0 + x_max)
    return x_max, (excess if excess > 0 else 0.0)


def _osqp_settings(user: dict) -> dict:
    """OSQP's settings for a ParametricQP: no polishing (in OSQP 1.x it prints on every solve
    without an active set whatever ``verbose`` says, osqp/osqp#785, and can accept a polished
    point outside the tolerances, osqp/osqp#790), tight ADMM tolerances instead (warm starts
    keep that cheap); then the ``user``'s."""
    return {"verbose": False, "polishing": False, "warm_starting": True,
            "eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 20000, **user}


def _osqp_fast_solver(wrapper):
    """The extension's solver object inside ``osqp.OSQP``: its ``update_data_vec``,
    ``update_data_mat`` and ``solve`` cost ~2 us, the public wrapper's ~25 us (a namespace of
    every info field per solve, module look-ups per update). This is the one place that
    reaches past OSQP's public API; ``tests/test_qp.py`` fails if those internals change."""
    _osqp_statuses()
    return wrapper._solver


def _osqp_statuses() -> None:
    """Read OSQP's status values and infinity (once)."""
    global _OSQP_SOLVED, _OSQP_INFEASIBLE, _OSQP_INF
    import osqp
    if _OSQP_SOLVED is None:
        _OSQP_INF = float(osqp.constant("OSQP_INFTY"))
        status = osqp.SolverStatus
        _OSQP_SOLVED = (int(status.OSQP_SOLVED), int(status.OSQP_SOLVED_INACCURATE))
        _OSQP_INFEASIBLE = tuple(int(getattr(status, name)) for name in (
            "OSQP_PRIMAL_INFEASIBLE", "OSQP_PRIMAL_INFEASIBLE_INACCURATE",
            "OSQP_DUAL_INFEASIBLE", "OSQP_DUAL_INFEASIBLE_INACCURATE"))


@contextlib.contextmanager
def _quiet_stdout():
    """File descriptor 1 sent to /dev/null for the block (what C code prints there is dropped)."""
    sys.stdout.flush()
    saved, null = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)


def _column(value) -> ca.SX:
    """Bounds as an SX column: an expression, a number, an array, or a list mixing them."""
    if isinstance(value, (list, tuple)):
        return ca.vertcat(*(ca.vec(ca.SX(v)) for v in value)) if value else ca.SX(0, 1)
    return ca.vec(ca.SX(np.asarray(value, dtype=float)) if not isinstance(value, (ca.SX, ca.DM)) else ca.SX(value))


def _csc(sp: ca.Sparsity, values: np.ndarray) -> sparse.csc_matrix:
    colind, row = sp.get_ccs()
    return sparse.csc_matrix((values, row, colind), shape=sp.shape)
