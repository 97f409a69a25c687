"""Compose a plant, a controller and a task, run them, and look at the result.

    python examples/finger_adapj.py
"""

import numpy as np

import softctl
from softctl.controllers import AdapJ
from softctl.models import PseudoRigidFinger

# The plant: the paper's pseudo-rigid finger, with 0.2 mm of tracker-like noise.
plant = PseudoRigidFinger(noise_std=0.2, seed=0)

# The controller: AdapJ fitted on 100 motor-babbling samples (eq. 2.10),
# updated online by recursive least squares instead of the default LM step.
data = softctl.babble(plant, n=100, seed=0)
controller = AdapJ.fit(data, rule="rls", forgetting=0.995)
print("fitted:", {k: np.round(v, 4).tolist() for k, v in controller.matrices().items()})

# The task: a slow sine, then three holds.
task = softctl.tasks.sine(amplitude=80, period=20, duration=60) + softctl.tasks.holds([40, -60, 0], hold=20)

result = softctl.run(plant, controller, task)
print(f"MAE {result.mae:.2f} ± {result.std:.2f} mm, "
      f"median act {np.median(result.step_time) * 1e6:.1f} us over {task.steps} steps")
print("final: ", {k: np.round(v, 4).tolist() for k, v in controller.matrices().items()})

# A stiffer finger, same controller, no rebuild: AdapJ adapts online.
plant.set_params(bending_stiffness=0.8)
stiff = softctl.run(plant, controller, task)
print(f"stiffness x2: MAE {stiff.mae:.2f} mm")
