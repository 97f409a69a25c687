"""Recorded plant data and motor babbling, the way every controller is initialised."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Dataset", "babble"]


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
        with np.load(Path(path)) as f:
            return cls(f["s"], f["a"], float(f["dt"]))


def babble(plant, n: int, seed: int = 0, *, hold_steps: tuple[int, int] = (1, 5)) -> Dataset:
    """Motor babbling: random actuation levels held for random durations.

    Each level is drawn uniformly from ``[-1, 1]^da`` and held for a number of
    control periods drawn uniformly from ``hold_steps`` (inclusive), until
    ``n`` actions have been applied. Holding a level for a few steps lets the
    data show the plant's delayed response as well as its range. A plant
    that limits what it applies (the rig's slew limit) and says so in
    ``applied_action`` has that recorded instead of the level asked for.

    Parameters
    ----------
    plant : Plant
    n : int
        Number of samples (actions); the dataset has ``n + 1`` measurements.
    seed : int
        Seeds the actions and the plant's reset; the same seed gives the same data.
    hold_steps : (int, int)
        Shortest and longest hold, in control periods.
    """
    lo, hi = hold_steps
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if not 1 <= lo <= hi:
        raise ValueError(f"hold_steps must satisfy 1 <= lo <= hi, got {hold_steps}")
    rng = np.random.default_rng(seed)
    s = [plant.reset(seed=seed)]
    a = []
    while len(a) < n:
        level = rng.uniform(-1.0, 1.0, size=plant.action_dim)
        for _ in range(min(int(rng.integers(lo, hi + 1)), n - len(a))):
            s.append(plant.step(level))
            a.append(np.array(getattr(plant, "applied_action", level), dtype=float))
    return Dataset(np.array(s), np.array(a), plant.dt)
