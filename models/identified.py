"""An identified model as a plant: the innovations form of ``softctl identify``'s ARX, simulated.

A rig with no physical model still gets a twin: :func:`softctl.identification.identify` fits
ARX(k, k) to a recording, and its innovations form (MATLAB's ``idss``; Ljung, *System
Identification*, eq. 4.91)::

    x_{t+1} = A x_t + B a_t + K e_t
    s_t     = C x_t + D a_t + e_t,        e_t ~ N(0, Sigma)   (the one-step innovation)

runs as a :class:`softctl.Plant` (:class:`IdentifiedPlant`), its innovations drawn from a
seeded generator. For ARX(k, k), ``s_t = sum_{i<k} Th_i s_{t-1-i} + sum_{j<k} Ps_j a_{t-1-j} + e_t``,
the state is the past, ``x_t = [s_{t-1} .. s_{t-k}, a_{t-1} .. a_{t-k}]``, so that
``C = [Th_0 .. Th_{k-1}, Ps_0 .. Ps_{k-1}]``, ``D = 0``, ``A`` shifts the past by one step with
``C`` as its first block row, ``B`` puts ``a_t`` in, and ``K = [I; 0]``: ARX's noise model is
fixed by its structure; :func:`softctl.subspace.fit_subspace` (``identify --structure subspace``)
estimates a minimal form with its own ``K``.

``model.json`` (:meth:`InnovationsModel.save`) holds ``A, B, C, D, K, Sigma`` and ``dt_s``;
``softctl run --plant-model DIR/model.json`` and ``softctl validate --plant-model`` take it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softctl._checks import as_vector

__all__ = ["InnovationsModel", "IdentifiedPlant"]

FORMAT = "softctl-innovations-model"


@dataclass
class InnovationsModel:
    """``x+ = A x + B a + K e``, ``s = C x + D a + e``, ``e ~ N(0, Sigma)``, every period ``dt`` (s).

    Shapes: ``A`` (n, n), ``B`` (n, da), ``C`` (ds, n), ``D`` (ds, da), ``K`` (n, ds),
    ``Sigma`` (ds, ds) in mm^2, positive semi-definite.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    K: np.ndarray
    Sigma: np.ndarray
    dt: float
    source: str = ""

    def __post_init__(self):
        for name in ("A", "B", "C", "D", "K", "Sigma"):
            value = np.atleast_2d(np.asarray(getattr(self, name), dtype=float))
            if not np.isfinite(value).all():
                raise ValueError(f"{name} must be finite")
            setattr(self, name, value)
        n, da, ds = self.A.shape[0], self.B.shape[1], self.C.shape[0]
        expected = {"A": (n, n), "B": (n, da), "C": (ds, n), "D": (ds, da), "K": (n, ds), "Sigma": (ds, ds)}
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} must be {shape}, got {getattr(self, name).shape}")
        if not np.allclose(self.Sigma, self.Sigma.T) or np.linalg.eigvalsh(self.Sigma).min() < -1e-12:
            raise ValueError("Sigma must be symmetric positive semi-definite")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {self.dt!r}")
        self.dt = float(self.dt)

    @property
    def state_dim(self) -> int:
        return self.C.shape[0]

    @property
    def action_dim(self) -> int:
        return self.B.shape[1]

    @classmethod
    def from_arx(cls, Theta, Psi, Sigma, dt: float, source: str = "") -> InnovationsModel:
        """ARX(k, k)'s innovations form (module docstring): ``Theta``, ``Psi`` lists of k (ds, ds)
        and (ds, da) matrices, ``Sigma`` the one-step residuals' covariance."""
        Theta, Psi = [np.atleast_2d(m) for m in Theta], [np.atleast_2d(m) for m in Psi]
        k, ds, da = len(Theta), Theta[0].shape[0], Psi[0].shape[1]
        if len(Psi) != k:
            raise ValueError(f"ARX(k, k) needs as many Psi as Theta, got {len(Psi)} and {k}")
        n = k * (ds + da)
        C = np.hstack(Theta + Psi)
        A, B, K = np.zeros((n, n)), np.zeros((n, da)), np.zeros((n, ds))
        A[:ds] = C                                            # s_t = C x_t + e_t, into the past
        K[:ds] = np.eye(ds)
        for i in range(1, k):                                 # s_{t-i} moves one block down
            A[i * ds:(i + 1) * ds, (i - 1) * ds:i * ds] = np.eye(ds)
        off = k * ds
        B[off:off + da] = np.eye(da)                          # a_t, the newest action
        for j in range(1, k):
            A[off + j * da: off + (j + 1) * da, off + (j - 1) * da: off + j * da] = np.eye(da)
        return cls(A, B, C, np.zeros((ds, da)), K, np.atleast_2d(Sigma), dt, source)

    def to_dict(self) -> dict:
        return {"format": FORMAT, "version": 1, "dt_s": self.dt, "source": self.source,
                **{name: getattr(self, name).tolist() for name in ("A", "B", "C", "D", "K", "Sigma")}}

    def save(self, path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return path

    @classmethod
    def load(cls, path) -> InnovationsModel:
        """A :meth:`save` file; ValueError naming the file when it is not one."""
        path = Path(path)
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: not a model file ({exc})") from None
        if not isinstance(record, dict) or record.get("format") != FORMAT:
            raise ValueError(f"{path}: not a model file (no 'format': '{FORMAT}'); softctl identify writes one")
        try:
            return cls(A=record["A"], B=record["B"], C=record["C"], D=record["D"], K=record["K"],
                       Sigma=record["Sigma"], dt=record["dt_s"], source=str(record.get("source", "")))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: a damaged model file ({exc})") from None


class IdentifiedPlant:
    """An :class:`InnovationsModel` as a :class:`softctl.Plant`: ``step(a)`` advances one period
    and returns ``s`` (mm), the innovations drawn from ``numpy.random.default_rng(seed)`` and
    scaled by ``noise`` (0: the model's free run, what ``identify``'s free-run fit scores).

    ``reset`` starts from rest (``x = 0``, the past all zeros: a recording's origin) or from a
    given ``x0`` (the state layout of the module docstring), and returns ``s_0 = C x_0 + e_0``.
    """

    name = "identified"

    def __init__(self, model: InnovationsModel, *, seed: int | None = None, noise: float = 1.0):
        if not (np.isfinite(noise) and noise >= 0):
            raise ValueError(f"noise must be >= 0, got {noise!r}")
        if np.any(model.D != 0):
            # s_{t+1} would depend on a_{t+1}, which a plant cannot know when it answers step(a_t)
            raise ValueError("a plant needs D = 0 (no direct feedthrough); this model has D != 0")
        self.model, self.noise = model, float(noise)
        self.dt = model.dt
        self.state_dim, self.action_dim = model.state_dim, model.action_dim
        values, vectors = np.linalg.eigh(model.Sigma)
        self._root = vectors * np.sqrt(np.clip(values, 0, None))      # root @ root.T = Sigma
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self._x = np.zeros(model.A.shape[0])
        self._e = np.zeros(self.state_dim)

    def _draw(self) -> np.ndarray:
        return self.noise * (self._root @ self._rng.standard_normal(self.state_dim))

    def reset(self, seed: int | None = None, x0=None) -> np.ndarray:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._x = np.zeros(self.model.A.shape[0]) if x0 is None else \
            np.array(as_vector(x0, self.model.A.shape[0], "x0"), dtype=float)
        self._e = self._draw()
        return self.model.C @ self._x + self._e

    def step(self, a) -> np.ndarray:
        a = np.asarray(as_vector(a, self.action_dim, "a"), dtype=float)
        if not np.isfinite(a).all():
            raise ValueError(f"the action must be finite, got {a}")
        a = np.clip(a, -1.0, 1.0)
        m = self.model
        self._x = m.A @ self._x + m.B @ a + m.K @ self._e
        self._e = self._draw()
        return m.C @ self._x + self._e

    def __repr__(self) -> str:
        return (f"IdentifiedPlant(n={self.model.A.shape[0]}, ds={self.state_dim}, da={self.action_dim}, "
                f"dt={self.dt:g}, noise={self.noise:g})")
