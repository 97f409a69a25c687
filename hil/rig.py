"""The pneumatic rig as a :class:`softctl.Plant`: valves + tracker + a paced loop + safety.

Usage (needs the rig, or ``softctl hil emulate``)::

    with RigPlant(ValveBoard(url), UdpTracker(port=9000), dt=0.1, log="runs/rig/log.jsonl") as rig:
        result = softctl.run(rig, controller, task)
    rig.timing()            # jitter, overruns, dropouts, measurement age, serial retries

Sampling semantics (the rule every step enforces). ``step(a_t)`` sends
``a_t`` at once, at ``sent_t`` on the monotonic clock, and returns
``s_{t+1}``: a tracker frame whose capture time (see
:mod:`softctl.hil.tracker`) is **at or after** ``sent_t``. A frame captured
before ``sent_t`` is never passed off as the response to ``a_t``: if no
fresh frame comes within the step's bounded wait, ``s_{t+1}`` is NaN and
the step counts as a dropout with reason ``"stale"`` (frames came, all
older than the action) or ``"no data"``/``"occluded"``. For every step the
log records the frame's capture time, its age when used (capture to use)
and the delay from the action's send to the capture.

Pacing: what sets the instant of ``s_{t+1}``.

- ``"tracker"``: the loop is paced by the tracker's frames, every ``k``-th
  frame, ``k = tracker rate / control rate`` (a whole number, else a clear
  error). ``s_{t+1}`` is the first fresh frame captured at least
  ``(k - 1/2)`` frame periods after ``s_t``'s -- the first, not the newest,
  so that a late loop still measures on the tracker's grid -- and the
  measurement instants are one control period apart, the action going out
  right after each.
  The usual way with motion capture; the only correct one when the tracker
  runs at (or at a small multiple of) the control rate, where the phase
  between two free-running clocks would otherwise decide whether a frame
  predates the action. Jitter is the pick-up's lateness after the frame's
  due arrival (its capture plus the declared latency: a frame held back
  on its way adds the hold); an overrun is a step entered after then.
- ``"clock"``: fixed-rate ticks at ``t0 + k dt`` on the monotonic clock
  (sleep, then spin the last ``spin`` s), for a tracker whose rate is not a
  whole multiple of the control rate (a 100 Hz Vicon and 8 or 15 Hz
  control). Which frame is ``s_{t+1}`` depends on how fast the tracker is:

  * *fast* (a frame period at most ``frame_wait``, 0.3 dt: at least 3.3
    frames a step): the first fresh frame *captured* at or after tick
    ``t + 1``; the action goes out as soon as it has come. The time from a
    measurement's capture to the next action is then the tracker's latency
    and the controller's step, not a frame's age at the tick. It matters: at
    8 Hz, AdapJ's spiral MAE on the manipulator rose from 0.44 mm with a 2 ms
    lead to 0.71 mm with a 5 ms one (plant time; a rig run's logged intervals
    replayed in simulation). The ticks fall a quarter of a frame period (at
    most ``phase_margin``, 3 ms) before a capture.
  * *slow*: the newest fresh frame captured at or before tick ``t + 1``,
    else the first fresh one captured after it, waited for up to
    ``frame_wait``. The ticks fall just after a frame's arrival (the same
    margin: more than the arrival jitter), so each frame's age at its tick
    is as small as the two rates allow.

  Either way the ticks are phase-locked to the tracker at ``reset`` (the
  phase the two clocks happened to start in changes nothing), and a
  wake-up late by ``J`` delays the next action by ``J`` but does not move
  the measurement instant: frames captured between the tick and the late
  wake-up are passed over (the loop keeps every frame it has read and not
  used, see below). The measurement instants are the tracker's frames
  nearest the ticks, so their intervals alternate by up to a frame period
  (120 and 130 ms at 8 Hz with 100 Hz frames).
  Jitter is the wake-up's lateness after its tick. An overrun (``step``
  entered after its tick: the controller took longer than a period) sends
  at once, reads at once, and re-anchors the schedule one period later:
  missed ticks are skipped, never made up in a burst.

- ``"auto"`` (the default): ``reset`` measures the tracker's rate from the
  capture times of the frames it sees while settling, and takes
  ``"tracker"`` when that rate is within 2 % of a whole multiple of the
  control rate, ``"clock"`` otherwise. A tracker slower than the loop is an
  error in every mode: no step could have a fresh measurement.

Late actions. ``s_{t+1}`` answers ``a_t`` only if ``a_t`` went out soon after
``s_t``: if the loop stalls between them (a late wake-up, an overrun, a
machine busy elsewhere), ``a_{t-1}`` is held for part of the next interval
and ``s_{t+1} - s_t`` is not the response to one period of ``a_t``. In every
pacing, when ``a_t`` is sent more than ``max_lateness`` (half the period)
after ``s_t`` was due (its tick, or its frame's due arrival if later:
its capture plus the declared latency),
``s_{t+1}`` is a dropout with reason ``"late"``: the controllers hold and
learn nothing from it, and a fit on babbling leaves out the rows it is in.
Half: beyond it ``a_{t-1}``, not ``a_t``, drove most of the interval. (A
quarter discarded 10 % of a 100 Hz loop's steps on this 2-core machine under
two CPU-bound processes, where the loop's p99 lateness is 6 ms;
``benchmarks/bench_hil.py`` prints it.) Measured here: one 78 ms stall in 100
babbling steps (a 15 Hz loop at twice real time on a loaded machine: over two
periods) moved AdapJ's fitted Jacobian by a factor of 3.5 and raised its
spiral error by half when the step it spoiled was kept.

Frames delivered late. A frame's capture time comes from its arrival, less
the tracker's declared latency, less whatever delayed it beyond that, which
the UDP source measures from the sender's stamps
(:class:`~softctl.hil.tracker.CaptureClock`): a streamer that stalls holds
frames back and then delivers them together, and timed by arrival alone the
held frames would seem fresh (a CI run took one captured 2 ms before its
action for the action's response). Timed by capture, a held frame is stale
or, if it is ``s_t`` itself, makes ``a_t`` late (below): either way a dropout.

Frames in order. The loop keeps the frames it has read but not yet used
(with the tracker's ``read_all()``, every frame since the last read, oldest
first; a source with only ``read()`` gives its newest), so each rule above
picks by capture time among all of them, never just the newest at the
instant the loop happened to look. A frame without a capture time is stamped
when it is read.

Safety. Actions outside [-1, 1] raise ``ValueError`` (as a simulated plant's
do); each step moves every actuator by at most ``slew_limit``; chambers follow
eq. 3.2. A tracker frame that is missing, stale or occluded gives ``s = NaN``
(the controllers hold their action and learn nothing), and so does an
*implausible* one: a position farther from the last accepted one than
``max_speed`` (mm/s, plant time) times the time between their captures, plus
``position_tolerance`` (mm) -- a glitch, a swapped marker or a forged
datagram, never a measurement (reason ``"implausible"``); more than
``max_dropouts`` in a row, or a valid position outside ``workspace`` (mm),
vents the chambers and raises :class:`RigSafetyStop`. Every chamber is
vented on any exit: ``close()``, the ``with`` block ending normally or by an
exception (Ctrl-C included), and -- with :func:`vent_on_signals` -- SIGTERM.
"""

