"""Training of the RNN baseline's network in PyTorch (the ``rnn`` extra); inference is
:mod:`softctl.controllers.rnn`'s, in CasADi.

The network is ``LSTM(ds + da, hidden, num_layers=layers)`` then ``Linear(hidden, da)``
on the last step's output (eq. 2.5); it is trained on sequences rescaled to [-1, 1]
with MSE loss, Adam, mini-batches, and early stopping on a seeded validation
split, deterministic on the CPU for a given seed.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from .._optional import require

__all__ = ["SEQUENCE_LENGTH", "TrainingReport", "make_network", "sequences", "train_network"]

SEQUENCE_LENGTH = 5


def _adam_options(torch) -> dict:
    """Adam's fused kernel (one C++ loop over every parameter; on the CPU from PyTorch 2.4):
    the default single-tensor implementation loops in Python and took 28 % of each step.
    The same arithmetic: the same epochs and validation loss were measured with and without."""
    major, minor = (int(v) for v in torch.__version__.split(".")[:2])
    return {"fused": True} if (major, minor) >= (2, 4) else {}


def _torch():
    return require("torch")


@dataclass
class TrainingReport:
    epochs: int
    best_epoch: int
    train_loss: float
    validation_loss: float
    seconds: float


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


def train_network(X: np.ndarray, Y: np.ndarray, input_size: int, output_size: int, *, hidden: int,
                  layers: int, learning_rate: float, batch_size: int, max_epochs: int, patience: int,
                  validation_fraction: float, seed: int):
    """Train a fresh network (:func:`make_network`, seeded) on scaled sequences ``X``
    (N, 5, input_size) and actions ``Y`` (N, output_size); return it with its best
    validation loss's weights, and a :class:`TrainingReport`."""
    torch = _torch()
    model = make_network(input_size, output_size, hidden, layers, seed)
    Xs = torch.tensor(X, dtype=torch.float32)
    Ys = torch.tensor(Y, dtype=torch.float32)
    gen = torch.Generator().manual_seed(seed)
    order = torch.randperm(len(Xs), generator=gen)
    n_val = max(1, int(round(validation_fraction * len(Xs))))
    val, train = order[:n_val], order[n_val:]
    optimiser = torch.optim.Adam(model.parameters(), lr=learning_rate, **_adam_options(torch))
    loss_fn = torch.nn.MSELoss()
    best, best_state, best_epoch, stale, epoch = np.inf, None, 0, 0, 0
    train_loss = np.nan
    for epoch in range(1, max_epochs + 1):
        model.train()
        perm = train[torch.randperm(len(train), generator=gen)]
        total = 0.0
        for i in range(0, len(perm), batch_size):
            idx = perm[i: i + batch_size]
            optimiser.zero_grad()
            loss = loss_fn(model(Xs[idx]), Ys[idx])
            loss.backward()
            optimiser.step()
            total += loss.item() * len(idx)
        train_loss = total / len(perm)
        model.eval()
        with torch.no_grad():
            val_loss = loss_fn(model(Xs[val]), Ys[val]).item()
        if val_loss < best - 1e-7:
            best, best_state, best_epoch, stale = val_loss, copy.deepcopy(model.state_dict()), epoch, 0
        else:
            stale += 1
            if stale >= patience:
                break
    model.load_state_dict(best_state)
    return model, TrainingReport(epoch, best_epoch, train_loss, best, 0.0)
