"""Radau IIA over one period with a fixed number of Newton steps: a step made for optimisers.

The simulator's step (:func:`softctl.models.plant._step_function`) solves the same collocation
equations with CasADi's rootfinder, to a tolerance, and an optimiser differentiates it through
that rootfinder. Here the equations are written out and solved by a fixed number of exact
Newton steps from an explicit guess, as acados's IRK integrator does
(``sim_method_newton_iter``), and the step's Jacobians come by the implicit function theorem
from the last Newton matrix: a plain function of linear solves, which compiles to C, the same
numbers as the rootfinder's to the Newton steps' accuracy. The solves go block by block
through the Newton matrix's block triangular form (:func:`block_solve`), where its blocks are
small; how much that saves is in ``docs/performance.md``.

The equations, with the 3-stage Radau IIA tableau ``(A, c)`` (Hairer & Wanner, Table IV.5.6;
``b`` is ``A``'s last row: stiffly accurate) and the model in semi-explicit DAE form
``xdot = ode(x, z)``, ``0 = alg(x, z)``::

    X_i = x + dt * sum_j A_ij K_j                                   i = 1, 2, 3
    r(w) = [K_i - ode(X_i, Z_i, a, p);  alg(X_i, Z_i, a, p)]_i = 0, w = [K_1 K_2 K_3  Z_1 Z_2 Z_3]
    x+ = X_3 = x + dt * sum_j A_3j K_j

from ``K_i = xdot(x, a, p)``, ``Z_i = 0``. Each Newton step solves ``dr/dw dw = -r``. The last
one solves the Jacobian's system with ``dr/d(x, a)`` beside ``r``, so that one factorisation
gives both the last step and the sensitivities ``dw/d(x, a) = -(dr/dw)^-1 dr/d(x, a)``
(evaluated one Newton step before the end: their error is of the order of that step's).
How closely it agrees with the rootfinder's step for 3 and 4 steps is measured in
``docs/model_based.md``; ``tests/test_symbolic_model.py`` checks 4.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["LARGEST_SX_BLOCK", "RADAU_A", "block_solve", "radau_newton"]

_S6 = np.sqrt(6.0)
#: The 3-stage Radau IIA matrix: order 5, L-stable; its last row is ``b``.
RADAU_A = np.array([[(88 - 7 * _S6) / 360, (296 - 169 * _S6) / 1800, (-2 + 3 * _S6) / 225],
                    [(296 + 169 * _S6) / 1800, (88 + 7 * _S6) / 360, (-2 - 3 * _S6) / 225],
                    [(16 - _S6) / 36, (16 + _S6) / 36, 1 / 9]])


#: The largest diagonal block (rows) of a Newton matrix's block triangular form that
#: :func:`block_solve` factorises as SX; a model with a larger one is solved by CasADi's sparse
#: QR instead (a dense SX QR grows as the block's cube, in instructions and in compile time).
LARGEST_SX_BLOCK = 40


def block_solve(J: ca.SX, B: ca.SX) -> ca.SX:
    """``J^-1 B`` for a square SX ``J`` (n, n) and ``B`` (n, m), through ``J``'s block triangular
    form: block after block, each by CasADi's dense SX solve once those before it are substituted.

    Why not ``ca.solve(J, B)`` on the whole: CasADi's SX solve permutes ``J`` to its block
    triangular form but then factorises the whole permuted matrix, dense, and its sparse QR
    (the ``"qr"`` linsol) does not split it either. A model whose states feed one another one
    way (the manipulator's four chambers feed the bending, which never feeds them back) has
    small diagonal blocks: its 24 x 24 Newton matrix is four 3 x 3 blocks and two 6 x 6 ones.
    """
    n_blocks, rowperm, colperm, rowblock, colblock, _, _ = J.sparsity().btf()
    Jp, Bp = J[rowperm, colperm], B[rowperm, :]
    solved: dict[int, ca.SX] = {}
    for b in range(n_blocks):            # CasADi's form is lower block triangular: forward
        rows = slice(rowblock[b], rowblock[b + 1])
        if Jp[rows, colblock[b + 1]:].nnz():
            raise RuntimeError("block_solve: the block triangular form is not lower triangular")
        rhs = Bp[rows, :]
        for c, part in solved.items():
            coupling = Jp[rows, colblock[c]: colblock[c + 1]]
            if coupling.nnz():
                rhs = rhs - ca.mtimes(coupling, part)
        solved[b] = ca.solve(Jp[rows, colblock[b]: colblock[b + 1]], rhs)
    Xp = ca.vertcat(*[solved[b] for b in range(n_blocks)])
    X = ca.SX.zeros(Xp.shape)
    X[colperm, :] = Xp
    return X


def largest_block(J: ca.Sparsity) -> float:
    """The rows of the largest diagonal block of ``J``'s block triangular form; ``inf`` if a
    block is not square (``J`` is structurally singular: :func:`block_solve` cannot split it)."""
    _, _, _, rowblock, colblock, _, _ = J.btf()
    if list(rowblock) != list(colblock):
        return float("inf")
    return float(np.max(np.diff(rowblock))) if len(rowblock) > 1 else 0.0


def radau_newton(model, dt: float, newton_steps: int = 3) -> tuple[ca.Function, ca.Function]:
    """``(F, linearisation)`` of ``model`` (a :class:`~softctl.models.SymbolicModel`) over ``dt``
    (s) by ``newton_steps`` Newton steps (module docstring).

    ``F(x, a, p) -> x_next`` and ``linearisation(x, a, p) -> (x_next, A, B)``, ``A = dx+/dx``
    (nx, nx) and ``B = dx+/da`` (nx, na), dense. No rootfinder: they compile to C whole
    (:func:`softctl._jit.jit`). Where the Newton matrix's largest diagonal block has at most
    :data:`LARGEST_SX_BLOCK` rows, both are SX functions with :func:`block_solve`'s solves;
    otherwise MX functions of SX pieces and CasADi's sparse QR (``"qr"``).
    """
    if int(newton_steps) != newton_steps or newton_steps < 1:
        raise ValueError(f"newton_steps must be a whole number >= 1, got {newton_steps!r}")
    nx, nz, na, n_p = model.x.numel(), model.z.numel(), model.a.numel(), model.p.numel()
    x, a, p = ca.SX.sym("x", nx), ca.SX.sym("a", na), ca.SX.sym("p", n_p)
    dae = ca.Function("dae", [model.x, model.z, model.a, model.p], [model.ode, model.alg])
    K, Z = ca.SX.sym("K", nx, 3), ca.SX.sym("Z", nz, 3)
    rows_k, rows_z = [], []
    for i in range(3):
        ode, alg = dae(x + dt * ca.mtimes(K, ca.DM(RADAU_A[i])), Z[:, i], a, p)
        rows_k.append(K[:, i] - ode)
        rows_z.append(alg)
    r = ca.vertcat(*rows_k, *rows_z)
    w = ca.vertcat(ca.vec(K), ca.vec(Z))
    jacobian = ca.jacobian(r, w)
    residual = ca.Function("irk_residual", [w, x, a, p], [r, jacobian, ca.jacobian(r, ca.vertcat(x, a))])
    explicit = ca.Function("xdot", [model.x, model.a, model.p], [model.xdot])
    last = ca.horzcat(ca.DM(np.kron(RADAU_A[2], np.eye(nx))), ca.DM.zeros(nx, 3 * nz))   # x+ = x + dt last @ w

    if largest_block(jacobian.sparsity()) <= LARGEST_SX_BLOCK:
        xs, as_, ps, solve = x, a, p, block_solve
    else:
        xs, as_, ps = ca.MX.sym("x", nx), ca.MX.sym("a", na), ca.MX.sym("p", n_p)

        def solve(J, B):
            return ca.solve(J, B, "qr")
    wk = ca.vertcat(ca.repmat(explicit(xs, as_, ps), 3, 1), ca.repmat(ca.DM.zeros(nz), 3, 1))
    for _ in range(int(newton_steps) - 1):
        rk, Jk, _ = residual(wk, xs, as_, ps)
        wk = wk - solve(Jk, rk)
    rk, Jk, D = residual(wk, xs, as_, ps)
    # F alone takes the last step by itself; the linearisation solves for the step and
    # dw/d(x, a) together, by one factorisation
    # cse: the Newton steps repeat the model's subexpressions, which CasADi does not merge
    # unless asked (a third fewer instructions on the finger)
    F = ca.Function("F", [xs, as_, ps], [xs + dt * ca.mtimes(last, wk - solve(Jk, rk))],
                    ["x", "a", "p"], ["x_next"], {"cse": True})
    solved = solve(Jk, ca.horzcat(rk, D))
    x_next = xs + dt * ca.mtimes(last, wk - solved[:, 0])
    J = ca.horzcat(ca.DM.eye(nx), ca.DM.zeros(nx, na)) - dt * ca.mtimes(last, solved[:, 1:])
    linearisation = ca.Function("linearisation", [xs, as_, ps],
                                [x_next, ca.densify(J[:, :nx]), ca.densify(J[:, nx:])],
                                ["x", "a", "p"], ["x_next", "A", "B"], {"cse": True})
    return F, linearisation
