"""Every controller's closed loop on its compiled paths against its pure ones (issue 35, defect 6).

softctl compiles what it can (the plants' steps, the QPs' data and OSQP, the LM window step,
the RNN's control step, the EKF and the OCP's linearisation) and falls back to CasADi's
virtual machine or numpy where no C compiler works. Each fast path has an equivalence test
per step; this one runs whole closed loops, once as usual and once in a process whose PATH
holds no compiler (and whose cache is empty but for the trained networks, so that no kept
library stands in for the compiler). AdapJ's step, and the Jacobian's beside its QP, compile
nothing: their two paths are the fused CasADi step and the numpy one (``fused=False``), which
the second process takes. The closed
loop amplifies the last bits of a step, so the two MAEs are held to a bound, not to equality:
``BOUND``, or what one noise draw moves that controller's loop if that is more (the std over
``DRAWS`` more seeds of the compiled run, relative to their mean): the claim that the two
paths part by less than a noise draw moves the loop, as ``docs/performance.md`` makes it with
the figures measured.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

# |MAE(pure) - MAE(compiled)| / MAE(compiled), at most: docs/performance.md
BOUND = 0.03
DRAWS = 4        # more noise seeds of each compiled loop: how far one draw moves it
CONTROLLERS = ("adapj", "jacobian", "mpc", "rnn", "nmpc")
STEPS = 300
# AdapJ's and the Jacobian's steps: CasADi's virtual machine (fused, compiled nowhere) or numpy
NUMPY = {"adapj": {"fused": False}, "jacobian": {"fused": False}}

PROBE = r"""
import json, sys, warnings
import numpy as np
import softctl
from softctl.experiment import make_controller
from softctl.models import PneumaticManipulator, PseudoRigidFinger

key, names, steps, options = sys.argv[1], sys.argv[2].split(","), int(sys.argv[3]), json.loads(sys.argv[4])
plant = PseudoRigidFinger() if key == "finger" else PneumaticManipulator(preset="rig")
task = softctl.tasks.sine_steps(dt=plant.dt) if key == "finger" else softctl.tasks.spiral(dt=plant.dt)
task = softctl.tasks.Task(task.name, task.sd[: steps + 1], task.dt)
out = {}
for name in names:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        controller = make_controller(name, plant, seed=0, **options.get(name, {}))
        result = softctl.run(plant, controller, task, seed=0)
        draws = [softctl.run(plant, controller, task, seed=s).mae for s in range(1, 1 + int(sys.argv[5]))]
    fallbacks = {str(w.message).split(":")[0] for w in caught if "compiling" in str(w.message) and "failed (" in str(w.message)}
    if name in ("adapj", "jacobian") and controller._fused is None:
        fallbacks.add("the numpy step")
    spread = float(np.std(draws, ddof=1) / np.mean(draws)) if len(draws) > 1 else 0.0
    out[name] = {"mae": float(result.mae), "fallbacks": sorted(fallbacks), "draw_spread": spread}
out["plant"] = {"jit": plant.jit}     # False where no compiler is found (chosen up front, unsaid)
print(json.dumps(out))
"""


def probe(key: str, env: dict, options: dict, draws: int = 0) -> dict:
    done = subprocess.run([sys.executable, "-c", PROBE, key, ",".join(CONTROLLERS), str(STEPS), json.dumps(options),
                           str(draws)],
                          capture_output=True, text=True, env=env, timeout=1500)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("key", ["finger", "manipulator"])
def test_compiled_and_pure_closed_loops_agree(key, tmp_path):
    # compiled: in the test session's cache, where other tests may have built the libraries
    compiled_cache, pure_cache, empty = Path(os.environ["SOFTCTL_CACHE_DIR"]), tmp_path / "pure", tmp_path / "bin"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("CC", "SOFTCTL_NO_CACHE")}
    compiled = probe(key, env, {}, DRAWS)
    # the trained networks only (training does not compile): the pure run's RNN is the same one
    pure_cache.mkdir()
    for entry in compiled_cache.glob("rnn-*"):
        shutil.copy(entry, pure_cache / entry.name)
    pure = probe(key, {**env, "SOFTCTL_CACHE_DIR": str(pure_cache), "PATH": str(empty)}, NUMPY)
    lines = []
    for name in CONTROLLERS:
        c, p = compiled[name]["mae"], pure[name]["mae"]
        lines.append(f"{name}: compiled {c:.6g} mm, pure {p:.6g} mm ({(p - c) / c:+.2%}; a draw moves it "
                     f"{compiled[name]['draw_spread']:.2%}); fell back: {pure[name]['fallbacks']}")
    report = "\n".join(lines)
    print(report)
    # the plant's step: CasADi's JIT in the compiled run, interpreted in the pure one
    assert compiled["plant"]["jit"] and not pure["plant"]["jit"], (compiled["plant"], pure["plant"])
    for name in CONTROLLERS:
        assert not compiled[name]["fallbacks"], f"{name} did not compile: {compiled[name]['fallbacks']}"
        assert pure[name]["fallbacks"], f"{name}: no pure path ran\n{report}"
        c, p = compiled[name]["mae"], pure[name]["mae"]
        assert abs(p - c) <= max(BOUND, compiled[name]["draw_spread"]) * c, report