from __future__ import annotations

import collections
import dataclasses
import gc
import math
import signal
import time

import numpy as np

from softctl._checks import as_vector
from softctl.models.pneumatic import chamber_levels

from .log import SampleLog
from .tracker import TrackerSample
from .valves import ValveBoardError

__all__ = ["PACINGS", "RigPlant", "RigSafetyStop", "chamber_setpoints", "vent_on_signals"]


class RigSafetyStop(RuntimeError):
    """The run was stopped and the rig vented: tracker lost, or the end left the workspace."""


# Eq. 3.2, written once with the model: ``[a_h, a_v] -> [a_I, a_II, a_III, a_IV]``.
chamber_setpoints = chamber_levels


PACINGS = ("auto", "clock", "tracker")
# The plausibility limit's default, mm/s of plant time: about twice the simulated manipulator's
# top speed, 245 mm/s under full-range action steps on each robot of softctl.models.pneumatic in
# its rig reading (176 in the smooth one; tests/test_security.py measures it and checks this bound).
MAX_SPEED_MM_S = 500.0
# Clock pacing: the first tick falls ``phase_margin`` after a frame's arrival, at most this
# fraction of a tracker period, so that arrival jitter does not toss ticks to either side of a frame.
LOCK_FRACTION = 0.25


class RigPlant:
    """The rig; see the module docstring.

    Parameters
    ----------
    valves : ValveBoard
    tracker : a tracker source (``read() -> TrackerSample``, optionally ``wait(timeout)``)
    dt : float
        Control period, s.
    pacing : {"auto", "clock", "tracker"}
        What sets each measurement's instant (module docstring).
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
        Seconds ``reset`` waits vented before the run starts (and measures
        the tracker's rate).
    time_scale : float
        Plant seconds per wall-clock second: 1 on the rig; an emulator that
        runs its physics k times faster than real time needs k, so that ``dt``
        (what controllers and tasks see) stays the plant's period while the
        clock ticks every ``dt / k`` s.
    log : path, optional
        The JSON Lines sample log (see :mod:`softctl.hil.log`).
    spin : float
        The last part of each clock wait, s, spent spinning instead of sleeping.
    phase_margin : float
        Clock pacing: how long after a frame's arrival the ticks fall, s
        (wall clock; at most a quarter of a tracker period).
    origin : (2,) array, optional
        The tracker-frame position that is ``s = 0``, mm. By default the rest
        position the first ``reset`` measures, vented: positions are then
        relative to rest, as in simulation (see :mod:`softctl.recordings` on
        why AdapJ's fit needs it). ``workspace`` applies in this frame.
    max_speed : float or None
        The end's top plausible speed, mm/s of plant time (module docstring); None
        checks nothing. The default, :data:`MAX_SPEED_MM_S`, is twice the simulated
        manipulator's own top speed.
    position_tolerance : float
        What a position may move beyond ``max_speed`` allows, mm (tracker noise).
    max_lateness : float
        The longest an action may follow its measurement's due time, as a fraction of
        the period; a later one's measurement is a dropout ``"late"`` (module docstring).
    """

    name = "rig"
    state_dim = 2
    action_dim = 2

    def __init__(self, valves, tracker, *, dt: float = 0.1, pacing: str = "auto",
                 slew_limit: float = 2.0, workspace=(-50.0, 50.0), max_dropouts: int = 5,
                 settle: float = 1.0, log=None, log_header: dict | None = None,
                 spin: float = 0.0015, time_scale: float = 1.0, phase_margin: float = 0.003,
                 origin=None, max_speed: float | None = MAX_SPEED_MM_S, position_tolerance: float = 2.0,
                 max_lateness: float = 0.5):
        if not dt > 0 or not time_scale > 0:
            raise ValueError(f"dt and time_scale must be > 0, got {dt}, {time_scale}")
        if pacing not in PACINGS:
            raise ValueError(f"pacing must be one of {PACINGS}, got {pacing!r}")
        if not ((max_speed is None or max_speed > 0) and position_tolerance >= 0):
            raise ValueError(f"max_speed must be > 0 mm/s (or None) and position_tolerance >= 0 mm, got "
                             f"{max_speed}, {position_tolerance}")
        if not max_lateness > 0:
            raise ValueError(f"max_lateness must be > 0 (a fraction of the period), got {max_lateness}")
        self.max_lateness = float(max_lateness)
        self.max_speed = None if max_speed is None else float(max_speed)
        self.position_tolerance = float(position_tolerance)
        self._accepted: tuple[np.ndarray, float] | None = None   # the last plausible (s, capture time)
        self.valves, self.tracker = valves, tracker
        self._latency = float(getattr(tracker, "latency", 0.0))     # the source's capture-to-delivery, s
        self._read_all = getattr(tracker, "read_all", None)          # a queueing source's every frame
        self.dt, self.slew_limit = float(dt), float(slew_limit)
        self.time_scale = float(time_scale)
        self.period = self.dt / self.time_scale      # wall-clock seconds per step
        self.requested_pacing = pacing
        self.pacing: str | None = None
        self.workspace, self.max_dropouts = tuple(workspace), int(max_dropouts)
        self.settle, self.spin, self.phase_margin = float(settle), float(spin), float(phase_margin)
        self.origin: np.ndarray | None = None if origin is None else as_vector(origin, 2, "origin").copy()
        self.phase: str | None = None       # what the caller is doing ("babble", "run"): logged with each step
        self._resets = 0
        self.frame_wait = 0.3 * self.period
        self.tracker_rate: float | None = None        # frames per wall-clock second, measured by reset
        self.frames_per_step: int | None = None     # k, with tracker pacing
        self.fast_tracker = False                   # clock pacing: measure at the first frame after a tick
        self._log = SampleLog(log, {"dt_s": dt, "time_scale": time_scale, "slew_limit": slew_limit,
                                    "pacing": pacing, "workspace_mm": workspace,
                                    **(log_header or {})}) if log else None
        self._annotation: dict = {}     # the runner's fields for the next step's record
        self._a = np.zeros(2)
        self.applied_action = np.zeros(2)
        self._next = math.nan               # clock: the next tick; tracker: the last capture (nan: no reset yet)
        self._due = math.nan                # when the last measurement was due (its tick or arrival)
        self._t = 0
        self._jitter: list[float] = []
        self._exec: list[float] = []
        self._lateness: list[float] = []
        self._age: list[float] = []
        self._delay: list[float] = []
        self._overruns = 0
        self.dropouts: dict[str, int] = {}              # reason -> count
        self.n_dropouts = self._consecutive = self.max_consecutive_dropouts = 0
        self._closed = False
        # frames read from the tracker and not yet used, oldest first, each with a capture time
        self._pending: collections.deque[TrackerSample] = collections.deque()

    # -- the Plant protocol -------------------------------------------------------------
    def reset(self, seed: int | None = None) -> np.ndarray:
        """Vent, wait ``settle`` s watching the tracker (its rate decides ``"auto"`` pacing),
        then return the next valid frame to arrive (waiting up to 1 s for it): ``s_0``.

        From here to ``close`` Python's cyclic garbage collector is off and
        the objects alive now are frozen out of it: a full collection over
        the heap of numpy, CasADi and PyTorch takes tens of milliseconds,
        which at 100 Hz is a missed period.
        """
        gc.collect()
        gc.freeze()
        gc.disable()
        vented = time.monotonic()
        self._send(np.zeros(2))
        self._a = np.zeros(2)
        self._pending.clear()
        captures, _ = self._watch(vented + self.settle)
        self._choose_pacing(captures)
        deadline = time.monotonic() + 1.0           # s_0: a frame that has just arrived
        sample = _NO_FRAME
        while not sample.valid:
            _, sample = self._watch(time.monotonic() + 0.02, need_frame=True)
            if not sample.valid and time.monotonic() > deadline:
                self._stop("no tracker frame within 1 s of reset")
        if self.origin is None:
            self.origin = sample.position.copy()    # at rest, vented: s = 0 here
        self._resets += 1
        s0 = self._measure(sample)      # s_0 is the reference the next steps are judged against
        self._accepted = (sample.position.copy(), sample.capture_time)
        if self._log is not None:
            self._log.write({"kind": "reset", "reset": self._resets, "phase": self.phase,
                             "s0": s0, "origin": self.origin, "frame": sample.frame})
        now = time.monotonic()
        if self.pacing == "clock":     # phase-locked to s_0's frame (module docstring)
            margin = min(LOCK_FRACTION / self.tracker_rate, self.phase_margin) if self.tracker_rate else 0.0
            if self.fast_tracker:      # a quarter frame before a capture
                self._next = sample.capture_time + self.period - margin
            else:                      # just after a frame's arrival
                arrival = min(now, sample.capture_time + self._latency)
                self._next = arrival + margin + self.period
        else:
            self._next = sample.capture_time
        self._t = 0
        self._consecutive = 0
        self._due = time.monotonic()
        return s0

    def step(self, a) -> np.ndarray:
        entered = time.monotonic()
        a = as_vector(a, 2, "action")
        if not np.isfinite(a).all() or np.abs(a).max() > 1.0 + 1e-9:
            raise ValueError(f"action must be finite and within [-1, 1], got {a}")
        if math.isnan(self._next):
            raise RuntimeError("call reset() before step()")
        a = self._a + np.clip(np.clip(a, -1, 1) - self._a, -self.slew_limit, self.slew_limit)
        status = self._send(a)
        sent = time.monotonic()
        lateness = sent - self._due
        self._a = a
        self.applied_action = a.copy()     # what babbling records (softctl.babble)
        if self.pacing == "clock":
            sample, overrun, jitter = self._clock_sample(entered, sent)
        else:
            sample, overrun, jitter = self._tracker_sample(entered, sent)
        used = time.monotonic()
        self._overruns += overrun
        self._jitter.append(jitter)
        self._lateness.append(lateness)
        if sample.valid and lateness > self.max_lateness * self.period:
            sample = _invalid(sample, "late")
        sample = self._plausible(sample)
        s = self._measure(sample)
        captured = sample.capture_time if sample.is_frame else math.nan
        age: float | None = None
        delay: float | None = None
        if sample.valid:
            age, delay = used - captured, captured - sent
            self._age.append(age)
            self._delay.append(delay)
        self._exec.append(used - entered)
        if self._log is not None:
            annotation, self._annotation = self._annotation, {}
            self._log.sample(t=self._t, phase=self.phase, reset=self._resets, time_s=used,
                             sd=annotation.get("sd"), a=a,
                             setpoints=chamber_setpoints(a), s=s, sent_time=sent,
                             frame=sample.frame, tracker_time=sample.timestamp,
                             capture_time=captured if sample.is_frame else None,
                             age_ms=None if age is None else age * 1e3,
                             delay_ms=None if delay is None else delay * 1e3,
                             valid=sample.valid, reason=sample.reason or None,
                             jitter_us=jitter * 1e6, exec_us=self._exec[-1] * 1e6,
                             lateness_ms=lateness * 1e3,
                             overrun=overrun, board_faults=status.faults if status else None,
                             params=annotation.get("params"))
        self._t += 1
        return s

    def annotate(self, **fields) -> None:
        """Fields to write with the next step's log record (:class:`softctl.protocols.Annotated`):
        ``softctl.run`` gives ``sd`` (the target, mm) and ``params`` (an adaptive
        controller's parameters). The rig knows nothing of controllers; without a log,
        nothing is kept."""
        if self._log is not None:
            self._annotation = fields

    # -- pacing ---------------------------------------------------------------------------
    def _watch(self, until: float, need_frame: bool = False):
        """Use up every frame until ``until`` (or until a valid one has come, with
        ``need_frame``): (their capture times, the newest valid sample, or a no-data one)."""
        captures, newest = [], _NO_FRAME
        while time.monotonic() < until:
            self._pull()
            while self._pending:
                sample = self._pending.popleft()
                captures.append(sample.capture_time)
                if sample.valid:
                    newest = sample
            if need_frame and newest.valid:
                break
            self._tracker_wait(min(until - time.monotonic(), 0.05))
        return captures, newest

    def _tracker_wait(self, timeout: float) -> None:
        timeout = max(0.0, timeout)      # a deadline just passed: poll, never a negative wait
        wait = getattr(self.tracker, "wait", None)
        if wait is not None:
            wait(timeout)
        else:
            time.sleep(min(timeout, 0.0002))

    def _choose_pacing(self, captures: list) -> None:
        intervals = np.diff(captures)
        intervals = intervals[intervals > 0]
        self.tracker_rate = 1.0 / float(np.median(intervals)) if intervals.size >= 3 else None
        pacing, per_step = self.requested_pacing, None
        if self.tracker_rate is not None:
            per_step = self.tracker_rate * self.period            # frames per control step
            if per_step < 0.98:
                self._stop(f"the tracker's rate ({self.tracker_rate / self.time_scale:.3g} Hz) is "
                           f"below the control rate ({1 / self.dt:.3g} Hz): no step could have a "
                           "fresh measurement; lower --rate")
        whole = per_step is not None and round(per_step) >= 1 and \
            abs(per_step / round(per_step) - 1) <= 0.02
        if pacing == "auto":
            pacing = "tracker" if whole else "clock"
        elif pacing == "tracker" and not whole:
            rate = "unmeasured (fewer than 4 frames while settling)" if self.tracker_rate is None else \
                f"{self.tracker_rate / self.time_scale:.4g} Hz"
            self._stop(f"tracker pacing needs the control rate to divide the tracker's rate, "
                       f"which is {rate}; the control rate is {1 / self.dt:.4g} Hz. Use a rate of "
                       "tracker rate / k for a whole k, or pacing 'clock'")
        self.pacing = pacing
        self.frames_per_step = int(round(per_step)) if pacing == "tracker" and per_step is not None else None
        self.fast_tracker = pacing == "clock" and self.tracker_rate is not None and \
            1.0 / self.tracker_rate <= self.frame_wait
        if self._log is not None:
            self._log.write({"kind": "pacing", "pacing": pacing, "fast_tracker": self.fast_tracker,
                             "tracker_rate_hz": None if self.tracker_rate is None
                             else self.tracker_rate / self.time_scale,
                             "frames_per_step": self.frames_per_step})

    def _clock_sample(self, entered: float, sent: float):
        """Fixed ticks: with a fast tracker the first frame captured at or after the tick, else
        the newest captured at or before it (and after ``sent``), else the first after it;
        waiting up to ``frame_wait``."""
        overrun = entered > self._next
        if overrun:
            self._next = time.monotonic()
        else:
            self._wait(self._next)
        woke = time.monotonic()
        jitter = woke - self._next
        tick = max(self._next, sent)
        sample = self._fresh(sent, tick if self.fast_tracker else sent, tick, woke + self.frame_wait)
        self._due = max(tick, sample.capture_time + self._latency) \
            if sample.is_frame else time.monotonic()
        self._next += self.period
        return sample, overrun, jitter

    def _tracker_sample(self, entered: float, sent: float):
        """Frame pacing: the first frame captured after ``sent`` and at least ``k - 1/2`` frame
        periods after the last measurement's (``self._next``)."""
        assert self.tracker_rate is not None and self.frames_per_step is not None   # set by reset
        frame_period, k = 1.0 / self.tracker_rate, self.frames_per_step
        due = self._next + k * frame_period     # expected capture
        overrun = entered > due
        earliest = max(self._next + (k - 0.5) * frame_period, sent)
        deadline = max(due, sent + frame_period) + max(0.5 * frame_period, self.frame_wait)
        sample = self._fresh(sent, earliest, earliest, deadline)
        now = time.monotonic()
        if sample.valid or sample.is_frame:
            self._next = sample.capture_time
            self._due = self._next + self._latency
            jitter = max(0.0, now - self._due)
        else:      # nothing usable: keep the grid, one control period on
            self._next, self._due = due, now
            jitter = 0.0
        return sample, overrun, jitter

    def _fresh(self, sent: float, earliest: float, latest: float, deadline: float):
        """Among the frames captured at or after ``earliest`` (itself >= ``sent``): the newest
        captured at or before ``latest``, else the first captured after it, waiting until
        ``deadline`` for one; else a dropout, ``"stale"`` when a frame older than the action
        came. Frames captured after the one returned stay for the next step."""
        stale, best = False, None
        while True:
            self._pull()
            while self._pending:
                captured = self._pending[0].capture_time
                if captured < earliest:
                    stale |= captured < sent
                    self._pending.popleft()
                elif captured <= latest:
                    best = self._pending.popleft()
                else:
                    break
            if best is not None:
                return best
            if self._pending:
                return self._pending.popleft()
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return _no_frame("stale" if stale else "no data")
            self._tracker_wait(min(remaining, 0.05))

    def _wait(self, until: float) -> None:
        remaining = until - time.monotonic()
        if remaining > self.spin:
            time.sleep(remaining - self.spin)
        while time.monotonic() < until:
            pass

    # -- the parts ----------------------------------------------------------------------
    def _send(self, a: np.ndarray):
        try:
            return self.valves.send(chamber_setpoints(a))
        except ValveBoardError as exc:
            self.close(summary={"stopped": stop_reason(exc)})     # close is once: the reason now
            raise

    def _measure(self, sample) -> np.ndarray:
        if not sample.valid:
            self.n_dropouts += 1
            reason = sample.reason or "no data"
            self.dropouts[reason] = self.dropouts.get(reason, 0) + 1
            self._consecutive += 1
            self.max_consecutive_dropouts = max(self.max_consecutive_dropouts, self._consecutive)
            if self._consecutive > self.max_dropouts:
                self._stop(f"{self._consecutive} tracker dropouts in a row ({reason})")
            return np.full(2, np.nan)
        assert self.origin is not None          # set by reset before any measurement
        s = sample.position - self.origin
        self._consecutive = 0
        lo, hi = self.workspace
        if np.any(s < lo) or np.any(s > hi):
            self._stop(f"the end left the workspace: {s.round(2)} mm from the origin {self.origin.round(2)}")
        return s

    def _pull(self) -> None:
        """Append the frames the tracker has received since the last read to the pending
        ones (``read_all()`` where the source has it, else its ``read()``), each with a
        capture time (the read's where the source gives none). An event a frame reports
        (a new stream) goes into the log as its own record, whether or not the frame
        becomes a measurement."""
        samples = self._read_all() if self._read_all is not None else [self.tracker.read()]
        now = time.monotonic()
        for sample in samples:
            if getattr(sample, "event", "") and self._log is not None:
                self._log.write({"kind": "tracker", "event": sample.event, "frame": sample.frame,
                                 "t": self._t, "time_s": now})
            if not sample.is_frame:
                continue
            if not math.isfinite(sample.capture_time):
                sample = dataclasses.replace(sample, capture_time=now)
            self._pending.append(sample)

    def _plausible(self, sample):
        """``sample``, or a dropout ``"implausible"`` in its place when its position is farther
        from the last accepted one than ``max_speed`` allows since that one's capture."""
        if not sample.valid or self.max_speed is None:
            return sample
        captured = sample.capture_time
        if self._accepted is not None:
            last, when = self._accepted
            reach = self.max_speed * max(0.0, captured - when) * self.time_scale + self.position_tolerance
            if float(np.linalg.norm(sample.position - last)) > reach:
                return _invalid(sample, "implausible")
        self._accepted = (sample.position.copy(), captured)
        return sample

    def _stop(self, why: str):
        self.close(summary={"stopped": why})
        raise RigSafetyStop(f"rig stopped and vented: {why}")

    def timing(self) -> dict:
        """Per-step timing, measurement age and fault counts so far (us, ms as named)."""
        jitter = np.array(self._jitter) * 1e6
        execution = np.array(self._exec) * 1e6
        age, delay = np.array(self._age) * 1e3, np.array(self._delay) * 1e3
        stat = lambda x, f: float(f(x)) if x.size else None
        p99 = lambda x: np.percentile(x, 99)
        return {"steps": len(self._jitter), "dt_s": self.dt, "period_s": self.period,
                "pacing": self.pacing, "frames_per_step": self.frames_per_step,
                "fast_tracker": self.fast_tracker,
                "tracker_rate_hz": None if self.tracker_rate is None
                else self.tracker_rate / self.time_scale,
                "overruns": self._overruns,
                "jitter_us_median": stat(jitter, np.median),
                "jitter_us_p99": stat(jitter, p99),
                "jitter_us_max": stat(jitter, np.max),
                "exec_us_median": stat(execution, np.median),
                "exec_us_p99": stat(execution, p99),
                "lateness_ms_p99": stat(np.array(self._lateness) * 1e3, p99),
                "age_ms_median": stat(age, np.median), "age_ms_p99": stat(age, p99),
                "delay_ms_min": stat(delay, np.min), "delay_ms_median": stat(delay, np.median),
                "tracker_dropouts": self.n_dropouts,
                "tracker_dropouts_by_reason": dict(self.dropouts),
                "tracker_max_consecutive_dropouts": self.max_consecutive_dropouts,
                "serial_commands": getattr(self.valves, "n_commands", None),
                "serial_retries": getattr(self.valves, "n_retries", None),
                "serial_timeouts": getattr(self.valves, "n_timeouts", None),
                "serial_rejected_frames": getattr(self.valves, "n_rejected", None),
                "serial_clamped_commands": getattr(self.valves, "n_clamped", None),
                "tracker_rejected_datagrams": dict(getattr(self.tracker, "rejected", {})),
                "tracker_restarts": getattr(self.tracker, "n_restarts", None),
                **_clock_figures(getattr(self.tracker, "clock", None))}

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

    def __exit__(self, exc_type, exc, tb) -> None:
        # every end that is not the task's own is named in the log's summary (the replay reads it)
        self.close(summary=None if exc_type is None else {"stopped": stop_reason(exc)})


