"""The files of ``softctl identify``: identify.json, the chosen model, and two plots.

- ``identify.json``: ``{"orders", "fit_percent_free_run", "fit_percent_one_step", "chosen",
  "models": [one entry per order], ...}`` (see :mod:`softctl.identification`);
- ``model.json``: the chosen model's innovations form (``A, B, C, D, K, Sigma``, ``dt_s``:
  :class:`softctl.models.identified.InnovationsModel`, which ``softctl run --plant-model``
  simulates) and transfer-function coefficients, readable anywhere; :func:`load_model`
  rebuilds the python-control ``StateSpace`` and
  ``TransferFunction`` from it (python-control 0.10's systems cannot be pickled, and softctl
  reads no pickle anyway);
- ``free_run.png``: measured vs free-run simulated on the held-out part;
  ``residual_acf.png``: the one-step residuals' autocorrelation with its 99 % band.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["write_identification", "identification_record", "load_model"]


def load_model(path):
    """``(StateSpace, TransferFunction)`` of a ``model.json`` written by ``softctl identify``."""
    import control as ct

    record = json.loads(Path(path).read_text())
    ss = ct.ss(np.array(record["A"]), np.array(record["B"]), np.array(record["C"]),
               np.array(record["D"]), record["dt_s"])
    return ss, ct.ss2tf(ss)


def identification_record(report: dict) -> dict:
    """The JSON-ready part of :func:`softctl.identification.identify`'s report."""
    return {k: v for k, v in report.items() if k not in ("ss", "tf", "innovations", "_arrays")}


def write_identification(report: dict, out) -> list[Path]:
    import matplotlib.pyplot as plt

    from .identification import model_name

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "identify.json", out / "model.json", out / "free_run.png", out / "residual_acf.png"]
    files[0].write_text(json.dumps(identification_record(report), indent=2) + "\n")
    tf = report["tf"]
    chosen = {k: v for k, v in report["chosen"].items() if k not in ("A", "B", "C", "D", "dt_s")}
    files[1].write_text(json.dumps({
        **report["innovations"].to_dict(), **chosen,
        "tf": {"num": [[np.asarray(tf.num[i][j]).tolist() for j in range(tf.ninputs)] for i in range(tf.noutputs)],
               "den": [[np.asarray(tf.den[i][j]).tolist() for j in range(tf.ninputs)] for i in range(tf.noutputs)]},
        "inputs": "a (actions)", "outputs": "s (mm)"}, indent=2) + "\n")
    arrays = report["_arrays"]
    measured, simulated = arrays["measured"], arrays["simulated"]
    ds = measured.shape[1]
    fig, axes = plt.subplots(ds, 1, figsize=(11, 2.8 * ds), constrained_layout=True, squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        ax.plot(arrays["time"], measured[:, i], "k", lw=1, label="measured")
        ax.plot(arrays["time"], simulated[:, i], color="tab:red", lw=1,
                label=f"{model_name(report)} free run: fit {report['fit_percent_free_run'][i]:.1f} %")
        ax.set_ylabel(f"s[{i}] (mm)")
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time into the held-out part (s)")
    fig.suptitle("held-out data: measured vs simulated from the actions alone")
    fig.savefig(files[2], dpi=100)
    plt.close(fig)
    acf, band = arrays["acf"], arrays["band"]
    fig, ax = plt.subplots(figsize=(8, 3.5), constrained_layout=True)
    lags = np.arange(1, acf.shape[0] + 1)
    for j in range(acf.shape[1]):
        ax.plot(lags, acf[:, j], "o-", ms=3, label=f"s[{j}]")
    ax.axhspan(-band, band, color="0.85", label="99 % band of a white residual")
    ax.set_xlabel("lag (steps)")
    ax.set_ylabel("autocorrelation")
    ax.set_title(f"one-step residuals of {model_name(report)} on the held-out part")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.savefig(files[3], dpi=100)
    plt.close(fig)
    return files
