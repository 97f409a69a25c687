"""Jacobian, MPC, RNN and IFC: what each is defined to do."""

import numpy as np
import pytest

import softctl
from softctl.controllers import IFC, RNN, IterativeMPC, Jacobian
from softctl.controllers.rnn import sequences
from softctl.models import PseudoRigidFinger


class StaticPlant:
    """s = G a: the plant the Jacobian's assumptions hold for."""

    name = "static"
    dt = 0.1

    def __init__(self, G):
        self.G = np.atleast_2d(np.asarray(G, float))
        self.state_dim, self.action_dim = self.G.shape

    def reset(self, seed=None):
        return np.zeros(self.state_dim)

    def step(self, a):
        return self.G @ np.asarray(a, float)


class Arx2Plant:
    """s_{t+1} = 0.6 s_t + 0.2 s_{t-1} + 20 a_t + 5 a_{t-1}: the MPC's model class."""

    name = "arx2"
    dt = 0.1
    state_dim = action_dim = 1
    theta = (0.6, 0.2, 20.0, 5.0)

    def reset(self, seed=None):
        self.s, self.s_prev, self.a_prev = np.zeros(1), np.zeros(1), np.zeros(1)
        return self.s.copy()

    def step(self, a):
        t1, t2, t3, t4 = self.theta
        a = np.asarray(a, float)
        s_next = t1 * self.s + t2 * self.s_prev + t3 * a + t4 * self.a_prev
        self.s_prev, self.s, self.a_prev = self.s, s_next, a
        return s_next.copy()


def test_jacobian_initialisation_measures_the_static_gain():
    G = [[30.0, -4.0], [2.0, 25.0]]
    controller = Jacobian.initialise(StaticPlant(G), increment=0.1)
    assert np.allclose(controller.J, G)
    assert controller.n_params == 4


def test_jacobian_update_eq_2_3_learns_a_static_gain_and_respects_the_deadband():
    plant = StaticPlant([[40.0]])
    controller = Jacobian(np.array([[10.0]]), beta=(1.0, 1e-6))
    task = softctl.tasks.sine(50, 4, 10)
    softctl.run(plant, controller, task)
    assert controller.J[0, 0] == pytest.approx(40.0, rel=1e-3)
    # constant action: no update at all
    controller = Jacobian(np.array([[10.0]]), beta=(1.0, 1e-6))
    controller.reset(np.zeros(1))
    for _ in range(10):
        controller.act(np.zeros(1), np.zeros(1))
    assert controller.J[0, 0] == 10.0


