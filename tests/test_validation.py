"""Issue 34: task files, and `softctl validate` (a recorded closed loop replayed on a twin)."""

import json
import subprocess
import sys

import numpy as np
import pytest

import softctl
from softctl.controller_files import save_controller
from softctl.controllers import AdapJ
from softctl.hil.log import SampleLog
from softctl.models import PneumaticManipulator
from softctl.recordings import read_targets
from softctl.runner import run
from softctl.validation import read_closed_loop, validate


def _csv(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(str(v) for v in row) for row in rows) + "\n")
    return path


def test_a_task_file_is_its_rows_with_its_own_time_or_the_plants(tmp_path):
    rows = [(0.2 * k, 10 * np.sin(k / 5), -3.0 * k) for k in range(40)]
    path = _csv(tmp_path / "targets.csv", ["time", "x", "y"], rows)
    task = read_targets(path, "x,y", time_column="time")
    assert task.dt == pytest.approx(0.2) and task.sd.shape == (40, 2)
    assert np.allclose(task.sd, np.array(rows)[:, 1:])
    assert read_targets(path, ["y"], dt=0.5).dt == 0.5
    with pytest.raises(ValueError, match=r"no column \['z'\]"):
        read_targets(path, "x,z", dt=0.1)
    _csv(tmp_path / "bad.csv", ["x"], [[1.0], ["north"], [2.0]])
    with pytest.raises(ValueError, match=r"bad.csv: line 3, column 'x': 'north' is not a number"):
        read_targets(tmp_path / "bad.csv", "x", dt=0.1)
    _csv(tmp_path / "gap.csv", ["x", "y"], [[1.0, 0.0], ["", 1.0], [2.0, 0.0]])
    with pytest.raises(ValueError, match="line 3, column 'x': the target is missing"):
        read_targets(tmp_path / "gap.csv", "x,y", dt=0.1)
    _csv(tmp_path / "back.csv", ["t", "x"], [[0.3, 1.0], [0.2, 1.0], [0.1, 2.0]])
    with pytest.raises(ValueError, match="time does not increase"):
        read_targets(tmp_path / "back.csv", "x", time_column="t")


