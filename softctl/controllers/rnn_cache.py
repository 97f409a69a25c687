"""Trained RNNs kept on disk, by everything that determines them.

Training the RNN baseline is seeded and deterministic (the same data, options,
seed and software give the same weights), and it is the slowest part of a
reproduction or a tuning. softctl keeps each trained network's export
(:meth:`softctl.controllers.RNN.export`) in its cache folder
(:func:`softctl.cache.cache_dir`) and reads it back instead of training again.

**The key** is the SHA-256 of: the training data's bytes (``s`` and ``a``, as
float64, with their shapes), the number of samples, the seed, the training
options (JSON, sorted), the trainer that runs (``jax`` or ``torch``:
:func:`softctl.controllers.rnn_training.resolve_trainer`), and the versions of softctl,
PyTorch, JAX (with jaxlib) and NumPy. Any change of these trains anew.

**An entry** is ``rnn-KEY.npz`` (the weights, arrays only) beside ``rnn-KEY.json``
(everything else): nothing is unpickled. An entry that cannot be read is ignored (and
trained again).
"""
from __future__ import annotations

import hashlib
import json
import os
import warnings
import zipfile
from dataclasses import asdict, is_dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from softctl.cache import cache_dir, clear_way

from .rnn_training import resolve_trainer

__all__ = ["network_key", "load_network", "store_network"]


def _version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "none"


def network_key(s: np.ndarray, a: np.ndarray, n_samples: int, seed: int, options: dict) -> str:
    """The module docstring's key, hex."""
    h = hashlib.sha256()
    for arr in (s, a):
        arr = np.ascontiguousarray(arr, dtype=np.float64)
        h.update(str(arr.shape).encode())
        h.update(arr.tobytes())
    trainer = resolve_trainer(options.get("trainer"))       # what runs, however it was asked for
    options = {k: v for k, v in options.items() if k != "trainer"}
    h.update(json.dumps({"n_samples": int(n_samples), "seed": int(seed), "options": options,
                         "trainer": trainer, "softctl": _version("softctl"), "torch": _version("torch"),
                         "jax": _version("jax"), "jaxlib": _version("jaxlib"),
                         "numpy": np.__version__}, sort_keys=True, default=str).encode())
    return h.hexdigest()


def load_network(key: str) -> dict | None:
    """The export stored under ``key``, or None (not cached, caching off, or unreadable)."""
    folder = cache_dir()
    if folder is None:
        return None
    meta_path, weights_path = folder / f"rnn-{key}.json", folder / f"rnn-{key}.npz"
    try:
        meta = json.loads(meta_path.read_text())
        with np.load(weights_path, allow_pickle=False) as f:
            state = {name: f[name] for name in meta["state_names"]}
        exported = dict(meta["export"])
        exported["state"] = state
        exported["s_low"], exported["s_high"] = np.array(exported["s_low"]), np.array(exported["s_high"])
        exported["action_bounds"] = tuple(exported["action_bounds"])
    # truncated (zipfile.BadZipFile, EOFError), not JSON, a key missing, a wrong type: not an entry
    except (OSError, ValueError, KeyError, TypeError, IndexError, EOFError, zipfile.BadZipFile):
        return None
    return exported


def store_network(key: str, exported: dict) -> None:
    """Keep ``exported`` under ``key`` (atomically: a reader never sees half an entry). A cache
    that cannot be written (a file, read-only, full) costs the keeping only: one warning, and
    the network trained stays the caller's."""
    folder = cache_dir()
    if folder is None:
        return
    try:
        _store(folder, key, exported)
    except OSError as exc:
        warnings.warn(f"softctl's cache {folder} cannot keep the trained network ({exc.strerror or exc}); "
                      "the next run trains it again", RuntimeWarning, stacklevel=2)


def _store(folder: Path, key: str, exported: dict) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    state = exported["state"]
    rest = {k: v for k, v in exported.items() if k != "state"}
    if is_dataclass(rest.get("report")):
        rest["report"] = asdict(rest["report"])
    meta = {"state_names": list(state), "export": json.loads(json.dumps(rest, default=_plain))}
    tmp_weights = folder / f".rnn-{key}.{os.getpid()}.npz"
    arrays: dict[str, Any] = {name: np.asarray(v) for name, v in state.items()}
    np.savez(tmp_weights, **arrays)
    clear_way(folder / f"rnn-{key}.npz")
    os.replace(tmp_weights, folder / f"rnn-{key}.npz")
    tmp_meta = folder / f".rnn-{key}.{os.getpid()}.json"
    tmp_meta.write_text(json.dumps(meta))
    clear_way(folder / f"rnn-{key}.json")
    os.replace(tmp_meta, folder / f"rnn-{key}.json")


def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")
