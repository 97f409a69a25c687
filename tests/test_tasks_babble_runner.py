"""Tasks, motor babbling, the runner and its result files."""

import json

import numpy as np
import pytest

import softctl
from softctl import tasks
from softctl.controllers import AdapJ
from softctl.models import PseudoRigidFinger


def test_sine_steps_is_the_papers_task():
    task = tasks.sine_steps()
    assert task.dt == 0.1 and task.steps == 5000 and task.duration == pytest.approx(500.0)
    sd = task.sd[:, 0]
    t = task.time
    for level in (26.0, -52.0, 78.0, -105.0):
        start, end = task.marks[f"hold {level:g}"]
        window = sd[(t > start + 1e-9) & (t <= end + 1e-9)]
        assert window.size == 500 and np.all(window == level)
    jump = np.flatnonzero(np.diff(sd) != 0)
    assert any(sd[i] == -52.0 and sd[i + 1] == 78.0 for i in jump)   # the abrupt transition
    assert np.abs(sd).max() < 131.9                                    # inside the finger's range


def test_tuning_task_is_not_the_scored_one():
    tune, scored = tasks.tuning(), tasks.sine_steps()
    assert tune.sd.shape != scored.sd.shape or not np.allclose(tune.sd, scored.sd)
    assert np.abs(tune.sd).max() < 131.9


def test_tasks_join_and_check():
    joined = tasks.sine(10, 5, 10) + tasks.holds([1, 2], hold=5)
    assert joined.steps == 200 and joined.sd[100, 0] == pytest.approx(0.0, abs=1e-9)
    assert joined.marks["hold 2"] == (15.0, 20.0)
    with pytest.raises(ValueError):
        tasks.sine(10, 5, 10.05)
    with pytest.raises(ValueError):
        tasks.Task("bad", [0.0, np.nan], 0.1)


def test_babble_is_reproducible_bounded_and_held():
    finger = PseudoRigidFinger()
    d1, d2 = softctl.babble(finger, 200, seed=4), softctl.babble(finger, 200, seed=4)
    d3 = softctl.babble(finger, 200, seed=5)
    assert d1.s.shape == (201, 1) and d1.a.shape == (200, 1)
    assert np.array_equal(d1.s, d2.s) and np.array_equal(d1.a, d2.a)
    assert not np.array_equal(d1.a, d3.a)
    assert np.abs(d1.a).max() <= 1
    changes = np.flatnonzero(np.diff(d1.a[:, 0]) != 0)
    holds = np.diff(np.concatenate([[-1], changes, [199]]))
    assert holds[:-1].min() >= 1 and holds[:-1].max() <= 5


def test_dataset_head_and_round_trip(tmp_path):
    data = softctl.babble(PseudoRigidFinger(), 50, seed=0)
    head = data.head(20)
    assert len(head) == 20 and head.s.shape == (21, 1)
    data.save(tmp_path / "d.npz")
    back = softctl.Dataset.load(tmp_path / "d.npz")
    assert np.array_equal(back.s, data.s) and back.dt == data.dt
    with pytest.raises(ValueError):
        softctl.Dataset(np.zeros((5, 1)), np.zeros((5, 1)), 0.1)


def test_run_records_everything_and_saves_design_shape(tmp_path):
    finger = PseudoRigidFinger()
    controller = AdapJ.fit(softctl.babble(finger, 100, seed=0))
    task = tasks.sine(50, 10, 20)
    result = softctl.run(finger, controller, task)
    assert result.s.shape == (201, 1) and result.a.shape == (200, 1)
    assert result.step_time.shape == (200,) and np.all(result.step_time > 0)
    assert result.parameters.shape == (201, 3)
    assert result.mae == pytest.approx(np.mean(np.abs(result.s[1:, 0] - task.sd[1:, 0])))
    result.save(tmp_path)
    doc = json.loads((tmp_path / "result.json").read_text())
    for key in ("controller", "plant", "task", "mae_mm", "std_mm", "step_time_us_median",
                "step_time_us_p99", "n_params", "fit_time_ms", "n_fit_samples",
                "matrices_initial", "matrices_final"):
        assert key in doc
    assert doc["controller"] == "adapj" and doc["n_params"] == 3 and doc["n_fit_samples"] == 100
    assert set(doc["matrices_final"]) == {"A0", "A1", "B0"}
    assert doc["matrices_final"]["A0"] == result.parameters[-1, :1].reshape(1, 1).tolist()
    back = softctl.Result.load(tmp_path)
    assert np.array_equal(back.s, result.s) and back.mae == result.mae


def test_run_refuses_mismatched_task():
    finger = PseudoRigidFinger(dt=0.125)
    controller = AdapJ([[0.03]], [[-0.02]], [[0.0]])
    with pytest.raises(ValueError, match="dt"):
        softctl.run(finger, controller, tasks.sine(10, 5, 10))


def test_protocols_are_met():
    assert isinstance(PseudoRigidFinger(), softctl.Plant)
    assert isinstance(AdapJ([[0.03]], [[-0.02]], [[0.0]]), softctl.Controller)
