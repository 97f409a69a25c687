"""Calibration: a simulated plant's physical parameters estimated from recorded data (CasADi + IPOPT).

Usage (tens of seconds: see ``benchmarks/bench_calibration.py``)::

    report = calibrate(PneumaticManipulator(), dataset, params=["pressure_gain", "damping"])
    report["params"], report["stderr"], report["fit_percent_free_run"]

``softctl calibrate --plant pneumatic --data FILE --out DIR`` runs it on a recording and
writes ``calibration.json`` and plots (:mod:`softctl.report_calibration`).

The problem (multiple shooting over the recorded sequence, every step a node)::

    min   sum_t | R(phi) y(x_t, p) + o - s_t |^2        (t with a measurement; NaN left out)
    over  x_0 .. x_N (the hidden states, x_0 free), the named parameters p, and with
          ``frame=True`` the tracker frame's offset o (mm) and rotation phi about the base (2-D)
    s.t.  x_{t+1} = F(x_t, a_t, p, dt)                   (the plant's own step function)
          p within bounds (default 0.2x to 5x the starting values: positive, as physics wants)

``F`` is the plant's Radau step, interpreted rather than JIT-compiled so that
CasADi differentiates through its Newton rootfinder, mapped over the sequence
on two threads; IPOPT (``nlpsol``) solves it with the exact Hessian, started
from the given (or the plant's) parameters and the free-run simulation at
them (with ``starts`` > 1, also from random points within the bounds; the
lowest converged cost wins). Parameters are scaled by their starting values.
The plant's random parts (the "rig" reading's pressure fluctuations) are not
in ``F``: they are what the fit leaves as residual.

Reported: the estimates; standard errors from the Gauss-Newton covariance
``sigma^2 (J^T J)^-1`` of the free-run residual (``J`` by central
differences); the free-run fit (``softctl identify``'s measure) on the
training part and on the held-out rest, simulated on from where the training
part left off; and the best ARX model's held-out free-run fit on the same
split. Measured on the model's own data (2000 samples, 0.1 mm noise, three
parameters started 30 % off): 16 IPOPT iterations, 32 s, every parameter
within 0.1 %.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from softctl._jit import options as jit_options
from softctl.solvers.shooting import defects

__all__ = ["calibrate", "default_params"]

_INTERPRETED: dict = {}
HESSIANS = ("exact", "limited-memory")
# -O1: measured on 4000 samples, -O0 compiles in 11 s but IPOPT then takes 77 s; -O1 22 s and 29 s
JIT_FLAGS = "-O1"
# When compiled is not given: compile for recordings longer than this. The compiling (about 30 s
# on a 2-core machine) is paid once per machine with the cache on (softctl._object_cache keeps
# the objects), once per process without. Measured here, interpreted against compiled with the
# objects compiled / kept: 250 samples 9.9 s against 32.9 / 3.9 s; 600 samples 85 s against
# 60 / 22 s.
COMPILE_ABOVE, COMPILE_ABOVE_KEPT = 1000, 300


def _step(plant, compiled: bool = False) -> ca.Function:
    """The plant's Radau step as a differentiable (interpreted) function; with ``compiled``, it
    and the derivatives IPOPT asks of it are JIT-compiled by the C compiler (once per model
    and process). The interpreted step is the one CasADi differentiates either way."""
    from .plant import _cached_step
    key = (plant.model.digest, compiled)
    if key not in _INTERPRETED:
        step = _cached_step(plant.model, "radau", False)
        if compiled:
            jit = jit_options({"compiler_flags": [JIT_FLAGS]})     # into softctl._jit.folder()
            step = ca.Function("step", step.mx_in(), step.call(step.mx_in()), step.name_in(),
                               step.name_out(), {**jit, "der_options": jit})
        _INTERPRETED[key] = step
    return _INTERPRETED[key]


def default_params(plant) -> list[str]:
    """What :func:`calibrate` estimates when not told: the parameters the data can tell apart.

    Steady state and speed fix only ratios of the bending's gain, stiffness and damping
    (``G / k``, ``d / k``), so one of each pair is estimated and the stiffness kept.
    """
    names = list(plant.model.parameters)
    if "pressure_gain" in names:
        return ["pressure_gain", "damping", "fill_time", "vent_time"]
    return ["actuation_gain", "damping"] + (["actuation_time"] if "actuation_time" in names else [])


def _free_run(plant, p, a, dt, x0, offset, phi):
    """Outputs (N + 1, ds) of the plant's own (compiled) step function from ``x0`` under actions
    ``a``, in the tracker's frame, and the states (N + 1, nx)."""
    step, out = plant.step_function, plant.output_function
    nx = x0.size
    xs, ys = [x0], [out(x0, p).full().ravel()]
    for a_t in a:
        r = step(xs[-1], a_t, p, dt).full().ravel()
        xs.append(r[:nx])
        ys.append(r[nx:])
    y = np.array(ys)
    if y.shape[1] == 2:
        c, s = np.cos(phi), np.sin(phi)
        y = y @ np.array([[c, -s], [s, c]]).T
    return y + offset, np.array(xs)


