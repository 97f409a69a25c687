"""ARX identification scored the honest way: free-run simulation on held-out data, order selection.

>>> import softctl
>>> from softctl.models import PseudoRigidFinger
>>> dataset = softctl.babble(PseudoRigidFinger(), 1000, seed=0)
>>> report = identify(dataset, orders=(1, 2, 3), holdout=0.2)
>>> report["chosen"]["order"], [round(f, 1) for f in report["fit_percent_free_run"]]
(3, [96.5])

For each order ``k`` the model is ARX(k, k),
``s_{t+1} = sum_{i<k} Th_i s_{t-i} + sum_{j<k} Ps_j a_{t-j}``, fitted by least
squares on the first ``1 - holdout`` of the data (rows with a missing
measurement left out) and scored on the rest:

- **free-run fit**: the model simulated from the held-out part's first ``k``
  measurements with its recorded actions only, never corrected by a
  measurement: ``100 (1 - |y - y_sim| / |y - mean y|)`` per output (the
  measure of MATLAB's ``compare`` and ``softctl identify``). A model that
  only predicts one step ahead well scores low here;
- **one-step fit**: the same measure for the one-step-ahead prediction (which
  flatters a model: beside it, for reference);
- **residual whiteness**: the share of the one-step residuals' normalised
  autocorrelations at lags 1..20 inside the 99 % band ``+-2.58 / sqrt(N)``,
  per output (a white residual keeps about 99 % inside);
- **AIC** on the training data, ``N log det(Sigma) + 2 p``.

The order chosen is the one with the best mean held-out free-run fit (AIC
beside it, for reference). Its python-control ``StateSpace`` (input ``a``,
output ``s``; :func:`softctl.analysis.arx_system`) and ``TransferFunction``
come with the report.
"""

from __future__ import annotations

import numpy as np

from .analysis import arx_system
from .models.identified import InnovationsModel

__all__ = ["identify", "STRUCTURES", "model_name", "fit_arx", "simulate_arx", "fit_percent", "check_varies", "parse_orders", "signature"]

LAGS = 20


def parse_orders(text: str) -> list[int]:
    """``"1:3"`` -> [1, 2, 3]; ``"1,2,4"`` -> [1, 2, 4]."""
    try:
        if ":" in text:
            lo, hi = (int(x) for x in text.split(":"))
            orders = list(range(lo, hi + 1))
        else:
            orders = [int(x) for x in text.split(",")]
    except ValueError:
        raise ValueError(f"orders must look like 1:3 or 1,2,4, got {text!r}") from None
    if not orders or min(orders) < 1:
        raise ValueError(f"orders must be >= 1, got {text!r}")
    return orders


def _regressors(s, a, k):
    t = np.arange(k - 1, a.shape[0])
    Phi = np.hstack([s[t - i] for i in range(k)] + [a[t - j] for j in range(k)])
    return Phi, s[t + 1]


def fit_arx(s, a, k):
    """Least squares of ARX(k, k) on ``s`` (n + 1, ds), ``a`` (n, da): (Theta list, Psi list, W)."""
    ds, da = s.shape[1], a.shape[1]
    Phi, Y = _regressors(s, a, k)
    keep = np.isfinite(Phi).all(axis=1) & np.isfinite(Y).all(axis=1)
    if keep.sum() <= Phi.shape[1]:
        raise ValueError(f"{int(keep.sum())} complete samples are too few for ARX({k}, {k}) "
                         f"({Phi.shape[1]} unknowns per output)")
    W = np.linalg.lstsq(Phi[keep], Y[keep], rcond=None)[0]
    Theta = [W[i * ds:(i + 1) * ds].T for i in range(k)]
    Psi = [W[k * ds + j * da: k * ds + (j + 1) * da].T for j in range(k)]
    return Theta, Psi, W


def simulate_arx(Theta, Psi, s_start, a):
    """Free run: ``s`` (n + 1, ds) from the first ``k`` measurements ``s_start`` and actions ``a``
    (n, da), never corrected by a measurement."""
    k = len(Theta)
    out = np.empty((a.shape[0] + 1, s_start.shape[1]))
    out[:k] = s_start[:k]
    for t in range(k - 1, a.shape[0]):
        out[t + 1] = sum(Theta[i] @ out[t - i] for i in range(k)) + sum(Psi[j] @ a[t - j] for j in range(k))
    return out


