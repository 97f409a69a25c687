"""The shared machinery of simulated plants: symbolic model -> integrator -> Plant.

A concrete plant writes its physics once as a :class:`SymbolicModel` (CasADi
expressions); :class:`SimulatedPlant` turns it into

- ``dynamics``: ``casadi.Function(x, a, p) -> xdot``, the explicit ODE;
- ``step_function``: ``casadi.Function(x, a, p, dt) -> [x_next; s_next]``, one
  control period of a CasADi integrator followed by the output map. The
  integrator runs on normalised time (``d/dtau = dt d/dt``, tau in [0, 1]) so
  that ``dt`` is a parameter too: 8, 10 or 15 Hz share one function;

and implements the :class:`softctl.Plant` protocol on top (``reset``/``step``,
seeded measurement noise, parameters changed by value without rebuilding).

Stiff dynamics are integrated by Radau IIA collocation (CasADi
``collocation``, scheme ``radau``), which is L-stable: a mode far faster than
``dt`` (here the finger's inertia against its damping) is damped out instead of
blowing up. The model is handed to it in semi-explicit DAE form,
``xdot = ode(x, z)``, ``0 = alg(x, z)``, so that the Newton iterations work on
force-sized residuals instead of on accelerations of order 1e4.
``method="cvodes"`` (variable-step BDF) is the accurate reference the tests
compare against.
"""

from __future__ import annotations

import shutil
import warnings
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from softctl._buffers import bind
from softctl._checks import as_vector
from softctl._jit import options as jit_options

__all__ = ["SymbolicModel", "SimulatedPlant"]

# (plant class, model key, method, jit) -> step function; built once per process.
_STEP_FUNCTIONS: dict = {}


def _have_compiler() -> bool:
    return shutil.which("gcc") is not None or shutil.which("cc") is not None


def _step_function(m: SymbolicModel, method: str, jit: bool) -> ca.Function:
    """``(x, a, p, dt) -> [x_next; s_next]`` for one control period."""
    dt = ca.SX.sym("dt")
    u = ca.vertcat(m.a, m.p, dt)
    if method == "radau":
        # Radau IIA, 3 collocation points over one period: order 5, L-stable.
        # simplify=True makes it a plain (code-generatable) function around a
        # Newton rootfinder instead of an Integrator object.
        dae = {"x": m.x, "z": m.z, "p": u, "ode": dt * m.ode, "alg": m.alg}
        opts = {"collocation_scheme": "radau", "interpolation_order": 3,
                "number_of_finite_elements": 1, "simplify": True,
                "rootfinder": "fast_newton",
                # residuals are force-sized (DAE form): 1e-9 is far below what
                # the output can show, and reachable in doubles.
                "rootfinder_options": {"abstol": 1e-9, "abstolStep": 1e-12, "max_iter": 30}}
        integ = ca.integrator("discrete", "collocation", dae, 0.0, 1.0, opts)
    else:
        dae = {"x": m.x, "p": u, "ode": dt * m.xdot}
        integ = ca.integrator("discrete", "cvodes", dae, 0.0, 1.0,
                              {"abstol": 1e-10, "reltol": 1e-10})
    x, a, p, h = ca.MX.sym("x", m.x.numel()), ca.MX.sym("a", m.a.numel()), \
        ca.MX.sym("p", m.p.numel()), ca.MX.sym("dt")
    x_next = integ(x0=x, p=ca.vertcat(a, p, h))["xf"]
    output = ca.Function("output", [m.x, m.p], [m.output])
    args = ("step", [x, a, p, h], [ca.vertcat(x_next, output(x_next, p))],
            ["x", "a", "p", "dt"], ["x_s_next"])
    if jit:
        opts = jit_options({"compiler_flags": ["-O2"]})     # into softctl._jit.folder()
        try:
            return ca.Function(*args, opts)
        except RuntimeError as exc:  # a broken compiler: run interpreted instead
            warnings.warn(f"JIT compilation of the plant step failed, running it interpreted "
                          f"(slower, same results): {str(exc).splitlines()[-1]}", stacklevel=3)
    return ca.Function(*args)


@dataclass
class SymbolicModel:
    """The physics of a plant as CasADi expressions.

    Attributes
    ----------
    x, a, p : casadi.SX
        Differential state, action (in ``[-1, 1]^da``) and physical parameters.
    ode : casadi.SX
        ``xdot`` in terms of ``x``, ``a``, ``p`` and the algebraic ``z``.
    output : casadi.SX
        Measurement ``s`` (mm) in terms of ``x`` and ``p``.
    xdot : casadi.SX
        The same ODE in explicit form (``z`` eliminated), for ``dynamics``.
    z, alg : casadi.SX
        Algebraic variables and their equations ``0 = alg``; empty if none.
    parameters : dict
        Parameter name -> default value, in the order of ``p``.
    x0 : numpy.ndarray
        The rest state that ``reset`` returns to.
    key : str
        Names the variant when one plant class has several models (the finger with or
        without actuator dynamics); compiled step functions are shared per (class, key).
    """

    x: ca.SX
    a: ca.SX
    p: ca.SX
    ode: ca.SX
    output: ca.SX
    xdot: ca.SX
    parameters: dict
    x0: np.ndarray
    z: ca.SX = field(default_factory=lambda: ca.SX(0, 1))
    alg: ca.SX = field(default_factory=lambda: ca.SX(0, 1))
    key: str = ""


