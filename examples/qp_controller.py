"""Compose a new QP-based controller from softctl.solvers in a few lines.

A rate-limited AdapJ: AdapJ proposes an action (eq. 2.9); a QP keeps as
close to it as it can while moving the actuator at most `rate` per step and
paying `smooth` for each change:

    min_a |a - a_adapj|^2 + smooth |a - a_prev|^2   s.t.  -1 <= a <= 1,  |a - a_prev| <= rate

    python examples/qp_controller.py
"""

import casadi as ca
import numpy as np

import softctl
from softctl.controllers import AdapJ
from softctl.models import PseudoRigidFinger
from softctl.solvers import ParametricQP


class RateLimitedAdapJ:
    name = "adapj+qp"

    def __init__(self, adapj, rate=0.05, smooth=0.5):
        self.adapj, self.n_params = adapj, adapj.n_params
        a, proposal, a_prev = ca.SX.sym("a"), ca.SX.sym("proposal"), ca.SX.sym("a_prev")
        cost = (a - proposal) ** 2 + smooth * (a - a_prev) ** 2
        self.qp = ParametricQP(a, ca.vertcat(proposal, a_prev), cost,          # built once
                               ca.vertcat(a, a - a_prev), [-1, -rate], [1, rate])

    def reset(self, s0):
        self.adapj.reset(s0)
        self.a_prev = np.zeros(1)

    def act(self, s, sd_next):
        proposal = self.adapj.act(s, sd_next)            # AdapJ learns from s as usual
        solution = self.qp.solve(np.concatenate([proposal, self.a_prev]), fallback=self.a_prev)
        self.a_prev = np.clip(solution.x, -1, 1)
        return self.a_prev.copy()


plant = PseudoRigidFinger()
adapj = AdapJ.fit(softctl.babble(plant, 100, seed=0))
task = softctl.tasks.sine_steps()
for controller in (adapj, RateLimitedAdapJ(adapj)):
    result = softctl.run(plant, controller, task)
    print(f"{controller.name:>9}: MAE {result.mae:.3f} ± {result.std:.3f} mm, "
          f"largest |da| {np.abs(np.diff(result.a[:, 0])).max():.3f}, "
          f"median step {np.median(result.step_time) * 1e6:.0f} us")
