"""The OCP layer (softctl.solvers.OCP) and NMPC on it, against known answers.

The models here are written in the tests: a linear system (the finite-horizon Riccati
recursion is its exact answer) and a user's nonlinear two-state plant.
"""

import casadi as ca
import numpy as np
import pytest

import softctl
from softctl.controllers import NMPC
from softctl.models import PneumaticManipulator, PseudoRigidFinger, SimulatedPlant, SymbolicModel
from softctl.solvers import OCP


def linear_problem(seed=0, nx=3, nu=2, N=8):
    rng = np.random.default_rng(seed)
    A, B = 0.5 * rng.normal(size=(nx, nx)), rng.normal(size=(nx, nu))
    x, u, p = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("p", 0)
    F = ca.Function("F", [x, u, p], [ca.DM(A) @ x + ca.DM(B) @ u])
    xs = ca.SX.sym("x", nx)
    h = ca.Function("h", [xs, ca.SX.sym("p", 0)], [xs[0]])
    Q, R, Qf = np.diag(rng.uniform(0.5, 2, nx)), np.diag(rng.uniform(0.2, 1, nu)), 3 * np.eye(nx)
    ocp = OCP(F=F, h=h, horizon=N)
    ocp.least_squares(ocp.x, Q)
    ocp.least_squares(ocp.u, R)
    ocp.least_squares(ocp.x, Qf, terminal=True)
    return ocp, A, B, Q, R, Qf, rng.normal(size=nx)


def riccati(A, B, Q, R, Qf, x0, N):
    """The finite-horizon LQR plan: P_N = Qf, K_k = (R + B'P B)^-1 B'P A, P_k = Q + A'P (A - B K)."""
    P, gains = Qf, []
    for _ in range(N):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A - B @ K)
        gains.append(K)
    x, plan = x0, []
    for K in reversed(gains):
        plan.append(-K @ x)
        x = A @ x + B @ plan[-1]
    return np.array(plan)


@pytest.mark.parametrize("method, options", [
    ("rti", {}), ("rti", {"condensed": False, "settings": {"eps_abs": 1e-12, "eps_rel": 1e-12}}),
    ("rti", {"backend": "qpsol"}), ("sqp", {}), ("ipopt", {})])
def test_an_unconstrained_linear_quadratic_ocp_is_the_riccati_solution(method, options):
    ocp, A, B, Q, R, Qf, x0 = linear_problem()
    expected = riccati(A, B, Q, R, Qf, x0, ocp.horizon)
    solution = ocp.solver(method, **options).solve(x0, np.zeros(2), np.zeros(1))
    assert solution.ok, solution.status
    np.testing.assert_allclose(solution.u, expected, atol=1e-8)


def test_sqp_iterated_converges_to_ipopts_solution_on_the_finger():
    # the finger's own model (Radau collocation through a rootfinder), bounds active
    plant = PseudoRigidFinger()
    ocp = OCP(plant.discrete(), horizon=10)
    ocp.least_squares(ocp.y - ocp.ref, 1.0)
    ocp.least_squares(ocp.u - ocp.u_prev, 0.1)
    ocp.least_squares(ocp.y - ocp.ref, 1.0, terminal=True)     # x_N is costed: every action matters
    ocp.bound_input(-0.6, 0.6)
    ocp.bound_rate(-0.25, 0.25)
    plant.reset()
    for _ in range(5):
        plant.step([0.2])
    x0, target = plant.state, np.array([120.0])          # beyond reach at |a| <= 0.6: bounds active
    # the QPs by qpOASES (active set, exact): the SQP's steps then fall below any tolerance,
    # where OSQP's stop at its own (1e-9)
    sqp = ocp.solver("sqp", tol=1e-10, max_iter=100, backend="qpsol").solve(x0, [0.2], target)
    ipopt = ocp.solver("ipopt").solve(x0, [0.2], target)
    assert sqp.ok and ipopt.ok, (sqp.status, ipopt.status)
    np.testing.assert_allclose(sqp.u, ipopt.u, atol=1e-6)
    np.testing.assert_allclose(sqp.x, ipopt.x, atol=1e-6)
    assert np.isclose(sqp.u.max(), 0.6, atol=1e-6)


