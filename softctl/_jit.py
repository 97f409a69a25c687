"""CasADi functions compiled to C through the system's C compiler (CasADi's JIT, the
``shell`` compiler), with a fallback: where no compiler works, the function stays in
CasADi's virtual machine and a warning says so. Used by the RNN's control step
(:mod:`softctl.controllers.rnn`) and by the QP layer's data (:mod:`softctl.solvers.qp`)."""

from __future__ import annotations

import os
import tempfile
import warnings
from collections.abc import Sequence

import casadi as ca

__all__ = ["jit"]


def jit(f: ca.Function, flag_sets: Sequence[dict], what: str, *, stacklevel: int = 3) -> ca.Function:
    """``f`` compiled to C (compiled now, not on its first call) with the first of
    ``flag_sets`` that works (each a dict of the shell compiler's ``compiler_flags`` and
    ``linker_flags``), or ``f`` itself where none does, with a ``RuntimeWarning`` naming
    ``what`` and the error. The compiled function has ``f``'s inputs and outputs and a name
    ending in ``_c``. The generated C and the compiler's objects go to the temporary folder
    (``tempfile.gettempdir()``), never the working one, and are removed once loaded."""
    folder = tempfile.gettempdir() + os.sep
    symbol = ca.MX.sym if f.is_a("MXFunction") else ca.SX.sym
    args = [symbol(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    error = ""
    for flags in flag_sets:
        try:
            jitted = ca.Function(f.name() + "_c", args, f.call(args),
                                 {"jit": True, "compiler": "shell", "jit_cleanup": True,
                                  "jit_name": "softctl_jit", "jit_temp_suffix": True,
                                  "jit_options": {**flags, "verbose": False, "directory": folder}})
            jitted(*[ca.DM.zeros(f.sparsity_in(i)) for i in range(f.n_in())])    # compile now
            return jitted
        except Exception as exc:       # no C compiler, or CasADi's JIT unavailable here
            error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    warnings.warn(f"{what} runs in CasADi's virtual machine (slower): compiling it failed ({error})",
                  RuntimeWarning, stacklevel=stacklevel)
    return f
