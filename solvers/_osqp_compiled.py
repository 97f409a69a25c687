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
  sends the real data, and the first after a reset starts cold (``x = y = 0``, ``rho`` as set
  up, matrices sent), as a new setup of the Python path does. The library is kept in softctl's
  cache folder (:func:`softctl._jit.kept_library`): a later process, or a controller with other
  weights but the same sparsity, loads it.
- **One copy per solver**: the generated solver's workspace is static C data, so each
  :class:`CompiledOSQP` loads its own copy of the library (a file copy into this process's
  :func:`softctl._jit.folder`); a copy whose owner was collected is reused by the next.
- Where no C compiler works, :func:`compiled_osqp` returns None, and ``ParametricQP`` keeps the
  Python path with a warning.
"""

from __future__ import annotations

import ctypes
import itertools
import json
import shutil
import weakref
from pathlib import Path

import numpy as np

from .._jit import compile_library, folder, kept_library

__all__ = ["CompiledOSQP", "compiled_osqp"]

_GLUE = Path(__file__).with_name("_osqp_step.c")
_FLAGS = {"compiler_flags": ["-O2"], "linker_flags": ["-lm"]}   # IEEE arithmetic: the check's NaN tests
_FREE: dict[str, list] = {}       # a kept library's path -> loaded copies no solver holds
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
    key = [osqp.__version__, _GLUE.read_text(), json.dumps(settings, sort_keys=True), json.dumps(_FLAGS),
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
        sources = [*sorted((source / "src").glob("*.c")), source / "sq_workspace.c", _GLUE]
        glue = source / _GLUE.name
        shutil.copyfile(_GLUE, glue)
        sources[-1] = glue
        return compile_library(sources, where / (stem + ".so"), _FLAGS,
                               include=(source, source / "inc" / "public", source / "inc" / "private"))

    memo = "\0".join(key)
    if memo in _BUILT:                  # built by this process already (with the cache off, too)
        return CompiledOSQP(_BUILT[memo], _load(_BUILT[memo])[1], values, n)
    library, loaded = kept_library("osqp_step", key, build, _load)
    _BUILT[memo] = library
    return CompiledOSQP(library, loaded, values, n)


def _load(path: Path):
    """``(path, a loaded copy of it no solver holds)``; raises OSError where it does not load."""
    free = _FREE.setdefault(str(path), [])
    return path, (free.pop() if free else ctypes.CDLL(str(_copy(path))))


def _copy(path: Path) -> Path:
    target = Path(folder()) / f"{path.stem}-{next(_COPIES)}.so"
    shutil.copyfile(path, target)
    return target


class CompiledOSQP:
    """One loaded copy of a problem's library, bound to the data buffer ``values``.

    ``solve()`` returns 0 after a solve, whatever its status, and nonzero where OSQP refused
    an update (``error``); then ``x``, ``status_val``, ``run_time`` (s), ``x_max`` and
    ``smallest`` (the constraint check: ``|x|_inf`` and the smallest margin) are the last
    solve's, read from :attr:`out`."""

    def __init__(self, library: Path, loaded, values: np.ndarray, n: int):
        self._lib = loaded
        self._lib.softctl_status.restype = ctypes.c_char_p
        self.n = n
        self.out = np.zeros(n + 6)
        self._values = values                     # held: C reads it
        self._lib.softctl_bind(values.ctypes.data_as(ctypes.c_void_p), self.out.ctypes.data_as(ctypes.c_void_p))
        self.solve = self._lib.softctl_solve
        self.reset = self._lib.softctl_reset
        self._names: dict[int, str] = {}
        weakref.finalize(self, _FREE[str(library)].append, loaded)

    def status(self, value: int) -> str:
        """OSQP's status string for ``value`` (read from the solver once per value)."""
        name = self._names.get(value)
        if name is None:
            name = self._names[value] = self._lib.softctl_status().decode()
        return name
