"""Recordings in and out: a :class:`~softctl.Dataset` from a CSV file made by any tool, from a
rig run's ``log.jsonl``, or from softctl's own ``.npz``; and a Dataset to CSV.

Usage (with files of your own)::

    data = Dataset.from_csv("rig.csv", s_columns=["x", "y"], a_columns=["a_h", "a_v"],
                            time_column="t", action_scale=50)          # a rig logging +-50
    data = Dataset.from_log("runs/rig/log.jsonl", phase="babble")
    data = load_dataset("anything.csv" | "log.jsonl" | "data.npz", ...)  # by the file's kind

A round trip through CSV:

>>> import tempfile, pathlib, numpy as np
>>> from softctl import Dataset
>>> data = Dataset(np.arange(6.0).reshape(3, 2), np.array([[0.1, -0.2], [0.3, 0.4]]), dt=0.1)
>>> path = pathlib.Path(tempfile.mkdtemp()) / "data.csv"
>>> _ = data.to_csv(path)                       # columns t, s0, s1, a0, a1
>>> back = load_dataset(path, s_columns=["s0", "s1"], a_columns=["a0", "a1"], time_column="t",
...                     s_origin="none")
>>> np.allclose(back.s, data.s) and np.allclose(back.a, data.a)
True

CSV convention. A header row names the columns; row ``t`` holds ``s_t`` and the
action ``a_t`` applied from ``t`` on, so the last row's action is dropped (the
time-series convention: ``s`` has one row more than ``a``). An action cell
``v`` becomes ``(v - action_offset) / action_scale`` and must then lie in
[-1, 1]. An empty or NaN measurement cell is a dropout (NaN); an action must
be there. ``dt`` is given, or read from a regular time column (an irregular
one is an error).

The origin of ``s``. AdapJ's law (eq. 2.9) has no intercept, so a fit depends
on where ``s = 0`` lies. In simulation ``s_0 = 0`` at rest; a tracker's frame
puts the rest position anywhere (a public real-rig recording at (263, -49)
mm: 100-sample fits give B0 diagonal +0.85, +0.57 and A1/A0 -0.94, -0.79 on
the raw positions, +0.68, +0.57 and -0.69, -0.76 once the first, vented
sample is subtracted). So ``s_origin="first"`` (the default) subtracts the
first row, where a babbling recording starts at rest; ``"none"`` keeps the
file's frame; a vector subtracts itself.

Every malformed file gets one ``ValueError`` naming the file, the line and
the column.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

__all__ = ["read_csv", "read_targets", "write_csv", "read_rig_log", "load_dataset", "PHASES"]

PHASES = ("babble", "run")


def _names(columns, what: str) -> list[str]:
    names = [c.strip() for c in columns.split(",")] if isinstance(columns, str) else list(columns)
    if not names or not all(isinstance(n, str) and n for n in names):
        raise ValueError(f"{what} must name at least one column, got {columns!r}")
    return names


def _origin(s: np.ndarray, s_origin, path) -> np.ndarray:
    if isinstance(s_origin, str):
        if s_origin == "none":
            return np.zeros(s.shape[1])
        if s_origin == "first":
            if not np.isfinite(s[0]).all():
                raise ValueError(f"{path}: the first row's measurement is missing, so it cannot be "
                                 "the origin (s_origin='first'): give s_origin='none' or a vector")
            return s[0].copy()
        raise ValueError(f"s_origin must be 'first', 'none' or a vector, got {s_origin!r}")
    origin = np.asarray(s_origin, dtype=float).ravel()
    if origin.shape != (s.shape[1],) or not np.isfinite(origin).all():
        raise ValueError(f"s_origin must be a finite vector of {s.shape[1]} values, got {s_origin!r}")
    return origin


def _rows(path: Path, wanted: list[str], least: int) -> tuple[dict, list]:
    """The header's index of each ``wanted`` column and the non-blank data rows as
    ``(line number, cells)``; at least ``least`` of them."""
    with open(path, newline="", encoding="utf-8-sig") as f:
        try:
            rows = list(csv.reader(f))
        except (csv.Error, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: not a readable CSV file ({exc})") from None
    if not rows:
        raise ValueError(f"{path}: empty file (a header row is needed)")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in wanted if c not in header]
    if missing:
        raise ValueError(f"{path}: line 1: no column {missing} in the header {header}")
    body = [(i + 2, r) for i, r in enumerate(rows[1:]) if any(cell.strip() for cell in r)]
    if len(body) < least:
        raise ValueError(f"{path}: {len(body)} data row(s): at least {least} are needed")
    return {name: header.index(name) for name in wanted}, body


def _number(path: Path, index: dict, line: int, row: list, name: str, *, blank_is_nan: bool, what: str = "value"):
    col = index[name]
    cell = row[col].strip() if col < len(row) else ""
    if cell == "" or cell.lower() == "nan":
        if blank_is_nan:
            return math.nan
        raise ValueError(f"{path}: line {line}, column {name!r}: the {what} is missing")
    try:
        value = float(cell)
    except ValueError:
        raise ValueError(f"{path}: line {line}, column {name!r}: {cell!r} is not a number") from None
    if math.isinf(value):
        raise ValueError(f"{path}: line {line}, column {name!r}: {cell!r} is not finite")
    return value


def _period(path: Path, index: dict, body: list, time_column: str | None, dt: float | None) -> float:
    """``dt`` (s): given, or read from a regular, increasing time column (both: they must agree)."""
    if dt is not None and not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"{path}: dt must be a positive number of seconds, got {dt:g}")
    if time_column:
        times = np.array([_number(path, index, line, row, time_column, blank_is_nan=False, what="time")
                          for line, row in body])
        steps = np.diff(times)
        if not (steps > 0).all():
            worst = int(np.argmin(steps))
            raise ValueError(f"{path}: line {body[worst + 1][0]}, column {time_column!r}: time does not "
                             f"increase ({times[worst]:g} s, then {times[worst + 1]:g} s)")
        measured = float(np.median(steps))
        if np.max(np.abs(steps - measured)) > 0.01 * measured:
            worst = int(np.argmax(np.abs(steps - measured)))
            raise ValueError(f"{path}: line {body[worst + 1][0]}, column {time_column!r}: the time "
                             f"column is irregular (a step of {steps[worst]:g} against the median "
                             f"{measured:g}); resample the recording or give dt")
        if dt is not None and abs(dt - measured) > 0.01 * dt:
            raise ValueError(f"{path}: dt {dt:g} s disagrees with the time column's {measured:g} s")
        # the mean step, to 12 digits: times written as t * dt carry the last bits of each
        # product (0.30000000000000004), whose median step reads 0.09999999999999964 s, and a
        # closed loop replayed at a period a few bits off drifts from its recording
        dt = float(f"{(times[-1] - times[0]) / (len(times) - 1):.12g}") if dt is None else dt
    if dt is None:
        raise ValueError(f"{path}: give dt (s) or a time_column to read it from")
    return float(dt)


def read_csv(path, s_columns, a_columns, *, dt: float | None = None, time_column: str | None = None,
             action_scale: float = 1.0, action_offset: float = 0.0, s_origin="first"):
    """A :class:`~softctl.Dataset` from a CSV file with a header row (module docstring)."""
    from .dataset import Dataset

    path = Path(path)
    s_names, a_names = _names(s_columns, "s_columns"), _names(a_columns, "a_columns")
    if not (math.isfinite(action_scale) and action_scale != 0 and math.isfinite(action_offset)):
        raise ValueError(f"action_scale must be finite and non-zero and action_offset finite, "
                         f"got {action_scale}, {action_offset}")
    index, body = _rows(path, s_names + a_names + ([time_column] if time_column else []), least=2)
    s = np.array([[_number(path, index, line, row, n, blank_is_nan=True) for n in s_names] for line, row in body])
    a = np.empty((len(body) - 1, len(a_names)))
    for k, (line, row) in enumerate(body[:-1]):
        for j, name in enumerate(a_names):
            value = (_number(path, index, line, row, name, blank_is_nan=False, what="action")
                     - action_offset) / action_scale
            if abs(value) > 1 + 1e-9:
                raise ValueError(f"{path}: line {line}, column {name!r}: the action is {value:g} "
                                 f"after scaling (offset {action_offset:g}, scale {action_scale:g}); "
                                 "actions must lie in [-1, 1]: check --action-scale")
            a[k, j] = min(1.0, max(-1.0, value))
    dt = _period(path, index, body, time_column, dt)
    return Dataset(s - _origin(s, s_origin, path), a, dt)


def read_targets(path, columns, *, dt: float | None = None, time_column: str | None = None, name: str | None = None):
    """A :class:`~softctl.tasks.Task` from a CSV file: row ``t`` (after the header) is the
    target ``sd_t`` in mm, ``columns`` its entries; ``dt`` given or read from
    ``time_column``. Every cell must be a finite number (a target cannot be missing); the
    errors are :func:`read_csv`'s, naming the file, line and column."""
    from .tasks import Task

    path = Path(path)
    names = _names(columns, "columns")
    index, body = _rows(path, names + ([time_column] if time_column else []), least=2)
    sd = np.array([[_number(path, index, line, row, n, blank_is_nan=False, what="target") for n in names]
                   for line, row in body])
    return Task(name or path.stem, sd, _period(path, index, body, time_column, dt))


