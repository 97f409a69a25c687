"""The one contract every controller meets (softctl.Controller), checked on each."""

import numpy as np
import pytest

import softctl
from softctl.controllers import IFC, NMPC, RNN, AdapJ, IterativeMPC, Jacobian
from softctl.models import PseudoRigidFinger


@pytest.fixture(scope="module")
def finger_data():
    finger = PseudoRigidFinger()
    return finger, softctl.babble(finger, 400, seed=0)


@pytest.fixture(scope="module")
def small_rnn(finger_data):
    # a quick network: the contract does not depend on training length
    return RNN.fit(finger_data[1], 400, max_epochs=3, seed=0)


def build(name, finger_data, small_rnn):
    finger, data = finger_data
    return {
        "adapj": lambda: AdapJ.fit(data),
        "jacobian": lambda: Jacobian.initialise(finger),
        "jacobian_qp": lambda: Jacobian.initialise(finger, form="qp", rate_limit=0.3),
        "mpc": lambda: IterativeMPC.fit(data, 400),
        "rnn": lambda: small_rnn,
        "ifc": lambda: IFC(small_rnn, gain=0.2),
        "nmpc": lambda: NMPC(finger, horizon=5, rate_limit=0.5),
    }[name]()


# NMPC's are the model's physical parameters, which it knows and does not adapt
EXPECTED_PARAMS = {"adapj": 3, "jacobian": 1, "jacobian_qp": 1, "mpc": 4, "rnn": 13089, "ifc": 13090, "nmpc": 6}


@pytest.mark.parametrize("name", list(EXPECTED_PARAMS))
def test_controller_contract(name, finger_data, small_rnn):
    controller = build(name, finger_data, small_rnn)
    assert isinstance(controller, softctl.Controller)
    assert controller.n_params == EXPECTED_PARAMS[name]
    rng = np.random.default_rng(11)
    controller.reset(np.array([rng.uniform(-50, 50)]))
    for _ in range(200):
        s = np.array([rng.uniform(-140, 140)])
        sd = np.array([rng.uniform(-130, 130)])
        a = controller.act(s, sd)
        assert a.shape == (1,) and np.isfinite(a).all() and np.abs(a).max() <= 1.0
    # a missing measurement holds the last action; a bad shape raises
    held = controller.act(np.array([np.nan]), np.array([10.0]))
    assert np.array_equal(held, a)
    assert np.array_equal(controller.act(None, np.array([10.0])), a)
    with pytest.raises(ValueError):
        controller.act(np.zeros(2), np.zeros(1))
    with pytest.raises(ValueError):
        controller.act(np.zeros(1), np.array([np.inf]))
    # reset gives a fresh, repeatable run (to the QP tolerance: OSQP warm-starts)
    controller.reset(np.zeros(1))
    first = [controller.act(np.array([x]), np.array([20.0]))[0] for x in (0.0, 5.0, 9.0)]
    controller.reset(np.zeros(1))
    again = [controller.act(np.array([x]), np.array([20.0]))[0] for x in (0.0, 5.0, 9.0)]
    assert np.allclose(first, again, atol=1e-6)


def test_the_controllers_clip_is_numpys():
    """controllers._common.clipped against ndarray.clip, bit for bit, over random vectors with
    NaN, infinite, signed-zero and boundary entries."""
    from softctl.controllers._common import clipped
    rng = np.random.default_rng(11)
    values = np.array([0.0, -0.0, 0.3, -1.0, 1.0, 1.5, -7.0, np.nan, np.inf, -np.inf])
    for _ in range(500):
        x = rng.choice(values, int(rng.integers(1, 5))) * rng.choice([1.0, 0.5])
        low, high = sorted(rng.uniform(-2, 2, 2))
        got, expected = clipped(x, low, high), x.clip(low, high)
        assert got.dtype == expected.dtype and got.shape == expected.shape
        assert np.array_equal(got, expected, equal_nan=True)
        assert np.array_equal(np.signbit(got), np.signbit(expected))


def test_the_gates_one_pass_read_is_read_inputs_then_the_gate():
    """JumpGate.read, the controllers' input path, against read_inputs followed by the gate on a
    second gate, over random sequences of measurements: finite, NaN, infinite, huge, missing,
    out of reach, scalars and lists; the same results, the same errors and the same counts."""
    from softctl.controllers._common import JumpGate, read_inputs
    rng = np.random.default_rng(9)
    values = [0.0, 0.4, -0.7, 3.0, 50.0, 1e300, 1.7e308, np.nan, np.inf]
    for ds in (1, 2, 3):
        one, two = JumpGate(1.0, 5.0), JumpGate(1.0, 5.0)
        one.reset(np.zeros(ds))
        two.reset(np.zeros(ds))
        for _ in range(1500):
            s = None if rng.random() < 0.1 else rng.choice(values, ds, p=[.3, .2, .2, .1, .05, .05, .04, .03, .03])
            sd = rng.choice(values[:5], ds) if rng.random() < 0.97 else np.full(ds, np.nan)
            if s is not None and ds == 1 and rng.random() < 0.2:
                s = float(s[0])                     # a scalar, as_vector's other case
            elif s is not None and rng.random() < 0.1:
                s = list(s)
            try:
                expected = read_inputs(s, sd, ds)
            except ValueError as error:
                with pytest.raises(ValueError, match=str(error)[:20]):
                    one.read(s, sd, ds)
                continue
            expected = (two(expected[0]), expected[1])
            got = one.read(s, sd, ds)
            assert (got[0] is None) == (expected[0] is None)
            if got[0] is not None:
                assert np.array_equal(got[0], expected[0])
            assert np.array_equal(got[1], expected[1])
            assert (one.n_rejected, one._steps, one._last) == (two.n_rejected, two._steps, two._last)
        assert one.n_rejected > 20


def test_a_measurement_is_missing_exactly_when_an_entry_is_not_finite():
    """The shared input check, over random vectors with NaN, infinite and huge finite entries
    (whose squares or sums overflow): ``s`` is missing iff one of its entries is not finite, and
    a target with one raises."""
    from softctl.controllers._common import read_inputs
    rng = np.random.default_rng(4)
    values = np.array([0.0, -2.5, 1e300, -1e300, 1.7e308, np.nan, np.inf, -np.inf])
    for _ in range(2000):
        ds = int(rng.integers(1, 4))
        s, sd = rng.choice(values, ds), rng.choice(values, ds)
        if not np.isfinite(sd).all():
            with pytest.raises(ValueError, match="sd_next must be finite"):
                read_inputs(s, sd, ds)
            continue
        got, target = read_inputs(s, sd, ds)
        assert target is sd
        assert (got is None) == (not np.isfinite(s).all())
