"""Input handling shared by the controllers (one behaviour for bad input, written once).

Outlier policy (every controller, :class:`JumpGate`): a measurement that lies
farther from the last accepted one than the plant could have moved since is a
tracker glitch, not the plant: it is treated as missing -- the controller
holds its last action, learns nothing from it and counts it
(``gate.n_rejected``). "Could have moved" is ``max_jump`` mm (Euclidean) per
step since the last accepted measurement, and never more than ``max_offset``
mm in all. From the data a controller is initialised on (its babbling),
``max_jump`` is ``JUMP_FACTOR`` (3) times the largest step between
consecutive measurements -- the plant's own top speed -- and ``max_offset``
twice the diagonal of the box the measurements span -- its reach; a
controller built directly from matrices has no limit unless given one.
Because the allowance grows with the steps since the last accepted
measurement, a real displacement within reach is accepted after a few steps,
never locked out.
"""

from __future__ import annotations

import math
import time

import numpy as np

from softctl._checks import as_vector
from softctl._jit import compile_seconds


def row_blocks(W: np.ndarray, sizes) -> list[np.ndarray]:
    """A stacked regression's weights ``W`` (sum(sizes), m) -> the transposed row blocks
    ``[W[0:n0].T, W[n0:n0+n1].T, ...]``: ``omega = [A0 A1 B0]^T`` (eq. 2.12) into A0, A1, B0,
    or MPC's ``[Th1 Th2 Th3 Th4]^T`` into its four matrices."""
    edges = np.cumsum([0, *sizes])
    if edges[-1] != W.shape[0]:
        raise ValueError(f"blocks of {list(sizes)} rows do not tile {W.shape[0]} rows")
    return [W[lo:hi].T for lo, hi in zip(edges[:-1], edges[1:])]


def finite_rows(Phi: np.ndarray, target: np.ndarray):
    """The regression rows without a non-finite entry; ValueError if too few remain."""
    keep = np.isfinite(Phi).all(axis=1) & np.isfinite(target).all(axis=1)
    if keep.sum() < Phi.shape[1]:
        raise ValueError(f"only {int(keep.sum())} of {len(keep)} regression rows are finite: "
                         f"too few for {Phi.shape[1]} unknowns")
    return Phi[keep], target[keep]


def read_inputs(s, sd_next, ds: int):
    """``(s or None, sd_next)`` as float vectors of shape (ds,).

    A measurement that is ``None`` or not finite comes back as ``None`` (the
    controller then holds its last action and learns nothing); a wrong shape,
    or a non-finite target, raises ``ValueError``. (:meth:`JumpGate.read`, the controllers'
    path, with a gate that has no limits.)
    """
    return JumpGate().read(s, sd_next, ds)


def read_start(s0, ds: int) -> np.ndarray:
    """The measurement a run starts from, (ds,); it must be finite (ValueError otherwise)."""
    s0 = as_vector(s0, ds, "s0")
    if not math.isfinite(s0 @ s0):
        raise ValueError(f"s0 must be finite, got {s0}")
    return s0


JUMP_FACTOR = 3.0


def plausible_moves(s) -> tuple[float | None, float | None]:
    """``(max_jump, max_offset)`` in mm from measurements ``s`` (T + 1, ds): ``JUMP_FACTOR`` x the
    largest per-step move and twice the diagonal of their bounding box (module docstring);
    ``(None, None)`` when there is no finite pair of consecutive measurements."""
    s = np.asarray(s, dtype=float)
    steps = np.linalg.norm(np.diff(s, axis=0), axis=1)
    steps = steps[np.isfinite(steps)]
    if not steps.size or not steps.max() > 0:
        return None, None
    span = np.nanmax(s, axis=0) - np.nanmin(s, axis=0)
    return JUMP_FACTOR * float(steps.max()), 2.0 * float(np.linalg.norm(span))


