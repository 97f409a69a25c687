"""The cache fuzz of issue 35: every kind of kept file, damaged every way, costs the run nothing
but time, and the run heals it.

The kinds (``softctl.cache``): ``c/*.so`` (here the RNN's control step: every library in ``c/``
is kept by the same ``softctl._jit.kept_library``), ``c/objects/*.o`` (the plant's step),
``xla/*`` (the JAX trainer's programs) and the trained networks (``rnn-*.npz`` / ``.json``). The damages: truncated, garbage, empty, the
wrong type (a folder where a file was), a read-only folder, the kind's folder being a file, and
the cache folder itself being one. One RNN on the finger (300 samples, 3 epochs: a poor network, but
the same one every time) keeps files of each kind; the clean run gives the MAEs every other run must give again. Each case damages every kind
at once (one process per case, 7 runs, where one per kind and case would be 28), then:

- the next run exits 0 with the clean run's MAEs, no traceback and no signal;
- each damaged entry is whole after it (its checksum matches, the network loads, XLA's entry
  decompresses), or, where a folder could not be written, the run said so: for each kind when
  its folder is a file, and for ``c/`` and the networks when it is read-only (``c/objects``'
  writer runs as the compiler and cannot warn, and JAX's cache writes are JAX's own).

Against the code before it (2026-12-22): XLA's damaged entries were never replaced (JAX's cache
keeps what is there), a folder in an entry's place was never replaced, and a file in place of
``c/objects`` or ``xla`` went unsaid.
"""

import hashlib
import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

PROBE = r"""
import json, warnings
import softctl
from softctl.experiment import make_controller
from softctl.models import PseudoRigidFinger

warnings.simplefilter("always")
plant = PseudoRigidFinger(noise_std=0.2, seed=0)
task = softctl.tasks.sine_steps(dt=plant.dt)
task = softctl.tasks.Task(task.name, task.sd[:101], task.dt)
controller = make_controller("rnn", plant, seed=0, n_samples=300, max_epochs=3)
print(json.dumps({"rnn": softctl.run(plant, controller, task, seed=0).mae}))
"""

# one process runs every case: the clean cache is filled once, not once per process
pytestmark = pytest.mark.same_process("cache fuzz")

DAMAGES = ["truncate", "garbage", "empty", "wrong type", "read-only folder", "folder is a file",
           "cache is a file"]


def run_probe(cache: Path, *, as_nobody: bool = False) -> subprocess.CompletedProcess:
    env = {**os.environ, "SOFTCTL_CACHE_DIR": str(cache)}
    env.pop("SOFTCTL_NO_CACHE", None)
    prefix = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"] if as_nobody else []
    return subprocess.run([*prefix, sys.executable, "-c", PROBE], capture_output=True, text=True,
                          env={**env, "HOME": str(cache.parent)} if as_nobody else env, timeout=900)


def kinds(cache: Path) -> dict[str, tuple[Path, list[Path]]]:
    """Each kind's folder and its entries (the files a damage hits)."""
    return {
        "c/*.so": (cache / "c", sorted((cache / "c").glob("*.so"))),
        "c/objects/*.o": (cache / "c" / "objects", sorted((cache / "c" / "objects").glob("*.o"))),
        "xla/*": (cache / "xla", sorted(p for p in (cache / "xla").iterdir() if p.is_file())),
        "networks": (cache, sorted(cache.glob("rnn-*.npz")) + sorted(cache.glob("rnn-*.json"))),
    }