@pytest.mark.parametrize("ds, da", [(1, 1), (2, 2), (2, 4), (3, 2)])
def test_the_jacobians_fused_step_gives_the_numpy_paths_numbers(ds, da):
    """Eq. 2.3 and the QP's parameters as one CasADi function (fused=True) against numpy, step by
    step to 1e-12: both forms, learning on and off, beta2 = 0, over random measurements with
    missing, non-finite and implausible ones among them (holds, then a step whose ds spans
    them), and small moves inside the dead-band. The numpy controller starts each step from the
    fused one's state: in a closed loop, OSQP (to 1e-9) turns a last-digit difference in J into
    a 1e-10 one in the action, and the runs part."""
    rng = np.random.default_rng(100 * ds + da)
    for form in ("qp", "inverse"):
        for learn, beta in ((True, (1.0, 0.3)), (True, (0.7, 0.0)), (False, (1.0, 0.3))):
            J0 = rng.normal(0, 2, (ds, da)) + np.eye(ds, da) * 3
            options = dict(form=form, beta=beta, learn=learn, rate_limit=0.3, deadband=0.05,
                           max_jump=8.0, max_offset=50.0)
            fused, plain = Jacobian(J0, **options), Jacobian(J0, fused=False, **options)
            assert fused._fused is not None and plain._fused is None
            changed = unchanged = 0
            for run in range(2):
                s0 = rng.normal(0, 1, ds)
                fused.reset(s0)
                plain.reset(s0)
                for t in range(200):
                    s = s0 + rng.normal(0, 1.5, ds)
                    if t % 17 == 3:
                        s = None
                    elif t % 29 == 4:
                        s = np.full(ds, np.nan)
                    elif t % 31 == 9:
                        s = s0 + 1e3                                   # implausible: gated
                    sd = s0 + rng.normal(0, 0.01 if t % 5 == 0 else 2.0, ds)   # small moves too
                    plain._J = fused.J
                    plain._s_prev, plain._a_prev = fused._s_prev.copy(), fused._a_prev.copy()
                    plain._a_prev2 = fused._a_prev2.copy()
                    before = fused.J
                    a, b = fused.act(s, sd), plain.act(s, sd)
                    scale = max(1.0, np.abs(plain.J).max())
                    assert np.abs(fused.J - plain.J).max() <= 1e-12 * scale, (form, learn, run, t)
                    if form == "qp":
                        assert np.abs(fused.qp._theta - plain.qp._theta).max() <= 1e-12 * scale
                        assert np.abs(a - b).max() <= 1e-6     # OSQP's tolerance on an equal QP
                    else:
                        assert np.abs(a - b).max() <= 1e-12, (form, learn, run, t)
                    if s is not None and np.isfinite(s).all() and t % 31 != 9:
                        changed += not np.array_equal(fused.J, before)
                        unchanged += np.array_equal(fused.J, before)
            assert (changed > 20) == learn and unchanged > 5, (form, learn, changed, unchanged)


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("form", ["qp", "inverse"])
def test_a_measurement_whose_update_overflows_leaves_the_jacobian_finite(fused, form):
    """Without an outlier gate (none given, no initialise), a measurement of 1.7e308 mm makes
    eq. 2.3 overflow: the update is skipped, J stays as it was, the actions stay finite, and
    the next ordinary measurements update J again, on both paths."""
    c = Jacobian(np.eye(2) * 3, fused=fused, form=form, deadband=0.0)
    assert c.gate.max_jump is None
    c.reset(np.zeros(2))
    for s in ([0.0, 0.0], [1.0, 0.5]):
        c.act(np.array(s), np.array([1.0, 1.0]))
    before = c.J
    for s in ([1.7e308, -1.7e308], [-1.7e308, 1.7e308]):
        a = c.act(np.array(s), np.array([1.0, 1.0]))
        assert np.isfinite(a).all() and np.array_equal(c.J, before), c.J
    for s in ([2.0, 1.0], [3.0, 1.5], [3.5, 2.0]):
        a = c.act(np.array(s), np.array([4.0, 2.0]))
        assert np.isfinite(a).all() and np.isfinite(c.J).all()
    assert not np.array_equal(c.J, before)          # learning goes on


def test_a_copied_inverse_form_jacobian_goes_on_as_the_original():
    """copy.deepcopy of a Jacobian in the inverse form mid-run (its fused step's CasADi buffers
    rebuilt for the copy): both then give the same actions and J, and neither moves the other."""
    import copy

    rng = np.random.default_rng(8)
    c = Jacobian(np.array([[3.0, 0.4], [0.1, 2.0]]), form="inverse", deadband=0.0)
    c.reset(np.zeros(2))
    for _ in range(7):
        c.act(rng.normal(0, 1, 2), rng.normal(0, 1, 2))
    twin = copy.deepcopy(c)
    assert twin._fused is not c._fused and np.array_equal(twin.J, c.J)
    for _ in range(20):
        s, sd = rng.normal(0, 1, 2), rng.normal(0, 1, 2)
        assert np.array_equal(c.act(s, sd), twin.act(s, sd))
        assert np.array_equal(c.J, twin.J)
    twin.act(rng.normal(0, 5, 2), rng.normal(0, 1, 2))     # only the copy learns from this one
    assert not np.array_equal(c.J, twin.J)