class JumpGate:
    """The outlier policy of the module docstring: ``gate(s)`` is ``s``, or ``None`` for a
    missing or implausible measurement. ``max_jump`` None: no limit."""

    def __init__(self, max_jump: float | None = None, max_offset: float | None = None):
        for name, value in (("max_jump", max_jump), ("max_offset", max_offset)):
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be > 0 mm (or None), got {value}")
        self.max_jump, self.max_offset = max_jump, max_offset
        self.n_rejected = 0
        self._last: list[float] | None = None     # the last accepted measurement
        self._steps = 1

    def reset(self, s0: np.ndarray) -> None:
        self._last, self._steps = s0.tolist(), 1

    def read(self, s, sd_next, ds: int):
        """:func:`read_inputs` then the gate, ``(s or None, sd_next)``, in one pass over the
        measurement's floats (0.3 us less than the two calls)."""
        sd_next = as_vector(sd_next, ds, "sd_next")
        if s is not None:
            s = as_vector(s, ds, "s")
            values = s.tolist()
            # the common case, one test for both: a sum of Python floats (0.4 us; s @ s takes
            # 0.6) is finite if every entry is, short of an overflow, which the tests below sort out
            if math.isfinite(sum(values) + sum(sd_next.tolist())):
                return self._accept(s, values), sd_next
        if not np.isfinite(sd_next).all():
            raise ValueError(f"sd_next must be finite, got {sd_next}")
        if s is None or not np.isfinite(s).all():
            self._steps += 1
            return None, sd_next
        return self._accept(s, values), sd_next

    def __call__(self, s):
        if s is None:
            self._steps += 1
            return None
        return self._accept(s, s.tolist())

    def _accept(self, s, values: list):
        """``s`` if it lies within reach of the last accepted measurement, else None (counted);
        ``values`` is ``s.tolist()`` (the distance in Python floats: 0.3 us, numpy's 0.7 at
        these sizes)."""
        if self.max_jump is not None and self._last is not None:
            squared = 0.0
            for x, y in zip(values, self._last):
                squared += (x - y) * (x - y)
            limit = self.max_jump * self._steps
            if self.max_offset is not None and limit > self.max_offset:
                limit = self.max_offset
            if not squared <= limit * limit:
                self.n_rejected += 1
                self._steps += 1
                return None
        self._last, self._steps = values, 1
        return s


def clipped(x: np.ndarray, low: float, high: float) -> np.ndarray:
    """``x.clip(low, high)``, a new array, in Python floats: 0.8 us, the method's 1.5 at an
    action's sizes (NaN stays NaN, as with the method)."""
    return np.array([low if v < low else high if v > high else v for v in x.tolist()])


def check_bounds(action_bounds) -> tuple[float, float]:
    low, high = (float(v) for v in action_bounds)
    if not low < high:
        raise ValueError(f"action_bounds must be (low, high) with low < high, got {action_bounds}")
    return low, high


def fit_clock() -> tuple[float, float]:
    """The start of a fit, for :func:`fitted`: ``time.perf_counter()`` and the process's
    compiling time so far (:func:`softctl._jit.compile_seconds`)."""
    return time.perf_counter(), compile_seconds()


def fitted(controller, start: tuple[float, float], n_samples: int, *, s=None, moves=None):
    """Record on a freshly built ``controller`` its initialisation time since ``start``
    (:func:`fit_clock`), apart from the C compiling done in it: ``fit_time_ms`` is the fit
    alone, ``compile_ms`` the compiling (a compiled path is built once per process and shape,
    so a second fit in the same process shows 0 there). Also ``n_fit_samples``, and, unless
    it was given limits, the outlier gate's ``moves`` = ``(max_jump, max_offset)`` or those
    the initialisation measurements ``s`` imply (:func:`plausible_moves`)."""
    compiled = compile_seconds() - start[1]
    controller.fit_time_ms = (time.perf_counter() - start[0] - compiled) * 1e3
    controller.compile_ms = compiled * 1e3
    controller.n_fit_samples = int(n_samples)
    gate = controller.gate
    if gate.max_jump is None:
        gate.max_jump, gate.max_offset = moves if moves is not None else \
            (plausible_moves(s) if s is not None else (None, None))
    return controller


def write_preview(rows: np.ndarray, reference, t: int, sd_next: np.ndarray) -> None:
    """The targets ``sd_{t+1} .. sd_{t+N}`` of a :class:`softctl.protocols.Previewing`
    controller's ``t``-th step into ``rows`` (N, ds), in place: the reference function's
    (``reference(t, N)``), or ``sd_next`` held where there is none; the first row is always
    ``sd_next``, the target ``act`` was given. Finiteness is the caller's to check (MPC and
    NMPC's solvers refuse non-finite data)."""
    if reference is None:
        rows[...] = sd_next
        return
    given = np.asarray(reference(t, rows.shape[0]), dtype=float)
    rows[...] = given if given.shape == rows.shape else given.reshape(rows.shape)
    rows[0] = sd_next
