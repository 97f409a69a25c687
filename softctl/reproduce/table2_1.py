"""Table 2.1, Figs. 2.2 and 2.3: why independent parameters approximate better (Sec. 2.1).

    softctl reproduce table2.1 --out runs/table2.1

The surface ``z = -(x^2 + y^2) / 6`` is linearised at ``(-2, 1)``:

- independent partial derivatives: the tangent plane, ``z = 2/3 x - 1/3 y + 5/6``;
- coupled, ``dz/dy = -dz/dx`` (the second Jacobian constraint of eq. 2.4): the
  plane through the point whose slope ``c`` is the least-squares projection of
  the gradient ``(2/3, -1/3)`` on ``(1, -1)``, ``c = 1/2``:
  ``z = 1/2 x - 1/2 y + 2/3`` (the paper's).

Their mean absolute errors against the surface over the paper's 5 x 5 sample
grid are Table 2.1. The paper lists ``y in [0.6, 0.8, 1, 0.2, 1.4]``: the
0.2 breaks the evenly spaced, symmetric pattern of the x list and of the
stated intent ("proximity to (-2, 1)"), and only ``y = 1.2`` in its place
reproduces the paper's 26.67 and 58.67; the list as printed gives 46.67 and
100.27. Both are reported.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .report import write_comparison

__all__ = ["reproduce_table2_1", "surface", "independent", "coupled"]

POINT = (-2.0, 1.0)
X_SAMPLES = [-2.4, -2.2, -2.0, -1.8, -1.6]
Y_SAMPLES_AS_PRINTED = [0.6, 0.8, 1.0, 0.2, 1.4]
Y_SAMPLES_CORRECTED = [0.6, 0.8, 1.0, 1.2, 1.4]
PAPER = [{"scenario": "independent", "controller": "-", "mae_1e-3": 26.67},
         {"scenario": "coupling", "controller": "-", "mae_1e-3": 58.67}]


def surface(x, y):
    return -(np.asarray(x) ** 2 + np.asarray(y) ** 2) / 6


def _gradient(x0, y0):
    return -x0 / 3, -y0 / 3


def independent(x, y, point=POINT):
    """The tangent plane at ``point``."""
    x0, y0 = point
    gx, gy = _gradient(x0, y0)
    return surface(x0, y0) + gx * (np.asarray(x) - x0) + gy * (np.asarray(y) - y0)


def coupled(x, y, point=POINT):
    """The plane through ``point`` with ``dz/dy = -dz/dx = -c``, c the gradient's projection."""
    x0, y0 = point
    gx, gy = _gradient(x0, y0)
    c = (gx - gy) / 2
    return surface(x0, y0) + c * (np.asarray(x) - x0) - c * (np.asarray(y) - y0)


def mean_errors(y_samples) -> dict:
    X, Y = np.meshgrid(X_SAMPLES, y_samples)
    Z = surface(X, Y)
    return {"independent": float(np.mean(np.abs(Z - independent(X, Y)))),
            "coupling": float(np.mean(np.abs(Z - coupled(X, Y))))}


def reproduce_table2_1(out: Path, *, progress: bool = True) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    corrected, printed = mean_errors(Y_SAMPLES_CORRECTED), mean_errors(Y_SAMPLES_AS_PRINTED)
    rows = []
    for kind in ("independent", "coupling"):
        rows.append({"scenario": kind, "controller": "-", "mae_1e-3": round(corrected[kind] * 1e3, 2),
                     "mae_1e-3_as_printed_grid": round(printed[kind] * 1e3, 2)})
    notes = ["Grid: x in " + str(X_SAMPLES) + ", y in " + str(Y_SAMPLES_CORRECTED) +
             " (the paper prints 0.2 for the fourth y, which gives the 'as printed' column; "
             "1.2 reproduces the paper)."]
    columns = [("error (1e-3)", lambda r: f"{r['mae_1e-3']:.2f}" if "mae_1e-3" in r else ""),
               ("error, y grid as printed (1e-3)",
                lambda r: f"{r['mae_1e-3_as_printed_grid']:.2f}" if "mae_1e-3_as_printed_grid" in r else "")]
    json_path, md_path = write_comparison(out, "table2.1", rows, PAPER, notes, columns)
    fig_2_2(out / "fig2.2.png")
    fig_2_3(out / "fig2.3.png")
    print("  Table 2.1, errors in 1e-3:")   # the result itself, printed whatever `progress` says
    for row, paper in zip(rows, PAPER):
        print(f"  {row['scenario']:>11}: {row['mae_1e-3']:.2f}   paper {paper['mae_1e-3']:.2f}   "
              f"(grid as printed: {row['mae_1e-3_as_printed_grid']:.2f})")
    doc = json.loads(json_path.read_text())
    return {"rows": doc["rows"], "paper": PAPER,
            "files": [str(json_path), str(md_path), str(out / "fig2.2.png"), str(out / "fig2.3.png")]}


def fig_2_2(path: Path) -> Path:
    """z = -(x^2 + 1)/6 approximated by 3, 5 and 7 local linearisations over [-3, 3]."""
    import matplotlib.pyplot as plt

    f = lambda x: -(x**2 + 1) / 6
    x = np.linspace(-3, 3, 400)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharey=True, constrained_layout=True)
    for ax, n, label in zip(axes, (3, 5, 7), "ABC"):
        points = np.linspace(-3, 3, n + 2)[1:-1]
        edges = np.concatenate([[-3], (points[1:] + points[:-1]) / 2, [3]])
        ax.plot(x, f(x), color="red", lw=2, label="z = -(x^2 + 1)/6")
        approximation = np.zeros_like(x)     # each x by its piece's line (a shared edge: the later piece)
        for p, lo, hi in zip(points, edges[:-1], edges[1:]):
            line = lambda xs, p=p: f(p) - p / 3 * (xs - p)      # the tangent at p
            xs = np.linspace(lo, hi, 20)
            ax.plot(xs, line(xs), "b:", lw=2)
            ax.plot(p, f(p), "bo", ms=4)
            inside = (x >= lo) & (x <= hi)
            approximation[inside] = line(x[inside])
        err = np.mean(np.abs(f(x) - approximation))
        ax.set_title(f"({label}) {n} linear functions, mean error {err * 1e3:.1f}e-3")
        ax.set_xlabel("x")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("z")
    axes[0].legend(fontsize=8, loc="lower center")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig_2_3(path: Path) -> Path:
    """The surface, its y = 1 section, and the coupled (A) and independent (B) planes at (-2, 1)."""
    import matplotlib.pyplot as plt

    X, Y = np.meshgrid(np.linspace(-3, -1, 30), np.linspace(0, 2, 30))
    fig = plt.figure(figsize=(12, 5), constrained_layout=True)
    errors = mean_errors(Y_SAMPLES_CORRECTED)
    for i, (plane, name) in enumerate(((coupled, "coupling"), (independent, "independent")), 1):
        ax = fig.add_subplot(1, 2, i, projection="3d")
        ax.plot_surface(X, Y, surface(X, Y), color="grey", alpha=0.45, lw=0)
        ax.plot_surface(X, Y, plane(X, Y), color="tab:blue", alpha=0.45, lw=0)
        xs = np.linspace(-3, -1, 50)
        ax.plot(xs, np.ones_like(xs), -(xs**2 + 1) / 6, color="red", lw=2)
        ax.scatter([POINT[0]], [POINT[1]], [surface(*POINT)], color="k", s=20)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
        ax.set_title(f"({'AB'[i - 1]}) {name}: mean error {errors[name] * 1e3:.2f}e-3")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
