"""Figures of softctl's results, for notebooks and for the files the CLI writes.

Every function builds a :class:`matplotlib.figure.Figure` without pyplot (no
global figure state, nothing to close, any backend: importing this module
leaves matplotlib's backend alone, and the ``softctl`` command selects Agg)
and returns it, saving it too when given a path. In Jupyter the returned
figure shows inline.

>>> import numpy as np, softctl
>>> from softctl.plots import tracking_figure
>>> task = softctl.tasks.sine(10, 2, 5)
>>> result = softctl.Result(task.sd.copy(), np.zeros((task.steps, 1)), task.sd, task.dt,
...                         np.zeros(task.steps))
>>> fig = tracking_figure(result, title="a perfect run")
>>> [ax.get_ylabel() for ax in fig.axes]
['tip x (mm)', '|error| (mm)']
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

__all__ = ["tracking_figure", "seeds_figure"]


def tracking_figure(result, path=None, title: str | None = None) -> Figure:
    """Target against measured (one panel per state dimension) and the error.

    Parameters
    ----------
    result : softctl.Result
    path : str or Path, optional
        Where to save it (PNG, 110 dpi); not saved when None.
    title : str, optional
        Defaults to "CONTROLLER on PLANT, task TASK" from ``result.info``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    ds = result.s.shape[1]
    t = result.time
    fig = Figure(figsize=(11, 2.6 * (ds + 1)), layout="constrained")
    axes = fig.subplots(ds + 1, 1, sharex=True)
    axes = np.atleast_1d(axes)
    for i in range(ds):
        ax = axes[i]
        ax.plot(t, result.sd[:, i], "k:", lw=1.4, label="target $s_d$")
        ax.plot(t, result.s[:, i], color="tab:red", lw=1.0, label="measured $s$")
        ax.set_ylabel(f"s[{i}] (mm)" if ds > 1 else "tip x (mm)")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    err = axes[-1]
    err.plot(t[1:], result.error, color="tab:blue", lw=0.8)
    if np.nanmax(result.error, initial=0.0) > 20.0:
        # steps give errors of 100 mm next to a steady state of 0.01 mm: show both
        err.set_yscale("symlog", linthresh=1.0)
        err.set_ylabel("|error| (mm, log above 1)")
    else:
        err.set_ylim(bottom=0.0)
        err.set_ylabel("|error| (mm)")
    err.set_xlabel("time (s)")
    err.grid(alpha=0.3)
    err.set_title(f"MAE {result.mae:.2f} ± {result.std:.2f} mm", fontsize=9, loc="left")
    info = result.info
    fig.suptitle(title or f"{info.get('controller')} on {info.get('plant')}, task {info.get('task')}")
    if path is not None:
        fig.savefig(Path(path), dpi=110)
    return fig


def seeds_figure(results, path=None) -> Figure:
    """One controller's runs over several noise draws of a plant: the target, the draws' band
    (min to max) and the first draw per output, then each draw's tracking error.

    Parameters
    ----------
    results : list of softctl.Result
        The same task's runs; the first is drawn in full.
    path : str or Path, optional
        Where to save the figure.
    """
    first = results[0]
    t, ds = first.time, first.s.shape[1]
    fig = Figure(figsize=(11, 2.5 * (ds + 1)), layout="constrained")
    axes = fig.subplots(ds + 1, 1, sharex=True, squeeze=False)
    maes = [r.mae for r in results]
    for i in range(ds):
        ax = axes[i, 0]
        stack = np.array([r.s[:, i] for r in results])
        ax.fill_between(t, stack.min(axis=0), stack.max(axis=0), color="tab:blue", alpha=0.25, lw=0,
                        label=f"{len(results)} draws, min to max")
        ax.plot(t, first.sd[:, i], color="0.4", lw=1.0, ls="--", label="target")
        ax.plot(t, first.s[:, i], color="tab:blue", lw=0.8, label="first draw")
        ax.set_ylabel(f"s[{i}] (mm)")
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(alpha=0.3)
    ax = axes[ds, 0]
    for r in results:
        ax.plot(t[1:], r.error, lw=0.6, alpha=0.7)
    ax.set_ylabel("|error| (mm)")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    axes[0, 0].set_title(f"{first.info.get('controller')} on {first.info.get('plant')}, {first.info.get('task')}: "
                         f"MAE {np.mean(maes):.3f} ± {np.std(maes, ddof=1):.3f} mm over {len(results)} noise draws")
    if path is not None:
        fig.savefig(Path(path), dpi=110)
    return fig

