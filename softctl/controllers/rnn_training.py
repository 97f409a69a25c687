"""Training of the RNN baseline's network (the ``rnn`` extra); inference is
:mod:`softctl.controllers.rnn`'s, in CasADi.

The network is ``LSTM(ds + da, hidden, num_layers=layers)`` then ``Linear(hidden, da)``
on the last step's output (eq. 2.5), a PyTorch module (:func:`make_network`, the paper's
library); it is trained on sequences rescaled to [-1, 1] with MSE loss, Adam, mini-batches,
and early stopping on a seeded validation split, deterministic on the CPU for a given seed.
Adam's rate is constant in the tuned recipe; ``schedule="cosine"`` anneals it over the epochs
(:func:`learning_rate_at`; its training time against its MAE: ``benchmarks/study_rnn_schedule.py``).

**Two trainers run that one recipe** (:func:`train_network`'s ``trainer``), from the same
initial weights (PyTorch's, seeded), the same validation split and the same batch order
(PyTorch's generator): only the arithmetic of an epoch differs.

- ``"jax"`` (the default): each epoch's Adam steps and its validation loss are one XLA program
  (``jax.jit`` of a ``lax.scan`` over the mini-batches), so no Python runs between steps; epochs
  of fewer than ``_STEPS_PER_CALL`` steps (RNN_100's, of one batch) run several to a program. Only a
  last batch that is not full is padded (its masked rows add exact zeros); a batch size past
  the training set is one batch of the set, as in PyTorch. On the 2-core CPU
  this was written on, a step of the tuned finger recipe (batch 32) took 0.25-0.33 ms,
  against 1.3 ms in PyTorch; the 5000-sample training, 32 s in PyTorch, took 6-9 s
  (``benchmarks/bench_core.py``). The program is compiled once per process and shape
  (~1.5 s; reported apart, as ``compile_ms``; loaded from JAX's persistent cache, ~0.3 s, by
  later processes).
- ``"torch"``: PyTorch eager, the reference, and the fallback (with a warning) where JAX is
  not installed.

Both compute the same numbers up to rounding (a test: float64, to 1e-12 over several
epochs). In float32 their roundings differ, and early stopping's threshold (a validation
loss lower by 1e-7) can fall between them. On Table 4.1's finger data they stopped at the
same epoch with the same MAE (to 4 digits) for 4 seeds of 4 of the RNN and 9 of 10 of
RNN_100; at RNN_100's seed 0, PyTorch's epoch 116 beat its best by 1.2e-7 and JAX's by
5.7e-8, so JAX kept epoch 105's network (validation loss 0.06 % higher, sine-steps MAE
0.48 mm against 0.33).
"""

from __future__ import annotations

import contextlib
import copy
import functools
import importlib.util
import itertools
import math
import shutil
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._jit import count_compile_seconds
from .._optional import require

__all__ = ["SCHEDULES", "SEQUENCE_LENGTH", "TRAINERS", "TrainingReport", "learning_rate_at", "make_network",
           "prepare_trainer", "resolve_trainer", "sequences", "train_network", "validation_count"]

SEQUENCE_LENGTH = 5
TRAINERS = ("jax", "torch")
SCHEDULES = ("constant", "cosine")
_ADAM = (0.9, 0.999, 1e-8)          # PyTorch's Adam defaults: beta1, beta2, eps


def _adam_options(torch) -> dict:
    """Adam's fused kernel (one C++ loop over every parameter; on the CPU from PyTorch 2.4):
    the default single-tensor implementation loops in Python and took 28 % of each step.
    The same arithmetic: the same epochs and validation loss were measured with and without."""
    major, minor = (int(v) for v in torch.__version__.split(".")[:2])
    return {"fused": True} if (major, minor) >= (2, 4) else {}


def _torch():
    return require("torch")