def test_jacobian_qp_respects_rate_limit_and_falls_back_when_infeasible():
    controller = Jacobian(np.array([[20.0]]), form="qp", rate_limit=0.1, learn=False)
    controller.reset(np.zeros(1))
    a = controller.act(np.zeros(1), np.array([100.0]))   # needs 5 units: infeasible
    assert not controller.last_solution.ok
    assert a[0] == pytest.approx(0.1)                      # eq. 2.2 projected: the rate limit
    a2 = controller.act(np.zeros(1), np.array([1.0]))     # needs a step of 0.05: feasible
    assert controller.last_solution.ok and a2[0] == pytest.approx(0.15, abs=1e-6)


def test_mpc_fit_and_online_update_recover_a_known_arx_model():
    plant = Arx2Plant()
    data = softctl.babble(plant, 300, seed=3)
    fitted = IterativeMPC.fit(data, 300)
    assert np.allclose([m[0, 0] for m in fitted.model().values()], plant.theta, atol=1e-8)
    # start from a wrong model and learn the right one online
    wrong = IterativeMPC(0.3, 0.0, 10.0, 0.0, window=20, damping=1e-9, horizon=3)
    task = softctl.tasks.Task("excite", 40 * np.sin(np.arange(301) * 0.7) + 20 * np.cos(np.arange(301) * 1.9), 0.1)
    softctl.run(plant, wrong, task)
    assert np.allclose([m[0, 0] for m in wrong.model().values()], plant.theta, atol=1e-6)


def test_mpc_tracks_its_own_model_class_and_uses_the_preview():
    plant = Arx2Plant()
    controller = IterativeMPC(*plant.theta, horizon=5, r_weight=0.0, learn=False)
    task = softctl.tasks.sine(30, 5, 20)
    result = softctl.run(plant, controller, task)
    assert result.mae < 1e-4
    assert controller.qp.n_failures == 0


def test_mpc_plans_on_the_reference_function_it_is_given():
    plant = Arx2Plant()
    task = softctl.tasks.sine(30, 5, 20)
    seen = []

    def reference(t, n):
        seen.append((t, n))
        return task.targets(t, n)

    controller = IterativeMPC(*plant.theta, horizon=4, r_weight=0.0, learn=False)
    controller.set_reference(reference)
    controller.reset(plant.reset())
    s = plant.reset()
    for t in range(5):
        s = plant.step(controller.act(s, task.sd[t + 1]))
    assert seen == [(t, 4) for t in range(5)]       # asked by step index, never found by value
    with pytest.raises(TypeError):
        controller.set_reference(task.sd)
    controller.set_reference(lambda t, n: np.full((n, 1), np.nan))
    with pytest.raises(ValueError, match="non-finite"):
        controller.act(s, task.sd[1])
    controller.set_reference(lambda t, n: np.full((n, 1), 1e308))    # finite, though their sum is not
    assert np.isfinite(controller.act(s, task.sd[1])).all()


@pytest.fixture(scope="module")
def finger_data():
    return softctl.babble(PseudoRigidFinger(), 600, seed=0)


def test_rnn_parameter_counts(finger_data):
    rnn = RNN.fit(finger_data, 600, max_epochs=1)
    assert rnn.n_params == 13089
    assert IFC(rnn).n_params == 13090
    # in 2-D: LSTM(4, 32, 2) + Linear(32, 2)
    data2 = softctl.Dataset(np.random.default_rng(0).normal(size=(101, 2)),
                            np.random.default_rng(1).uniform(-1, 1, size=(100, 2)), 0.1)
    rnn2 = RNN.fit(data2, 100, max_epochs=1)
    assert rnn2.n_params == 4 * 32 * (4 + 32) + 256 + 4 * 32 * 64 + 256 + 32 * 2 + 2


def test_rnn_training_is_reproducible_by_seed(finger_data):
    a = RNN.fit(finger_data, 600, max_epochs=4, seed=7)
    b = RNN.fit(finger_data, 600, max_epochs=4, seed=7)
    c = RNN.fit(finger_data, 600, max_epochs=4, seed=8)
    assert np.array_equal(a._weights, b._weights)
    assert not np.array_equal(a._weights, c._weights)


