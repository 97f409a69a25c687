"""Recorded plant data and motor babbling, the way every controller is initialised."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .protocols import Actuated

__all__ = ["BABBLE_KINDS", "Dataset", "babble"]


@dataclass(frozen=True)
class Dataset:
    """Open-loop data from a plant, in softctl's time-series convention.

    Attributes
    ----------
    s : numpy.ndarray, shape (n + 1, ds)
        Measurements, mm; ``s[t + 1]`` is the response to ``a[t]``.
    a : numpy.ndarray, shape (n, da)
        Actions in ``[-1, 1]``.
    dt : float
        Control period, s.
    """

    s: np.ndarray
    a: np.ndarray
    dt: float

    def __post_init__(self):
        s = np.atleast_2d(np.asarray(self.s, dtype=float))
        a = np.atleast_2d(np.asarray(self.a, dtype=float))
        if s.ndim != 2 or a.ndim != 2 or s.shape[0] != a.shape[0] + 1:
            raise ValueError(f"a Dataset needs s of shape (n+1, ds) and a of shape (n, da); "
                             f"got {s.shape} and {a.shape}")
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "a", a)

    def __len__(self) -> int:
        """Number of samples ``n`` (actions)."""
        return self.a.shape[0]

    def head(self, n: int) -> Dataset:
        """The first ``n`` samples (``a[:n]``, ``s[:n + 1]``), e.g. AdapJ's 100 of 5000."""
        if not 1 <= n <= len(self):
            raise ValueError(f"head(n) needs 1 <= n <= {len(self)}, got {n}")
        return Dataset(self.s[: n + 1], self.a[:n], self.dt)

    def save(self, path) -> None:
        """Write to a ``.npz`` file."""
        np.savez(Path(path), s=self.s, a=self.a, dt=self.dt)

    @classmethod
    def load(cls, path) -> Dataset:
        """Read a ``.npz`` file written by :meth:`save`; anything else is a ``ValueError`` naming
        the file (never a pickle: ``allow_pickle`` stays off)."""
        import zipfile
        try:
            with np.load(Path(path), allow_pickle=False) as f:
                return cls(f["s"], f["a"], float(f["dt"]))
        except (ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as exc:
            raise ValueError(f"{path}: not a softctl dataset (.npz with s, a and dt: Dataset.save's); "
                             f"{type(exc).__name__}") from None

    @classmethod
    def from_csv(cls, path, s_columns, a_columns, dt: float | None = None, time_column: str | None = None,
                 action_scale: float = 1.0, action_offset: float = 0.0, s_origin="first") -> Dataset:
        """Read a CSV file made by any tool; the convention and the options are in
        :mod:`softctl.recordings`."""
        from .recordings import read_csv
        return read_csv(path, s_columns, a_columns, dt=dt, time_column=time_column,
                        action_scale=action_scale, action_offset=action_offset, s_origin=s_origin)

    def to_csv(self, path, s_columns=None, a_columns=None) -> Path:
        """Write as CSV (a time column ``t``, then ``s`` and ``a``); :meth:`from_csv` with
        ``s_origin="none"`` reads it back exactly."""
        from .recordings import write_csv
        return write_csv(self, path, s_columns=s_columns, a_columns=a_columns)

    @classmethod
    def from_log(cls, path, phase: str = "babble") -> Dataset:
        """One phase (``"babble"`` or ``"run"``) of a rig run's ``log.jsonl``."""
        from .recordings import read_rig_log
        return read_rig_log(path, phase)

    def __repr__(self) -> str:
        return (f"Dataset({len(self)} samples, ds={self.s.shape[1]}, da={self.a.shape[1]}, "
                f"dt={self.dt:g} s)")


BABBLE_KINDS = ("hold", "walk", "prbs", "multisine")
# "multisine": this many sines, at the lowest frequencies of the signal's period up to
# MULTISINE_BAND of the Nyquist frequency (MATLAB idinput's 'sine' shape, a narrower band: the
# plants here respond below a fifth of Nyquist at 10 Hz)
MULTISINE_SINES, MULTISINE_BAND, MULTISINE_PERIOD = 10, 0.2, 200


def _multisine(n: int, da: int, rng) -> np.ndarray:
    """``(n, da)`` sums of ``MULTISINE_SINES`` sines with random phases (each channel its own),
    period ``MULTISINE_PERIOD`` samples, scaled to a peak of 1."""
    t = np.arange(n)
    top = max(1, int(MULTISINE_BAND * MULTISINE_PERIOD / 2))
    harmonics = np.unique(np.linspace(1, top, MULTISINE_SINES).round().astype(int))
    out = np.empty((n, da))
    for j in range(da):
        phases = rng.uniform(0, 2 * np.pi, harmonics.size)
        x = np.sin(2 * np.pi * np.outer(t, harmonics) / MULTISINE_PERIOD + phases).sum(axis=1)
        out[:, j] = x / np.abs(x).max()
    return out


def babble(plant, n: int, seed: int = 0, *, kind: str = "hold", hold_steps: tuple[int, int] = (1, 5),
           step: float = 0.14, slew: float | None = None) -> Dataset:
    """Motor babbling: ``n`` open-loop actions and the measurements they give.

    ``kind="hold"``: random actuation levels held for random durations. Each
    level is drawn uniformly from ``[-1, 1]^da`` and held for a number of
    control periods drawn uniformly from ``hold_steps`` (inclusive). Holding a
    level for a few steps lets the data show the plant's delayed response as
    well as its range.

    ``kind="walk"``: the rig-safe excitation real rigs use -- levels that drift
    by independent increments uniform in ``[-step, step]`` per period, clipped
    to ``[-1, 1]`` (a public real-rig recording: ``|increments|`` up to 0.14,
    about 1.4 % of samples at the bounds).

    ``kind="prbs"``: a random binary signal (MATLAB ``idinput``'s ``'rbs'``): each action
    at -1 or +1, the sign drawn anew after a hold drawn from ``hold_steps``, each action its own.

    ``kind="multisine"``: a sum of sines with random phases (``idinput``'s ``'sine'``):
    ``MULTISINE_SINES`` harmonics of a ``MULTISINE_PERIOD``-sample period up to
    ``MULTISINE_BAND`` of the Nyquist frequency, scaled to a peak of 1, each action its own
    phases.

    ``slew`` (per period, any kind): the action moves at most this much from one period to
    the next, as a rig's slew limit would let it (None: no limit).

    A plant that limits what it applies (the rig's slew limit) and says so in
    ``applied_action`` has that recorded instead of the level asked for.

    Parameters
    ----------
    plant : Plant
    n : int
        Number of samples (actions); the dataset has ``n + 1`` measurements.
    seed : int
        Seeds the actions and the plant's reset; the same seed gives the same data.
    kind : {"hold", "walk", "prbs", "multisine"}
    hold_steps : (int, int)
        ``"hold"`` and ``"prbs"``: shortest and longest hold, in control periods.
    step : float
        ``"walk"``: the largest increment per period.
    slew : float, optional
        The largest change of each action per period, in (0, 2].
    """
    if kind not in BABBLE_KINDS:
        raise ValueError(f"kind must be one of {BABBLE_KINDS}, got {kind!r}")
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    lo, hi = hold_steps
    if not 1 <= lo <= hi:
        raise ValueError(f"hold_steps must satisfy 1 <= lo <= hi, got {hold_steps}")
    if not 0 < step <= 2:
        raise ValueError(f"step must lie in (0, 2], got {step}")
    if slew is not None and not 0 < slew <= 2:
        raise ValueError(f"slew must lie in (0, 2], got {slew}")
    rng = np.random.default_rng(seed)
    da = plant.action_dim
    s = [plant.reset(seed=seed)]
    a: list = []
    last = np.zeros(da)

    def apply(level):
        nonlocal last
        if slew is not None:
            level = last + np.clip(level - last, -slew, slew)
        last = np.asarray(level, dtype=float)
        s.append(plant.step(last))
        a.append(np.array(plant.applied_action if isinstance(plant, Actuated) else last, dtype=float))

    if kind == "walk":
        level = np.zeros(da)
        while len(a) < n:
            level = np.clip(level + rng.uniform(-step, step, size=da), -1.0, 1.0)
            apply(level)
    elif kind == "multisine":
        for level in _multisine(n, da, rng):
            apply(level)
    elif kind == "prbs":
        signs, left = np.ones(da), np.zeros(da, dtype=int)
        while len(a) < n:
            renew = left == 0
            signs[renew] = rng.choice([-1.0, 1.0], size=int(renew.sum()))
            left[renew] = rng.integers(lo, hi + 1, size=int(renew.sum()))
            apply(signs.copy())
            left -= 1
    else:
        while len(a) < n:
            level = rng.uniform(-1.0, 1.0, size=da)
            for _ in range(min(int(rng.integers(lo, hi + 1)), n - len(a))):
                apply(level)
    return Dataset(np.array(s), np.array(a), plant.dt)