def damage(path: Path, how: str) -> None:
    size = path.stat().st_size
    if how == "truncate":
        with open(path, "r+b") as f:
            f.truncate(size // 2)
    elif how == "garbage":
        path.write_bytes(bytes(np.random.default_rng(size).integers(0, 256, max(size, 16), dtype=np.uint8)))
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "wrong type":
        path.unlink()
        path.mkdir()
        (path / "inside").write_text("a folder where a file was")


def sound(kind: str, path: Path) -> bool:
    """The entry at ``path`` is whole again."""
    if not path.is_file() or path.stat().st_size == 0:
        return False
    if kind in ("c/*.so", "c/objects/*.o"):
        checksum = path.with_name(path.name + ".sha256")
        return checksum.is_file() and checksum.read_text().strip() == hashlib.sha256(path.read_bytes()).hexdigest()
    if kind == "networks" and path.suffix == ".npz":
        with np.load(path) as weights:
            return len(weights.files) > 0
    if kind == "networks":
        return isinstance(json.loads(path.read_text()), dict)
    from jax._src.compilation_cache import decompress_executable  # XLA's: JAX's own reading
    return len(decompress_executable(path.read_bytes())) > 8


@pytest.fixture(scope="module")
def clean():
    """A cache that one clean run filled, a copy of it, and that run's MAEs. Every case damages
    the cache at the same path (JAX keys XLA's entries by the cache folder too: a copy elsewhere
    would never read them), in a folder that user nobody can reach (the read-only case runs as
    nobody: root writes through a read-only folder, and CI runs as root)."""
    root = Path(tempfile.mkdtemp(prefix="softctl-cache-fuzz-"))
    root.chmod(0o755)
    cache, copy = root / "cache", root / "clean"
    try:
        done = run_probe(cache)
        assert done.returncode == 0, done.stderr[-3000:]
        for kind, (_, entries) in kinds(cache).items():
            assert entries, f"the clean run kept no {kind}: the probe no longer covers that kind"
        shutil.copytree(cache, copy)
        yield cache, copy, json.loads(done.stdout.strip().splitlines()[-1])
    finally:
        for path in [root, *root.rglob("*")]:
            if path.is_dir() and not path.is_symlink():
                path.chmod(0o755)
        shutil.rmtree(root, ignore_errors=True)


@pytest.mark.parametrize("how", DAMAGES)
def test_a_damaged_cache_costs_the_next_run_nothing_but_time_and_is_healed(clean, how):
    cache, copy, expected = clean
    shutil.rmtree(cache, ignore_errors=True)
    shutil.copytree(copy, cache)
    damaged: dict[str, list[Path]] = {}
    as_nobody = how == "read-only folder" and os.geteuid() == 0
    if as_nobody and shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv (util-linux) to drop to user nobody")
    try:
        for kind, (folder, entries) in kinds(cache).items():
            if how == "folder is a file":
                # c/objects and xla/ (c/ as a file would take c/objects with it: the next case);
                # the network removed, so that the run trains and meets xla/
                if kind in ("c/objects/*.o", "xla/*"):
                    shutil.rmtree(folder)
                    folder.write_text("a file where softctl's folder was")
                elif kind == "networks":
                    for entry in entries:
                        entry.unlink()
            elif how == "cache is a file":      # below, for every kind at once
                pass
            elif how == "read-only folder":     # nothing kept, and nowhere to keep it
                for entry in entries:
                    entry.unlink()
            else:
                for entry in entries:
                    damage(entry, how)
                damaged[kind] = entries
        if how == "cache is a file":        # every kind at once: the folder of them all
            shutil.rmtree(cache)
            cache.write_text("a file where softctl's cache was")
        if as_nobody:
            for path in [cache, *cache.rglob("*")]:
                os.chown(path, 65534, 65534, follow_symlinks=False)
        if how == "read-only folder":
            for folder in {folder for folder, _ in kinds(cache).values()}:
                folder.chmod(stat.S_IRUSR | stat.S_IXUSR | stat.S_IRGRP | stat.S_IXGRP | stat.S_IROTH | stat.S_IXOTH)
        done = run_probe(cache, as_nobody=as_nobody)
        report = f"{how}: rc {done.returncode}\n{done.stderr[-4000:]}"
        assert done.returncode == 0, report                 # no signal (a negative code), no error
        assert "Traceback" not in done.stderr, report
        got = json.loads(done.stdout.strip().splitlines()[-1])
        assert got == pytest.approx(expected, rel=1e-9, abs=1e-12), (got, expected, report)
        if damaged:
            broken = [f"{kind}: {entry.name}" for kind, entries in damaged.items()
                      for entry in entries if not sound(kind, entry)]
            assert not broken, f"not healed by the run after the damage: {broken}\n{report}"
        else:                                               # said, each where it can be
            said = {"folder is a file": [f"cannot hold {cache / 'c' / 'objects'}", f"cannot hold {cache / 'xla'}"],
                    "read-only folder": ["cannot keep lstm_step", "cannot keep the trained network"],
                    "cache is a file": [f"cannot hold {cache / 'c'}", "cannot keep the trained network"]}[how]
            missing = [s for s in said if s not in done.stderr]
            assert not missing, (missing, report)
    finally:
        for path in [cache, *cache.rglob("*")] if cache.is_dir() else []:
            if path.is_dir() and not path.is_symlink():
                path.chmod(0o755)
        if cache.is_file():
            cache.unlink()
