"""softctl.analysis.linearise against known answers, and its section of `softctl analyze`."""

import json

import casadi as ca
import control as ct
import numpy as np
import pytest
from scipy.linalg import expm

import softctl
from softctl import analysis
from softctl.controllers import AdapJ
from softctl.models import PneumaticManipulator, PseudoRigidFinger, SimulatedPlant, SymbolicModel
from softctl.report_analysis import analyze_run

# A linear test plant, xdot = A x + k B a, s = C x: a lightly damped pair (-1 +- 2j) and a lag (-4).
A_LIN = np.array([[-1.0, 2.0, 0.0], [-2.0, -1.0, 0.5], [0.0, 0.0, -4.0]])
B_LIN = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
C_LIN = np.array([[10.0, 0.0, 0.0], [0.0, 0.0, 5.0]])      # mm per unit of state
DT = 0.05


def linear_plant() -> SimulatedPlant:
    x, a, k = ca.SX.sym("x", 3), ca.SX.sym("a", 2), ca.SX.sym("k")
    xdot = ca.DM(A_LIN) @ x + k * ca.DM(B_LIN) @ a
    model = SymbolicModel(x=x, a=a, p=k, ode=xdot, xdot=xdot, output=ca.DM(C_LIN) @ x,
                          parameters={"k": 1.0}, x0=np.zeros(3),
                          state_names=["position", "velocity", "lag"], action_names=["push", "pull"],
                          output_names=["x", "z"])
    return SimulatedPlant(model, dt=DT)


def radau_iia(Z):
    """The stability function of 3-stage Radau IIA, the (2, 3) Pade approximant of exp(Z)."""
    eye = np.eye(Z.shape[0])
    P = eye + 2 * Z / 5 + Z @ Z / 20
    Q = eye - 3 * Z / 5 + 3 * Z @ Z / 20 - Z @ Z @ Z / 60
    return np.linalg.solve(Q, P)


def test_linear_model_gives_the_radau_discretisation_and_the_continuous_dc_gain():
    plant = linear_plant()
    a_op = np.array([0.3, -0.2])
    lin = analysis.linearise(plant, a_op)
    Ad, Bd, C = np.asarray(lin.system.A), np.asarray(lin.system.B), np.asarray(lin.system.C)
    assert lin.system.isdtime() and lin.system.dt == DT
    # a held action is a constant state: one Radau step of [x; a] is R(dt [[A, B], [0, 0]])
    augmented = np.zeros((5, 5))
    augmented[:3, :3], augmented[:3, 3:] = A_LIN, B_LIN
    step = radau_iia(DT * augmented)
    assert np.allclose(Ad, step[:3, :3], rtol=0, atol=1e-12) and np.allclose(Bd, step[:3, 3:], rtol=0, atol=1e-12)
    # ... which is the exact zero-order hold to Radau's order 5: error ~ (|lambda| dt)^6 / 7200
    exact = expm(DT * augmented)
    assert np.allclose(Ad, exact[:3, :3], rtol=0, atol=1e-6) and np.allclose(Bd, exact[:3, 3:], rtol=0, atol=1e-6)
    assert np.abs(Ad - step[:3, :3]).max() < 1e-3 * np.abs(Ad - exact[:3, :3]).max()   # Radau's, not expm's
    # the Jacobians of the plant's own step, by central differences
    model, p = plant.discrete(), plant.param_vector
    F = lambda x, a: model.F(x, a, p).full().ravel()
    eps = 1e-6
    fd_A = np.column_stack([(F(lin.x_op + eps * e, a_op) - F(lin.x_op - eps * e, a_op)) / (2 * eps)
                            for e in np.eye(3)])
    fd_B = np.column_stack([(F(lin.x_op, a_op + eps * e) - F(lin.x_op, a_op - eps * e)) / (2 * eps)
                            for e in np.eye(2)])
    assert np.allclose(Ad, fd_A, atol=1e-8) and np.allclose(Bd, fd_B, atol=1e-8)
    assert np.allclose(C, C_LIN) and np.allclose(lin.system.D, 0)
    # the steady state held from rest, and the DC gain -C A^-1 B of the continuous model
    x_ss = -np.linalg.solve(A_LIN, B_LIN @ a_op)
    assert np.allclose(lin.x_op, x_ss, atol=1e-8) and np.allclose(lin.s_op, C_LIN @ x_ss, atol=1e-7)
    assert np.allclose(lin.dc_gain, -C_LIN @ np.linalg.solve(A_LIN, B_LIN), rtol=1e-9, atol=1e-9)
    assert np.allclose(lin.dc_gain, ct.dcgain(lin.system), rtol=1e-9)
    assert lin.system.state_labels == ["position", "velocity", "lag"]
    assert lin.system.input_labels == ["push", "pull"] and lin.system.output_labels == ["x", "z"]
    # the same from a (DiscreteModel, params) pair, and at a given state
    pair = analysis.linearise((model, p), a_op)
    assert np.array_equal(pair.system.A, lin.system.A) and pair.hold_steps == lin.hold_steps
    given = analysis.linearise(plant, a_op, x_op=x_ss)
    assert given.hold_steps == 0 and np.allclose(given.system.A, Ad, atol=1e-12)
    # another period: a different discretisation of the same model
    assert np.allclose(analysis.linearise(plant, a_op, dt=2 * DT).system.A, radau_iia(2 * DT * A_LIN), atol=1e-10)