def _clock_figures(clock) -> dict:
    """What a source's :class:`~softctl.hil.tracker.CaptureClock` measured: whether its
    stamps time the frames, how often they stopped keeping pace, and the frames it found
    delivered late (beyond the declared latency)."""
    if clock is None:
        return {}
    return {"tracker_stamps_trusted": clock.trusted, "tracker_clock_resets": clock.n_resets,
            "tracker_delayed_frames": clock.n_delayed,
            "tracker_delivery_delay_ms_max": clock.max_delay_seen * 1e3}


def _invalid(sample: TrackerSample, reason: str) -> TrackerSample:
    """``sample``'s frame as a dropout for ``reason``: its position is not a measurement."""
    return TrackerSample(np.full(2, np.nan), sample.timestamp, sample.frame, False, reason,
                         sample.capture_time, sample.event)


def _no_frame(reason: str) -> TrackerSample:
    return TrackerSample(np.full(2, np.nan), math.nan, -1, False, reason)


_NO_FRAME = _no_frame("no data")


def stop_reason(exc: BaseException) -> str:
    """What ended a run early, in the words of the log's ``stopped``: a signal, Ctrl-C, the
    valve board, or the error itself."""
    from .valves import ValveBoardError
    if isinstance(exc, KeyboardInterrupt):
        text = str(exc)
        if text.startswith("signal "):
            number = int(text.split()[1])
            return f"{signal.Signals(number).name} received" if number in signal.Signals._value2member_map_ \
                else text
        return "SIGINT received (Ctrl-C)"
    if isinstance(exc, ValveBoardError):
        return f"valve board: {exc}"
    return f"{type(exc).__name__}: {exc}"


def vent_on_signals(rig: RigPlant, signals=(signal.SIGTERM,)) -> None:
    """Make ``signals`` vent the rig and end the process as SIGINT would (KeyboardInterrupt).

    SIGINT already raises KeyboardInterrupt, which the ``with`` block turns
    into a vent; this gives SIGTERM the same path.
    """
    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")
    for sig in signals:
        signal.signal(sig, handler)