# An estimate this close to a bound, relative to the bound's distance from the start (scaled
# parameters: the start is 1), is reported as on it: IPOPT's interior point stops a little
# inside a bound that holds an estimate, not on it.
AT_BOUND_TOLERANCE = 1e-2


def _noise(plant, p: np.ndarray, s: np.ndarray, a: np.ndarray, dt: float, x0, offset, rotation: float) -> dict:
    """:func:`~softctl.models.estimate_noise` on the measurements taken back into the model's
    frame (the estimated offset and rotation undone), and the plant options that give it."""
    from softctl.dataset import Dataset

    from .noise import estimate_noise
    y = s - offset
    if s.shape[1] == 2:
        c, sn = np.cos(rotation), np.sin(rotation)
        y = y @ np.array([[c, -sn], [sn, c]])          # R^T applied to each row
    found = estimate_noise(plant.model.discrete(dt, method="irk"), p, Dataset(y, a, dt),
                           shape=plant.process_noise_shape, x0=x0)
    found["plant_options"] = plant.noise_options(found["measurement_noise_std_mm"], found["process_noise_std"])
    return found


def _uncertainty(J: np.ndarray, sigma2: float) -> tuple[np.ndarray, np.ndarray]:
    """Standard errors and the correlation matrix of the Gauss-Newton covariance
    ``sigma2 (J^T J)^-1``; NaN where ``J^T J`` is singular (parameters the data cannot tell
    apart show as correlations near +-1 before that)."""
    k = J.shape[1]
    try:
        cov = sigma2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return np.full(k, np.nan), np.full((k, k), np.nan)
    stderr = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = cov / np.outer(stderr, stderr)
    return stderr, correlation


# The scaled Fisher information's condition number above which the data are said not to tell
# the parameters apart: a relative change of 1e-4 in some combination of them then moves the fit
# by less than 1e-8 of what the best-determined one does.
CONDITION_LIMIT = 1e8


def _identifiability(J: np.ndarray, estimate: np.ndarray, params: list) -> dict:
    """Whether the data determine the estimates: the rank and condition number of the Fisher
    information ``J^T J`` of the free run's sensitivities to relative changes of the parameters
    (each column of ``J`` times its estimate), and the parameter combination worst determined.
    All-zero actions, a single step or a few dozen samples show as a rank below the count, or
    a condition above :data:`CONDITION_LIMIT` (issue 35)."""
    scaled = J * np.abs(estimate)
    if not np.isfinite(scaled).all():
        return {"rank": 0, "condition": float("inf"), "ok": False, "weakest": None,
                "message": "the model's sensitivities are not finite at the estimates"}
    singular, vectors = np.linalg.svd(scaled, full_matrices=False)[1:]
    top = float(singular[0]) if singular.size else 0.0
    rank = int(np.sum(singular > 1e-8 * top)) if top > 0 else 0
    condition = float((singular[0] / singular[-1]) ** 2) if top > 0 and singular[-1] > 0 else float("inf")
    weakest = dict(zip(params, np.round(vectors[-1], 3).tolist())) if top > 0 else None
    ok = rank == len(params) and condition <= CONDITION_LIMIT
    message = "" if ok else (
        f"the data do not determine the {len(params)} parameters: the Fisher information has rank {rank} and "
        f"condition {condition:.3g} (the limit is {CONDITION_LIMIT:.0e}); its weakest direction is {weakest}. "
        "Excite the plant more (softctl.babble: walk, prbs or multisine, over more samples) or estimate fewer parameters")
    return {"rank": rank, "condition": condition, "ok": ok, "weakest": weakest, "message": message}