def finger_slow_pole(finger, q, dt):
    """The bending mode's pole at angle q, one Radau step R(lambda dt) (~ e^(lambda dt)): lambda the
    slow root of B(q) s^2 + d s + k, with the inertia B(q) = m |dp/dq|^2 of the mass at the chord's
    midpoint (models/finger.py)."""
    p = finger.params
    L, m, d, k = p["length"], p["mass"], p["damping"], p["bending_stiffness"] / p["length"]
    dx = (q * np.sin(q) - (1 - np.cos(q))) / q**2      # d/dq (1 - cos q) / q
    dy = (q * np.cos(q) - np.sin(q)) / q**2            # d/dq sin q / q
    inertia = m * (L / 2) ** 2 * (dx**2 + dy**2)
    slow = (-d + np.sqrt(d**2 - 4 * inertia * k)) / (2 * inertia)
    return radau_iia(np.array([[slow * dt]]))[0, 0]


def finger_steady_state_mm(plant, a, steps=300):
    """The tip after holding ``a`` from rest on the plant itself (its own, compiled step)."""
    plant.reset()
    for _ in range(steps):                   # the slow pole e^-0.2 per step: 0.82^300 ~ 1e-26
        s = plant.step([a])
    return float(s[0])


def test_finger_dc_gain_is_the_slope_of_the_steady_state_and_the_poles_are_the_physics():
    finger = PseudoRigidFinger()
    a_op, e = 0.4, 1e-3
    lin = analysis.linearise(finger, [a_op])
    slope = (finger_steady_state_mm(finger, a_op + e) - finger_steady_state_mm(finger, a_op - e)) / (2 * e)
    # the holds end within the Radau rootfinder's tolerance (~1e-6 mm), i.e. 5e-4 mm per unit
    # action in the difference quotient, and its truncation is e^2 s'''/6 ~ 1e-4: 1e-5 of ~150
    assert lin.dc_gain[0, 0] == pytest.approx(slope, rel=1e-5)
    # the statics: s = 1000 L (1 - cos q) / q with q = G a / k, k = EI / L
    p = finger.params
    k = p["bending_stiffness"] / p["length"]
    q = p["actuation_gain"] * a_op / k
    dsdq = 1000 * p["length"] * (q * np.sin(q) - (1 - np.cos(q))) / q**2
    assert lin.s_op[0] == pytest.approx(1000 * p["length"] * (1 - np.cos(q)) / q, abs=1e-5)
    assert lin.dc_gain[0, 0] == pytest.approx(dsdq * p["actuation_gain"] / k, rel=1e-6)
    poles = lin.system.poles()
    assert np.all(np.abs(poles) < 1)
    # the bending mode, time constant about d / k = 0.5 s (the inertia makes it 1e-5 faster);
    # the inertial one (50 us) damped out by Radau's L-stability
    assert np.max(poles.real) == pytest.approx(finger_slow_pole(finger, lin.x_op[0], finger.dt), abs=1e-10)
    assert np.max(poles.real) == pytest.approx(np.exp(-finger.dt * k / p["damping"]), abs=1e-4)
    assert np.min(np.abs(poles)) < 0.01


