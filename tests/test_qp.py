"""The QP layer: three backends agree on every QP the controllers pose; failures fall back."""

import casadi as ca
import numpy as np
import pytest

from softctl.controllers import IterativeMPC, Jacobian
from softctl.solvers import QP_BACKENDS, ParametricQP


def solve_all(make_qp, thetas):
    """Solve each theta with every backend; return {backend: [solutions]}."""
    qps = {b: make_qp(b) for b in QP_BACKENDS}
    return {b: [qp.solve(t) for t in thetas] for b, qp in qps.items()}


def assert_agree(solutions, tol=1e-5):
    ref = solutions["qpsol"]
    for backend, sols in solutions.items():
        for sol, r in zip(sols, ref):
            assert sol.ok and r.ok, (backend, sol.status, r.status)
            assert np.max(np.abs(sol.x - r.x)) < tol, backend
            assert sol.wall_time > 0 and sol.solver_time >= 0


def test_backends_agree_on_random_generic_qps():
    rng = np.random.default_rng(0)
    x, th = ca.SX.sym("x", 3), ca.SX.sym("th", 3)
    M = rng.normal(size=(3, 3))
    cost = ca.sumsqr(ca.DM(M) @ x - th) + 0.1 * ca.sumsqr(x)
    cons = ca.vertcat(x, ca.sum1(x))
    make = lambda b: ParametricQP(x, th, cost, cons, [-1, -1, -1, -1.5], [1, 1, 1, 1.5], backend=b)
    assert_agree(solve_all(make, rng.uniform(-3, 3, size=(25, 3))))


def test_a_theta_written_into_the_qps_own_buffer_solves_as_a_theta_passed_in():
    rng = np.random.default_rng(5)
    x, th = ca.SX.sym("x", 2), ca.SX.sym("th", 3)
    cost = ca.sumsqr(x - th[:2]) + th[2] ** 2 * ca.sumsqr(x)
    passed, written = (ParametricQP(x, th, cost, x, [-1, -1], [1, 1]) for _ in range(2))
    assert written.theta.shape == (3,)
    for theta in rng.uniform(-3, 3, size=(20, 3)):
        written.theta[:] = theta
        a, b = passed.solve(theta.copy()), written.solve(written.theta)
        assert a.ok and b.ok and np.array_equal(a.x, b.x)
        assert np.array_equal(passed.data(theta)["q"], written.data(written.theta)["q"])
    with pytest.raises(ValueError, match="shape"):
        written.solve(np.zeros(4))          # any other array is still checked


def test_backends_agree_on_the_jacobian_qp():
    rng = np.random.default_rng(1)
    thetas = []
    for _ in range(25):   # feasible instances: |J^-1 (sd - s)| within the bounds
        J, a_prev = rng.uniform(5, 40), rng.uniform(-0.5, 0.5)
        step = rng.uniform(-0.4, 0.4)
        s = rng.uniform(-50, 50)
        thetas.append([J, s, s + J * step, a_prev])
    for dims in ((1, 1), (1, 2)):
        def make(b, dims=dims):
            ds, da = dims
            return Jacobian(np.full((ds, da), 20.0), form="qp", alpha=(1.0, 0.5), backend=b).qp
        if dims == (1, 1):
            assert_agree(solve_all(make, thetas))
        else:   # redundant actuation: alpha decides, the three must still agree
            th2 = [[J, J / 2, s, sd, a, -a] for J, s, sd, a in thetas]
            assert_agree(solve_all(make, th2))


def mpc_theta(controller, W, s, s_prev, a_prev, sd) -> np.ndarray:
    """The parameters of ``controller``'s (an IterativeMPC's) QP, by part of the OCP layer's
    buffer: the model ``W`` (vec), the state ``[s, s_prev, a_prev]``, the last action, the
    targets ``sd`` of x_1 .. x_N (the linearisation point stays 0)."""
    slices = controller.ocp_solver.slices
    theta = np.zeros(controller.qp.n_theta)
    theta[slices["p"]] = W
    theta[slices["x0"]] = np.concatenate([np.atleast_1d(s), np.atleast_1d(s_prev), np.atleast_1d(a_prev)])
    theta[slices["u_prev"]] = a_prev
    theta[slices["ref"]] = np.concatenate([np.zeros(np.size(s)), np.ravel(sd)])
    return theta


def test_backends_agree_on_the_mpc_qp():
    rng = np.random.default_rng(2)
    thetas = []
    layout = IterativeMPC(0.5, 0.1, 20.0, 5.0, horizon=5, r_weight=10.0)
    for _ in range(20):
        W = [rng.uniform(0.3, 0.6), rng.uniform(0.0, 0.3), rng.uniform(15, 30), rng.uniform(0, 10)]
        s, s_prev, a_prev = rng.uniform(-60, 60), rng.uniform(-60, 60), rng.uniform(-1, 1)
        thetas.append(mpc_theta(layout, W, s, s_prev, a_prev, rng.uniform(-100, 100, size=5)))
    make = lambda b: IterativeMPC(0.5, 0.1, 20.0, 5.0, horizon=5, r_weight=10.0, backend=b).qp
    assert_agree(solve_all(make, thetas))


