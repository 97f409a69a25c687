"""Fit AdapJ, look at its poles and implied model, and the closed-loop step response.

    python examples/analysis_adapj.py
"""

import control as ct
import numpy as np

import softctl
from softctl import analysis
from softctl.controllers import AdapJ
from softctl.models import PseudoRigidFinger

plant = PseudoRigidFinger()
data = softctl.babble(plant, 1000, seed=0)
adapj = AdapJ.fit(data)                                   # eq. 2.10 on the first 100 samples
print("A0, A1, B0:", *(np.round(m, 4).tolist() for m in (adapj.A0, adapj.A1, adapj.B0)))

K = analysis.controller_system(adapj, plant.dt)           # a_t from (sd_{t+1}, s_t)
print("controller poles (eig B0):", K.poles(), "stable:", analysis.is_stable(K))

P = analysis.implied_plant(adapj, plant.dt)               # s_{t+1} = A0^-1 (a_t - A1 s_t - B0 a_{t-1})
print("implied model: poles", P.poles(), "zeros", P.zeros(), "DC gain", ct.dcgain(P), "mm")

distance, nearest = analysis.jacobian_distance(adapj)
print(f"distance from the Jacobian manifold: {distance:.4f} (nearest J = {nearest['J'].ravel()})")

arx = analysis.identify_arx(data, state_order=1, action_order=2)
print(f"ARX(1, 2) of the finger: fit {arx.fit_percent.round(2)} % on held-out data")
loop = analysis.closed_loop(adapj, arx.ss)
print("closed loop: poles", np.round(loop.poles, 4), "stable:", loop.stable)
print("step:", {k: round(v, 3) for k, v in loop.step_info.items()})
t, y = loop.step.time, loop.step.outputs.ravel()
for k in range(6):
    print(f"  t = {t[k]:.1f} s: s = {y[k]:.3f} mm per mm of step")
