"""The simulated pneumatic manipulator: eq. 3.2, workspace, robots, hysteresis, obstacle, rates."""

import numpy as np
import pytest

import softctl
from softctl.models import PneumaticManipulator
from softctl.models.pneumatic import action_from_levels, chamber_levels, chamber_setpoints


def quiet(robot=1, **kw):
    """The deterministic physics: no tracker noise, no pressure fluctuations."""
    return PneumaticManipulator(robot, noise_std=0, pressure_noise=0, **kw)


def settle(plant, a, steps=100):
    plant.reset()
    for _ in range(steps):
        s = plant.step(a)
    return s


@pytest.mark.parametrize("a, expected", [((0.3, -0.6), (0.3, 0, 0, 0.6)), ((-1, 1), (0, 1, 1, 0)),
                                         ((0, 0), (0, 0, 0, 0))])
def test_eq_3_2_chamber_mapping(a, expected):
    assert np.allclose(chamber_setpoints()(a).full().ravel(), expected)
    assert np.allclose(chamber_levels(a), expected)                   # the numeric copy the rig uses
    assert np.allclose(action_from_levels(chamber_levels(a)), a)     # and its inverse (emulator)


@pytest.mark.parametrize("preset", ["rig", "smooth"])
def test_robot_1_workspace_is_the_papers(preset):
    plant = quiet(preset=preset)
    x_span = settle(plant, [1, 0])[0] - settle(plant, [-1, 0])[0]
    y_span = settle(plant, [0, 1])[1] - settle(plant, [0, -1])[1]
    assert x_span == pytest.approx(71.69, rel=0.10)
    assert y_span == pytest.approx(71.69, rel=0.10)


def test_softer_robot_2_reaches_further_stiffer_robot_3_less():
    reach = {r: np.linalg.norm(settle(quiet(r), [0.7, 0.4])) for r in (1, 2, 3)}
    assert reach[2] > reach[1] > reach[3]


@pytest.mark.parametrize("preset", ["rig", "smooth"])
def test_hysteresis_gives_two_branches(preset):
    plant = quiet(preset=preset)
    plant.reset()
    levels = np.linspace(-1, 1, 21)
    branches = []
    for sweep in (levels, levels[::-1]):
        xs = []
        for a in sweep:
            for _ in range(15):
                s = plant.step([a, 0])
            xs.append(s[0])
        branches.append(np.array(xs))
    up, down = branches[0], branches[1][::-1]
    assert down[10] - up[10] > 5.0          # at a_h = 0: mm apart, coming down above going up
    assert np.all(np.diff(up) > 0) and np.all(np.diff(down) > 0)


def test_obstacle_limits_motion_on_its_side_only():
    free, blocked = quiet(), quiet(obstacle=1.0)
    assert settle(blocked, [0, 1])[1] < settle(free, [0, 1])[1] - 3.0         # +y: chamber III's side
    assert settle(blocked, [0, -1])[1] == pytest.approx(settle(free, [0, -1])[1], abs=1e-4)
    assert settle(blocked, [1, 0])[0] == pytest.approx(settle(free, [1, 0])[0], abs=1e-3)
    blocked.set_params(obstacle=0.0)                                           # removed mid-run
    assert settle(blocked, [0, 1])[1] == pytest.approx(settle(free, [0, 1])[1], abs=1e-6)


def test_control_rate_changes_only_the_period():
    plants = {hz: quiet(dt=1 / hz) for hz in (8, 10, 15)}
    assert len({id(p.step_function) for p in plants.values()}) == 1          # one model
    # the same 2 s of action gives the same state whatever the period
    finals = []
    for hz, plant in plants.items():
        plant.reset()
        for _ in range(2 * hz):
            plant.step([0.6, -0.3])
        finals.append(plant.state)
    assert np.allclose(finals[0], finals[1], atol=1e-4) and np.allclose(finals[1], finals[2], atol=1e-4)
    assert {p.params["spring_wire"] for p in plants.values()} == {0.6}


def test_disturbance_moves_the_end():
    plant = quiet()
    rest = settle(plant, [0.2, 0.2])
    plant.set_params(disturbance_x=0.005)
    assert settle(plant, [0.2, 0.2])[0] > rest[0] + 2.0


def test_tracker_noise_is_seeded_and_sized():
    a, b = PneumaticManipulator(seed=4, pressure_noise=0), PneumaticManipulator(seed=4, pressure_noise=0)
    xs = np.array([a.step([0.1, 0.1]) for _ in range(300)])
    ys = np.array([b.step([0.1, 0.1]) for _ in range(300)])
    assert np.array_equal(xs, ys)
    clean = quiet()
    zs = np.array([clean.step([0.1, 0.1]) for _ in range(300)])
    assert np.std(xs - zs) == pytest.approx(0.1, rel=0.2)


@pytest.mark.parametrize("make", [softctl.tasks.spiral, softctl.tasks.star, softctl.tasks.lissajous,
                                  softctl.tasks.tuning_2d])
def test_2d_tasks_stay_inside_the_workspace(make):
    task = make()
    assert task.sd.shape[1] == 2 and np.abs(task.sd).max() < 35.0
    assert np.allclose(task.sd[0], 0.0, atol=1e-9) or make is softctl.tasks.tuning_2d


def test_pressure_fluctuations_are_seeded_and_the_same_at_every_rate():
    """"rig"'s pressure kicks: reproducible by seed, and a diffusion (rms ~ sqrt(dt)), so that the
    spread they cause in a held position is about the same at 10 and 50 Hz."""
    def spread(dt, seed):
        plant = PneumaticManipulator(dt=dt, noise_std=0, seed=seed)
        plant.reset(seed=seed)
        xs = np.array([plant.step([0.5, 0.0]) for _ in range(int(60 / dt))])
        return xs[int(5 / dt):, 0]
    assert np.array_equal(spread(0.1, 3), spread(0.1, 3))
    assert not np.array_equal(spread(0.1, 3), spread(0.1, 4))
    slow, fast = np.std(spread(0.1, 3)), np.std(spread(0.02, 3))
    assert slow > 0.3                                   # mm: the fluctuations show at the output
    assert fast == pytest.approx(slow, rel=0.35)
    assert np.std(spread(0.1, 3)) > 5 * np.std(
        np.array([quiet().step([0.5, 0.0]) for _ in range(600)])[50:, 0])
