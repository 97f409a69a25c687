"""A user's own SymbolicModel: simulated as its own physics, discretised, named.

The models here are written in the test, not taken from softctl.models.
"""

import casadi as ca
import numpy as np
import pytest

from softctl.models import PneumaticManipulator, PseudoRigidFinger, SimulatedPlant, SymbolicModel


def first_order(k: float, n: int = 1) -> SymbolicModel:
    """``xdot = -k x + 50 a`` (k a constant in the expression, not a parameter), output x[0]."""
    x, a, unused = ca.SX.sym("x", n), ca.SX.sym("a"), ca.SX.sym("unused")
    xdot = -k * x + 50 * a
    return SymbolicModel(x=x, a=a, p=unused, ode=xdot, xdot=xdot, output=x[0],
                         parameters={"unused": 0.0}, x0=np.zeros(n))


def held(plant, a, seconds):
    plant.reset()
    for _ in range(int(round(seconds / plant.dt))):
        s = plant.step(a)
    return s


def test_two_user_models_of_the_same_shape_simulate_their_own_physics():
    # the defect of issue 33: step functions were cached by (class, key), and a user's model
    # had key "", so the second model below ran the first one's physics (10.0 for 50.0)
    fast = held(SimulatedPlant(first_order(5.0), dt=0.1), [1.0], 10.0)
    slow = held(SimulatedPlant(first_order(1.0), dt=0.1), [1.0], 10.0)
    wide = held(SimulatedPlant(first_order(1.0, n=2), dt=0.1), [1.0], 10.0)
    assert fast[0] == pytest.approx(10.0, rel=1e-6)
    assert slow[0] == pytest.approx(50.0 * (1 - np.exp(-10.0)), rel=1e-5)
    assert wide[0] == pytest.approx(slow[0], rel=1e-9)


def test_models_written_alike_share_a_digest_and_differ_in_any_coefficient():
    assert first_order(5.0).digest == first_order(5.0).digest
    assert first_order(5.0).digest != first_order(5.000001).digest
    assert PseudoRigidFinger().model.digest != PseudoRigidFinger(preset="paper").model.digest


def test_discrete_model_is_the_plants_own_step():
    plant = PneumaticManipulator(noise_std=0.0, pressure_noise=0.0)
    model = plant.discrete()
    plant.reset()
    x, p = plant.state, plant.param_vector
    rng = np.random.default_rng(3)
    for _ in range(20):
        a = rng.uniform(-1, 1, 2)
        x_next = model.F(x, a, p).full().ravel()
        s = plant.step(a)
        np.testing.assert_allclose(x_next, plant.state, atol=1e-12)
        np.testing.assert_allclose(model.h(x_next, p).full().ravel(), s, atol=1e-12)
        x = x_next
    # differentiable: the Jacobian through the collocation's rootfinder matches differences
    J = ca.Function("J", [model.F.mx_in(0)], [ca.jacobian(model.F(model.F.mx_in(0), [0.3, -0.2], p),
                                                           model.F.mx_in(0))])
    x0 = np.array([0.3, 0.1, 0.2, 0.0, 0.1, -0.05, 0.02, 0.0])
    analytic = J(x0).full()
    step = 1e-6
    numeric = np.column_stack([(model.F(x0 + step * e, [0.3, -0.2], p) - model.F(x0 - step * e, [0.3, -0.2], p))
                               .full().ravel() / (2 * step) for e in np.eye(8)])
    np.testing.assert_allclose(analytic, numeric, atol=1e-6)


def test_names_and_units():
    model = PneumaticManipulator().model
    assert model.state_names[:2] == ["p_I", "p_II"] and model.action_names == ["a_h", "a_v"]
    assert model.output_names == ["x", "y"] and model.units["fill_time"] == "s"
    finger = PseudoRigidFinger().model
    assert finger.state_names == ["q", "qdot"] and finger.units["q"] == "rad"
    with pytest.raises(ValueError, match="names"):
        SymbolicModel(x=ca.SX.sym("x", 2), a=ca.SX.sym("a"), p=ca.SX.sym("k"), ode=ca.SX.zeros(2),
                      xdot=ca.SX.zeros(2), output=ca.SX(0), parameters={"k": 1.0}, x0=np.zeros(2),
                      state_names=["only one"])


def pendulum_dae() -> SymbolicModel:
    """A damped pendulum in semi-explicit DAE form (its angular acceleration algebraic), driven
    by a torque ``2 a``, with a stiff first-order actuator lag: written here, not in softctl."""
    q, w, u = ca.SX.sym("q"), ca.SX.sym("w"), ca.SX.sym("u")
    acc, a, g = ca.SX.sym("acc"), ca.SX.sym("a"), ca.SX.sym("g")
    x = ca.vertcat(q, w, u)
    udot = (a - u) / 0.005                        # 5 ms against a 0.1 s step: stiff
    forces = 2 * u - 9.81 * g * ca.sin(q) - 0.4 * w
    return SymbolicModel(x=x, a=a, p=g, z=acc, ode=ca.vertcat(w, acc, udot), alg=1.3 * acc - forces,
                         xdot=ca.vertcat(w, forces / 1.3, udot), output=100 * ca.sin(q),
                         parameters={"g": 1.0}, x0=np.zeros(3))


