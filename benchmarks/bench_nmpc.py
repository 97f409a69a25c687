"""NMPC's speed and tracking against its goals and against do-mpc on the same model, in one run.

    python benchmarks/bench_nmpc.py              # the table
    python benchmarks/bench_nmpc.py --out DIR    # also DIR/bench_nmpc.json

Rows, on the finger's sine-steps and the pneumatic manipulator's spiral (``--seconds`` of
each, 60 s by default, from ``SLICE_START_S``: the same slice for every row of a plant), each
closed by ``softctl.run`` from the plant's seeded reset:

- NMPC (:class:`softctl.controllers.NMPC`, built the CLI's way:
  ``softctl.experiment.make_controller("nmpc", plant, seed=0)``, the plant's tuned options but
  N = 10 on both plants) with its EKF, by the real-time iteration (``rti``), SQP to convergence (``sqp``) and IPOPT (``ipopt``, softctl's
  own reference): the wall time of each ``act`` (estimator and OCP), and the run's MAE;
- do-mpc's MPC on the same model: the plant's own CasADi expressions (the finger's DAE with
  its algebraic state, the manipulator's explicit ODE), its parameters fixed to the plant's,
  the same horizon, ``t_step`` the plant's period, the same weights (``lterm`` the output's
  squared error to a time-varying reference, ``set_tvp_fun``; ``rterm`` the action's change)
  and action bounds; do-mpc's own discretisation (orthogonal collocation, its default degree
  and finite elements unless ``--collocation-deg`` / ``--collocation-ni`` say otherwise) and
  its default IPOPT, silenced. It is fed the plant's TRUE state each step (state feedback, no
  estimator, an advantage over NMPC's EKF) and its time is the wall time of ``make_step``;
- the EKF alone: ``EKF.step(a_prev, s)`` replayed over the rti run's actions and measurements;
- the Python floor: ``bench_core.floor_time``'s (an ``act`` of one small mat-vec: what no Python
  controller goes below), timed by the same clock pair.

The goal rows (rti, the EKF) and the floor are measured in ``ROUNDS`` rounds taken in turn,
each figure the median of the rounds' medians; the reference rows (sqp, ipopt, do-mpc: tens
to hundreds of ms a step) are run once. p99 is over every sample of a row.

The machine is shared and noisy: read the figures against each other within the run (the
ratio columns), not against another day's.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

import casadi as ca
import numpy as np
from bench_core import floor_time  # the project's one Python floor (same folder)

import softctl
from softctl.experiment import make_controller
from softctl.models import PneumaticManipulator, PseudoRigidFinger

ROUNDS = 3           # rounds over the floor and the goal rows
HORIZON = 10         # N, steps
SOLVERS = ("rti", "sqp", "ipopt")
# (plant, row) -> the goal, us per step
GOALS_US = {("finger", "rti"): 150, ("manipulator", "rti"): 500,
            ("finger", "ekf"): 30, ("manipulator", "ekf"): 60}
SPEEDUP_GOAL = 20.0  # do-mpc / rti per step, at least
MAE_GOAL = 0.05      # rti's MAE at most this fraction above the reference's


class DoMPC:
    """do-mpc's MPC on a simulated plant's own model, as a softctl controller fed the plant's
    true state (state feedback): ``act`` ignores ``s`` and reads ``plant.state``.

    The OCP is NMPC's (module docstring of :mod:`softctl.controllers.nmpc`) without the
    estimator's disturbance: ``sum_{k=0}^{N-1} q |h(x_k) - r_k|^2 + r |a_k - a_{k-1}|^2`` with
    ``r_k = sd_{t+k}`` (``r_0 = sd_{t+1}``, a constant term), ``a_{-1}`` the last action, no
    terminal cost, ``lo <= a_k <= hi``.
    ``step_times`` (s) is the wall time of each ``make_step``, ``ipopt_times`` (s) IPOPT's own;
    ``failures`` counts the solves IPOPT did not report a success (do-mpc applies their
    last iterate).
    """

    name = "do-mpc"

    def __init__(self, plant, *, horizon: int, q_weight: float, r_weight: float, action_bounds,
                 collocation_deg: int | None = None, collocation_ni: int | None = None):
        import do_mpc
        m = plant.model
        p = ca.DM(plant.param_vector)
        model = do_mpc.model.Model("continuous", "SX")
        x = model.set_variable("_x", "x", shape=(m.x.numel(), 1))
        a = model.set_variable("_u", "a", shape=(m.a.numel(), 1))
        model.set_variable("_tvp", "ref", shape=(m.output.numel(), 1))
        if m.z.numel():         # the semi-explicit DAE the plant's own integrator is given
            z = model.set_variable("_z", "z", shape=(m.z.numel(), 1))
            ode, alg = ca.Function("dae", [m.x, m.z, m.a, m.p], [m.ode, m.alg])(x, z, a, p)
            model.set_rhs("x", ode)
            model.set_alg("alg", alg)
        else:
            model.set_rhs("x", ca.Function("ode", [m.x, m.a, m.p], [m.xdot])(x, a, p))
        model.set_expression("y", ca.Function("h", [m.x, m.p], [m.output])(x, p))
        model.setup()

        mpc = do_mpc.controller.MPC(model)
        settings = mpc.settings
        settings.n_horizon, settings.t_step = int(horizon), float(plant.dt)
        if collocation_deg is not None:
            settings.collocation_deg = int(collocation_deg)
        if collocation_ni is not None:
            settings.collocation_ni = int(collocation_ni)
        settings.store_full_solution = False
        settings.store_lagr_multiplier = False     # its log, not its solve: kept out of its time
        settings.supress_ipopt_output()            # print_level 0, sb yes, print_time 0
        settings.nlpsol_opts["record_time"] = True     # IPOPT's own t_wall_total
        mpc.set_objective(lterm=q_weight * ca.sumsqr(model.aux["y"] - model.tvp["ref"]), mterm=ca.DM(0))
        mpc.set_rterm(a=r_weight)
        mpc.bounds["lower", "_u", "a"] = action_bounds[0]
        mpc.bounds["upper", "_u", "a"] = action_bounds[1]
        self.plant, self.mpc, self.horizon = plant, mpc, int(horizon)
        self.action_bounds = action_bounds
        self.n_params = m.p.numel()
        self._reference = None
        self._sd_next = np.zeros(m.output.numel())
        self._t = 0
        self._tvp = mpc.get_tvp_template()
        mpc.set_tvp_fun(self._targets)         # which calls it once to check it
        mpc.setup()
        self.step_times: list[float] = []
        self.ipopt_times: list[float] = []
        self.failures = 0

    def set_reference(self, reference) -> None:
        """The coming targets ``reference(t, N)`` (:class:`softctl.protocols.Previewing`)."""
        self._reference = reference

    def _targets(self, t_now):
        """do-mpc's tvp for the step: node k's target, NMPC's rows (``NMPC._references``)."""
        tvp, N = self._tvp, self.horizon
        rows = np.tile(self._sd_next, (N, 1)) if self._reference is None else self._reference(self._t, N)
        tvp["_tvp", 0, "ref"] = self._sd_next
        tvp["_tvp", 1, "ref"] = self._sd_next
        for k in range(2, N + 1):
            tvp["_tvp", k, "ref"] = rows[k - 1]
        return tvp

    def reset(self, s0) -> None:
        mpc = self.mpc
        mpc.reset_history()
        mpc.x0 = self.plant.state
        mpc.u0 = np.zeros(self.plant.action_dim)
        mpc.set_initial_guess()
        self._t = 0
        self.step_times.clear()
        self.ipopt_times.clear()
        self.failures = 0

    def act(self, s, sd_next) -> np.ndarray:
        self._sd_next = np.asarray(sd_next, float)
        x = self.plant.state
        start = time.perf_counter_ns()
        u = self.mpc.make_step(x)
        self.step_times.append((time.perf_counter_ns() - start) * 1e-9)
        stats = self.mpc.solver_stats
        self.ipopt_times.append(float(stats.get("t_wall_total", np.nan)))
        self.failures += not stats.get("success", False)
        self._t += 1
        # IPOPT meets bounds to its bound_relax_factor (1e-8); the plant accepts 1e-9
        return np.clip(np.asarray(u, float).ravel(), *self.action_bounds)


