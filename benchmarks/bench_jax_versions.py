"""The RNN's training under several JAX releases, side by side in one run (issue 35).

    python benchmarks/bench_jax_versions.py                      # 0.6.2 0.7.2 0.8.3 0.9.2 and the installed
    python benchmarks/bench_jax_versions.py --versions 0.9.2 --rounds 2

Each release is installed once with ``pip install --no-deps --target DIR jax==V jaxlib==V``
(DIR under ``--where``) and put first on ``PYTHONPATH`` of a fresh process, which trains the
tuned finger RNN on 5000 babbling samples with softctl's cache off, as ``softctl run --no-cache``
does (``make_controller("rnn", ...)``). The installed JAX runs the same way without the path.
Rounds take the releases in turn, so that a slow phase of the machine falls on all of them.
Printed: the training (``fit_time_ms``), the compiling apart (XLA's epochs, the control step's
C), epochs, and the sum of |weights| (the same network to the last digits or so: the releases
round differently).
"""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

TRAIN = r"""
import json, os, time
os.environ["SOFTCTL_NO_CACHE"] = "1"
import jax
import softctl
from softctl.experiment import make_controller
from softctl.models import PseudoRigidFinger
finger = PseudoRigidFinger()
data = softctl.babble(finger, 5000, seed=0)
start = time.perf_counter()
rnn = make_controller("rnn", finger, data=data)
print(json.dumps({"jax": jax.__version__, "training": rnn.fit_time_ms / 1e3, "compile": rnn.compile_ms / 1e3,
                  "wall": time.perf_counter() - start, "epochs": rnn.report.epochs,
                  "weights": float(abs(rnn._weights).sum())}))
"""


def install(version: str, where: Path) -> Path:
    target = where / f"jax-{version}"
    if not (target / "jax").is_dir():
        print(f"installing jax {version} into {target}", file=sys.stderr)
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target),
                        f"jax=={version}", f"jaxlib=={version}"], check=True)
    return target


def train(path: Path | None) -> dict:
    env = dict(os.environ)
    if path is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(path), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    done = subprocess.run([sys.executable, "-c", TRAIN], capture_output=True, text=True, env=env, timeout=1800)
    if done.returncode != 0:
        raise RuntimeError(done.stderr[-2000:])
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--versions", nargs="+", default=["0.6.2", "0.7.2", "0.8.3", "0.9.2"],
                        help="JAX releases besides the installed one")
    parser.add_argument("--rounds", type=int, default=1, help="rounds over every release")
    parser.add_argument("--where", type=Path, default=Path("/tmp/softctl-jax-versions"),
                        help="where the releases are installed")
    args = parser.parse_args()
    paths = {version: install(version, args.where) for version in args.versions}
    paths["installed"] = None
    rows: dict[str, list[dict]] = {name: [] for name in paths}
    for k in range(args.rounds):
        for name, path in paths.items():
            print(f"round {k + 1}/{args.rounds}: {name}", file=sys.stderr)
            rows[name].append(train(path))
    print(f"{'jax':>9} {'training s':>24} {'compile s':>18} {'epochs':>7} {'sum |weights|':>16}")
    for runs in rows.values():
        training = " ".join(f"{r['training']:.1f}" for r in runs)
        compiling = " ".join(f"{r['compile']:.1f}" for r in runs)
        print(f"{runs[0]['jax']:>9} {training:>24} {compiling:>18} {runs[0]['epochs']:>7} {runs[0]['weights']:16.6f}")


if __name__ == "__main__":
    main()
