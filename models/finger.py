"""The pseudo-rigid soft finger of the paper's simulation (Sec. 3.1).

One planar constant-curvature (CC) segment in Della Santina et al.'s augmented
formulation (the paper's [18CS]): the arc of bending angle ``q`` is matched by
a rigid RPPR chain with joints ``[q/2, L sin(q/2)/q, L sin(q/2)/q, q/2]`` --
turn by half the angle, slide along the chord in two equal halves, turn by the
other half -- whose end coincides with the arc's tip.

Reading of the paper's numbers (all SI inside the model, mm at the output):

- ``length`` L = 0.2 m.
- ``bending_stiffness`` EI = 0.4 N m^2, the flexural rigidity of the beam. A CC
  segment bent by ``q`` has curvature ``q/L`` and bending moment ``EI q / L``,
  so the joint stiffness on ``q`` is ``k = EI / L = 2 N m/rad``.
- ``damping`` d = 1 N m s per rad of ``q`` (the paper's "1 N m s").
- ``mass`` m = 0.02 kg, a point mass at the middle of the chord, i.e. between
  the two prismatic joints, as in [18CS]; its rotational inertia is neglected.
  The inertia on ``q`` is then ``B(q) = m |dp_m/dq|^2`` (about m L^2/16 =
  5e-5 kg m^2 near q = 0): tiny against the damping, so the fast mode has a
  time constant of ``B/d`` = 50 us and the slow one ``d/k`` = 0.5 s -- a stiff,
  heavily damped system, integrated by L-stable Radau collocation.
- ``gravity`` g = 0 m/s^2 by default: the finger bends in a horizontal plane.
  A non-zero g acts along -y of the base frame (the finger points along +y at
  rest; use a negative g for a hanging finger).
- ``actuation_gain`` G, N m per unit action. The two antagonistic units of
  eq. 3.1, ``a_I = max(0, a_h)``, ``a_II = max(0, -a_h)``, each press a torque
  ``G a_unit`` on ``q`` in opposite senses, ``tau = G (a_I - a_II)``. The
  default G = 3.358 N m is calibrated so that ``|a_h| = 1`` holds the tip at
  x = +-131.9 mm at steady state with gravity off (q = +-1.679 rad, 96.2 deg),
  the paper's range of ``s``.

Presets (``PRESETS``): ``"default"`` is the reading above at 10 Hz; ``"paper"``
adds a first-order actuator (``actuation_time`` 0.1 s: the torque follows
``G (a_I - a_II)`` with that lag) and runs at 5 Hz, the reading whose babbling fit
gives the paper's initial matrices (Sec. 4.1.1).

State ``x = [q (rad), qdot (rad/s)]`` (``"paper"``: ``[q, qdot, u (N m)]``); action ``a = [a_h]`` in [-1, 1];
measurement ``s = [tip x]`` in mm, ``x_tip = L (1 - cos q) / q``.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from .plant import SimulatedPlant, SymbolicModel

__all__ = ["PseudoRigidFinger", "antagonistic_units"]

LENGTH_M = 0.2
BENDING_STIFFNESS_NM2 = 0.4
DAMPING_NMS = 1.0
MASS_KG = 0.02
TIP_RANGE_MM = 131.9  # Sec. 3.1: s in [-131.9, 131.9] mm
ACTUATION_TIME_S = 0.1  # "paper" reading: the actuator's first-order time constant (PRESETS)


def _one_minus_cos_over(q):
    """(1 - cos q) / q, with its Taylor series near 0 (no 0/0 in values or derivatives)."""
    series = q / 2 - q**3 / 24 + q**5 / 720 - q**7 / 40320
    return ca.if_else(ca.fabs(q) < 1e-2, series, (1 - ca.cos(q)) / ca.if_else(q == 0, 1, q))


def _sin_over(q):
    """sin(q) / q, with its Taylor series near 0."""
    series = 1 - q**2 / 6 + q**4 / 120 - q**6 / 5040
    return ca.if_else(ca.fabs(q) < 1e-2, series, ca.sin(q) / ca.if_else(q == 0, 1, q))


def _calibrated_gain() -> float:
    """Actuation gain (N m) that holds the tip at TIP_RANGE_MM for |a_h| = 1, gravity off."""
    tip_mm = lambda q: 1000 * LENGTH_M * (1 - np.cos(q)) / q
    q_max = brentq(lambda q: tip_mm(q) - TIP_RANGE_MM, 0.1, 3.0)
    return BENDING_STIFFNESS_NM2 / LENGTH_M * q_max


def antagonistic_units() -> ca.Function:
    """Eq. 3.1 as a CasADi function: ``a_h -> [a_I, a_II]``."""
    a_h = ca.SX.sym("a_h")
    return ca.Function("units", [a_h], [ca.vertcat(ca.fmax(0, a_h), ca.fmax(0, -a_h))],
                       ["a_h"], ["a_units"])


def _finger_model(actuator: bool = False) -> SymbolicModel:
    """The finger; with ``actuator`` the torque follows the units through a first-order lag of
    ``actuation_time`` (s), an extra state ``u`` (N m)."""
    q, qdot, qddot = ca.SX.sym("q"), ca.SX.sym("qdot"), ca.SX.sym("qddot")
    a_h = ca.SX.sym("a_h")
    names = ["bending_stiffness", "damping", "mass", "actuation_gain", "gravity", "length"]
    defaults = [BENDING_STIFFNESS_NM2, DAMPING_NMS, MASS_KG, _calibrated_gain(), 0.0, LENGTH_M]
    if actuator:
        names.append("actuation_time")
        defaults.append(ACTUATION_TIME_S)
    P = [ca.SX.sym(n) for n in names]
    EI, d, m, G, g, L = P[:6]

    # The RPPR chain's mass point: the chord midpoint, at distance L sin(q/2)/q
    # from the base along the direction q/2, i.e. half the tip position.
    p_mass = ca.vertcat(L / 2 * _one_minus_cos_over(q), L / 2 * _sin_over(q))
    dp_dq = ca.jacobian(p_mass, q)
    inertia = m * ca.dot(dp_dq, dp_dq)                    # B(q)
    coriolis = 0.5 * ca.jacobian(inertia, q) * qdot**2   # C(q, qdot) qdot, 1 DOF
    gravity_torque = ca.jacobian(m * g * p_mass[1], q)   # dV/dq
    units = antagonistic_units()(a_h)
    command = G * (units[0] - units[1])                  # eq. 3.1, opposite senses
    u = ca.SX.sym("u")
    torque = u if actuator else command
    elastic = EI / L * q                                 # k = EI / L
    forces = torque - elastic - d * qdot - coriolis - gravity_torque

    tip_x_mm = 1000 * L * _one_minus_cos_over(q)
    x, ode, xdot = ca.vertcat(q, qdot), ca.vertcat(qdot, qddot), ca.vertcat(qdot, forces / inertia)
    if actuator:
        udot = (command - u) / P[6]
        x, ode, xdot = ca.vertcat(x, u), ca.vertcat(ode, udot), ca.vertcat(xdot, udot)
    units = {"q": "rad", "qdot": "rad/s", "u": "N m", "a_h": "-", "tip_x": "mm", "bending_stiffness": "N m^2",
             "damping": "N m s", "mass": "kg", "actuation_gain": "N m", "gravity": "m/s^2", "length": "m",
             "actuation_time": "s"}
    return SymbolicModel(
        x=x, a=a_h, p=ca.vertcat(*P),
        z=qddot, ode=ode, alg=inertia * qddot - forces, xdot=xdot,
        output=tip_x_mm, parameters=dict(zip(names, defaults)), x0=np.zeros(x.numel()),
        output_names=["tip_x"], units=units,
    )


# Readings of the paper's finger (issue 13). The paper's initial AdapJ matrices (Sec. 4.1.1:
# A0 = 2.89, A1 = -1.86, B0 = -0.55) are unit-free A1/A0 = -0.64 and B0 = -0.55. For a
# first-order plant A1/A0 is minus its pole per step and B0 ~ 0: "default" (10 Hz, torque
# applied at once) gives -0.82 and -0.01. A pole of 0.64 with the model's bending time
# constant d / k = 1 N m s / (0.4 N m^2 / 0.2 m) = 0.5 s is a control period of about 0.2 s,
# and a B0 of -0.55 an action whose effect spreads over two periods: an actuator that
# builds its torque over 0.1 s (the order of a pneumatic muscle's or the rig's valves'
# fill time, 0.07-0.1 s), not at once. Measured (100 "hold" babbling samples, seeds 0-7):
# "paper" gives A1/A0 and B0 in the table of tests/test_signatures.py.
PRESETS: dict[str, dict[str, Any]] = {
    "default": {"dt": 0.1, "actuator": False},
    "paper": {"dt": 0.2, "actuator": True},
}


class PseudoRigidFinger(SimulatedPlant):
    """The paper's simulated soft finger: one CC segment, two antagonistic units.

    ``s`` = tip x (mm, shape (1,)), ``a`` = ``[a_h]`` in [-1, 1]; see the module
    docstring for each parameter's reading and the numbers that follow.

    Parameters
    ----------
    preset : {"default", "paper"}
        ``"default"``: 10 Hz, the torque applied at once. ``"paper"``: 5 Hz and an
        actuator with a 0.1 s first-order lag (``PRESETS``), the reading whose babbling
        fit gives the paper's initial matrices.
    dt : float, optional
        Control period, s (the preset's if not given: 0.1 or 0.2).
    noise_std : float
        Measurement noise, mm (default 0).
    seed : int, optional
        Seeds the measurement noise.
    method : {"radau", "cvodes"}
        Integrator; see :mod:`softctl.models.plant`.
    **params
        ``bending_stiffness`` (N m^2), ``damping`` (N m s), ``mass`` (kg),
        ``actuation_gain`` (N m), ``gravity`` (m/s^2), ``length`` (m); with
        ``preset="paper"`` also ``actuation_time`` (s).
    """

    name = "finger"

    def __init__(self, *, preset: str = "default", dt: float | None = None, noise_std: float = 0.0,
                 seed: int | None = None, method: str = "radau", **params):
        if preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
        reading = PRESETS[preset]
        super().__init__(_finger_model(reading["actuator"]), dt=reading["dt"] if dt is None else dt,
                         noise_std=noise_std, seed=seed, method=method, **params)
        self.preset = preset
