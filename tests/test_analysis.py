"""softctl.analysis against known answers and python-control's own computations."""

import casadi as ca
import control as ct
import numpy as np
import pytest

import softctl
from softctl import analysis
from softctl.controllers import AdapJ, Jacobian
from softctl.models import PseudoRigidFinger


def plant_as_system(plant):
    """The ARX test plant s_{t+1} = Al s_t + Bl a_t + Gl a_{t-1} as a StateSpace (state [s_t, a_{t-1}])."""
    ds, da = plant.state_dim, plant.action_dim
    A = np.block([[plant.Al, plant.Gl], [np.zeros((da, ds)), np.zeros((da, da))]])
    B = np.vstack([plant.Bl, np.eye(da)])
    C = np.hstack([np.eye(ds), np.zeros((ds, da))])
    return ct.ss(A, B, C, np.zeros((ds, da)), plant.dt)


@pytest.mark.parametrize("fixture", ["arx_1d", "arx_2d"])
def test_implied_model_is_the_plant_and_the_loop_is_deadbeat(fixture, request):
    plant = request.getfixturevalue(fixture)
    adapj = AdapJ(*plant.inverse())
    implied = analysis.implied_plant(adapj, plant.dt)
    truth = plant_as_system(plant)
    for A, B in ((implied.A, truth.A), (implied.B, truth.B), (implied.C, truth.C)):
        assert np.allclose(A, B, atol=1e-9)
    loop = analysis.closed_loop(adapj, truth)
    assert loop.stable
    # deadbeat: s_{t+1} = sd_{t+1}, i.e. the closed loop is a pure one-step delay
    ds = plant.state_dim
    T = np.arange(12) * plant.dt
    sd = np.random.default_rng(0).normal(size=(ds, T.size))
    y = ct.forced_response(loop.system, T, sd).outputs.reshape(ds, -1)
    assert np.allclose(y[:, 1:], sd[:, :-1], atol=1e-9)
    # closed-loop poles: 0 (deadbeat), and the controller's own (eig B0), which the
    # plant's zeros cancel in the input-output map
    B0_poles = np.linalg.eigvals(adapj.B0)
    for p in loop.poles:
        assert abs(p) < 1e-6 or np.min(np.abs(B0_poles - p)) < 1e-6


def test_controller_system_poles_and_dcgain_agree_with_python_control():
    rng = np.random.default_rng(1)
    A0, A1, B0 = rng.normal(size=(2, 2)), rng.normal(size=(2, 2)), 0.5 * rng.normal(size=(2, 2))
    K = analysis.controller_system((A0, A1, B0), 0.1)
    assert np.allclose(np.sort_complex(K.poles()), np.sort_complex(np.linalg.eigvals(B0)))
    # steady state of a_t = A0 sd + A1 s + B0 a: a = (I - B0)^-1 [A0 A1] u
    expected = np.linalg.solve(np.eye(2) - B0, np.hstack([A0, A1]))
    assert np.allclose(ct.dcgain(K), expected)
    # the same law through python-control's transfer functions
    assert np.allclose(np.sort_complex(ct.ss2tf(K[0, 0]).poles()),
                       np.sort_complex(ct.ss(K[0, 0]).poles()))
    assert analysis.is_stable(K) == bool(np.all(np.abs(np.linalg.eigvals(B0)) < 1))


def test_implied_plant_dcgain_and_zeros_1d():
    adapj = AdapJ([[1 / 30]], [[-0.8 / 30]], [[6 / 30]])
    P = analysis.implied_plant(adapj, 0.1)
    # steady state: (A0 + A1) s = (1 - B0) a
    assert ct.dcgain(P) == pytest.approx((1 - 0.2) / (0.2 / 30))
    assert np.allclose(np.sort(np.real(P.poles())), np.sort([0.0, 0.8]))
    assert np.allclose(np.real(P.zeros()), [0.2])      # s_{t+1} = 30 (a_t - 0.2 a_{t-1}) + ...: zero at B0


def test_singular_a0_raises_and_non_square_warns():
    with pytest.raises(np.linalg.LinAlgError):
        analysis.implied_plant(([[0.0]], [[0.1]], [[0.2]]), 0.1)
    with pytest.warns(UserWarning, match="pseudo-inverse"):
        analysis.implied_plant((np.ones((2, 1)), np.ones((2, 1)), np.eye(2) * 0.1), 0.1)


