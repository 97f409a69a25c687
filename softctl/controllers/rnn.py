"""The LSTM inverse-model controller (Chen et al. 2023, the paper's [23ZCc]) and IFC (Li et al. 2024, [24XL]).

RNN (eq. 2.5): ``a_t = f(sd_{t+1}, s_t .. s_{t-3}, a_{t-1} .. a_{t-5})`` as a
sequence of five steps, step ``j`` (oldest first) being ``[s_{t-3+j},
a_{t-5+j}]`` with the measured ``s_{t+1}`` of the last step replaced by the
target: the last step is ``[sd_{t+1}, a_{t-1}]``. The network is
``LSTM(ds + da, 32, num_layers=2)`` followed by ``Linear(32, da)`` on the last
step's output (13089 parameters in 1-D), trained in PyTorch on babbling data
rescaled to [-1, 1] with MSE loss, Adam, mini-batches and early stopping on a
validation split, seeded and deterministic on the CPU
(:mod:`softctl.controllers.rnn_training`; this module is inference).

Inference does not go through PyTorch's per-call overhead (~150 us for this
tiny network): the trained forward pass is rebuilt as a CasADi function of
(sequence, weights) (:func:`_lstm_function` says how), and a control step
around it (the history moved up, the inputs scaled, the output clipped:
:func:`_lstm_step`) is built once per architecture and process, compiled to C,
and evaluated through CasADi's buffer interface (12.5 us a step in 1-D). Tests
check it against the PyTorch module and against eq. 2.5 on a history kept by
hand.

IFC: the trained RNN with its target compensated online by the tracking error
accumulated over the previous steps, ``sd'_{t+1} = sd_{t+1} + c_t``,
``c_t = c_{t-1} + gain (sd_t - s_t)``, one gain (13090 parameters); ``c`` is
limited to the range the network was trained on (anti-windup).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .._buffers import bind
from .._jit import jit
from .._optional import require
from ._common import JumpGate, check_bounds, fit_clock, fitted, plausible_moves, read_start
from .defaults import IFC_DEFAULTS, RNN_DEFAULTS
from .rnn_training import (
    SEQUENCE_LENGTH,
    TrainingReport,
    make_network,
    prepare_trainer,
    sequences,
    train_network,
)

__all__ = ["RNN", "IFC", "TrainingReport", "SEQUENCE_LENGTH", "sequences"]

# Defaults, with their sources: softctl.controllers.defaults (RNN_DEFAULTS, IFC_DEFAULTS); the values
# the tuning chose for the paper's comparison are softctl.experiment.TUNED[reading]["rnn"], ["ifc"].
D = RNN_DEFAULTS


def _lstm_function(input_size, output_size, hidden, layers) -> ca.Function:
    """CasADi forward pass ``(x (L * input,), w (n_params,)) -> y (output,)``, torch's LSTM equations.

    Written for the compiled path. Each matrix-vector product is one ``dot`` per row: torch
    stores a weight matrix row-major, so a row is a contiguous slice of ``w`` (a pointer
    into it in the generated C, no copy), and the generated ``casadi_dot`` accumulates in a
    local variable, which the compiler vectorizes. CasADi's own dense product accumulates
    into memory that may alias its operands and runs at a third of that speed, after
    transposing every matrix on every call. The sigmoid is written ``(1 + tanh(z / 2)) / 2``
    (the same function) so that each gate costs one vectorized ``tanh``. The first step of
    each layer starts from ``h = c = 0``, so its recurrent product is left out.

    One step of one layer is a function of its own (:func:`_lstm_cell`), called at each of
    the ``L`` steps: the generated C has one copy of each cell, not ``L``, so the compiler
    can inline and unroll the ``dot`` calls in it (``softctl._jit._HIDDEN``) in 2.3 s instead
    of 9.4 s, for the same speed.

    Measured (2-core VMs, 1-D finger network, median of 20 000 calls of the control step):
    37 us with dense products and ``1 / (1 + exp(-z))``, 29 us with the row dots, 16.5 us
    with them and ``-ffast-math`` (:data:`_JIT_FLAGS`); on another machine 21.7 us so, and
    12.4 us with the ``dot`` calls inlined, which leaves about 60 % of the time in the
    products and 40 % in ``tanh`` (perf).
    """
    L = SEQUENCE_LENGTH
    x = ca.MX.sym("x", L * input_size)
    shapes = []
    for layer in range(layers):
        n_in = input_size if layer == 0 else hidden
        shapes += [(4 * hidden, n_in), (4 * hidden, hidden), (4 * hidden,), (4 * hidden,)]
    shapes += [(output_size, hidden), (output_size,)]
    w = ca.MX.sym("w", sum(int(np.prod(sh)) for sh in shapes))
    blocks, k = [], 0                       # each weight's slice of w, in torch's order
    for sh in shapes:
        blocks.append(w[k: k + int(np.prod(sh))])
        k += int(np.prod(sh))
    inputs = [x[i * input_size:(i + 1) * input_size] for i in range(L)]
    zeros = ca.MX.zeros(hidden)
    for layer in range(layers):
        W_ih, W_hh, b_ih, b_hh = blocks[4 * layer: 4 * layer + 4]
        bias = b_ih + b_hh
        n_in = input_size if layer == 0 else hidden
        first, later = _lstm_cell(n_in, hidden, True), _lstm_cell(n_in, hidden, False)
        h, c = first(W_ih, W_hh, bias, inputs[0], zeros, zeros)
        outputs = [h]
        for xt in inputs[1:]:
            h, c = later(W_ih, W_hh, bias, xt, h, c)
            outputs.append(h)
        inputs = outputs
    W_out, b_out = blocks[-2:]
    return ca.Function("lstm", [x, w], [_product(W_out, output_size, hidden, inputs[-1]) + b_out])


def _product(flat, rows: int, cols: int, v):
    """``W v`` for the (rows, cols) matrix ``W`` stored row-major in ``flat``: one ``dot`` a row."""
    return ca.vertcat(*[ca.dot(flat[r * cols: (r + 1) * cols], v) for r in range(rows)])


def _lstm_cell(n_in: int, hidden: int, first: bool) -> ca.Function:
    """One step of one LSTM layer, torch's equations:
    ``(W_ih, W_hh, bias, x (n_in,), h (hidden,), c (hidden,)) -> (h', c')``, the weights
    flat and row-major, ``bias = b_ih + b_hh``; ``first``: the step from ``h = c = 0``, whose
    recurrent terms are left out (``h`` and ``c`` are then not read)."""
    W_ih, W_hh = ca.MX.sym("W_ih", 4 * hidden * n_in), ca.MX.sym("W_hh", 4 * hidden * hidden)
    bias, x = ca.MX.sym("bias", 4 * hidden), ca.MX.sym("x", n_in)
    h, c = ca.MX.sym("h", hidden), ca.MX.sym("c", hidden)
    sig = lambda z: 0.5 * ca.tanh(0.5 * z) + 0.5
    g = _product(W_ih, 4 * hidden, n_in, x) + bias if first else \
        _product(W_ih, 4 * hidden, n_in, x) + _product(W_hh, 4 * hidden, hidden, h) + bias
    i, f = sig(g[:hidden]), sig(g[hidden: 2 * hidden])
    gg, o = ca.tanh(g[2 * hidden: 3 * hidden]), sig(g[3 * hidden:])
    c_next = i * gg if first else f * c + i * gg
    return ca.Function(f"lstm_cell_{n_in}_{hidden}{'_first' if first else ''}",
                       [W_ih, W_hh, bias, x, h, c], [o * ca.tanh(c_next), c_next])


_FUNCTIONS: dict = {}


def _lstm(input_size, output_size, hidden, layers) -> ca.Function:
    """The forward pass for one architecture (:func:`_lstm_function`), built once per process,
    in CasADi's virtual machine (about 1.1 ms a call from numpy arrays, 0.2 ms of it the
    evaluation and the rest converting the 13 089 weights): :meth:`RNN.predict`'s, for tests
    and cross-checks. The control step
    (:func:`_lstm_step`) is the compiled one."""
    key = (input_size, output_size, hidden, layers)
    if key not in _FUNCTIONS:
        _FUNCTIONS[key] = _lstm_function(input_size, output_size, hidden, layers)
    return _FUNCTIONS[key]


def _lstm_step(ds, da, hidden, layers, compiled: bool = True) -> ca.Function:
    """One control step around the forward pass (:func:`_lstm_function`), in one call::

        (X (L (ds + da),), s (ds,), target (ds,), w, scale (2 ds + 2 da,)) -> (X', a (da,))

    ``X`` is the scaled history, step ``j`` (oldest first) at ``X[j (ds + da):]`` as
    ``[s, a]``: the states move up a step and ``s_t`` and the target come in, scaled by
    ``scale = [s_mid, s_half, a_mid, a_half]`` (:class:`_Scaler`'s); the network runs on
    that sequence; its output, clipped to [-1, 1] (the bounds in its scale), becomes the
    newest action of ``X'`` and, unscaled, ``a``. Built once per architecture and process
    (about 2.3 s of C compilation on a 2-core machine; kept in the cache): the forward pass
    inlined and the whole JIT-compiled to C (:func:`softctl._jit.jit` with :data:`_JIT_FLAGS`;
    12.5 us a call in 1-D here), unless
    ``compiled`` is False or no compiler works, then CasADi's virtual machine (with a
    warning). Both compute the same function (``tests/test_baselines.py`` checks them to
    1e-12)."""
    key = ("step", ds, da, hidden, layers, compiled)
    if key not in _FUNCTIONS:
        forward = _lstm(ds + da, da, hidden, layers)
        L, n = SEQUENCE_LENGTH, ds + da
        X, w = ca.MX.sym("X", L * n), ca.MX.sym("w", forward.sparsity_in(1))
        s, target, scale = ca.MX.sym("s", ds), ca.MX.sym("target", ds), ca.MX.sym("scale", 2 * n)
        s_mid, s_half, a_mid, a_half = scale[:ds], scale[ds: 2 * ds], scale[2 * ds: 2 * ds + da], scale[2 * ds + da:]
        M = ca.reshape(X, n, L)                           # column j: step j
        states = ca.horzcat(M[:ds, 1: L - 1], (s - s_mid) / s_half, (target - s_mid) / s_half)
        y = forward.call([ca.vec(ca.vertcat(states, M[ds:, :])), w], True, False)[0]   # inlined
        y = ca.fmin(ca.fmax(y, -1.0), 1.0)
        new = ca.vertcat(states, ca.horzcat(M[ds:, 1:], y))
        step = ca.Function("lstm_step", [X, s, target, w, scale], [ca.vec(new), y * a_half + a_mid])
        _FUNCTIONS[key] = jit(step, _JIT_FLAGS, "the RNN's control step") if compiled else step
    return _FUNCTIONS[key]


# C compiler flags, tried in order. ``-ffast-math`` lets the compiler reorder the dot
# products' sums and call glibc's vectorized tanh (libmvec, hence ``-lm``); it changes the
# result by ~1e-16 here. It is only given to the compile step: linking a shared object with it
# could set the flush-to-zero mode of the whole process (``tests/test_baselines.py`` checks that
# subnormal numbers survive). The plain flags are for a compiler or C library that refuses these.
_JIT_FLAGS = ({"compiler_flags": ["-O3", "-march=native", "-ffast-math"], "linker_flags": ["-lm"]},
              {"compiler_flags": ["-O2"], "linker_flags": ["-lm"]})


class RNN:
    """LSTM inverse-model controller; see the module docstring.

    Build it with :meth:`RNN.fit`. ``act`` keeps the last four measurements and
    five actions; a missing measurement holds the last action.
    """

    name = "rnn"

    def __init__(self, network, s_low, s_high, *, action_bounds=(-1.0, 1.0),
                 max_jump: float | None = None, max_offset: float | None = None):
        torch = require("torch")
        self.network = network.eval()
        lstm = network.lstm
        self.hidden, self.layers = lstm.hidden_size, lstm.num_layers
        self.action_bounds = check_bounds(action_bounds)
        self.state_dim = int(np.size(s_low))
        self.action_dim = network.head.out_features
        if lstm.input_size != self.state_dim + self.action_dim:
            raise ValueError("network input must be ds + da")
        self._scale = _Scaler(s_low, s_high, self.action_bounds)
        with torch.no_grad():
            weights = [p.detach().double().numpy().ravel() for p in network.parameters()]
        self._weights = np.concatenate(weights)
        ds, da = self.state_dim, self.action_dim
        self._function = _lstm(lstm.input_size, da, self.hidden, self.layers)
        step = _lstm_step(ds, da, self.hidden, self.layers)
        # The network's input sequence, scaled, (L, ds + da) row by row, is the controller's
        # history; two of them, used in turn by the step (_lstm_step): each step reads one and
        # writes the other, so nothing is copied but s_t and the target.
        self._histories = [np.zeros((SEQUENCE_LENGTH, ds + da)) for _ in (0, 1)]
        self._k = 0
        self._s_in, self._target_in, self._a_out = np.zeros(ds), np.zeros(ds), np.zeros(da)
        sc = self._scale
        self._scale_vector = np.concatenate([sc.s_mid, sc.s_half, np.full(da, sc.a_mid), np.full(da, sc.a_half)])
        self._steps, self._buffers = [], []
        for k in (0, 1):
            buffer, evaluate = bind(step, (self._histories[k], self._s_in, self._target_in, self._weights,
                                           self._scale_vector), (self._histories[1 - k], self._a_out))
            self._buffers.append(buffer)
            self._steps.append(evaluate)
        self.fit_time_ms = 0.0
        self.compile_ms = 0.0        # C compiling within the fit (_common.fitted)
        self.n_fit_samples = 0
        self.report: TrainingReport | None = None
        self.gate = JumpGate(max_jump, max_offset)   # the outlier policy (controllers._common)
        self.reset(np.zeros(self.state_dim))

    @classmethod
    def fit(cls, dataset, n_samples: int = D.n_samples, *, hidden: int = D.hidden,
            layers: int = D.layers, learning_rate: float = D.learning_rate,
            batch_size: int = D.batch_size, max_epochs: int = D.max_epochs, patience: int = D.patience,
            validation_fraction: float = D.validation_fraction, seed: int = 0, action_bounds=(-1.0, 1.0),
            trainer: str = D.trainer, schedule: str = D.schedule) -> RNN:
        """Train on the first ``n_samples`` of ``dataset`` (:func:`softctl.controllers.rnn_training.train_network`);
        ``trainer`` is ``"jax"`` or ``"torch"`` (the same recipe: :mod:`~softctl.controllers.rnn_training`);
        ``schedule`` is Adam's learning rate over the epochs
        (:func:`~softctl.controllers.rnn_training.learning_rate_at`).
        ``fit_time_ms`` is the training time, ``compile_ms`` the compiling (XLA's epoch and the
        control step's C; once per process and shape: :func:`softctl.controllers._common.fitted`)."""
        if len(dataset) < n_samples:
            raise ValueError(f"fit needs {n_samples} samples, the dataset has {len(dataset)}")
        trainer = prepare_trainer(trainer)     # its library imported: not part of the fit's time
        start = fit_clock()
        data = dataset.head(n_samples)
        s_low, s_high = np.nanmin(data.s, axis=0), np.nanmax(data.s, axis=0)
        X, Y = sequences(data.s, data.a)
        keep = np.isfinite(X).all(axis=(1, 2)) & np.isfinite(Y).all(axis=1)   # rig dropouts
        X, Y = X[keep], Y[keep]
        if len(X) < 10:
            raise ValueError(f"only {len(X)} finite training sequences")
        ds, da = data.s.shape[1], data.a.shape[1]
        scale = _Scaler(s_low, s_high, action_bounds)
        model, report = train_network(scale.sequence(X), scale.action(Y), ds + da, da, hidden=hidden,
                                      layers=layers, learning_rate=learning_rate, batch_size=batch_size,
                                      max_epochs=max_epochs, patience=patience,
                                      validation_fraction=validation_fraction, seed=seed, trainer=trainer,
                                      schedule=schedule)
        max_jump, max_offset = plausible_moves(data.s)
        controller = cls(model, s_low, s_high, action_bounds=action_bounds,
                         max_jump=max_jump, max_offset=max_offset)
        fitted(controller, start, len(data))          # its gate has its limits already
        controller.report = TrainingReport(report.epochs, report.best_epoch, report.train_loss,
                                           report.validation_loss, controller.fit_time_ms / 1e3, report.trainer)
        return controller

    @property
    def state_half_range(self) -> np.ndarray:
        """Half the range of the states the network was trained on, mm, shape (ds,): inputs
        are scaled by it (IFC bounds its integral by it); read-only."""
        return self._scale.s_half

    @property
    def n_params(self) -> int:
        return int(self._weights.size)

    def __repr__(self) -> str:
        return (f"RNN(ds={self.state_dim}, da={self.action_dim}, LSTM {self.layers} x {self.hidden}, "
                f"{self.n_params} parameters)")

    def export(self) -> dict:
        """Everything that defines the trained controller, as plain numbers (picklable, JSON-able
        but for the arrays): rebuild it with :meth:`RNN.from_export`, e.g. in a worker process."""
        return {"state": {k: v.detach().cpu().numpy().copy() for k, v in self.network.state_dict().items()},
                "input_size": self.network.lstm.input_size, "output_size": self.action_dim,
                "hidden": self.hidden, "layers": self.layers,
                "s_low": self._scale.s_low, "s_high": self._scale.s_high,
                "action_bounds": self.action_bounds, "name": self.name, "max_jump": self.gate.max_jump,
                "max_offset": self.gate.max_offset,
                "fit_time_ms": self.fit_time_ms, "compile_ms": self.compile_ms,
                "n_fit_samples": self.n_fit_samples,
                "report": self.report}

    @classmethod
    def from_export(cls, exported: dict) -> RNN:
        torch = require("torch")
        network = make_network(exported["input_size"], exported["output_size"],
                               exported["hidden"], exported["layers"], seed=0)
        network.load_state_dict({k: torch.tensor(v) for k, v in exported["state"].items()})
        controller = cls(network, exported["s_low"], exported["s_high"],
                         action_bounds=exported["action_bounds"], max_jump=exported.get("max_jump"),
                         max_offset=exported.get("max_offset"))
        report = exported.get("report")       # a dict when read back from softctl.cache
        controller.report = TrainingReport(**report) if isinstance(report, dict) else report
        controller.name = exported["name"]
        controller.fit_time_ms = exported["fit_time_ms"]
        controller.compile_ms = exported.get("compile_ms", 0.0)      # the fit's, as fit_time_ms is
        controller.n_fit_samples = exported["n_fit_samples"]
        return controller

    def predict_torch(self, X: np.ndarray) -> np.ndarray:
        """The PyTorch module's output for raw sequences X (N, 5, ds + da): actions (N, da)."""
        torch = require("torch")
        scale = self._scale
        with torch.no_grad():
            out = self.network.double()(torch.tensor(scale.sequence(X), dtype=torch.float64)).numpy()
        self.network.float()
        return scale.unscale_action(out)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """The controller's own (CasADi) forward pass for raw sequences X (N, 5, ds + da);
        the controller's history is left as it was."""
        weights = ca.DM(self._weights)          # converted once, not for each sequence (0.9 ms)
        out = [np.asarray(self._function(self._scale.sequence(seq).ravel(), weights)).ravel()
               for seq in np.asarray(X, dtype=float)]
        return self._scale.unscale_action(np.array(out))

    def reset(self, s0) -> None:
        """Start at rest at ``s0``: past states ``s0``, past actions 0."""
        s0 = read_start(s0, self.state_dim)
        L = SEQUENCE_LENGTH
        self._a_prev = np.zeros(self.action_dim)
        # states s_{t-3} .. s_t, then the target; actions a_{t-5} .. a_{t-1}; scaled
        self._scale.into(self._histories[self._k], np.tile(s0, (L, 1)), np.zeros((L, self.action_dim)))
        self.gate.reset(s0)

    def act(self, s, sd_next) -> np.ndarray:
        """``a_t`` for ``s_t`` and ``sd_{t+1}`` (mm); holds ``a_{t-1}`` if ``s_t`` is missing."""
        return self.act_on(*self.gate.read(s, sd_next, self.state_dim))     # read_inputs, then the gate

    def act_on(self, s, target) -> np.ndarray:
        """One step on a measurement already read and passed by the gate (``None``: hold)."""
        if s is None:
            X, ds = self._histories[self._k], self.state_dim
            held = X[-1, ds:].copy()             # a_{t-1}, scaled
            X[:-1, ds:] = X[1:, ds:]             # the actions move up a step; the states stay
            X[-1, ds:] = held
            a = self._a_prev.copy()
        else:
            self._s_in[:] = s
            self._target_in[:] = target
            self._steps[self._k]()               # eq. 2.5, the histories moved (_lstm_step)
            self._k = 1 - self._k
            a = self._a_out.copy()
        self._a_prev = a
        return a.copy()


class _Scaler:
    """Raw units <-> the network's [-1, 1]: the one place the RNN's scale is set (training,
    ``predict``, the PyTorch cross-check). The compiled step (:func:`_lstm_step`) is given
    these numbers (``RNN._scale_vector``) and applies the same ``(x - mid) / half`` to ``s_t``
    and the target; ``tests/test_baselines.py`` checks its actions against ``predict``."""

    def __init__(self, s_low, s_high, action_bounds):
        self.s_low, self.s_high = np.asarray(s_low, float), np.asarray(s_high, float)
        self.s_mid = (self.s_high + self.s_low) / 2
        self.s_half = np.maximum((self.s_high - self.s_low) / 2, 1e-9)
        self.s_half.setflags(write=False)
        low, high = action_bounds
        self.a_mid, self.a_half = (high + low) / 2, (high - low) / 2

    def into(self, out, states, actions) -> None:
        """Write the scaled ``[states, actions]`` (..., ds + da) into ``out``, in place."""
        ds = self.s_mid.size
        out[..., :ds] = (states - self.s_mid) / self.s_half
        out[..., ds:] = (actions - self.a_mid) / self.a_half

    def sequence(self, X):
        ds = self.s_mid.size
        X = np.asarray(X, dtype=float)
        out = np.empty_like(X)
        self.into(out, X[..., :ds], X[..., ds:])
        return out

    def action(self, Y):
        return (np.asarray(Y, float) - self.a_mid) / self.a_half

    def unscale_action(self, Y):
        return np.asarray(Y) * self.a_half + self.a_mid


class IFC:
    """Iterative feedback controller: an :class:`RNN` with integral target compensation.

    Parameters
    ----------
    rnn : RNN
        The trained network (shared, not copied: IFC changes only its input).
    gain : float
        The compensation gain (per step).
    """

    name = "ifc"

    def __init__(self, rnn: RNN, gain: float = IFC_DEFAULTS.gain):
        if not np.isfinite(gain) or gain < 0:
            raise ValueError(f"gain must be finite and >= 0, got {gain}")
        self.rnn, self.gain = rnn, float(gain)
        self.state_dim, self.action_dim = rnn.state_dim, rnn.action_dim
        self.action_bounds = rnn.action_bounds
        self.fit_time_ms, self.n_fit_samples, self.compile_ms = rnn.fit_time_ms, rnn.n_fit_samples, rnn.compile_ms
        self.gate = rnn.gate        # one outlier policy: the network's, seen before the integral
        # the integral's bounds (anti-windup); it is kept in Python floats (0.7 us a step
        # against numpy's 1.6 at these sizes)
        self._high = rnn.state_half_range.tolist()
        self._low = [-v for v in self._high]
        self.reset(np.zeros(self.state_dim))

    @property
    def n_params(self) -> int:
        return self.rnn.n_params + 1

    def __repr__(self) -> str:
        return f"IFC({self.rnn!r}, gain={self.gain:g})"

    @property
    def compensation(self) -> np.ndarray:
        """The current target offset ``c_t`` (ds,), mm."""
        return np.array(self._c)

    def reset(self, s0) -> None:
        self.rnn.reset(s0)
        self._c = [0.0] * self.state_dim
        self._sd: list[float] | None = None    # the target of the last step, sd_t

    def act(self, s, sd_next) -> np.ndarray:
        # read_inputs, then the gate: an implausible s must not reach the integral either
        s, sd_next = self.gate.read(s, sd_next, self.state_dim)
        if s is None:
            return self.rnn.act_on(None, sd_next)
        target = sd_next.tolist()
        if self._sd is None:        # the first step since reset: no error to integrate yet
            shifted = [t + c for t, c in zip(target, self._c)]
        else:                       # c_t = clip(c_{t-1} + gain (sd_t - s_t)); the network sees sd_{t+1} + c_t
            g, c, low, high, previous, shifted = self.gain, self._c, self._low, self._high, self._sd, []
            for i, q in enumerate(s.tolist()):      # one loop over plain floats: 0.26 us, not 0.98
                ci = c[i] + g * (previous[i] - q)
                ci = low[i] if ci < low[i] else high[i] if ci > high[i] else ci
                c[i] = ci
                shifted.append(target[i] + ci)
        self._sd = target
        return self.rnn.act_on(s, shifted)
