"""Calibration (issue 13): CasADi multiple shooting + IPOPT recovers known parameters, fits
another robot better than ARX, leaves dropouts out, and the CLI's files run as a twin."""

import json
import subprocess
import sys

import numpy as np
import pytest

import softctl
from softctl.models import PneumaticManipulator, calibrate
from softctl.models.calibration import default_params


@pytest.mark.same_process("calibration derivatives")
def test_calibration_recovers_the_parameters_of_the_model_itself():
    """1000 samples of the model's own dynamics (no pressure fluctuations), 0.1 mm tracker noise,
    3 % of the frames dropped (NaN), the four default parameters started 30 % off: within 5 % and
    3 stderr. (The same four as the next test's: the derivatives compiled for IPOPT here serve
    it too, from the cache. The noise estimate has tests of its own.)"""
    truth = PneumaticManipulator(seed=4, pressure_noise=0)          # 0.1 mm tracker noise
    data = softctl.babble(truth, 1000, seed=4, kind="walk")
    lost = np.random.default_rng(0).random(len(data.s)) < 0.03
    lost[:3] = False
    data.s[lost] = np.nan
    names = default_params(truth)
    assert names == ["pressure_gain", "damping", "fill_time", "vent_time"]
    start = {k: 1.3 * truth.params[k] for k in names}        # 30 % off
    report = calibrate(PneumaticManipulator(pressure_noise=0), data, names, start=start, noise=False)
    assert report["solver"]["success"], report["solver"]
    for k in names:
        error = report["params"][k] - truth.params[k]
        assert abs(error) <= 0.05 * truth.params[k], (k, report["params"][k], truth.params[k])
        assert abs(error) <= 3 * report["stderr"][k] + 1e-12, (k, error, report["stderr"][k])
    assert np.allclose(report["frame"]["offset_mm"], 0, atol=0.2)
    assert min(report["fit_percent_free_run"]) > 95


@pytest.mark.same_process("calibration derivatives")
def test_robot_3_calibrated_from_robot_1_beats_the_best_arx_held_out():
    """Data from another model (the stiffer Robot 3, with the rig preset's pressure
    fluctuations), calibrated from Robot 1's defaults, and a tracker frame shifted and turned."""
    data = softctl.babble(PneumaticManipulator(3, seed=1), 600, seed=1, kind="walk")
    turn = np.deg2rad(4.0)
    rotation = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    data.s[:] = data.s @ rotation.T + [3.0, -2.0]
    report = calibrate(PneumaticManipulator(1), data, noise=False)
    assert report["solver"]["success"], report["solver"]
    assert np.all(np.array(report["fit_percent_free_run"]) >= np.array(report["arx_fit_percent_free_run"])), report
    assert report["frame"]["rotation_rad"] == pytest.approx(turn, abs=0.02)
    assert np.allclose(report["frame"]["offset_mm"], [3.0, -2.0], atol=1.0)


def test_calibrate_rejects_what_it_cannot_use():
    data = softctl.babble(PneumaticManipulator(), 50, seed=0, kind="walk")
    with pytest.raises(ValueError, match="unknown parameter"):
        calibrate(PneumaticManipulator(), data, ["stiffness"])
    with pytest.raises(ValueError, match="holdout"):
        calibrate(PneumaticManipulator(), data, holdout=1.5)
    with pytest.raises(ValueError, match="1-D"):
        calibrate(softctl.models.PseudoRigidFinger(), data)


