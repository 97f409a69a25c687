"""Issue 34: the noise intensities by the prediction-error method, on data this test makes."""

import casadi as ca
import numpy as np
import pytest

from softctl import Dataset
from softctl.models import SymbolicModel, estimate_noise


def spring_mass() -> SymbolicModel:
    """A damped spring-mass pushed by 3 a: position x (mm), velocity v; a model of the test's."""
    x, v, a, k = ca.SX.sym("x"), ca.SX.sym("v"), ca.SX.sym("a"), ca.SX.sym("k")
    xdot = ca.vertcat(v, -k * x - 1.5 * v + 30 * a)
    return SymbolicModel(x=ca.vertcat(x, v), a=a, p=k, ode=xdot, xdot=xdot, output=x,
                         parameters={"k": 4.0}, x0=np.zeros(2))


def recorded(sigma_m: float, sigma_p: float, n: int = 3000, seed: int = 0) -> tuple:
    """Data from the discrete model with process noise on the velocity and measurement noise,
    drawn here with numpy (the test's generator, not softctl's plants)."""
    model = spring_mass().discrete(0.1)
    rng = np.random.default_rng(seed)
    a = np.clip(np.cumsum(rng.normal(0, 0.2, (n, 1)), axis=0) * 0.3, -1, 1)
    x = np.zeros(2)
    s = np.empty((n + 1, 1))
    for t in range(n + 1):
        s[t] = np.array(model.h(x, [4.0])).ravel() + rng.normal(0, sigma_m)
        if t < n:
            x = np.array(model.F(x, a[t], [4.0])).ravel() + np.array([0.0, rng.normal(0, sigma_p)])
    return model, Dataset(s, a, 0.1)


@pytest.mark.parametrize("sigma_m, sigma_p", [(0.3, 0.5), (0.1, 1.5)])
def test_the_noise_of_a_linear_plant_is_recovered_within_ten_percent(sigma_m, sigma_p):
    """Where the process noise shows through the measurement noise. (Where it hardly does, 1 mm
    of measurement noise over 0.2 of velocity noise, the likelihood is flat: the estimate ranged
    0.20-0.27 over three seeds.)"""
    model, data = recorded(sigma_m, sigma_p)
    found = estimate_noise(model, [4.0], data, shape=[0.0, 1.0])
    assert found["measurement_noise_std_mm"] == pytest.approx(sigma_m, rel=0.10), found
    assert found["process_noise_std"] == pytest.approx(sigma_p, rel=0.10), found


def test_measurement_noise_alone_and_what_cannot_be_estimated():
    model, data = recorded(0.5, 0.0)
    found = estimate_noise(model, [4.0], data)
    assert found["process_noise_std"] is None
    assert found["measurement_noise_std_mm"] == pytest.approx(0.5, rel=0.10), found
    frozen = Dataset(np.full((200, 1), 3.0), data.a[:199], 0.1)
    with pytest.raises(ValueError, match="constant or too few"):
        estimate_noise(model, [4.0], frozen)
    with pytest.raises(ValueError, match="period is 0.2 s, the model's 0.1 s"):
        estimate_noise(model, [4.0], Dataset(data.s, data.a, 0.2))
