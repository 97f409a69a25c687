"""Figures the CLI writes.

Importing this module leaves matplotlib's backend alone (a notebook keeps its own); the
``softctl`` command selects Agg, which needs no screen. Every figure is closed once saved.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

__all__ = ["tracking_figure"]


def tracking_figure(result, path, title: str | None = None) -> Path:
    """Target against measured (one panel per state dimension) and the error, to ``path``."""
    ds = result.s.shape[1]
    t = result.time
    fig, axes = plt.subplots(ds + 1, 1, figsize=(11, 2.6 * (ds + 1)), sharex=True,
                             constrained_layout=True)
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
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