def test_run_takes_a_task_file_and_refuses_one_at_another_rate(tmp_path):
    rows = [(0.1 * k, 40 * np.sin(k / 10)) for k in range(61)]
    path = _csv(tmp_path / "targets.csv", ["t", "tip"], rows)
    cli = [sys.executable, "-m", "softctl.cli", "run", "--plant", "finger", "--controller", "jacobian",
           "--task-file", str(path), "--task-columns", "tip", "--no-progress"]
    done = subprocess.run(cli + ["--task-time-column", "t", "--out", str(tmp_path / "r")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    saved = np.load(tmp_path / "r" / "result.npz")
    assert np.allclose(saved["sd"][:, 0], np.array(rows)[:, 1])
    assert json.loads((tmp_path / "r" / "result.json").read_text())["task"] == "targets"
    slow = subprocess.run(cli + ["--task-time-column", "t", "--dt", "0.2", "--out", str(tmp_path / "s")],
                          capture_output=True, text=True, timeout=300)
    assert slow.returncode == 2 and "0.1 s apart, the plant's period is 0.2 s" in slow.stderr, slow.stderr
    both = subprocess.run(cli + ["--task", "sine-steps", "--out", str(tmp_path / "b")],
                          capture_output=True, text=True, timeout=300)
    assert both.returncode == 2 and "not both" in both.stderr


def _recorded_run(truth_seed=100):
    """A fixed AdapJ (learning off) closed around the manipulator, recorded: the truth."""
    truth = PneumaticManipulator(seed=truth_seed)
    data = softctl.babble(truth, 100, seed=3, kind="walk")
    controller = AdapJ.fit(data, learn=False)
    task = softctl.tasks.spiral(duration=20.0)
    return truth, controller, run(truth, controller, task, seed=truth_seed)


def test_validate_on_the_truth_itself_predicts_its_error_and_a_wrong_twin_does_not(tmp_path):
    truth, controller, recorded = _recorded_run()
    path = tmp_path / "controller.json"
    save_controller(controller, path, truth.dt)
    from softctl.controller_files import load_controller
    same = validate(recorded, lambda seed: PneumaticManipulator(seed=seed), lambda: load_controller(path), seeds=4)
    assert same["measured_mae_mm"] == pytest.approx(recorded.mae)
    assert 0.85 < same["ratio"] < 1.15, same
    assert len(same["predicted_mae_by_seed_mm"]) == 4
    stiff = validate(recorded, lambda seed: PneumaticManipulator(3, seed=seed), lambda: load_controller(path), seeds=2)
    assert abs(stiff["ratio"] - 1) > abs(same["ratio"] - 1), (stiff["ratio"], same["ratio"])
    assert min(same["fit_percent"]) > max(stiff["fit_percent"]), (same["fit_percent"], stiff["fit_percent"])
    with pytest.raises(ValueError, match="period is 0.1 s, the twin's 0.2 s"):
        validate(recorded, lambda seed: PneumaticManipulator(seed=seed, dt=0.2), lambda: load_controller(path))


def test_cli_validate_reads_a_csv_and_a_rig_log_alike(tmp_path):
    truth, controller, recorded = _recorded_run()
    save_controller(controller, tmp_path / "c.json", truth.dt)
    T = len(recorded.a)
    rows = [(t * truth.dt, *recorded.s[t], *(recorded.a[t] if t < T else ("", "")), *recorded.sd[t]) for t in range(T + 1)]
    _csv(tmp_path / "rec.csv", ["t", "x", "y", "a_h", "a_v", "x_d", "y_d"], rows)
    log = SampleLog(tmp_path / "log.jsonl", {"dt_s": truth.dt, "controller": "adapj"})
    log.write({"kind": "reset", "reset": 1, "phase": "run", "s0": recorded.s[0]})
    for t in range(T):
        log.sample(t=t, phase="run", reset=1, time_s=t * truth.dt, sd=recorded.sd[t + 1], a=recorded.a[t],
                   s=recorded.s[t + 1])
    log.close({"steps": T})
    assert read_closed_loop(tmp_path / "log.jsonl").mae == pytest.approx(recorded.mae)
    recorded.save(tmp_path / "sim")
    assert np.array_equal(read_closed_loop(tmp_path / "sim" / "result.npz").s, recorded.s)
    reports = []
    for name, extra in (("csv", ["--run", str(tmp_path / "rec.csv"), "--s-columns", "x,y", "--a-columns", "a_h,a_v",
                                 "--sd-columns", "x_d,y_d", "--time-column", "t"]),
                        ("log", ["--run", str(tmp_path / "log.jsonl")])):
        done = subprocess.run([sys.executable, "-m", "softctl.cli", "validate", "--plant", "pneumatic",
                               "--controller-file", str(tmp_path / "c.json"), "--seeds", "2", "--quiet",
                               "--out", str(tmp_path / name), *extra], capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        reports.append(json.loads((tmp_path / name / "validation.json").read_text()))
        assert (tmp_path / name / "validation.png").stat().st_size > 20_000
    for key in ("measured_mae_mm", "predicted_mae_mm", "predicted_mae_std_mm", "ratio", "fit_percent",
                "action_rms_difference"):
        assert reports[0][key] == pytest.approx(reports[1][key]), key
    assert reports[0]["measured_mae_mm"] == pytest.approx(recorded.mae)
    wrong = subprocess.run([sys.executable, "-m", "softctl.cli", "validate", "--plant", "finger",
                            "--controller-file", str(tmp_path / "c.json"), "--run", str(tmp_path / "log.jsonl"),
                            "--out", str(tmp_path / "w")], capture_output=True, text=True, timeout=300)
    assert wrong.returncode == 2 and "2-D with 2 actions, the twin 1-D with 1" in wrong.stderr, wrong.stderr
    missing = subprocess.run([sys.executable, "-m", "softctl.cli", "validate", "--controller-file",
                              str(tmp_path / "c.json"), "--run", str(tmp_path / "rec.csv"), "--out", str(tmp_path / "m")],
                             capture_output=True, text=True, timeout=300)
    assert missing.returncode == 2 and "--sd-columns" in missing.stderr


@pytest.mark.parametrize("name", ["adapj", "mpc"])
def test_a_controller_run_again_on_another_draw_is_the_fresh_controllers_run(name):
    """What ``run --seeds`` relies on: ``run`` resets a controller to what it was fitted to (AdapJ's
    learned matrices, MPC's iterative refits), so a second draw is the fresh controller's."""
    from softctl.experiment import make_controller
    plant = PneumaticManipulator(seed=0)
    data = softctl.babble(plant, 5000, seed=0, kind="walk")
    task = softctl.tasks.spiral(duration=10.0)
    used = make_controller(name, plant, seed=0, data=data)
    run(plant, used, task, seed=0)
    again = run(plant, used, task, seed=1)
    fresh = run(plant, make_controller(name, plant, seed=0, data=data), task, seed=1)
    assert np.array_equal(again.a, fresh.a) and again.mae == fresh.mae


def test_run_with_seeds_writes_each_draws_error_and_a_band_plot(tmp_path):
    done = subprocess.run([sys.executable, "-m", "softctl.cli", "run", "--plant", "pneumatic", "--controller", "adapj",
                           "--seeds", "3", "--seed", "5", "--no-progress", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    record = json.loads((tmp_path / "result.json").read_text())
    spread = record["seeds"]
    assert spread["seeds"] == [5, 6, 7] and len(set(spread["mae_mm"])) == 3
    assert spread["mae_mm"][0] == record["mae_mm"]
    assert spread["mean_mm"] == pytest.approx(np.mean(spread["mae_mm"]))
    assert (tmp_path / "seeds.png").stat().st_size > 30_000
    bad = subprocess.run([sys.executable, "-m", "softctl.cli", "run", "--seeds", "0", "--out", str(tmp_path / "b")],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "--seeds" in bad.stderr


def test_tuning_on_a_twin_runs_every_candidate_on_the_twin():
    from softctl.tuning import tune
    plain = tune("adapj", plant="finger", budget=2)
    twin = tune("adapj", plant="finger", budget=2, plant_options={"damping": 1.5, "noise_std": 0.3})
    assert [t["params"] for t in twin.trials] == [t["params"] for t in plain.trials]
    assert all(a["mae_mm"] != b["mae_mm"] for a, b in zip(twin.trials, plain.trials))
    assert twin.plant.endswith("+twin") and not plain.plant.endswith("+twin")


@pytest.mark.parametrize("kind", ["prbs", "multisine", "hold", "walk"])
def test_every_babbling_kind_keeps_in_range_and_under_its_slew_limit(kind):
    """Issue 34's excitations, each also under a slew limit (rig-safe); a plant of the test's:
    the identity, whose measurement is the applied action."""
    class Echo:
        dt, state_dim, action_dim = 0.1, 2, 2

        def reset(self, seed=None):
            return np.zeros(2)

        def step(self, a):
            return np.asarray(a, float).copy()

    free = softctl.babble(Echo(), 2000, seed=1, kind=kind)
    limited = softctl.babble(Echo(), 2000, seed=1, kind=kind, slew=0.1)
    for data in (free, limited):
        assert np.abs(data.a).max() <= 1 and np.allclose(data.s[1:], data.a)
    assert np.abs(np.diff(limited.a, axis=0)).max() <= 0.1 + 1e-12
    assert np.abs(limited.a[0]).max() <= 0.1 + 1e-12          # from rest
    assert np.abs(free.a).max() > 0.9 and np.std(free.a, axis=0).min() > 0.2
    if kind == "prbs":
        assert set(np.unique(free.a)) == {-1.0, 1.0}
    if kind == "multisine":
        spectrum = np.abs(np.fft.rfft(free.a[:, 0]))
        assert spectrum[int(0.25 * len(spectrum)):].max() < 1e-6 * spectrum.max()   # in its band
    assert np.array_equal(softctl.babble(Echo(), 50, seed=2, kind=kind).a, softctl.babble(Echo(), 50, seed=2, kind=kind).a)
    with pytest.raises(ValueError, match="slew"):
        softctl.babble(Echo(), 10, kind=kind, slew=0)


@pytest.mark.parametrize("argv", [["run", "--fit-samples", "0"], ["fit", "--samples", "0", "--data", "x.csv"],
                                  ["hil", "run", "--babble", "0"], ["run", "--seeds", "-1"]])
def test_a_count_of_zero_is_refused_not_taken_for_the_default(argv):
    """Issue 35, defect 10: `--samples 0` and `--fit-samples 0` silently used the default."""
    done = subprocess.run([sys.executable, "-m", "softctl.cli", *argv], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "a whole number >= 1" in done.stderr, done.stderr


def test_hand_edited_controller_files_get_one_line_each(tmp_path):
    """Issue 35, defect 9: tracebacks, unknown versions accepted, dt_s ignored, a 100000-step
    horizon that hangs, and a 2-D file on the 1-D finger."""
    from softctl.controller_files import controller_record, load_controller
    from softctl.models import PseudoRigidFinger
    finger = PseudoRigidFinger(seed=0)
    good = controller_record(AdapJ.fit(softctl.babble(finger, 100, seed=0)), 0.1)
    from softctl.experiment import make_controller
    mpc = controller_record(make_controller("mpc", finger, seed=0), 0.1)
    cases = {"options a list": ({**good, "options": [1]}, "'options' must be an object"),
             "gate null": ({**good, "gate": None}, "'gate' must be an object"),
             "bounds a number": ({**good, "options": {**good["options"], "action_bounds": 5}}, "a broken adapj"),
             "version 99": ({**good, "version": 99}, "version 99"),
             "version abc": ({**good, "version": "abc"}, "version 'abc'"),
             "dt negative": ({**good, "dt_s": -1}, "dt_s must be a positive"),
             "horizon huge": ({**mpc, "options": {**mpc["options"], "horizon": 100000}}, r"horizon must be a whole number in \[1, 1000\]"),
             "A0 misshapen": ({**good, "matrices": {**good["matrices"], "A0": [[1.0, 2.0]]}}, r"A0 must be square, \(ds, ds\), got \(1, 2\)")}
    for name, (record, message) in cases.items():
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(record))
        with pytest.raises(ValueError, match=message):
            load_controller(path)
    slow = tmp_path / "slow.json"
    slow.write_text(json.dumps({**good, "dt_s": 0.5}))
    done = subprocess.run([sys.executable, "-m", "softctl.cli", "run", "--controller-file", str(slow),
                           "--out", str(tmp_path / "r")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "fitted at 0.5 s, the plant runs at 0.1 s" in done.stderr, done.stderr
    flat = tmp_path / "flat.json"
    truth = PneumaticManipulator(seed=0)
    flat.write_text(json.dumps(controller_record(AdapJ.fit(softctl.babble(truth, 100, seed=0)), 0.1)))
    done = subprocess.run([sys.executable, "-m", "softctl.cli", "run", "--controller-file", str(flat),
                           "--out", str(tmp_path / "f")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "2-D with 2 action(s), the plant 1-D with 1" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


def test_cli_refusals_named_in_issue_35(tmp_path):
    """Issue 35, defect 10: a garbage .npz got advice to set allow_pickle, and `analyze --data`
    exited 0 when nothing could be identified."""
    cli = [sys.executable, "-m", "softctl.cli"]
    (tmp_path / "junk.npz").write_bytes(b"\x80\x04junk" * 20)
    done = subprocess.run(cli + ["fit", "--data", str(tmp_path / "junk.npz"), "--out", str(tmp_path / "f")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "not a softctl dataset" in done.stderr and "pickle" not in done.stderr, done.stderr
    flat = softctl.Dataset(np.zeros((60, 2)), np.zeros((59, 2)), 0.1)
    flat.save(tmp_path / "flat.npz")
    done = subprocess.run(cli + ["analyze", "--data", str(tmp_path / "flat.npz"), "--out", str(tmp_path / "a")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and "nothing could be identified" in done.stderr, (done.returncode, done.stderr)


def test_an_existing_out_that_cannot_be_written_is_refused_before_the_work():
    """Issue 35, defect 10: a read-only ``--out`` that exists was found only after the run. Root
    writes through a read-only folder (and CI runs as root), so the command runs as user nobody,
    in a folder of root's that nobody may read but not write."""
    import os
    import shutil
    import tempfile
    from pathlib import Path
    root = Path(tempfile.mkdtemp(prefix="softctl-readonly-out-"))
    try:
        root.chmod(0o755)
        out = root / "out"
        out.mkdir()
        out.chmod(0o555)
        if os.geteuid() == 0 and shutil.which("setpriv") is None:
            pytest.skip("running as root without setpriv (util-linux) to drop to user nobody")
        prefix = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"] if os.geteuid() == 0 else []
        if not prefix and os.access(out, os.W_OK):
            pytest.skip("this user writes through a read-only folder")
        env = {**os.environ, "HOME": str(root), "SOFTCTL_NO_CACHE": "1"}
        done = subprocess.run([*prefix, sys.executable, "-m", "softctl.cli", "run", "--plant", "pneumatic",
                               "--controller", "mpc", "--out", str(out), "--no-progress"],
                              capture_output=True, text=True, timeout=300, env=env)
        assert done.returncode == 2, (done.returncode, done.stderr)
        assert f"--out {out}: cannot be written" in done.stderr and "Traceback" not in done.stderr, done.stderr
        assert "MAE" not in done.stdout, done.stdout          # refused before the work, not after it
        assert list(out.iterdir()) == []
    finally:
        shutil.rmtree(root, ignore_errors=True)


@pytest.mark.parametrize("name", ["adapj", "mpc", "jacobian"])
def test_every_savable_controller_round_trips_through_its_file(tmp_path, name):
    """A controller file loads back into the controller it was saved from: its options by the
    constructor's names (MPC's ``compiled_update`` was once written under the regression's
    ``compiled``, and the file could not be loaded), and the same actions on the same run."""
    from softctl.controller_files import load_controller
    from softctl.experiment import make_controller, make_plant
    from softctl.runner import run
    from softctl.tasks import spiral

    plant = make_plant("pneumatic", seed=0)
    controller = make_controller(name, plant, seed=0)
    path = save_controller(controller, tmp_path / f"{name}.json", plant.dt)
    task = spiral(dt=plant.dt)
    task = type(task)(task.name, task.sd[:80], task.dt)
    first = run(make_plant("pneumatic", seed=1), load_controller(path), task, seed=1)
    again = run(make_plant("pneumatic", seed=1), controller, task, seed=1)
    assert np.allclose(first.a, again.a, atol=1e-9)
