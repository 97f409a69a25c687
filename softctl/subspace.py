"""Subspace identification: a minimal innovations form, its noise model (``K``) estimated.

ARX's innovations form (:meth:`softctl.models.identified.InnovationsModel.from_arx`) fixes
``K = [I; 0]`` by its structure: its noise enters only as an output error one step ahead.
A rig whose disturbances are coloured (pressure fluctuations that persist for several
periods) needs the noise model estimated too. :func:`fit_subspace` fits::

    x_{t+1} = A x_t + B a_t + K e_t
    s_t     = C x_t + e_t,                e_t ~ N(0, Sigma)

with a state of dimension ``n`` chosen by the user (``softctl identify --structure subspace
--orders 2:6``), by the state-sequence route of the subspace methods (Van Overschee & De Moor,
*Subspace Identification for Linear Systems*, 1996, ch. 4; Ljung, *System Identification*,
sec. 10.6; MATLAB's ``n4sid``):

1. block Hankel matrices of ``horizon`` past and future samples; the future outputs projected
   obliquely onto the past along the future actions (a least-squares regression on both,
   keeping the past's part: the part of the future the past predicts);
2. its SVD: the first ``n`` directions span the state; the state sequence is the projection in
   that basis, a fixed linear map of each sample's past window (a finite-memory Kalman filter);
3. ``C`` by least squares of ``s_t`` on ``x_t`` (``D = 0``: a plant's ``s_t`` cannot see
   ``a_t``); the residuals are the innovations ``e_t``;
4. ``[A B K]`` by least squares of ``x_{t+1}`` on ``[x_t; a_t; e_t]`` (the innovations known, the
   state equation is linear in its matrices: the second step of Jansson's SSARX);
5. ``B`` again, by least squares of the one-step predictor's errors over the whole record with
   ``A``, ``C``, ``K`` held (the predictor is linear in ``B``): the finite-window state carries an
   error into step 4's ``B``, which this removes (on the test's truth, the action's impulse
   response's error fell by about half). ``Sigma`` is the covariance of the final one-step
   predictor's innovations over the record (step 3's residuals', if that predictor is unstable).

The state basis is arbitrary (any similarity ``T`` gives the same input-output behaviour), so
what a test or a user compares are the Markov parameters ``C A^j B`` and ``C A^j K``
(:func:`markov_parameters`), which do not depend on it.

``softctl identify --structure subspace`` scores each order as ARX's are: the held-out part's
first ``horizon`` samples set the state by the one-step predictor, then the free run from the
actions alone (:func:`free_run`).
"""

from __future__ import annotations

import numpy as np

from .models.identified import InnovationsModel

__all__ = ["fit_subspace", "predict", "free_run", "markov_parameters", "default_horizon"]


def default_horizon(n: int) -> int:
    """Past and future block rows for a state of dimension ``n``: ``max(2 n, 10)`` samples
    (long enough that the finite-memory state forgets its start, short enough to leave most
    columns of a few thousand samples)."""
    return max(2 * n, 10)


def _hankel(x: np.ndarray, first: int, rows: int, columns: int) -> np.ndarray:
    """Block Hankel: block row ``r``, column ``c`` holds ``x[first + r + c]`` (as a column)."""
    return np.vstack([x[first + r: first + r + columns].T for r in range(rows)])


