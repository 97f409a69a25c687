"""Issue 34, item 2: subspace identification recovers a known innovations form, its K included.

The truth is a minimal third-order innovations form written here (not one of softctl's plants,
and not in ARX's structure: its noise is coloured, K is not [I; 0]); its data are drawn by numpy.
The state basis is arbitrary, so the checks compare what does not depend on it: the Markov
parameters C A^j B and C A^j K, Sigma, and the poles."""

import numpy as np
import pytest

from softctl import Dataset
from softctl.identification import fit_percent, identify
from softctl.models.identified import IdentifiedPlant, InnovationsModel
from softctl.subspace import default_horizon, fit_subspace, markov_parameters

A = np.array([[0.9, 0.2, 0.0], [-0.1, 0.7, 0.1], [0.0, 0.0, 0.5]])
B = np.array([[0.3, 0.0], [0.1, 0.4], [0.0, 0.5]])
C = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -0.3]])
K = np.array([[0.6, 0.1], [0.0, 0.5], [0.2, 0.3]])
SIGMA = np.array([[0.04, 0.01], [0.01, 0.09]])       # mm^2


def truth_data(n: int, seed: int = 0) -> Dataset:
    """n samples of the truth driven by uniform actions plus a slow walk (a babbling's mix)."""
    rng = np.random.default_rng(seed)
    a = 0.5 * rng.uniform(-1, 1, (n, 2)) + 0.05 * np.clip(np.cumsum(rng.normal(0, 0.2, (n, 2)), axis=0), -10, 10)
    x, s = np.zeros(3), np.empty((n + 1, 2))
    e = rng.multivariate_normal(np.zeros(2), SIGMA, n + 1)
    for t in range(n + 1):
        s[t] = C @ x + e[t]
        if t < n:
            x = A @ x + B @ a[t] + K @ e[t]
    return Dataset(s, a, 0.1)


def relative(x, y):
    return float(np.abs(x - y).max() / np.abs(y).max())


def test_subspace_recovers_the_known_markov_parameters_noise_gain_and_sigma():
    data = truth_data(20000)
    model = fit_subspace(data.s, data.a, 3, 0.1)
    G, H = markov_parameters(model)
    G0, H0 = markov_parameters(InnovationsModel(A, B, C, np.zeros((2, 2)), K, SIGMA, 0.1))
    # seeds 0-4 of this test gave 3.5-6.8 % and 1.8-6.1 %
    assert relative(G, G0) < 0.1, relative(G, G0)           # the action's impulse response
    assert relative(H, H0) < 0.08, relative(H, H0)          # the noise model: C A^j K
    assert np.allclose(model.Sigma, SIGMA, rtol=0.03, atol=0.001), model.Sigma
    # ARX(1, 1)'s structural K cannot model this coloured noise: its innovations are wider
    arx = identify(data, orders=(1,), holdout=0.2)["innovations"]
    assert np.trace(arx.Sigma) > 1.05 * np.trace(SIGMA)


def test_identify_subspace_chooses_the_order_and_its_plant_replays_the_free_run():
    data = truth_data(6000, seed=1)
    report = identify(data, orders=(1, 2, 3, 4), holdout=0.2, structure="subspace")
    assert report["structure"] == "subspace"
    assert report["chosen"]["order"] >= 2                     # a first order cannot hold the complex pair
    fits = {m["order"]: np.mean(m["fit_percent_free_run"]) for m in report["models"]}
    assert fits[1] < max(fits.values()) - 2, fits
    model = report["innovations"]
    assert model.K.shape == (report["chosen"]["order"], 2) and not np.allclose(model.K, 0)
    # run --plant-model's plant, noise off, from the held-out state, replays identify's free run
    arrays = report["_arrays"]
    plant = IdentifiedPlant(model, noise=0.0)
    a_test = data.a[report["train_samples"]:]
    warm = default_horizon(max(report["orders"]))             # the held-out samples that set the state
    s = [plant.reset(x0=arrays["x0_held_out"])] + [plant.step(a_test[t]) for t in range(warm, len(a_test))]
    assert np.allclose(np.array(s), arrays["simulated"][warm:], atol=1e-9)
    s_test = data.s[report["train_samples"]:]
    assert fit_percent(s_test[warm:], np.array(s)) == pytest.approx(report["fit_percent_free_run"], abs=1e-6)


def test_subspace_refuses_what_it_cannot_fit():
    data = truth_data(300)
    with pytest.raises(ValueError, match="too few"):
        fit_subspace(data.s, data.a, 3, 0.1)
    with pytest.raises(ValueError, match="cannot be seen"):
        fit_subspace(data.s, data.a, 30, 0.1, horizon=10)
    with pytest.raises(ValueError, match="structure must be one of"):
        identify(data, orders=(1,), structure="armax")
    s = truth_data(4000).s.copy()
    s[::3] = np.nan                                           # every window has a gap
    with pytest.raises(ValueError, match="complete windows"):
        fit_subspace(s, truth_data(4000).a, 3, 0.1)