def learning_rate_at(schedule: str, learning_rate: float, epoch: int, max_epochs: int) -> float:
    """Adam's learning rate in epoch ``epoch`` (1 .. ``max_epochs``) of a training by ``schedule``:

    - ``"constant"``: ``learning_rate`` throughout (the tuned recipe's);
    - ``"cosine"``: annealed from ``learning_rate`` towards 0 over ``max_epochs``,
      ``learning_rate * (1 + cos(pi * (epoch - 1) / max_epochs)) / 2`` (PyTorch's
      ``CosineAnnealingLR`` with ``T_max = max_epochs``, ``eta_min = 0``, stepped once an epoch,
      in closed form). Early stopping (``patience``) still applies.

    >>> [round(learning_rate_at("cosine", 1e-2, e, 4), 6) for e in (1, 2, 3, 4)]
    [0.01, 0.008536, 0.005, 0.001464]
    """
    _check_schedule(schedule)
    if schedule == "cosine":
        return learning_rate * 0.5 * (1.0 + math.cos(math.pi * (epoch - 1) / max_epochs))
    return learning_rate


def _check_schedule(schedule: str) -> None:
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, not {schedule!r}")


def _jax_available() -> bool:
    return importlib.util.find_spec("jax") is not None


_FALLBACK_WARNED = [False]


def resolve_trainer(trainer: str | None = None) -> str:
    """The trainer that ``trainer`` (default ``"jax"``) runs with: ``"torch"`` where JAX is
    asked for but not installed, with a warning (once per process: the same recipe, ~5x
    slower). PyTorch is needed either way (the network is a PyTorch module): without it, the
    missing extra's one-line error (:func:`softctl._optional.require`)."""
    trainer = "jax" if trainer is None else trainer
    if trainer not in TRAINERS:
        raise ValueError(f"trainer must be one of {TRAINERS}, not {trainer!r}")
    _torch()
    if trainer == "jax" and not _jax_available():
        if not _FALLBACK_WARNED[0]:
            _FALLBACK_WARNED[0] = True
            warnings.warn("JAX is not installed: training the RNN with PyTorch instead (the same "
                          "recipe and start, ~5x slower; pip install jax)", RuntimeWarning, stacklevel=3)
        return "torch"
    return trainer


def prepare_trainer(trainer: str | None = None) -> str:
    """:func:`resolve_trainer`, with the trainer's libraries imported (JAX's takes ~1 s) and
    its programs defined (not yet compiled: that needs the shapes)."""
    trainer = resolve_trainer(trainer)
    if trainer == "jax":
        _jax_programs()
    return trainer


@dataclass
class TrainingReport:
    epochs: int
    best_epoch: int
    train_loss: float
    validation_loss: float
    seconds: float
    trainer: str = "torch"


def make_network(input_size: int, output_size: int, hidden: int, layers: int, seed: int):
    """The LSTM + Linear inverse model, initialised from ``seed``."""
    torch = _torch()

    class InverseLSTM(torch.nn.Module):   # type: ignore[name-defined]  # torch: imported at run time
        def __init__(self):
            super().__init__()
            self.lstm = torch.nn.LSTM(input_size, hidden, num_layers=layers, batch_first=True)
            self.head = torch.nn.Linear(hidden, output_size)

        def forward(self, x):           # x: (batch, seq, input) -> (batch, output)
            return self.head(self.lstm(x)[0][:, -1])

    torch.manual_seed(seed)
    return InverseLSTM()


def sequences(s: np.ndarray, a: np.ndarray):
    """Training pairs from data: X (N, 5, ds + da) in raw units, Y = a_t (N, da).

    For each ``t`` with ``t - 5 >= 0`` and ``t + 1 <= n``: step ``j`` is
    ``[s_{t-3+j}, a_{t-5+j}]``, so the last is ``[s_{t+1}, a_{t-1}]``.
    """
    n = a.shape[0]
    L = SEQUENCE_LENGTH
    t = np.arange(L, n)
    if t.size == 0:
        raise ValueError(f"need more than {L} samples to build sequences")
    j = np.arange(L)
    S = s[t[:, None] - (L - 2) + j]          # s_{t-3} .. s_{t+1}
    A = a[t[:, None] - L + j]                # a_{t-5} .. a_{t-1}
    return np.concatenate([S, A], axis=2), a[t]


def validation_count(n: int, validation_fraction: float) -> int:
    """How many of ``n`` training sequences :func:`train_network` holds out for early stopping.

    >>> validation_count(4995, 0.2)
    999
    """
    return max(1, int(round(validation_fraction * n)))