def write_csv(dataset, path, *, s_columns=None, a_columns=None, time_column: str = "t") -> Path:
    """Write ``dataset`` as CSV in the convention of :func:`read_csv` (the last row's action
    empty), every number to full precision, so that reading it back gives the same arrays."""
    path = Path(path)
    ds, da = dataset.s.shape[1], dataset.a.shape[1]
    s_names = _names(s_columns, "s_columns") if s_columns else [f"s{i}" for i in range(ds)]
    a_names = _names(a_columns, "a_columns") if a_columns else [f"a{i}" for i in range(da)]
    if len(s_names) != ds or len(a_names) != da:
        raise ValueError(f"give {ds} s and {da} a column names")
    fmt = lambda v: "" if not math.isfinite(v) else repr(float(v))
    with open(path, "w", newline="", encoding="utf-8") as f:
        out = csv.writer(f)
        out.writerow([time_column, *s_names, *a_names])
        for t in range(len(dataset) + 1):
            actions = [fmt(v) for v in dataset.a[t]] if t < len(dataset) else [""] * da
            out.writerow([repr(t * dataset.dt), *(fmt(v) for v in dataset.s[t]), *actions])
    return path


def read_rig_log(path, phase: str = "babble"):
    """The :class:`~softctl.Dataset` of one phase (``"babble"`` or ``"run"``) of a rig run's
    ``log.jsonl``: ``s_0`` from the phase's ``reset`` record, then each step's measurement
    and applied action. With several runs of that phase in the log, the last is taken."""
    from .dataset import Dataset
    from .hil.log import read_log

    log = read_log(path)
    start, steps = log_phase(log, path, phase)
    s, a = phase_arrays(start, steps)
    return Dataset(s, a, float(log["header"]["dt_s"]))