@pytest.mark.parametrize("ds, da, layers, schedule", [(1, 1, 2, "constant"), (2, 2, 1, "constant"),
                                                     (1, 1, 2, "cosine")])
def test_the_jax_and_torch_trainers_run_the_same_training(finger_data, ds, da, layers, schedule):
    """In float64 the two trainers (softctl.controllers.rnn_training) give the same weights,
    losses and stopping epoch to 1e-12: the same start, split and batch order, a last batch
    that is not full, and early stopping within the run (patience 2 at a learning rate that
    overshoots); with the learning rate constant and annealed (``schedule``)."""
    from softctl.controllers.rnn_training import train_network
    rng = np.random.default_rng(ds)
    s = np.tanh(finger_data.s[:201] / 20.0) if ds == 1 else rng.uniform(-1, 1, (201, ds))
    a = finger_data.a[:200] if da == 1 else rng.uniform(-1, 1, (200, da))
    X, Y = sequences(s, a)                  # 195 sequences: 156 train, 5 batches of 32, the last of 28
    runs = {}
    for trainer in ("torch", "jax"):
        model, report = train_network(X, Y, ds + da, da, hidden=6, layers=layers, learning_rate=0.05,
                                      batch_size=32, max_epochs=40, patience=2, validation_fraction=0.2,
                                      seed=5, trainer=trainer, dtype="float64", schedule=schedule)
        runs[trainer] = ({k: v.detach().numpy() for k, v in model.state_dict().items()}, report)
    (torch_w, torch_r), (jax_w, jax_r) = runs["torch"], runs["jax"]
    assert jax_r.trainer == "jax" and torch_r.trainer == "torch"
    assert torch_r.epochs < 40 and torch_r.best_epoch < torch_r.epochs     # it stopped early
    assert (jax_r.epochs, jax_r.best_epoch) == (torch_r.epochs, torch_r.best_epoch)
    assert abs(jax_r.train_loss - torch_r.train_loss) < 1e-12
    assert abs(jax_r.validation_loss - torch_r.validation_loss) < 1e-12
    start = _network_start(ds, da, layers)
    for name, w in torch_w.items():
        assert w.dtype == jax_w[name].dtype == np.float64
        assert np.abs(w - start[name]).max() > 1e-3, f"{name} did not train"
        assert np.abs(w - jax_w[name]).max() < 1e-12, name


def test_a_batch_larger_than_the_training_set_is_the_whole_set(finger_data):
    """JAX's trainer pads only a last batch that is not full: a batch size past the training
    set (RNN_100's tuned 128 on its 80 training sequences) is one batch of the set, as in
    PyTorch, so every batch size from the set's size up trains the same network to the bit in
    float32 (padded to 128, the masked rows' zero terms changed the sums' roundings)."""
    from softctl.controllers.rnn_training import train_network
    X, Y = sequences(np.tanh(finger_data.s[:101] / 20.0), finger_data.a[:100])   # 95: 76 train
    weights = []
    for batch_size in (76, 128):
        model, report = train_network(X, Y, 2, 1, hidden=8, layers=2, learning_rate=1e-2,
                                      batch_size=batch_size, max_epochs=12, patience=12,
                                      validation_fraction=0.2, seed=3, trainer="jax")
        assert report.epochs == 12
        weights.append({k: v.detach().numpy() for k, v in model.state_dict().items()})
    for name, w in weights[0].items():
        assert np.array_equal(w, weights[1][name]), name


