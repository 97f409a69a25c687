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


@pytest.mark.parametrize("window, p, m, rho, radius", [(50, 8, 2, 1.0, 0.05), (5, 3, 1, 0.7, np.inf),
                                                        (12, 4, 2, 1.3, 0.5)])
def test_the_compiled_lm_window_step_gives_the_numpy_paths_numbers(window, p, m, rho, radius):
    """The compiled LM step over a full window against numpy's (compiled=False), sample for
    sample, to 1e-12: ordinary samples, a run of one repeated regressor (a window of rank
    one, that only the damping makes solvable), spikes, NaN samples and an active trust
    region. (A sample that may overflow the normal equations: the test after this one.)"""
    from softctl.solvers.online_regression import _lm_window_function

    assert _lm_window_function(window, p, m).name().endswith("_c")      # compiled, not the fallback
    rng = np.random.default_rng(window)
    W0 = rng.normal(size=(p, m))
    options = dict(rule="lm", trust_radius=radius, step_size=rho, damping=0.1, window=window)
    fast, pure = OnlineLinearRegression(W0, **options), OnlineLinearRegression(W0, compiled=False, **options)
    assert fast._lm_step is not None and pure._lm_step is None
    repeated = rng.normal(size=p)
    used = 0
    for t in range(6 * window):
        phi, y = rng.normal(size=p), rng.normal(size=m)
        if 2 * window <= t < 3 * window + 2:
            phi = repeated.copy()
        elif t % 17 == 5:
            phi[t % p] = np.nan
        elif t % 29 == 3:
            y *= 1e3
        assert fast.update(phi, y) == pytest.approx(pure.update(phi, y), rel=1e-12, abs=1e-15)
        np.testing.assert_allclose(fast.weights, pure.weights, rtol=0, atol=1e-12 * (1 + np.abs(pure.weights).max()))
        assert (fast.n_updates, fast.n_clipped, fast.n_skipped) == (pure.n_updates, pure.n_clipped, pure.n_skipped)
        used += fast._filled == window
    assert used > 4 * window and fast.n_skipped > 0 and (radius == np.inf or fast.n_clipped > 0)


def test_a_sample_that_may_overflow_the_normal_equations_takes_numpys_path():
    """|phi|^2 ~ 1e120 filling the window: numpy's path (under errstate), never the compiled
    step, with numpy's numbers exactly (the two regressions bit for bit the same before it)."""
    class Refuse:
        def __call__(self, W, step_size):
            raise AssertionError("the compiled step was called")

    rng = np.random.default_rng(3)
    W0 = rng.normal(size=(4, 2))
    fast = OnlineLinearRegression(W0, rule="lm", trust_radius=np.inf, window=6)
    pure = OnlineLinearRegression(W0, rule="lm", trust_radius=np.inf, window=6, compiled=False)
    for _ in range(5):                                  # a window not yet full: numpy's for both
        phi, y = rng.normal(size=4), rng.normal(size=2)
        fast.update(phi, y), pure.update(phi, y)
    assert np.array_equal(fast.weights, pure.weights)
    fast._lm_step = Refuse()
    phi, y = 1e60 * rng.normal(size=4), rng.normal(size=2)
    assert fast.update(phi, y) == pure.update(phi, y)
    assert np.array_equal(fast.weights, pure.weights)
    assert (fast.n_updates, fast.n_skipped) == (pure.n_updates, pure.n_skipped)


def test_where_the_lm_window_step_cannot_be_compiled_numpy_takes_it_with_a_warning(monkeypatch):
    from softctl import _jit
    from softctl.solvers import online_regression

    failing = lambda f, flags, what, **kw: _jit.jit(f, ({"compiler_flags": ["--no-such-flag"]},), what, **kw)
    monkeypatch.setattr(online_regression, "jit", failing)
    online_regression._lm_window_function.cache_clear()        # compile afresh, and fail
    try:
        with pytest.warns(RuntimeWarning, match="the LM window step stays in numpy"):
            reg = OnlineLinearRegression(np.zeros((3, 1)), rule="lm", window=4)
    finally:
        online_regression._lm_window_function.cache_clear()    # the failure is not kept
    assert reg._lm_step is None
    rng = np.random.default_rng(0)
    for _ in range(8):
        reg.update(rng.normal(size=3), rng.normal(size=1))
    assert reg.n_updates == 8