def assert_the_virtual_machines(a, b):
    """``b`` equals ``a`` to 1e-12 of its largest finite entry, with the same NaN and infinities."""
    a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
    assert np.array_equal(np.isnan(a), np.isnan(b))
    finite = np.isfinite(a)
    assert np.array_equal(a[~finite & ~np.isnan(a)], b[~finite & ~np.isnan(b)])
    assert np.abs(a[finite] - b[finite]).max(initial=0.0) <= 1e-12 * max(1.0, np.abs(a[finite]).max(initial=0.0))


@pytest.mark.parametrize("compiled_qp", [False, True])
def test_a_long_data_function_is_compiled_and_gives_the_virtual_machines_numbers(compiled_qp):
    """MPC's 2-D QP (over JIT_MIN_INSTRUCTIONS): its data compiled to C, equal to CasADi's virtual
    machine to 1e-12 on random parameters, NaN, infinite and huge ones among them (the refusal
    test's figures included); it solves the finite ones. Through OSQP's Python interface the data
    function is JIT-compiled, once for two equal problems; in the compiled solve, its C is in
    the solve's library, and what the solve evaluated is compared."""
    from softctl.solvers.qp import JIT_MIN_INSTRUCTIONS
    ds = da = 2
    Th = [0.5 * np.eye(ds), 0.1 * np.eye(ds), 20.0 * np.eye(ds, da), 5.0 * np.eye(ds, da)]
    controller, other = (IterativeMPC(*Th, horizon=5, r_weight=1.0, compiled_qp=compiled_qp) for _ in range(2))
    qp, twin, model = controller.qp, other.qp, controller.ocp_solver.slices["p"]
    assert qp._data_vm.n_instructions() >= JIT_MIN_INSTRUCTIONS
    assert (qp._compiled_osqp is not None) is compiled_qp
    if not compiled_qp:
        assert qp._data.name().endswith("_c") and twin._data is qp._data
    # the entries MPC writes (its model, state, last action and targets of x_1 .. x_N; the
    # linearisation point X, U stays 0, where a huge entry would cancel against itself)
    parts = controller.ocp_solver.slices
    used = np.r_[np.arange(parts["x0"].start, parts["u_prev"].stop), np.arange(parts["ref"].start + ds, parts["p"].stop)]
    rng = np.random.default_rng(6)
    for k in range(200):
        theta = rng.normal(0, 10, qp.n_theta)
        theta[model] = rng.normal(0, 0.3, 16)        # the model, vec(W) (8, 2): a stable one
        if k % 4 == 1:
            theta[rng.choice(used)] = rng.choice([np.nan, np.inf, -np.inf, 1e300])
        solution = qp.solve(theta)
        evaluated = (qp._values_out, qp._stats) if compiled_qp else qp._data(theta)
        for a, b in zip(qp._data_vm(theta), evaluated):
            assert_the_virtual_machines(a, b)
        assert solution.ok is (k % 4 != 1), k


def test_jacobian_qp_with_loose_bounds_is_eq_2_2():
    rng = np.random.default_rng(3)
    for _ in range(20):
        J = rng.uniform(10, 40, size=(2, 2)) + np.eye(2) * 30
        controller = Jacobian(J, form="qp", rate_limit=100.0, learn=False,
                              action_bounds=(-100.0, 100.0))
        inverse = Jacobian(J, form="inverse", rate_limit=100.0, learn=False,
                           action_bounds=(-100.0, 100.0))
        s, sd = rng.uniform(-20, 20, 2), rng.uniform(-20, 20, 2)
        a = controller.act(s, sd)
        expected = np.linalg.solve(J, sd - s)   # eq. 2.2 with a_{t-1} = 0
        assert controller.last_solution.ok
        assert np.allclose(a, expected, atol=1e-6)
        assert np.allclose(inverse.act(s, sd), expected, atol=1e-12)


@pytest.mark.parametrize("backend", QP_BACKENDS)
def test_infeasible_or_bad_data_falls_back_without_raising(backend):
    x, th = ca.SX.sym("x"), ca.SX.sym("th")
    qp = ParametricQP(x, th, (x - th) ** 2, ca.vertcat(x, x), [th, -1], [1, th - 5], backend=backend)
    sol = qp.solve([0.0], fallback=[0.25])          # x <= -5 and x >= 0: its bounds cross
    assert not sol.ok and sol.x.tolist() == [0.25] and sol.status == "infeasible (lower > upper)"
    sol = qp.solve([np.nan], fallback=[0.5])
    assert not sol.ok and sol.status == "non-finite data" and sol.x.tolist() == [0.5]
    assert qp.n_failures == 2


