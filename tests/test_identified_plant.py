"""Issue 34: an identified model as a plant (its innovations form, simulated), on data this test
makes from a known ARX system."""

import json
import subprocess
import sys

import numpy as np
import pytest

from softctl import Dataset
from softctl.identification import fit_percent, identify, simulate_arx
from softctl.models.identified import IdentifiedPlant, InnovationsModel

THETA = [np.array([[1.2, 0.1], [-0.05, 1.1]]), np.array([[-0.4, 0.0], [0.02, -0.3]])]
PSI = [np.array([[2.0, 0.3], [0.0, 1.5]]), np.array([[0.5, 0.0], [0.1, 0.4]])]
SIGMA = np.array([[0.09, 0.02], [0.02, 0.04]])      # the innovations' covariance, mm^2


def known_arx(n=4000, seed=0) -> Dataset:
    """ARX(2, 2) data drawn here: s_{t+1} = sum Th_i s_{t-i} + sum Ps_j a_{t-j} + e_{t+1}."""
    rng = np.random.default_rng(seed)
    a = np.clip(rng.uniform(-1, 1, (n, 2)), -1, 1)
    e = rng.multivariate_normal(np.zeros(2), SIGMA, n + 1)
    s = np.zeros((n + 1, 2))
    for t in range(1, n):
        s[t + 1] = THETA[0] @ s[t] + THETA[1] @ s[t - 1] + PSI[0] @ a[t] + PSI[1] @ a[t - 1] + e[t + 1]
    return Dataset(s, a, 0.1)


def test_the_innovations_form_is_the_arx_model_and_its_noise():
    report = identify(known_arx(), orders=(2,), holdout=0.2)
    model = report["innovations"]
    k, ds = 2, 2
    assert np.allclose(model.K[:ds], np.eye(ds)) and np.allclose(model.K[ds:], 0)    # ARX's structural K
    assert np.allclose(model.C[:, :ds], THETA[0], atol=0.02) and np.allclose(model.C[:, k * ds: k * ds + 2], PSI[0], atol=0.02)
    assert np.allclose(model.Sigma, SIGMA, rtol=0.1, atol=0.005), model.Sigma
    # its free run, noise off, from the held-out part's start, is identify's free run
    data = known_arx()
    n_train = report["train_samples"]
    s_test, a_test = data.s[n_train:], data.a[n_train:]
    plant = IdentifiedPlant(model, noise=0.0)
    # x_2 = [s_1, s_0, a_1, a_0] of the held-out part: the state before s_2
    s = [plant.reset(x0=np.concatenate([s_test[1], s_test[0], a_test[1], a_test[0]]))]
    s += [plant.step(a_test[t]) for t in range(2, len(a_test))]
    expected = simulate_arx([np.array(m) for m in report["models"][0]["Theta"]],
                            [np.array(m) for m in report["models"][0]["Psi"]], s_test[:2], a_test)
    assert np.allclose(np.array(s), expected[2:], atol=1e-9)
    assert fit_percent(s_test[2:], np.array(s)) == pytest.approx(report["fit_percent_free_run"], abs=1e-6)


def test_the_plants_innovations_have_the_models_covariance_seeded():
    model = InnovationsModel.from_arx(THETA, PSI, SIGMA, 0.1)
    plant = IdentifiedPlant(model, seed=3)
    plant.reset(seed=3)
    errors = []
    for _ in range(6000):
        predicted = model.C @ (model.A @ plant._x + model.B @ np.zeros(2) + model.K @ plant._e)
        errors.append(plant.step(np.zeros(2)) - predicted)
    assert np.allclose(np.cov(np.array(errors).T), SIGMA, rtol=0.08, atol=0.003)
    first = [IdentifiedPlant(model, seed=5).reset() for _ in range(2)]
    assert np.array_equal(*first)
    with pytest.raises(ValueError, match="D = 0"):
        IdentifiedPlant(InnovationsModel(model.A, model.B, model.C, np.ones((2, 2)), model.K, SIGMA, 0.1))
    with pytest.raises(ValueError, match="Sigma must be symmetric positive semi-definite"):
        InnovationsModel.from_arx(THETA, PSI, -SIGMA, 0.1)


def test_cli_identify_then_run_on_the_identified_twin(tmp_path):
    known_arx(1500).to_csv(tmp_path / "k.csv")
    cli = [sys.executable, "-m", "softctl.cli"]
    done = subprocess.run(cli + ["identify", "--data", str(tmp_path / "k.csv"), "--s-columns", "s0,s1",
                                 "--a-columns", "a0,a1", "--time-column", "t", "--s-origin", "none",
                                 "--orders", "1:3", "--out", str(tmp_path / "id")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    model_file = tmp_path / "id" / "model.json"
    assert InnovationsModel.load(model_file).dt == pytest.approx(0.1)
    runs = [subprocess.run(cli + ["run", "--plant-model", str(model_file), "--controller", "adapj", "--seed", "4",
                                  "--no-progress", "--json", "--out", str(tmp_path / f"r{i}")],
                           capture_output=True, text=True, timeout=300) for i in range(2)]
    for r in runs:
        assert r.returncode == 0, r.stderr
    maes = [json.loads(r.stdout)["summary"]["mae_mm"] for r in runs]
    assert maes[0] == maes[1] and np.isfinite(maes[0])            # seeded
    both = subprocess.run(cli + ["run", "--plant-model", str(model_file), "--plant-params", str(model_file),
                                 "--out", str(tmp_path / "b")], capture_output=True, text=True, timeout=300)
    assert both.returncode == 2 and "not both" in both.stderr
    (tmp_path / "bad.json").write_text('{"format": "softctl-innovations-model", "A": [[1]]}')
    bad = subprocess.run(cli + ["run", "--plant-model", str(tmp_path / "bad.json"), "--out", str(tmp_path / "c")],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "a damaged model file" in bad.stderr, bad.stderr