def ekf_times(estimator, result) -> np.ndarray:
    """Per-call wall time (s) of ``estimator.step(a_prev, s_t)`` over a run's actions and
    measurements, from a reset."""
    estimator.reset()
    clock = time.perf_counter_ns
    times = np.empty(result.a.shape[0])
    for t in range(times.size):
        a_prev = result.a[t - 1] if t > 0 else None
        start = clock()
        estimator.step(a_prev, result.s[t])
        times[t] = clock() - start
    return times * 1e-9


# Where each plant's slice starts, s. A controller that knows the finger's model tracks its
# sinusoid to rounding, where MAE ratios mean nothing; from 280 s the slice holds 26 mm and
# steps to -52 mm at 300 s, a transient whose error the MAE compares.
SLICE_START_S = {"finger": 280.0, "manipulator": 0.0}


def _plants(seconds: float):
    """(key, plant, task slice) of each plant: the same slice for every row of a plant."""
    finger = PseudoRigidFinger()
    rig = PneumaticManipulator(noise_std=0.1)
    for key, plant, task in (("finger", finger, softctl.tasks.sine_steps(dt=finger.dt)),
                             ("manipulator", rig, softctl.tasks.spiral(dt=rig.dt))):
        first = int(round(SLICE_START_S[key] / task.dt))
        n = min(task.steps - first, int(round(seconds / task.dt)))
        name = f"{task.name}-{first * task.dt:g}-{(first + n) * task.dt:g}s"
        yield key, plant, softctl.tasks.Task(name, task.sd[first: first + n + 1], task.dt)