def _at_bound(params: list, theta: np.ndarray, lo: np.ndarray, hi: np.ndarray, scale: np.ndarray) -> list[dict]:
    """The estimates on a bound (``theta`` scaled by the starts), each with the bound and what to
    try: an estimate on its bound is the bound's value, not the data's, and its standard error
    means nothing."""
    found = []
    for name, value, low, high, unit in zip(params, theta, lo, hi, scale):
        for side, bound in (("lower", low), ("upper", high)):
            if np.isfinite(bound) and abs(value - bound) <= AT_BOUND_TOLERANCE * max(abs(bound - 1.0), 1e-12):
                found.append({"param": name, "bound": side, "value": float(bound * unit),
                              "try": f"widen its bound (--{side} {name}=...), check its units and the data's "
                                     f"excitation, or hold it fixed (leave it out of --params)"})
    return found


def calibrate(plant, dataset, params=None, *, holdout: float = 0.2, frame: bool = True,
              start: dict | None = None, lower: dict | None = None, upper: dict | None = None,
              starts: int = 1, seed: int = 0, max_iter: int = 100, hessian: str = "exact",
              compiled: bool | None = None, noise: bool = True, progress=None) -> dict:
    """Estimate ``params`` and, with ``frame``, the tracker frame from ``dataset``.

    Parameters
    ----------
    plant : SimulatedPlant
        The model to fit; its current parameters are the values of those not estimated and,
        unless ``start`` says otherwise, the first start.
    dataset : Dataset
        ``s`` (n + 1, ds) in mm, ``a`` (n, da), ``dt`` the plant's control period; NaN
        measurements are left out of the cost.
    params : list of str, optional
        Names in ``plant.params`` (default :func:`default_params`).
    holdout : float
        The fraction at the end held out for the free-run fit, in (0, 1).
    frame : bool
        Also estimate the tracker frame's offset (mm) and, in 2-D, rotation (rad).
    start, lower, upper : dict, optional
        Starting values and bounds by name (default: the plant's values, 0.2x and 5x them).
    starts : int
        IPOPT runs: the first from ``start``, the others from log-uniform draws within the
        bounds (seeded by ``seed``); the lowest cost wins.
    hessian : {"exact", "limited-memory"}
        IPOPT's Hessian of the Lagrangian: CasADi's exact one (through the Radau step's
        rootfinder), or IPOPT's L-BFGS (measured slower here: 100 iterations without
        converging on 2000 samples, where the exact one takes 25).
    compiled : bool, optional
        JIT-compile the step's derivatives with the system C compiler (about 30 s, then IPOPT's
        iterations about 4x faster; with the cache on, the objects are kept and later
        processes load them). Default: when there is a compiler and the recording's training
        part is longer than 300 samples with the cache on, 1000 with it off.
    noise : bool
        Also estimate the measurement-noise std and the plant's process-noise std at the
        estimates, by the prediction-error method on the training part
        (:func:`softctl.models.estimate_noise`; a few seconds to tens of seconds).
    progress : callable, optional
        Called with one line of text after each start.

    Returns
    -------
    dict
        ``params``, ``stderr`` (Gauss-Newton), ``correlation`` (``{"params", "matrix"}``: the
        estimates' correlations, near +-1 for parameters the data cannot tell apart),
        ``at_bound`` (``[{"param", "bound", "value", "try"}]``, the estimates on a bound),
        ``identifiability`` (``{"rank", "condition", "ok", "weakest", "message"}``: whether the
        data determine the estimates, :func:`_identifiability`),
        ``noise`` (:func:`~softctl.models.estimate_noise`'s report with ``plant_options``, the
        plant's noise options that give it; None without ``noise``), ``frame``, ``fit_percent_train``,
        ``fit_percent_free_run`` (held out), ``arx_fit_percent_free_run`` (the best ARX of
        orders 1-3 on the same split), ``solver`` (the winning start's IPOPT status), ``starts``
        (each start's cost), and ``_arrays`` (measured and simulated, for plots).
    """
    from softctl.identification import check_varies, fit_percent, identify

    names = list(plant.model.parameters)
    params = list(default_params(plant) if params is None else params)
    if starts < 1:
        raise ValueError(f"starts must be >= 1, got {starts}")
    if hessian not in HESSIANS:
        raise ValueError(f"hessian must be one of {HESSIANS}, got {hessian!r}")
    unknown = [n for n in params if n not in names]
    if unknown or not params:
        raise ValueError(f"unknown parameter(s) {unknown} of {type(plant).__name__}; it has {names}")
    if not 0 < holdout < 1:
        raise ValueError(f"holdout must lie in (0, 1), got {holdout}")
    s, a, dt = dataset.s, dataset.a, dataset.dt
    ds = s.shape[1]
    if ds != plant.state_dim or a.shape[1] != plant.action_dim:
        raise ValueError(f"the data are {ds}-D / {a.shape[1]}-D, the plant "
                         f"{plant.state_dim}-D / {plant.action_dim}-D")
    n = len(dataset)
    N = int(round((1 - holdout) * n))
    if N < 10:
        raise ValueError(f"{n} samples are too few to calibrate on")
    nominal = plant._p.copy()
    idx = [names.index(p) for p in params]
    scale = np.array([float((start or {}).get(p, nominal[i])) for p, i in zip(params, idx)])
    if not (np.isfinite(scale).all() and (scale != 0).all()):
        raise ValueError(f"starting values must be finite and non-zero, got {dict(zip(params, scale))}")
    for label, given in (("start", start), ("lower", lower), ("upper", upper)):
        stray = sorted(set(given or {}) - set(params))
        if stray:
            raise ValueError(f"{label} names {stray}, which are not estimated; the estimated are {params}")
    lo = np.array([float((lower or {}).get(p, 0.2 * v)) for p, v in zip(params, scale)]) / scale
    hi = np.array([float((upper or {}).get(p, 5.0 * v)) for p, v in zip(params, scale)]) / scale
    # scaled by the starts (which may be negative): each bound pair in its order, around the start
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    if not ((lo <= 1) & (1 <= hi)).all():
        bad = [p for p, l, h in zip(params, lo, hi) if not l <= 1 <= h]
        raise ValueError(f"the start of {bad} lies outside its bounds")
    x0 = np.asarray(plant.model.x0, dtype=float)
    nx = x0.size
    began = time.perf_counter()

    meas = s[: N + 1]
    check_varies(meas, "the calibration's training part")
    known = np.isfinite(meas)
    frame_2d = frame and ds == 2

    # Every node carries its own copy of the unknowns u = [theta, o, phi], tied by u_{t+1} = u_t:
    # the same problem, but its Hessian and constraint Jacobian are block-banded instead of
    # having dense rows for the unknowns, which makes CasADi's sparsity colouring (the build)
    # and IPOPT's factorisation scale with N rather than N^2 (the "distributed parameter"
    # trick of CasADi's users: casadi/casadi#1400, adbuerger/casiopeia#8).
    n_theta = len(params)
    nu = n_theta + (ds if frame else 0) + (1 if frame_2d else 0)
    Z = ca.MX.sym("Z", nx + nu, N + 1)
    X, U = Z[:nx, :], Z[nx:, :]
    u = ca.MX.sym("u", nu)
    p_full = ca.vertcat(*[u[idx.index(i)] * scale[idx.index(i)] if i in idx else nominal[i]
                          for i in range(len(names))])
    P = ca.Function("p_of_u", [u], [p_full]).map(N + 1)(U)
    # the recording enters as the NLP's parameter, not as constants: the problem's functions
    # are then the same for every recording of this length (and compile to small code)
    da = a.shape[1]
    data = ca.MX.sym("data", da * N + 2 * ds * (N + 1))
    A_data = ca.reshape(data[: da * N], da, N)
    S_data = ca.reshape(data[da * N: da * N + ds * (N + 1)], ds, N + 1)
    M_data = ca.reshape(data[da * N + ds * (N + 1):], ds, N + 1)
    data_value = np.concatenate([a[:N].ravel(), np.where(known, meas, 0.0).ravel(), known.ravel().astype(float)])
    if compiled is None:
        from softctl.cache import cache_dir

        from .plant import _have_compiler
        compiled = _have_compiler() and N > (COMPILE_ABOVE if cache_dir() is None else COMPILE_ABOVE_KEPT)
    gaps = defects(_step(plant, compiled), X, A_data, P[:, :N], ca.DM.ones(1, N) * dt, parallel="thread", workers=2)
    g = ca.vec(ca.vertcat(ca.reshape(gaps, nx, N), U[:, 1:] - U[:, :N]))
    y = plant.output_function.map(N + 1)(X, P)
    o = U[n_theta: n_theta + ds, :] if frame else ca.DM.zeros(ds, N + 1)
    if frame_2d:
        phi = U[-1, :]
        c, sn = ca.cos(phi), ca.sin(phi)
        y = ca.vertcat(c * y[0, :] - sn * y[1, :], sn * y[0, :] + c * y[1, :])
    residual = (y + o - S_data) * M_data
    w = ca.vec(Z)
    lbz, ubz = np.full((N + 1, nx + nu), -np.inf), np.full((N + 1, nx + nu), np.inf)
    # bounds on node 0's copy only: the others equal it, and bounding every copy would give
    # the interior-point method N times the barrier terms for nothing
    lbz[0, nx: nx + n_theta], ubz[0, nx: nx + n_theta] = lo, hi
    if frame_2d:
        lbz[0, -1], ubz[0, -1] = -np.pi, np.pi
    lbw, ubw = lbz.ravel(), ubz.ravel()               # vec(Z): node after node
    options = {"ipopt.print_level": 0, "print_time": False, "ipopt.max_iter": max_iter,
               "ipopt.tol": 1e-9, "ipopt.sb": "yes"}
    options["ipopt.hessian_approximation"] = hessian
    if progress and compiled:
        progress(f"building the problem ({N + 1} nodes) with the step's derivatives for IPOPT in C: compiled "
                 "the first time on a machine (30-50 s on 2 cores), copied from softctl's cache after")
    solver = ca.nlpsol("calibration", "ipopt", {"x": w, "p": data, "f": ca.sumsqr(residual), "g": g},
                       options)

    def initial_guess(theta0):
        """The free run at ``theta0`` (scaled) as the states; the offset that centres it."""
        p_start = nominal.copy()
        p_start[idx] = theta0 * scale
        guess, states = _free_run(plant, p_start, a[:N], dt, x0, np.zeros(ds), 0.0)
        offset0 = np.nanmean(meas - guess, axis=0) if frame else np.zeros(0)
        unknowns = np.concatenate([theta0, offset0, [0.0] if frame_2d else []])
        return np.hstack([states, np.tile(unknowns, (N + 1, 1))]).ravel()

    built = time.perf_counter()
    wall = {"hessian": 0.0, "jacobian": 0.0, "ipopt": 0.0}
    rng = np.random.default_rng(seed)
    firsts = [np.ones(len(params))] + [np.exp(rng.uniform(np.log(lo), np.log(hi)))
                                       for _ in range(starts - 1)]
    tried: list[dict] = []
    best: tuple | None = None
    if progress:
        progress(f"problem built in {built - began:.1f} s: {N + 1} nodes, {w.numel()} variables"
                 + (", derivatives compiled" if compiled else "") + "; solving with IPOPT")
    for i, theta0 in enumerate(firsts):
        solve_began = time.perf_counter()
        sol = solver(x0=initial_guess(theta0), p=data_value, lbx=lbw, ubx=ubw, lbg=0, ubg=0)
        wall["ipopt"] += time.perf_counter() - solve_began
        stats = dict(solver.stats())
        cost = float(sol["f"])
        wall["hessian"] += stats.get("t_wall_nlp_hess_l", 0.0)
        wall["jacobian"] += stats.get("t_wall_nlp_jac_g", 0.0)
        tried.append({"start": dict(zip(params, (theta0 * scale).tolist())), "cost": cost,
                      "status": stats.get("return_status"), "iterations": stats.get("iter_count")})
        if progress:
            progress(f"start {i + 1}/{len(firsts)}: cost {cost:.6g} mm^2, {stats.get('return_status')}, "
                     f"{stats.get('iter_count')} iterations")
        rank = (bool(stats.get("success")), -cost)     # a converged start beats any other
        if best is None or rank > best[0]:
            best = (rank, sol["x"].full().ravel(), stats)
    assert best is not None            # firsts holds at least the given start
    _, w_opt, stats = best
    node0 = w_opt[: nx + nu]                          # node 0: x_0 and the unknowns
    estimate = node0[nx: nx + n_theta] * scale
    offset = node0[nx + n_theta: nx + n_theta + ds] if frame else np.zeros(ds)
    rotation = float(node0[-1]) if frame_2d else 0.0
    x_start = node0[:nx]
    seconds = time.perf_counter() - began

    def p_of(values):
        p = nominal.copy()
        p[idx] = values
        return p

    def run(values, steps):
        return _free_run(plant, p_of(values), a[:steps], dt, x_start, offset, rotation)[0]

    predicted = run(estimate, n)
    residual_train = (meas - predicted[: N + 1])[known]
    columns = []
    for j in range(len(params)):
        h = 1e-4 * abs(estimate[j])
        up, down = estimate.copy(), estimate.copy()
        up[j] += h
        down[j] -= h
        columns.append((run(up, N)[known] - run(down, N)[known]) / (2 * h))
    J = np.column_stack(columns)
    sigma2 = float(residual_train @ residual_train) / max(residual_train.size - len(params), 1)
    stderr, correlation = _uncertainty(J, sigma2)
    at_bound = _at_bound(params, estimate / scale, lo, hi, scale)
    identifiability = _identifiability(J, estimate, params)
    noise_report = _noise(plant, p_of(estimate), meas, a[:N], dt, x_start, offset, rotation) if noise else None
    if progress and noise_report:
        progress(f"noise by prediction error: measurement {noise_report['measurement_noise_std_mm']:.3g} mm"
                 + ("" if noise_report["process_noise_std"] is None else
                    f", process {noise_report['process_noise_std']:.3g} per period")
                 + f" ({noise_report['evaluations']} EKF passes)")
    try:
        arx_report = identify(dataset, (1, 2, 3), holdout)
        arx = arx_report["fit_percent_free_run"]
        arx_sim = arx_report["_arrays"]["simulated"]
    except ValueError:
        arx, arx_sim = None, None
    return {"plant": type(plant).__name__, "samples": n, "train_samples": N, "holdout": holdout,
            "params": dict(zip(params, estimate.tolist())), "stderr": dict(zip(params, stderr.tolist())),
            "correlation": {"params": params, "matrix": correlation.tolist()},
            "at_bound": at_bound,
            "identifiability": identifiability,
            "noise": noise_report,
            "start": dict(zip(params, scale.tolist())),
            "frame": {"offset_mm": offset.tolist(), "rotation_rad": rotation},
            "fit_percent_train": fit_percent(meas, predicted[: N + 1]).tolist(),
            "fit_percent_free_run": fit_percent(s[N:], predicted[N:]).tolist(),
            "arx_fit_percent_free_run": arx,
            "solver": {"status": stats.get("return_status"), "success": bool(stats.get("success")),
                       "iterations": stats.get("iter_count"), "seconds": seconds,
                       "seconds_by_part": {"build": built - began, "ipopt": wall["ipopt"],
                                           "of_which_hessian": wall["hessian"],
                                           "of_which_constraint_jacobian": wall["jacobian"],
                                           "after (stderr, fits, ARX)": time.perf_counter() - began - seconds}},
            "starts": tried,
            "_arrays": {"time": np.arange(n + 1) * dt, "measured": s, "simulated": predicted,
                        "split": N, "arx_simulated": arx_sim}}