def test_sqp_iterated_converges_to_ipopts_solution_on_the_manipulator():
    # 8 states, 2 actions, the plant's own reading: a Jacobian with structural zeros (the
    # chambers' pressures), the valves' max(0, a) switches
    plant = PneumaticManipulator(noise_std=0.0, pressure_noise=0.0)
    ocp = OCP(plant.discrete(), horizon=10)
    ocp.least_squares(ocp.y - ocp.ref, 1.0)
    ocp.least_squares(ocp.u - ocp.u_prev, 1.0)
    ocp.bound_input(-1, 1)
    plant.reset()
    for _ in range(30):
        plant.step([0.3, -0.2])
    x0 = plant.state
    solvers = {"sqp": ocp.solver("sqp", tol=1e-10, max_iter=100, backend="qpsol"), "ipopt": ocp.solver("ipopt")}
    for solver in solvers.values():
        solver.set(p=plant.param_vector)
    plans = {name: solver.solve(x0, [0.3, -0.2], np.array([12.0, -5.0])) for name, solver in solvers.items()}
    assert all(plan.ok for plan in plans.values()), {k: v.status for k, v in plans.items()}
    np.testing.assert_allclose(plans["sqp"].u, plans["ipopt"].u, atol=1e-6)
    np.testing.assert_allclose(plans["sqp"].x, plans["ipopt"].x, atol=1e-6)


def test_soft_output_bounds_keep_the_problem_feasible_and_hold_where_they_can():
    plant = PseudoRigidFinger()
    ocp = OCP(plant.discrete(), horizon=8)
    ocp.least_squares(ocp.y - ocp.ref, 1.0)
    ocp.least_squares(ocp.u - ocp.u_prev, 1.0)
    ocp.bound_input(-1, 1)
    ocp.soft_bound_output(-200.0, 30.0, penalty=1e3)
    plant.reset()
    x0 = plant.state
    for method in ("rti", "ipopt"):
        solver = ocp.solver(method)
        held = solver.solve(x0, [0.0], np.array([80.0]))     # the target lies past the bound
        assert held.ok, held.status
        assert held.y[1:, 0].max() <= 30.0 + 1e-5
        assert held.y[-1, 0] > 29.0                           # and the plan goes as far as it lets it
    # bounds no action can meet (the tip cannot leave 0 mm within one step by 50 mm): feasible
    impossible = OCP(plant.discrete(), horizon=5)
    impossible.least_squares(impossible.y - impossible.ref, 1.0)
    impossible.bound_input(-1, 1)
    impossible.soft_bound_output(50.0, 60.0, penalty=1e4)
    for method in ("rti", "ipopt"):
        solution = impossible.solver(method).solve(x0, [0.0], np.array([0.0]))
        assert solution.ok, solution.status
        assert np.isfinite(solution.u).all() and np.abs(solution.u).max() <= 1 + 1e-7
        # the L1 penalty (1e4 a mm) outweighs the tracking: full action towards the band, which
        # the first step cannot reach (its slack carries the violation)
        assert solution.u[0, 0] > 0.99 and solution.y[1, 0] < 50.0, (method, solution.y.ravel())
    # converged, the band holds from the second step on
    assert solution.y[2:, 0].min() > 50.0 - 1e-5 and solution.y[2:, 0].max() < 60.0 + 1e-5


