"""Bring your own plant: one SymbolicModel gives a simulator, an EKF and an NMPC.

    python examples/nmpc_custom_model.py

A two-segment planar finger (two constant-curvature segments in series, one actuator each,
a heavily damped bending), written here, not taken from softctl.models.
"""

import casadi as ca
import numpy as np

import softctl
from softctl.controllers import NMPC
from softctl.estimators import EKF
from softctl.models import SimulatedPlant, SymbolicModel

# 1. the model: bending angles q (rad), damping d dq/dt = G a - k q - coupling, tip x (mm)
q, a = ca.SX.sym("q", 2), ca.SX.sym("a", 2)
k, d, G, L = ca.SX.sym("k"), ca.SX.sym("d"), ca.SX.sym("G"), ca.SX.sym("L")
qdot = (G * a - k * q - 0.3 * k * ca.vertcat(q[0] - q[1], q[1] - q[0])) / d
tip_x = 1000 * L * (ca.sin(q[0]) + ca.sin(q[0] + q[1]))          # two segments of length L
model = SymbolicModel(x=q, a=a, p=ca.vertcat(k, d, G, L), ode=qdot, xdot=qdot, output=tip_x,
                      parameters={"k": 2.0, "d": 1.0, "G": 1.5, "L": 0.1}, x0=np.zeros(2),
                      state_names=["q1", "q2"], action_names=["a1", "a2"], output_names=["tip_x"],
                      units={"q1": "rad", "q2": "rad", "tip_x": "mm", "k": "N m/rad", "d": "N m s/rad"})

# 2. the simulator, 3. an estimator, 4. the controller: all from the same model
plant = SimulatedPlant(model, dt=0.1, noise_std=0.2, seed=0)
ekf = EKF(plant.discrete(), Q=1e-8, R=0.2 ** 2)        # Q: rad^2 a step, R: mm^2
controller = NMPC(plant, horizon=10, r_weight=0.5, measurement_noise=0.2)

task = softctl.tasks.sine(amplitude=60, period=8, duration=16) + softctl.tasks.holds([40, -30], hold=6)
result = softctl.run(plant, controller, task, seed=0)
print(result)
print(f"step time: median {np.median(result.step_time) * 1e6:.0f} us, "
      f"QP failures {result.info['qp_failures']} of {result.info['qp_solves']}")

# the EKF alone, on the run's record: how far its estimate's output lies from the true one
x_hat = [ekf.step(None if t == 0 else result.a[t - 1], result.s[t]) for t in range(len(result.s))]
truth = SimulatedPlant(model, dt=0.1)            # the same actions on a noise-free copy
truth.reset()
clean = np.array([truth.reset()] + [truth.step(a_t) for a_t in result.a])
fitted = np.array([plant.output_function(x, plant.param_vector).full().ravel() for x in x_hat])
print(f"EKF: output error {np.sqrt(np.mean((fitted - clean) ** 2)):.3f} mm rms "
      f"against the measurements' {np.sqrt(np.mean((result.s - clean) ** 2)):.3f} mm")