def test_a_point_outside_the_constraints_is_measured_by_how_far():
    """The check every backend's answer passes before it is called solved, on points inside
    and outside: the largest violation beyond the tolerance 1e-6 (1 + |x|_inf)."""
    x, th = ca.SX.sym("x", 2), ca.SX.sym("th")
    qp = ParametricQP(x, th, ca.sumsqr(x - th), ca.vertcat(x[0] + x[1], x), [-1, -1, -1], [th, 1, 1])
    qp._values([0.5])
    assert qp._measure(np.array([0.2, -0.3])) == (0.3, 0.0)
    x_max, violation = qp._measure(np.array([0.4, 0.4]))
    assert x_max == 0.4 and violation == pytest.approx(0.3 - 1.4e-6, abs=1e-12)
    x_max, violation = qp._measure(np.array([1.5, -1.0]))
    assert x_max == 1.5 and violation == pytest.approx(0.5 - 2.5e-6, abs=1e-12)
    assert qp._measure(np.array([0.5 + 1e-7, 0.0]))[1] == 0.0          # within the tolerance
    assert qp._measure(np.array([np.nan, 0.0]))[0] == np.inf
    assert qp._measure(np.array([0.0, -np.inf]))[0] == np.inf


def test_osqp_recovers_after_a_failure():
    x, th = ca.SX.sym("x"), ca.SX.sym("th")
    qp = ParametricQP(x, th, (x - th) ** 2, x, -1, 1)
    assert qp.solve([0.3]).x == pytest.approx([0.3], abs=1e-7)
    assert not qp.solve([np.inf]).ok
    assert qp.solve([2.0]).x == pytest.approx([1.0], abs=1e-7)


def test_non_quadratic_or_non_affine_problems_are_refused():
    x, th = ca.SX.sym("x"), ca.SX.sym("th")
    with pytest.raises(ValueError, match="quadratic"):
        ParametricQP(x, th, x**4)
    with pytest.raises(ValueError, match="affine"):
        ParametricQP(x, th, x**2, x**2, 0, 1)
    with pytest.raises(ValueError, match="backend"):
        ParametricQP(x, th, x**2, backend="gurobi")


def test_the_osqp_fast_path_is_osqps_public_api_to_the_last_digit():
    """The one place softctl reaches past OSQP's public API (solvers/qp.py's _osqp_fast_solver):
    if OSQP's internals change, this fails; the fast path solves as the public API does."""
    import osqp
    import scipy.sparse as sparse

    from softctl.solvers.qp import _osqp_fast_solver
    rng = np.random.default_rng(4)
    M = rng.normal(size=(4, 4))
    P = sparse.csc_matrix(np.triu(M @ M.T + np.eye(4)))
    A = sparse.csc_matrix(np.eye(4))
    q, l, u = rng.normal(size=4), -np.ones(4), np.ones(4)
    settings = {"verbose": False, "polishing": False, "eps_abs": 1e-9, "eps_rel": 1e-9}
    public = osqp.OSQP()
    public.setup(P, q, A, l, u, **settings)
    reference = public.solve(raise_error=False)
    inner = osqp.OSQP()
    inner.setup(P, q, A, l, u, **settings)
    fast = _osqp_fast_solver(inner)
    for name in ("update_data_vec", "update_data_mat", "solve"):
        assert callable(getattr(fast, name)), f"OSQP's solver object lost {name}"
    fast.solve()
    assert fast.info.status_val == int(osqp.SolverStatus.OSQP_SOLVED)
    assert np.array_equal(np.array(fast.solution.x), reference.x)
    # solvers/qp.py keeps solution.x without copying it: it must be a new array, with its own
    # data, that the next solve leaves alone
    x = fast.solution.x
    assert isinstance(x, np.ndarray) and x.dtype == float and x.flags.owndata
    assert not np.shares_memory(x, fast.solution.x)
    kept = x.copy()
    # positional, in the order solvers/qp.py passes them: (q, l, u) and (P_x, P_i, A_x, A_i)
    q2 = rng.normal(size=4)
    assert fast.update_data_vec(q2, l, u) == 0
    public.update(q=q2)
    fast.solve()
    assert np.array_equal(np.array(fast.solution.x), public.solve(raise_error=False).x)
    assert np.array_equal(x, kept) and not np.array_equal(x, fast.solution.x)
    A2 = sparse.csc_matrix(np.diag(rng.uniform(0.5, 2.0, size=4)))
    assert fast.update_data_mat(None, None, A2.data, None) == 0
    public.update(Ax=A2.data)
    fast.solve()
    assert np.array_equal(np.array(fast.solution.x), public.solve(raise_error=False).x)
    P2 = sparse.csc_matrix(np.triu(M @ M.T + 2 * np.eye(4)))
    assert fast.update_data_mat(P2.data, None, None, None) == 0
    public.update(Px=P2.data)
    fast.solve()
    assert np.array_equal(np.array(fast.solution.x), public.solve(raise_error=False).x)
