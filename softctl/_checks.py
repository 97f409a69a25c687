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


def symmetric_matrix(value, n: int, what: str, *, definite: bool = False) -> np.ndarray:
    """``value`` as an (n, n) symmetric matrix (a covariance, a weight): a matrix, the vector of its
    diagonal, or a number (times the identity). Raises ``ValueError`` unless it is finite,
    symmetric and positive semi-definite (``definite``: positive definite)."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape == (n,):
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise ValueError(f"{what} must be an ({n}, {n}) matrix, its ({n},) diagonal or a number, "
                         f"got shape {np.shape(value)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what} must be finite, got {arr}")
    scale = max(np.abs(arr).max(), np.finfo(float).tiny)
    if np.abs(arr - arr.T).max() > 1e-12 * scale:
        raise ValueError(f"{what} must be symmetric, got {arr}")
    arr = 0.5 * (arr + arr.T)
    smallest = np.linalg.eigvalsh(arr).min() if n else 0.0
    if smallest < -1e-12 * scale or (definite and smallest <= 0):
        kind = "positive definite" if definite else "positive semi-definite"
        raise ValueError(f"{what} must be {kind}; its smallest eigenvalue is {smallest:g}")
    return arr
