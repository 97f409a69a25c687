"""Reliability (issue 11): no stale or violating answer called solved, no spike that ruins a run,
no traceback on bad input, and the same seed giving the same numbers."""

import json
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

import softctl
from softctl.experiment import make_controller
from softctl.models import PneumaticManipulator, PseudoRigidFinger
from softctl.solvers import QP_BACKENDS, OnlineLinearRegression, ParametricQP


# -- the QP layer ---------------------------------------------------------------------------
def box_qp(backend):
    """min |x - c|^2 s.t. lo <= x <= hi and x0 + x1 <= cap; theta = [lo, hi, c0, c1, cap]."""
    x, th = ca.SX.sym("x", 2), ca.SX.sym("th", 5)
    cost = ca.sumsqr(x - th[2:4])
    cons = ca.vertcat(x, x[0] + x[1])
    return ParametricQP(x, th, cost, cons, ca.vertcat(th[0], th[0], -np.inf),
                        ca.vertcat(th[1], th[1], th[4]), backend=backend)


def test_osqp_never_reports_the_last_answer_for_a_bound_it_cannot_take():
    x, th = ca.SX.sym("x", 2), ca.SX.sym("th", 3)
    qp = ParametricQP(x, th, ca.sumsqr(x - th[2]), x, th[0] * ca.DM.ones(2), th[1] * ca.DM.ones(2))
    assert qp.solve([-1, 1, 0.3]).ok
    stale = qp.solve([1e31, 1e31, 0.9])
    assert not stale.ok and "infeasible" in stale.status
    huge_but_infinite = qp.solve([-1e31, 1e31, 0.9])       # beyond 1e30 on the open side: +-inf
    assert huge_but_infinite.ok and np.allclose(huge_but_infinite.x, 0.9, atol=1e-6)
    assert np.allclose(qp.solve([-1, 1, 0.5]).x, 0.5, atol=1e-6)


@pytest.mark.parametrize("backend", QP_BACKENDS)
def test_every_backend_recovers_after_a_failure(backend):
    x, th = ca.SX.sym("x", 2), ca.SX.sym("th", 3)
    qp = ParametricQP(x, th, ca.sumsqr(x - th[2]), x, th[0] * ca.DM.ones(2), th[1] * ca.DM.ones(2),
                      backend=backend)
    rng = np.random.default_rng(0)
    for _ in range(3):
        assert not qp.solve([-1, 1, 1e50]).ok
        for c in rng.uniform(-2, 2, 20):
            sol = qp.solve([-1, 1, c])
            assert sol.ok, sol.status
            assert abs(sol.x[0] - np.clip(c, -1, 1)) < 1e-5


@pytest.mark.parametrize("backend", QP_BACKENDS)
def test_caller_errors_raise_at_once(backend):
    qp = box_qp(backend)
    for bad in (0.7, [0.0] * 4, [[0.0] * 5] * 2):
        with pytest.raises(ValueError, match="theta must have shape"):
            qp.solve(bad)
    misspelt = {"osqp": {"eps_abss": 1e-6}, "cvxpy": {"tol_gapp": 1e-8}, "qpsol": {"printLevell": "none"}}
    with pytest.raises(ValueError, match="settings"):
        x, th = ca.SX.sym("x", 1), ca.SX.sym("th", 1)
        ParametricQP(x, th, ca.sumsqr(x - th), backend=backend, settings=misspelt[backend])
    assert qp.n_solves == 0           # the caller's mistakes are not counted as solver failures


def _fuzz_thetas(n, rng):
    """Feasible, infeasible (lo > hi, cap < 2 lo), huge and NaN thetas."""
    lo = rng.uniform(-2, 1, n)
    thetas = np.column_stack([lo, lo + rng.uniform(-0.5, 3, n), rng.uniform(-4, 4, (n, 2)),
                              rng.uniform(-3, 4, n)])
    kind = rng.integers(0, 10, n)
    huge = kind == 7
    thetas[huge, rng.integers(0, 5, huge.sum())] = rng.choice([1e31, -1e31, 1e50, -1e50, 1e300], huge.sum())
    nan = kind == 8
    thetas[nan, rng.integers(0, 5, nan.sum())] = rng.choice([np.nan, np.inf, -np.inf], nan.sum())
    return thetas


def _box_truth(theta):
    """The exact solution of box_qp, by KKT on the two cases (coupling inactive / active)."""
    lo, hi, c0, c1, cap = theta
    x = np.clip([c0, c1], lo, hi)
    if x.sum() <= cap:
        return x
    # active: x0 + x1 = cap; minimise over x0 in [max(lo, cap - hi), min(hi, cap - lo)]
    a, b = max(lo, cap - hi), min(hi, cap - lo)
    x0 = np.clip((c0 - c1 + cap) / 2, a, b)
    return np.array([x0, cap - x0])