class _Epochs:
    """What both trainers share: the epochs of a plan run one at a time (:meth:`epochs`)."""

    def epoch(self, perm, batch_size: int, val) -> tuple[float, float]:
        """One pass over the training sequences ``perm`` in order; the mean training loss, and
        the loss on the validation sequences ``val`` after it."""
        raise NotImplementedError

    def set_learning_rate(self, learning_rate: float) -> None:
        raise NotImplementedError

    def weights(self):
        raise NotImplementedError

    def epochs(self, plan, batch_size: int, val):
        """Run the epochs of ``plan``, an iterable of (training sequences in order, Adam's rate or
        None to keep it) drawn as they are needed, and yield each one's mean training loss, its
        validation loss and a function that gives its weights (to be called before the next)."""
        for perm, learning_rate in plan:
            if learning_rate is not None:
                self.set_learning_rate(learning_rate)
            yield (*self.epoch(perm, batch_size, val), self.weights)


class _TorchEpochs(_Epochs):
    """Adam in PyTorch eager, one mini-batch at a time."""

    def __init__(self, model, X, Y, learning_rate: float, dtype):
        torch = self._torch = _torch()
        self.model = model.to(dtype)
        self.X, self.Y = torch.tensor(X, dtype=dtype), torch.tensor(Y, dtype=dtype)
        self.optimiser = torch.optim.Adam(model.parameters(), lr=learning_rate, **_adam_options(torch))
        self.loss = torch.nn.MSELoss()

    def epoch(self, perm, batch_size: int, val) -> tuple[float, float]:
        self.model.train()
        total = 0.0
        for i in range(0, len(perm), batch_size):
            idx = perm[i: i + batch_size]
            self.optimiser.zero_grad()
            loss = self.loss(self.model(self.X[idx]), self.Y[idx])
            loss.backward()
            self.optimiser.step()
            total += loss.item() * len(idx)
        return total / len(perm), self._validation_loss(val)

    def set_learning_rate(self, learning_rate: float) -> None:
        for group in self.optimiser.param_groups:
            group["lr"] = learning_rate

    def _validation_loss(self, val) -> float:
        self.model.eval()
        with self._torch.no_grad():
            return self.loss(self.model(self.X[val]), self.Y[val]).item()

    def weights(self):
        return copy.deepcopy(self.model.state_dict())

    def finish(self, weights) -> None:
        self.model.load_state_dict(weights)


@functools.lru_cache(maxsize=None)
def _jax_programs():
    """The jitted epoch, its validation loss in the same program (built once; XLA compiles it
    per shape, and keeps what it compiled in JAX's persistent cache: :func:`_use_compilation_cache`)."""
    import jax
    import jax.numpy as jnp

    _use_compilation_cache(jax)

    def forward(p, x):                  # x (B, T, input) -> (B, output); nn.LSTM's equations
        seq, layer = x, 0
        while f"lstm.weight_ih_l{layer}" in p:
            w_ih, w_hh = p[f"lstm.weight_ih_l{layer}"], p[f"lstm.weight_hh_l{layer}"]
            inputs = seq @ w_ih.T + (p[f"lstm.bias_ih_l{layer}"] + p[f"lstm.bias_hh_l{layer}"])
            h = c = None                # zero at the first step: its h @ w_hh.T and f * c left out
            outputs = []
            for t in range(x.shape[1]):
                gates = inputs[:, t] if h is None else inputs[:, t] + h @ w_hh.T
                i, f, g, o = jnp.split(gates, 4, axis=1)    # PyTorch's order
                c = jax.nn.sigmoid(i) * jnp.tanh(g) if c is None else \
                    jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
                h = jax.nn.sigmoid(o) * jnp.tanh(c)
                outputs.append(h)
            seq, layer = jnp.stack(outputs, axis=1), layer + 1
        return seq[:, -1] @ p["head.weight"].T + p["head.bias"]

    def batch_loss(p, x, y, w):         # MSE over the batch's real rows (w: 1 real, 0 padding)
        r = forward(p, x) - y
        return jnp.sum(w[:, None] * r * r) / (jnp.sum(w) * y.shape[1])

    beta1, beta2, eps = _ADAM

    def validation(p, X, Y, val):
        r = forward(p, X[val]) - Y[val]
        return jnp.mean(r * r)

    def step(learning_rate, X, Y, state, batch):     # PyTorch's Adam (no weight decay), term for term
        p, m, v, t = state
        idx, w = batch
        loss, grad = jax.value_and_grad(batch_loss)(p, X[idx], Y[idx], w)
        t = t + 1
        m = jax.tree.map(lambda m, g: beta1 * m + (1 - beta1) * g, m, grad)
        v = jax.tree.map(lambda v, g: beta2 * v + (1 - beta2) * g * g, v, grad)
        step_size = learning_rate / (1 - beta1 ** t)
        root_correction = jnp.sqrt(1 - beta2 ** t)
        p = jax.tree.map(lambda p, m, v: p - step_size * m / (jnp.sqrt(v) / root_correction + eps),
                         p, m, v)
        return (p, m, v, t), loss * jnp.sum(w)

    @jax.jit
    def epoch(state, X, Y, index, mask, learning_rate, val):
        state, losses = jax.lax.scan(functools.partial(step, learning_rate, X, Y), state, (index, mask))
        return state, losses, validation(state[0], X, Y, val)     # one call an epoch, not two

    @jax.jit
    def epochs(state, X, Y, index, mask, learning_rates, val):    # several epochs, and each one's weights
        def one(state, planned):
            index, mask, learning_rate = planned
            state, losses = jax.lax.scan(functools.partial(step, learning_rate, X, Y), state, (index, mask))
            return state, (losses, validation(state[0], X, Y, val), state[0])
        return jax.lax.scan(one, state, (index, mask, learning_rates))

    return _Compiled(epoch), _Compiled(epochs)


