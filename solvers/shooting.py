"""Multiple shooting: the one transcription of a discrete step over a sequence of nodes.

Every problem in softctl that optimises over a trajectory of a model -- calibration
(:func:`softctl.models.calibrate`), moving-horizon estimation (:class:`softctl.estimators.MHE`)
and the optimal-control layer (:class:`softctl.solvers.OCP`) -- keeps a state at every node
and ties consecutive nodes by the step's defects::

    X[:, k + 1] - step(X[:, k], columns[k] ...) = 0,      k = 0 .. N - 1

so that a stiff or unstable model never has to be simulated over the whole sequence inside
the optimiser (Bock & Plitt 1984). :func:`defects` writes them, the step evaluated once per
node by ``casadi.Function.map``.

>>> import casadi as ca
>>> x, u = ca.MX.sym("x"), ca.MX.sym("u")
>>> F = ca.Function("F", [x, u], [0.5 * x + u])
>>> X, U = ca.MX.sym("X", 1, 4), ca.MX.sym("U", 1, 3)
>>> g = defects(F, X, U)
>>> gaps = ca.Function("g", [X, U], [g])
>>> gaps(ca.DM([[1, 1.5, 0.75, 0]]), ca.DM([[1, 0, 0]])).full().ravel().tolist()
[0.0, 0.0, -0.375]
"""

from __future__ import annotations

import casadi as ca

__all__ = ["defects"]


def defects(step: ca.Function, X, *columns, parallel: str = "serial", workers: int = 1):
    """``vec(X[:, 1:] - step(X[:, :-1], *columns))``: the shooting defects of ``N + 1`` nodes.

    Parameters
    ----------
    step : casadi.Function
        ``step(x, *args)`` -> ``x_next`` as its first output, ``x`` of ``nx`` entries.
    X : casadi.MX or SX, shape (nx, N + 1)
        The states at the nodes.
    *columns
        The other arguments of ``step``, each ``(n_i, N)`` (one column a step) or ``(n_i, 1)``
        (the same at every step); a number or a DM is broadcast the same way.
    parallel, workers : str, int
        ``casadi.Function.map``'s parallelisation (``"serial"``, ``"thread"`` with ``workers``).

    Returns
    -------
    casadi.MX or SX, shape (nx N, 1), node after node.
    """
    nx, N = X.shape[0], X.shape[1] - 1
    if N < 1:
        raise ValueError(f"shooting needs at least two nodes, got {X.shape[1]}")
    if step.sparsity_in(0).numel() != nx:
        raise ValueError(f"the step takes {step.sparsity_in(0).numel()} states, the nodes have {nx}")
    mapped = step.map(N, parallel, workers) if parallel != "serial" else step.map(N)
    nxt = mapped(X[:, :N], *columns)
    nxt = nxt[0] if isinstance(nxt, (list, tuple)) else nxt
    return ca.vec(X[:, 1:] - nxt[:nx, :])
