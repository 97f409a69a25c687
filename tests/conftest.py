"""Shared test helpers."""

import itertools
import os
import shutil
import tempfile

import numpy as np
import pytest

# softctl's cache (softctl.cache: trained networks, compiled code): one of the test session's own,
# never the user's (subprocesses inherit it), removed when the session ends. Under pytest-xdist
# the controller makes it and its workers share it (its writes are atomic and its builds locked:
# softctl/_jit.py), so a library or a network one worker builds, the other reads.
_WORKER = "PYTEST_XDIST_WORKER" in os.environ
_CACHE = os.environ.get("SOFTCTL_TEST_SESSION_CACHE") if _WORKER else None
_OWN_CACHE = _CACHE is None     # the controller's, or a worker's without its controller's folder
if _CACHE is None:
    _CACHE = os.environ["SOFTCTL_TEST_SESSION_CACHE"] = tempfile.mkdtemp(prefix="softctl-test-cache-")
os.environ["SOFTCTL_CACHE_DIR"] = _CACHE
os.environ.pop("SOFTCTL_NO_CACHE", None)


def pytest_sessionfinish(session, exitstatus):
    if _OWN_CACHE:
        shutil.rmtree(_CACHE, ignore_errors=True)


# The suite on several processes (pytest-xdist, `-n auto` in pyproject.toml). A test marked
# `realtime` passes by the wall clock: live rig runs against the emulator, RigPlant's loop, the
# simulated firmware. They are about half of the suite's time, mostly waiting (the rate test
# alone, idle: 194 s of CPU in 239 s, 0.8 of a core), and they are what other work beside them
# disturbs: at the same priority, the rate test's measurement age p99 went from 1.4-2.9 ms
# (alone) to 3.0-7.5 ms and its 5 %-drop case failed its bound.
# So when a session has both kinds, each process takes one group: one runs the realtime tests,
# one after another, as any process runs; the others split the rest between them, item by item,
# and go to SCHED_IDLE before their first test, so that they take only what the live runs leave.
# On 2 cores, 3 processes: the realtime one and two others (measured: 6.6-7.5 min in all,
# against 11.9 in one process; holding the others to one core, which the realtime one then had
# to itself, took 9.7 min and left the rate test's age p99 as it was). `-n 0`: one process.
def pytest_xdist_auto_num_workers(config):
    usable = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else range(os.cpu_count() or 1)
    cores = min(len(usable), 4)
    return cores + 1 if cores >= 2 else 0


_BESIDE_REALTIME = False        # this process is one of several, and one of them runs realtime tests


@pytest.hookimpl(trylast=True)  # after -k and -m have deselected
def pytest_collection_modifyitems(config, items):
    global _BESIDE_REALTIME
    others = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) - 1
    realtime = [item.get_closest_marker("realtime") is not None for item in items]
    # (not gated on --dist: a worker's config reads "no" there, whatever the controller was given)
    _BESIDE_REALTIME = _WORKER and others > 0 and any(realtime) and not all(realtime)
    if _BESIDE_REALTIME:        # one group a process (--dist loadgroup)
        # (Giving the realtime process a share of the rest after its live tests was tried, and
        # made the suite slower: docs/performance.md, "The test suite".)
        rest = itertools.cycle(f"other-{k}" for k in range(others))
        pinned: dict = {}       # same_process(name) -> its process: round-robin put such tests side
        for item, live in zip(items, realtime):   # by side, each compiling what the other did
            shared = item.get_closest_marker("same_process")
            group = "realtime" if live else pinned.setdefault(shared.args[0], next(rest)) if shared else next(rest)
            item.add_marker(pytest.mark.xdist_group(group))


_STEPPED_ASIDE = False


def pytest_runtest_setup(item):
    global _STEPPED_ASIDE
    if _BESIDE_REALTIME and not _STEPPED_ASIDE and item.get_closest_marker("realtime") is None:
        _STEPPED_ASIDE = True
        if not (hasattr(os, "SCHED_IDLE") and os.path.isdir("/proc/self/task")):
            os.nice(19)                                  # not Linux: a process's nice, the nearest
            return
        for thread in os.listdir("/proc/self/task"):    # Linux's policy is a thread's: numpy's
            try:                                         # BLAS threads exist already
                os.sched_setscheduler(int(thread), os.SCHED_IDLE, os.sched_param(0))
            except OSError:                              # a thread that has ended meanwhile
                pass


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
