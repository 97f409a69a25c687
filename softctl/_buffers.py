"""CasADi functions evaluated through their buffer interface, on numpy arrays bound once.

``f(x)`` from Python converts every argument and result on every call (about 15 us);
:func:`bind` instead points ``f``'s inputs and outputs at the memory of numpy arrays, once,
so that a call costs ``f``'s own time and about 0.1 us: the caller writes the inputs into
its arrays, calls ``evaluate()``, and reads the outputs from its arrays. Used by every fast
path that evaluates a CasADi function at each step: the plants' steps, the QP layer's data
and checks, AdapJ's and the Jacobian's fused steps, the RNN's control step and the LM
window step.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import casadi as ca
import numpy as np

__all__ = ["bind"]


def bind(f: ca.Function, inputs: Sequence[np.ndarray], outputs: Sequence[np.ndarray]) -> tuple[object, Callable[[], None]]:
    """``(buffer, evaluate)``: ``f``'s buffer with input ``i`` bound to ``inputs[i]`` and output
    ``i`` to ``outputs[i]``, each array's own memory in the order it lies (CasADi reads and
    writes a flat column-major vector: an (r, c) argument is a Fortran-order array, or a
    C-order (c, r) one). Keep ``buffer`` and the arrays alive while ``evaluate`` is used: CasADi
    keeps their addresses, not references to them. An array that is
    not contiguous float64 raises ``ValueError``: binding it would give CasADi a copy."""
    buffer, evaluate = f.buffer()
    for setter, arrays in ((buffer.set_arg, inputs), (buffer.set_res, outputs)):
        for i, array in enumerate(arrays):
            if array.dtype != np.float64 or not (array.flags.c_contiguous or array.flags.f_contiguous):
                raise ValueError(f"{f.name()}: argument {i} must be a contiguous float64 array")
            setter(i, memoryview(array.reshape(-1, order="A")))     # a view: the same memory
    return buffer, evaluate