def test_named_parameters_are_set_by_name_and_bad_input_is_refused():
    plant = PseudoRigidFinger()
    ocp = OCP(plant.discrete(), horizon=5)
    offset = ocp.parameter("offset")
    ocp.least_squares(ocp.y + offset - ocp.ref, 1.0)
    ocp.bound_input(-1, 1)
    solver = ocp.solver("rti")
    plant.reset()
    x0 = plant.state
    plain = solver.solve(x0, [0.0], np.array([40.0])).u.copy()
    solver.reset()
    shifted = solver.solve(x0, [0.0], np.array([50.0]), offset=10.0).u        # y + 10 -> 50 is y -> 40
    np.testing.assert_allclose(shifted, plain, atol=1e-7)
    solver.set(damping=2.0)
    assert solver.parameters["damping"] == 2.0 and solver.parameters["offset"] == 10.0
    with pytest.raises(KeyError, match="unknown parameter"):
        solver.set(stiffness=1.0)
    with pytest.raises(ValueError):
        solver.solve(np.zeros(3), [0.0], np.array([40.0]))
    with pytest.raises(ValueError):
        solver.solve(x0, [0.0], np.array([np.nan]))
    with pytest.raises(ValueError, match="not the OCP's"):
        ocp.least_squares(ca.SX.sym("stranger"), 1.0)
    with pytest.raises(ValueError, match="no cost"):
        OCP(plant.discrete(), horizon=3).solver("rti")


def pendulum_like() -> SymbolicModel:
    """A user's model, not softctl's: a damped nonlinear oscillator driven by a, y = 40 sin(x0)."""
    x, a = ca.SX.sym("x", 2), ca.SX.sym("a")
    k, c = ca.SX.sym("k"), ca.SX.sym("c")
    xdot = ca.vertcat(x[1], -k * ca.sin(x[0]) - c * x[1] + 6.0 * a)
    return SymbolicModel(x=x, a=a, p=ca.vertcat(k, c), ode=xdot, xdot=xdot, output=40 * ca.sin(x[0]),
                         parameters={"k": 4.0, "c": 3.0}, x0=np.zeros(2), state_names=["angle", "rate"],
                         units={"angle": "rad", "rate": "rad/s", "k": "1/s^2", "c": "1/s"})


def test_a_users_model_gets_a_simulator_an_ekf_and_an_nmpc_that_tracks():
    plant = SimulatedPlant(pendulum_like(), dt=0.05, noise_std=0.05, seed=1)
    task = softctl.tasks.holds([15.0, -20.0, 5.0], hold=4.0, dt=0.05)
    controller = NMPC(plant, horizon=15, r_weight=0.1, measurement_noise=0.05)
    result = softctl.run(plant, controller, task, seed=1)
    # each hold's second quarter to its last 0.75 s: settled, and before the preview of the
    # next target (15 steps) makes the plan move early
    settled = np.concatenate([np.arange(k * 80 + 40, k * 80 + 65) for k in range(3)])
    assert result.info["qp_failures"] == 0
    assert result.error[settled].mean() < 0.2, result.error[settled].mean()


def test_nmpc_is_offset_free_under_a_20_percent_gain_mismatch():
    """The finger's actuation gain 20 % off in the controller's model: the output disturbance
    the EKF estimates takes the steady error on held targets below 0.05 mm (each 15 s hold
    from 10 s on, before the preview of the next target, 1 s ahead, moves the plan)."""
    plant = PseudoRigidFinger()
    wrong = dict(plant.params, actuation_gain=0.8 * plant.params["actuation_gain"])
    task = softctl.tasks.holds([30.0, -50.0, 70.0], hold=15.0)
    steady = []
    for disturbance in (True, False):
        controller = NMPC(plant, params=wrong, disturbance=disturbance, horizon=10)
        result = softctl.run(plant, controller, task)
        steady.append(max(result.error[k * 150 + 100: k * 150 + 138].mean() for k in range(3)))
    assert steady[0] < 0.05, steady
    assert steady[1] > 10 * steady[0], steady        # without it, the mismatch shows


