"""softctl's cache folder: where trained networks and compiled code are kept between processes.

**The folder** is ``$SOFTCTL_CACHE_DIR``, else ``$XDG_CACHE_HOME/softctl``, else
``~/.cache/softctl``. ``SOFTCTL_NO_CACHE=1`` (the CLI's ``--no-cache``) keeps nothing: every
network is trained and every function compiled again. What is kept there:

- **Trained networks** (``rnn-KEY.npz`` and ``rnn-KEY.json``), by everything that determines
  them: :mod:`softctl.controllers.rnn_cache`.
- **XLA's programs.** The JAX trainer's compiled epochs go to JAX's persistent compilation
  cache in ``xla/`` (unless JAX's own cache folder was set first), so a later process loads
  them instead of compiling (JAX keys them by the program, its shapes and the versions of JAX,
  jaxlib and the machine's backend).
- **Compiled C.** The shared libraries of the JIT-compiled CasADi functions (the RNN's control
  step, large QP data functions, MPC's LM step) are kept in ``c/``, keyed by the function, the
  compiler, its flags, CasADi's version and the CPU (:mod:`softctl._jit`). The objects CasADi's
  own JIT compiles (the plants' steps, and the calibration's step derivatives) are kept in
  ``c/objects/``, keyed by the compiler, the CPU, the flags and the generated source
  (:mod:`softctl._object_cache`).

A leaf module: it imports nothing of softctl's, so that everything that keeps files can use it.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

__all__ = ["cache_dir", "clear_way"]


def cache_dir() -> Path | None:
    """The cache folder, or None when caching is off (``SOFTCTL_NO_CACHE``)."""
    if os.environ.get("SOFTCTL_NO_CACHE", "") not in ("", "0"):
        return None
    root = os.environ.get("SOFTCTL_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "softctl")
    return Path(root)


def clear_way(path) -> None:
    """Remove a folder that stands where the cache entry ``path`` is to be renamed in (a
    damaged cache: nothing softctl writes is a folder there), so that ``os.replace`` lands and
    the entry heals; a file or nothing there is left for the rename to replace."""
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
