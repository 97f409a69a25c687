"""Shared test helpers."""

import os
import shutil
import tempfile

import numpy as np
import pytest

# softctl's cache (softctl.cache: trained networks, compiled code): one of the test session's own,
# never the user's (subprocesses inherit it), removed when the session ends
_CACHE = os.environ["SOFTCTL_CACHE_DIR"] = tempfile.mkdtemp(prefix="softctl-test-cache-")
os.environ.pop("SOFTCTL_NO_CACHE", None)


def pytest_sessionfinish(session, exitstatus):
    shutil.rmtree(_CACHE, ignore_errors=True)


class ArxPlant:
    """s_{t+1} = Al s_t + Bl a_t + Gl a_{t-1}: a plant whose exact inverse is AdapJ's form.

    a_t = Bl^-1 s_{t+1} - Bl^-1 Al s_t - Bl^-1 Gl a_{t-1}, so
    A0 = Bl^-1, A1 = -Bl^-1 Al, B0 = -Bl^-1 Gl.
    """

    name = "arx"

    def __init__(self, Al, Bl, Gl, dt=0.1):
        self.Al, self.Bl, self.Gl = (np.atleast_2d(np.asarray(m, float)) for m in (Al, Bl, Gl))
        self.dt = dt
        self.state_dim = self.Al.shape[0]
        self.action_dim = self.Bl.shape[1]
        self.reset()

    def reset(self, seed=None):
        self.s = np.zeros(self.state_dim)
        self.a_prev = np.zeros(self.action_dim)
        return self.s.copy()

    def step(self, a):
        a = np.asarray(a, float).reshape(self.action_dim)
        self.s = self.Al @ self.s + self.Bl @ a + self.Gl @ self.a_prev
        self.a_prev = a.copy()
        return self.s.copy()

    def inverse(self):
        Binv = np.linalg.inv(self.Bl)
        return Binv, -Binv @ self.Al, -Binv @ self.Gl


@pytest.fixture
def arx_1d():
    return ArxPlant([[0.8]], [[30.0]], [[-6.0]])


@pytest.fixture
def arx_2d():
    return ArxPlant([[0.7, 0.05], [-0.02, 0.75]], [[25.0, 2.0], [-1.5, 28.0]],
                    [[-4.0, 0.3], [0.2, -5.0]])
