"""``softctl replay LOG``: the summary and plots of a rig run's sample log."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .log import read_log

__all__ = ["replay"]


def _array(samples, key, width):
    rows = [[np.nan if v is None else v for v in (s.get(key) or [None] * width)] for s in samples]
    return np.array(rows, dtype=float).reshape(len(samples), width)


def replay(log_path, out=None) -> dict:
    log = read_log(log_path)
    samples = log["samples"]
    if not samples:
        raise ValueError(f"{log_path} holds no samples")
    t = np.array([s["time_s"] for s in samples]) - samples[0]["time_s"]
    s, a, sd = _array(samples, "s", 2), _array(samples, "a", 2), _array(samples, "sd", 2)
    jitter = np.array([s_["jitter_us"] for s_ in samples])
    error = np.linalg.norm(s - sd, axis=1)
    valid = np.isfinite(error)
    table = {"samples": len(samples), "duration_s": f"{t[-1]:.1f}",
             "MAE (mm)": f"{error[valid].mean():.3f}" if valid.any() else "-",
             "dropouts": int((~np.isfinite(s[:, 0])).sum()),
             "overruns": int(sum(bool(x["overrun"]) for x in samples)),
             "jitter p99 (us)": f"{np.percentile(jitter, 99):.0f}",
             "ended": "normally" if log["summary"] and "stopped" not in log["summary"]
             else (log["summary"] or {}).get("stopped", "cut short (no summary line)")}
    if log["skipped"]:
        lines = ", ".join(f"{n} ({why})" for n, why in log["skipped"][:5])
        table["skipped lines"] = f"{len(log['skipped'])}: {lines}" + (" ..." if len(log["skipped"]) > 5 else "")
    import matplotlib.pyplot as plt
    out = Path(out) if out else Path(log_path).parent
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), constrained_layout=True)
    axes[0, 0].plot(sd[:, 0], sd[:, 1], "k--", lw=1, label="target")
    axes[0, 0].plot(s[:, 0], s[:, 1], color="tab:red", lw=0.9, label="measured")
    axes[0, 0].set_aspect("equal")
    axes[0, 0].set_xlabel("x (mm)")
    axes[0, 0].set_ylabel("y (mm)")
    axes[0, 0].legend(fontsize=8)
    axes[0, 1].plot(t, error, lw=0.8)
    axes[0, 1].set_xlabel("time (s)")
    axes[0, 1].set_ylabel("|error| (mm)")
    axes[1, 0].plot(t, a, lw=0.8)
    axes[1, 0].set_xlabel("time (s)")
    axes[1, 0].set_ylabel("action [a_h, a_v]")
    axes[1, 1].hist(jitter, bins=50)
    axes[1, 1].set_xlabel("jitter (us)")
    axes[1, 1].set_ylabel("steps")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    fig.suptitle(f"{Path(log_path).name}: {table['samples']} samples, ended {table['ended']}")
    figure = out / (Path(log_path).stem + "_replay.png")
    fig.savefig(figure, dpi=100)
    plt.close(fig)
    return {"table": table, "figure": str(figure), "log": log}
