"""Reference trajectories (tasks): what the controller is asked to follow.

A :class:`Task` holds ``sd``, shape ``(T + 1, ds)`` in mm, sampled at ``dt``
(see the time-series convention in :mod:`softctl`). Tasks are built from
pieces and joined with ``+``:

>>> from softctl import tasks
>>> task = tasks.sine(amplitude=50, period=10, duration=30) + tasks.holds([20, -20], hold=15)
>>> task.sd.shape
(601, 1)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Task", "sine", "holds", "sine_steps", "tuning", "spiral", "star", "lissajous",
           "tuning_2d", "TASKS"]


@dataclass(frozen=True)
class Task:
    """A reference trajectory.

    Attributes
    ----------
    name : str
    sd : numpy.ndarray, shape (T + 1, ds)
        References, mm; ``sd[0]`` is where the run starts (not scored).
    dt : float
        Sampling period, s; it must match the plant's.
    marks : dict
        Named windows ``name -> (t_start_s, t_end_s)`` worth a closer look
        (the zoomed views of a figure, say).
    """

    name: str
    sd: np.ndarray
    dt: float
    marks: dict = field(default_factory=dict)

    def __post_init__(self):
        sd = np.asarray(self.sd, dtype=float)
        if sd.ndim == 1:
            sd = sd[:, None]
        if sd.ndim != 2 or sd.shape[0] < 2 or not np.isfinite(sd).all():
            raise ValueError(f"Task.sd must be a finite (T + 1, ds) array with T >= 1, got {sd.shape}")
        object.__setattr__(self, "sd", sd)

    @property
    def steps(self) -> int:
        """Number of control steps ``T``."""
        return self.sd.shape[0] - 1

    @property
    def duration(self) -> float:
        """Length of the task, s."""
        return self.steps * self.dt

    @property
    def time(self) -> np.ndarray:
        """Time of each row of ``sd``, s, shape (T + 1,)."""
        return np.arange(self.sd.shape[0]) * self.dt

    def targets(self, t: int, n: int) -> np.ndarray:
        """The targets ``sd_{t+1} .. sd_{t+n}`` of step ``t``, shape ``(n, ds)``, mm; past the
        end, the last row is held. What a :class:`~softctl.protocols.Previewing` controller
        plans on.

        >>> Task("ramp", [0.0, 1.0, 2.0], 0.1).targets(1, 3).ravel().tolist()
        [2.0, 2.0, 2.0]
        """
        rows = self.sd[t + 1: t + 1 + n]
        if rows.shape[0] == 0:
            rows = self.sd[-1:]
        if rows.shape[0] < n:
            rows = np.vstack([rows, np.repeat(rows[-1:], n - rows.shape[0], axis=0)])
        return rows

    def __add__(self, other: Task) -> Task:
        """``self`` then ``other``; ``other``'s first row is dropped (it is ``self``'s last time)."""
        if other.dt != self.dt or other.sd.shape[1] != self.sd.shape[1]:
            raise ValueError("tasks joined with + need the same dt and dimension")
        shift = self.duration
        marks = dict(self.marks)
        marks.update({k: (a + shift, b + shift) for k, (a, b) in other.marks.items()})
        return Task(f"{self.name}+{other.name}", np.vstack([self.sd, other.sd[1:]]), self.dt, marks)


def _samples(duration: float, dt: float) -> np.ndarray:
    steps = int(round(duration / dt))
    if steps < 1 or abs(steps * dt - duration) > 1e-9 * max(1.0, duration):
        raise ValueError(f"duration {duration} s must be a positive multiple of dt {dt} s")
    return np.arange(steps + 1) * dt


def sine(amplitude: float, period: float, duration: float, dt: float = 0.1,
         offset: float = 0.0) -> Task:
    """``sd(t) = offset + amplitude sin(2 pi t / period)``, mm, for ``duration`` s."""
    t = _samples(duration, dt)
    return Task("sine", offset + amplitude * np.sin(2 * np.pi * t / period), dt)


def holds(levels, hold: float, dt: float = 0.1) -> Task:
    """Step to each of ``levels`` (mm) in turn and hold it for ``hold`` s.

    Row 0 is the first level too, so joined after another task the first step
    comes at the junction. Each hold is marked ``"hold <level>"``.
    """
    levels = np.atleast_1d(np.asarray(levels, dtype=float))
    per = _samples(hold, dt).size - 1
    sd = np.concatenate([[levels[0]], np.repeat(levels, per)])
    marks = {f"hold {lv:g}": (i * hold, (i + 1) * hold) for i, lv in enumerate(levels)}
    return Task("holds", sd, dt, marks)


def sine_steps(dt: float = 0.1) -> Task:
    """The paper's simulation task (Sec. 4.1.1, Fig. 4.1), 500 s.

    250 s of sinusoidal tracking (100 mm amplitude, 25 s period: ten cycles),
    then five 50 s holds at 26, -52, 78, -105 and 0 mm. It has the three
    features Fig. 4.1 zooms into: a steady hold at 26 mm, the abrupt
    transition from -52 mm to 78 mm, and a hold at -105 mm. The paper gives no
    more than that; the amplitude, period and hold lengths are our choice.
    """
    task = sine(100.0, 25.0, 250.0, dt) + holds([26.0, -52.0, 78.0, -105.0, 0.0], 50.0, dt)
    marks = dict(task.marks)
    marks["transition -52 -> 78"] = (marks["hold -52"][1] - 5.0, marks["hold 78"][0] + 15.0)
    return Task("sine-steps", task.sd, dt, marks)


def tuning(seed: int = 1, dt: float = 0.1) -> Task:
    """A 300 s task for tuning hyperparameters, deliberately unlike ``sine_steps``.

    150 s of a two-sine mixture (60 mm at 13 s plus 40 mm at 31 s), then
    fifteen 10 s holds at levels drawn uniformly from [-110, 110] mm (seeded).
    """
    t = _samples(150.0, dt)
    mix = Task("mix", 60 * np.sin(2 * np.pi * t / 13) + 40 * np.sin(2 * np.pi * t / 31), dt)
    levels = np.random.default_rng(seed).uniform(-110, 110, size=15)
    task = mix + holds(levels, 10.0, dt)
    return Task("tuning", task.sd, dt)


# -- 2-D tasks for the pneumatic manipulator (Sec. 4.2), inside its ~71.7 mm square ----------

def _path(name: str, points: np.ndarray, dt: float, marks=None) -> Task:
    return Task(name, points, dt, marks or {})


def spiral(radius: float = 25.0, turns: float = 3.0, duration: float = 60.0,
           dt: float = 0.1) -> Task:
    """An outward spiral from the centre, ``r = radius t / T``, ``turns`` turns (mm)."""
    t = _samples(duration, dt)
    r = radius * t / duration
    angle = 2 * np.pi * turns * t / duration
    return _path("spiral", np.column_stack([r * np.cos(angle), r * np.sin(angle)]), dt)


def star(radius: float = 25.0, duration: float = 60.0, dt: float = 0.1) -> Task:
    """A five-pointed star (the paper's "triangle" rows): straight lines and sharp turns.

    Vertices on a circle of ``radius`` mm, visited in the order 0, 2, 4, 1, 3, 0
    at constant speed; the path starts at the centre and goes to vertex 0 first.
    """
    t = _samples(duration, dt)
    angles = np.pi / 2 + 2 * np.pi * np.arange(5) / 5
    vertices = radius * np.column_stack([np.cos(angles), np.sin(angles)])
    corners = np.vstack([[0.0, 0.0], vertices[[0, 2, 4, 1, 3, 0]]])
    lengths = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    along = np.concatenate([[0], np.cumsum(lengths)]) / lengths.sum()
    u = t / duration
    xy = np.column_stack([np.interp(u, along, corners[:, i]) for i in range(2)])
    return _path("star", xy, dt)


def lissajous(amplitude: float = 25.0, period: float = 40.0, rounds: int = 5,
              dt: float = 0.1) -> Task:
    """A 1:2 Lissajous figure of eight, ``rounds`` times; marks ``"round 1"``.. per round."""
    t = _samples(period * rounds, dt)
    w = 2 * np.pi * t / period
    xy = np.column_stack([amplitude * np.sin(w), amplitude * np.sin(2 * w)])
    marks = {f"round {i + 1}": (i * period, (i + 1) * period) for i in range(rounds)}
    return _path("lissajous", xy, dt, marks)


def tuning_2d(seed: int = 1, dt: float = 0.1) -> Task:
    """A 2-D tuning task, unlike spiral, star and Lissajous: a circle, then random holds (120 s).

    The circle (15 mm radius, 20 s a turn, three turns) passes through the
    centre, where the run starts; then six 10 s holds at levels drawn
    uniformly from [-25, 25]^2 mm (seeded).
    """
    t = _samples(60.0, dt)
    w = 2 * np.pi * t / 20
    circle = _path("circle", np.column_stack([15 * (1 - np.cos(w)), 15 * np.sin(w)]), dt)
    levels = np.random.default_rng(seed).uniform(-25, 25, size=(6, 2))
    per = _samples(10.0, dt).size - 1
    sd = np.vstack([levels[:1], np.repeat(levels, per, axis=0)])
    task = circle + Task("holds", sd, dt)
    return Task("tuning-2d", task.sd, dt)


# CLI / file names -> builders taking dt.
TASKS = {"sine-steps": sine_steps, "tuning": tuning, "spiral": spiral, "star": star,
         "lissajous": lissajous, "tuning-2d": tuning_2d}
