"""Calibration (issue 13, first part): CasADi multiple shooting + IPOPT recovers known parameters."""

import numpy as np

import softctl
from softctl.models import PneumaticManipulator, calibrate


def test_calibration_recovers_the_parameters_of_the_model_itself():
    truth = PneumaticManipulator(seed=4)                     # 0.1 mm tracker noise
    data = softctl.babble(truth, 500, seed=4, kind="walk")
    names = ["pressure_gain", "damping", "fill_time"]
    start = {k: 1.3 * truth.params[k] for k in names}        # 30 % off
    report = calibrate(PneumaticManipulator(), data, names, start=start)
    assert report["solver"]["success"], report["solver"]
    for k in names:
        error = report["params"][k] - truth.params[k]
        assert abs(error) <= 0.05 * truth.params[k], (k, report["params"][k], truth.params[k])
        assert abs(error) <= 3 * report["stderr"][k] + 1e-12, (k, error, report["stderr"][k])
    assert np.allclose(report["frame"]["offset_mm"], 0, atol=0.2)
    assert min(report["fit_percent_free_run"]) > 95
