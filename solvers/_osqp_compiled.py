"""OSQP's generated C for one :class:`softctl.solvers.ParametricQP`, a solve in one call.

The Python path (:meth:`ParametricQP._solve_osqp`) calls OSQP's extension four to six times
a solve (update the vectors, the matrices when they changed, solve, read the status, the
time and ``x``) and checks the answer in a CasADi function: about 10 us of a 19 us solve
at the Jacobian controller's size, on the 2-core machine this was written on, is calls and
conversions. Here OSQP's own code generation (``osqp.OSQP.codegen``, embedded mode 2: vectors
and matrices can be updated) writes the solver for the problem's sparsity, and
``_osqp_step.c`` beside this module does the rest of a solve in C: the bounds to OSQP's
infinity, the vectors, the matrices when their bytes changed, the solve, and the check of
``x`` against the constraints (the same numbers as ``ParametricQP``'s ``qp_check``). Python
makes one ``ctypes`` call and reads one buffer.

- **Built once per sparsity and settings**: the solver is generated from placeholder values
  (P's diagonal 1, A's entries 1, bounds +-1), which only fix OSQP's structures; every solve
  sends the real data; the first solve of a loaded library sends all of it and starts cold
  (``x = y = 0``, ``rho`` as set up), as a new setup of the Python path does. The library is kept in softctl's
  cache folder (:func:`softctl._jit.kept_library`): a later process, or a controller with other
  weights but the same sparsity, loads it.
- **One copy per solver**: the generated solver's workspace is static C data, so each
  :class:`CompiledOSQP` loads its own copy of the library (a file copy into this process's
  :func:`softctl._jit.folder`, unloaded and removed when the solver is collected). A reset
  unloads the copy and loads it again (0.3 ms here; the Python path's new setup on its next
  solve took 1.1 ms): the solver is then as generated, and the next solve gives, to the bit,
  what a new setup of OSQP's Python interface gives. A forked child resets from a copy of its
  own, and leaves the parent's copies to the parent. (A cold start of
  the used solver would not: sending all the data again passes the vectors through the old
  scaling, and warm-started solves carried that last-bit difference to 8e-12 within six
  solves on one of the tests' problems.)
- Where no C compiler works, :func:`compiled_osqp` returns None, and ``ParametricQP`` keeps the
  Python path with a warning.
"""

from __future__ import annotations

import _ctypes
import ctypes
import itertools
import json
import os
import shutil
import time
import weakref
from pathlib import Path
from typing import Any

import numpy as np

from .._jit import compile_library, count_compile_seconds, folder, kept_library

__all__ = ["CompiledOSQP", "compiled_osqp"]

_GLUE = Path(__file__).with_name("_osqp_step.c")
# IEEE arithmetic (no -ffast-math: the check's NaN tests), and no contraction into FMAs, which
# -march=native would allow: the solver's numbers are then the Python wheel's to the bit
# (tests/test_qp_compiled.py). OSQP's vector loops run over n and m; vectorized (-O3 with the
# CPU's vector instructions) they cost more in set-up than they save on the smallest problems
# and save 16 % on larger ones: measured on a 2-core VM, the solver's own clock per step was
# 5.9 -> 6.6 us for the 1-D Jacobian's QP (n = 1), 10.9 -> 10.6 for 1-D MPC (n = 5) and
# 29.3 -> 24.6 for 2-D MPC (n = 10).
_FLAGS = {"compiler_flags": ["-O2"], "linker_flags": ["-lm"]}
_FLAGS_VECTORIZED = {"compiler_flags": ["-O3", "-march=native", "-ffp-contract=off"], "linker_flags": ["-lm"]}
VECTORIZE_FROM = 4                # variables
_COPIES = itertools.count()
_BUILT: dict[str, Path] = {}      # the key's texts -> the library this process built or loaded