def test_jacobian_controller_lies_on_the_manifold():
    J = np.array([[20.0, 3.0], [-2.0, 25.0]])
    jac = Jacobian(J)
    Jinv = np.linalg.inv(jac.J)
    distance, nearest = analysis.jacobian_distance((Jinv, -Jinv, np.eye(2)))
    assert distance == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(nearest["J"], J)
    distance, nearest = analysis.jacobian_distance(([[2.89]], [[-1.86]], [[-0.55]]))   # the paper's
    assert distance == pytest.approx(np.sqrt(1.03**2 / 2 + 1.55**2))
    assert nearest["A0"][0, 0] == pytest.approx((2.89 + 1.86) / 2)


def test_arx_identification_recovers_a_known_model(arx_2d):
    data = softctl.babble(arx_2d, 400, seed=2)
    model = analysis.identify_arx(data, state_order=1, action_order=2)
    assert np.allclose(model.Theta[0], arx_2d.Al, atol=1e-9)
    assert np.allclose(model.Psi[0], arx_2d.Bl, atol=1e-9)
    assert np.allclose(model.Psi[1], arx_2d.Gl, atol=1e-9)
    assert np.all(model.fit_percent > 99.999)
    assert np.allclose(ct.dcgain(model.ss), ct.dcgain(plant_as_system(arx_2d)))
    assert model.tf.ninputs == 2 and model.tf.noutputs == 2


def test_closed_loop_margins_and_step_on_the_finger():
    finger = PseudoRigidFinger()
    data = softctl.babble(finger, 1000, seed=0)
    adapj = AdapJ.fit(data)
    model = analysis.identify_arx(data)
    loop = analysis.closed_loop(adapj, model.ss)
    assert loop.stable and loop.margins["gain_margin"] > 1
    assert loop.step_info["SteadyStateValue"] == pytest.approx(1.0, rel=0.05)


def test_parameter_trajectories_from_a_run():
    finger = PseudoRigidFinger()
    adapj = AdapJ.fit(softctl.babble(finger, 100, seed=0), trust_radius=1e-3)
    result = softctl.run(finger, adapj, softctl.tasks.sine(60, 10, 20))
    traj = analysis.parameter_trajectories(result)
    assert traj["A0"].shape == (201, 1, 1)
    assert np.allclose(traj["A0"][-1], adapj.A0) and np.allclose(traj["B0"][-1], adapj.B0)


def test_exported_functions_save_load_and_generate(tmp_path):
    adapj = AdapJ([[0.03]], [[-0.025]], [[0.1]])
    f = analysis.adapj_function(adapj)
    f.save(str(tmp_path / "adapj.casadi"))
    g = ca.Function.load(str(tmp_path / "adapj.casadi"))
    adapj.reset(np.array([5.0]))
    adapj.learn = False
    a = adapj.act(np.array([5.0]), np.array([10.0]))
    assert float(g(10.0, 5.0, 0.0)) == pytest.approx(a[0])
    finger = PseudoRigidFinger()
    step = analysis.plant_function(finger)
    out = step([0.1, 0.0], [0.5], list(finger.params.values()), 0.1).full().ravel()
    finger.reset()
    finger._x = np.array([0.1, 0.0])
    assert np.allclose(out[2:], finger.step([0.5]), atol=1e-9)
    cg = ca.CodeGenerator("finger_step.c")
    cg.add(step)
    cg.generate(str(tmp_path) + "/")
    assert (tmp_path / "finger_step.c").stat().st_size > 1000


def test_a_channel_too_slow_to_rise_within_the_horizon_has_no_step_info_not_a_crash():
    """A live rig run's identified loop had a stable channel that had not reached 90 % of its
    final value at the horizon's end: python-control's step_info raised IndexError, and
    ``softctl analyze`` failed. The channel has no step info (None); the others keep theirs."""
    T = np.arange(10) * 0.1
    slow = ct.ss([[0.999]], [[1.0]], [[1.0]], [[0.0]], 0.1)
    assert analysis._step_info(slow, T) is None
    both = ct.ss(np.diag([0.999, 0.5]), np.eye(2), np.eye(2), np.zeros((2, 2)), 0.1)
    info = analysis._step_info(both, T)
    assert info[0][0] is None and info[0][1] is None and info[1][0] is None
    assert info[1][1]["SteadyStateValue"] == pytest.approx(2.0, rel=1e-3)