def _progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _row(times_rounds: list[np.ndarray], result=None) -> dict:
    """A row's figures from its rounds' per-step times (s)."""
    medians = [float(np.median(t)) * 1e6 for t in times_rounds]
    row = {"median_us": float(np.median(medians)),
           "p99_us": float(np.percentile(np.concatenate(times_rounds), 99)) * 1e6,
           "max_us": float(max(t.max() for t in times_rounds)) * 1e6,
           "round_medians_us": medians, "samples": int(sum(t.size for t in times_rounds))}
    if result is not None:
        row["mae_mm"] = result.mae
        for key in ("qp_failures", "outliers_rejected"):
            if key in result.info:
                row[key] = int(result.info[key])
    return row


def bench_plant(key: str, plant, task, do_mpc_options: dict | None, floors: list[float]) -> dict:
    """Every row of one plant; the floor's rounds appended to ``floors`` (us)."""
    controllers = {}
    for solver in SOLVERS:
        _progress(f"{key}: building nmpc {solver}")
        controllers[solver] = make_controller("nmpc", plant, seed=0, solver=solver, horizon=HORIZON)
    rti = controllers["rti"]
    times: dict[str, list[np.ndarray]] = {"rti": [], "ekf": []}
    results = {}
    for round_ in range(ROUNDS):
        _progress(f"{key}: round {round_ + 1}/{ROUNDS}: floor, nmpc rti, ekf")
        floors.append(floor_time() * 1e6)
        results["rti"] = softctl.run(plant, rti, task)
        times["rti"].append(results["rti"].step_time)
        times["ekf"].append(ekf_times(rti.estimator, results["rti"]))
    rows = {"nmpc_rti_ekf": _row(times["rti"], results["rti"]), "ekf": _row(times["ekf"])}
    for solver in SOLVERS[1:]:
        _progress(f"{key}: nmpc {solver} (once)")
        result = softctl.run(plant, controllers[solver], task)
        rows[f"nmpc_{solver}_ekf"] = _row([result.step_time], result)
    if do_mpc_options is not None:
        _progress(f"{key}: do-mpc (once)")
        with warnings.catch_warnings():
            # do-mpc's setup calls numpy on casadi values (casadi's FutureWarning): its code
            warnings.simplefilter("ignore")
            controller = DoMPC(plant, horizon=rti.horizon, q_weight=rti.q_weight, r_weight=rti.r_weight,
                               action_bounds=rti.action_bounds, **do_mpc_options)
            result = softctl.run(plant, controller, task)
        row = _row([np.asarray(controller.step_times)], result)
        row["ipopt_own_median_us"] = float(np.nanmedian(controller.ipopt_times)) * 1e6
        row["ipopt_failures"] = controller.failures
        settings = controller.mpc.settings
        row["collocation"] = {"type": settings.collocation_type, "degree": settings.collocation_deg,
                              "finite_elements_per_step": settings.collocation_ni}
        rows["do_mpc"] = row
    for name, row in rows.items():
        goal = GOALS_US.get((key, name.split("_")[1] if name.startswith("nmpc_") else name))
        if goal is not None:
            row["goal_us"], row["met"] = goal, row["median_us"] <= goal
    figures = {"plant": repr(plant), "task": task.name, "steps": task.steps, "dt_s": task.dt,
               "nmpc_options": {"horizon_steps": rti.horizon, "q_weight_per_mm2": rti.q_weight,
                                "r_weight_per_action2": rti.r_weight, "disturbance": rti.disturbance},
               "rows": rows}
    mae = rows["nmpc_rti_ekf"]["mae_mm"]
    for ref in ("do_mpc", "nmpc_ipopt_ekf"):
        if ref in rows:
            figures[f"rti_mae_vs_{ref.removesuffix('_ekf')}_percent"] = 100 * (mae / rows[ref]["mae_mm"] - 1)
    if "do_mpc" in rows:
        figures["do_mpc_over_rti"] = rows["do_mpc"]["median_us"] / rows["nmpc_rti_ekf"]["median_us"]
    return figures


