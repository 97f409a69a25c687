"""CasADi functions compiled to C through the system's C compiler (CasADi's JIT, the
``shell`` compiler), with a fallback: where no compiler works, the function stays in
CasADi's virtual machine and a warning says so. Used by the RNN's control step
(:mod:`softctl.controllers.rnn`), the QP layer's data (:mod:`softctl.solvers.qp`) and the
plants' steps (:mod:`softctl.models.plant`, :mod:`softctl.models.calibration`).

The generated C and the compiler's objects go to one folder per process,
``<tmp>/softctl-jit-<pid>-*/`` (:func:`folder`), removed when the process exits. A process
killed before it could remove its folder leaves it behind; the next process that compiles
removes the folders of processes no longer running. (CasADi's own clean-up, when it unloads a
compiled function, does not happen at exit: left to it, every process left about 110 kB of
objects in the temporary folder, 3000 files on the machine this was written on.)
"""

from __future__ import annotations

import atexit
import glob
import os
import shutil
import tempfile
import time
import warnings
from collections.abc import Sequence

import casadi as ca

__all__ = ["compile_seconds", "count_compile_seconds", "folder", "jit"]

_FOLDER: dict[int, str] = {}     # pid -> this process's folder (a forked child makes its own)
_SECONDS = [0.0]                 # the time spent in jit() by this process, attempts that failed included


def compile_seconds() -> float:
    """Seconds this process has spent compiling in :func:`jit` so far (a running total: the
    difference over a span is the compiling done in it, as ``fitted`` reports a fit's)."""
    return _SECONDS[0]


def count_compile_seconds(seconds: float) -> None:
    """Add compiling done outside :func:`jit` (XLA's, for the RNN's JAX trainer) to the total."""
    _SECONDS[0] += seconds


def folder() -> str:
    """This process's folder for compiled code, ending in a separator: made on first use (after
    removing the folders of processes that have ended) and removed at exit."""
    pid = os.getpid()
    if pid not in _FOLDER:
        base = tempfile.gettempdir()
        _remove_stale(base)
        path = tempfile.mkdtemp(prefix=f"softctl-jit-{pid}-", dir=base)
        atexit.register(_remove, path, pid)
        _FOLDER[pid] = path + os.sep
    return _FOLDER[pid]


def _remove(path: str, owner: int) -> None:
    if os.getpid() == owner:             # not a forked child's exit
        shutil.rmtree(path, ignore_errors=True)


def _remove_stale(base: str) -> None:
    for path in glob.glob(os.path.join(base, "softctl-jit-*-*")):
        try:
            pid = int(os.path.basename(path).split("-")[2])
        except (IndexError, ValueError):
            continue
        if pid != os.getpid() and not _running(pid):
            shutil.rmtree(path, ignore_errors=True)


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:              # another user's process
        return True
    return True


def options(flags: dict) -> dict:
    """CasADi Function options for a JIT compilation with the shell compiler's ``flags``
    (``compiler_flags``, ``linker_flags``), into :func:`folder` (CasADi's own clean-up off:
    the folder goes at exit, and CasADi would warn about files already gone)."""
    where = folder()
    return {"jit": True, "compiler": "shell", "jit_cleanup": False, "jit_name": "softctl_jit",
            "jit_temp_suffix": True,
            "jit_options": {**flags, "verbose": False, "directory": where, "cleanup": False}}


def jit(f: ca.Function, flag_sets: Sequence[dict], what: str, *, stacklevel: int = 3,
        instead: str = "runs in CasADi's virtual machine (slower)") -> ca.Function:
    """``f`` compiled to C (compiled now, not on its first call) with the first of
    ``flag_sets`` that works (each a dict of the shell compiler's ``compiler_flags`` and
    ``linker_flags``), or ``f`` itself where none does, with a ``RuntimeWarning`` naming
    ``what``, what happens ``instead`` and the error. The compiled function has ``f``'s inputs
    and outputs and a name ending in ``_c``."""
    symbol = ca.MX.sym if f.is_a("MXFunction") else ca.SX.sym
    args = [symbol(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    error = ""
    for flags in flag_sets:
        start = time.perf_counter()
        try:
            jitted = ca.Function(f.name() + "_c", args, f.call(args), options(flags))
            jitted(*[ca.DM.zeros(f.sparsity_in(i)) for i in range(f.n_in())])    # compile now
            return jitted
        except Exception as exc:       # no C compiler, or CasADi's JIT unavailable here
            error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        finally:
            _SECONDS[0] += time.perf_counter() - start
    warnings.warn(f"{what} {instead}: compiling it failed ({error})",
                  RuntimeWarning, stacklevel=stacklevel)
    return f