def fit_percent(y, y_hat):
    """``100 (1 - |y - y_hat| / |y - mean y|)`` per output, over the rows where ``y`` is known;
    NaN for an output that never varies there (or is never known): no fit can be told from a
    constant, and 100 % would pass a frozen tracker off as a perfect model (issue 35).

    >>> fit_percent(np.zeros((10, 1)), np.full((10, 1), 100.0)).tolist()
    [nan]
    """
    keep = np.isfinite(y).all(axis=1)
    y, y_hat = y[keep], y_hat[keep]
    if not keep.any():
        return np.full(y.shape[1], np.nan)
    spread = np.linalg.norm(y - y.mean(axis=0), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(spread > 0, 100 * (1 - np.linalg.norm(y - y_hat, axis=0) / spread), np.nan)


def check_varies(s: np.ndarray, what: str) -> None:
    """ValueError unless each output of ``s`` (rows, ds) is measured in at least 10 rows and
    varies there: what calibration and identification need of a recording."""
    known = np.isfinite(s).all(axis=1)
    if known.sum() < 10:
        raise ValueError(f"{what}: {int(known.sum())} rows with every output measured; at least 10 are needed")
    flat = [i for i in range(s.shape[1]) if np.ptp(s[known, i]) == 0]
    if flat:
        raise ValueError(f"{what}: the measurement s[{flat[0]}] never changes (a frozen or disconnected "
                         "tracker?): nothing to fit a model to")


def _whiteness(residuals):
    r = residuals[np.isfinite(residuals).all(axis=1)]
    r = r - r.mean(axis=0)
    n = r.shape[0]
    band = 2.58 / np.sqrt(n)
    acf = np.array([[np.sum(r[lag:, j] * r[:-lag, j]) / np.sum(r[:, j] ** 2) for j in range(r.shape[1])]
                    for lag in range(1, LAGS + 1)])
    return 100 * np.mean(np.abs(acf) <= band, axis=0), acf, band


STRUCTURES = ("arx", "subspace")


def identify(dataset, orders=(1, 2, 3), holdout: float = 0.2, structure: str = "arx") -> dict:
    """Fit and score ARX(k, k) for each ``k`` in ``orders`` (module docstring), or with
    ``structure="subspace"`` a minimal innovations form of each state dimension in ``orders``
    (:mod:`softctl.subspace`: its noise model ``K`` estimated); the report as a dict, with the
    chosen model's ``ss`` / ``tf``, its innovations form (``"innovations"``, a
    :class:`softctl.models.identified.InnovationsModel`: the noise model with ``Sigma`` the
    training residuals' covariance, what ``softctl run --plant-model`` simulates) and the arrays
    for plots under ``"_arrays"``."""

    if not 0 < holdout < 1:
        raise ValueError(f"holdout must lie in (0, 1), got {holdout}")
    if structure not in STRUCTURES:
        raise ValueError(f"structure must be one of {list(STRUCTURES)}, got {structure!r}")
    if structure == "subspace":
        return _identify_subspace(dataset, orders, holdout)
    n, n_train, (s_train, a_train), (s_test, a_test) = _split(dataset, holdout, max(orders),
                                                              f"fit orders {list(orders)}")
    models, arrays = [], {}
    for k in orders:
        Theta, Psi, W = fit_arx(s_train, a_train, k)
        Phi, Y = _regressors(s_train, a_train, k)
        keep = np.isfinite(Phi).all(axis=1) & np.isfinite(Y).all(axis=1)
        E = Y[keep] - Phi[keep] @ W
        sigma = np.atleast_2d(np.cov(E.T, bias=True))
        aic = float(E.shape[0] * np.log(max(np.linalg.det(sigma), 1e-300)) + 2 * W.size)
        start = s_test[:k]
        if not np.isfinite(start).all():
            raise ValueError("the held-out part starts with a missing measurement: change --holdout")
        simulated = simulate_arx(Theta, Psi, start, a_test)
        Phi_v, Y_v = _regressors(s_test, a_test, k)
        one_step = Phi_v @ W
        residuals = Y_v - one_step
        white, acf, band = _whiteness(residuals)
        system = arx_system(Theta, Psi, dataset.dt)
        models.append({"order": k, "parameters": int(W.size), "aic": aic,
                       "fit_percent_free_run": fit_percent(s_test[k:], simulated[k:]).tolist(),
                       "fit_percent_one_step": fit_percent(Y_v, one_step).tolist(),
                       "whiteness_percent": white.tolist(),
                       "poles": [[float(p.real), float(p.imag)] for p in system.poles()],
                       "Theta": [m.tolist() for m in Theta], "Psi": [m.tolist() for m in Psi]})
        arrays[k] = {"simulated": simulated, "acf": acf, "band": band, "system": system,
                     "arx": (Theta, Psi, sigma)}
    return _report(dataset, orders, holdout, n, n_train, s_test, models, arrays, "arx",
                   lambda k: InnovationsModel.from_arx(*arrays[k]["arx"], dataset.dt, source=f"ARX({k}, {k})"))


def _split(dataset, holdout: float, held_least: int, what: str):
    """``(n, n_train, (s, a) of the training part, (s, a) of the held-out part)``; ValueError
    when the held-out part is shorter than ``10 + held_least`` or the training part is flat."""
    s, a = dataset.s, dataset.a
    n = len(dataset)
    n_train = int(round((1 - holdout) * n))
    if n_train < 10 or n - n_train < 10 + held_least:
        raise ValueError(f"{n} samples are too few to hold out {holdout:.0%} and {what}")
    check_varies(s[: n_train + 1], "the training part")
    return n, n_train, (s[: n_train + 1], a[:n_train]), (s[n_train:], a[n_train:])


def model_name(report: dict, order: int | None = None) -> str:
    """``"ARX(3, 3)"`` or ``"subspace n = 4"``: the report's chosen model, or its model of ``order``."""
    k = report["chosen"]["order"] if order is None else order
    return f"subspace n = {k}" if report.get("structure") == "subspace" else f"ARX({k}, {k})"


def _report(dataset, orders, holdout, n, n_train, s_test, models, arrays, structure, innovations):
    import control as ct

    best = max(models, key=lambda m: np.mean(m["fit_percent_free_run"]))
    k = best["order"]
    system = arrays[k]["system"]
    return {"samples": n, "train_samples": n_train, "holdout": holdout, "dt_s": dataset.dt,
            "structure": structure, "orders": list(orders), "models": models,
            "fit_percent_free_run": best["fit_percent_free_run"],
            "fit_percent_one_step": best["fit_percent_one_step"],
            "chosen": {"order": k, "by": "held-out free-run fit",
                       "lowest_aic_order": min(models, key=lambda m: m["aic"])["order"],
                       "A": system.A.tolist(), "B": system.B.tolist(), "C": system.C.tolist(),
                       "D": system.D.tolist(), "dt_s": dataset.dt},
            "ss": system, "tf": ct.ss2tf(system),
            "innovations": innovations(k),
            "_arrays": {"time": np.arange(n - n_train + 1) * dataset.dt, "measured": s_test, **arrays[k]}}


def _identify_subspace(dataset, orders, holdout) -> dict:
    """:func:`identify`'s subspace branch: each ``n`` in ``orders`` a state dimension, scored as
    ARX is, the held-out part's first ``horizon`` samples setting the state (one-step predictor)."""
    import control as ct

    from .subspace import default_horizon, fit_subspace, free_run, predict

    warm = default_horizon(max(orders))
    n, n_train, (s_train, a_train), (s_test, a_test) = _split(dataset, holdout, warm, f"warm up {warm} samples")
    models, arrays = [], {}
    for order in orders:
        model = fit_subspace(s_train, a_train, order, dataset.dt)
        s_hat, x_test = predict(model, s_test, a_test)
        simulated = np.vstack([s_hat[:warm], free_run(model, x_test[warm], a_test[warm:])])
        residuals = (s_test - s_hat)[warm:]
        white, acf, band = _whiteness(residuals)
        train_residuals = (s_train - predict(model, s_train, a_train)[0])[warm:]
        train_residuals = train_residuals[np.isfinite(train_residuals).all(axis=1)]
        sigma = np.atleast_2d(np.cov(train_residuals.T, bias=True))
        ds, da = s_train.shape[1], a_train.shape[1]
        parameters = order * (order + da + 2 * ds)               # A, B, K and C
        aic = float(train_residuals.shape[0] * np.log(max(np.linalg.det(sigma), 1e-300)) + 2 * parameters)
        system = ct.ss(model.A, model.B, model.C, model.D, dataset.dt)
        models.append({"order": order, "parameters": parameters, "aic": aic,
                       "fit_percent_free_run": fit_percent(s_test[warm:], simulated[warm:]).tolist(),
                       "fit_percent_one_step": fit_percent(s_test[warm:], s_hat[warm:]).tolist(),
                       "whiteness_percent": white.tolist(),
                       "poles": [[float(p.real), float(p.imag)] for p in system.poles()],
                       "K": model.K.tolist(), "Sigma": model.Sigma.tolist()})
        arrays[order] = {"simulated": simulated, "acf": acf, "band": band, "system": system, "model": model,
                         "x0_held_out": x_test[warm]}
    return _report(dataset, orders, holdout, n, n_train, s_test, models, arrays, "subspace",
                   lambda k: arrays[k]["model"])


def signature(dataset, n_fit: int = 100) -> dict:
    """The figures that tell one plant from another under babbling (issue 13's table), per output.

    - ``B0``, ``A1_over_A0``: the diagonals of ``B0`` and of ``A1`` over ``A0`` of
      :meth:`softctl.controllers.AdapJ.fit` on the first ``n_fit`` samples (eq. 2.10),
      unit-free. A positive ``B0`` means the action persists (Sec. 4.1.2's hysteresis
      compensation); a first-order plant gives ``A1/A0`` = minus its pole and ``B0`` ~ 0.
    - ``arx1_residual_percent``: the ARX(1, 1) one-step residual's rms over the whole
      dataset, % of the position's standard deviation (least squares in sample).
    - ``arx2_vs_arx1_percent``: how much ARX(2, 2)'s residual changes on ARX(1, 1)'s, %
      (negative = better; "a higher order barely helps" is near 0).
    - ``arx1_pole``: the ARX(1, 1) state matrix's largest eigenvalue magnitude, per step.
    - ``workspace_mm``: max minus min of each measured coordinate.
    """
    from softctl.controllers import AdapJ

    s, a = dataset.s, dataset.a
    fit = AdapJ.fit(dataset, n_fit, learn=False)
    spread = np.nanstd(s, axis=0)
    rms, thetas = [], []
    for k in (1, 2):
        Theta, _, W = fit_arx(s, a, k)
        Phi, Y = _regressors(s, a, k)
        keep = np.isfinite(Phi).all(axis=1) & np.isfinite(Y).all(axis=1)
        rms.append(np.sqrt(np.mean((Y[keep] - Phi[keep] @ W) ** 2, axis=0)))
        thetas.append(Theta[0])
    Theta = thetas[0]
    return {"B0": np.diag(fit.B0[:, : a.shape[1]]).tolist(),
            "A1_over_A0": (np.diag(fit.A1[:, : s.shape[1]]) / np.diag(fit.A0)).tolist()
            if s.shape[1] == a.shape[1] else None,
            "arx1_residual_percent": (100 * rms[0] / spread).tolist(),
            "arx1_residual_mm": rms[0].tolist(),
            "arx2_vs_arx1_percent": (100 * (rms[1] / rms[0] - 1)).tolist(),
            "arx1_pole": float(np.max(np.abs(np.linalg.eigvals(Theta)))),
            "workspace_mm": (np.nanmax(s, axis=0) - np.nanmin(s, axis=0)).tolist()}
