"""Does a twin predict the rig's closed loop? A recorded run replayed on a twin, compared.

A twin (a calibrated plant, :func:`softctl.models.calibrate`) exists to say what a controller
will do on the rig before it runs there. :func:`validate` takes a recorded closed-loop run
(a rig run's ``log.jsonl``, or a CSV file of any tool's), runs the same controller (a
controller file, :mod:`softctl.controller_files`: the same matrices, the same options) on the
twin towards the same targets over several noise draws, and compares::

    recording = read_closed_loop("runs/rig/log.jsonl")
    report = validate(recording, lambda seed: make_plant("pneumatic", seed=seed, **params),
                      lambda: load_controller("adapj.json"), seeds=5)
    report["ratio"]            # predicted MAE / measured MAE

``softctl validate`` runs it and writes ``validation.json`` and ``validation.png``.

The recording's convention is softctl's time series (:class:`softctl.Result`): row ``t`` holds
``s_t``, ``a_t`` and ``sd_t``; ``a_t`` was chosen for ``sd_{t+1}``, the next row's target.
The measured MAE is the mean over ``t >= 1`` of ``|s_t - sd_t|`` (mm, the Euclidean norm
over the outputs), as :attr:`softctl.Result.mae` has it. The twin starts at its rest state,
as the rig did at the run's reset.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .protocols import Controller, Plant
from .runner import Result, run
from .tasks import Task

__all__ = ["read_closed_loop", "validate", "write_validation"]


def read_closed_loop(path, *, s_columns=None, a_columns=None, sd_columns=None, time_column: str | None = None,
                     dt: float | None = None) -> Result:
    """A recorded closed-loop run as a :class:`~softctl.Result` (``step_time`` NaN: not
    recorded): the ``"run"`` phase of a rig log (``.jsonl``), a softctl run's ``result.npz``
    (``softctl run`` on a twin, say: a run to check another twin against), or a CSV file with the named
    columns (row ``t``: ``s_t``, ``a_t``, ``sd_t``; the last row's action may be blank).
    Every malformed file gets one ``ValueError`` naming the file (and the line and column)."""
    from .hil.log import read_log
    from .recordings import _names, _number, _period, _rows, log_phase, phase_arrays

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    if path.suffix == ".npz":                  # a softctl run's result.npz (a simulated "recording")
        try:
            with np.load(path) as f:
                arrays = {k: np.asarray(f[k], dtype=float) for k in ("s", "a", "sd", "dt")}
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(f"{path}: not a softctl result.npz ({exc})") from None
        return Result(arrays["s"], arrays["a"], arrays["sd"], float(arrays["dt"]), np.full(len(arrays["a"]), np.nan),
                      info={"source": str(path)})
    if path.suffix == ".jsonl":
        log = read_log(path)
        start, steps = log_phase(log, path, "run")
        if any(x.get("sd") is None for x in steps):
            raise ValueError(f"{path}: the run phase has samples without targets (sd): a log written "
                             "before softctl logged them")
        s, a = phase_arrays(start, steps)
        targets = np.array([x["sd"] for x in steps], dtype=float)
        sd = np.vstack([targets[:1], targets])        # sd_0 is not scored: the first target held
        summary = log.get("summary") or {}
        info = {"source": str(path), "controller": log["header"].get("controller"), "stopped": summary.get("stopped")}
        return Result(s, a, sd, float(log["header"]["dt_s"]), np.full(len(a), np.nan), info=info)
    if not (s_columns and a_columns and sd_columns):
        raise ValueError(f"{path}: a CSV recording needs --s-columns, --a-columns and --sd-columns")
    s_names, a_names, sd_names = (_names(c, what) for c, what in
                                  ((s_columns, "s_columns"), (a_columns, "a_columns"), (sd_columns, "sd_columns")))
    if len(sd_names) != len(s_names):
        raise ValueError(f"{path}: {len(s_names)} s columns but {len(sd_names)} sd columns")
    index, body = _rows(path, s_names + a_names + sd_names + ([time_column] if time_column else []), least=3)
    column = lambda names, blank_is_nan, what, rows: np.array(
        [[_number(path, index, line, row, n, blank_is_nan=blank_is_nan, what=what) for n in names] for line, row in rows])
    s = column(s_names, True, "measurement", body)
    a = column(a_names, False, "action", body[:-1])
    sd = column(sd_names, False, "target", body)
    if np.abs(a).max() > 1 + 1e-9:
        raise ValueError(f"{path}: actions must lie in [-1, 1]; the largest is {np.abs(a).max():g}")
    return Result(s, a, sd, _period(path, index, body, time_column, dt), np.full(len(a), np.nan),
                  info={"source": str(path)})


def _rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.nanmean(x ** 2, axis=0))


def validate(recording: Result, twin: Callable[[int], Plant], controller: Callable[[], Controller], *,
             seeds: int = 5, progress: Callable[[str], None] | None = None) -> dict:
    """Replay ``recording``'s targets with ``controller()`` (a fresh controller each draw) on
    ``twin(seed)`` for seeds ``0 .. seeds - 1``; compare with the recording.

    Returns ``{"measured_mae_mm", "predicted_mae_mm" (mean over seeds),
    "predicted_mae_std_mm", "ratio" (predicted / measured), "predicted_mae_by_seed_mm",
    "fit_percent" (per output, the predicted path's fit to the measured one, mean over seeds),
    "action_rms_difference" (per action, mean over seeds), "steps", "dt_s", "seeds",
    "_runs" (the predicted Results)}``.
    """
    from .identification import fit_percent

    if int(seeds) != seeds or seeds < 1:
        raise ValueError(f"seeds must be a whole number >= 1, got {seeds!r}")
    first = twin(0)
    ds, da = recording.s.shape[1], recording.a.shape[1]
    if (first.state_dim, first.action_dim) != (ds, da):
        raise ValueError(f"the recording is {ds}-D with {da} actions, the twin {first.state_dim}-D "
                         f"with {first.action_dim}")
    if abs(first.dt - recording.dt) > 1e-9 * recording.dt:
        raise ValueError(f"the recording's period is {recording.dt:g} s, the twin's {first.dt:g} s")
    task = Task("recorded", recording.sd, recording.dt)
    runs, maes, fits, action_rms = [], [], [], []
    for seed in range(int(seeds)):
        plant = first if seed == 0 else twin(seed)
        ctrl = controller()
        dims = (getattr(ctrl, "state_dim", ds), getattr(ctrl, "action_dim", da))
        if dims != (ds, da):
            raise ValueError(f"the controller is {dims[0]}-D with {dims[1]} actions, the recording {ds}-D with {da}")
        result = run(plant, ctrl, task, seed=seed)
        runs.append(result)
        maes.append(result.mae)
        fits.append(fit_percent(recording.s[1:], result.s[1:]))
        action_rms.append(_rms(recording.a - result.a))
        if progress:
            progress(f"seed {seed}: predicted MAE {result.mae:.3f} mm (measured {recording.mae:.3f} mm)")
    measured, predicted = float(recording.mae), float(np.mean(maes))
    return {"measured_mae_mm": measured, "predicted_mae_mm": predicted,
            "predicted_mae_std_mm": float(np.std(maes, ddof=1)) if len(maes) > 1 else 0.0,
            "ratio": predicted / measured if measured > 0 else math.nan,
            "predicted_mae_by_seed_mm": [float(m) for m in maes],
            "fit_percent": np.mean(fits, axis=0).tolist(),
            "action_rms_difference": np.mean(action_rms, axis=0).tolist(),
            "steps": int(len(recording.a)), "dt_s": recording.dt, "seeds": int(seeds), "_runs": runs}


def write_validation(report: dict, recording: Result, out, **extra) -> list[Path]:
    """``validation.json`` (the report, ``extra`` keys beside it) and ``validation.png``: the
    measured path against the twin's (seed 0, the other seeds' band), then each action."""
    import json

    from matplotlib.figure import Figure

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    record = {**extra, **{k: v for k, v in report.items() if not k.startswith("_")}}
    files = [out / "validation.json", out / "validation.png"]
    files[0].write_text(json.dumps(record, indent=2) + "\n")
    runs = report["_runs"]
    t = recording.time
    ds, da = recording.s.shape[1], recording.a.shape[1]
    fig = Figure(figsize=(12, 2.4 * (ds + da)), layout="constrained")
    axes = fig.subplots(ds + da, 1, sharex=True, squeeze=False)
    for i in range(ds):
        ax = axes[i, 0]
        stack = np.array([r.s[:, i] for r in runs])
        if len(runs) > 1:
            ax.fill_between(t, stack.min(axis=0), stack.max(axis=0), color="tab:red", alpha=0.2,
                            lw=0, label=f"twin, {len(runs)} seeds")
        ax.plot(t, recording.sd[:, i], color="0.6", lw=1.0, ls="--", label="target")
        ax.plot(t, recording.s[:, i], "k", lw=0.9, label=f"measured (MAE {report['measured_mae_mm']:.3f} mm)")
        ax.plot(t, runs[0].s[:, i], color="tab:red", lw=0.9,
                label=f"twin (MAE {report['predicted_mae_mm']:.3f} ± {report['predicted_mae_std_mm']:.3f} mm; "
                      f"fit {report['fit_percent'][i]:.1f} %)")
        ax.set_ylabel(f"s[{i}] (mm)")
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(alpha=0.3)
    for j in range(da):
        ax = axes[ds + j, 0]
        ax.step(t[:-1], recording.a[:, j], "k", lw=0.8, where="post", label="measured")
        ax.step(t[:-1], runs[0].a[:, j], color="tab:red", lw=0.8, where="post",
                label=f"twin (rms difference {report['action_rms_difference'][j]:.3f})")
        ax.set_ylabel(f"a[{j}]")
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(f"recorded run against the twin: predicted / measured MAE = {report['ratio']:.2f}")
    axes[-1, 0].set_xlabel("time (s)")
    fig.savefig(files[1], dpi=110)
    return files
