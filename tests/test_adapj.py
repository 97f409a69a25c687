"""AdapJ: eq. 2.10 fit, eq. 2.9 action, online update, bad input, closed loop on the finger."""

import numpy as np
import pytest
from conftest import ArxPlant

import softctl
from softctl.controllers import AdapJ
from softctl.models import PseudoRigidFinger
from softctl.solvers import UPDATE_RULES


@pytest.mark.parametrize("plant_fixture", ["arx_1d", "arx_2d"])
def test_fit_recovers_the_exact_inverse(plant_fixture, request):
    plant = request.getfixturevalue(plant_fixture)
    data = softctl.babble(plant, 100, seed=5)
    controller = AdapJ.fit(data)
    A0, A1, B0 = plant.inverse()
    assert np.allclose(controller.A0, A0, atol=1e-9)
    assert np.allclose(controller.A1, A1, atol=1e-9)
    assert np.allclose(controller.B0, B0, atol=1e-9)
    ds, da = plant.state_dim, plant.action_dim
    assert controller.n_params == da * (2 * ds + da)
    assert controller.n_fit_samples == 100 and controller.fit_time_ms > 0


class SecondOrderPlant(ArxPlant):
    """s_{t+1} = 0.9 s_t - 0.2 s_{t-1} + 25 a_t - 5 a_{t-1} + 2 a_{t-2}: inverse of orders (2, 2)."""

    def __init__(self):
        super().__init__([[0.9]], [[25.0]], [[-5.0]])

    def reset(self, seed=None):
        self.history = [np.zeros(1)] * 2, [np.zeros(1)] * 2
        return super().reset(seed)

    def step(self, a):
        (s1, _), (a1, a2) = self.history[0], self.history[1]
        s_next = 0.9 * self.s - 0.2 * s1 + 25 * np.asarray(a, float) - 5 * a1 + 2 * a2
        self.history = [self.s, s1], [np.asarray(a, float), a1]
        self.s = s_next
        return s_next.copy()


def test_fit_with_higher_orders_recovers_a_second_order_inverse():
    controller = AdapJ.fit(softctl.babble(SecondOrderPlant(), 100, seed=6),
                           state_order=2, action_order=2)
    assert controller.A1.shape == (1, 2) and controller.B0.shape == (1, 2)
    assert np.allclose(controller.A0, [[1 / 25]], atol=1e-9)
    assert np.allclose(controller.A1, [[-0.9 / 25, 0.2 / 25]], atol=1e-9)
    assert np.allclose(controller.B0, [[5 / 25, -2 / 25]], atol=1e-9)
    assert controller.n_params == 1 + 2 + 2
    result = softctl.run(SecondOrderPlant(), AdapJ(controller.A0, controller.A1, controller.B0,
                                                   learn=False), softctl.tasks.sine(20, 7, 20))
    assert result.mae < 1e-9


def test_over_parameterised_fit_warns(arx_1d):
    with pytest.warns(UserWarning, match="rank deficient"):
        AdapJ.fit(softctl.babble(arx_1d, 100, seed=6), state_order=2, action_order=3)


@pytest.mark.parametrize("plant_fixture", ["arx_1d", "arx_2d"])
def test_exact_inverse_is_deadbeat(plant_fixture, request):
    """With the plant's exact inverse, eq. 2.9 puts s_{t+1} on sd_{t+1} (no clipping)."""
    plant = request.getfixturevalue(plant_fixture)
    controller = AdapJ(*plant.inverse(), learn=False)
    task = softctl.tasks.sine(amplitude=20.0, period=7.0, duration=20.0)
    sd = np.repeat(task.sd, plant.state_dim, axis=1)
    task = softctl.tasks.Task("sine", sd, task.dt)
    result = softctl.run(plant, controller, task)
    assert np.abs(result.a).max() < 1
    assert result.mae < 1e-9


def test_nan_or_missing_measurement_keeps_matrices_and_holds_action():
    finger = PseudoRigidFinger()
    controller = AdapJ.fit(softctl.babble(finger, 100, seed=0), trust_radius=0.05)
    s = finger.reset()
    controller.reset(s)
    for t in range(20):
        a = controller.act(s, np.array([30.0 * np.sin(t / 3)]))
        s = finger.step(a)
    before = controller.matrices()
    for missing in (np.array([np.nan]), None, np.array([np.inf])):
        held = controller.act(missing, np.array([10.0]))
        assert np.array_equal(held, a)
        for key, value in controller.matrices().items():
            assert np.array_equal(value, before[key]) and np.isfinite(value).all()
    # the first good measurement after a gap acts but cannot learn yet (its
    # regressor would hold the missing state); the one after it learns again
    controller.act(s, np.array([10.0]))
    assert all(np.array_equal(v, before[k]) for k, v in controller.matrices().items())
    s = finger.step(controller.act(s, np.array([12.0])))
    controller.act(s, np.array([12.0]))
    assert not np.array_equal(controller.A0, before["A0"])


@pytest.mark.parametrize("args", [(np.zeros(2), np.zeros(1)), (np.zeros(1), np.zeros((1, 1))),
                                  (np.zeros(1), np.array([np.nan]))])
def test_bad_shapes_or_target_raise_and_change_nothing(args):
    controller = AdapJ([[0.03]], [[-0.02]], [[0.1]])
    before = controller.parameters
    with pytest.raises(ValueError):
        controller.act(*args)
    assert np.array_equal(controller.parameters, before)


