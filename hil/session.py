"""``softctl hil run``: babble on the rig, initialise a controller, run a task, write everything.

The same result files as ``softctl run`` (result.json, result.npz,
tracking.png) plus ``timing.json`` and the sample log ``log.jsonl``.
"""

from __future__ import annotations

import json
from pathlib import Path

from softctl.dataset import babble
from softctl.experiment import CONTROLLERS, make_controller, make_task
from softctl.experiment import babble_kind as default_babble_kind
from softctl.runner import run
from softctl.tasks import Task

from .realtime import enable_realtime, normal_priority
from .rig import MAX_SPEED_MM_S, RigPlant, vent_on_signals
from .tracker import open_tracker
from .valves import ValveBoard

__all__ = ["hil_run"]


def hil_run(serial: str, tracker: str, controller: str, task, rate: float, out, *,
            babble_samples: int | None = None, seed: int = 0, settle: float = 1.0,
            progress: bool = True, slew_limit: float = 2.0, max_dropouts: int = 5,
            time_scale: float = 1.0, pacing: str = "auto", realtime: bool = False,
            babble_kind: str | None = None, controller_file=None, tuned_for: str | None = None,
            setpoint_limit: float | None = None, max_speed: float | None = MAX_SPEED_MM_S) -> dict:
    """``rate`` is in control steps per *plant* second; with an emulator at
    ``time_scale`` k the loop ticks k times as often on the wall clock.
    ``pacing``: see :mod:`softctl.hil.rig`. ``realtime``: ask for SCHED_FIFO,
    mlockall and a pinned CPU (:mod:`softctl.hil.realtime`); what is refused is
    printed in one line and the run goes on. ``controller_file``: a controller
    saved by ``softctl fit --save``, run instead of one fitted on fresh babbling
    (the rig still rests and settles first). ``setpoint_limit``: the valve board's own
    set-point limit, a fraction of full scale (:meth:`ValveBoard.set_limit`; None leaves the
    board's). ``max_speed``: the rig's plausibility limit, mm/s (:class:`RigPlant`). ``task``: a
    task's name (``softctl.experiment.TASKS``) or a :class:`~softctl.tasks.Task` sampled at
    ``rate`` (a task file's)."""
    if not (rate > 0):
        raise ValueError(f"rate must be a positive number of Hz, got {rate!r}")
    task = task if isinstance(task, Task) else make_task(task, 1.0 / rate)
    if abs(task.dt * rate - 1.0) > 1e-9:
        raise ValueError(f"the task {task.name!r} is sampled every {task.dt:g} s, the rate {rate:g} Hz "
                         f"is every {1 / rate:g} s")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    loaded = None
    if controller_file is not None:
        from types import SimpleNamespace

        from softctl.controller_files import check_fits, load_controller
        loaded = load_controller(controller_file)
        # before the board is opened: the rig's dimensions, at the loop's period
        check_fits(loaded, controller_file, SimpleNamespace(state_dim=RigPlant.state_dim,
                                                            action_dim=RigPlant.action_dim, dt=1.0 / rate))
        controller = loaded.name
    n_samples = 0 if loaded is not None else (babble_samples or CONTROLLERS[controller][1])
    source = open_tracker(tracker)
    valves = ValveBoard(serial)
    if setpoint_limit is not None:
        try:
            valves.set_limit(setpoint_limit)
        except ValueError:
            valves.close()
            source.close()
            raise
    rig = RigPlant(valves, source, dt=1.0 / rate, time_scale=time_scale, settle=settle,
                   slew_limit=slew_limit, pacing=pacing, max_speed=max_speed,
                   max_dropouts=max_dropouts, log=out / "log.jsonl",
                   log_header={"controller": controller, "task": task.name, "serial": serial,
                               "tracker": tracker, "firmware": list(valves.hello.version) if valves.hello else None})
    vent_on_signals(rig)
    if realtime:        # after the set-up; the fit below runs at normal priority (hil.realtime)
        refused = enable_realtime()
        if refused:
            print("realtime: not permitted here, running without: " + "; ".join(refused), flush=True)
    try:
        with rig:
            babble_kind = babble_kind or default_babble_kind(rig)
            if progress and n_samples:
                print(f"babbling {n_samples} samples ({babble_kind}) on the rig at {rate:g} Hz "
                      f"(x{time_scale:g} of real time)", flush=True)
            rig.phase = "babble"
            data = babble(rig, n_samples, seed=seed, kind=babble_kind) if n_samples else None
            if progress and rig.pacing is not None:
                rate_hz = rig.timing()["tracker_rate_hz"]
                print(f"pacing: {rig.pacing}" + (f", every {rig.frames_per_step} frame(s)"
                                                 if rig.frames_per_step else "")
                      + (f"; tracker measured at {rate_hz:.1f} Hz" if rate_hz else ""), flush=True)
            with normal_priority():
                ctrl = loaded if loaded is not None else \
                    make_controller(controller, rig, seed=seed, n_samples=n_samples, data=data,
                                    tuned_for=tuned_for)
            rig.phase = "run"
            # the runner gives the rig's log each step's target and parameters (RigPlant.annotate)
            result = run(rig, ctrl, task, seed=seed, progress=progress)
            timing = rig.timing()
    finally:
        source.close()
    result.save(out)
    from softctl.plots import tracking_figure
    tracking_figure(result, out / "tracking.png", title=f"{controller} on the rig, task {task.name}")
    (out / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
    return {"result": result, "timing": timing}
