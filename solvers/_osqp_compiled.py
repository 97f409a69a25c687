"""OSQP's generated C for one :class:`softctl.solvers.ParametricQP`, a solve in one call.

The Python path (:meth:`ParametricQP._solve_osqp`) calls OSQP's extension four to six times
a solve (update the vectors, the matrices when they changed, solve, read the status, the
time and ``x``) and checks the answer in a CasADi function: about 10 us of a 19 us solve
at the Jacobian controller's size, on the 2-core machine this was written on, is calls and
conversions. Here OSQP's own code generation (``osqp.OSQP.codegen``, embedded mode 2: vectors
and matrices can be updated) writes the solver for the problem's sparsity, and
``_osqp_step.c`` beside this module does the rest of a solve in C: the problem's data at
``theta`` (its CasADi data function, generated as C: :func:`data_library`), the test of the
common case that ``ParametricQP._refusal`` makes first (every number finite and within
``max_magnitude``, no lower bound above its upper), the bounds to OSQP's infinity, the vectors,
the matrices when their bytes changed, the solve, and the check of ``x`` against the
constraints (the same numbers as ``ParametricQP``'s ``qp_check``). Python makes one ``ctypes``
call and reads one buffer; where the data is not the common case, or the solve not a success,
``ParametricQP``'s Python takes over from the data C evaluated. Measured on a 2-core VM, that
made the Jacobian's whole step 16.0 -> 13.5 us and 2-D MPC's 49.7 -> 45.3 us (the Python around
the C call: data function, refusal test, reading the answer).

- **Two libraries.** The data function is one of its own (:func:`data_library`; 0.08, 0.14 and
  0.40 s to build here for the Jacobian's, 1-D MPC's and 2-D MPC's, of 54, 456 and 2220
  instructions), one per problem's expressions: a controller's weights and gains are constants
  in them. The solver is built once per sparsity and settings (~2 s), and serves every problem of
  that sparsity: C calls the data function by its address.
- **The solver built once per sparsity and settings**: it is generated from placeholder values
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
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from .._jit import _HIDDEN, compile_library, count_compile_seconds, folder, kept_library

__all__ = ["Buffers", "CompiledOSQP", "DataFunction", "compiled_osqp", "data_library"]

_GLUE = Path(__file__).with_name("_osqp_step.c")
# IEEE arithmetic (no -ffast-math: the check's NaN tests), and no contraction into FMAs, which
# -march=native would allow: the solver's numbers are then the Python wheel's to the bit
# (tests/test_qp_compiled.py). OSQP's vector loops run over n and m; vectorized (-O3 with the
# CPU's vector instructions) they cost more in set-up than they save on the smallest problems
# and save 16 % on larger ones: measured on a 2-core VM, the solver's own clock per step was
# 5.9 -> 6.6 us for the 1-D Jacobian's QP (n = 1), 10.9 -> 10.6 for 1-D MPC (n = 5) and
# 29.3 -> 24.6 for 2-D MPC (n = 10).
# Hidden visibility (softctl._jit._HIDDEN) lets the compiler inline the data function's helpers and
# OSQP's own small functions; what Python calls is marked exported in _osqp_step.c.
_FLAGS = {"compiler_flags": ["-O2", *_HIDDEN], "linker_flags": ["-lm"]}
_FLAGS_VECTORIZED = {"compiler_flags": ["-O3", "-march=native", "-ffp-contract=off", *_HIDDEN],
                     "linker_flags": ["-lm"]}
VECTORIZE_FROM = 4                # variables
_COPIES = itertools.count()
_BUILT: dict[str, Path] = {}      # the key's texts -> the library this process built or loaded


class Buffers(NamedTuple):
    """What a :class:`CompiledOSQP` reads and writes of its ParametricQP: the data ``values``
    (Px, Hx, q, Ax, l, u), ``theta`` (read), ``stats`` (the data function's three summary numbers)
    and ``max_magnitude``, the largest |value| of the common case."""

    values: np.ndarray
    theta: np.ndarray
    stats: np.ndarray
    max_magnitude: float


def compiled_osqp(data: ca.Function, P_sparsity, A_sparsity, n: int, m: int, offsets: dict,
                  settings: dict, buffers: Buffers) -> CompiledOSQP:
    """A :class:`CompiledOSQP` for a problem of ``n`` variables, ``m`` constraints, P (upper
    triangle) and A of the given CasADi sparsities, OSQP ``settings``, and the data function
    ``data`` (theta -> the values Px, Hx, q, Ax, l, u at ``offsets``, and their three summary
    numbers: ParametricQP's ``qp_data``), bound to ``buffers``. Raises where the library cannot
    be built or loaded."""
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
    return CompiledOSQP(_BUILT[memo], buffers, n, data_library(data))


_DATA_FLAGS = {"compiler_flags": ["-O2", *_HIDDEN], "linker_flags": []}   # IEEE: NaN tests
_DATA: dict[str, DataFunction] = {}       # the function's serialisation -> its library, loaded


class DataFunction(NamedTuple):
    """A CasADi function's generated C, loaded: the library (held), the function's address,
    and its work sizes (``sz_arg``, ``sz_res``, ``sz_iw``, ``sz_w``)."""

    library: Any
    address: int
    sizes: tuple[int, int, int, int]


def data_library(data: ca.Function) -> DataFunction:
    """``data`` as C (CasADi's ``CodeGenerator``, plain -O2 with hidden helpers), a library
    kept in softctl's cache (:func:`softctl._jit.kept_library`) under its serialisation, loaded
    once per process: the same arithmetic as ``ParametricQP``'s JIT-compiled data function."""
    text = data.serialize()
    if text not in _DATA:
        start = time.perf_counter()

        def build(where: Path, stem: str) -> Path:
            generator = ca.CodeGenerator(stem + ".c", {"with_header": False, "casadi_int": "long long int"})
            theta = ca.SX.sym("theta", data.sparsity_in(0))
            generator.add(ca.Function("softctl_data", [theta], data.call([theta])))
            generator.generate(str(where) + os.sep)
            return compile_library([where / (stem + ".c")], where / (stem + ".so"), _DATA_FLAGS)

        try:
            library = kept_library("qp_data", [ca.__version__, json.dumps(_DATA_FLAGS), text], build,
                                   lambda path: ctypes.CDLL(str(path)))
        finally:                        # reported apart from a fit's time, as the solver's build
            count_compile_seconds(time.perf_counter() - start)
        address = ctypes.cast(library.softctl_data, ctypes.c_void_p).value or 0     # (no symbol is at 0)
        _DATA[text] = DataFunction(library, address, (data.sz_arg(), data.sz_res(), data.sz_iw(), data.sz_w()))
    return _DATA[text]


def _data_arrays(data: DataFunction, buffers: Buffers) -> tuple[np.ndarray, ...]:
    """The data function's argument and result pointers (theta; values, stats; the rest NULL) and
    its integer and real work arrays, for C."""
    sz_arg, sz_res, sz_iw, sz_w = data.sizes
    arg, res = np.zeros(max(sz_arg, 1), dtype=np.uintp), np.zeros(max(sz_res, 2), dtype=np.uintp)
    arg[0] = buffers.theta.ctypes.data
    res[0], res[1] = buffers.values.ctypes.data, buffers.stats.ctypes.data
    return arg, res, np.zeros(max(sz_iw, 1), dtype=np.int64), np.zeros(max(sz_w, 1))


def _copy(path: Path) -> Path:
    """A copy of the library ``path`` in this process's folder (its own static data once loaded)."""
    target = Path(folder()) / f"osqp_step-{os.getpid()}-{next(_COPIES)}.so"
    shutil.copyfile(path, target)
    return target


def _check_loads(path: Path) -> Path:
    """``path``, once a copy of it loaded (raises OSError where it does not)."""
    CompiledOSQP(path, Buffers(np.zeros(1), np.zeros(1), np.zeros(3), 1.0), 0, None).close()
    return path


class CompiledOSQP:
    """A problem's library, loaded from a copy of its own, bound to its ParametricQP's
    :class:`Buffers`.

    ``solve()`` solves the data in ``values``: it returns 0 after a solve, whatever its status,
    and nonzero where OSQP refused an update (``error``); then ``x``, ``status_val``,
    ``run_time`` (s), ``iterations``, ``x_max`` and ``smallest`` (the constraint check:
    ``|x|_inf`` and the smallest margin) are the last solve's, in :attr:`out` in that order.
    ``solve_theta()`` first evaluates the data at ``theta`` into ``values`` and ``stats``, and
    returns 2 without solving where they are not the common case (ParametricQP's
    ``_refusal`` decides then); otherwise it solves as ``solve()``, and ``out``'s last entry,
    ``fast``, is 1 where the solve is a success (a solved status, ``x`` finite and within the
    constraints' tolerance), else 0. :meth:`reset` unloads the copy and loads it
    again: its solver is then as generated (a new setup's state, to the bit), and the next
    solve sends all the data and starts cold."""

    def __init__(self, library: Path, buffers: Buffers, n: int, data: DataFunction | None):
        self._library = library
        self._path = _copy(library)
        self._owner = os.getpid()               # the process that made the copy removes it
        self.n = n
        self.out = np.zeros(n + 7)
        self.x = self.out[:n]                   # the last solve's x, a view of out
        self._buffers = buffers                 # held: C reads and writes them
        self._data = data
        self._data_arrays = None if data is None else _data_arrays(data, buffers)   # held, as well
        self._names: dict[int, str] = {}
        self._lib: Any = None
        self._closer: weakref.finalize | None = None
        self._load()

    def _load(self) -> None:
        lib = self._lib = ctypes.CDLL(str(self._path))
        lib.softctl_status.restype = ctypes.c_char_p
        values, _, stats, limit = self._buffers
        pointer = ctypes.c_void_p
        arrays = [None] * 4 if self._data_arrays is None else [pointer(a.ctypes.data) for a in self._data_arrays]
        lib.softctl_bind(pointer(values.ctypes.data), pointer(self.out.ctypes.data), pointer(stats.ctypes.data),
                         ctypes.c_double(limit), pointer(None if self._data is None else self._data.address),
                         *arrays)
        self.solve, self.solve_theta = lib.softctl_solve, lib.softctl_solve_theta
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