@pytest.mark.parametrize("schedule", ["constant", "cosine"])
@pytest.mark.parametrize("patience, max_epochs", [(3, 40), (40, 13)])
def test_short_epochs_run_several_to_a_call_as_one_at_a_time(finger_data, monkeypatch, schedule,
                                                              patience, max_epochs):
    """JAX's trainer runs epochs of fewer than _STEPS_PER_CALL steps several to a call: the same
    training to the bit as one epoch a call, in float32, whether it stops early within a call
    (patience 3 at a rate that overshoots) or runs to max_epochs (13: a last call of 5 padded to
    8), with the rate constant or annealed."""
    from softctl.controllers import rnn_training
    X, Y = sequences(np.tanh(finger_data.s[:101] / 20.0), finger_data.a[:100])   # 76 train: one batch
    several = []
    real = rnn_training._JaxEpochs._run_several

    def counted(self, planned, k, *args):
        several.append(k)
        return real(self, planned, k, *args)

    monkeypatch.setattr(rnn_training._JaxEpochs, "_run_several", counted)
    runs = []
    for per_call in (rnn_training._STEPS_PER_CALL, 1):
        monkeypatch.setattr(rnn_training, "_STEPS_PER_CALL", per_call)
        model, report = rnn_training.train_network(
            X, Y, 2, 1, hidden=8, layers=2, learning_rate=0.05, batch_size=128, max_epochs=max_epochs,
            patience=patience, validation_fraction=0.2, seed=3, trainer="jax", schedule=schedule)
        runs.append(({k: v.detach().numpy() for k, v in model.state_dict().items()}, report))
        if per_call > 1:
            assert several and set(several) == {8}
            several.clear()
    assert not several                                  # one at a time: no call ran several
    (w_several, r_several), (w_one, r_one) = runs
    assert r_one.epochs < max_epochs if patience == 3 else r_one.epochs == max_epochs
    assert (r_several.epochs, r_several.best_epoch) == (r_one.epochs, r_one.best_epoch)
    assert (r_several.train_loss, r_several.validation_loss) == (r_one.train_loss, r_one.validation_loss)
    for name, w in w_one.items():
        assert np.array_equal(w, w_several[name]), name


def test_a_cosine_schedule_anneals_adams_rate_epoch_by_epoch(finger_data, monkeypatch):
    """``schedule="cosine"``: each epoch runs at ``learning_rate_at``'s rate, from the full rate
    down to near 0 at ``max_epochs`` (the rates the trainer was given, recorded); it trains
    other weights than the constant rate; an unknown schedule is refused before training."""
    from softctl.controllers import rnn_training
    X, Y = sequences(np.tanh(finger_data.s[:121] / 20.0), finger_data.a[:120])
    given, real = [], rnn_training._JaxEpochs.set_learning_rate

    def recorded(self, learning_rate):
        given.append(learning_rate)
        real(self, learning_rate)

    monkeypatch.setattr(rnn_training._JaxEpochs, "set_learning_rate", recorded)
    options = dict(hidden=4, layers=1, learning_rate=0.02, batch_size=16, max_epochs=6, patience=100,
                   validation_fraction=0.2, seed=3, trainer="jax")
    cosine, report = rnn_training.train_network(X, Y, 2, 1, schedule="cosine", **options)
    assert report.epochs == 6
    expected = [0.02 * (1 + np.cos(np.pi * k / 6)) / 2 for k in range(6)]
    assert np.allclose(given, expected, rtol=1e-15) and given[0] == 0.02 and 0 < given[-1] < 0.002
    assert np.all(np.diff(given) < 0)
    constant, _ = rnn_training.train_network(X, Y, 2, 1, **options)
    assert len(given) == 6                       # the constant rate is never set anew
    w_cos, w_const = (np.concatenate([v.detach().numpy().ravel() for v in m.state_dict().values()])
                      for m in (cosine, constant))
    assert np.abs(w_cos - w_const).max() > 1e-4
    with pytest.raises(ValueError, match="schedule must be one of"):
        rnn_training.train_network(X, Y, 2, 1, schedule="step", **options)
    with pytest.raises(ValueError, match="schedule must be one of"):
        rnn_training.learning_rate_at("linear", 1e-3, 1, 10)


