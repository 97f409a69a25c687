"""Issue 35, defect 3: a damaged library in the cache's c/ must not kill every later run. Each
case runs in a process of its own (a truncated shared object kills its loader with SIGBUS)."""

import subprocess
import sys
import textwrap

import pytest

COMPILE = textwrap.dedent("""
    import casadi as ca, sys
    from softctl._jit import jit
    x = ca.SX.sym("x", 3)
    f = jit(ca.Function("kept_probe", [x], [ca.sin(x) * float(sys.argv[1])]), ({"compiler_flags": ["-O1"]},), "probe")
    assert f.class_name() == "External", f.class_name()
    print(float(f([1.0, 2.0, 3.0])[1]))
""")


def compile_in_a_process(cache, scale="2.0"):
    return subprocess.run([sys.executable, "-c", COMPILE, scale], capture_output=True, text=True, timeout=300,
                          env={**__import__("os").environ, "SOFTCTL_CACHE_DIR": str(cache)})


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty", "checksum gone"])
def test_a_damaged_kept_library_is_built_again_and_healed(tmp_path, damage):
    cache = tmp_path / "cache"
    first = compile_in_a_process(cache)
    assert first.returncode == 0, first.stderr
    (kept,) = (cache / "c").glob("kept_probe_c-*.so")
    size = kept.stat().st_size
    if damage == "truncate":
        with open(kept, "r+b") as f:
            f.truncate(size // 2)
    elif damage == "garbage":
        kept.write_bytes(b"\x7fELF" + b"\x00\xff" * (size // 2))
    elif damage == "empty":
        kept.write_bytes(b"")
    else:
        kept.with_name(kept.name + ".sha256").unlink()
    second = compile_in_a_process(cache)
    assert second.returncode == 0, (second.returncode, second.stderr)      # no SIGBUS (-7)
    assert float(second.stdout) == pytest.approx(2.0 * 0.9092974268256817)
    assert kept.stat().st_size == size                                     # healed in place
    third = compile_in_a_process(cache)
    assert third.returncode == 0 and third.stdout == second.stdout


def test_a_cache_that_cannot_be_written_costs_the_caching_only(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    done = compile_in_a_process(blocker)
    assert done.returncode == 0, done.stderr
    assert float(done.stdout) == pytest.approx(2.0 * 0.9092974268256817)
    assert "cannot hold" in done.stderr and done.stderr.count("Traceback") == 0