def test_finger_paper_reading_adds_the_actuator_pole():
    finger = PseudoRigidFinger(preset="paper")          # 5 Hz, actuator lag 0.1 s
    lin = analysis.linearise(finger, [-0.5])
    assert lin.system.nstates == 3 and lin.system.state_labels == ["q", "qdot", "u"]
    poles = np.sort(np.abs(lin.system.poles()))[::-1]
    assert poles[0] == pytest.approx(finger_slow_pole(finger, lin.x_op[0], 0.2), abs=1e-10)  # ~ e^(-dt k / d)
    assert poles[1] == pytest.approx(radau_iia(np.array([[-0.2 / 0.1]]))[0, 0], abs=1e-10)  # dt / actuation_time
    assert poles[1] == pytest.approx(np.exp(-0.2 / 0.1), abs=2e-3)        # order 5 at dt / tau = 2
    # the steady state does not depend on the lag: the default reading's, within the holds' tolerance
    default = analysis.linearise(PseudoRigidFinger(dt=0.2), [-0.5])
    assert lin.s_op[0] == pytest.approx(default.s_op[0], abs=1e-5)
    assert lin.dc_gain[0, 0] == pytest.approx(default.dc_gain[0, 0], rel=1e-6)


def test_manipulator_names_shapes_and_its_hysteresis():
    plant = PneumaticManipulator(noise_std=0.0, pressure_noise=0.0)
    a_op = np.array([0.5, 0.2])
    lin = analysis.linearise(plant, a_op)
    system = lin.system
    assert (system.nstates, system.ninputs, system.noutputs) == (8, 2, 2)
    assert system.state_labels == plant.model.state_names == ["p_I", "p_II", "p_III", "p_IV",
                                                              "b_x", "b_y", "z_x", "z_y"]
    assert system.input_labels == ["a_h", "a_v"] and system.output_labels == ["x", "y"]
    assert np.asarray(system.A).shape == (8, 8) and np.asarray(system.B).shape == (8, 2)
    assert np.asarray(system.C).shape == (2, 8) and np.allclose(system.D, 0)
    assert lin.x_op.shape == (8,) and lin.s_op.shape == (2,) and system.dt == plant.dt
    # Bouc-Wen: a continuum of rest states, one pole at 1 per plane, which the input does not move
    assert np.sum(np.abs(system.poles() - 1) < 1e-6) == 2
    gain = lin.dc_gain
    assert np.isfinite(gain).all() and gain[0, 0] > 25 and gain[1, 1] > 25 and abs(gain[0, 1]) < 0.1 * gain[0, 0]
    assert not np.allclose(ct.dcgain(system), gain, rtol=0.05)     # python-control's inverts I - A as it is
    # the small-signal gain lies between the loading (+) and unloading (-) branches' from the hold
    branches = []
    for sign in (1, -1):
        plant.reset()
        for _ in range(100):
            s0 = plant.step(a_op)
        for _ in range(100):
            s1 = plant.step(a_op + sign * np.array([1e-3, 0.0]))
        branches.append((s1[0] - s0[0]) / (sign * 1e-3))
    assert s0 == pytest.approx(lin.s_op, abs=1e-6)
    assert min(branches) < gain[0, 0] < max(branches) and max(branches) - min(branches) > 1.0


def test_dc_gain_of_an_integrator_is_infinite():
    integrator = ct.ss([[1.0]], [[0.1]], [[1.0]], 0, 0.1)
    assert np.isinf(analysis.dc_gain(integrator)).all()
    lag = ct.ss([[-2.0]], [[1.0]], [[3.0]], 0)                    # continuous: 3 / 2
    assert analysis.dc_gain(lag)[0, 0] == pytest.approx(1.5)


@pytest.mark.parametrize("a_op, match", [([0.1, 0.2], "shape"), ([np.nan], "finite"), ([1.5], r"\[-1, 1\]"),
                                         (-1.01, r"\[-1, 1\]")])
def test_bad_action_raises(a_op, match):
    with pytest.raises(ValueError, match=match):
        analysis.linearise(PseudoRigidFinger(), a_op)