def test_nmpc_is_offset_free_on_the_manipulator_under_a_20_percent_pressure_gain_mismatch():
    """The issue's case: the controller's model has 0.8x the manipulator's pressure gain; held
    targets, noise-free (the steady error is the offset, not the tracker's noise): below
    0.05 mm with the output disturbance. (Without it the error vanishes too: the model's
    Bouc-Wen states are integrating modes, poles at 1, which the EKF moves to absorb the
    offset. The finger, with none, shows the difference: the test above.)"""
    plant = PneumaticManipulator(noise_std=0.0, pressure_noise=0.0)
    wrong = dict(plant.params, pressure_gain=0.8 * plant.params["pressure_gain"])
    targets = [[10.0, -5.0], [-15.0, 8.0], [5.0, 12.0]]
    task = softctl.tasks.Task("holds", np.vstack([np.repeat([t], 150, axis=0) for t in targets]
                                                 + [np.array([targets[-1]])]), plant.dt)
    controller = NMPC(plant, params=wrong, disturbance=True, horizon=10, r_weight=1.0)
    result = softctl.run(plant, controller, task)
    assert result.info["qp_failures"] == 0
    steady = max(result.error[k * 150 + 100: k * 150 + 138].mean() for k in range(3))
    assert steady < 0.05, steady
    assert result.error[:20].max() > 1.0          # the targets are steps: there was an error to remove


def test_a_failed_solve_holds_the_last_action_and_is_counted():
    """OSQP allowed one iteration cannot solve the QP: each act returns the documented safe
    action (the last one: zeros from the start) and the failures are counted."""
    plant = PseudoRigidFinger()
    controller = NMPC(plant, horizon=5, solver_options={"settings": {"max_iter": 1}})
    s = plant.reset()
    controller.reset(s)
    for _ in range(5):
        a = controller.act(s, np.array([50.0]))
        assert np.array_equal(a, np.zeros(1))
        s = plant.step(a)
    assert controller.qp.n_failures == 5 and controller.qp.n_solves == 5


def test_a_step_without_parameters_or_with_more_outputs_takes_its_first_output():
    x, u = ca.MX.sym("x", 2), ca.MX.sym("u")
    F = ca.Function("F", [x, u], [ca.vertcat(0.9 * x[0] + u, 0.8 * x[1] + x[0]), x])     # no p; two outputs
    xs = ca.SX.sym("x", 2)
    ocp = OCP(F=F, h=ca.Function("h", [xs], [xs[1]]), horizon=4)
    ocp.least_squares(ocp.y - ocp.ref, 1.0)
    ocp.least_squares(ocp.u, 0.1)
    plans = [ocp.solver(m).solve(np.zeros(2), [0.0], np.array([1.0])).u for m in ("rti", "ipopt")]
    np.testing.assert_allclose(plans[0], plans[1], atol=1e-7)
    assert abs(plans[0][0, 0]) > 0.1


def test_reset_forgets_an_initial_guess():
    ocp, *_rest, x0 = linear_problem()
    solver = ocp.solver("rti", backend="qpsol")
    cold = solver.solve(x0, np.zeros(2), np.zeros(1)).u
    solver.initial_guess(np.full((ocp.horizon + 1, 3), 5.0), np.full((ocp.horizon, 2), 2.0))
    solver.reset()
    np.testing.assert_allclose(solver.solve(x0, np.zeros(2), np.zeros(1)).u, cold, atol=1e-12)


def test_nmpc_takes_a_parameter_dict_over_the_plants_current_values():
    plant = PseudoRigidFinger()
    plant.set_params(damping=2.0)
    controller = NMPC(plant, horizon=3, params={"mass": 0.03})
    named = dict(zip(plant.params, controller.params))
    assert named["damping"] == 2.0 and named["mass"] == 0.03


def test_nmpc_stays_within_bounds_that_exclude_rest():
    plant = PseudoRigidFinger()
    controller = NMPC(plant, horizon=3, action_bounds=(0.2, 1.0))
    s = plant.reset()
    controller.reset(s)
    for measured in (s, None, np.array([np.nan]), s + 3.0):
        a = controller.act(measured, np.array([60.0]))
        assert 0.2 <= a[0] <= 1.0
