"""Recorded data in (issue 12): CSV, rig logs and .npz to Dataset; fit, identify and analyse
from them; a fitted controller saved and run elsewhere."""

import json
import subprocess
import sys

import numpy as np
import pytest

import softctl
from softctl import Dataset
from softctl.models import PneumaticManipulator


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "softctl.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout)


def simulated(n=300, seed=0, kind="walk"):
    data = softctl.babble(PneumaticManipulator(seed=seed), n, seed=seed, kind=kind)
    s = data.s.copy()
    s[[7, 40]] = np.nan                             # two dropouts
    return Dataset(s, data.a, data.dt)


def test_csv_and_npz_round_trips_are_exact(tmp_path):
    data = simulated()
    data.to_csv(tmp_path / "d.csv", s_columns=["x", "y"], a_columns=["a_h", "a_v"])
    back = Dataset.from_csv(tmp_path / "d.csv", ["x", "y"], ["a_h", "a_v"], time_column="t", s_origin="none")
    assert back.dt == pytest.approx(data.dt, abs=1e-12)
    np.testing.assert_allclose(back.s, data.s, atol=1e-12, rtol=0)
    np.testing.assert_allclose(back.a, data.a, atol=1e-12, rtol=0)
    assert np.isnan(back.s[[7, 40]]).all()
    data.save(tmp_path / "d.npz")
    again = Dataset.load(tmp_path / "d.npz")
    np.testing.assert_array_equal(again.s, data.s)
    np.testing.assert_array_equal(again.a, data.a)


@pytest.mark.realtime                   # RigPlant's loop, at 200 Hz
def test_a_dataset_written_through_the_rig_log_reads_back_exactly(tmp_path):
    from test_hil import FakeTracker, FakeValves

    from softctl.hil.rig import RigPlant

    data = simulated(60)
    # A replay of recorded positions at 200 Hz: not a plausibility test (max_speed), nor a timing
    # test (max_lateness): a step a busy machine made late would be a "late" dropout, NaN in the
    # log (as it should: tests/test_hil.py's late-action test), and 6 of 30 such replays had one
    # with two processes at SCHED_IDLE beside them, none alone.
    rig = RigPlant(FakeValves(), FakeTracker([list(p) for p in data.s]), dt=0.005, settle=0.0,
                   origin=(0.0, 0.0), log=tmp_path / "log.jsonl", max_dropouts=10,
                   max_speed=None, max_lateness=1e6)
    rig.phase = "babble"
    assert np.array_equal(rig.reset(), data.s[0])
    for a in data.a:
        rig.step(a)
    rig.close()
    back = Dataset.from_log(tmp_path / "log.jsonl", phase="babble")
    np.testing.assert_allclose(back.s, data.s, atol=1e-12, rtol=0)
    np.testing.assert_allclose(back.a, data.a, atol=1e-12, rtol=0)
    with pytest.raises(ValueError, match="no 'run' phase"):
        Dataset.from_log(tmp_path / "log.jsonl", phase="run")


def test_csv_options_scale_origin_and_dt(tmp_path):
    path = tmp_path / "rig.csv"
    path.write_text("time,x,y,u,v\n0.0,263,-49,0,0\n0.1,264,-48,25,-50\n0.2,,-47,50,10\n0.3,266,-46,0,0\n")
    data = Dataset.from_csv(path, "x,y", "u,v", time_column="time", action_scale=50)
    assert data.dt == pytest.approx(0.1) and len(data) == 3
    np.testing.assert_allclose(data.s[0], [0, 0])
    np.testing.assert_allclose(data.s[1], [1, 1])
    assert np.isnan(data.s[2, 0])                               # an empty cell is a dropout
    np.testing.assert_allclose(data.a, [[0, 0], [0.5, -1], [1, 0.2]])
    raw = Dataset.from_csv(path, "x,y", "u,v", dt=0.1, action_scale=50, s_origin="none")
    assert raw.s[0].tolist() == [263, -49]
    moved = Dataset.from_csv(path, "x,y", "u,v", dt=0.1, action_scale=50, s_origin=[260, -50])
    assert moved.s[0].tolist() == [3, 1]