def compiled_osqp(P_sparsity, A_sparsity, n: int, m: int, offsets: dict, settings: dict,
                  values: np.ndarray) -> CompiledOSQP:
    """A :class:`CompiledOSQP` for a problem of ``n`` variables, ``m`` constraints, P (upper
    triangle) and A of the given CasADi sparsities, OSQP ``settings``, reading its data from
    ``values`` (ParametricQP's buffer: Px, Hx, q, Ax, l, u at ``offsets``). Raises where the
    library cannot be built or loaded."""
    import osqp
    P_col, P_row = (np.asarray(v, dtype=np.int64) for v in P_sparsity.get_ccs())
    A_col, A_row = (np.asarray(v, dtype=np.int64) for v in A_sparsity.get_ccs())
    flags = _FLAGS_VECTORIZED if n >= VECTORIZE_FROM else _FLAGS
    key = [osqp.__version__, _GLUE.read_text(), json.dumps(settings, sort_keys=True), json.dumps(flags),
           f"{n} {m}", *(a.tobytes().hex() for a in (P_col, P_row, A_col, A_row))]

    def build(where: Path, stem: str) -> Path:
        import scipy.sparse as sparse
        source = where / stem
        diagonal = (P_row == np.repeat(np.arange(n), np.diff(P_col))).astype(float)
        P = sparse.csc_matrix((diagonal, P_row, P_col), shape=(n, n))
        A = sparse.csc_matrix((np.ones(len(A_row)), A_row, A_col), shape=(m, n))
        solver = osqp.OSQP()
        solver.setup(P, np.zeros(n), A, -np.ones(m), np.ones(m), **settings)
        solver.codegen(str(source), parameters="matrices", prefix="sq_", force_rewrite=True)
        rho = float(solver.settings.rho)
        (source / "softctl_problem.h").write_text("\n".join([
            "#define SQ_SOLVER sq_solver",
            f"#define SQ_N {n}", f"#define SQ_M {m}", f"#define SQ_NP {len(P_row)}", f"#define SQ_NA {len(A_row)}",
            *(f"#define SQ_OFF_{k.upper()} {offsets[k]}" for k in ("px", "q", "ax", "l", "u")),
            f"#define SQ_RHO {rho!r}",
            f"static const int sq_A_p[{n + 1}] = {{{', '.join(map(str, A_col))}}};",
            f"static const int sq_A_i[{max(len(A_row), 1)}] = {{{', '.join(map(str, A_row)) or '0'}}};", ""]))
        glue = source / _GLUE.name
        shutil.copyfile(_GLUE, glue)
        sources = [*sorted((source / "src").glob("*.c")), source / "sq_workspace.c", glue]
        return compile_library(sources, where / (stem + ".so"), flags,
                               include=(source, source / "inc" / "public", source / "inc" / "private"))

    memo = "\0".join(key)
    if memo not in _BUILT:              # built by this process already (with the cache off, too)
        start = time.perf_counter()
        try:
            _BUILT[memo] = kept_library("osqp_step", key, build, _check_loads)
        finally:                        # a fit's compiling is reported apart (compile_ms)
            count_compile_seconds(time.perf_counter() - start)
    return CompiledOSQP(_BUILT[memo], values, n)


def _copy(path: Path) -> Path:
    """A copy of the library ``path`` in this process's folder (its own static data once loaded)."""
    target = Path(folder()) / f"osqp_step-{os.getpid()}-{next(_COPIES)}.so"
    shutil.copyfile(path, target)
    return target


def _check_loads(path: Path) -> Path:
    """``path``, once a copy of it loaded (raises OSError where it does not)."""
    CompiledOSQP(path, np.zeros(1), 0).close()
    return path


class CompiledOSQP:
    """A problem's library, loaded from a copy of its own, bound to the data buffer ``values``.

    ``solve()`` returns 0 after a solve, whatever its status, and nonzero where OSQP refused
    an update (``error``); then ``x``, ``status_val``, ``run_time`` (s), ``iterations``,
    ``x_max`` and ``smallest`` (the constraint check: ``|x|_inf`` and the smallest margin) are
    the last solve's, in :attr:`out` in that order. :meth:`reset` unloads the copy and loads it
    again: its solver is then as generated (a new setup's state, to the bit), and the next
    solve sends all the data and starts cold."""

    def __init__(self, library: Path, values: np.ndarray, n: int):
        self._library = library
        self._path = _copy(library)
        self._owner = os.getpid()               # the process that made the copy removes it
        self.n = n
        self.out = np.zeros(n + 6)
        self._values = values                   # held: C reads it
        self._names: dict[int, str] = {}
        self._lib: Any = None
        self._closer: weakref.finalize | None = None
        self._load()

    def _load(self) -> None:
        lib = self._lib = ctypes.CDLL(str(self._path))
        lib.softctl_status.restype = ctypes.c_char_p
        lib.softctl_bind(self._values.ctypes.data_as(ctypes.c_void_p), self.out.ctypes.data_as(ctypes.c_void_p))
        self.solve = lib.softctl_solve
        if self._closer is not None:          # the old handle is closed already
            self._closer.detach()
        self._closer = weakref.finalize(self, _unload, lib, self._path, self._owner)

    def reset(self) -> None:
        """The solver as generated (its static data reloaded), x = y = 0, all data sent next.
        In a forked child, from a copy of the child's own: the parent removes its copy when it is
        done with it. Where neither can be done (no ``dlclose``; no library file left to copy),
        a cold start of the solver as it is (the same solution to OSQP's tolerance, not to the
        bit)."""
        copy: Path | None = self._path
        if _dlclose is not None and os.getpid() != self._owner:        # a forked child
            source = next((p for p in (self._library, self._path) if p.is_file()), None)
            copy = None if source is None else _copy(source)
        if _dlclose is None or copy is None:
            self._lib.softctl_reset()
            return
        _dlclose(self._lib._handle)
        self._path, self._owner = copy, os.getpid()
        self._load()

    def close(self) -> None:
        """Unload the library and remove its copy (also done when this object is collected)."""
        if self._closer is not None:
            self._closer()

    def status(self, value: int) -> str:
        """OSQP's status string for ``value`` (read from the solver once per value)."""
        name = self._names.get(value)
        if name is None:
            name = self._names[value] = self._lib.softctl_status().decode()
        return name


_dlclose: Any = getattr(_ctypes, "dlclose", None)     # POSIX; elsewhere a reset is a cold start


def _unload(lib, path: Path, owner: int) -> None:
    if _dlclose is not None:
        _dlclose(lib._handle)
    if os.getpid() == owner:                    # not a forked child's: the parent may still use it
        path.unlink(missing_ok=True)
