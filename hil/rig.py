"""The pneumatic rig as a :class:`softctl.Plant`: valves + tracker + a fixed-rate clock + safety.

>>> with RigPlant(ValveBoard(url), UdpTracker(port=9000), dt=0.1, log="runs/rig/log.jsonl") as rig:
...     result = softctl.run(rig, controller, task)
>>> rig.timing()            # jitter, overruns, dropouts, serial retries

Timing. Tick ``k`` is at ``t0 + k dt`` on the monotonic clock (``t0`` is set
by ``reset``). ``step(a_t)``, called after tick ``t``, sends ``a_t`` at once,
waits for tick ``t + 1`` (sleeping, then spinning the last ``spin`` seconds
for sub-millisecond accuracy) and reads the tracker: that is ``s_{t+1}``.
Jitter is the wake-up's lateness after its tick. **Overrun policy**: if
``step`` is entered after its tick has already passed (the controller took
longer than a period), the action is sent and the tracker read at once, the
overrun is counted, and the schedule re-anchors one period later: missed ticks
are skipped, never made up in a burst.

Safety. Actions outside [-1, 1] raise ``ValueError`` (as a simulated plant's
do); each step moves every actuator by at most ``slew_limit``; chambers follow
eq. 3.2. A tracker frame that is missing or occluded gives ``s = NaN`` (the
controllers hold their action and learn nothing); more than
``max_dropouts`` in a row, or a valid position outside ``workspace`` (mm),
vents the chambers and raises :class:`RigSafetyStop`. Every chamber is
vented on any exit: ``close()``, the ``with`` block ending normally or by an
exception (Ctrl-C included), and -- with :func:`vent_on_signals` -- SIGTERM.
"""

from __future__ import annotations

import gc
import signal
import time

import numpy as np

from softctl._checks import as_vector

from .log import SampleLog
from .valves import ValveBoardError

__all__ = ["RigPlant", "RigSafetyStop", "chamber_setpoints", "vent_on_signals"]


class RigSafetyStop(RuntimeError):
    """The run was stopped and the rig vented: tracker lost, or the end left the workspace."""


def chamber_setpoints(a: np.ndarray) -> np.ndarray:
    """Eq. 3.2: ``[a_h, a_v] -> [a_I, a_II, a_III, a_IV]``."""
    return np.array([max(0.0, a[0]), max(0.0, -a[0]), max(0.0, a[1]), max(0.0, -a[1])])


