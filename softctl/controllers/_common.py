"""Input handling shared by the controllers (one behaviour for bad input, written once)."""

from __future__ import annotations

import math
import time

import numpy as np

from softctl._checks import as_vector


def read_inputs(s, sd_next, ds: int):
    """``(s or None, sd_next)`` as float vectors of shape (ds,).

    A measurement that is ``None`` or not finite comes back as ``None`` (the
    controller then holds its last action and learns nothing); a wrong shape,
    or a non-finite target, raises ``ValueError``.
    """
    sd_next = as_vector(sd_next, ds, "sd_next")
    if s is not None:
        s = as_vector(s, ds, "s")
        if math.isfinite(s @ s + sd_next @ sd_next):    # the common case: one test for both
            return s, sd_next
    if not math.isfinite(sd_next @ sd_next):
        raise ValueError(f"sd_next must be finite, got {sd_next}")
    return None, sd_next


def read_start(s0, ds: int) -> np.ndarray:
    """The measurement a run starts from, (ds,); it must be finite (ValueError otherwise)."""
    s0 = as_vector(s0, ds, "s0")
    if not math.isfinite(s0 @ s0):
        raise ValueError(f"s0 must be finite, got {s0}")
    return s0


def check_bounds(action_bounds) -> tuple[float, float]:
    low, high = (float(v) for v in action_bounds)
    if not low < high:
        raise ValueError(f"action_bounds must be (low, high) with low < high, got {action_bounds}")
    return low, high


def fitted(controller, start: float, n_samples: int):
    """Record on a freshly built ``controller`` its initialisation time (since the
    ``time.perf_counter()`` value ``start``, in ``fit_time_ms``) and ``n_fit_samples``."""
    controller.fit_time_ms = (time.perf_counter() - start) * 1e3
    controller.n_fit_samples = int(n_samples)
    return controller