@pytest.mark.parametrize("backend", QP_BACKENDS)
def test_fuzzed_qp_data_never_give_a_wrong_answer_called_solved(backend):
    rng = np.random.default_rng({"osqp": 0, "cvxpy": 1, "qpsol": 2}[backend])
    n = 10_000 if backend != "cvxpy" else 1_500            # Clarabel through cvxpy: ~4 ms a solve
    thetas = _fuzz_thetas(n, rng)
    qp, reference = box_qp(backend), box_qp("cvxpy")
    n_ok = n_checked = 0
    recovered_after_failure = []
    failed_before = False
    for i, theta in enumerate(thetas):
        sol = qp.solve(theta)
        lo, hi, _, _, cap = theta
        feasible = np.isfinite(theta).all() and max(abs(lo), abs(hi), abs(cap)) < 1e30 \
            and lo <= hi and cap >= 2 * lo
        if sol.ok:
            n_ok += 1
            x = sol.x
            violation = max(lo - x.min(), x.max() - hi, x.sum() - cap, 0.0)
            assert violation <= 1e-5, (theta, x, sol.status)
            truth = _box_truth(theta)
            assert np.max(np.abs(x - truth)) <= 1e-4, (theta, x, truth)
            if i % 20 == 0 and backend != "cvxpy":
                ref = reference.solve(theta)
                assert ref.ok and np.max(np.abs(x - ref.x)) <= 1e-4, (theta, x, ref.x)
                n_checked += 1
            if failed_before:
                recovered_after_failure.append(True)
        elif feasible and abs(theta[:5]).max() < 1e6:
            pytest.fail(f"{backend} failed a plain feasible QP {theta}: {sol.status}")
        failed_before = not sol.ok
    assert n_ok > 0.5 * n and len(recovered_after_failure) > 50
    assert qp.n_solves == n and qp.n_failures == n - n_ok


# -- the regression and the controllers under spikes ----------------------------------------
def test_mpc_survives_huge_finite_measurements():
    c = make_controller("mpc", PseudoRigidFinger())
    c.reset(np.zeros(1))
    for s in (23.5, 1e150, -1e154, 23.5):
        a = c.act(np.array([s]), np.array([-98.0]))
        assert np.isfinite(a).all() and abs(a[0]) <= 1
    assert np.isfinite(c.parameters).all()


def test_a_huge_sample_leaves_no_trace_in_the_windowed_regression():
    reg = OnlineLinearRegression(np.zeros((2, 1)), window=4, trust_radius=np.inf)
    reg.update(np.array([1.0, 0.5]), np.array([1.0]))
    before = reg.weights
    assert reg.update(np.array([1e200, 1e200]), np.array([1e200])) == 0.0
    assert np.array_equal(reg.weights, before) and reg.n_skipped == 1


def long_task(steps=10_000, dt=0.1):
    t = np.arange(steps + 1) * dt
    sd = 60 * np.sin(2 * np.pi * t / 13) + 40 * np.sin(2 * np.pi * t / 31)
    return softctl.tasks.Task("fuzz", sd[:, None], dt)


CORRUPT = (np.nan, np.inf, -np.inf, None, 1e3, 1e6, 1e150)


def closed_loop(controller, plant, task, corrupt_until=0, seed=0):
    """Run ``controller`` on ``plant``, replacing 20 % of the measurements before ``corrupt_until``
    by NaN, +-inf, None or spikes of 1e3, 1e6, 1e150 mm. Returns (true s, actions, params)."""
    rng = np.random.default_rng(seed)
    s = plant.reset(seed=seed)
    controller.reset(s)
    true, actions, params = [s], [], []
    for t in range(task.steps):
        measured = s
        if t < corrupt_until and rng.random() < 0.2:
            bad = CORRUPT[rng.integers(len(CORRUPT))]
            measured = None if bad is None else (
                np.full(1, bad) if not np.isfinite(bad) or bad != bad else s + rng.choice([-1, 1]) * bad)
        a = controller.act(measured, task.sd[t + 1])
        actions.append(a)
        if hasattr(controller, "parameters"):
            params.append(np.asarray(controller.parameters))
        s = plant.step(a)
        true.append(s)
    return np.array(true), np.array(actions), np.array(params)


