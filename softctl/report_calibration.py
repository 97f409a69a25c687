"""The files of ``softctl calibrate``: calibration.json and two plots.

- ``calibration.json``: ``{"plant", "preset", "params": {name: value}, "stderr": {...},
  "fit_percent_free_run": [per output, held out], "arx_fit_percent_free_run": [...],
  "fit_percent_train": [...], "frame", "solver", "starts", ...}``
  (:func:`softctl.models.calibrate`); ``softctl run --plant-params calibration.json`` runs
  on the calibrated twin (its ``preset`` too);
- ``calibration.png``: the whole recording, measured against the calibrated model's free
  run (never corrected by a measurement) with the train / held-out split marked;
- ``calibration_holdout.png``: the first 60 s of the held-out part, the calibrated model
  beside the best ARX model's free run.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["write_calibration", "calibration_record"]


def calibration_record(report: dict, **extra) -> dict:
    """The JSON-ready part of a :func:`softctl.models.calibrate` report, with ``extra`` keys."""
    return {**extra, **{k: v for k, v in report.items() if not k.startswith("_")}}


def write_calibration(report: dict, out, **extra) -> list[Path]:
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "calibration.json", out / "calibration.png", out / "calibration_holdout.png"]
    files[0].write_text(json.dumps(calibration_record(report, **extra), indent=2) + "\n")
    arrays = report["_arrays"]
    t, measured, simulated, split = arrays["time"], arrays["measured"], arrays["simulated"], arrays["split"]
    ds = measured.shape[1]
    fit_train, fit_test = report["fit_percent_train"], report["fit_percent_free_run"]

    fig, axes = plt.subplots(ds, 1, figsize=(12, 2.8 * ds), sharex=True, constrained_layout=True,
                             squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        ax.plot(t, measured[:, i], "k", lw=0.8, label="measured")
        ax.plot(t, simulated[:, i], color="tab:red", lw=0.8,
                label=f"calibrated model, free run: fit {fit_train[i]:.1f} % train, {fit_test[i]:.1f} % held out")
        ax.axvline(t[split], color="0.4", ls="--", lw=1)
        ax.set_ylabel(f"s[{i}] (mm)")
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(f"{report['plant']}: {report['train_samples']} samples fitted, "
                         f"{report['samples'] - report['train_samples']} held out (after the dashed line)")
    axes[-1, 0].set_xlabel("time (s)")
    fig.savefig(files[1], dpi=110)
    plt.close(fig)

    dt = t[1] - t[0] if len(t) > 1 else 1.0
    view = slice(split, min(len(t), split + int(round(60 / dt)) + 1))
    arx = arrays.get("arx_simulated")
    fig, axes = plt.subplots(ds, 1, figsize=(12, 2.8 * ds), sharex=True, constrained_layout=True,
                             squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        ax.plot(t[view], measured[view, i], "k", lw=1.0, label="measured")
        ax.plot(t[view], simulated[view, i], color="tab:red", lw=1.0,
                label=f"calibrated model: fit {fit_test[i]:.1f} %")
        if arx is not None and report.get("arx_fit_percent_free_run") is not None:
            n_view = view.stop - view.start
            ax.plot(t[view], np.asarray(arx)[:n_view, i], color="tab:blue", lw=1.0, ls="--",
                    label=f"best ARX: fit {report['arx_fit_percent_free_run'][i]:.1f} %")
        ax.set_ylabel(f"s[{i}] (mm)")
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(alpha=0.3)
    axes[0, 0].set_title("held-out part: free runs from where the training part left off")
    axes[-1, 0].set_xlabel("time (s)")
    fig.savefig(files[2], dpi=110)
    plt.close(fig)
    return files
