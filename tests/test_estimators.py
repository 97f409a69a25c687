"""The EKF and MHE (softctl.estimators): known answers on a linear model, consistency on the
manipulator, the output disturbance, missing and bad data, compiled against interpreted."""

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import solve_discrete_are
from scipy.stats import chi2

from softctl.estimators import EKF, MHE
from softctl.models import PneumaticManipulator, PseudoRigidFinger, SymbolicModel
from softctl.models.pneumatic import chamber_levels

# -- a linear model and its Kalman filter, written independently of softctl.estimators --------
Q_LIN = np.array([[1e-4, 2e-5], [2e-5, 1e-3]])
R_LIN = np.array([[0.01]])
P0_LIN = np.diag([0.1, 0.5])
STIFFNESS = 6.0                      # 1/s^2, over the model's default of 4


@pytest.fixture(scope="module")
def linear():
    """``xdot = [[0, 1], [-k, -0.8]] x + [0, 2] a``, ``y = x_0``, over 0.1 s, with its discrete
    ``A_d, B_d`` (the Jacobians of ``F``: Radau IIA is not exp(A dt)) and ``C``."""
    x, a, k = ca.SX.sym("x", 2), ca.SX.sym("a"), ca.SX.sym("k")
    rhs = ca.vertcat(x[1], -k * x[0] - 0.8 * x[1] + 2.0 * a)
    model = SymbolicModel(x=x, a=a, p=k, ode=rhs, xdot=rhs, output=x[0], parameters={"k": 4.0},
                          x0=np.zeros(2)).discrete(0.1)
    p = model.params({"k": STIFFNESS})
    xs, As = ca.MX.sym("x", 2), ca.MX.sym("a")
    step = model.F(xs, As, p)
    jac = ca.Function("jacobians", [xs, As], [ca.jacobian(step, xs), ca.jacobian(step, As)])
    A_d, B_d = (m.full() for m in jac(0, 0))
    rng = np.random.default_rng(0)
    for _ in range(3):               # F is linear: the comparison below is with the exact filter
        x0, a0 = rng.normal(size=2), rng.normal()
        assert np.allclose(model.F(x0, a0, p).full().ravel(), A_d @ x0 + B_d[:, 0] * a0, rtol=0, atol=1e-12)
    return model, A_d, B_d, np.array([[1.0, 0.0]])


def kalman_step(A, B, C, Q, R, x, P, a, y):
    """One step of the textbook Kalman filter (predict if ``a`` is given, update unless ``y`` is
    NaN); the update in its short form ``P = (I - K C) P``."""
    if a is not None:
        x, P = A @ x + B @ np.atleast_1d(a), A @ P @ A.T + Q
    if np.isfinite(y).all():
        S = C @ P @ C.T + R
        K = P @ C.T @ np.linalg.inv(S)
        x, P = x + K @ (y - C @ x), (np.eye(len(x)) - K @ C) @ P
    return x, P


def linear_data(model, A, B, T, seed, missing=()):
    """Actions and measurements of the linear model with Q_LIN, R_LIN noise; NaN at ``missing``."""
    rng = np.random.default_rng(seed)
    x, actions, ys = rng.multivariate_normal(np.zeros(2), P0_LIN), [], []
    for t in range(T + 1):
        if t > 0:
            a = np.array([np.sin(0.4 * t)])
            x = A @ x + B @ a + rng.multivariate_normal(np.zeros(2), Q_LIN)
            actions.append(a)
        y = x[:1] + rng.normal(0, np.sqrt(R_LIN[0, 0]), 1)
        ys.append(np.full(1, np.nan) if t in missing else y)
    return [None] + actions, ys


def test_ekf_is_the_kalman_filter_on_a_linear_model(linear):
    model, A, B, C = linear
    ekf = EKF(model, Q_LIN, R_LIN, params={"k": STIFFNESS}, x0=[0.2, -0.1], P0=P0_LIN)
    actions, ys = linear_data(model, A, B, 40, seed=1, missing={0, 7, 8, 20})
    x, P = np.array([0.2, -0.1]), P0_LIN
    for a, y in zip(actions, ys):
        x_prior, P_prior = (x, P) if a is None else (A @ x + B @ a, A @ P @ A.T + Q_LIN)
        x, P = kalman_step(A, B, C, Q_LIN, R_LIN, x, P, a, y)
        assert np.allclose(ekf.step(a, y), x, rtol=0, atol=1e-10)
        assert np.allclose(ekf.P, P, rtol=0, atol=1e-10)
        if np.isfinite(y).all():
            S = C @ P_prior @ C.T + R_LIN
            assert np.allclose(ekf.innovation_covariance, S, rtol=0, atol=1e-10)
            assert np.allclose(ekf.innovation, y - C @ x_prior, rtol=0, atol=1e-10)
            assert ekf.nis == pytest.approx(((y - C @ x_prior) ** 2 / S[0, 0]).item(), abs=1e-9)
        else:
            assert np.isnan(ekf.nis) and np.isnan(ekf.innovation).all()


