"""OSQP's generated C (ParametricQP(compiled=True)) against OSQP's Python interface, on problems
written here: the same solves, statuses, iterations and failures, bit for bit, resets included;
its own state per solver; the Python path, with a warning, where no compiler works."""

import gc
import os

import casadi as ca
import numpy as np
import pytest

from softctl.solvers import ParametricQP


def tracking_qp(compiled, ds=2, da=3, rate=0.3, **options):
    """A rate-limited tracking QP like eq. 2.1 with an equality on J (ds x da, in theta), written
    here: min |a|^2 + 0.1 |a - a_prev|^2 s.t. J (a - a_prev) = e, -1 <= a <= 1, |a - a_prev| <= rate."""
    a = ca.SX.sym("a", da)
    J, e, a_prev = ca.SX.sym("J", ds, da), ca.SX.sym("e", ds), ca.SX.sym("a_prev", da)
    cost = ca.sumsqr(a) + 0.1 * ca.sumsqr(a - a_prev)
    constraints = ca.vertcat(J @ (a - a_prev) - e, a, a - a_prev)
    lower = np.concatenate([np.zeros(ds), -np.ones(da), -rate * np.ones(da)])
    upper = np.concatenate([np.zeros(ds), np.ones(da), rate * np.ones(da)])
    return ParametricQP(a, ca.vertcat(ca.vec(J), e, a_prev), cost, constraints, lower, upper,
                        compiled=compiled, **options)


def box_qp(compiled):
    """A dense cost of theta, one-sided and infinite bounds (an open side of 1e12: beyond
    max_magnitude, so made infinite) and a bound of theta."""
    x, th = ca.SX.sym("x", 3), ca.SX.sym("th", 4)
    M = ca.DM(np.random.default_rng(3).normal(size=(3, 3)))
    cost = ca.sumsqr(M @ x - th[:3]) + 0.05 * th[3] ** 2 * ca.sumsqr(x)
    constraints = ca.vertcat(x[0] + x[1], x[2], x[0] - x[2])
    return ParametricQP(x, th, cost, constraints, [-np.inf, -1.0, -1e12], [1.0, np.inf, th[3]],
                        compiled=compiled)


def thetas_tracking(rng, n, ds=2, da=3):
    """Feasible and infeasible instances, a NaN one, J often unchanged (matrices not sent)."""
    J = rng.uniform(-2, 2, (ds, da))
    out = []
    for k in range(n):
        if k % 3 == 0:
            J = rng.uniform(-2, 2, (ds, da))
        e = rng.uniform(-0.6, 0.6, ds) * (8.0 if k % 11 == 5 else 1.0)   # some out of reach
        a_prev = rng.uniform(-0.8, 0.8, da)
        theta = np.concatenate([J.ravel(order="F"), e, a_prev])
        if k % 17 == 9:
            theta[0] = np.nan
        out.append(theta)
    return out


def assert_same_solves(make, thetas, reset_every=None):
    python, compiled = make(False), make(True)
    assert python._compiled_osqp is None and compiled._compiled_osqp is not None
    statuses = set()
    for k, theta in enumerate(thetas):
        if reset_every and k % reset_every == reset_every - 1:
            python.reset()
            compiled.reset()
        p, c = python.solve(theta), compiled.solve(theta)
        assert (p.ok, p.status) == (c.ok, c.status), k
        if p.status != "non-finite data" and python._solver is not None:   # (None: reset after a failure)
            # the iterations: a warm start where a cold one is due shows
            assert python._solver.info.iter == compiled._last_out[compiled.n + 2], k
        assert np.array_equal(c.x, p.x), (k, c.x - p.x)
        assert c.solver_time > 0 or not c.ok
        statuses.add(p.status)
    assert (python.n_solves, python.n_failures) == (compiled.n_solves, compiled.n_failures)
    return statuses


@pytest.mark.parametrize("reset_every", [None, 7])
def test_the_compiled_solves_are_the_python_paths(reset_every):
    rng = np.random.default_rng(0)
    statuses = assert_same_solves(tracking_qp, thetas_tracking(rng, 120), reset_every)
    # the sequence met solved, infeasible and non-finite instances
    assert "solved" in statuses and "non-finite data" in statuses
    assert any("infeasible" in s for s in statuses)
    statuses = assert_same_solves(box_qp, list(rng.uniform(-3, 3, (60, 4))), reset_every and 13)
    assert "solved" in statuses


def test_a_problem_large_enough_to_be_built_vectorized_solves_as_the_python_path():
    """From VECTORIZE_FROM variables the generated solver is compiled with the CPU's vector
    instructions (solvers._osqp_compiled): still the wheel's numbers to the bit."""
    from softctl.solvers._osqp_compiled import VECTORIZE_FROM

    ds, da = 4, 8
    assert da >= VECTORIZE_FROM
    rng = np.random.default_rng(5)
    statuses = assert_same_solves(lambda compiled: tracking_qp(compiled, ds, da, rate=0.5),
                                  thetas_tracking(rng, 120, ds, da), reset_every=9)
    assert "solved" in statuses and "non-finite data" in statuses


def test_solves_that_violate_a_constraint_fail_as_the_python_paths_do():
    """Loose tolerances: OSQP calls solved what lies outside a bound by more than ParametricQP's
    tolerance. The compiled solve's test in C (its fast path) must fail those as the Python
    path's does, with the same statuses."""
    rng = np.random.default_rng(7)
    loose = {"eps_abs": 1e-2, "eps_rel": 1e-2}
    statuses = assert_same_solves(lambda compiled: tracking_qp(compiled, settings=loose),
                                  thetas_tracking(rng, 150), reset_every=11)
    assert any("violated" in s for s in statuses), statuses
    assert "solved" in statuses