class RigPlant:
    """The rig; see the module docstring.

    Parameters
    ----------
    valves : ValveBoard
    tracker : a tracker source (``read() -> TrackerSample``)
    dt : float
        Control period, s.
    slew_limit : float
        Largest change of each action component per step. The default, 2,
        limits nothing inside [-1, 1]: AdapJ's fitted B0 is near -0.9 on the
        manipulator, so its actions alternate from step to step, and a
        tighter limit clips them and changes the closed loop (in simulation
        a limit of 1 raises its spiral MAE from 0.39 to 1.3 mm). Set the
        limit your valves need; babbling then records the applied actions.
    workspace : (float, float)
        Bounds of each coordinate of the end position, mm.
    max_dropouts : int
        Consecutive tracker dropouts tolerated.
    settle : float
        Seconds ``reset`` waits vented before the run starts.
    time_scale : float
        Plant seconds per wall-clock second: 1 on the rig; an emulator that
        runs its physics k times faster than real time needs k, so that ``dt``
        (what controllers and tasks see) stays the plant's period while the
        clock ticks every ``dt / k`` s.
    log : path, optional
        The JSON Lines sample log (see :mod:`softctl.hil.log`).
    spin : float
        The last part of each wait, s, spent spinning instead of sleeping.

    A step's measurement is the newest tracker frame at its tick, or, if none
    arrived during the period, the first to arrive within ``frame_wait``
    (0.3 dt) after it; after that the frame counts as dropped.
    """

    name = "rig"
    state_dim = 2
    action_dim = 2

    def __init__(self, valves, tracker, *, dt: float = 0.1, slew_limit: float = 2.0,
                 workspace=(-50.0, 50.0), max_dropouts: int = 5, settle: float = 1.0,
                 log=None, log_header: dict | None = None, spin: float = 0.0015,
                 time_scale: float = 1.0):
        if not dt > 0 or not time_scale > 0:
            raise ValueError(f"dt and time_scale must be > 0, got {dt}, {time_scale}")
        self.valves, self.tracker = valves, tracker
        self.dt, self.slew_limit = float(dt), float(slew_limit)
        self.time_scale = float(time_scale)
        self.period = self.dt / self.time_scale      # wall-clock seconds per step
        self.workspace, self.max_dropouts = tuple(workspace), int(max_dropouts)
        self.settle, self.spin = float(settle), float(spin)
        self.frame_wait = 0.3 * self.period
        self._log = SampleLog(log, {"dt_s": dt, "time_scale": time_scale, "slew_limit": slew_limit,
                                    "workspace_mm": workspace, **(log_header or {})}) if log else None
        self.controller = None          # set by the caller to log its parameters
        self.reference = None           # set by the caller to log sd_{t+1} with each step
        self._a = np.zeros(2)
        self.applied_action = np.zeros(2)
        self._next = None
        self._t = 0
        self._jitter, self._exec, self._overruns = [], [], 0
        self.n_dropouts = self._consecutive = self.max_consecutive_dropouts = 0
        self._closed = False

    # -- the Plant protocol -------------------------------------------------------------
    def reset(self, seed: int | None = None) -> np.ndarray:
        """Vent, wait ``settle`` s, read the end position (waiting up to 1 s for a frame): ``s_0``.

        From here to ``close`` Python's cyclic garbage collector is off and
        the objects alive now are frozen out of it: a full collection over
        the heap of numpy, CasADi and PyTorch takes tens of milliseconds,
        which at 100 Hz is a missed period.
        """
        gc.collect()
        gc.freeze()
        gc.disable()
        self._send(np.zeros(2))
        self._a = np.zeros(2)
        time.sleep(self.settle)
        deadline = time.monotonic() + 1.0
        while True:
            sample = self.tracker.read()
            if sample.valid:
                break
            if time.monotonic() > deadline:
                self._stop("no tracker frame within 1 s of reset")
            time.sleep(0.001)
        self._next = time.monotonic() + self.period
        self._t = 0
        self._consecutive = 0
        return sample.position.copy()

    def step(self, a) -> np.ndarray:
        entered = time.monotonic()
        a = as_vector(a, 2, "action")
        if not np.isfinite(a).all() or np.abs(a).max() > 1.0 + 1e-9:
            raise ValueError(f"action must be finite and within [-1, 1], got {a}")
        if self._next is None:
            raise RuntimeError("call reset() before step()")
        a = self._a + np.clip(np.clip(a, -1, 1) - self._a, -self.slew_limit, self.slew_limit)
        status = self._send(a)
        self._a = a
        self.applied_action = a.copy()     # what babbling records (softctl.babble)
        overrun = entered > self._next
        if overrun:
            self._overruns += 1
            self._next = time.monotonic()
        else:
            self._wait(self._next)
        woke = time.monotonic()
        self._jitter.append(woke - self._next)
        sample = self._fresh_sample()
        s = self._measure(sample)
        self._exec.append(time.monotonic() - entered)
        if self._log is not None:
            params = getattr(self.controller, "parameters", None)
            self._log.sample(t=self._t, time_s=woke, sd=self.reference, a=a,
                             setpoints=chamber_setpoints(a), s=s,
                             frame=sample.frame, tracker_time=sample.timestamp, valid=sample.valid,
                             jitter_us=self._jitter[-1] * 1e6, exec_us=self._exec[-1] * 1e6,
                             overrun=overrun, board_faults=status.faults if status else None,
                             params=params)
        self._t += 1
        self._next += self.period
        return s

    # -- the parts ----------------------------------------------------------------------
    def _wait(self, until: float) -> None:
        remaining = until - time.monotonic()
        if remaining > self.spin:
            time.sleep(remaining - self.spin)
        while time.monotonic() < until:
            pass

    def _fresh_sample(self):
        """The newest tracker frame; if none arrived since the last step, wait up to
        ``frame_wait`` for one (a tracker as fast as the loop beats with it)."""
        sample = self.tracker.read()
        until = time.monotonic() + self.frame_wait
        while not sample.valid and sample.reason == "no data" and time.monotonic() < until:
            time.sleep(0.0001)
            sample = self.tracker.read()
        return sample

    def _send(self, a: np.ndarray):
        try:
            return self.valves.send(chamber_setpoints(a))
        except ValveBoardError:
            self.close()
            raise

    def _measure(self, sample) -> np.ndarray:
        if not sample.valid:
            self.n_dropouts += 1
            self._consecutive += 1
            self.max_consecutive_dropouts = max(self.max_consecutive_dropouts, self._consecutive)
            if self._consecutive > self.max_dropouts:
                self._stop(f"{self._consecutive} tracker dropouts in a row ({sample.reason})")
            return np.full(2, np.nan)
        self._consecutive = 0
        lo, hi = self.workspace
        if np.any(sample.position < lo) or np.any(sample.position > hi):
            self._stop(f"the end left the workspace: {sample.position.round(2)} mm")
        return sample.position.copy()

    def _stop(self, why: str):
        self.close(summary={"stopped": why})
        raise RigSafetyStop(f"rig stopped and vented: {why}")

    def timing(self) -> dict:
        """Per-step timing and fault counts so far."""
        jitter = np.array(self._jitter) * 1e6
        execution = np.array(self._exec) * 1e6
        stat = lambda x, f: float(f(x)) if x.size else None
        return {"steps": len(self._jitter), "dt_s": self.dt, "period_s": self.period,
                "overruns": self._overruns,
                "jitter_us_median": stat(jitter, np.median),
                "jitter_us_p99": stat(jitter, lambda x: np.percentile(x, 99)),
                "jitter_us_max": stat(jitter, np.max),
                "exec_us_median": stat(execution, np.median),
                "exec_us_p99": stat(execution, lambda x: np.percentile(x, 99)),
                "tracker_dropouts": self.n_dropouts,
                "tracker_max_consecutive_dropouts": self.max_consecutive_dropouts,
                "serial_commands": getattr(self.valves, "n_commands", None),
                "serial_retries": getattr(self.valves, "n_retries", None),
                "serial_timeouts": getattr(self.valves, "n_timeouts", None),
                "serial_rejected_frames": getattr(self.valves, "n_rejected", None)}

    def close(self, summary: dict | None = None) -> None:
        """Vent every chamber (best effort), close the valves and the log. Idempotent."""
        if self._closed:
            return
        self._closed = True
        gc.enable()
        try:
            self.valves.close(vent=True)
        finally:
            if self._log is not None:
                self._log.close({**self.timing(), **(summary or {})})

    def __enter__(self) -> RigPlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def vent_on_signals(rig: RigPlant, signals=(signal.SIGTERM,)) -> None:
    """Make ``signals`` vent the rig and end the process as SIGINT would (KeyboardInterrupt).

    SIGINT already raises KeyboardInterrupt, which the ``with`` block turns
    into a vent; this gives SIGTERM the same path.
    """
    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")
    for sig in signals:
        signal.signal(sig, handler)