def test_ekf_reaches_the_steady_state_kalman_gain(linear):
    model, A, B, C = linear
    ekf = EKF(model, Q_LIN, R_LIN, params=model.params({"k": STIFFNESS}), P0=P0_LIN)
    actions, ys = linear_data(model, A, B, 400, seed=2)
    for a, y in zip(actions, ys):
        ekf.step(a, y)
    prior = solve_discrete_are(A.T, C.T, Q_LIN, R_LIN)        # P- at steady state
    gain = prior @ C.T @ np.linalg.inv(C @ prior @ C.T + R_LIN)
    posterior = (np.eye(2) - gain @ C) @ prior
    assert np.allclose(ekf.P, posterior, rtol=0, atol=1e-10)
    assert np.allclose(ekf.innovation_covariance, C @ prior @ C.T + R_LIN, rtol=0, atol=1e-10)
    assert np.allclose(ekf.P @ C.T @ np.linalg.inv(R_LIN), gain, rtol=0, atol=1e-10)   # K = P+ C^T R^-1


def test_predict_then_update_is_one_step(linear):
    model, *_ = linear
    one, two = (EKF(model, Q_LIN, R_LIN, x0=[0.3, 0.0], P0=P0_LIN) for _ in range(2))
    for a, y in [([0.5], [0.2]), ([-0.2], [0.1]), ([0.1], [0.3])]:
        one.step(a, y)
        two.predict(a)
        assert np.isnan(two.nis)
        two.update(y)
        assert np.array_equal(one.x, two.x) and np.array_equal(one.P, two.P) and one.nis == two.nis
    one.reset()
    assert np.array_equal(one.x, [0.3, 0.0]) and np.array_equal(one.P, P0_LIN) and np.isnan(one.nis)


@pytest.mark.parametrize("missing", [None, [np.nan]])
def test_a_missing_measurement_predicts_only(linear, missing):
    model, A, B, C = linear
    ekf = EKF(model, Q_LIN, R_LIN, params={"k": STIFFNESS}, x0=[0.3, 0.0], P0=P0_LIN)
    ekf.step(None, [0.25])
    x, P = ekf.x, ekf.P
    assert ekf.step([0.5], missing) == pytest.approx(A @ x + B[:, 0] * 0.5, abs=1e-12)
    assert np.allclose(ekf.P, A @ P @ A.T + Q_LIN, rtol=0, atol=1e-12)
    assert ekf.P[0, 0] > 1.2 * P[0, 0]                          # the measured state: less certain
    assert np.isnan(ekf.nis) and np.isnan(ekf.innovation_covariance).all()
    x, P = ekf.x, ekf.P
    ekf.update(missing)                                         # the update alone: nothing
    assert np.array_equal(ekf.x, x) and np.array_equal(ekf.P, P)


def test_bad_input_raises_and_leaves_the_estimate(linear):
    model, *_ = linear
    ekf = EKF(model, Q_LIN, R_LIN, x0=[0.3, 0.0], P0=P0_LIN)
    ekf.step(None, [0.25])
    x, P = ekf.x, ekf.P
    for a, y in [([0.1, 0.2], [0.3]), ([0.1], [0.3, 0.4]), ([0.1], [np.inf]), ([np.nan], [0.3]),
                 (np.ones((1, 1)), [0.3])]:
        with pytest.raises(ValueError):
            ekf.step(a, y)
        assert np.array_equal(ekf.x, x) and np.array_equal(ekf.P, P)
    with pytest.raises(ValueError):
        ekf.predict([np.inf])
    with pytest.raises(ValueError):
        ekf.update([[0.1]])
    assert np.array_equal(ekf.x, x) and np.array_equal(ekf.P, P)