@pytest.mark.parametrize("name", ["adapj", "jacobian", "mpc", "rnn_100", "ifc", "nmpc"])
def test_every_controller_shrugs_off_nan_inf_none_and_spikes(name):
    task, tail = long_task(), 2000
    options = {"n_samples": 100} if name == "ifc" else {}
    runs = {}
    for label, until in (("clean", 0), ("fuzzed", task.steps - tail)):
        plant = PseudoRigidFinger(noise_std=0.2, seed=3)
        controller = make_controller(name, plant, seed=0, **options)
        runs[label] = closed_loop(controller, plant, task, corrupt_until=until, seed=5)
    s, a, params = runs["fuzzed"]
    assert np.isfinite(a).all() and np.abs(a).max() <= 1.0
    assert params.size == 0 or np.isfinite(params).all()
    mae = {k: np.abs(v[0][-tail:, 0] - task.sd[-tail:, 0]).mean() for k, v in runs.items()}
    assert mae["fuzzed"] <= 1.5 * mae["clean"], mae


def test_a_spike_does_not_ruin_jacobian_or_mpc():
    """The issue's figures: MAE after one 1e3 or 1e6 mm spike at step 1000, from step 1010 on."""
    task = long_task(3000)
    for name in ("jacobian", "mpc"):
        maes = []
        for spike in (0.0, 1e3, 1e6):
            plant = PseudoRigidFinger(noise_std=0.2, seed=3)
            c = make_controller(name, plant, seed=0)
            s = plant.reset(seed=5)
            c.reset(s)
            err = []
            for t in range(task.steps):
                a = c.act(s + spike if t == 1000 else s, task.sd[t + 1])
                s = plant.step(a)
                err.append(abs(s[0] - task.sd[t + 1, 0]))
            maes.append(np.mean(err[1010:]))
        assert max(maes[1:]) <= 1.1 * maes[0], (name, maes)


# -- determinism ----------------------------------------------------------------------------
@pytest.mark.parametrize("plant_name", ["finger", "pneumatic"])
def test_the_same_seed_gives_the_same_run_for_every_controller(plant_name):
    names = ["adapj", "jacobian", "mpc", "rnn_100", "ifc"]
    for name in names:
        maes = []
        for _ in range(2):
            plant = (PseudoRigidFinger(noise_std=0.2, seed=1) if plant_name == "finger"
                     else PneumaticManipulator(seed=1))
            options = {"n_samples": 100} if name == "ifc" else {}
            c = make_controller(name, plant, seed=0, **options)
            task = softctl.experiment.make_task("tuning" if plant_name == "finger" else "tuning-2d", plant.dt)
            result = softctl.run(plant, c, task, seed=2)
            maes.append((result.mae, result.a.tobytes()))
        assert maes[0] == maes[1], name
    # and one controller run twice (its reset must forget everything, warm starts included)
    plant = PseudoRigidFinger(noise_std=0.2, seed=1)
    c = make_controller("mpc", plant, seed=0)
    task = softctl.tasks.tuning(dt=plant.dt)
    first, second = (softctl.run(plant, c, task, seed=2).a for _ in range(2))
    assert np.array_equal(first, second)


def test_jacobian_initialisation_follows_the_seed():
    Js = [make_controller("jacobian", PseudoRigidFinger(noise_std=0.2), seed=0).J for _ in range(3)]
    assert Js[0] == Js[1] == Js[2]
    assert make_controller("jacobian", PseudoRigidFinger(noise_std=0.2), seed=1).J != Js[0]


def test_two_rnn_controllers_never_share_a_history():
    plant = PseudoRigidFinger()
    a, b = make_controller("rnn_100", plant), make_controller("rnn_100", plant)
    assert a is not b and a.gate is not b.gate
    assert np.array_equal(a._weights, b._weights)       # the trained weights are what is cached
    a.reset(np.zeros(1))
    b.reset(np.zeros(1))
    for s in (10.0, 20.0, 30.0):
        a.act(np.array([s]), np.array([40.0]))
    assert np.array_equal(b.act(np.array([0.0]), np.array([40.0])),
                          make_controller("rnn_100", plant).act(np.array([0.0]), np.array([40.0])))


# -- the log, the sweep and the CLI -----------------------------------------------------------
def _log_with_samples(path, n=5):
    from softctl.hil.log import SampleLog
    log = SampleLog(path, {"dt_s": 0.1})
    for t in range(n):
        log.sample(t=t, time_s=float(t), s=[1.0, 2.0], sd=[0.0, 0.0], a=[0.0, 0.0], jitter_us=1.0,
                   overrun=False, valid=True)
    log._file.close()


