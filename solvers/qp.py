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
    the last solution, polished.
``"cvxpy"``  the problem rebuilt from the numbers and solved by cvxpy with
    Clarabel (an interior-point method: an independent cross-check, slower).
``"qpsol"``  CasADi's ``conic`` (qpsol) interface to qpOASES, an active-set
    method (a third, independent one).

:meth:`ParametricQP.solve` never raises: a solve that fails, is infeasible or
meets non-finite data returns ``ok=False`` with ``x`` set to the ``fallback``
the caller gave (its documented safe action) and the solver's status.
Every solution reports ``solver_time`` (the solver's own clock) and
``wall_time`` (data evaluation + update + solve, as seen from Python) apart.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sparse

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
        Extra solver settings (OSQP's, Clarabel's via cvxpy, or qrqp's).
    """

    def __init__(self, x, theta, cost, constraints=None, lower=None, upper=None, *,
                 backend: str = "osqp", settings: dict | None = None):
        if backend not in QP_BACKENDS:
            raise ValueError(f"backend must be one of {QP_BACKENDS}, got {backend!r}")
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
        self._data = ca.Function("qp_data", [theta],
                                 [ca.vertcat(P.nz[:], H.nz[:], q, A.nz[:], lower - offset, upper - offset)])
        ends = np.cumsum([P.nnz(), H.nnz(), self.n, A.nnz(), m, m])
        self._slices = dict(zip(("Px", "Hx", "q", "Ax", "l", "u"),
                                (slice(a, b) for a, b in zip([0, *ends[:-1]], ends))))
        self._finite_end = int(ends[3])   # P, H, q, A must be finite; l, u may be +-inf
        # Evaluated through CasADi's buffer interface: arrays bound once, no
        # per-call conversion (0.1 us instead of ~15 us a call).
        self._theta = np.zeros(theta.numel())
        self._values_out = np.zeros(int(ends[-1]))
        self._buffer, self._evaluate = self._data.buffer()
        self._buffer.set_arg(0, memoryview(self._theta))
        self._buffer.set_res(0, memoryview(self._values_out))
        self.settings = dict(settings or {})
        self._solver = None
        self._backend_solve = getattr(self, f"_solve_{backend}")
        self._last_Px = self._last_Ax = None
        self.n_solves = 0
        self.n_failures = 0

    # -- data ------------------------------------------------------------------------------
    def data(self, theta) -> dict:
        """The standard-form numbers at ``theta``: ``q``, ``l``, ``u``, the nonzeros
        ``Px`` (upper triangle of P), ``Hx`` (all of it) and ``Ax``, and ``P``,
        ``H``, ``A`` as ``scipy.sparse`` CSC matrices."""
        d = {k: v.copy() for k, v in self._values(theta).items()}
        d.update(P=_csc(self._P_sparsity, d["Px"]), H=_csc(self._H_sparsity, d["Hx"]),
                 A=_csc(self._A_sparsity, d["Ax"]))
        return d

    def _values(self, theta) -> dict:
        """Views into one internal buffer, valid until the next call."""
        self._theta[:] = theta
        self._evaluate()
        v = self._values_out
        return {k: v[sl] for k, sl in self._slices.items()}

    # -- solving ---------------------------------------------------------------------------
    def solve(self, theta, fallback=None) -> QPSolution:
        """Solve at ``theta``; on any failure return ``fallback`` (default zeros) with ``ok=False``."""
        start = time.perf_counter()
        self.n_solves += 1
        try:
            d = self._values(theta)
            v = self._values_out
            if np.isnan(v).any() or not np.isfinite(v[: self._finite_end]).all():
                x, ok, status, solver_time = None, False, "non-finite data", 0.0
            elif (d["l"] > d["u"]).any():
                x, ok, status, solver_time = None, False, "infeasible (lower > upper)", 0.0
            else:
                x, ok, status, solver_time = self._backend_solve(d)
                if ok and not np.isfinite(x).all():
                    ok, status = False, f"{status} (non-finite x)"
        except Exception as exc:  # a solver's own error must not end a control loop
            x, ok, status, solver_time = None, False, f"error: {exc}", 0.0
        if not ok:
            self.n_failures += 1
            x = np.zeros(self.n) if fallback is None else np.array(fallback, dtype=float)
        return QPSolution(x, ok, status, solver_time, time.perf_counter() - start)

    def _solve_osqp(self, d):
        import osqp

        if self._solver is None:
            # No polishing: in OSQP 1.x it prints on every solve without an
            # active set whatever `verbose` says (osqp/osqp#785), and can accept
            # a polished point outside the tolerances (osqp/osqp#790). Tight
            # ADMM tolerances instead; warm starts keep that cheap.
            settings = {"verbose": False, "polishing": False, "warm_starting": True,
                        "eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 20000}
            settings.update(self.settings)
            wrapper = osqp.OSQP()
            wrapper.setup(_csc(self._P_sparsity, d["Px"]), d["q"], _csc(self._A_sparsity, d["Ax"]),
                          d["l"], d["u"], **settings)
            # The extension's solver object, which osqp.OSQP wraps: its update
            # and solve cost ~2 us, the wrapper's ~25 us (a namespace of every
            # info field per solve, module look-ups per update).
            self._solver = wrapper._solver
            self._osqp_infinity = float(osqp.constant("OSQP_INFTY"))
        else:
            inf = self._osqp_infinity
            self._solver.update_data_vec(q=d["q"], l=np.maximum(d["l"], -inf),
                                         u=np.minimum(d["u"], inf))
            # matrices only when they changed: a new P or A costs a refactorisation
            new_P = not np.array_equal(d["Px"], self._last_Px)
            new_A = not np.array_equal(d["Ax"], self._last_Ax)
            if new_P or new_A:
                self._solver.update_data_mat(P_x=d["Px"] if new_P else None, P_i=None,
                                             A_x=d["Ax"] if new_A else None, A_i=None)
        self._last_Px, self._last_Ax = d["Px"].copy(), d["Ax"].copy()
        self._solver.solve()
        info = self._solver.info
        ok = info.status_val in (1, 2)  # solved, solved inaccurate
        return np.array(self._solver.solution.x), ok, info.status, float(info.run_time)

    def _solve_cvxpy(self, d):
        import cvxpy as cp

        x = cp.Variable(self.n)
        H = _csc(self._H_sparsity, d["Hx"]).toarray()
        H = 0.5 * (H + H.T)
        objective = 0.5 * cp.quad_form(x, cp.psd_wrap(H)) + d["q"] @ x
        A, l, u = _csc(self._A_sparsity, d["Ax"]).toarray(), d["l"], d["u"]
        cons = []
        eq = np.isfinite(l) & (l == u)
        if eq.any():
            cons.append(A[eq] @ x == l[eq])
        lo, hi = np.isfinite(l) & ~eq, np.isfinite(u) & ~eq
        if lo.any():
            cons.append(A[lo] @ x >= l[lo])
        if hi.any():
            cons.append(A[hi] @ x <= u[hi])
        problem = cp.Problem(cp.Minimize(objective), cons)
        settings = {"solver": cp.CLARABEL, "tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11,
                    "tol_feas": 1e-11, "tol_ktratio": 1e-9}
        settings.update(self.settings)
        problem.solve(**settings)
        ok = problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
        solve_time = problem.solver_stats.solve_time if problem.solver_stats else 0.0
        return (x.value if ok else None), ok, problem.status, float(solve_time or 0.0)

    def _solve_qpsol(self, d):
        if self._solver is None:
            # qpOASES (active set). Not CasADi's own qrqp: it reported success on
            # a point outside the bounds on one of the tests' random instances.
            opts = {"printLevel": "none", "error_on_fail": False}
            opts.update(self.settings)
            self._solver = ca.conic("qp", "qpoases", {"h": self._H_sparsity, "a": self._A_sparsity}, opts)
        h = ca.DM(self._H_sparsity, d["Hx"])
        a = ca.DM(self._A_sparsity, d["Ax"])
        out = self._solver(h=h, g=d["q"], a=a, lba=d["l"], uba=d["u"])
        stats = self._solver.stats()
        ok = bool(stats.get("success", False))
        return (out["x"].full().ravel(), ok, str(stats.get("return_status", "unknown")),
                float(stats.get("t_wall_total", 0.0)))


def _column(value) -> ca.SX:
    """Bounds as an SX column: an expression, a number, an array, or a list mixing them."""
    if isinstance(value, (list, tuple)):
        return ca.vertcat(*(ca.vec(ca.SX(v)) for v in value)) if value else ca.SX(0, 1)
    return ca.vec(ca.SX(np.asarray(value, dtype=float)) if not isinstance(value, (ca.SX, ca.DM)) else ca.SX(value))


def _csc(sp: ca.Sparsity, values: np.ndarray) -> sparse.csc_matrix:
    colind, row = sp.get_ccs()
    return sparse.csc_matrix((values, row, colind), shape=sp.shape)