BAD_CSV = {
    "missing column": ("t,x,u\n0,1,0\n0.1,2,0\n", "no column ['y']"),
    "text cell": ("t,x,y,u\n0,1,2,0\n0.1,1,abc,0\n0.2,1,2,0\n", "line 3, column 'y': 'abc' is not a number"),
    "action out of range": ("t,x,y,u\n0,1,2,0\n0.1,1,2,70\n0.2,1,2,0\n", "line 3, column 'u': the action is 1.4"),
    "too few rows": ("t,x,y,u\n0,1,2,0\n", "at least 2 are needed"),
    "irregular time": ("t,x,y,u\n0,1,2,0\n0.1,1,2,0\n0.35,1,2,0\n0.45,1,2,0\n", "irregular"),
    "missing action": ("t,x,y,u\n0,1,2,0\n0.1,1,2,\n0.2,1,2,0\n", "line 3, column 'u': the action is missing"),
}


@pytest.mark.parametrize("case", sorted(BAD_CSV))
def test_a_malformed_csv_is_one_clear_error(tmp_path, case):
    text, message = BAD_CSV[case]
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=None) as err:
        Dataset.from_csv(path, "x,y", "u", time_column="t", action_scale=50)
    assert message in str(err.value) and str(path) in str(err.value)
    done = cli("fit", "--data", path, "--s-columns", "x,y", "--a-columns", "u", "--time-column", "t",
               "--action-scale", "50", "--out", tmp_path / "fit")
    assert done.returncode == 2 and "Traceback" not in done.stderr and message in done.stderr, done.stderr


def test_random_walk_babbling():
    data = softctl.babble(PneumaticManipulator(), 2000, seed=3, kind="walk", step=0.14)
    steps = np.abs(np.diff(np.vstack([np.zeros(2), data.a]), axis=0))
    assert steps.max() <= 0.14 + 1e-12 and np.abs(data.a).max() <= 1
    assert 0.05 < steps.mean() / 0.14 < 0.6                    # independent uniform increments
    hold = softctl.babble(PneumaticManipulator(), 50, seed=3)
    assert len({tuple(r) for r in hold.a}) < 50                 # held levels repeat


def known_arx(n=3000, noise=1e-4, seed=0):
    """s_{t+1} = 1.5 s_t - 0.7 s_{t-1} + 0.5 a_t + 0.3 a_{t-1}: poles 0.75 +- 0.37j."""
    rng = np.random.default_rng(seed)
    a = np.zeros((n, 1))
    for t in range(1, n):                       # a random walk, clipped at every step
        a[t] = np.clip(a[t - 1] + rng.uniform(-0.14, 0.14), -1, 1)
    s = np.zeros((n + 1, 1))
    for t in range(1, n):
        s[t + 1] = 1.5 * s[t] - 0.7 * s[t - 1] + 0.5 * a[t] + 0.3 * a[t - 1]
    return Dataset(s + noise * rng.normal(size=s.shape), a, 0.1)


def test_identify_recovers_a_known_linear_plant(tmp_path):
    from softctl.identification import identify
    report = identify(known_arx(), orders=(1, 2, 3), holdout=0.2)
    second = next(m for m in report["models"] if m["order"] == 2)
    key = lambda z: (z.real, z.imag)
    poles = sorted((complex(*p) for p in second["poles"] if abs(complex(*p)) > 1e-6), key=key)
    truth = sorted(np.roots([1, -1.5, 0.7]), key=key)
    assert np.allclose(poles, truth, atol=1e-3), (poles, truth)
    assert second["fit_percent_free_run"][0] > 99.9
    first = next(m for m in report["models"] if m["order"] == 1)
    assert first["fit_percent_free_run"][0] < second["fit_percent_free_run"][0]
    assert report["chosen"]["order"] >= 2
    # the CLI on the same data as CSV
    known_arx().to_csv(tmp_path / "k.csv")
    done = cli("identify", "--data", tmp_path / "k.csv", "--s-columns", "s0", "--a-columns", "a0",
               "--time-column", "t", "--s-origin", "none", "--orders", "1:3", "--out", tmp_path / "id")
    assert done.returncode == 0, done.stderr
    out = json.loads((tmp_path / "id" / "identify.json").read_text())
    assert out["orders"] == [1, 2, 3] and len(out["models"]) == 3
    assert {"fit_percent_free_run", "fit_percent_one_step", "chosen"} <= set(out)
    for name in ("model.json", "free_run.png", "residual_acf.png"):
        assert (tmp_path / "id" / name).exists()
    from softctl.report_identify import load_model
    ss, tf = load_model(tmp_path / "id" / "model.json")
    assert ss.dt == pytest.approx(0.1, abs=1e-12) and tf.ninputs == 1


