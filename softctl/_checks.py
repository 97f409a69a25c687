"""Input checks shared by plants, controllers and the runner."""

from __future__ import annotations

import numpy as np

_FLOAT = np.dtype(np.float64)     # native float64: one descriptor, compared by identity


def as_vector(value, dim: int, what: str) -> np.ndarray:
    """``value`` as a float vector of shape ``(dim,)``; a scalar is accepted when ``dim == 1``.

    Raises ``ValueError`` naming ``what`` and both shapes otherwise. Finiteness
    is not checked here: callers decide what a NaN means for them.
    """
    if type(value) is np.ndarray and value.dtype is _FLOAT and value.shape == (dim,):
        return value                   # the hot path of every control step: nothing to convert
    arr = np.asarray(value, dtype=float)
    if arr.shape == (dim,):
        return arr
    if arr.ndim == 0 and dim == 1:
        return arr.reshape(1)
    raise ValueError(f"{what} must have shape ({dim},), got shape {arr.shape}")
