"""OnlineLinearRegression: trust region, damped Gauss-Newton identities, RLS, NaN safety."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from softctl.solvers import UPDATE_RULES, OnlineLinearRegression

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(rule=st.sampled_from(UPDATE_RULES), radius=st.floats(1e-4, 10.0),
       window=st.integers(1, 4), data=st.data())
def test_no_step_is_longer_than_the_trust_radius(rule, radius, window, data):
    p, m = data.draw(st.integers(1, 5)), data.draw(st.integers(1, 3))
    W0 = data.draw(arrays(float, (p, m), elements=finite))
    reg = OnlineLinearRegression(W0, rule=rule, trust_radius=radius, window=window,
                                 damping=1e-3, covariance=10.0, max_covariance_trace=1e6)
    for _ in range(5):
        phi = data.draw(arrays(float, p, elements=finite))
        y = data.draw(arrays(float, m, elements=finite))
        before = reg.weights
        length = reg.update(phi, y)
        moved = np.linalg.norm(reg.weights - before)
        assert moved <= radius * (1 + 1e-9) + 1e-12
        assert length == pytest.approx(moved, rel=1e-6, abs=1e-12)


def test_lm_one_sample_is_the_damped_eq_2_12():
    """rho (phi phi^T + lambda I)^-1 phi E, solved directly, equals the closed form used."""
    rng = np.random.default_rng(0)
    W0 = rng.normal(size=(3, 2))
    phi, y = rng.normal(size=3) * [100, 100, 1], rng.normal(size=2)
    reg = OnlineLinearRegression(W0, rule="lm", trust_radius=np.inf, damping=2.0, step_size=0.7)
    reg.update(phi, y)
    E = (y - phi @ W0)[None, :]
    expected = 0.7 * np.linalg.solve(np.outer(phi, phi) + 2.0 * np.eye(3), phi[:, None] @ E)
    assert np.allclose(reg.weights - W0, expected, atol=1e-12)


def test_lm_window_is_damped_gauss_newton_over_the_window():
    rng = np.random.default_rng(1)
    W0 = rng.normal(size=(3, 1))
    reg = OnlineLinearRegression(W0, rule="lm", trust_radius=np.inf, damping=0.5, window=3)
    Phi, Y = rng.normal(size=(3, 3)), rng.normal(size=(3, 1))
    W = W0.copy()
    for i in range(3):
        reg.update(Phi[i], Y[i])
        P, R = Phi[: i + 1], Y[: i + 1] - Phi[: i + 1] @ W
        W = W + np.linalg.solve(P.T @ P + 0.5 * np.eye(3), P.T @ R)
    assert np.allclose(reg.weights, W, atol=1e-12)


def test_nlms_and_lm_coincide_on_one_sample_and_differ_on_a_window():
    rng = np.random.default_rng(2)
    W0 = rng.normal(size=(3, 1))
    samples = [(rng.normal(size=3), rng.normal(size=1)) for _ in range(5)]
    for window, same in ((1, True), (3, False)):
        regs = [OnlineLinearRegression(W0, rule=r, trust_radius=np.inf, window=window)
                for r in ("lm", "nlms")]
        for phi, y in samples:
            for reg in regs:
                reg.update(phi, y)
        assert np.allclose(regs[0].weights, regs[1].weights) is same


def test_rls_without_forgetting_converges_to_batch_least_squares():
    rng = np.random.default_rng(3)
    W_true = rng.normal(size=(4, 2))
    Phi = rng.normal(size=(400, 4))
    Y = Phi @ W_true + 0.01 * rng.normal(size=(400, 2))
    reg = OnlineLinearRegression(np.zeros((4, 2)), rule="rls", trust_radius=np.inf,
                                 forgetting=1.0, covariance=1e4, max_covariance_trace=1e9)
    for phi, y in zip(Phi, Y):
        reg.update(phi, y)
    batch = np.linalg.lstsq(Phi, Y, rcond=None)[0]
    assert np.allclose(reg.weights, batch, atol=1e-3)


@pytest.mark.parametrize("rule", UPDATE_RULES)
@pytest.mark.parametrize("bad", ["phi", "y"])
def test_non_finite_sample_is_skipped_and_changes_nothing(rule, bad):
    rng = np.random.default_rng(4)
    reg = OnlineLinearRegression(rng.normal(size=(3, 1)), rule=rule, window=2)
    reg.update(rng.normal(size=3), rng.normal(size=1))
    W, P = reg.weights, reg.covariance_matrix
    phi, y = rng.normal(size=3), rng.normal(size=1)
    if bad == "phi":
        phi[1] = np.nan
    else:
        y[0] = np.inf
    assert reg.update(phi, y) == 0.0
    assert np.array_equal(reg.weights, W) and np.array_equal(reg.covariance_matrix, P)
    assert reg.n_skipped == 1


@pytest.mark.parametrize("kwargs", [dict(rule="gd"), dict(trust_radius=0), dict(step_size=2.5),
                                    dict(damping=-1), dict(window=0), dict(forgetting=1.5)])
def test_bad_options_are_refused(kwargs):
    with pytest.raises(ValueError):
        OnlineLinearRegression(np.zeros((3, 1)), **kwargs)