def test_actions_are_clipped_to_the_bounds():
    controller = AdapJ([[1.0]], [[0.0]], [[0.0]], learn=False)
    assert controller.act(np.zeros(1), np.array([50.0]))[0] == 1.0
    assert controller.act(np.zeros(1), np.array([-50.0]))[0] == -1.0


def test_reset_restores_the_fitted_matrices(arx_1d):
    controller = AdapJ.fit(softctl.babble(arx_1d, 100, seed=1))
    fitted = controller.parameters
    drifted = ArxPlant([[0.8]], [[60.0]], [[-6.0]])
    softctl.run(drifted, controller, softctl.tasks.sine(30, 5, 20))
    assert not np.allclose(controller.parameters, fitted)
    controller.reset(np.zeros(1))
    assert np.array_equal(controller.parameters, fitted)


def inverse_prediction_error(controller, rule_plant, steps=600):
    """Run on a plant whose gain drifts; mean |a_t - prediction| over the last third."""
    rng = np.random.default_rng(7)
    s = rule_plant.reset()
    controller.reset(s)
    errs = []
    for t in range(steps):
        rule_plant.Bl = np.array([[30.0 + 30.0 * t / steps]])   # the gain doubles
        sd_next = np.array([40.0 * np.sin(t / 6) + rng.normal(0, 2)])
        a = controller.act(s, sd_next)
        s = rule_plant.step(a)
        phi = np.concatenate([s, controller._phi[1:]])
        errs.append(abs(a[0] - controller.regression.predict(phi)[0]))
    return float(np.mean(errs[-steps // 3:]))


@pytest.mark.parametrize("rule", UPDATE_RULES)
def test_each_update_rule_lowers_the_prediction_error_on_a_drifting_plant(rule):
    def make(learn):
        plant = ArxPlant([[0.8]], [[30.0]], [[-6.0]])
        data = softctl.babble(plant, 100, seed=2)
        return AdapJ.fit(data, rule=rule, learn=learn, trust_radius=0.01), plant
    frozen = inverse_prediction_error(*make(False))
    learning = inverse_prediction_error(*make(True))
    assert learning < 0.3 * frozen


def test_adapj_tracks_the_paper_task_on_the_finger():
    """The main job: 100 babbling samples, sine-steps, MAE <= 1 mm (paper: 0.30 mm)."""
    finger = PseudoRigidFinger()
    controller = AdapJ.fit(softctl.babble(finger, 100, seed=0))
    result = softctl.run(finger, controller, softctl.tasks.sine_steps())
    assert result.mae <= 1.0
    assert np.isfinite(result.parameters).all()


@pytest.mark.parametrize("ds, da, orders", [(1, 1, (1, 1)), (2, 2, (1, 1)), (2, 3, (2, 3)), (3, 2, (3, 1))])
def test_the_fused_step_gives_the_numpy_paths_numbers(ds, da, orders):
    """The CasADi step (fused=True) against the numpy path, step by step to 1e-12, over random
    measurements with missing, implausible and huge (overflowing) ones among them, the trust
    region active on some steps and not on others, for each one-sample rule."""
    rng = np.random.default_rng(ds * 10 + da)
    ns, na = orders
    A0, A1, B0 = rng.normal(0, 0.1, (da, ds)), rng.normal(0, 0.1, (da, ds * ns)), rng.normal(0, 0.3, (da, da * na))
    for rule in ("lm", "nlms", "rls"):
        options = dict(rule=rule, trust_radius=0.02, step_size=0.7, damping=0.5, action_bounds=(-0.8, 0.9),
                       forgetting=0.97, covariance=0.05, max_covariance_trace=0.5)
        fused, plain = AdapJ(A0, A1, B0, **options), AdapJ(A0, A1, B0, fused=False, **options)
        assert fused._fused is not None and plain._fused is None
        for run in range(2):
            s0 = rng.normal(0, 1, ds)
            fused.reset(s0)
            plain.reset(s0)
            for t in range(300):
                s = rng.normal(0, 1 + 3 * (t % 7 == 0), ds)      # every seventh a large move
                if t % 23 == 5:
                    s = None                                       # a dropout
                elif t % 41 == 7:
                    s = np.full(ds, np.nan)
                elif t % 97 == 50:
                    s = np.full(ds, 1e200)                         # its step overflows: skipped
                sd = rng.normal(0, 1, ds)
                a, b = fused.act(s, sd), plain.act(s, sd)
                assert np.abs(a - b).max() <= 1e-12, (rule, run, t)
                assert np.abs(fused.parameters - plain.parameters).max() <= 1e-12, (rule, run, t)
            for counter in ("n_updates", "n_clipped", "n_skipped"):
                assert getattr(fused.regression, counter) == getattr(plain.regression, counter), counter
            P, Q = fused.regression.covariance_matrix, plain.regression.covariance_matrix
            assert np.abs(P - Q).max() <= 1e-12 * max(1.0, np.abs(Q).max())
        assert 0 < fused.regression.n_clipped < fused.regression.n_updates
        assert fused.regression.n_skipped > 0


def test_the_fused_step_is_not_used_for_rules_it_does_not_compute():
    A = np.ones((1, 1))
    assert AdapJ(A, A, A, rule="lm", window=5)._fused is None
    assert AdapJ(A, A, A, rule="nlms", window=2)._fused is None
    assert AdapJ(A, A, A, rule="nlms")._fused is not None
    assert AdapJ(A, A, A, rule="rls", window=5)._fused is not None      # RLS has no window