def _use_compilation_cache(jax) -> None:
    """Point JAX's persistent compilation cache at ``<softctl's cache folder>/xla`` (what XLA
    compiled for the trainer is then loaded, not compiled again, by later processes: ~1.5 s ->
    ~0.3 s here), unless the cache is off (:func:`softctl.cache.cache_dir`) or JAX's own cache
    folder is set already (then it is left as the user set it)."""
    from softctl.cache import cache_dir
    folder = cache_dir()
    if folder is None or jax.config.jax_compilation_cache_dir:
        return
    xla = folder / "xla"
    try:
        xla.mkdir(parents=True, exist_ok=True)
    except OSError as exc:      # a file in its place: JAX would warn at every compile
        warnings.warn(f"softctl's cache cannot hold {xla} ({exc.strerror or exc}): XLA's programs are "
                      "compiled in each process", RuntimeWarning, stacklevel=3)
        return
    _drop_damaged_entries(xla)
    jax.config.update("jax_compilation_cache_dir", str(xla))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def _drop_damaged_entries(folder) -> None:
    """Remove each entry of JAX's cache in ``folder`` that does not decompress (truncated,
    empty, garbage, a folder in its place). JAX never overwrites an entry (its cache's ``put``
    keeps what is there), so a damaged one would fail to read, with a warning, and be compiled
    again in every process for ever; removed, the next compile writes it whole. The check is
    JAX's own decompression (a private function: where it has gone, nothing is checked).
    Every entry is read at each trainer start: cheap while the folder holds a few programs, and
    JAX never prunes it, so a long-used cache makes it slower (docs/performance.md)."""
    try:
        from jax._src.compilation_cache import decompress_executable
    except ImportError:
        return
    if not folder.is_dir():
        return
    for entry in folder.glob("*-cache"):
        try:
            if entry.is_file() and len(decompress_executable(entry.read_bytes())) > 8:  # time + program
                continue
        except Exception:       # whatever the decompressor raises on a damaged stream
            pass
        try:
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
            entry.with_name(entry.name[: -len("-cache")] + "-atime").unlink(missing_ok=True)
        except OSError:         # a read-only folder: JAX reads it as it is, and warns
            pass


class _Compiled:
    """A jitted JAX function, compiled ahead of its first call for each ``shapes`` (the
    caller's key for its arguments' shapes and dtypes: cheaper than JAX's own look-up's ~60 us),
    the compiling counted in :func:`softctl._jit.compile_seconds`."""

    def __init__(self, jitted):
        self.jitted, self.by_shape = jitted, {}

    def __call__(self, shapes, *args):
        compiled = self.by_shape.get(shapes)
        if compiled is None:
            start = time.perf_counter()
            compiled = self.by_shape[shapes] = self.jitted.lower(*args).compile()
            count_compile_seconds(time.perf_counter() - start)
        return compiled(*args)


# an epoch of fewer Adam steps than this shares its program's call with the next ones (a call costs
# ~0.25 ms here, RNN_100's one-batch epoch ~1 ms): as many epochs as make about this many steps
_STEPS_PER_CALL = 8


