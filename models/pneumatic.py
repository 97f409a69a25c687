"""The four-chamber pneumatic soft manipulator of the paper's rig (Sec. 3.2), simulated.

Each modelling choice, with its numbers (SI inside, mm at the output):

- **Actuation, eq. 3.2.** ``a = [a_h, a_v]`` in [-1, 1]^2 opens four valves:
  ``a_I = max(0, a_h)``, ``a_II = max(0, -a_h)``, ``a_III = max(0, a_v)``,
  ``a_IV = max(0, -a_v)``, each the set-point of its chamber's normalised
  pressure (0 = vented, 1 = supply).
- **Chamber pressure.** First-order, valve-limited, asymmetric:
  ``dp_i/dt = (a_i - p_i) / tau``, ``tau`` = ``fill_time`` (0.10 s) while
  filling and ``vent_time`` (0.20 s) while venting (a smooth switch, so the
  integrator sees a smooth right-hand side).
- **Bending in two planes, with coupling.** One constant-curvature segment of
  ``length`` 90 mm (two 45 mm modules bending as one), described by its
  bending vector ``b = theta [cos phi, sin phi]`` (rad). Chambers I/II press a
  moment on ``b_x``, III/IV on ``b_y``; fabrication asymmetry leaks a
  ``coupling`` = 5 % of each pair's moment into the other plane:
  ``m = G [[1, c], [c, 1]] [p_I - p_II, p_III - p_IV]``. Inertia is
  negligible against the silicone's damping: ``damping db/dt = m + m_ext -
  restoring``.
- **Material hysteresis.** A Bouc-Wen element per plane (n = 1):
  restoring moment ``k (alpha b + (1 - alpha) z)``,
  ``dz/dt = db/dt (1 - (beta sgn(db/dt z) + gamma) |z|)``, with alpha = 0.7,
  beta = 1.5, gamma = 1.0 (|z| saturates at 0.4 rad). A slow up-and-down sweep
  of ``a_h`` traces two branches.
- **Inner spring.** ``k = silicone_stiffness + spring_stiffness (d / 0.6 mm)^4``
  for a spring of wire diameter ``d`` (``spring_wire``; a helical spring's
  rate goes as d^4): Robot 1 d = 0.6 mm (k = 0.03 + 0.015 N m/rad), Robot 2
  0.4 mm (softer, k x 0.73), Robot 3 0.8 mm (stiffer, k x 1.72). The bending
  time constant ``damping / k`` is 0.2 s for Robot 1.
- **Output.** The end position in the horizontal plane,
  ``s = L (1 - cos theta) / theta^2 b`` (mm), plus tracker-like Gaussian noise
  (``noise_std`` = 0.1 mm by default, about Vicon's). The pressure gain ``G``
  is calibrated so that ``a = (+-1, 0)`` holds Robot 1 at x = +-35.85 mm from
  rest: a workspace of about 71.69 x 71.69 mm.
- **Disturbance.** ``disturbance_x``, ``disturbance_y`` (N m) add an external
  moment on the bending; a parameter, so an experiment changes it each step
  (the "random pitch" of Sec. 4.2.3) without rebuilding anything.
- **Obstacle near chamber III.** Chamber III drives the end towards +y; with
  ``obstacle`` = 1 a one-sided compliant contact at ``obstacle_y`` (mm)
  pushes back with ``obstacle_stiffness`` (0.001 N m per mm of penetration,
  a compliant obstacle: 10 mm of penetration costs a third of the full
  pressure moment) on ``b_y`` when ``s_y`` passes 15 mm. It acts on that side only, and it can be
  switched on and off during a run (a parameter).
- **Control period.** ``dt`` (s); 8, 10 and 15 Hz change nothing else.
- **Stiction** (``stiction``, N m, 0 in both presets): Coulomb friction of the
  bending, a smooth dead zone on the net moment; a rig with a visible dead band
  can have it calibrated (:func:`softctl.models.calibrate`).
- **Presets.** The numbers above are the ``"smooth"`` reading. The default
  ``"rig"`` reading changes the valves (fill 70 ms, vent 140 ms), the damping
  (0.007 N m s/rad) and adds pressure fluctuations, each for a figure of a real
  rig's recording that the smooth model does not show (``PRESETS``).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from .plant import SimulatedPlant, SymbolicModel

__all__ = ["PneumaticManipulator", "ROBOTS", "chamber_setpoints", "chamber_levels", "action_from_levels"]

LENGTH_M = 0.09
HALF_WORKSPACE_MM = 71.69 / 2        # Sec. 3.2: about 71.69 x 71.69 mm
SILICONE_STIFFNESS = 0.03            # N m / rad
SPRING_STIFFNESS = 0.015             # N m / rad, the 0.6 mm spring
DAMPING = 0.009                      # N m s / rad: damping / k = 0.2 s for Robot 1
ALPHA, BETA, GAMMA = 0.7, 1.5, 1.0   # Bouc-Wen
ROBOTS = {1: 0.6, 2: 0.4, 3: 0.8}    # robot number -> spring wire diameter, mm
# Widths of the smooth switches (not physical parameters; narrow enough not to show at the output):
SWITCH_WIDTH = 0.02                  # fill / vent switch, normalised pressure
SIGN_WIDTH = 1e-3                    # sgn(db/dt z) of Bouc-Wen, rad^2 / s


def chamber_setpoints() -> ca.Function:
    """Eq. 3.2 as a CasADi function: ``[a_h, a_v] -> [a_I, a_II, a_III, a_IV]``."""
    a = ca.SX.sym("a", 2)
    units = ca.vertcat(ca.fmax(0, a[0]), ca.fmax(0, -a[0]), ca.fmax(0, a[1]), ca.fmax(0, -a[1]))
    return ca.Function("chambers", [a], [units], ["a"], ["a_chambers"])


def chamber_levels(a) -> np.ndarray:
    """Eq. 3.2 in numbers (the rig's hot path): ``[a_h, a_v]`` -> ``[a_I, a_II, a_III, a_IV]``."""
    return np.maximum(0.0, [a[0], -a[0], a[1], -a[1]])


def action_from_levels(levels) -> np.ndarray:
    """The inverse of eq. 3.2, ``a = [a_I - a_II, a_III - a_IV]`` clipped to [-1, 1]: exact for
    levels that eq. 3.2 made (the emulator reads commands back with it)."""
    return np.clip([levels[0] - levels[1], levels[2] - levels[3]], -1.0, 1.0)


def _g(theta2):
    """(1 - cos theta) / theta^2 as a function of theta^2, smooth through 0."""
    theta = ca.sqrt(theta2 + 1e-300)
    series = 0.5 - theta2 / 24 + theta2**2 / 720 - theta2**3 / 40320
    return ca.if_else(theta2 < 1e-4, series, (1 - ca.cos(theta)) / ca.if_else(theta2 == 0, 1, theta2))


def _dead_zone(v, width):
    """A smooth dead zone: ``v - w tanh(v / w)``: ~0 for ``|v| << w``, ``v - w sgn v`` beyond;
    the identity at ``w = 0``."""
    return v - width * ca.tanh(v / (width + 1e-12))


def _smooth_abs(v, eps=1e-3):
    return ca.sqrt(v**2 + eps**2)


def _calibrated_gain() -> float:
    """G (N m) holding Robot 1 at x = HALF_WORKSPACE_MM for a = (1, 0), from rest.

    On the virgin loading curve the Bouc-Wen state is
    z(b) = (1 - exp(-(beta + gamma) b)) / (beta + gamma).
    """
    k = SILICONE_STIFFNESS + SPRING_STIFFNESS
    tip = lambda b: 1000 * LENGTH_M * (1 - np.cos(b)) / b
    b = brentq(lambda b: tip(b) - HALF_WORKSPACE_MM, 1e-3, 2.0)
    z = (1 - np.exp(-(BETA + GAMMA) * b)) / (BETA + GAMMA)
    return k * (ALPHA * b + (1 - ALPHA) * z)


# name -> (default, unit, source). The defaults are the "smooth" reading; PRESETS change some.
PARAMETERS = {
    "length": (LENGTH_M, "m", "two 45 mm modules (Sec. 3.2)"),
    "spring_wire": (ROBOTS[1], "mm", "Robot 1's inner spring (Sec. 3.2)"),
    "silicone_stiffness": (SILICONE_STIFFNESS, "N m/rad", "physical argument (module docstring)"),
    "spring_stiffness": (SPRING_STIFFNESS, "N m/rad", "physical argument (module docstring)"),
    "damping": (DAMPING, "N m s/rad", "bending time constant 0.2 s"),
    "pressure_gain": (_calibrated_gain(), "N m", "71.69 mm workspace (Sec. 3.2)"),
    "coupling": (0.05, "-", "fabrication asymmetry, physical argument"),
    "fill_time": (0.10, "s", "valve-limited filling, physical argument"),
    "vent_time": (0.20, "s", "venting, physical argument"),
    "hysteresis_alpha": (ALPHA, "-", "Bouc-Wen"),
    "hysteresis_beta": (BETA, "-", "Bouc-Wen"),
    "hysteresis_gamma": (GAMMA, "-", "Bouc-Wen"),
    "disturbance_x": (0.0, "N m", "Sec. 4.2.3's random pitch, set by experiments"),
    "disturbance_y": (0.0, "N m", "Sec. 4.2.3's random pitch, set by experiments"),
    "obstacle": (0.0, "-", "Sec. 4.2.4, 0 = away, 1 = in place"),
    "obstacle_y": (15.0, "mm", "Sec. 4.2.4"),
    "obstacle_stiffness": (0.001, "N m/mm", "a compliant obstacle, physical argument"),
    "stiction": (0.0, "N m", "Coulomb friction of the bending; 0 in both presets"),
}


def _model() -> SymbolicModel:
    p = ca.SX.sym("p", 4)          # chamber pressures, normalised
    b = ca.SX.sym("b", 2)          # bending vector, rad
    z = ca.SX.sym("z", 2)          # Bouc-Wen states, rad
    a = ca.SX.sym("a", 2)
    names = list(PARAMETERS)
    defaults = [value for value, _unit, _source in PARAMETERS.values()]
    P = {n: ca.SX.sym(n) for n in names}
    L = P["length"]

    setpoint = chamber_setpoints()(a)
    # smooth fill / vent switch, over SWITCH_WIDTH of normalised pressure
    filling = 0.5 * (1 + ca.tanh((setpoint - p) / SWITCH_WIDTH))
    rate = filling / P["fill_time"] + (1 - filling) / P["vent_time"]
    pdot = rate * (setpoint - p)

    k = P["silicone_stiffness"] + P["spring_stiffness"] * (P["spring_wire"] / 0.6) ** 4
    c = P["coupling"]
    dp = ca.vertcat(p[0] - p[1], p[2] - p[3])
    moment = P["pressure_gain"] * ca.vertcat(dp[0] + c * dp[1], c * dp[0] + dp[1])
    tip_mm = 1000 * L * _g(ca.sumsqr(b)) * b
    penetration = tip_mm[1] - P["obstacle_y"]                    # mm past the obstacle
    contact = P["obstacle"] * P["obstacle_stiffness"] * 0.5 * (penetration + _smooth_abs(penetration, 0.01))
    external = ca.vertcat(P["disturbance_x"], P["disturbance_y"] - contact)
    alpha = P["hysteresis_alpha"]
    restoring = k * (alpha * b + (1 - alpha) * z)
    bdot = _dead_zone(moment + external - restoring, P["stiction"]) / P["damping"]
    zdot = bdot * (1 - (P["hysteresis_beta"] * ca.tanh(bdot * z / SIGN_WIDTH) + P["hysteresis_gamma"])
                   * _smooth_abs(z, 1e-4))

    x = ca.vertcat(p, b, z)
    xdot = ca.vertcat(pdot, bdot, zdot)
    states = ["p_I", "p_II", "p_III", "p_IV", "b_x", "b_y", "z_x", "z_y"]
    units = {**{n: "-" for n in states[:4]}, **{n: "rad" for n in states[4:]}, "a_h": "-", "a_v": "-",
             "x": "mm", "y": "mm", **{n: unit for n, (_value, unit, _source) in PARAMETERS.items()}}
    return SymbolicModel(x=x, a=a, p=ca.vertcat(*P.values()), ode=xdot, xdot=xdot,
                         output=tip_mm, parameters=dict(zip(names, defaults)), x0=np.zeros(8),
                         state_names=states, action_names=["a_h", "a_v"], output_names=["x", "y"], units=units)


# Readings of the same physics. "rig" (the default) is fitted to a real rig's signature under
# random-walk babbling (issue 13; softctl.identification.signature, 4 seeds of 5000 samples):
#
#   figure                          real recording    "rig"                  "smooth"
#   AdapJ.fit(100) B0 diagonal      +0.68, +0.57      +0.70, +0.66 (.60-.78)  -0.44, -0.45
#   A1/A0 diagonal                  -0.69, -0.76      -0.73, -0.72 (-.60-.84) -0.78, -0.78
#   ARX(1,1) residual, % of std     6.0, 4.8          4.8, 5.0 (4.3-5.4)      2.0, 2.0
#   ARX(2,2) on ARX(1,1)            -3 %, -6 %        -3 %, -3 %              -32 %
#   ARX(1,1) pole per step          0.91              0.84                    0.88
#   (mean over babbling seeds 0-3, the range of the four in brackets)
#
# What each change explains: the real rig's one-step residual is ~3x the smooth model's and a
# higher linear order does not reduce it, so what is missing is not a linear state but an
# unpredictable input: ``pressure_noise`` (a diffusion on the chamber pressures, 0.1 of
# supply rms per 0.1 s, scaled by sqrt(dt)) stands for the regulator's and supply's
# fluctuations and whatever else the model leaves out; it is what makes B0 positive (the
# positions explain the last increment of the action less than the action's persistence does).
# Faster valves (Camozzi K8P regulators, fill 70 ms / vent 140 ms) and a faster bending
# (damping 0.007 N m s/rad, time constant 0.16 s) keep the pressure lag from making ARX(2,2)
# better by a third, as it does in "smooth", and bring A1/A0 to the rig's.
PRESETS: dict[str, dict[str, Any]] = {
    "rig": {"params": {"fill_time": 0.07, "vent_time": 0.14, "damping": 0.007},
            "pressure_noise": 0.1},
    "smooth": {"params": {}, "pressure_noise": 0.0},
    # Calibrated on the real recording (../shared/data/real_rig_babble.csv, 5000 samples at 10 Hz,
    # the last 20 % held out), from the "rig" reading's start and default bounds, by
    #   softctl calibrate --plant pneumatic --data real_rig_babble.csv --s-columns x,y
    #       --a-columns a_h,a_v --time-column t --action-scale 50
    # (the noise by prediction error). fill_time ends on its upper bound and vent_time on its
    # lower one (calibration.json's "at_bound"); what widening them does is in docs/twins.md.
    # The reading is kept as the data gave it, bounds and all, not tuned toward any figure.
    "recorded": {"params": {"pressure_gain": 0.017694, "damping": 0.011959, "fill_time": 0.35,
                            "vent_time": 0.028},
                 "pressure_noise": 0.105, "noise_std": 0.273,
                 "source": "softctl calibrate on real_rig_babble.csv (the AdapJ authors' rig, 10 Hz)"},
}


class PneumaticManipulator(SimulatedPlant):
    """The rig's four-chamber manipulator; ``s`` = end (x, y) in mm, ``a`` = [a_h, a_v].

    Parameters
    ----------
    robot : {1, 2, 3}
        The inner spring: wire 0.6 mm (Robot 1, default), 0.4 mm (2, softer),
        0.8 mm (3, stiffer). Sets ``spring_wire``.
    dt : float
        Control period, s (0.1 = 10 Hz; the paper also uses 8 and 15 Hz).
    noise_std : float, optional
        Tracker noise, mm (the preset's if not given: 0.273 for ``"recorded"``, else 0.1).
    seed : int, optional
        Seeds the tracker noise and the pressure fluctuations.
    preset : {"rig", "smooth", "recorded"}
        ``"rig"`` (default): the reading fitted to a real rig's signature under random-walk
        babbling (``PRESETS``' table): faster valves and bending, pressure fluctuations.
        ``"smooth"``: the first release's reading, cleaner and more linear than a real rig.
        ``"recorded"``: ``softctl calibrate`` on a real rig's recording, its noise included
        (two of its parameters on their bounds: ``PRESETS``).
    pressure_noise : float, optional
        Rms of the pressures' random kicks per 0.1 s, normalised (the preset's if not given).
    **params
        Any parameter of ``PARAMETERS``, by name; overrides the preset.
    """

    name = "pneumatic"

    def __init__(self, robot: int = 1, *, dt: float = 0.1, noise_std: float | None = None,
                 seed: int | None = None, method: str = "radau", preset: str = "rig",
                 pressure_noise: float | None = None, **params):
        if robot not in ROBOTS:
            raise ValueError(f"robot must be one of {sorted(ROBOTS)}, got {robot!r}")
        if preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
        params = {"spring_wire": ROBOTS[robot], **PRESETS[preset]["params"], **params}
        if noise_std is None:
            noise_std = PRESETS[preset].get("noise_std", 0.1)
        super().__init__(_model(), dt=dt, noise_std=noise_std, seed=seed, method=method, **params)
        self.robot, self.preset = robot, preset
        noise = PRESETS[preset]["pressure_noise"] if pressure_noise is None else pressure_noise
        if not (np.isfinite(noise) and noise >= 0):
            raise ValueError(f"pressure_noise must be >= 0, got {noise!r}")
        self.pressure_noise = float(noise)

    def step(self, a):
        """Hold ``a`` for ``dt``; return ``s_{t+1}`` (2,) in mm (:meth:`SimulatedPlant.step`).

        With ``pressure_noise`` > 0, each pressurised chamber's pressure first takes a random
        kick of rms ``pressure_noise * sqrt(dt / 0.1 s)`` (a diffusion: the same statistics at
        any control rate), clipped to [0, 1]; drawn from the plant's seeded generator.
        """
        if self.pressure_noise > 0:
            kick = self._rng.normal(0.0, self.process_noise_std, 4)
            self._x[:4] = np.clip(self._x[:4] + kick * (self._x[:4] > 0), 0.0, 1.0)
        return super().step(a)

    #: The pressure fluctuations drive the four chamber pressures alike.
    process_noise_shape = np.array([1.0, 1, 1, 1, 0, 0, 0, 0])

    @property
    def process_noise_std(self) -> float:
        """The pressure kicks' rms per period (:meth:`step`)."""
        return self.pressure_noise * float(np.sqrt(self.dt / 0.1))

    def noise_options(self, measurement_std: float, process_std: float | None = None) -> dict:
        """``noise_std`` and ``pressure_noise`` (the kicks' rms at 0.1 s, :meth:`step`) for a
        process-noise std ``process_std`` per period on the pressures."""
        options = {"noise_std": float(measurement_std)}
        if process_std is not None:
            options["pressure_noise"] = float(process_std / np.sqrt(self.dt / 0.1))
        return options

    @property
    def chamber_function(self) -> ca.Function:
        """Eq. 3.2: ``[a_h, a_v] -> [a_I, a_II, a_III, a_IV]``."""
        return chamber_setpoints()
