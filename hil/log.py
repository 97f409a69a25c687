"""The rig's sample log: one JSON object per line, appended and flushed as it happens.

Each line is complete before the next begins and is flushed (and, with
``fsync=True``, synced) when written, so a crash -- even SIGKILL -- loses at
most the line being written; :func:`read_log` reads every complete record
and reports what it skipped (a truncated last line, bytes appended by
something else).
The first line is a header (``"kind": "header"``); each ``RigPlant.reset``
writes a ``"kind": "reset"`` record (its number ``reset``, the ``phase`` --
``"babble"`` or ``"run"`` --, the start measurement ``s0`` and the
``origin`` positions are taken relative to) and a ``"kind": "pacing"`` one;
then one ``"kind": "sample"`` per control step, tagged with its ``phase``
and ``reset``; then, if the run ended normally, a ``"kind": "summary"``.
:func:`softctl.recordings.read_rig_log` turns one phase into a Dataset.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

__all__ = ["SampleLog", "read_log"]


def _clean(value):
    """JSON-ready: arrays to lists, NaN to null."""
    if isinstance(value, np.ndarray):
        return [_clean(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (float, np.floating)):
        return None if not math.isfinite(value) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


class SampleLog:
    """Append-only JSON Lines log of a rig run."""

    def __init__(self, path, header: dict, *, fsync: bool = False):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a", encoding="utf-8", buffering=1)
        self._fsync = fsync
        self.n_samples = 0
        self.write({"kind": "header", **header})

    def write(self, record: dict) -> None:
        self._file.write(json.dumps(_clean(record), separators=(",", ":")) + "\n")
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())

    def sample(self, **fields) -> None:
        self.write({"kind": "sample", **fields})
        self.n_samples += 1

    def close(self, summary: dict | None = None) -> None:
        if self._file.closed:
            return
        if summary is not None:
            self.write({"kind": "summary", **summary})
        self._file.close()


def read_log(path) -> dict:
    """``{"header", "samples", "resets", "events", "summary" (or None), "truncated", "skipped"}``;
    ``events`` are the tracker's (``"kind": "tracker"``: a new stream).

    Reads every complete, valid record, whatever else the file holds: a line
    that is not UTF-8, not JSON, not an object or has no known ``kind`` is
    skipped and listed in ``skipped`` as ``(line number, reason)``;
    ``truncated`` says the last line was cut (a crash mid-write). Raises
    ``ValueError`` only when there is no header line at all (not a softctl
    rig log) and ``OSError`` when the file cannot be read.
    """
    header, samples, summary, truncated, skipped, resets = None, [], None, False, [], []
    events: list[dict] = []
    with open(path, "rb") as f:
        lines = f.read().split(b"\n")
    last = max((i for i, line in enumerate(lines) if line.strip()), default=-1)
    for i, raw in enumerate(lines):
        if not raw.strip():
            continue
        try:
            record = json.loads(raw.decode("utf-8"))
            kind = record.get("kind") if isinstance(record, dict) else None
        except (UnicodeDecodeError, json.JSONDecodeError):
            kind = None
            if i == last and not raw.endswith(b"}"):
                truncated = True          # the last line, cut by a crash
                skipped.append((i + 1, "cut short"))
                continue
        if kind == "header" and header is None:
            header = record
        elif kind == "sample" and isinstance(record.get("t"), int) and "time_s" in record:
            samples.append(record)
        elif kind == "summary":
            summary = record
        elif kind == "reset":
            resets.append(record)
        elif kind == "tracker":
            events.append(record)
        elif kind not in ("header", "pacing"):
            skipped.append((i + 1, "not a log record"))
    if header is None:
        raise ValueError(f"{path} has no header line: not a softctl rig log")
    return {"header": header, "samples": samples, "summary": summary, "truncated": truncated,
            "skipped": skipped, "resets": resets, "events": events}