class _JaxEpochs(_Epochs):
    """Adam in JAX, each epoch one compiled program (:func:`_jax_programs`), or several short
    epochs one program (:meth:`epochs`)."""

    _rate: float                        # Adam's rate, on the host (:meth:`_use_rate`)

    def __init__(self, model, X, Y, learning_rate: float, dtype):
        import jax
        self._jax = jax
        self.model, self.dtype = model, dtype
        self._epoch, self._several = _jax_programs()
        np_dtype = np.float64 if str(dtype).endswith("float64") else np.float32
        self._np_dtype = np_dtype
        with self._precision():
            self._setup(model, X, Y, learning_rate)

    def _precision(self):
        """JAX's 64-bit mode for a float64 run (off by default in JAX), else nothing."""
        return self._jax.enable_x64(True) if self._np_dtype is np.float64 else contextlib.nullcontext()

    def _on_device(self, array, dtype=None):
        """``array`` converted on the host, then put on the device as it is: ``jnp.asarray`` to
        another dtype and ``jnp.zeros_like`` are eager XLA operations, each compiled at its first
        use of a shape, which took ~0.2 s of a process's first training (not counted as compiling)."""
        return self._jax.device_put(np.asarray(array, self._np_dtype if dtype is None else dtype))

    def _setup(self, model, X, Y, learning_rate) -> None:
        self.X, self.Y = self._on_device(X), self._on_device(Y)
        host = {k: v.detach().cpu().numpy() for k, v in model.state_dict().items()}
        p = {k: self._on_device(v) for k, v in host.items()}
        zeros = {k: self._on_device(np.zeros(v.shape)) for k, v in host.items()}
        self.state = (p, zeros, zeros, self._on_device(0.0))
        self._use_rate(learning_rate)
        self._val: Any = None               # the validation indices, on the device at first use
        self._shapes = (self.X.shape, self.Y.shape, tuple((k, v.shape) for k, v in p.items()),
                        np.dtype(self._np_dtype).str)

    @staticmethod
    def _batch_shape(n: int, batch_size: int) -> tuple[int, int]:
        """(batches, rows) of an epoch over ``n`` sequences: one batch of the whole set is not
        padded past it."""
        batch_size = min(batch_size, n)
        return -(-n // batch_size), batch_size

    def _batches(self, perm, batch_size: int):
        """The epoch's mini-batches: indices and mask (1 real, 0 padding), each (batches, rows)."""
        perm = np.asarray(perm)
        n = len(perm)
        batches, batch_size = self._batch_shape(n, batch_size)
        index = np.zeros(batches * batch_size, dtype=np.int32)       # the last batch padded
        index[:n] = perm
        mask = np.zeros(batches * batch_size, dtype=self._np_dtype)
        mask[:n] = 1.0
        return index.reshape(batches, -1), mask.reshape(batches, -1)

    def _validation_indices(self, val):
        if self._val is None:
            self._val = self._on_device(val, np.int32)
        return self._val

    def epoch(self, perm, batch_size: int, val) -> tuple[float, float]:
        index, mask = self._batches(perm, batch_size)
        with self._precision():
            self.state, losses, val_loss = self._epoch(self._shapes + index.shape + (len(val),), self.state,
                                                       self.X, self.Y, index, mask, self.learning_rate,
                                                       self._validation_indices(val))
        return float(np.asarray(losses, dtype=float).sum()) / len(perm), float(val_loss)

    def epochs(self, plan, batch_size: int, val):
        """:meth:`_Epochs.epochs`; epochs of fewer than ``_STEPS_PER_CALL`` steps run several to a
        program's call (the same arithmetic as one at a time: a test). The epochs a call runs past
        the stopping point are thrown away, as are the plan's entries drawn for them."""
        plan = iter(plan)
        first = next(plan, None)
        if first is None:
            return
        plan = itertools.chain([first], plan)
        k = max(1, _STEPS_PER_CALL // self._batch_shape(len(first[0]), batch_size)[0])   # the same each epoch
        if k == 1:
            yield from super().epochs(plan, batch_size, val)
            return
        for planned in iter(lambda: list(itertools.islice(plan, k)), []):
            yield from self._run_several(planned, k, batch_size, val)

    def _run_several(self, planned, k: int, batch_size: int, val):
        real = len(planned)                 # the plan's last call may be short: padded, one program shape
        planned = planned + planned[-1:] * (k - real)
        rates = []
        for _, learning_rate in planned:
            self._rate = self._rate if learning_rate is None else learning_rate
            rates.append(self._rate)
        batches = [self._batches(perm, batch_size) for perm, _ in planned]
        index, mask = np.stack([i for i, _ in batches]), np.stack([m for _, m in batches])
        with self._precision():
            self.state, (losses, val_losses, weights) = self._several(
                self._shapes + index.shape + (len(val),), self.state, self.X, self.Y, index, mask,
                self._on_device(rates), self._validation_indices(val))
        self._use_rate(self._rate)          # the rate the plan has reached, for what follows
        losses, val_losses = np.asarray(losses, dtype=float), np.asarray(val_losses)
        weights = {name: np.asarray(w) for name, w in weights.items()}       # views, no copies
        for j in range(real):
            yield (float(losses[j].sum()) / len(planned[j][0]), float(val_losses[j]),
                   functools.partial(_epoch_weights, weights, j))

    def set_learning_rate(self, learning_rate: float) -> None:
        self._use_rate(learning_rate)

    def _use_rate(self, learning_rate: float) -> None:
        """Adam's rate from now on: ``_rate`` on the host, ``learning_rate`` on the device."""
        self._rate = learning_rate
        with self._precision():
            self.learning_rate = self._on_device(learning_rate)

    def weights(self):
        return self.state[0]                # immutable arrays: no copy needed

    def finish(self, weights) -> None:
        torch = _torch()
        self.model.to(self.dtype).load_state_dict({k: torch.tensor(np.asarray(v)) for k, v in weights.items()})


def _epoch_weights(weights: dict, j: int) -> dict:
    """Epoch ``j``'s weights (copies) out of several epochs' stacked ones."""
    return {name: w[j].copy() for name, w in weights.items()}


def train_network(X: np.ndarray, Y: np.ndarray, input_size: int, output_size: int, *, hidden: int,
                  layers: int, learning_rate: float, batch_size: int, max_epochs: int, patience: int,
                  validation_fraction: float, seed: int, trainer: str | None = None,
                  dtype: str = "float32", schedule: str = "constant"):
    """Train a fresh network (:func:`make_network`, seeded) on scaled sequences ``X``
    (N, 5, input_size) and actions ``Y`` (N, output_size) with ``trainer`` (module docstring;
    :func:`resolve_trainer`); return it with its best validation loss's weights (float32),
    and a :class:`TrainingReport`. ``dtype="float64"`` trains in double precision (the tests'
    cross-check of the trainers). ``schedule`` sets Adam's learning rate epoch by epoch
    (:func:`learning_rate_at`)."""
    torch = _torch()
    trainer = resolve_trainer(trainer)
    if dtype not in ("float32", "float64"):
        raise ValueError(f"dtype must be 'float32' or 'float64', not {dtype!r}")
    _check_schedule(schedule)               # before training, not at its first epoch
    model = make_network(input_size, output_size, hidden, layers, seed)
    gen = torch.Generator().manual_seed(seed)
    order = torch.randperm(len(X), generator=gen)
    n_val = validation_count(len(X), validation_fraction)
    val, train = order[:n_val], order[n_val:]
    epochs_of = _JaxEpochs if trainer == "jax" else _TorchEpochs
    run = epochs_of(model, X, Y, learning_rate, getattr(torch, dtype))
    start = time.perf_counter()
    best, best_weights, best_epoch, stale, epoch = np.inf, None, 0, 0, 0
    train_loss = np.nan
    plan = ((train[torch.randperm(len(train), generator=gen)],          # drawn as the trainer needs them
             None if schedule == "constant" else learning_rate_at(schedule, learning_rate, e, max_epochs))
            for e in range(1, max_epochs + 1))
    for epoch, (loss, val_loss, weights) in enumerate(run.epochs(plan, batch_size, val), 1):
        train_loss = loss
        if val_loss < best - 1e-7:
            best, best_weights, best_epoch, stale = val_loss, weights(), epoch, 0
        else:
            stale += 1
            if stale >= patience:
                break
    run.finish(best_weights)
    return model, TrainingReport(epoch, best_epoch, train_loss, best, time.perf_counter() - start, trainer)