def test_problems_of_one_sparsity_share_the_solver_and_not_the_data():
    """Two problems that differ only in constants of their expressions (a weight): one solver
    library (built per sparsity), a data function each; each solves as its Python path."""
    def weighted(compiled, weight):
        a, th = ca.SX.sym("a", 2), ca.SX.sym("th", 2)
        return ParametricQP(a, th, ca.sumsqr(a - th) + weight * a[0] ** 2, a, [-1.0, -1.0], [1.0, 1.0],
                            compiled=compiled)

    light, heavy = weighted(True, 0.1), weighted(True, 10.0)
    assert light._compiled_osqp._library == heavy._compiled_osqp._library
    assert light._compiled_osqp._data.address != heavy._compiled_osqp._data.address
    thetas = np.random.default_rng(8).uniform(-2, 2, (30, 2))
    for qp, weight in ((light, 0.1), (heavy, 10.0)):
        python = weighted(False, weight)
        for theta in thetas:
            c, p = qp.solve(theta), python.solve(theta)
            assert c.ok and p.ok and np.array_equal(c.x, p.x)
    # the weight shows: the first coordinate pulled towards 0 more by the heavier one
    assert abs(heavy.solve([0.5, 0.5]).x[0]) < abs(light.solve([0.5, 0.5]).x[0])


def test_two_compiled_solvers_of_one_problem_keep_their_own_state():
    """The generated solver's workspace is static C data: each solver loads its own copy."""
    rng = np.random.default_rng(1)
    first, second = thetas_tracking(rng, 40), thetas_tracking(rng, 40)
    alone = tracking_qp(False)
    expected = [alone.solve(t).x for t in first]
    a, b = tracking_qp(True), tracking_qp(True)
    for k, (t1, t2) in enumerate(zip(first, second)):
        assert np.array_equal(a.solve(t1).x, expected[k]), k
        b.solve(t2)


def test_a_solver_collected_unloads_and_removes_its_copy():
    qp = tracking_qp(True)
    qp.solve(thetas_tracking(np.random.default_rng(2), 1)[0])
    copy = qp._compiled_osqp._path
    assert copy.is_file()
    qp.reset()                                 # unloaded and loaded again: the same file
    assert copy.is_file()
    del qp
    gc.collect()                               # (a ParametricQP holds its bound methods: a cycle)
    assert not copy.exists()


def test_without_a_compiler_the_qp_warns_and_solves_through_python(monkeypatch, tmp_path):
    failing = tmp_path / "cc"
    failing.write_text("#!/bin/sh\nexit 1\n")
    failing.chmod(0o755)
    monkeypatch.setenv("CC", str(failing))
    monkeypatch.setenv("SOFTCTL_NO_CACHE", "1")
    from softctl.solvers import _osqp_compiled
    monkeypatch.setattr(_osqp_compiled, "_BUILT", {})    # what this process built: forgotten
    with pytest.warns(RuntimeWarning, match="OSQP's Python interface"):
        qp = tracking_qp(True, ds=1, da=2, rate=0.25)
    assert qp._compiled_osqp is None
    theta = np.array([1.0, 0.5, 0.1, 0.0, 0.0])
    assert qp.solve(theta).ok


@pytest.mark.parametrize("kind", ["jacobian", "mpc"])
def test_the_controllers_run_the_same_with_the_qp_compiled_or_not(kind):
    """A closed-loop run on the finger (one run from construction: no reset in between), every
    action the same bit for bit."""
    import softctl
    from softctl.experiment import make_controller
    from softctl.models import PseudoRigidFinger
    finger = PseudoRigidFinger()
    options = {"form": "qp"} if kind == "jacobian" else {"data": softctl.babble(finger, 5000, seed=1)}
    task = softctl.tasks.sine_steps()
    runs = []
    for compiled in (True, False):
        controller = make_controller(kind, finger, compiled_qp=compiled, **options)
        assert (controller.qp._compiled_osqp is not None) is compiled
        runs.append(softctl.run(finger, controller, task))
    assert runs[0].a.shape[0] > 100
    assert np.array_equal(runs[0].a, runs[1].a)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="os.fork")
def test_a_forked_child_resets_from_a_copy_of_its_own_and_leaves_the_parents():
    """A controller built before a fork: the child's reset and clean-up must not take the
    parent's copy of the library away (the parent resets from it later)."""
    rng = np.random.default_rng(4)
    thetas = thetas_tracking(rng, 12)
    expected = [x.x for x in (lambda q: [q.solve(t) for t in thetas])(tracking_qp(False))]
    qp = tracking_qp(True)
    for t in thetas[:5]:
        qp.solve(t)
    other = tracking_qp(True)
    parents = qp._compiled_osqp._path, other._compiled_osqp._path
    pid = os.fork()
    if pid == 0:          # the child: reset one and solve, drop both (the other never reset)
        code = 1
        try:
            qp.reset()
            ok = qp._compiled_osqp._path not in parents and all(
                np.array_equal(qp.solve(t).x, e) for t, e in zip(thetas, expected))
            del qp, other
            gc.collect()
            code = 0 if ok else 1
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert all(p.is_file() for p in parents)           # the child left the parent's copies
    for solver in (qp, other):
        solver.reset()
        for t, e in zip(thetas, expected):
            assert np.array_equal(solver.solve(t).x, e)
