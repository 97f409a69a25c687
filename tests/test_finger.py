"""The pseudo-rigid finger: range, symmetry, stiffness, integrator, noise, bad input."""

import numpy as np
import pytest

from softctl.models import PseudoRigidFinger
from softctl.models.finger import antagonistic_units


def settle(plant, a, steps=80):
    plant.reset()
    for _ in range(steps):
        s = plant.step([a])
    return float(s[0])


def test_steady_state_range_is_paper_range_and_symmetric():
    finger = PseudoRigidFinger()
    right, left = settle(finger, 1.0), settle(finger, -1.0)
    assert right == pytest.approx(131.9, rel=0.02)
    assert left == pytest.approx(-131.9, rel=0.02)
    assert right == pytest.approx(-left, abs=1e-6)


@pytest.mark.parametrize("a", [0.2, 0.5, -0.7])
def test_steady_state_matches_cc_statics(a):
    """At rest tau = k q: q = G a L / EI, and the tip of the arc is L (1 - cos q) / q."""
    finger = PseudoRigidFinger()
    p = finger.params
    q = p["actuation_gain"] * a * p["length"] / p["bending_stiffness"]
    expected_mm = 1000 * p["length"] * (1 - np.cos(q)) / q
    assert settle(finger, a) == pytest.approx(expected_mm, abs=1e-4)


def test_slow_mode_time_constant_is_damping_over_stiffness():
    """Heavily damped: the response to a small step is first order with tau = d L / EI = 0.5 s."""
    finger = PseudoRigidFinger()
    finger.reset()
    s = [finger.step([0.05])[0] for _ in range(60)]
    final = s[-1]
    t63 = (np.argmax(np.array(s) >= (1 - np.exp(-1)) * final) + 1) * finger.dt
    assert t63 == pytest.approx(0.5, abs=0.1)


def test_stiffer_finger_bends_less_without_rebuilding():
    finger = PseudoRigidFinger()
    step_function = finger.step_function
    default = settle(finger, 0.6)
    finger.set_params(bending_stiffness=0.8)
    stiffer = settle(finger, 0.6)
    finger.set_params(bending_stiffness=0.2)
    softer = settle(finger, 0.6)
    assert softer > default > stiffer > 0
    assert finger.step_function is step_function


def test_radau_agrees_with_cvodes():
    actions = np.random.default_rng(3).uniform(-1, 1, size=150)
    runs = {}
    for method in ("radau", "cvodes"):
        finger = PseudoRigidFinger(method=method)
        finger.reset()
        runs[method] = np.array([finger.step([a])[0] for a in actions])
    assert np.max(np.abs(runs["radau"] - runs["cvodes"])) < 1e-3  # mm


def test_gravity_parameter_changes_the_rest_shape():
    finger = PseudoRigidFinger(gravity=-9.81)   # hanging finger: gravity restores
    assert abs(settle(finger, 1.0)) < 131.9


def test_noise_is_seeded():
    a = PseudoRigidFinger(noise_std=0.5, seed=1)
    b = PseudoRigidFinger(noise_std=0.5, seed=1)
    xs = [a.step([0.3])[0] for _ in range(200)]
    ys = [b.step([0.3])[0] for _ in range(200)]
    assert xs == ys
    clean = PseudoRigidFinger()
    zs = [clean.step([0.3])[0] for _ in range(200)]
    assert np.std(np.array(xs) - np.array(zs)) == pytest.approx(0.5, rel=0.15)
    c = PseudoRigidFinger(noise_std=0.5)
    assert c.reset(seed=2)[0] != a.reset(seed=3)[0]


def test_antagonistic_units_eq_3_1():
    units = antagonistic_units()
    assert np.allclose(units(0.4).full().ravel(), [0.4, 0.0])
    assert np.allclose(units(-0.7).full().ravel(), [0.0, 0.7])
    assert np.allclose(units(0.0).full().ravel(), [0.0, 0.0])


@pytest.mark.parametrize("bad", [[np.nan], [1.5], [0.1, 0.2], [[0.1]]])
def test_bad_action_is_refused_and_state_kept(bad):
    finger = PseudoRigidFinger()
    finger.reset()
    finger.step([0.5])
    before = finger.state
    with pytest.raises(ValueError):
        finger.step(bad)
    assert np.array_equal(finger.state, before)


def test_unknown_parameter_is_refused():
    with pytest.raises(KeyError):
        PseudoRigidFinger(stifness=1.0)
    with pytest.raises(ValueError):
        PseudoRigidFinger(dt=0.0)


def test_dynamics_function_is_the_ode():
    finger = PseudoRigidFinger()
    xdot = finger.dynamics([0.0, 0.0], [1.0], list(finger.params.values())).full().ravel()
    p = finger.params
    # at rest only the actuation acts: qddot = G / B(0), B(0) = m L^2 / 16
    assert xdot[0] == 0
    assert xdot[1] == pytest.approx(p["actuation_gain"] / (p["mass"] * p["length"] ** 2 / 16), rel=1e-6)
