"""The shared machinery of simulated plants: symbolic model -> integrator -> Plant.

A concrete plant writes its physics once as a :class:`SymbolicModel` (CasADi
expressions); :class:`SimulatedPlant` turns it into

- ``dynamics``: ``casadi.Function(x, a, p) -> xdot``, the explicit ODE;
- ``step_function``: ``casadi.Function(x, a, p, dt) -> [x_next; s_next]``, one
  control period of a CasADi integrator followed by the output map. The
  integrator runs on normalised time (``d/dtau = dt d/dt``, tau in [0, 1]) so
  that ``dt`` is a parameter too: 8, 10 or 15 Hz share one function;
- ``discrete(dt)``: the same step as a :class:`DiscreteModel`, ``F(x, a, p) -> x+`` and
  ``h(x, p) -> s``, differentiable, for what works on the model rather than on the plant
  (linearisation, the estimators, the OCP layer and NMPC);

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

import hashlib
import shutil
import warnings
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from softctl._buffers import bind
from softctl._checks import as_vector
from softctl._jit import options as jit_options

__all__ = ["SymbolicModel", "DiscreteModel", "SimulatedPlant"]

# (model digest, method, jit) -> step function; built once per process and model.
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
    state_names, action_names, output_names : list of str, optional
        One name per entry of ``x``, ``a`` and ``output`` (default: the symbols' own names,
        ``x_0``, ... for a vector symbol).
    units : dict, optional
        Name (of a state, action, output or parameter) -> unit, for reports and docs.

    A model is known by its expressions (:attr:`digest`), not by the object: two models written
    alike share their compiled step functions, two that differ in any coefficient do not.

    >>> import casadi as ca, numpy as np
    >>> x, a, k = ca.SX.sym("x"), ca.SX.sym("a"), ca.SX.sym("k")
    >>> lag = SymbolicModel(x=x, a=a, p=k, ode=-k * x + 50 * a, xdot=-k * x + 50 * a, output=x,
    ...                     parameters={"k": 5.0}, x0=np.zeros(1), units={"x": "mm", "k": "1/s"})
    >>> lag.state_names, lag.units["k"]
    (['x'], '1/s')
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
    state_names: list = field(default_factory=list)
    action_names: list = field(default_factory=list)
    output_names: list = field(default_factory=list)
    units: dict = field(default_factory=dict)

    def __post_init__(self):
        self.x0 = np.asarray(self.x0, dtype=float).ravel()
        for name, symbol, given in (("x", self.x, "state_names"), ("a", self.a, "action_names")):
            names = list(getattr(self, given)) or [symbol[i].name() for i in range(symbol.numel())]
            if len(names) != symbol.numel():
                raise ValueError(f"{given} has {len(names)} names for {symbol.numel()} entries of {name}")
            setattr(self, given, names)
        ny = self.output.numel()
        names = list(self.output_names) or ([f"s[{i}]" for i in range(ny)])
        if len(names) != ny:
            raise ValueError(f"output_names has {len(names)} names for {ny} outputs")
        self.output_names = names
        if self.x0.size != self.x.numel():
            raise ValueError(f"x0 has {self.x0.size} entries, x has {self.x.numel()}")
        if len(self.parameters) != self.p.numel():
            raise ValueError(f"{len(self.parameters)} parameter values for {self.p.numel()} symbols in p")
        self._digest = ""

    @property
    def digest(self) -> str:
        """SHA-256 (hex) of the model's serialised expressions and rest state: what compiled step
        functions are shared by, within a process and in softctl's cache."""
        if not self._digest:
            f = ca.Function("model", [self.x, self.z, self.a, self.p],
                            [self.ode, self.alg, self.xdot, self.output])
            self._digest = hashlib.sha256(f.serialize().encode() + self.x0.tobytes()).hexdigest()
        return self._digest

    def discrete(self, dt: float, method: str = "radau", newton_steps: int = 3) -> DiscreteModel:
        """The model over one control period ``dt`` (s) (:class:`DiscreteModel`): the plant's
        own step (``"radau"``), or the same equations by ``newton_steps`` Newton steps
        (``"irk"``)."""
        return DiscreteModel(self, dt, method, newton_steps)


DISCRETE_METHODS = ("radau", "irk", "cvodes")