@pytest.mark.parametrize("which", ["finger", "manipulator", "pendulum DAE"])
def test_irk_is_the_radau_step_and_its_jacobians(which):
    """method="irk" (fixed Newton steps, Jacobians from the last Newton matrix) against the
    simulator's rootfinder and against finite differences, over random states and actions."""
    model = {"finger": lambda: PseudoRigidFinger().model, "manipulator": lambda: PneumaticManipulator().model,
             "pendulum DAE": pendulum_dae}[which]()
    radau, irk = model.discrete(0.1), model.discrete(0.1, method="irk", newton_steps=4)
    p = radau.params()
    rng = np.random.default_rng(7)
    x = model.x0.copy()
    for _ in range(40):
        a = rng.uniform(-1, 1, radau.na)
        x_r, A_r, B_r = (np.array(v) for v in radau.linearisation(x, a, p))
        x_i, A_i, B_i = (np.array(v) for v in irk.linearisation(x, a, p))
        scale = 1 + np.abs(x_r).max()
        assert np.abs(x_i - x_r).max() < 1e-8 * scale
        assert np.allclose(np.array(irk.F(x, a, p)), x_i, rtol=0, atol=1e-14)
        assert np.abs(A_i - A_r).max() < 1e-6 * (1 + np.abs(A_r).max())
        assert np.abs(B_i - B_r).max() < 1e-6 * (1 + np.abs(B_r).max())
        h = 1e-6
        column = (np.array(irk.F(x, a + h * np.eye(radau.na)[0], p)) - np.array(irk.F(x, a - h * np.eye(radau.na)[0], p))) / (2 * h)
        assert np.allclose(column.ravel(), B_i[:, 0], atol=1e-5 * (1 + np.abs(B_i).max()))
        x = x_r.ravel()


def test_block_solve_against_numpy_on_random_block_triangular_systems():
    """block_solve over a matrix whose block triangular form has blocks of 1 to 5 rows, lower
    and upper, rows and columns shuffled, against numpy's dense solve."""
    from softctl.models.irk import block_solve, largest_block
    rng = np.random.default_rng(3)
    for trial in range(12):
        sizes = rng.integers(1, 6, size=rng.integers(1, 5))
        n = int(sizes.sum())
        M = np.zeros((n, n))
        edges = np.cumsum([0, *sizes])
        for b in range(len(sizes)):
            rows = slice(edges[b], edges[b + 1])
            M[rows, rows] = rng.normal(size=(sizes[b], sizes[b])) + 3 * np.eye(sizes[b])
            M[rows, : edges[b]] = rng.normal(size=(sizes[b], edges[b])) * (rng.random((sizes[b], edges[b])) < 0.5)
        if trial % 2:
            M = M.T                                       # upper block triangular
        rp, cp = rng.permutation(n), rng.permutation(n)
        M = M[np.ix_(rp, cp)]
        J = ca.SX.sym("J", ca.sparsify(ca.DM(M)).sparsity())
        B = ca.SX.sym("B", n, 3)
        f = ca.Function("f", [J, B], [block_solve(J, B)])
        rhs = rng.normal(size=(n, 3))
        assert largest_block(J.sparsity()) == max(sizes)   # dense blocks: none splits further
        got = np.array(f(M, rhs))
        assert np.allclose(got, np.linalg.solve(M, rhs), rtol=0, atol=1e-10), trial


@pytest.mark.parametrize("which", ["finger", "manipulator"])
def test_irk_block_solves_equal_the_sparse_qr(which, monkeypatch):
    """The two ways radau_newton solves its Newton systems (SX blocks of the block triangular
    form; CasADi's sparse QR, for models with large blocks) give the same step and Jacobians."""
    from softctl.models import irk
    model = {"finger": PseudoRigidFinger, "manipulator": PneumaticManipulator}[which]().model
    F_sx, lin_sx = irk.radau_newton(model, 0.1, 3)
    monkeypatch.setattr(irk, "LARGEST_SX_BLOCK", 0)
    F_qr, lin_qr = irk.radau_newton(model, 0.1, 3)
    assert F_sx.is_a("SXFunction") and F_qr.is_a("MXFunction")
    p = model.discrete(0.1).params()
    rng = np.random.default_rng(11)
    for _ in range(20):
        x = model.x0 + rng.normal(scale=0.1, size=model.x0.shape) * (1 + np.abs(model.x0))
        a = rng.uniform(-1, 1, model.a.numel())
        for u, v in zip(lin_sx(x, a, p), lin_qr(x, a, p)):
            assert np.allclose(np.array(u), np.array(v), rtol=1e-11, atol=1e-11)
        assert np.allclose(np.array(F_sx(x, a, p)), np.array(F_qr(x, a, p)), rtol=1e-11, atol=1e-11)


def test_irk_refuses_what_it_cannot_do():
    with pytest.raises(ValueError, match="newton_steps"):
        pendulum_dae().discrete(0.1, method="irk", newton_steps=0)
    with pytest.raises(ValueError, match="method must be one of"):
        pendulum_dae().discrete(0.1, method="euler")
