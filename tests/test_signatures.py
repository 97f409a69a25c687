"""The plants' signatures under babbling (issue 13): what a real rig and the paper's finger show.

Figures of :func:`softctl.identification.signature`. A 100-sample AdapJ fit varies from one
babbling to the next, so the targets are checked on the mean over seeds, and each seed is
checked for the sign or a looser range.
"""

import numpy as np
import pytest

import softctl
from softctl.controllers import AdapJ
from softctl.identification import signature
from softctl.models import PneumaticManipulator, PseudoRigidFinger


def _signatures(preset, seeds=range(4), n=5000):
    rows = []
    for seed in seeds:
        data = softctl.babble(PneumaticManipulator(1, preset=preset), n, seed=seed, kind="walk")
        rows.append(signature(data))
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


@pytest.fixture(scope="module")
def rig():
    return _signatures("rig")


def test_rig_action_persists_b0_positive(rig):
    """A real recording: B0 = +0.68, +0.57. Target [+0.4, +0.8]."""
    assert np.all((0.4 <= rig["B0"].mean(0)) & (rig["B0"].mean(0) <= 0.8)), rig["B0"]
    assert np.all(rig["B0"] > 0.2), rig["B0"]


def test_rig_a1_over_a0_is_the_real_rigs(rig):
    """A real recording: -0.69, -0.76. Target [-0.85, -0.6]."""
    ratio = rig["A1_over_A0"].mean(0)
    assert np.all((-0.85 <= ratio) & (ratio <= -0.6)), rig["A1_over_A0"]


def test_rig_is_as_unpredictable_by_a_linear_model_as_a_real_one(rig):
    """A real recording: ARX(1,1) residual 6.0 / 4.8 % of position std. Target 4-8 %."""
    residual = rig["arx1_residual_percent"].mean(0)
    assert np.all((4 <= residual) & (residual <= 8)), rig["arx1_residual_percent"]


def test_rig_a_higher_linear_order_barely_helps(rig):
    """A real recording: ARX(2,2) is 3-6 % better than ARX(1,1). Target: under 15 %."""
    assert np.all(rig["arx2_vs_arx1_percent"] > -15), rig["arx2_vs_arx1_percent"]


def test_smooth_preset_is_the_first_releases_cleaner_plant():
    """Kept as a preset: B0 negative, a third of the residual gone with ARX(2,2)."""
    smooth = _signatures("smooth", seeds=[0])
    assert np.all(smooth["B0"] < 0) and np.all(smooth["arx2_vs_arx1_percent"] < -20)
    assert np.all(smooth["arx1_residual_percent"] < 3)


def _finger_fit(preset, seeds=range(8)):
    ratios = []
    for seed in seeds:
        fit = AdapJ.fit(softctl.babble(PseudoRigidFinger(preset=preset), 100, seed=seed), 100)
        ratios.append([fit.A1[0, 0] / fit.A0[0, 0], fit.B0[0, 0]])
    return np.array(ratios)


def test_finger_paper_preset_gives_the_papers_initial_matrices():
    """Sec. 4.1.1: A0 = 2.89, A1 = -1.86, B0 = -0.55, i.e. A1/A0 = -0.64 and B0 = -0.55."""
    fits = _finger_fit("paper")
    ratio, b0 = fits.mean(0)
    assert ratio == pytest.approx(-0.64, abs=0.1) and b0 == pytest.approx(-0.55, abs=0.15), fits
    assert np.all(np.abs(fits[:, 0] + 0.64) < 0.1) and np.all(np.abs(fits[:, 1] + 0.55) < 0.15)


def test_finger_default_preset_is_first_order():
    """The default reading: the pole (A1/A0 = -0.82) and B0 ~ 0 of a first-order plant."""
    ratio, b0 = _finger_fit("default", seeds=range(3)).mean(0)
    assert ratio == pytest.approx(-np.exp(-0.1 / 0.5), abs=0.03) and abs(b0) < 0.05