def fit_subspace(s, a, n: int, dt: float, *, horizon: int | None = None, source: str = "") -> InnovationsModel:
    """The innovations form of order ``n`` (module docstring) of ``s`` (N + 1, ds) mm and ``a``
    (N, da), row ``t`` holding ``s_t`` and ``a_t`` (``a_t`` acts from ``t`` on); ``dt`` in s.

    Columns whose windows hold a missing measurement (NaN) are left out. ValueError when too
    few complete columns remain or ``n`` exceeds what the horizon can show."""
    s, a = np.asarray(s, dtype=float), np.asarray(a, dtype=float)
    if s.ndim != 2 or a.ndim != 2 or s.shape[0] != a.shape[0] + 1:
        raise ValueError(f"s must be (N + 1, ds) and a (N, da), got {s.shape} and {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("the actions must be finite")
    ds, da = s.shape[1], a.shape[1]
    i = default_horizon(n) if horizon is None else int(horizon)
    if n < 1 or n > i * ds:
        raise ValueError(f"a state of dimension {n} cannot be seen through {i} samples of {ds} outputs "
                         f"(at most {i * ds}); raise the horizon")
    y, u = s[:-1], a
    N = u.shape[0]
    j = N - 2 * i + 1                                  # columns: times k = i .. i + j - 1
    if j < 10 * (2 * i * (ds + da)):
        raise ValueError(f"{N} samples are too few for a horizon of {i} (need about "
                         f"{2 * i - 1 + 10 * 2 * i * (ds + da)})")
    Zp = np.vstack([_hankel(u, 0, i, j), _hankel(y, 0, i, j)])
    Uf, Yf = _hankel(u, i, i, j), _hankel(y, i, i, j)
    keep = np.isfinite(Zp).all(axis=0) & np.isfinite(Yf).all(axis=0)
    if keep.sum() < 10 * Zp.shape[0]:
        raise ValueError(f"{int(keep.sum())} complete windows of {2 * i} samples: too few (missing measurements?)")
    # 1. the oblique projection: Yf regressed on [Zp; Uf], the past's part kept
    regressors = np.vstack([Zp, Uf])[:, keep]
    L = np.linalg.lstsq(regressors.T, Yf[:, keep].T, rcond=None)[0].T
    Lp = L[:, :Zp.shape[0]]
    O = Lp @ Zp[:, keep]
    # 2. the state: the first n directions of O (the columns of Zp with a NaN get no state)
    U, S, _ = np.linalg.svd(O, full_matrices=False)
    M = (U[:, :n] / np.sqrt(S[:n])).T @ Lp            # x_k = M z_p(k), Gamma^+ O
    X = np.full((n, j), np.nan)
    past = np.isfinite(Zp).all(axis=0)
    X[:, past] = M @ Zp[:, past]
    times = np.arange(i, i + j)
    Y, Uk = y[times].T, u[times].T
    # 3. C from s_k = C x_k + e_k
    ok = np.isfinite(X).all(axis=0) & np.isfinite(Y).all(axis=0)
    C = np.linalg.lstsq(X[:, ok].T, Y[:, ok].T, rcond=None)[0].T
    E = Y - C @ X
    Sigma = np.atleast_2d(np.cov(E[:, ok], bias=True))
    # 4. [A B K] from x_{k+1} = A x_k + B a_k + K e_k
    pairs = ok[:-1] & np.isfinite(X[:, 1:]).all(axis=0)
    R = np.vstack([X[:, :-1], Uk[:, :-1], E[:, :-1]])[:, pairs]
    W = np.linalg.lstsq(R.T, X[:, 1:][:, pairs].T, rcond=None)[0].T
    A, B, K = W[:, :n], W[:, n:n + da], W[:, n + da:]
    # 5. B again, by the one-step predictor's errors over the whole record with A, C and K held
    # (linear in B): the state regression's B carries the finite-window state's error
    B, _ = _refit_b(A, C, K, y, u, n, da)
    # Sigma: the final predictor's innovations over the record (past its first horizon), unless
    # that predictor is unstable (A - K C with a pole outside the unit circle: a poor order), whose
    # errors grow without bound; then the state regression's residuals (step 3) stand
    if np.abs(np.linalg.eigvals(A - K @ C)).max() < 1:
        model = InnovationsModel(A, B, C, np.zeros((ds, da)), K, Sigma, dt)
        with np.errstate(over="ignore", invalid="ignore"):
            e = (s - predict(model, s, a)[0])[i:]
        e = e[np.isfinite(e).all(axis=1)]
        if len(e) > 10 * ds:
            Sigma = np.atleast_2d(np.cov(e.T, bias=True))
    return InnovationsModel(A, B, C, np.zeros((ds, da)), K, Sigma, dt,
                            source=source or f"subspace, n = {n}, horizon {i}")


def _refit_b(A, C, K, y, u, n, da):
    """``(B, x_0)`` by least squares of the one-step predictor's errors, ``A``, ``C``, ``K`` held.

    The predictor ``x+ = F x + B a + K s`` (``F = A - K C``) is linear in ``x_0`` and ``vec(B)``:
    ``s_hat_t = C F^t x_0 + C S_t vec(B) + C k_t``, with ``S_{t+1} = F S_t + a_t^T (x) I`` and
    ``k_{t+1} = F k_t + K s_t``: one regression over the whole record."""
    F = A - K @ C
    N, ds = u.shape[0], C.shape[0]
    ok = np.isfinite(y).all(axis=1)
    regressors = np.zeros((N, ds, n + n * da))
    known = np.zeros((N, ds))
    Fx, S, k = np.eye(n), np.zeros((n, n * da)), np.zeros(n)
    for t in range(N):
        regressors[t, :, :n], regressors[t, :, n:], known[t] = C @ Fx, C @ S, C @ k
        G = F if ok[t] else A               # a missing s_t: the state runs free, as predict() has it
        Fx = G @ Fx
        S = G @ S + np.kron(u[t][None, :], np.eye(n))        # d x / d vec(B), vec column-major
        k = G @ k + (K @ y[t] if ok[t] else 0.0)
    theta = np.linalg.lstsq(regressors[ok].reshape(-1, n + n * da), (y[ok] - known[ok]).reshape(-1),
                            rcond=None)[0]
    return theta[n:].reshape(da, n).T, theta[:n]


def predict(model: InnovationsModel, s, a, x0=None) -> tuple[np.ndarray, np.ndarray]:
    """The one-step predictor ``x_{t+1} = A x_t + B a_t + K (s_t - C x_t)`` over ``s`` (N + 1, ds)
    and ``a`` (N, da): ``(s_hat (N + 1, ds), x (N + 1, n))``, ``s_hat_t = C x_t`` predicted from
    the rows before ``t``. A missing ``s_t`` (NaN) is not corrected for: the state runs free."""
    s, a = np.asarray(s, dtype=float), np.asarray(a, dtype=float)
    x = np.zeros(model.A.shape[0]) if x0 is None else np.asarray(x0, dtype=float)
    xs, s_hat = np.empty((s.shape[0], x.size)), np.empty(s.shape)
    for t in range(s.shape[0]):
        xs[t], s_hat[t] = x, model.C @ x
        if t == a.shape[0]:
            break
        e = s[t] - s_hat[t]
        x = model.A @ x + model.B @ a[t] + (model.K @ e if np.isfinite(e).all() else 0.0)
    return s_hat, xs


def free_run(model: InnovationsModel, x0, a) -> np.ndarray:
    """``s`` (N + 1, ds) from state ``x0`` and actions ``a`` (N, da), no innovations."""
    x = np.asarray(x0, dtype=float)
    out = np.empty((a.shape[0] + 1, model.C.shape[0]))
    for t in range(a.shape[0] + 1):
        out[t] = model.C @ x
        if t < a.shape[0]:
            x = model.A @ x + model.B @ a[t]
    return out


def markov_parameters(model: InnovationsModel, count: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """``(C A^j B, C A^j K)`` for ``j < count``, shapes (count, ds, da) and (count, ds, ds): the
    action's and the innovation's impulse responses, the same in every state basis."""
    G, H = [], []
    power = np.eye(model.A.shape[0])
    for _ in range(count):
        G.append(model.C @ power @ model.B)
        H.append(model.C @ power @ model.K)
        power = model.A @ power
    return np.array(G), np.array(H)