class SimulatedPlant:
    """A :class:`softctl.Plant` simulated from a :class:`SymbolicModel`.

    Parameters
    ----------
    model : SymbolicModel
    dt : float
        Control period, s: each ``step`` holds the action for ``dt``.
    noise_std : float
        Standard deviation of additive Gaussian measurement noise, mm
        (0 = noise-free). Seeded by ``seed`` / ``reset(seed)``.
    seed : int, optional
    method : {"radau", "cvodes"}
        Integrator (see the module docstring).
    jit : bool, optional
        Compile the Radau step to machine code with the system C compiler
        (CasADi's JIT; about 3x faster per step). Default: when ``cc`` or
        ``gcc`` is on the PATH. The compiled function is built once per plant
        class and process, and shared.
    **params
        Values for the model's physical parameters (names in ``parameters``).
    """

    name = "simulated"

    def __init__(self, model: SymbolicModel, *, dt: float = 0.1, noise_std: float = 0.0,
                 seed: int | None = None, method: str = "radau", jit: bool | None = None,
                 **params):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        if not (np.isfinite(noise_std) and noise_std >= 0):
            raise ValueError(f"noise_std must be >= 0 mm, got {noise_std!r}")
        self.model = model
        self._dt = float(dt)
        self.noise_std = float(noise_std)
        if method not in ("radau", "cvodes"):
            raise ValueError(f"method must be 'radau' or 'cvodes', got {method!r}")
        self.method = method
        self.jit = (method == "radau" and _have_compiler()) if jit is None else bool(jit)
        self.state_dim = model.output.numel()
        self.action_dim = model.a.numel()
        self._p = np.array(list(model.parameters.values()), dtype=float)
        self.set_params(**params)
        self.dynamics = ca.Function("dynamics", [model.x, model.a, model.p], [model.xdot],
                                    ["x", "a", "p"], ["xdot"])
        self.output_function = ca.Function("output", [model.x, model.p], [model.output],
                                           ["x", "p"], ["s"])
        self.step_function = self._discretise(method)
        self._rng = np.random.default_rng(seed)
        self._x = np.array(model.x0, dtype=float)
        # The step runs through CasADi's buffer interface: these arrays are
        # bound once (``_p`` is changed in place by ``set_params``), so a step
        # costs no argument conversion.
        nx = self._x.size
        self._in_x, self._in_a = np.zeros(nx), np.zeros(self.action_dim)
        self._in_dt = np.array([self._dt])
        self._out = np.zeros(nx + self.state_dim)
        self._buffer, self._evaluate = bind(self.step_function, (self._in_x, self._in_a, self._p, self._in_dt),
                                            (self._out,))

    # -- construction ---------------------------------------------------------------
    def _discretise(self, method: str) -> ca.Function:
        key = (type(self), self.model.key, method, self.jit)
        if key not in _STEP_FUNCTIONS:
            _STEP_FUNCTIONS[key] = _step_function(self.model, method, self.jit)
        return _STEP_FUNCTIONS[key]

    @property
    def dt(self) -> float:
        """Control period, s. Settable: the step function takes it as a parameter."""
        return self._dt

    @dt.setter
    def dt(self, value: float) -> None:
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {value!r}")
        self._dt = float(value)
        self._in_dt[0] = self._dt

    # -- parameters -----------------------------------------------------------------
    @property
    def params(self) -> dict:
        """Current physical parameters, name -> value (units in the plant's docstring)."""
        return dict(zip(self.model.parameters, self._p.tolist()))

    def set_params(self, **values) -> None:
        """Change physical parameters by value; nothing is rebuilt."""
        names = list(self.model.parameters)
        for key, value in values.items():
            if key not in self.model.parameters:
                raise KeyError(f"unknown parameter {key!r}; this plant has {names}")
            value = float(value)
            if not np.isfinite(value):
                raise ValueError(f"parameter {key} must be finite, got {value}")
            self._p[names.index(key)] = value

    # -- the Plant protocol ---------------------------------------------------------
    def reset(self, seed: int | None = None) -> np.ndarray:
        """Return to rest; ``seed`` reseeds the measurement noise. Returns ``s_0``, (ds,)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._x = np.array(self.model.x0, dtype=float)
        s = self.output_function(self._x, self._p).full().ravel()
        return self._measure(s)

    def step(self, a) -> np.ndarray:
        """Hold action ``a`` (da,) in ``[-1, 1]`` for ``dt``; return ``s_{t+1}`` (ds,) in mm.

        Raises ``ValueError`` for a wrong shape, a non-finite value, or a value
        outside ``[-1, 1]`` (beyond 1e-9 of rounding, which is clipped).
        """
        a = as_vector(a, self.action_dim, "action")
        if not np.isfinite(a).all():
            raise ValueError(f"action must be finite, got {a}")
        if np.abs(a).max() > 1.0 + 1e-9:
            raise ValueError(f"action must lie in [-1, 1], got {a}")
        self._in_x[:] = self._x
        np.clip(a, -1.0, 1.0, out=self._in_a)
        self._evaluate()
        nx = self._x.size
        self._x = self._out[:nx].copy()
        return self._measure(self._out[nx:].copy())

    @property
    def state(self) -> np.ndarray:
        """The internal (differential) state ``x``; a copy."""
        return self._x.copy()

    def _measure(self, s: np.ndarray) -> np.ndarray:
        if self.noise_std > 0:
            s = s + self._rng.normal(0.0, self.noise_std, size=s.shape)
        return s

    def __repr__(self) -> str:
        """The class, its reading, ``dt`` and noise, and only the parameters that differ from
        the model's defaults (``plant.params`` has them all)."""
        changed = [f"{k}={v:g}" for k, v in self.params.items() if v != self.model.parameters[k]]
        preset = getattr(self, "preset", None)
        head = [f"preset={preset!r}"] if preset is not None else []
        return (f"{type(self).__name__}(" + ", ".join(head + [f"dt={self.dt:g}", f"noise_std={self.noise_std:g}"]
                                                       + changed) + ")")