def test_a_fitted_controller_runs_elsewhere_with_the_same_result(tmp_path):
    first = cli("run", "--plant", "finger", "--out", tmp_path / "a", "--no-progress")
    assert first.returncode == 0, first.stderr
    fit = cli("fit", "--data", tmp_path / "a" / "babble.npz", "--controller", "adapj",
              "--save", tmp_path / "c.json", "--out", tmp_path / "fit")
    assert fit.returncode == 0, fit.stderr
    fitted = json.loads((tmp_path / "fit" / "fit.json").read_text())
    original = json.loads((tmp_path / "a" / "result.json").read_text())
    for key in ("A0", "A1", "B0"):
        assert np.allclose(fitted[key], original["matrices_initial"][key], atol=1e-12)
    again = cli("run", "--plant", "finger", "--controller-file", tmp_path / "c.json", "--out", tmp_path / "b",
                "--no-progress")
    assert again.returncode == 0, again.stderr
    assert json.loads((tmp_path / "b" / "result.json").read_text())["mae_mm"] == original["mae_mm"]
    (tmp_path / "params.json").write_text('{"params": {"bending_stiffness": 0.5}}')
    stiffer = cli("run", "--plant", "finger", "--controller-file", tmp_path / "c.json", "--plant-params",
                  tmp_path / "params.json", "--out", tmp_path / "s", "--no-progress")
    assert stiffer.returncode == 0, stiffer.stderr
    assert json.loads((tmp_path / "s" / "result.json").read_text())["mae_mm"] != original["mae_mm"]
    analysed = cli("analyze", tmp_path / "a", "--out", tmp_path / "report")
    assert analysed.returncode == 0, analysed.stderr
    report = json.loads((tmp_path / "report" / "analysis.json").read_text())
    assert set(report["identification"]) == {"run", "babbling"} and "closed_loop" in report


@pytest.mark.realtime                   # a live run against the emulator
def test_hil_run_then_analyze_then_fit_from_its_log(tmp_path):
    from test_hil import FAST, Emulator, hil_run
    emu = Emulator("--time-scale", FAST, "--tracker-origin", "263,-49")
    try:
        done = hil_run(emu, tmp_path / "rig")
    finally:
        emu.stop()
    assert done.returncode == 0, done.stderr
    result = json.loads((tmp_path / "rig" / "result.json").read_text())
    babbled = Dataset.from_log(tmp_path / "rig" / "log.jsonl", "babble")
    assert np.allclose(babbled.s[0], 0, atol=0.5)           # relative to the vented rest position
    analysed = cli("analyze", tmp_path / "rig", "--out", tmp_path / "report")
    assert analysed.returncode == 0, analysed.stderr
    report = json.loads((tmp_path / "report" / "analysis.json").read_text())
    assert set(report["identification"]) == {"run", "babbling"} and report["plant"] == "rig"
    fit = cli("fit", "--data", tmp_path / "rig" / "log.jsonl", "--controller", "adapj", "--out", tmp_path / "fit")
    assert fit.returncode == 0, fit.stderr
    fitted = json.loads((tmp_path / "fit" / "fit.json").read_text())
    for key in ("A0", "A1", "B0"):
        assert np.allclose(fitted[key], result["matrices_initial"][key], atol=1e-12), key
