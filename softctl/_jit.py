"""CasADi functions compiled to C through the system's C compiler, with a fallback: where no
compiler works, the function stays in CasADi's virtual machine and a warning says so.
:func:`jit` (CasADi's code generator, then the compiler, the library kept: below) serves the
RNN's control step (:mod:`softctl.controllers.rnn`), the QP layer's data
(:mod:`softctl.solvers.qp`) and the LM window step (:mod:`softctl.solvers.online_regression`);
:func:`options` (CasADi's own JIT, the ``shell`` compiler) the plants' steps
(:mod:`softctl.models.plant`, :mod:`softctl.models.calibration`), whose derivatives CasADi
compiles as IPOPT asks for them; their objects are kept by :mod:`softctl._object_cache`.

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
import contextlib
import glob
import hashlib
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import casadi as ca

__all__ = ["NATIVE", "compile_library", "compile_seconds", "count_compile_seconds", "folder", "jit", "kept_library"]

#: The flag sets for numerical code that must keep IEEE arithmetic: optimised for this CPU, but
#: with no contraction into fused multiply-adds (which ``-march=native`` would allow), so that
#: the numbers are -O2's to the bit; -O2 alone where the compiler refuses ``-march=native``.
#: No ``-ffast-math``: a failed solve must show as NaN or infinity.
NATIVE = ({"compiler_flags": ["-O3", "-march=native", "-ffp-contract=off"]}, {"compiler_flags": ["-O2"]})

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
    the folder goes at exit, and CasADi would warn about files already gone).

    The compiler is :func:`_compiler`'s. With the cache on (and a Python to run it with), CasADi
    calls it through :mod:`softctl._object_cache`, which keeps each object in ``c/objects/`` of the cache folder
    under the SHA-256 of the compiler's path and version, the CPU, the flags and the generated
    source: a later process copies the object instead of compiling it (the calibration's step
    derivatives took 38 s of compiling per process on a 2-core machine, the manipulator's step
    1.9 s; copied, 0.1 s)."""
    where = folder()
    shell = {**flags, "verbose": False, "directory": where, "cleanup": False}
    try:
        compiler = _compiler()
    except RuntimeError:
        compiler = None                  # CasADi's default: it fails, and the caller falls back
    from softctl.cache import cache_dir
    root = cache_dir()
    if compiler is not None:
        shell["linker"] = shell["compiler"] = compiler
        if root is not None and sys.executable and _objects_folder(root / "c" / "objects"):
            front = [sys.executable, "-I", str(Path(__file__).with_name("_object_cache.py")),
                     str(root / "c" / "objects"), _salt(compiler), compiler]
            shell["compiler"] = " ".join(shlex.quote(part) for part in front)
    return {"jit": True, "compiler": "shell", "jit_cleanup": False, "jit_name": "softctl_jit",
            "jit_temp_suffix": True, "jit_options": shell}


_OBJECTS_REFUSED: set[str] = set()


def _objects_folder(objects: Path) -> bool:
    """Whether ``c/objects/`` is there or can be made. Where it cannot (a file in its place),
    CasADi compiles without the object cache, and the process says so once: the object cache's
    script, which runs as the compiler, has no way to warn."""
    try:
        objects.mkdir(parents=True, exist_ok=True)
        return True
    except OSError as exc:
        if str(objects) not in _OBJECTS_REFUSED:
            _OBJECTS_REFUSED.add(str(objects))
            warnings.warn(f"softctl's cache cannot hold {objects} ({exc.strerror or exc}): CasADi's "
                          "objects are compiled in each process", RuntimeWarning, stacklevel=4)
        return False


def _salt(compiler: str) -> str:
    """What an object compiled by ``compiler`` depends on besides its flags and source: the
    compiler's path and version and the CPU (hex)."""
    return hashlib.sha256("\0".join([compiler, _compiler_version(compiler), _cpu()]).encode()).hexdigest()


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


# Compiler flags for every library :func:`_library` builds from CasADi's generated C. The
# generated helpers (``casadi_dot``, ``casadi_copy``, ...) are external functions; in a -fPIC
# shared library each call to one goes through the PLT, and the compiler may not inline it
# (another library could interpose it). Hidden visibility lets it inline them, unrolled for
# their constant sizes: the RNN's control step went from 21.7 to 12.4 us a call with its
# ``casadi_dot`` calls inlined (softctl.controllers.rnn._lstm_function). CasADi marks what
# ``casadi.external`` looks up with ``CASADI_SYMBOL_EXPORT``, which is default visibility when
# ``GCC_HASCLASSVISIBILITY`` is defined: those stay visible.
_HIDDEN = ["-fvisibility=hidden", "-DGCC_HASCLASSVISIBILITY"]