def test_cli_calibrate_writes_calibration_json_that_run_takes(tmp_path):
    truth = PneumaticManipulator(seed=2, preset="smooth", damping=0.008)
    data = softctl.babble(truth, 250, seed=2, kind="walk")
    data.to_csv(tmp_path / "rec.csv")
    out = tmp_path / "cal"
    done = subprocess.run([sys.executable, "-m", "softctl.cli", "calibrate", "--plant", "pneumatic",
                           "--preset", "smooth", "--data", str(tmp_path / "rec.csv"),
                           "--s-columns", "s0,s1", "--a-columns", "a0,a1", "--time-column", "t", "--s-origin", "none",
                           "--params", "damping",
                           "--holdout", "0.3", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    record = json.loads((out / "calibration.json").read_text())
    for key in ("params", "stderr", "fit_percent_free_run", "arx_fit_percent_free_run", "fit_percent_train"):
        assert key in record
    assert record["preset"] == "smooth" and len(record["fit_percent_free_run"]) == 2
    assert record["params"]["damping"] == pytest.approx(0.008, rel=0.05)
    # the noise by prediction error (issue 34): the smooth reading's 0.1 mm tracker noise, and
    # no pressure fluctuations; the twin below takes them
    twin_noise = record["noise"]["plant_options"]
    assert twin_noise["noise_std"] == pytest.approx(0.1, rel=0.2), record["noise"]
    assert twin_noise["pressure_noise"] < 0.01, record["noise"]
    assert (out / "calibration.png").stat().st_size > 10_000
    run = subprocess.run([sys.executable, "-m", "softctl.cli", "run", "--plant", "pneumatic", "--plant-params",
                          str(out / "calibration.json"), "--out", str(tmp_path / "twin"), "--no-progress"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    result = json.loads((tmp_path / "twin" / "result.json").read_text())
    assert np.isfinite(result["mae_mm"])
    from softctl.cli import _plant_params
    options, preset = _plant_params(out / "calibration.json")
    assert preset == "smooth" and options["noise_std"] == twin_noise["noise_std"]
    assert PneumaticManipulator(preset=preset, **options).pressure_noise == twin_noise["pressure_noise"]


def test_an_estimate_held_on_its_bound_is_named_and_correlations_are_reported():
    """Issue 34: an upper bound below the truth holds the estimate on it; the report says so
    (``at_bound``) instead of passing the bound off as the data's value."""
    from softctl.models import PseudoRigidFinger
    truth = PseudoRigidFinger(seed=0, noise_std=0.05)
    data = softctl.babble(truth, 200, seed=0, kind="walk")
    damping = truth.params["damping"]
    report = calibrate(PseudoRigidFinger(), data, ["actuation_gain", "damping"],
                       start={"damping": 0.5 * damping}, upper={"damping": 0.7 * damping}, frame=False)
    hits = {(hit["param"], hit["bound"]) for hit in report["at_bound"]}
    assert hits == {("damping", "upper")}, report["at_bound"]
    assert report["params"]["damping"] == pytest.approx(0.7 * damping, rel=1e-3)
    corr = np.array(report["correlation"]["matrix"])
    assert report["correlation"]["params"] == ["actuation_gain", "damping"]
    assert corr.shape == (2, 2) and np.allclose(np.diag(corr), 1) and np.allclose(corr, corr.T)
    assert np.all(np.abs(corr) <= 1 + 1e-9)
    free = calibrate(PseudoRigidFinger(), data, ["actuation_gain", "damping"], frame=False)
    assert free["at_bound"] == [], free["at_bound"]
    with pytest.raises(ValueError, match="not estimated"):
        calibrate(PseudoRigidFinger(), data, ["damping"], upper={"mass": 1.0})
    with pytest.raises(ValueError, match="outside its bounds"):
        calibrate(PseudoRigidFinger(), data, ["damping"], lower={"damping": 2 * damping})


def test_a_frozen_or_missing_measurement_is_no_perfect_fit():
    """Issue 35, defect 1: fit_percent gave 100 % for a constant measurement, and calibration
    'succeeded' on all-NaN positions, moving the parameters."""
    from softctl.identification import fit_percent, identify
    assert np.isnan(fit_percent(np.zeros((10, 1)), np.full((10, 1), 100.0))).all()
    assert np.isnan(fit_percent(np.full((10, 2), np.nan), np.zeros((10, 2)))).all()
    data = softctl.babble(PneumaticManipulator(seed=0), 200, seed=0, kind="walk")
    frozen, lost = softctl.Dataset(np.full_like(data.s, 263.0), data.a, data.dt), \
        softctl.Dataset(np.full_like(data.s, np.nan), data.a, data.dt)
    for bad, message in ((frozen, "never changes"), (lost, "rows with every output measured")):
        with pytest.raises(ValueError, match=message):
            calibrate(PneumaticManipulator(), bad, ["damping"])
        with pytest.raises(ValueError, match=message):
            identify(bad, (1,), 0.2)


def test_a_long_recording_is_announced_and_max_samples_cuts_it(tmp_path, monkeypatch, capsys):
    """Issue 35, defect 11: a 10^6-row recording built its NLP for minutes with no word."""
    from softctl import cli
    data = softctl.babble(PneumaticManipulator(seed=0, preset="smooth"), 150, seed=0, kind="walk")
    data.to_csv(tmp_path / "rec.csv")
    argv = ["calibrate", "--plant", "pneumatic", "--preset", "smooth", "--data", str(tmp_path / "rec.csv"),
            "--s-columns", "s0,s1", "--a-columns", "a0,a1", "--time-column", "t", "--s-origin", "none",
            "--params", "damping", "--no-noise"]
    monkeypatch.setattr(cli, "LARGE_CALIBRATION", 100)             # 150 samples stand for a long one
    assert cli.main(argv + ["--out", str(tmp_path / "long")]) in (0, 1)
    assert "make an NLP of 150 nodes" in capsys.readouterr().err
    assert cli.main(argv + ["--max-samples", "80", "--out", str(tmp_path / "cut")]) in (0, 1)
    assert "first 80 of 150 samples" in capsys.readouterr().err
    assert json.loads((tmp_path / "cut" / "calibration.json").read_text())["samples"] == 80


def test_data_that_cannot_tell_the_parameters_apart_say_so():
    """Issue 35, defect 2: all-zero actions or a single step gave confident parameters, rc 0."""
    from softctl.models import PseudoRigidFinger
    truth = PseudoRigidFinger(seed=0, noise_std=0.05)
    rich = softctl.babble(truth, 200, seed=0, kind="prbs")
    good = calibrate(PseudoRigidFinger(), rich, ["actuation_gain", "damping"], frame=False, noise=False)
    assert good["identifiability"]["ok"], good["identifiability"]
    still = softctl.Dataset(rich.s.copy(), np.zeros_like(rich.a), rich.dt)
    still.s[:] = np.random.default_rng(0).normal(0, 0.05, still.s.shape)     # noise about rest
    poor = calibrate(PseudoRigidFinger(), still, ["actuation_gain", "damping"], frame=False, noise=False)
    verdict = poor["identifiability"]
    assert not verdict["ok"] and verdict["rank"] < 2 and "do not determine" in verdict["message"], verdict