@pytest.mark.parametrize("tail", [b"\xff", b"42\n", b'{"kind": "sample", "t"', b"\x00\x01garbage\n[1, 2]\n"])
def test_the_log_reader_keeps_every_valid_sample_whatever_follows(tmp_path, tail):
    from softctl.hil.log import read_log
    path = tmp_path / "log.jsonl"
    _log_with_samples(path)
    with open(path, "ab") as f:
        f.write(tail)
    log = read_log(path)
    assert [s["t"] for s in log["samples"]] == [0, 1, 2, 3, 4]
    assert log["skipped"]
    done = subprocess.run([sys.executable, "-m", "softctl.cli", "replay", str(path)],
                          capture_output=True, text=True)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    assert "skipped" in done.stdout


def test_a_corrupt_case_file_is_named_and_its_case_runs_again(tmp_path):
    from softctl.sweep import grid_cases, run_sweep
    cases = grid_cases(plant="finger", grid={"damping": [0.8, 1.2]}, controllers=["adapj"],
                       task="sine-steps", seeds=[0])
    first = run_sweep(cases, tmp_path, n_jobs=1, progress=False)
    folder = tmp_path / "cases"
    (folder / f"{cases[0].id}.json").write_bytes(b"\x89PNG\x00\xff binary")
    (folder / f"{cases[1].id}.json").write_text('{"status": "ok"}')
    done = subprocess.run([sys.executable, "-c",
                           "import sys; from softctl.sweep import grid_cases, run_sweep; "
                           "c = grid_cases(plant='finger', grid={'damping': [0.8, 1.2]}, controllers=['adapj'], "
                           "task='sine-steps', seeds=[0]); "
                           f"r = run_sweep(c, {str(tmp_path)!r}, n_jobs=1, progress=False); "
                           "print([x['mae_mm'] for x in r])"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    for case in cases:
        assert f"{case.id}.json" in done.stderr
    assert json.loads(done.stdout.strip()) == [r["mae_mm"] for r in first]


CLI_ERRORS = [
    (["run", "--out", "{file}/under", "--no-progress"], 2, "cannot be made a folder"),
    (["replay", "{tmp}/missing.jsonl"], 2, "no such file"),
    (["replay", "{tmp}"], 2, "not a file"),
    (["sweep", "{tmp}/missing.toml"], 2, "no such file"),
    (["sweep", "{toml:seeds = 0}"], 2, "'seeds' must be"),
    (["sweep", '{toml:seeds = "01"}'], 2, "'seeds' must be"),
    (["sweep", '{toml:controllers = "adapj"}'], 2, "'controllers' must be"),
    (["analyze", "{tmp}/nothing"], 2, "no such folder"),
]


@pytest.mark.parametrize("argv, code, message", CLI_ERRORS)
def test_the_cli_names_the_problem_without_a_traceback(tmp_path, argv, code, message):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    base = {"plant": '"finger"', "task": '"sine-steps"', "controllers": '["adapj"]', "seeds": "[0]"}

    def fill(arg):
        if arg.startswith("{toml:"):
            key, value = arg[6:-1].split(" = ", 1)
            lines = [f"{k} = {value if k == key else v}" for k, v in base.items()]
            path = tmp_path / "sweep.toml"
            path.write_text("\n".join(lines) + "\n[grid]\ndamping = [1.0]\n")
            return str(path)
        return arg.format(file=a_file, tmp=tmp_path)

    done = subprocess.run([sys.executable, "-m", "softctl.cli", *map(fill, argv)],
                          capture_output=True, text=True, timeout=120)
    assert "Traceback" not in done.stdout + done.stderr, done.stderr
    assert done.returncode == code and message in done.stderr, (done.returncode, done.stderr)
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr


@pytest.mark.parametrize("name, task, per_run, of_means", [("finger", "sine-steps", 1e-3, 1e-3),
                                                           ("pneumatic", "spiral", 0.04, 0.015)])
def test_mpcs_compiled_and_numpy_refits_close_loops_alike(name, task, per_run, of_means):
    """Issue 35, defect 6: MPC's closed loop depends on whether its LM step is compiled. The two
    agree to 1e-12 a step; the loop amplifies the last bits (measured on the manipulator: 2.2 %
    on one run, a noise draw moving it by 5.5 %, the means of six draws 0.35 % apart). Bounded
    here: each run, and the mean over three noise draws."""
    from softctl.experiment import make_controller, make_plant, make_task
    plant = make_plant(name)
    maes = {}
    for flag in (True, False):
        controller = make_controller("mpc", plant, seed=0, compiled_update=flag)
        maes[flag] = np.array([softctl.run(plant, controller, make_task(task, plant.dt), seed=s).mae for s in range(3)])
    assert np.all(np.abs(maes[True] / maes[False] - 1) < per_run), maes
    assert abs(maes[True].mean() / maes[False].mean() - 1) < of_means, maes