def _library(f: ca.Function, flags: dict) -> ca.Function:
    """``f`` compiled with ``flags`` (and :data:`_HIDDEN`) as a shared library and loaded
    (``casadi.external``): the library :func:`kept_library` keeps (the module docstring's key),
    generated by CasADi's ``CodeGenerator``. Raises if the compiler fails or is missing."""
    name = f.name() + "_c"
    flags = {**flags, "compiler_flags": [*flags.get("compiler_flags", []), *_HIDDEN]}

    def build(where: Path, stem: str) -> Path:
        symbol = ca.MX.sym if f.is_a("MXFunction") else ca.SX.sym
        args = [symbol(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
        generator = ca.CodeGenerator(stem + ".c", {"with_header": False})
        generator.add(ca.Function(name, args, f.call(args), f.name_in(), f.name_out()))
        generator.generate(str(where) + os.sep)
        return compile_library([where / (stem + ".c")], where / (stem + ".so"), flags)

    return kept_library(name, [ca.__version__, json.dumps(flags, sort_keys=True), f.serialize()], build,
                        lambda path: ca.external(name, str(path)))


def kept_library(name: str, key: Sequence[str], build, load):
    """``load(path)`` of the shared library ``name`` built from ``key`` (texts naming all it is
    built from; the compiler's path and version and the CPU are added): the one in the cache
    folder's ``c/`` when it is there and loads, else ``build(where, stem)``'s (it writes and
    compiles the library in ``where``, this process's :func:`folder`, and returns its path),
    kept with the cache on (written under a temporary name, then renamed: a process that reads
    it meets a whole file or none). A kept library that does not load is built again. Processes
    that need the same library at once build it once: the others wait for the first (a lock
    file beside it, where the system has ``fcntl``) and load what it kept."""
    from softctl.cache import cache_dir
    digest = hashlib.sha256("\0".join([_salt(_compiler()), *key]).encode()).hexdigest()
    root = cache_dir()
    kept = None if root is None else root / "c" / f"{name}-{digest[:40]}.so"
    if kept is None:
        return load(build(Path(folder()), f"{name}_{digest[:16]}"))
    loaded = _load_kept(kept, load)
    if loaded is not None:
        return loaded
    try:
        kept.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:                # the cache is a file, or cannot be made
        warnings.warn(f"softctl's cache cannot hold {kept.parent} ({exc.strerror or exc}): compiling "
                      f"{kept.name} into this process's folder", RuntimeWarning, stacklevel=3)
        return load(build(Path(folder()), f"{name}_{digest[:16]}"))
    with _exclusive(kept.with_name(f".{kept.name}.lock")):
        loaded = _load_kept(kept, load)          # kept meanwhile by the process we waited for
        if loaded is not None:
            return loaded
        built = build(Path(folder()), f"{name}_{digest[:16]}")
        try:
            # the checksum first, then the library: a reader that meets the new library meets
            # its checksum too (a stale checksum beside an old library only fails the check)
            _replace(_checksum_file(kept), _sha256(built).encode())
            _replace(kept, built.read_bytes())
        except OSError as exc:            # a cache that cannot be written costs the caching only
            warnings.warn(f"softctl's cache {kept.parent} cannot keep {kept.name} ({exc.strerror or exc}): "
                          "loading it from this process's folder", RuntimeWarning, stacklevel=3)
            return load(built)
    return load(kept)


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _checksum_file(kept: Path) -> Path:
    return kept.with_name(kept.name + ".sha256")


def _replace(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all (a temporary name, then a rename)."""
    from softctl.cache import clear_way
    partial = path.with_name(f".{path.name}.{os.getpid()}")
    partial.write_bytes(data)
    clear_way(path)
    os.replace(partial, path)


def _load_kept(kept: Path, load):
    """``load(kept)``, or None if it is not there, does not match the checksum kept beside it, or
    does not load; the caller then builds it again and replaces both.

    The checksum is read before the library is loaded: a shared object cut short after its
    headers maps pages past the end of the file, and the process dies of SIGBUS when it touches
    them, which no exception can catch (issue 35)."""
    if not kept.is_file():
        return None
    try:
        if _checksum_file(kept).read_text().strip() != _sha256(kept):
            return None
        return load(kept)
    except (RuntimeError, OSError, UnicodeDecodeError):    # no checksum, foreign, unreadable
        return None


@contextlib.contextmanager
def _exclusive(path: Path):
    """Hold an exclusive lock on the file ``path`` (made if missing) while the block runs: other
    processes taking it wait. Where there is no ``fcntl`` (Windows) or the file cannot be
    opened, nothing is locked and the block runs (a library is then only built twice)."""
    try:
        import fcntl
        handle = open(path, "a")
    except (ImportError, OSError):
        yield
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX)       # released when the file is closed
        yield


def compile_library(sources: Sequence[Path], built: Path, flags: dict, include: Sequence[Path] = ()) -> Path:
    """``sources`` compiled with ``flags`` (``compiler_flags``, ``linker_flags``) into the shared
    library ``built`` (objects beside each source); raises with the compiler's last line if it
    fails. Compiled, then linked, in two steps (as CasADi's shell compiler does): linked with
    -ffast-math, gcc would add crtfastmath.o, whose loading turns subnormal numbers off in the
    whole process."""
    compiler = _compiler()
    objects = [Path(source).with_suffix(".o") for source in sources]
    commands = [[compiler, "-c", "-fPIC", *flags.get("compiler_flags", []), *(f"-I{i}" for i in include),
                 str(source), "-o", str(obj)] for source, obj in zip(sources, objects)]
    commands.append([compiler, "-shared", *map(str, objects), "-o", str(built), *flags.get("linker_flags", [])])
    for command in commands:
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"{compiler} failed: {(done.stderr.strip().splitlines() or ['no output'])[-1]}")
    return built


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
