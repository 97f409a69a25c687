"""softctl._jit: compiled CasADi functions, their fallback, and where their files go."""

import os
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from softctl import _jit


def _function():
    x = ca.SX.sym("x", 3)
    return ca.Function("f", [x], [ca.sin(x) * ca.sumsqr(x)])


def test_a_compiled_function_gives_the_virtual_machines_numbers():
    f = _function()
    compiled = _jit.jit(f, ({"compiler_flags": ["-O2"]},), "a test function")
    assert compiled.name() == "f_c"
    x = np.random.default_rng(0).normal(size=3)
    assert np.abs(np.asarray(compiled(x)) - np.asarray(f(x))).max() <= 1e-14


def test_a_compiler_that_fails_leaves_the_function_interpreted_with_a_warning():
    f = _function()
    with pytest.warns(RuntimeWarning, match="a test function runs in CasADi's virtual machine"):
        same = _jit.jit(f, ({"compiler_flags": ["--no-such-flag-for-any-compiler"]},), "a test function")
    assert same is f


def test_each_process_compiles_into_its_own_folder_and_removes_it_at_exit(tmp_path):
    code = ("from softctl import _jit; import casadi as ca, os; x = ca.SX.sym('x');"
            "_jit.jit(ca.Function('g', [x], [x * x]), ({'compiler_flags': ['-O1']},), 'g');"
            "print(_jit.folder()); print(sorted(os.listdir(_jit.folder())))")
    temp = tmp_path / "tmp"
    temp.mkdir()
    env = {**os.environ, "TMPDIR": str(temp), "SOFTCTL_NO_CACHE": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    where, files = out.stdout.splitlines()
    assert where.startswith(str(temp)) and ".so'" in files and ".c'" in files    # the C and its library
    assert not os.path.exists(where)                   # removed at exit
    assert os.listdir(temp) == []                      # and nothing else left behind
    assert "WARNING" not in out.stderr


def _compile_in_a_new_process(cache, flags="-O1"):
    """(seconds compiling, g(3)) from a fresh process whose softctl cache folder is ``cache``."""
    code = ("from softctl import _jit; import casadi as ca; x = ca.SX.sym('x');"
            f"g = _jit.jit(ca.Function('g', [x], [ca.sin(x) * x]), ({{'compiler_flags': ['{flags}']}},), 'g');"
            "assert g.name() == 'g_c', g.name();"
            "print(_jit.compile_seconds(), float(g(3.0)))")
    env = {**os.environ, "SOFTCTL_CACHE_DIR": str(cache)}
    env.pop("SOFTCTL_NO_CACHE", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    seconds, value = out.stdout.split()
    return float(seconds), float(value)


def test_a_compiled_library_is_kept_and_loaded_by_the_next_process_and_rebuilt_if_broken(tmp_path):
    """The first process compiles and keeps the library in the cache's c/; the next loads it
    (the same numbers, nothing generated or compiled in its own folder); other flags are
    another library; a kept library that cannot be loaded is compiled again."""
    import math

    cache = tmp_path / "cache"
    _, first = _compile_in_a_new_process(cache)
    assert first == pytest.approx(math.sin(3.0) * 3.0, rel=0, abs=1e-15)
    kept = _libraries(cache)
    assert [p.name[:4] for p in kept] == ["g_c-"] and kept[0].suffix == ".so"
    code = ("from softctl import _jit; import casadi as ca; x = ca.SX.sym('x');"
            "g = _jit.jit(ca.Function('g', [x], [ca.sin(x) * x]), ({'compiler_flags': ['-O1']},), 'g');"
            "import os; print(g.name(), float(g(3.0)), len(os.listdir(_jit.folder())))")
    env = {**os.environ, "SOFTCTL_CACHE_DIR": str(cache)}
    env.pop("SOFTCTL_NO_CACHE", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.split() == ["g_c", repr(first), "0"], out.stderr
    _compile_in_a_new_process(cache, "-O2")
    assert len(_libraries(cache)) == 2
    kept[0].write_bytes(b"not a library")
    _, again = _compile_in_a_new_process(cache)
    assert again == first and kept[0].stat().st_size > 1000


def _libraries(cache):
    """The libraries kept in a cache folder's c/ (not the lock files beside them)."""
    return sorted(p for p in (cache / "c").iterdir() if p.suffix == ".so" and not p.name.startswith("."))


_BUILD_ONCE = r"""
import pathlib, sys, time
from softctl import _jit
log = pathlib.Path(sys.argv[1])
def build(where, stem):
    with open(log, "a") as f:
        f.write("built\n")
    time.sleep(1.0)                       # long enough for the other process to arrive
    path = where / (stem + ".so")
    path.write_text("library")
    return path
print(_jit.kept_library("shared", ["a key no other test uses"], build, lambda p: p.read_text()))
"""


def test_processes_that_need_one_library_at_once_build_it_once(tmp_path):
    """Two processes ask for the same library together: one builds it, the other waits for it
    and loads what was kept (softctl._jit.kept_library's lock)."""
    env = {**os.environ, "SOFTCTL_CACHE_DIR": str(tmp_path / "cache")}
    env.pop("SOFTCTL_NO_CACHE", None)
    log = tmp_path / "builds.log"
    both = [subprocess.Popen([sys.executable, "-c", _BUILD_ONCE, str(log)], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outputs = [p.communicate(timeout=120) for p in both]
    assert [p.returncode for p in both] == [0, 0], outputs
    assert [out.strip() for out, _ in outputs] == ["library", "library"]
    assert log.read_text() == "built\n"
    assert [p.name[:7] for p in _libraries(tmp_path / "cache")] == ["shared-"]


def test_the_helpers_of_a_compiled_library_are_not_exported():
    """CasADi's generated helpers (casadi_dot, ...) are hidden in the libraries softctl compiles,
    so that the compiler inlines them (softctl._jit._HIDDEN; the RNN's step is twice as fast so);
    what casadi.external looks up stays exported."""
    import shutil

    if shutil.which("nm") is None:
        pytest.skip("no nm here")
    x = ca.MX.sym("x", 8)
    f = _jit.jit(ca.Function("dots", [x], [ca.vertcat(ca.dot(x[:4], x[4:]), ca.dot(x, x))]),
                 ({"compiler_flags": ["-O2"]},), "a test function")
    assert f.name() == "dots_c"
    from softctl.cache import cache_dir
    library = next(p for p in (cache_dir() / "c").glob("dots_c-*.so"))
    symbols = subprocess.run(["nm", "-D", "--defined-only", str(library)], capture_output=True,
                             text=True, check=True).stdout.split()
    assert "dots_c" in symbols and "dots_c_n_in" in symbols
    assert not [name for name in symbols if name.endswith("_dot")], symbols
    assert np.asarray(f(np.arange(8.0))).ravel().tolist() == [0 * 4 + 1 * 5 + 2 * 6 + 3 * 7, 140.0]


def test_the_folders_of_ended_processes_are_removed_and_of_running_ones_kept(tmp_path):
    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                           capture_output=True, text=True, check=True).stdout.strip()
    stale = tmp_path / f"softctl-jit-{ended}-abc"
    alive = tmp_path / f"softctl-jit-{os.getppid()}-def"
    other = tmp_path / "softctl-jit-notapid-ghi"
    for path in (stale, alive, other):
        path.mkdir()
        (path / "x.so").write_bytes(b"")
    _jit._remove_stale(str(tmp_path))
    assert not stale.exists() and alive.exists() and other.exists()


def test_a_fits_compiling_is_reported_apart_from_its_fit_time():
    """MPC's fit builds its LM window step, compiled once per process and shape: the first fit
    of a new shape reports that compiling in ``compile_ms``, its fit time without it; the two
    add up to the wall time, and a second fit of the same shape compiles nothing."""
    import time

    import softctl
    from softctl.controllers import IterativeMPC
    from softctl.models import PseudoRigidFinger

    data = softctl.babble(PseudoRigidFinger(), 300, seed=1)
    before = _jit.compile_seconds()
    start = time.perf_counter()
    first = IterativeMPC.fit(data, n_samples=300, window=37)     # a window no other test uses
    wall_ms = (time.perf_counter() - start) * 1e3
    assert first.compile_ms > 20.0, first.compile_ms
    assert abs((_jit.compile_seconds() - before) * 1e3 - first.compile_ms) < 1e-6
    assert 0 < first.fit_time_ms < wall_ms - first.compile_ms + 1.0
    assert first.fit_time_ms + first.compile_ms <= wall_ms + 1e-6
    second = IterativeMPC.fit(data, n_samples=300, window=37)
    assert second.compile_ms == 0.0 and second.fit_time_ms > 0
    info = softctl.run(PseudoRigidFinger(), first, softctl.tasks.sine_steps()).summary()
    assert info["compile_ms"] == first.compile_ms and info["fit_time_ms"] == first.fit_time_ms


def test_a_bound_function_reads_and_writes_the_arrays_own_memory():
    from softctl._buffers import bind

    A, x = ca.SX.sym("A", 2, 3), ca.SX.sym("x", 3)
    f = ca.Function("f", [A, x], [A @ x, ca.sum1(x)])
    A_in, x_in = np.zeros((2, 3), order="F"), np.zeros(3)
    y, total = np.zeros(2), np.zeros(1)
    buffer, evaluate = bind(f, (A_in, x_in), (y, total))
    rng = np.random.default_rng(3)
    for _ in range(3):
        A_in[...], x_in[:] = rng.normal(size=(2, 3)), rng.normal(size=3)
        evaluate()
        assert np.allclose(y, A_in @ x_in, rtol=0, atol=1e-15) and np.isclose(total[0], x_in.sum())
    with pytest.raises(ValueError, match="contiguous float64"):
        bind(f, (A_in, np.zeros(6)[::2]), (y, total))      # a strided view: CasADi would get a copy