def log_phase(log: dict, path, phase: str) -> tuple[dict, list]:
    """The last run of ``phase`` in a read log (:func:`softctl.hil.log.read_log`): its reset
    record and its samples; ValueError naming the file when it has none."""
    if phase not in PHASES:
        raise ValueError(f"phase must be one of {PHASES}, got {phase!r}")
    starts = [r for r in log["resets"] if r.get("phase") == phase]
    if not starts:
        raise ValueError(f"{path}: no {phase!r} phase in this log (a log written before "
                         "softctl logged phases, or a run that never got there)")
    start = starts[-1]
    steps = [x for x in log["samples"] if x.get("phase") == phase and x.get("reset") == start["reset"]]
    if not steps:
        raise ValueError(f"{path}: the {phase!r} phase has no samples")
    return start, steps


def phase_arrays(start: dict, steps: list) -> tuple[np.ndarray, np.ndarray]:
    """``s`` (T + 1, ds), ``s_0`` the reset's, a missing measurement NaN, and ``a`` (T, da)."""
    nan = lambda v: [math.nan if x is None else x for x in v]
    s = np.array([nan(start["s0"])] + [nan(x["s"]) for x in steps], dtype=float)
    return s, np.array([x["a"] for x in steps], dtype=float)


def load_dataset(path, *, s_columns=None, a_columns=None, phase: str = "babble", **csv_options):
    """A Dataset from ``.npz`` (softctl's own), ``.jsonl`` (a rig log, ``phase``) or CSV
    (anything else; needs ``s_columns`` and ``a_columns``)."""
    from .dataset import Dataset

    path = Path(path)
    if path.suffix == ".npz":
        return Dataset.load(path)
    if path.suffix == ".jsonl":
        return read_rig_log(path, phase)
    if not s_columns or not a_columns:
        raise ValueError(f"{path}: a CSV file needs --s-columns and --a-columns")
    return read_csv(path, s_columns, a_columns, **csv_options)
