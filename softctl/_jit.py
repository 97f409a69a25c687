"""CasADi functions compiled to C through the system's C compiler, with a fallback: where no
compiler works, the function stays in CasADi's virtual machine and a warning says so.
:func:`jit` (CasADi's code generator, then the compiler, the library kept: below) serves the
RNN's control step (:mod:`softctl.controllers.rnn`), the QP layer's data
(:mod:`softctl.solvers.qp`) and the LM window step (:mod:`softctl.solvers.online_regression`);
:func:`options` (CasADi's own JIT, the ``shell`` compiler, per process) the plants' steps
(:mod:`softctl.models.plant`, :mod:`softctl.models.calibration`), whose derivatives CasADi
compiles as IPOPT asks for them.

**Compiled libraries are kept** (:func:`jit`): each compiled function's shared library goes to
``c/`` in softctl's cache folder (:func:`softctl.cache.cache_dir`), named by the SHA-256 of
the function's serialisation, the compiler flags, the compiler's path and version, CasADi's
version and the CPU (its model and instruction-set flags: ``-march=native`` code runs only
where it was built). A later process loads the library instead of compiling: the RNN's
control step took about 3.5 s of compiling per process on a 2-core machine, and loading it
takes milliseconds. With the cache off (``SOFTCTL_NO_CACHE=1``) each process compiles its own
into the folder below. A library that cannot be loaded is compiled again.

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
import hashlib
import json
import os
import platform
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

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
    """``f`` compiled to C (compiled now, not on its first call, or loaded from the cache:
    :func:`_library`) with the first of ``flag_sets`` that works (each a dict of the shell compiler's ``compiler_flags`` and
    ``linker_flags``), or ``f`` itself where none does, with a ``RuntimeWarning`` naming
    ``what``, what happens ``instead`` and the error. The compiled function has ``f``'s inputs
    and outputs and a name ending in ``_c``."""
    error = ""
    for flags in flag_sets:
        start = time.perf_counter()
        try:
            jitted = _library(f, flags)
            jitted(*[ca.DM.zeros(f.sparsity_in(i)) for i in range(f.n_in())])    # loaded and callable
            return jitted
        except Exception as exc:       # no C compiler, it failed, or the library would not load
            error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        finally:
            _SECONDS[0] += time.perf_counter() - start
    warnings.warn(f"{what} {instead}: compiling it failed ({error})",
                  RuntimeWarning, stacklevel=stacklevel)
    return f


def _library(f: ca.Function, flags: dict) -> ca.Function:
    """``f`` compiled with ``flags`` as a shared library and loaded (``casadi.external``): from
    the cache folder's ``c/`` when it holds it (the module docstring's key), else generated
    (CasADi's ``CodeGenerator``), compiled in :func:`folder` and, with the cache on, kept there
    (written under a temporary name, then renamed: a process that reads it meets a whole file or
    none). Raises if the compiler fails or is missing."""
    from softctl.cache import cache_dir
    name = f.name() + "_c"
    compiler = _compiler()
    key = hashlib.sha256("\0".join([ca.__version__, compiler, _compiler_version(compiler), _cpu(),
                                     json.dumps(flags, sort_keys=True), f.serialize()]).encode()).hexdigest()
    root = cache_dir()
    kept = None if root is None else root / "c" / f"{name}-{key[:40]}.so"
    if kept is not None and kept.is_file():
        try:
            return ca.external(name, str(kept))
        except RuntimeError:             # truncated or foreign: compile it again
            kept.unlink(missing_ok=True)
    where = folder()
    stem = f"{name}_{key[:16]}"
    symbol = ca.MX.sym if f.is_a("MXFunction") else ca.SX.sym
    args = [symbol(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    generator = ca.CodeGenerator(stem + ".c", {"with_header": False})
    generator.add(ca.Function(name, args, f.call(args), f.name_in(), f.name_out()))
    generator.generate(where)
    source, objects, built = (Path(where) / (stem + suffix) for suffix in (".c", ".o", ".so"))
    # compiled, then linked, in two steps (as CasADi's shell compiler does): linked with
    # -ffast-math, gcc would add crtfastmath.o, whose loading turns subnormal numbers off in the
    # whole process
    for command in ([compiler, "-c", "-fPIC", *flags.get("compiler_flags", []), str(source), "-o", str(objects)],
                    [compiler, "-shared", str(objects), "-o", str(built), *flags.get("linker_flags", [])]):
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"{compiler} failed: {(done.stderr.strip().splitlines() or ['no output'])[-1]}")
    if kept is None:
        return ca.external(name, str(built))
    kept.parent.mkdir(parents=True, exist_ok=True)
    partial = kept.with_name(f".{kept.name}.{os.getpid()}")
    shutil.copyfile(built, partial)
    os.replace(partial, kept)
    return ca.external(name, str(kept))


_COMPILER: dict[str, str] = {}


def _compiler() -> str:
    """The C compiler: ``$CC``, else gcc, else cc (the first on the PATH); raises if none is."""
    for candidate in (os.environ.get("CC", ""), "gcc", "cc"):
        path = shutil.which(candidate) if candidate else None
        if path:
            return path
    raise RuntimeError("no C compiler found ($CC, gcc or cc)")


def _compiler_version(compiler: str) -> str:
    """``compiler --version``'s output, once per process and compiler."""
    if compiler not in _COMPILER:
        done = subprocess.run([compiler, "--version"], capture_output=True, text=True)
        _COMPILER[compiler] = done.stdout
    return _COMPILER[compiler]


def _cpu() -> str:
    """The machine, and on Linux the CPU's model and instruction-set flags."""
    lines = [platform.machine(), platform.system()]
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith(("model name", "flags")):
                    lines.append(line.strip())
                elif not line.strip() and len(lines) > 2:
                    break                # the first CPU's block: every core is the same
    except OSError:
        pass
    return "\n".join(lines)