class DiscreteModel:
    """A :class:`SymbolicModel` over one control period: ``x+ = F(x, a, p)``, ``s = h(x, p)``.

    Everything built on the model rather than on the plant takes one: the linearisation
    (:func:`softctl.analysis.linearise`), the estimators (:mod:`softctl.estimators`), the OCP
    layer (:class:`softctl.solvers.OCP`) and NMPC.

    Methods (``method``), all 3-stage Radau IIA collocation but ``"cvodes"``:

    - ``"radau"`` (default): the simulator's own step, the function :class:`SimulatedPlant`
      runs (CasADi's rootfinder, to 1e-9 on the residuals), interpreted so that CasADi can
      differentiate it: its Jacobians come by the implicit function theorem through the
      rootfinder;
    - ``"irk"``: the same equations solved by ``newton_steps`` exact Newton steps from an
      explicit guess, its Jacobians from the last Newton matrix
      (:func:`softctl.models.irk.radau_newton`): a few times faster to linearise, what the
      real-time solvers use; how closely it agrees with ``"radau"`` is in ``docs/model_based.md``;
    - ``"cvodes"``: variable-step BDF, the accurate reference.

    Attributes
    ----------
    F : casadi.Function
        ``F(x, a, p) -> x_next``, (nx,), (da,), (np,) -> (nx,).
    linearisation : casadi.Function
        ``(x, a, p) -> (x_next, A, B)``: ``F`` with ``A = dF/dx`` (nx, nx) and ``B = dF/da``
        (nx, da), dense, in one evaluation.
    h : casadi.Function
        ``h(x, p) -> s``, (nx,), (np,) -> (ds,) in mm.
    dt : float
        The period, s.
    model : SymbolicModel
    nx, na, ny, n_params : int
    """

    def __init__(self, model: SymbolicModel, dt: float, method: str = "radau", newton_steps: int = 3):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        if method not in DISCRETE_METHODS:
            raise ValueError(f"method must be one of {DISCRETE_METHODS}, got {method!r}")
        self.model, self.dt, self.method = model, float(dt), method
        self.newton_steps = int(newton_steps) if method == "irk" else None
        self.nx, self.na, self.ny = model.x.numel(), model.a.numel(), model.output.numel()
        self.n_params = model.p.numel()
        if method == "irk":
            from .irk import radau_newton
            self.F, self.linearisation = radau_newton(model, self.dt, newton_steps)
        else:
            step = _cached_step(model, method, jit=False)
            x, a, p = ca.MX.sym("x", self.nx), ca.MX.sym("a", self.na), ca.MX.sym("p", self.n_params)
            x_next = _inlined(step, [x, a, p, ca.MX(self.dt)], [x, a, p])[0][: self.nx]
            self.F = ca.Function("F", [x, a, p], [x_next], ["x", "a", "p"], ["x_next"])
            # one Jacobian in (x, a): two would each solve the collocation again
            J = ca.densify(ca.jacobian(x_next, ca.vertcat(x, a)))
            self.linearisation = ca.Function("linearisation", [x, a, p], [x_next, J[:, : self.nx], J[:, self.nx:]],
                                             ["x", "a", "p"], ["x_next", "A", "B"])
        self.h = ca.Function("h", [model.x, model.p], [model.output], ["x", "p"], ["s"])

    @property
    def parameter_names(self) -> list[str]:
        return list(self.model.parameters)

    def params(self, values: dict | None = None) -> np.ndarray:
        """The parameter vector: the model's defaults, ``values`` (name -> number) over them."""
        p = dict(self.model.parameters)
        for name, value in (values or {}).items():
            if name not in p:
                raise KeyError(f"unknown parameter {name!r}; the model has {list(p)}")
            p[name] = float(value)
        return np.array(list(p.values()), dtype=float)

    def __repr__(self) -> str:
        steps = f", newton_steps={self.newton_steps}" if self.method == "irk" else ""
        return (f"DiscreteModel(nx={self.nx}, na={self.na}, ny={self.ny}, dt={self.dt:g}, "
                f"method={self.method!r}{steps})")


def _inlined(f: ca.Function, args: list, symbols: list) -> list:
    """``f(*args)`` as one expression graph in ``symbols``: every MXFunction it calls, at any
    depth, inlined.

    CasADi differentiates a call to an MXFunction by a derivative function that evaluates the
    callee's inside again (casadi/casadi#564): through the step's nested calls (the step ->
    the integrator -> the rootfinder) a Jacobian solved the collocation's Newton iteration
    once more for each direction. Inlined, the graph holds the rootfinder's call itself, whose
    derivative starts from its solution (the implicit function theorem).
    """
    outputs = f.call(args, True, False)
    while True:
        graph = ca.Function("graph", symbols, outputs)
        calls = (graph.instruction_MX(k) for k in range(graph.n_instructions())
                 if graph.instruction_id(k) == ca.OP_CALL)
        node = next((c for c in calls if c.which_function().is_a("MXFunction")), None)
        if node is None:
            return outputs
        callee = node.which_function()
        inlined = callee.call([node.dep(i) for i in range(node.n_dep())], True, False)
        outputs = ca.graph_substitute(outputs, [node.get_output(i) for i in range(callee.n_out())], inlined)


def _cached_step(model: SymbolicModel, method: str, jit: bool) -> ca.Function:
    """:func:`_step_function` of ``model``, built once per process for each model's expressions
    (:attr:`SymbolicModel.digest`), method and jit."""
    key = (model.digest, method, jit)
    if key not in _STEP_FUNCTIONS:
        _STEP_FUNCTIONS[key] = _step_function(model, method, jit)
    return _STEP_FUNCTIONS[key]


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
        ``gcc`` is on the PATH. The compiled function is built once per process
        for each model's expressions (:attr:`SymbolicModel.digest`), and shared.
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
        return _cached_step(self.model, method, self.jit)

    # -- noise ----------------------------------------------------------------------
    #: Which states the plant's process noise drives (nx,), for :func:`softctl.models.estimate_noise`;
    #: None: the plant has only measurement noise.
    process_noise_shape: np.ndarray | None = None

    @property
    def process_noise_std(self) -> float:
        """The std per period of the process noise on :attr:`process_noise_shape`'s states (0:
        none); :meth:`noise_options` is its inverse."""
        return 0.0

    def noise_options(self, measurement_std: float, process_std: float | None = None) -> dict:
        """The constructor's noise options (``noise_std``, mm, and a plant's own) that give a
        measurement-noise std of ``measurement_std`` mm and, on a plant with process noise, a
        process-noise std of ``process_std`` per period (:attr:`process_noise_shape`'s units)."""
        return {"noise_std": float(measurement_std)}

    def discrete(self, dt: float | None = None, method: str | None = None, newton_steps: int = 3) -> DiscreteModel:
        """The plant's model over ``dt`` (default: the plant's period) with the plant's
        integrator, or ``method`` (:class:`DiscreteModel`). Its parameter vector is
        :attr:`param_vector`."""
        return self.model.discrete(self.dt if dt is None else dt, method or self.method, newton_steps)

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

    @property
    def param_vector(self) -> np.ndarray:
        """The current parameters in the order of ``model.p``, (np,); a copy."""
        return self._p.copy()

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