def test_a_model_failure_raises_and_leaves_the_estimate(linear):
    model, *_ = linear
    ekf = EKF(model, Q_LIN, R_LIN, x0=[1e308, 1e308], P0=P0_LIN)      # A x overflows
    with pytest.raises(FloatingPointError):
        ekf.step([0.0], [0.0])
    assert np.array_equal(ekf.x, [1e308, 1e308]) and np.array_equal(ekf.P, P0_LIN)
    ekf.reset(x0=[0.1, 0.0])                                           # and it goes on
    assert np.isfinite(ekf.step([0.0], [0.1])).all()


@pytest.mark.parametrize("kwargs, error", [
    ({"Q": np.ones((3, 3))}, "Q must be an"),
    ({"Q": [[1e-4, 1e-5], [0.0, 1e-4]]}, "symmetric"),
    ({"Q": [1e-4, -1e-4]}, "positive semi-definite"),
    ({"R": 0.0}, "positive definite"),
    ({"P0": [1.0, np.nan]}, "finite"),
    ({"x0": [0.0, 0.0, 0.0]}, "x0 must have shape"),
    ({"params": [1.0, 2.0]}, "params must have shape"),
    ({"disturbance_q": 1e-3}, "disturbance=False"),
])
def test_the_constructor_rejects_bad_settings(linear, kwargs, error):
    settings = {"Q": Q_LIN, "R": R_LIN, **kwargs}
    with pytest.raises(ValueError, match=error):
        EKF(linear[0], settings.pop("Q"), settings.pop("R"), **settings)


def test_an_unknown_parameter_name_is_refused(linear):
    with pytest.raises(KeyError, match="stiffnes"):
        EKF(linear[0], Q_LIN, R_LIN, params={"stiffnes": 1.0})


# -- the manipulator: the NIS of a long run against its chi-square band -------------------------
PRESSURE_NOISE, TRACKER_NOISE, RUN = 0.05, 0.2, 1000


def manipulator_ekf(plant, **kwargs):
    """The EKF told the plant's noise: R from the tracker's, Q on the two chambers the actions
    below keep open (I and III: a in [0.3, 0.7]^2) from the pressure kicks' rms per period."""
    q = (plant.pressure_noise * np.sqrt(plant.dt / 0.1)) ** 2
    return EKF(plant.discrete(), np.diag([q, 0, q, 0, 0, 0, 0, 0]), plant.noise_std**2 * np.ones(2),
               params=plant.param_vector, P0=1e-12 * np.ones(8), **kwargs)


def mean_nis_and_band(nis):
    n = len(nis)
    return np.mean(nis), chi2.ppf([0.025, 0.975], n * 2) / n


def test_ekf_nis_lies_in_its_chi_square_band_on_the_manipulator():
    """The manipulator's noise law run on its own step: each period the chambers whose valve is
    open take a Gaussian kick (clipped to [0, 1], never reached here: 0.3-0.7 is more than 5
    kicks' rms from either end), then ``F``, then the tracker's noise. The kick lands at the
    period's start; ``h`` does not read the pressures, so on the kicked state that is the EKF's
    ``x+ = F(x) + w``. Actions change every period: held, the bending rests where Bouc-Wen's
    sign switch makes the model least linear (the NIS of held actions sat at 2.1-2.2)."""
    plant = PneumaticManipulator(noise_std=TRACKER_NOISE, pressure_noise=PRESSURE_NOISE)
    ekf = manipulator_ekf(plant)
    p, rng = plant.param_vector, np.random.default_rng(0)
    rms = plant.pressure_noise * np.sqrt(plant.dt / 0.1)
    x = plant.model.x0.copy()
    ekf.step(None, plant.output_function(x, p).full().ravel() + rng.normal(0, plant.noise_std, 2))
    nis = []
    for _ in range(RUN):
        a = rng.uniform(0.3, 0.7, 2)
        x[:4] = np.clip(x[:4] + rng.normal(0, rms, 4) * (chamber_levels(a) > 0), 0.0, 1.0)
        out = plant.step_function(x, a, p, plant.dt).full().ravel()
        x, s = out[:8], out[8:] + rng.normal(0, plant.noise_std, 2)
        ekf.step(a, s)
        nis.append(ekf.nis)
    mean, (low, high) = mean_nis_and_band(nis)
    assert low < mean < high, f"mean NIS {mean:.3f} outside [{low:.3f}, {high:.3f}]"


