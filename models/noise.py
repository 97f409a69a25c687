"""The noise of a calibrated model: its intensities by the prediction-error method (an EKF's
innovations, maximum likelihood).

A twin that is to predict a closed loop's error needs the rig's noise as much as its physics:
the tracker's (measurement noise, mm) and what drives the states unpredictably (process noise;
on the pneumatic manipulator, the chamber pressures' fluctuations). Given the physical
parameters (from :func:`softctl.models.calibrate`), :func:`estimate_noise` runs an
:class:`~softctl.estimators.EKF` over the recording with the model's own step and maximises the
Gaussian likelihood of its innovations over the noise std's (CTSM-R's criterion, MATLAB's
``greyest`` with a disturbance model)::

    -log L(theta) = 1/2 sum_t ( log det S_t + e_t^T S_t^-1 e_t ) + const
    e_t = s_t - h(x_t|t-1),  S_t = H P_t|t-1 H^T + R(theta),  P by the EKF's recursion with Q(theta)

``theta = (sigma_m, sigma_p)``: ``R = sigma_m^2 I`` and ``Q = diag((sigma_p * shape)^2)``, where
``shape`` says which states the process noise drives (ones on the manipulator's four pressures,
zeros elsewhere). It is searched in log space by Nelder-Mead (scipy). The physical parameters
stay where the calibration put them: a two-stage estimate, not the joint one of CTSM-R.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["estimate_noise"]

# The std of the states the process noise does not drive, in their units per period: small
# against every state's motion, so that the EKF's covariance stays positive definite.
STATE_FLOOR = 1e-6


def _negative_log_likelihood(model, p, s, a, sigma_m: float, sigma_p: float, shape: np.ndarray, x0) -> float:
    from softctl.estimators import EKF

    q = np.maximum(sigma_p * shape, STATE_FLOOR) ** 2
    ekf = EKF(model, q, sigma_m ** 2 * np.ones(model.ny), params=p, x0=x0, P0=np.diag(q) + 1e-8)
    total, used = 0.0, 0
    for t in range(len(s)):
        ekf.step(None if t == 0 else a[t - 1], s[t])
        if not np.isfinite(s[t]).all():
            continue
        S = ekf.innovation_covariance
        sign, logdet = np.linalg.slogdet(S)
        if sign <= 0 or not math.isfinite(ekf.nis):
            return math.inf
        total += logdet + ekf.nis
        used += 1
    return 0.5 * total / max(used, 1)


def estimate_noise(model, p, dataset, *, shape=None, x0=None, start=(0.1, 0.05), max_evaluations: int = 120) -> dict:
    """The measurement-noise std (mm) and the process-noise std (the states' units per period)
    that make ``dataset`` likeliest under ``model`` (a :class:`~softctl.models.DiscreteModel` at
    the data's period) with parameters ``p`` (module docstring).

    Parameters
    ----------
    shape : array (nx,), optional
        Which states the process noise drives, and in what proportion (default: none; then
        only the measurement noise is estimated).
    x0 : array (nx,), optional
        The state at the first sample (default: the model's rest state).
    start : (float, float)
        The search's start, ``(sigma_m, sigma_p)``.

    Returns
    -------
    dict
        ``measurement_noise_std_mm``, ``process_noise_std`` (None without ``shape``),
        ``mean_negative_log_likelihood`` (per measured sample), ``evaluations``, ``converged``.
    """
    from scipy.optimize import minimize

    s, a = np.asarray(dataset.s, float), np.asarray(dataset.a, float)
    if abs(dataset.dt - model.dt) > 1e-9 * model.dt:
        raise ValueError(f"the data's period is {dataset.dt:g} s, the model's {model.dt:g} s")
    if s.shape[1] != model.ny or a.shape[1] != model.na:
        raise ValueError(f"the data are {s.shape[1]}-D / {a.shape[1]}-D, the model {model.ny}-D / {model.na}-D")
    measured = np.isfinite(s).all(axis=1)
    if measured.sum() < 20 or np.ptp(s[measured], axis=0).max() == 0:
        raise ValueError(f"{int(measured.sum())} measured samples, constant or too few: no noise can be told from them")
    shape = np.zeros(model.nx) if shape is None else np.asarray(shape, float).ravel()
    if shape.shape != (model.nx,) or (shape < 0).any():
        raise ValueError(f"shape must be {model.nx} numbers >= 0")
    with_process = bool(shape.any())
    x0 = model.model.x0 if x0 is None else np.asarray(x0, float)

    def cost(theta):
        sigma_m, sigma_p = np.exp(theta[0]), (np.exp(theta[1]) if with_process else 0.0)
        return _negative_log_likelihood(model, p, s, a, sigma_m, sigma_p, shape, x0)

    theta0 = np.log(np.asarray(start[: 2 if with_process else 1], float))
    found = minimize(cost, theta0, method="Nelder-Mead",
                     options={"xatol": 1e-3, "fatol": 1e-6, "maxfev": int(max_evaluations)})
    sigma_m = float(np.exp(found.x[0]))
    return {"measurement_noise_std_mm": sigma_m,
            "process_noise_std": float(np.exp(found.x[1])) if with_process else None,
            "mean_negative_log_likelihood": float(found.fun), "evaluations": int(found.nfev),
            "converged": bool(found.success)}