def _network_start(ds, da, layers):
    from softctl.controllers.rnn_training import make_network
    return {k: v.detach().numpy() for k, v in make_network(ds + da, da, 6, layers, seed=5).state_dict().items()}


def test_the_trainer_is_checked_and_falls_back_to_torch_without_jax(finger_data, monkeypatch):
    from softctl.controllers import rnn_cache as cache
    from softctl.controllers import rnn_training
    with pytest.raises(ValueError, match="trainer must be one of"):
        rnn_training.resolve_trainer("tensorflow")
    key = cache.network_key(finger_data.s, finger_data.a, 100, 0, {})
    assert cache.network_key(finger_data.s, finger_data.a, 100, 0, {"trainer": "torch"}) != key
    monkeypatch.setattr(rnn_training, "_jax_available", lambda: False)
    monkeypatch.setattr(rnn_training, "_FALLBACK_WARNED", [False])
    with pytest.warns(RuntimeWarning, match="JAX is not installed") as warned:
        rnn = RNN.fit(finger_data, 100, max_epochs=1)
        # the key names what runs; the warning was given once
        assert cache.network_key(finger_data.s, finger_data.a, 100, 0, {}) == \
            cache.network_key(finger_data.s, finger_data.a, 100, 0, {"trainer": "torch"})
    assert rnn.report.trainer == "torch"
    assert sum("JAX is not installed" in str(w.message) for w in warned) == 1


def test_rnn_sequences_end_with_target_and_last_action():
    s = np.arange(12.0)[:, None]           # s_t = t
    a = 100 + np.arange(11.0)[:, None]     # a_t = 100 + t
    X, Y = sequences(s, a)
    t = 5                                  # the first usable t
    assert X[0, -1].tolist() == [t + 1, 100 + t - 1]   # [s_{t+1}, a_{t-1}]
    assert X[0, 0].tolist() == [t - 3, 100 + t - 5]    # [s_{t-3}, a_{t-5}]
    assert Y[0, 0] == 100 + t


def test_rnn_casadi_forward_equals_the_torch_module(finger_data):
    rnn = RNN.fit(finger_data, 600, max_epochs=2)
    X, _ = sequences(finger_data.s[:61], finger_data.a[:60])
    assert np.allclose(rnn.predict(X), rnn.predict_torch(X), atol=1e-9)


def test_rnn_act_is_eq_2_5_on_its_history_with_holds(finger_data):
    """act against a history kept here by hand (eq. 2.5's sequence: s_{t-3} .. s_t and the
    target, a_{t-5} .. a_{t-1}) and the controller's own forward pass, clipped to the bounds;
    a missing measurement holds the action, and the states stay as they were."""
    rnn = RNN.fit(finger_data, 600, max_epochs=2, action_bounds=(-0.1, 0.2))
    rnn._weights[-33:-1] *= 6.0     # the head's weights: the output crosses the upper bound at times
    rng = np.random.default_rng(2)
    s0 = finger_data.s[0]
    rnn.reset(s0)
    states, actions, a_prev = [s0] * 4, [np.zeros(1)] * 5, np.zeros(1)
    clipped = 0
    for t in range(120):
        s = finger_data.s[t + 1] + rng.normal(0, 0.5, 1)
        s = None if t % 9 == 4 else s
        target = finger_data.s[t + 2] + rng.uniform(-30, 30, 1)
        a = rnn.act(s, target)
        if s is None:
            expected = a_prev
        else:
            states = states[1:] + [s]
            sequence = np.hstack([np.vstack(states + [target]), np.vstack(actions)])
            expected = rnn.predict(sequence[None])[0].clip(-0.1, 0.2)
            clipped += expected[0] in (-0.1, 0.2)
        assert np.abs(a - expected).max() <= 1e-12, t
        actions, a_prev = actions[1:] + [a], a
    assert 10 < clipped < 90, clipped