@pytest.mark.xfail(strict=True, reason=(
    "PneumaticManipulator.step kicks every chamber whose pressure is > 0, and a vented chamber's "
    "collocation solve leaves it at +-1e-22 about half the time: it takes kicks clipped at 0, a "
    "rectified, biased noise no Gaussian Q describes (with kicks on open valves only, the test "
    "above, the NIS is in its band). Passes once the plant kicks only chambers whose valve is open."))
def test_ekf_nis_on_the_manipulators_own_step():
    plant = PneumaticManipulator(noise_std=TRACKER_NOISE, pressure_noise=PRESSURE_NOISE, seed=0)
    ekf, rng = manipulator_ekf(plant), np.random.default_rng(0)
    ekf.step(None, plant.reset())
    nis = []
    for _ in range(RUN):
        a = rng.uniform(0.3, 0.7, 2)
        ekf.step(a, plant.step(a))
        nis.append(ekf.nis)
    mean, (low, high) = mean_nis_and_band(nis)
    assert low < mean < high


@pytest.mark.parametrize("case", ["manipulator", "finger with disturbance"])
def test_compiled_and_interpreted_filters_agree(case):
    if case == "manipulator":
        plant = PneumaticManipulator(noise_std=TRACKER_NOISE, pressure_noise=PRESSURE_NOISE, seed=3)
        compiled, interpreted = (manipulator_ekf(plant, compiled=flag) for flag in (True, False))
    else:
        plant = PseudoRigidFinger(noise_std=0.5, seed=3)
        compiled, interpreted = (EKF(plant.discrete(), [1e-6, 1e-4], 0.25, disturbance=True, compiled=flag)
                                 for flag in (True, False))
    rng = np.random.default_rng(3)
    s = plant.reset()
    for t in range(12):
        a = None if t == 0 else rng.uniform(0.3, 0.7, plant.action_dim)
        if t > 0:
            s = plant.step(a)
        y = np.full_like(s, np.nan) if t == 5 else s
        assert np.allclose(compiled.step(a, y), interpreted.step(a, y), rtol=0, atol=1e-12)
        assert np.allclose(compiled.P, interpreted.P, rtol=0, atol=1e-12)
        assert compiled.nis == pytest.approx(interpreted.nis, rel=1e-10, nan_ok=True)
        assert np.allclose(compiled.d, interpreted.d, rtol=0, atol=1e-12)


def test_the_output_disturbance_estimates_a_constant_offset():
    """The finger seen through a tracker 5 mm off. With ``disturbance=True`` the EKF finds the
    offset to within 4 of its own standard deviations (sqrt(P_dd), about 0.08 mm here), and the
    state as well as the offset-free filter would; without, the offset goes into q."""
    plant, offset = PseudoRigidFinger(noise_std=0.5, seed=4), 5.0
    model, Q = plant.discrete(), [1e-6, 1e-4]
    ekf = EKF(model, Q, 0.25, disturbance=True, disturbance_q=1e-4, P0=Q + [100.0])   # offset unknown
    plain = EKF(model, Q, 0.25)
    s = plant.reset() + offset
    ekf.step(None, s)
    plain.step(None, s)
    for t in range(200):
        a = [0.6 * np.sin(0.1 * t)]
        s = plant.step(a) + offset
        ekf.step(a, s)
        plain.step(a, s)
    assert abs(ekf.d[0] - offset) < 4 * np.sqrt(ekf.P[2, 2])
    assert np.sqrt(ekf.P[2, 2]) < 0.15
    assert abs(ekf.x[0] - plant.state[0]) < 0.005                 # rad: ~0.5 mm at the tip
    assert abs(plain.x[0] - plant.state[0]) > 0.01
    assert np.array_equal(plain.d, [0.0])


