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