def test_ifc_accumulates_the_error_into_the_target(finger_data):
    rnn = RNN.fit(finger_data, 600, max_epochs=1)
    ifc = IFC(rnn, gain=0.5)
    ifc.reset(np.zeros(1))
    ifc.act(np.zeros(1), np.array([10.0]))
    ifc.act(np.array([4.0]), np.array([10.0]))     # error sd_t - s_t = 6
    assert ifc.compensation[0] == pytest.approx(3.0)
    ifc.act(np.array([8.0]), np.array([10.0]))     # + 0.5 * 2
    assert ifc.compensation[0] == pytest.approx(4.0)


@pytest.mark.parametrize("plant_fixture", ["arx_1d", "arx_2d"])
def test_ifc_is_the_rnn_on_a_target_shifted_by_its_clipped_integral(plant_fixture, request):
    """Against the definition, kept here by hand on a second RNN with the same weights: the
    integral c_t = clip(c_{t-1} + gain (sd_t - s_t), -half range, +half range), the network
    given sd_{t+1} + c_t; held (and the integral untouched) on a missing measurement."""
    plant = request.getfixturevalue(plant_fixture)
    ds = plant.state_dim
    rng = np.random.default_rng(ds)
    data = softctl.babble(plant, 300, seed=ds)
    rnn = RNN.fit(data, 300, max_epochs=1)
    ifc, twin = IFC(rnn, gain=0.7), RNN.fit(data, 300, max_epochs=1)
    half = rnn.state_half_range
    mid = (np.nanmax(data.s, axis=0) + np.nanmin(data.s, axis=0)) / 2
    ifc.reset(mid)
    twin.reset(mid)
    c, previous, clipped, walk = np.zeros(ds), None, 0, mid.copy()
    for t in range(60):
        # s walks in small steps inside the trained range (the outlier gate passes it); the
        # targets lie far off, so that the integral runs into its bound and back
        walk = np.clip(walk + rng.normal(0, 0.02 * half), mid - 0.8 * half, mid + 0.8 * half)
        s = walk.copy() if t % 13 != 5 else np.full(ds, np.nan)
        sd = mid + half * (3.0 if (t // 20) % 2 == 0 else -3.0) * rng.uniform(0.5, 1.0, ds)
        a = ifc.act(s, sd)
        if np.isnan(s).any():
            expected = twin.act(s, sd)
        else:
            if previous is not None:
                raw = c + 0.7 * (previous - s)
                c = np.clip(raw, -half, half)
                clipped += int(np.any(raw != c))
            previous = sd
            expected = twin.act(s, sd + c)
        assert np.array_equal(a, expected), t
        assert np.array_equal(ifc.compensation, c), t
    assert clipped > 5                       # the anti-windup bound was met, not only the interior


def test_the_compiled_lstm_step_is_the_virtual_machines_to_1e12():
    from softctl.controllers.rnn import SEQUENCE_LENGTH, _lstm_step
    rng = np.random.default_rng(3)
    for ds, da in ((1, 1), (2, 2)):
        pure, compiled = _lstm_step(ds, da, 32, 2, compiled=False), _lstm_step(ds, da, 32, 2)
        assert compiled.name().endswith("_c"), "no C compiler here? the compiled path fell back"
        n = pure.sparsity_in(3).numel()
        for _ in range(20):
            args = [rng.uniform(-1, 1, SEQUENCE_LENGTH * (ds + da)), rng.normal(0, 20, ds), rng.normal(0, 20, ds),
                    rng.normal(0, 0.3, n), np.r_[rng.normal(0, 5, ds), rng.uniform(1, 30, ds), 0.1 * np.ones(da),
                                                 0.8 * np.ones(da)]]
            for a, b in zip(pure(*args), compiled(*args)):
                assert np.abs(np.asarray(a) - np.asarray(b)).max() <= 1e-12
    # compiled with -ffast-math: the process must keep subnormal numbers (no flush-to-zero mode)
    smallest_normal = np.array(np.finfo(float).tiny)
    assert smallest_normal / 4.0 > 0.0