FAULTS = ("qp_failures", "outliers_rejected", "ipopt_failures")
LABELS = {"nmpc_rti_ekf": "nmpc rti + ekf", "nmpc_sqp_ekf": "nmpc sqp + ekf", "nmpc_ipopt_ekf": "nmpc ipopt + ekf",
          "do_mpc": "do-mpc (state fb)", "ekf": "ekf step alone"}


def print_table(report: dict) -> None:
    floor = report["python_floor_us"]
    print(f"Per step (us): median, p99; rti and the EKF the median of {ROUNDS} rounds' medians (rounds taken in "
          f"turn with the floor), sqp, ipopt and do-mpc one run. N = {HORIZON}. Python floor {floor:.3f} us "
          f"(each plant's rounds: {' '.join(f'{f:.3f}' for f in report['python_floor_rounds_us'])}; "
          "bench_core's floor, an act of one small mat-vec, timed by the runner's clock pair)")
    print(f"{'plant':>11} {'row':>18} {'median':>9} {'p99':>9} {'goal':>6} {'met':>3} {'MAE mm':>8} "
          f"{'x floor':>8} {'x rti':>7}  faults")
    for key, figures in report["plants"].items():
        rti = figures["rows"]["nmpc_rti_ekf"]["median_us"]
        for name, row in figures["rows"].items():
            goal = row.get("goal_us")
            met = "-" if goal is None else ("yes" if row["met"] else "no")
            mae = f"{row['mae_mm']:8.3g}" if "mae_mm" in row else f"{'-':>8}"
            faults = ", ".join(f"{k.replace('_', ' ')} {row[k]}" for k in FAULTS if row.get(k))
            print(f"{key:>11} {LABELS[name]:>18} {row['median_us']:9.1f} {row['p99_us']:9.1f} "
                  f"{(f'<={goal}' if goal else '-'):>6} {met:>3} {mae} {row['median_us'] / floor:8.0f} "
                  f"{row['median_us'] / rti:7.1f}  {faults}")
            if name == "do_mpc":
                c = row["collocation"]
                print(f"{'':>11} {'':>18} of which IPOPT's own clock {row['ipopt_own_median_us']:.1f} us; "
                      f"max {row['max_us'] / 1e6:.2f} s; {c['type']} collocation, degree {c['degree']}, "
                      f"{c['finite_elements_per_step']} finite element(s) per step")
    print()
    for key, figures in report["plants"].items():
        o = figures["nmpc_options"]
        line = (f"{key} {figures['plant']}, {figures['task']} ({figures['steps']} steps at "
                f"{1 / figures['dt_s']:g} Hz, every row); N {o['horizon_steps']}, q {o['q_weight_per_mm2']:g}, "
                f"r {o['r_weight_per_action2']:g} (do-mpc's too), NMPC's output disturbance "
                f"{'on' if o['disturbance'] else 'off'}:")
        if "do_mpc_over_rti" in figures:
            ratio = figures["do_mpc_over_rti"]
            line += f" do-mpc / rti per step {ratio:.0f}x (goal >= {SPEEDUP_GOAL:g}x: " \
                    f"{'yes' if ratio >= SPEEDUP_GOAL else 'no'});"
        parts = []
        for ref, label in (("do_mpc", "do-mpc's"), ("nmpc_ipopt", "ipopt's")):
            value = figures.get(f"rti_mae_vs_{ref}_percent")
            if value is not None:
                parts.append(f"{label} {value:+.1f} % ({'yes' if value <= 100 * MAE_GOAL else 'no'})")
        print(line + f" rti's MAE against {', '.join(parts)} (goal: at most +{100 * MAE_GOAL:g} %)")
    if report["do_mpc_version"] is None:
        print("do-mpc rows skipped: do-mpc is not installed (pip install 'softctl[compare]')")
    else:
        print(f"do-mpc {report['do_mpc_version']}: fed the plant's true state each step (state feedback, no estimator); "
              "NMPC estimates its state with the EKF from the measurements")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", metavar="DIR", help="also write DIR/bench_nmpc.json")
    parser.add_argument("--seconds", type=float, default=60.0,
                        help="the slice of each task every row runs, s (default 60: the spiral's whole length)")
    parser.add_argument("--collocation-deg", type=int, help="do-mpc's collocation degree (default: do-mpc's)")
    parser.add_argument("--collocation-ni", type=int, help="do-mpc's finite elements per step (default: do-mpc's)")
    args = parser.parse_args(argv)

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")    # its optional features (ONNX, OPC UA) absent
            import do_mpc
        version = do_mpc.__version__
        do_mpc_options = {"collocation_deg": args.collocation_deg, "collocation_ni": args.collocation_ni}
    except ImportError:
        version, do_mpc_options = None, None
        _progress("do-mpc is not installed: its rows are skipped (pip install 'softctl[compare]')")
    start = time.perf_counter()
    floors: list[float] = []
    plants = {key: bench_plant(key, plant, task, do_mpc_options, floors)
              for key, plant, task in _plants(args.seconds)}
    report = {"python_floor_us": float(np.median(floors)), "python_floor_rounds_us": floors, "rounds": ROUNDS,
              "horizon_steps": HORIZON, "plants": plants, "do_mpc_version": version,
              "casadi_version": ca.__version__, "wall_s": time.perf_counter() - start}
    print_table(report)
    print(f"wall clock of the benchmark: {report['wall_s']:.0f} s")
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        path = os.path.join(args.out, "bench_nmpc.json")
        with open(path, "w") as f:
            json.dump(report, f, indent=2)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