# -- MHE -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("disturbance", [False, True])
def test_mhe_is_the_kalman_filter_on_a_linear_model(linear, disturbance):
    """With the EKF's prior as its arrival cost, MHE on a linear-Gaussian model is the Kalman
    filter: before the window is full, after, and across missing measurements."""
    model, A, B, _ = linear
    settings = dict(params={"k": STIFFNESS}, x0=[0.2, -0.1], disturbance=disturbance)
    P0 = np.diag([0.1, 0.5, 1.0][: 2 + disturbance])
    mhe = MHE(model, 5, Q_LIN, R_LIN, P_arrival=P0, solver_options={"tol": 1e-12}, **settings)
    ekf = EKF(model, Q_LIN, R_LIN, P0=P0, **settings)
    actions, ys = linear_data(model, A, B, 25, seed=5, missing={0, 3, 9, 10, 17})
    for a, y in zip(actions, ys):
        assert np.allclose(mhe.step(a, y), ekf.step(a, y), rtol=0, atol=1e-8)
        assert np.allclose(mhe.d, ekf.d, rtol=0, atol=1e-8) and mhe.success


def finger_run(noise_std, seed, steps, horizon=8, missing_every=0):
    """The "paper" finger (q, qdot and the actuator's torque u, which no single measurement
    shows) from a wrong prior, estimated by MHE and by the EKF; their errors (steps, 3)."""
    plant = PseudoRigidFinger(preset="paper", noise_std=noise_std, seed=seed)
    model, Q, R = plant.discrete(), [1e-6, 1e-4, 1e-4], max(noise_std, 0.01) ** 2
    prior = dict(x0=[0.4, 0.0, 0.5], P_arrival=[0.2, 1.0, 1.0])
    mhe = MHE(model, horizon, Q, R, **prior)
    ekf = EKF(model, Q, R, x0=prior["x0"], P0=prior["P_arrival"])
    s, rng = plant.reset(), np.random.default_rng(seed)
    mhe.step(None, s)
    ekf.step(None, s)
    errors, solved = [], True
    for t in range(1, steps + 1):
        a = np.clip([0.7 * np.sin(0.3 * t) + 0.3 * rng.normal()], -1, 1)
        s = plant.step(a)
        if missing_every and t % missing_every == 0:
            s = np.full(1, np.nan)
        errors.append((mhe.step(a, s) - plant.state, ekf.step(a, s) - plant.state))
        solved &= mhe.success
    return np.array(errors), solved


def test_mhe_on_noise_free_data_finds_the_true_state():
    errors, solved = finger_run(0.0, seed=1, steps=20)
    assert solved
    assert np.abs(errors[8:, 0]).max() < 1e-9          # once the window is full: rad, rad/s, N m


def test_mhe_on_noisy_data_with_gaps_is_no_worse_than_the_ekf():
    """0.5 mm of noise, every fifth measurement missing. The finger is nearly linear about its
    path, where MHE with this arrival cost is the Kalman filter (the test above): the two differ
    by the linearisation only. Over four seeds MHE's rms error was 0.98-1.03 of the EKF's."""
    errors, solved = finger_run(0.5, seed=0, steps=40, missing_every=5)
    assert solved
    rms_mhe, rms_ekf = np.sqrt((errors[5:, 0] ** 2).mean(axis=0)), np.sqrt((errors[5:, 1] ** 2).mean(axis=0))
    assert (rms_mhe <= 1.05 * rms_ekf).all(), (rms_mhe, rms_ekf)
    assert rms_mhe[0] < 2e-3                                    # rad: ~0.2 mm at the tip


def test_mhe_falls_back_to_the_ekf_when_ipopt_fails(linear):
    model, *_ = linear
    stop = {"max_iter": 0, "acceptable_iter": 0, "tol": 1e-30}      # IPOPT stops before its first step
    mhe = MHE(model, 3, Q_LIN, R_LIN, x0=[0.5, 0.0], P_arrival=P0_LIN, solver_options=stop)
    x = mhe.step(None, [0.0])
    assert not mhe.success
    assert np.array_equal(x, mhe.ekf.x)


def test_mhe_refuses_bad_input_and_keeps_its_state(linear):
    model, *_ = linear
    mhe = MHE(model, 3, Q_LIN, R_LIN, P_arrival=P0_LIN)
    mhe.step(None, [0.1])
    x, P = mhe.x, mhe.ekf.P
    with pytest.raises(ValueError, match="only for the first"):
        mhe.step(None, [0.1])
    with pytest.raises(ValueError):
        mhe.step([0.2], [0.1, 0.2])
    with pytest.raises(ValueError):
        mhe.step([np.nan], [0.1])
    assert np.array_equal(mhe.x, x) and np.array_equal(mhe.ekf.P, P)
    with pytest.raises(ValueError, match="horizon"):
        MHE(model, 0, Q_LIN, R_LIN)