def test_bad_state_params_and_targets_raise():
    finger = PseudoRigidFinger()
    with pytest.raises(ValueError, match="x_op"):
        analysis.linearise(finger, [0.1], x_op=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="x_op"):
        analysis.linearise(finger, [0.1], x_op=[np.nan, 0.0])
    with pytest.raises(ValueError, match="params"):
        analysis.linearise((finger.discrete(), np.zeros(2)), [0.1])
    with pytest.raises(ValueError, match="dt"):
        analysis.linearise(finger, [0.1], dt=-0.1)
    with pytest.raises(TypeError, match="simulated plant"):
        analysis.linearise("finger", [0.1])
    with pytest.raises(RuntimeError, match="no steady state in 3 steps"):
        analysis.linearise(finger, [0.1], max_steps=3)
    with pytest.raises(ValueError, match="out of reach"):
        analysis.holding_action(finger, [140.0])                 # the finger's range is 131.9 mm
    with pytest.raises(ValueError, match="s_target"):
        analysis.holding_action(finger, [np.nan])
    assert analysis.holding_action(finger, [-52.0])[0] == pytest.approx(-0.31752, abs=1e-4)


def test_analyze_shows_the_plants_linearisation_beside_adapjs(tmp_path):
    plant = PseudoRigidFinger()
    controller = AdapJ.fit(softctl.babble(plant, 100, seed=0))
    task = softctl.tasks.sine(50.0, 10.0, 20.0) + softctl.tasks.holds([30.0, -40.0], hold=10.0)
    result = softctl.run(plant, controller, task)
    run = result.save(tmp_path / "run")
    report = analyze_run(run, tmp_path / "report")
    lin = report["linearisation"]
    assert lin["preset"] == "default" and not lin["preset_recorded"]
    assert lin["replay_rms_error_mm"][0] < 1e-6                   # the rebuilt plant is the run's
    points = {p["label"]: p for p in lin["operating_points"]}
    assert list(points) == ["hold -40", "hold 30"]
    for label, level in (("hold -40", -40.0), ("hold 30", 30.0)):
        point = points[label]
        assert point["s_op_mm"][0] == pytest.approx(level, abs=1e-4)
        truth = analysis.linearise(plant, point["a_op"])
        assert point["dc_gain_mm_per_action"][0][0] == pytest.approx(truth.dc_gain[0, 0], rel=1e-9)
        assert point["first_step_gain_mm_per_action"][0][0] == pytest.approx(
            (np.asarray(truth.system.C) @ np.asarray(truth.system.B)).item(), rel=1e-9)
        assert point["slowest_time_constant_s"] == pytest.approx(0.5, abs=1e-4)
        # AdapJ holds the level with the action that holds it from rest (no hysteresis here)
        assert point["a_held_by_run"][0] == pytest.approx(point["a_op"][0], abs=2e-3)
    final = {k: np.asarray(v) for k, v in result.info["matrices_final"].items()}
    implied = analysis.implied_plant((final["A0"], final["A1"], final["B0"]), plant.dt)
    assert lin["implied_final"]["dc_gain_mm_per_action"][0][0] == pytest.approx(analysis.dc_gain(implied)[0, 0])
    assert lin["implied_final"]["first_step_gain_mm_per_action"][0][0] == pytest.approx(1 / final["A0"][0, 0])
    assert "implied_initial" in lin
    text = (tmp_path / "report" / "analysis.md").read_text()
    assert "## The plant's own model beside AdapJ's" in text and "| AdapJ implied, final matrices |" in text
    assert "the run records no preset" in text and "| hold 30 | [30.0] |" in text
    assert (tmp_path / "report" / "linearisation.png").read_bytes()[:4] == b"\x89PNG"
    on_disk = json.loads((tmp_path / "report" / "analysis.json").read_text())
    assert on_disk["linearisation"]["operating_points"][1]["dc_gain_mm_per_action"] == \
        points["hold 30"]["dc_gain_mm_per_action"]

    # a run of a plant softctl does not simulate: one line saying why
    summary = json.loads((run / "result.json").read_text())
    summary["plant"] = "rig"
    (run / "result.json").write_text(json.dumps(summary))
    report = analyze_run(run, tmp_path / "rig_report")
    assert "not a simulated softctl plant" in report["linearisation"]["skipped"]
    text = (tmp_path / "rig_report" / "analysis.md").read_text()
    assert "Skipped: the run's plant 'rig' is not a simulated softctl plant" in text
    assert not (tmp_path / "rig_report" / "linearisation.png").exists()
