"""Where the RNN's training time goes: a profile of the tuned finger recipe's compiled epochs.

    python benchmarks/profile_rnn_training.py            # ~40 s
    python benchmarks/profile_rnn_training.py --keep DIR # also keep the trace (open it in ui.perfetto.dev)

The RNN's training (issue 16's "RNN training, 5000 samples" row) runs each epoch as one XLA
program (:mod:`softctl.controllers.rnn_training`), so ``python -m cProfile`` sees one call an
epoch and nothing inside it. This benchmark looks inside, three ways, on ``softctl run``'s
path (``make_controller("rnn", finger, data=...)``, the tuned options; only ``batch_size`` and
``max_epochs`` set here: ``RNN.fit`` as ``make_controller`` calls it):

1. **Batch size.** An epoch over the same 3996 training sequences in mini-batches of 8 .. 256
   (8 epochs each, the median of 3 trainings): the rows are the same at every batch size, the
   number of Adam steps is not. A least-squares fit of ``epoch = a x steps + C`` over the
   batches up to the tuned 32 splits the tuned recipe's epoch (125 steps of 32) into what every
   step costs whatever its size (``a``: the ~200 operations a step's program runs, each
   dispatched, the small ones' whole cost) and the rest (``C``: the rows' arithmetic and the
   validation loss). Past 32 a row's cost changes with the step's size, and the fit is not made there.
2. **XLA's own profile** (:func:`jax.profiler.trace`, its Perfetto trace read here) of 4 epochs
   of the tuned recipe: every operation of the epoch's program, by kind, per Adam step. The
   profiler slows the epoch (both times are printed): it adds to each operation, so the shares
   of the many small ones are read high and the products' share low.
3. **The products alone.** The tuned recipe's whole training (its epochs, its time), and a
   program of nothing but its matrix products (the same shapes, as many a step, and the validation
   loss's), timed epoch for epoch: what the training would take if nothing but its products cost
   anything. Twice: a step's products free to run at once (on both cores), and one after another.
   A step's are mostly one after another: the time steps of each layer, the layers, then the
   backward pass in reverse; only its weights' gradients can run beside the rest.

The machine is shared and noisy: read the figures against each other within the run.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import os
import re
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

import softctl
from softctl.controllers import RNN
from softctl.controllers.defaults import RNN_DEFAULTS
from softctl.controllers.rnn_training import SEQUENCE_LENGTH, sequences, validation_count
from softctl.experiment import reading, tuned
from softctl.models import PseudoRigidFinger

BATCHES = (8, 16, 32, 64, 128, 256)


def recipe(finger) -> dict:
    """The RNN's options for the finger's reading: its defaults, with the tuned ones over them."""
    return {"batch_size": RNN_DEFAULTS.batch_size, "hidden": RNN_DEFAULTS.hidden, "layers": RNN_DEFAULTS.layers,
            **tuned(reading(finger), "rnn")}

# an operation of the epoch's program, by its name in XLA's trace (the name of its fusion or thunk)
KINDS = (("matrix products (dot, YNNPACK fusions)", re.compile(r"^(dot|dot_general|ynn_fusion)\b")),
         ("data movement (copy, concatenate, pad, gather, slice)",
          re.compile(r"^(copy|concatenate|pad|gather|slice|bitcast|dynamic)")),
         ("elementwise (gates, loss, Adam's update: loop fusions)", re.compile(r"^(\w+_fusion|wrapped_)")),
         ("other operations", re.compile(r"^(?!while)[a-z][a-z0-9_\-]*\.\d+$")))   # an HLO name: word.N


def epoch_seconds(finger, data, batch_size: int, epochs: int) -> tuple[float, int]:
    """A new training's seconds per epoch (its ``fit_time_ms``, compiling apart) and its epochs:
    ``RNN.fit`` with the reading's tuned options, as ``make_controller`` calls it (which keeps a
    network it trained for the rest of the process: here each call trains)."""
    options = {**recipe(finger), "batch_size": batch_size, "max_epochs": epochs}
    rnn = RNN.fit(data, RNN_DEFAULTS.n_samples, seed=0, **options)
    return rnn.report.seconds / rnn.report.epochs, rnn.report.epochs


def batch_sweep(finger, data, epochs: int = 8, repeats: int = 3) -> None:
    tuned_batch = recipe(finger)["batch_size"]
    n_train, _ = split(data)
    rows = []
    print(f"1. Epoch time against batch size ({epochs} epochs a training, the median of {repeats} trainings)")
    print(f"{'batch':>7} {'steps':>6} {'ms/epoch':>9} {'us/step':>8}")
    for batch in BATCHES:
        seconds = statistics.median(epoch_seconds(finger, data, batch, epochs)[0] for _ in range(repeats))
        steps = -(-n_train // batch)
        rows.append((steps, seconds))
        print(f"{batch:>7} {steps:>6} {seconds * 1e3:>9.2f} {seconds / steps * 1e6:>8.1f}")
    steps, seconds = np.array(rows, dtype=float).T
    small = np.array(BATCHES) <= tuned_batch     # where a row's arithmetic costs about the same at each size
    (a, C), *_ = np.linalg.lstsq(np.column_stack([steps[small], np.ones(small.sum())]), seconds[small], rcond=None)
    tuned_steps = -(-n_train // tuned_batch)
    epoch = a * tuned_steps + C
    print(f"the fastest epoch: batch {BATCHES[int(np.argmin(seconds))]}")
    print(f"fit over batches <= {tuned_batch}: epoch = a x steps + C, a = {a * 1e6:.0f} us a step whatever its "
          f"size, C = {C * 1e3:.1f} ms an epoch for its rows")
    print(f"the tuned recipe's epoch ({tuned_steps} steps of {tuned_batch}): {epoch * 1e3:.1f} ms = "
          f"{a * tuned_steps * 1e3:.1f} ms of steps as steps ({a * tuned_steps / epoch:.0%}) + "
          f"{C * 1e3:.1f} ms of rows ({C / epoch:.0%})\n")


def split(data) -> tuple[int, int]:
    """The finger's training and validation sequences, as many as
    :func:`softctl.controllers.rnn_training.train_network` makes of them."""
    n = len(sequences(data.s, data.a)[0])
    n_val = validation_count(n, RNN_DEFAULTS.validation_fraction)
    return n - n_val, n_val


def xla_profile(finger, data, folder: Path, keep: bool, epochs: int = 4) -> None:
    import jax
    tuned_batch = recipe(finger)["batch_size"]
    epoch_seconds(finger, data, tuned_batch, 1)              # compiled before the trace
    plain, _ = epoch_seconds(finger, data, tuned_batch, epochs)
    options = jax.profiler.ProfileOptions()
    options.python_tracer_level = 0       # Python's calls would crowd out XLA's operations
    with jax.profiler.trace(str(folder), create_perfetto_trace=True, profiler_options=options):
        profiled, ran = epoch_seconds(finger, data, tuned_batch, epochs)
    trace = next(folder.rglob("perfetto_trace.json.gz"))
    events = json.load(gzip.open(trace))
    events = events["traceEvents"] if isinstance(events, dict) else events
    spans = [e for e in events if e.get("ph") == "X" and "dur" in e]
    loops = [e for e in spans if e["name"].startswith("while")]
    loop_us = sum(e["dur"] for e in loops)
    steps = ran * -(-split(data)[0] // tuned_batch)
    by_kind = collections.defaultdict(lambda: [0.0, 0])
    ops_us = 0.0
    for e in spans:                       # the epoch programs' operations (the validation loss's too)
        name = e["name"]
        kind = next((label for label, pattern in KINDS if pattern.match(name)), None)
        if kind is None:
            continue
        by_kind[kind][0] += e["dur"]
        by_kind[kind][1] += 1
        ops_us += e["dur"]
    if not ops_us:
        raise SystemExit(f"no XLA operation found in the trace {trace}: this JAX's profiler names them "
                         "otherwise than KINDS expects")
    print(f"2. XLA's profile of {ran} epochs of the tuned recipe ({steps} Adam steps): an epoch "
          f"{plain * 1e3:.1f} ms unprofiled, {profiled * 1e3:.1f} ms profiled")
    print(f"{'operations':<56} {'per step':>9} {'us/step':>8} {'share':>6}")
    for label, _ in KINDS:
        us, count = by_kind[label]
        print(f"{label:<56} {count / steps:>9.1f} {us / steps:>8.1f} {us / ops_us:>6.0%}")
    print(f"{'all of them (the while loops: ' + format(loop_us / steps, '.1f') + ' us a step)':<56} "
          f"{sum(c for _, c in by_kind.values()) / steps:>9.1f} {ops_us / steps:>8.1f}")
    if keep:
        print(f"trace: {trace} (ui.perfetto.dev opens it)")


def products(rows: int, n_in: int, hidden: int, layers: int, n_out: int, length: int, train: bool):
    """The matrix products (M, K, N) of one pass of ``rows`` sequences through the network, as
    the epoch's program runs them (:func:`softctl.controllers.rnn_training._jax_programs`'s
    ``forward``, XLA's merging of a weight's gradients over the time steps into one product):
    forward, and with ``train`` its gradient (the data's own gradient left out)."""
    gates, out = 4 * hidden, []
    for layer in range(layers):
        n = n_in if layer == 0 else hidden
        out += [(rows * length, n, gates)] + [(rows, hidden, gates)] * (length - 1)
        if train:
            out += [(rows, gates, hidden)] * (length - 1) + [(gates, rows * (length - 1), hidden),
                                                             (gates, rows * length, n)]
            out += [(rows * length, gates, n)] if layer > 0 else []
    out += [(rows, hidden, n_out)] + ([(n_out, rows, hidden), (rows, n_out, hidden)] if train else [])
    return out


def products_floor(finger, data) -> None:
    """The tuned recipe's training with nothing but its matrix products: a program of only them,
    epoch for epoch, beside the training itself (its epochs), in the same run."""
    import jax
    import jax.numpy as jnp

    options = recipe(finger)
    rnn = RNN.fit(data, RNN_DEFAULTS.n_samples, seed=0, **options)
    epochs, (n_train, n_val) = rnn.report.epochs, split(data)
    batch = options["batch_size"]
    steps = -(-n_train // batch)
    network = dict(n_in=data.s.shape[1] + data.a.shape[1], hidden=options["hidden"], layers=options["layers"],
                   n_out=data.a.shape[1], length=SEQUENCE_LENGTH)
    step_products = products(batch, **network, train=True)
    val_products = products(n_val, **network, train=False)

    def flops(ps) -> int:
        return sum(2 * m * k * n for m, k, n in ps)

    rng = np.random.default_rng(0)

    def operands(ps):
        return [(jnp.asarray(rng.uniform(-1, 1, (m, k)), jnp.float32), jnp.asarray(rng.uniform(-1, 1, (k, n)), jnp.float32))
                for m, k, n in ps]

    def program(chained: bool):
        # each product's left operand takes a scalar in one element (an in-place update of a buffer
        # the loop carries), so that XLA can neither hoist a product out of the loop nor drop it:
        # the last step's (the step's products free to run at once, on both cores), or the product
        # before's (one after another, as a step's forward and backward mostly are)
        @jax.jit
        def epoch(train_ops, val_ops):
            def step(carry, _):
                lefts, s = carry
                new, total = [], jnp.float32(0)
                for a, (_, b) in zip(lefts, train_ops):
                    a = a.at[0, 0].set(total * 1e-30 + s if chained else s)
                    total = total + (a @ b)[0, 0]
                    new.append(a)
                return (new, total * 1e-30), None
            (_, s), _ = jax.lax.scan(step, ([a for a, _ in train_ops], jnp.float32(0)), None, length=steps)
            return s + sum(((a @ b)[0, 0] for a, b in val_ops), jnp.float32(0)) * 1e-30
        return epoch

    train_ops, val_ops = operands(step_products), operands(val_products)
    per_epoch = {}
    for chained in (False, True):
        epoch = program(chained)
        epoch(train_ops, val_ops).block_until_ready()
        times = []
        for _ in range(20):
            t = time.perf_counter()
            epoch(train_ops, val_ops).block_until_ready()
            times.append(time.perf_counter() - t)
        per_epoch[chained] = statistics.median(times)
    total = flops(step_products) * steps + flops(val_products)
    print(f"3. The products alone: {len(step_products)} a step ({flops(step_products) / 1e6:.2f} MFLOP) and "
          f"{len(val_products)} for the validation loss ({flops(val_products) / 1e6:.1f} MFLOP), "
          f"{total / 1e9:.2f} GFLOP an epoch")
    for chained, label in ((False, "a step's products at once"), (True, "one after another")):
        seconds = per_epoch[chained]
        print(f"a program of only them, {label}: {seconds * 1e3:.1f} ms an epoch ({total / seconds / 1e9:.0f} "
              f"GFLOP/s), {seconds * epochs:.2f} s for the training's {epochs} epochs")
    print(f"the training itself, in this run: {rnn.report.seconds:.2f} s; the goal: 3 s")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--keep", metavar="DIR", help="write the profiler's trace here (kept)")
    args = parser.parse_args(argv)
    os.environ["SOFTCTL_NO_CACHE"] = "1"          # train, not load an earlier training
    finger = PseudoRigidFinger()
    data = softctl.babble(finger, 5000, seed=0)
    start = time.perf_counter()
    batch_sweep(finger, data)
    if args.keep:
        folder = Path(args.keep)
        folder.mkdir(parents=True, exist_ok=True)
        xla_profile(finger, data, folder, keep=True)
    else:
        with tempfile.TemporaryDirectory() as folder:
            xla_profile(finger, data, Path(folder), keep=False)
    print()
    products_floor(finger, data)
    print(f"({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
