"""The object cache in front of CasADi's JIT (softctl._object_cache, softctl._jit.options): a
later process copies what an earlier one compiled, and gets the same numbers."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from softctl import _object_cache

# A compiler written here: it logs each call, then runs the real one (gcc); FAIL=1 makes it fail.
FRONT = """#!/bin/sh
echo "$@" >> "{log}"
if [ -n "$FAIL" ]; then echo "broken" >&2; exit 3; fi
exec gcc "$@"
"""


@pytest.fixture
def compiler(tmp_path):
    log = tmp_path / "calls.log"
    path = tmp_path / "cc"
    path.write_text(FRONT.format(log=log))
    path.chmod(0o755)
    return path, log


def compiles(log: Path) -> int:
    """How many compile-only calls (-c) the logging compiler saw."""
    return sum(" -c " in f" {line} " for line in log.read_text().splitlines()) if log.exists() else 0


def test_an_object_is_compiled_once_and_copied_after(tmp_path, compiler, monkeypatch):
    cc, log = compiler
    source = tmp_path / "f.c"
    source.write_text("double f(double x) { return 2 * x; }\n")
    folder = str(tmp_path / "objects")

    def build(out, *flags):
        return _object_cache.main([folder, "salt", str(cc), *flags, "-fPIC", "-c", str(source), "-o", str(out)])

    assert build(tmp_path / "a.o", "-O2") == 0 and compiles(log) == 1
    assert build(tmp_path / "b.o", "-O2") == 0 and compiles(log) == 1            # copied
    assert (tmp_path / "a.o").read_bytes() == (tmp_path / "b.o").read_bytes()
    assert build(tmp_path / "c.o", "-O1") == 0 and compiles(log) == 2            # other flags
    source.write_text("double f(double x) { return 3 * x; }\n")
    assert build(tmp_path / "d.o", "-O2") == 0 and compiles(log) == 3            # other source
    assert _object_cache.main([str(tmp_path / "objects"), "other salt", str(cc), "-O2", "-fPIC", "-c",
                               str(source), "-o", str(tmp_path / "e.o")]) == 0
    assert compiles(log) == 4                                                    # another compiler
    assert len(list(Path(folder).glob("*.o"))) == 4 and len(list(Path(folder).glob("*.o.sha256"))) == 4
    assert not [p for p in Path(folder).glob("*.o.*") if p.suffix != ".sha256"]      # no partial file left

    # a failing compiler: its status, and nothing kept
    monkeypatch.setenv("FAIL", "1")
    source.write_text("double f(double x) { return 4 * x; }\n")
    assert build(tmp_path / "f.o", "-O2") == 3 and compiles(log) == 5
    assert len(list(Path(folder).glob("*.o"))) == 4
    # a link passes through as it is
    monkeypatch.delenv("FAIL")
    assert _object_cache.main([folder, "salt", str(cc), str(tmp_path / "a.o"), "-o", str(tmp_path / "a.so"),
                               "-shared"]) == 0
    assert (tmp_path / "a.so").stat().st_size > 0 and compiles(log) == 5


@pytest.mark.parametrize("damage", ["truncated", "garbage", "checksum gone"])
def test_a_damaged_kept_object_is_compiled_again_and_replaced(tmp_path, compiler, damage):
    """Issue 35, defect 8: a corrupt c/objects/*.o was copied back on every run."""
    cc, log = compiler
    source = tmp_path / "f.c"
    source.write_text("double f(double x) { return 2 * x; }\n")
    folder = tmp_path / "objects"

    def build(out):
        return _object_cache.main([str(folder), "salt", str(cc), "-O2", "-fPIC", "-c", str(source), "-o", str(out)])

    assert build(tmp_path / "a.o") == 0 and compiles(log) == 1
    (kept,) = folder.glob("*.o")
    good = kept.read_bytes()
    if damage == "truncated":
        kept.write_bytes(good[: len(good) // 2])
    elif damage == "garbage":
        kept.write_bytes(b"\x7fELF" + b"\xff" * 40)
    else:
        kept.with_name(kept.name + ".sha256").unlink()
    assert build(tmp_path / "b.o") == 0 and compiles(log) == 2                  # compiled again
    assert (tmp_path / "b.o").read_bytes() == good and kept.read_bytes() == good  # and healed
    assert build(tmp_path / "c.o") == 0 and compiles(log) == 2                  # copied after


CHILD = """
import json, sys
import numpy as np
import casadi as ca
from softctl._jit import options
from softctl.models import PneumaticManipulator
x = ca.MX.sym("x", 3)
f = ca.Function("f", [x], [ca.sin(x) * ca.exp(x[0])], options({"compiler_flags": ["-O2"]}))
plant = PneumaticManipulator(seed=3)
plant.reset()
s = [plant.step(np.array([0.3, -0.2])).tolist() for _ in range(5)]
print(json.dumps({"f": f([0.1, 0.2, 0.3]).full().ravel().tolist(), "s": s, "jit": plant.jit}))
"""


def run_child(cc, cache, off=False):
    env = {**os.environ, "CC": str(cc), "SOFTCTL_CACHE_DIR": str(cache)}
    env.pop("SOFTCTL_NO_CACHE", None)
    if off:
        env["SOFTCTL_NO_CACHE"] = "1"
    done = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "failed" not in done.stderr, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_later_process_copies_casadis_jit_objects_and_gets_the_same_numbers(tmp_path, compiler):
    """A CasADi function and the manipulator's Radau step, JIT-compiled in one process and in
    another with the same cache: the second compiles nothing (only links), and both give the
    same numbers, bit for bit. With the cache off, each process compiles."""
    cc, log = compiler
    first = run_child(cc, tmp_path / "cache")
    assert first["jit"] and compiles(log) >= 2
    kept = sorted((tmp_path / "cache" / "c" / "objects").glob("*.o"))
    assert len(kept) == compiles(log)
    before = compiles(log)
    second = run_child(cc, tmp_path / "cache")
    assert compiles(log) == before
    assert second == first
    assert sorted((tmp_path / "cache" / "c" / "objects").glob("*.o")) == kept

    off = run_child(cc, tmp_path / "cache", off=True)
    assert compiles(log) == 2 * before
    assert off == first
