"""The closed-loop runner and what it records.

>>> import tempfile, softctl
>>> from softctl.models import PseudoRigidFinger
>>> from softctl.controllers import AdapJ
>>> plant = PseudoRigidFinger()
>>> controller = AdapJ.fit(softctl.babble(plant, 100, seed=0))
>>> result = softctl.run(plant, controller, softctl.tasks.sine_steps())
>>> round(result.mae, 3), round(result.std, 3)             # mm, mm
(0.168, 3.476)
>>> folder = result.save(tempfile.mkdtemp())               # result.json + result.npz
>>> sorted(p.name for p in folder.iterdir())
['result.json', 'result.npz']
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .protocols import Adaptive, Annotated, Previewing, describe, fault_counts, matrices

__all__ = ["Result", "run"]


@dataclass
class Result:
    """One closed-loop run, in softctl's time-series convention.

    Attributes
    ----------
    s : (T + 1, ds) measurements, mm.
    a : (T, da) actions.
    sd : (T + 1, ds) references, mm.
    dt : control period, s.
    step_time : (T,) wall time of each ``controller.act``, s.
    parameters : (T + 1, p) or None
        The controller's parameters after reset and after each ``act``, for
        controllers that expose ``parameters`` (AdapJ: ``[A0 A1 B0]^T`` flat).
    info : dict
        ``controller``, ``plant``, ``task``, ``n_params``, ``fit_time_ms``, ``compile_ms``,
        ``n_fit_samples``; for AdapJ, ``matrices_initial`` / ``matrices_final``;
        this run's ``qp_solves`` and ``qp_failures`` (each failure a fallback to
        the controller's safe action) for QP controllers, and
        ``outliers_rejected`` (measurements the outlier gate refused).
    """

    s: np.ndarray
    a: np.ndarray
    sd: np.ndarray
    dt: float
    step_time: np.ndarray
    parameters: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        info = self.info
        who = f"{info.get('controller', '?')} on {info.get('plant', '?')}, task {info.get('task', '?')}"
        return (f"Result({who}: {self.a.shape[0]} steps of {self.dt:g} s, "
                f"MAE {self.mae:.3g} ± {self.std:.3g} mm)")

    def to_frame(self):
        """The run as a pandas DataFrame, one row per step ``t = 0..T``: ``time_s``,
        ``sd_i``, ``s_i`` (mm), ``a_i`` (the action chosen at ``t``; empty at ``T``),
        ``error_mm`` (empty at 0) and ``step_time_s``. Needs pandas (not a dependency of
        softctl: ``pip install pandas``); :meth:`to_csv` needs nothing."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("Result.to_frame needs pandas (pip install pandas); "
                              "Result.to_csv writes the same table without it") from None
        names, columns = self._columns()
        return pd.DataFrame(dict(zip(names, columns)))

    def to_csv(self, path) -> Path:
        """Write :meth:`to_frame`'s table as CSV (a header row, then one row per step;
        empty cells for what a step does not have)."""
        names, columns = self._columns()
        table = np.column_stack(columns)
        path = Path(path)
        with path.open("w") as f:
            f.write(",".join(names) + "\n")
            for row in table:
                f.write(",".join("" if not np.isfinite(v) else repr(float(v)) for v in row) + "\n")
        return path

    def _columns(self) -> tuple[list[str], list[np.ndarray]]:
        T1, nan = self.s.shape[0], np.full(1, np.nan)
        names, columns = ["t", "time_s"], [np.arange(T1, dtype=float), self.time]
        for label, arr in (("sd", self.sd), ("s", self.s)):
            names += [f"{label}_{i}" for i in range(arr.shape[1])]
            columns += list(arr.T)
        names += [f"a_{i}" for i in range(self.a.shape[1])]
        columns += [np.concatenate([col, nan]) for col in self.a.T]
        names += ["error_mm", "step_time_s"]
        columns += [np.concatenate([nan, self.error]), np.concatenate([self.step_time, nan])]
        return names, columns

    @property
    def time(self) -> np.ndarray:
        """Time of each row of ``s``, s, shape (T + 1,)."""
        return np.arange(self.s.shape[0]) * self.dt

    @property
    def error(self) -> np.ndarray:
        """Tracking error ``|s_t - sd_t|`` (Euclidean over dimensions), mm, t = 1..T, shape (T,)."""
        return np.linalg.norm(self.s[1:] - self.sd[1:], axis=1)

    @property
    def mae(self) -> float:
        """Mean absolute (Euclidean) tracking error, mm, over the steps with a measurement."""
        return float(np.nanmean(self.error)) if np.isfinite(self.error).any() else float("nan")

    @property
    def std(self) -> float:
        """Standard deviation of the tracking error, mm, over the steps with a measurement."""
        return float(np.nanstd(self.error)) if np.isfinite(self.error).any() else float("nan")

    @property
    def missing(self) -> int:
        """Steps whose measurement was missing (NaN: a tracker dropout on the rig)."""
        return int((~np.isfinite(self.error)).sum())

    def summary(self) -> dict:
        """The figures of ``result.json``: the run's error, timing, fit and fault counts, and the
        controller's matrices where it has them."""
        out = {k: self.info.get(k) for k in ("controller", "plant", "task")}
        out.update(
            mae_mm=self.mae,
            std_mm=self.std,
            step_time_us_mean=float(np.mean(self.step_time) * 1e6),
            step_time_us_median=float(np.median(self.step_time) * 1e6),
            step_time_us_p99=float(np.percentile(self.step_time, 99) * 1e6),
            n_params=self.info.get("n_params"),
            fit_time_ms=self.info.get("fit_time_ms"),
            compile_ms=self.info.get("compile_ms"),
            n_fit_samples=self.info.get("n_fit_samples"),
            steps=int(self.a.shape[0]),
            missing_measurements=self.missing,
            dt_s=self.dt,
        )
        for key in ("qp_solves", "qp_failures", "outliers_rejected"):
            if key in self.info:
                out[key] = self.info[key]
        for key in ("matrices_initial", "matrices_final", "seeds"):
            if key in self.info:
                out[key] = self.info[key]
        return out

    def save(self, out_dir) -> Path:
        """Write ``result.json`` (figures) and ``result.npz`` (arrays) into ``out_dir``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "result.json").write_text(json.dumps(self.summary(), indent=2) + "\n")
        arrays: dict[str, Any] = dict(s=self.s, a=self.a, sd=self.sd, dt=self.dt, step_time=self.step_time)
        if self.parameters is not None:
            arrays["parameters"] = self.parameters
        np.savez(out / "result.npz", **arrays)
        return out

    @classmethod
    def load(cls, out_dir) -> Result:
        """Read back what :meth:`save` wrote."""
        out = Path(out_dir)
        info = json.loads((out / "result.json").read_text())
        with np.load(out / "result.npz") as f:
            params = f["parameters"] if "parameters" in f else None
            return cls(f["s"], f["a"], f["sd"], float(f["dt"]), f["step_time"], params, info)


def run(plant, controller, task, *, seed: int | None = 0, progress: bool = False,
        before_step=None) -> Result:
    """Close the loop: ``a_t = controller.act(s_t, sd_{t+1})``, ``s_{t+1} = plant.step(a_t)``.

    Parameters
    ----------
    plant : Plant
        Its ``dt`` must equal ``task.dt``.
    controller : Controller
    task : softctl.tasks.Task
        ``task.sd`` must have the plant's state dimension.
    seed : int or None
        Passed to ``plant.reset``.
    progress : bool
        Show a progress bar (on stderr).
    before_step : callable, optional
        ``before_step(t, plant)`` is called before each ``plant.step``, for
        experiments that change the plant during a run (a disturbance, an
        obstacle switched on): not timed, not seen by the controller.

    Returns
    -------
    Result
        Every sample, the compute time of every ``act`` and the run's figures.
    """
    if abs(plant.dt - task.dt) > 1e-12:
        raise ValueError(f"task dt {task.dt} s differs from plant dt {plant.dt} s")
    if task.sd.shape[1] != plant.state_dim:
        raise ValueError(f"task is {task.sd.shape[1]}-D, plant state is {plant.state_dim}-D")
    T, sd = task.steps, task.sd
    s = np.empty((T + 1, plant.state_dim))
    a = np.empty((T, plant.action_dim))
    step_time = np.empty(T)
    adaptive, annotated = isinstance(controller, Adaptive), isinstance(plant, Annotated)
    params: np.ndarray | None = None
    if isinstance(controller, Previewing):     # controllers that plan ahead (MPC) see the task
        controller.set_reference(task.targets)
    s[0] = plant.reset(seed=seed)
    controller.reset(s[0])
    if adaptive:
        params = np.empty((T + 1, np.asarray(controller.parameters).size))
        params[0] = controller.parameters
    info = describe(controller)
    info.update(plant=getattr(plant, "name", type(plant).__name__), task=task.name)
    initial = matrices(controller)
    counted = fault_counts(controller)
    steps = range(T)
    if progress:
        from tqdm import tqdm
        steps = tqdm(steps, desc=f"{info['controller']} on {info['plant']}", unit="step",
                     mininterval=0.5, leave=False)
    clock = time.perf_counter_ns
    for t in steps:
        start = clock()
        a_t = controller.act(s[t], sd[t + 1])
        step_time[t] = (clock() - start) * 1e-9
        a[t] = a_t
        if before_step is not None:
            before_step(t, plant)
        if params is not None:
            params[t + 1] = controller.parameters
        if annotated:        # a plant with a log of its own (the rig) records the loop's side too
            plant.annotate(sd=sd[t + 1], params=None if params is None else params[t + 1])
        s[t + 1] = plant.step(a_t)
    if initial is not None:
        info["matrices_initial"] = initial
        info["matrices_final"] = matrices(controller)
    info.update({k: v - counted[k] for k, v in fault_counts(controller).items()})   # this run's
    return Result(s, a, sd.copy(), plant.dt, step_time, params, info)
