"""The shared plant: conservation laws, closed forms, convergence order, input checks."""

import numpy as np
import pytest

from flexbee_opt import FlexbeeModel, Plant
from flexbee_opt.rotations import rotation_from_quat_np


def _tumbling_state(model):
    x = model.hover_state(position=(0.0, 0.0, 10.0))
    x[10:13] = [1.0, -2.0, 3.0]  # near the intermediate axis: a demanding motion
    return x


def test_torque_free_tumbling_conserves_momentum_and_energy(params):
    model = FlexbeeModel(params, inputs="forces")
    plant = Plant(model, abstol=1e-12, reltol=1e-12)
    x0 = plant.reset(_tumbling_state(model))
    J = np.array(params.inertia)

    def momentum(x):
        return rotation_from_quat_np(x[6:10]) @ (J * x[10:13])

    def energy(x):
        return 0.5 * np.sum(J * x[10:13] ** 2)

    for _ in range(500):
        x = plant.step(np.zeros(12), 0.02)
    assert plant.t == pytest.approx(10.0)
    assert np.linalg.norm(momentum(x) - momentum(x0)) / np.linalg.norm(momentum(x0)) < 1e-9
    assert abs(energy(x) - energy(x0)) / energy(x0) < 1e-9
    assert not np.allclose(x[10:13], x0[10:13], atol=0.1)  # it did tumble


def test_free_fall_matches_closed_form(params):
    model = FlexbeeModel(params)
    plant = Plant(model)
    x0 = model.hover_state(position=(1.0, 2.0, 100.0))
    x0[3:6] = [0.5, -1.0, 2.0]
    plant.reset(x0)
    u = np.zeros(12)  # no thrust
    for _ in range(40):
        x = plant.step(u, 0.05)
    t = 2.0
    expected = x0[0:3] + x0[3:6] * t - 0.5 * np.array([0, 0, params.gravity]) * t**2
    np.testing.assert_allclose(x[0:3], expected, atol=1e-8)
    np.testing.assert_allclose(x[3:6], x0[3:6] - np.array([0, 0, params.gravity]) * t, atol=1e-8)


def test_rk4_converges_at_fourth_order(params):
    model = FlexbeeModel(params, inputs="forces")
    u = np.tile([0.3, -0.2, 3.2], 4)
    u[2] += 0.5  # an unbalanced thrust: translation and rotation together
    reference = Plant(model, abstol=1e-13, reltol=1e-13)
    reference.reset(_tumbling_state(model))
    x_ref = reference.step(u, 0.5)
    errors = []
    for steps in (8, 16, 32):
        plant = Plant(model, method="rk4", rk4_steps=steps)
        plant.reset(_tumbling_state(model))
        errors.append(np.linalg.norm(plant.step(u, 0.5) - x_ref))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 3.7) and np.all(orders < 4.4), orders


def test_hover_stays_put_and_history_is_recorded(params):
    model = FlexbeeModel(params, thrust_lag=True, servo_dynamics=True)
    plant = Plant(model)
    x0 = plant.reset(model.hover_state(position=(0, 0, 1)))
    for _ in range(10):
        plant.step(model.hover_input(), 0.01)
    history = plant.history
    assert history.t.shape == (11,) and history.x.shape == (11, model.nx) and history.u.shape == (10, 12)
    np.testing.assert_allclose(history.x[-1], x0, atol=1e-10)


def test_quaternion_stays_unit(params):
    model = FlexbeeModel(params, inputs="forces")
    plant = Plant(model, method="rk4", rk4_steps=1)
    plant.reset(_tumbling_state(model))
    for _ in range(200):
        x = plant.step(np.zeros(12), 0.05)
        assert np.linalg.norm(x[6:10]) == pytest.approx(1.0, abs=1e-14)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_raises_before_touching_state(params, bad):
    model = FlexbeeModel(params)
    plant = Plant(model)
    x0 = plant.reset(model.hover_state())
    u = model.hover_input()
    u[9] = bad
    with pytest.raises(ValueError, match=r"u has non-finite entries at indices \[9\]"):
        plant.step(u, 0.01)
    np.testing.assert_array_equal(plant.x, x0)
    assert plant.t == 0.0 and len(plant.history.t) == 1


def test_bad_plant_arguments_are_named(params):
    model = FlexbeeModel(params)
    plant = Plant(model)
    with pytest.raises(ValueError, match="dt"):
        plant.step(model.hover_input(), 0.0)
    with pytest.raises(ValueError, match="u must have 12"):
        plant.step(np.zeros(3), 0.01)
    with pytest.raises(ValueError, match="x0"):
        plant.reset(np.full(model.nx, np.nan))
    with pytest.raises(ValueError, match="method"):
        Plant(model, method="euler")
    with pytest.raises(ValueError, match="p has non-finite"):
        Plant(model, p=[1.2, 0.01, 0.01, 0.01, np.nan, 0, 0])


def test_mass_mismatch_through_parameters(params):
    model = FlexbeeModel(params)
    heavy = model.default_parameters(mass=1.1 * params.mass)
    plant = Plant(model, p=heavy)
    plant.reset(model.hover_state(position=(0, 0, 5)))
    x = plant.step(model.hover_input(), 1.0)
    expected_acc = params.mass * params.gravity / (1.1 * params.mass) - params.gravity
    assert x[5] == pytest.approx(expected_acc, rel=1e-8)


def test_a_second_thread_inside_a_plant_is_refused_and_changes_nothing(params):
    """A plant carries state: a second thread entering step/reset/set_parameters while another is inside
    raises ConcurrentUseError, and the refused calls leave no trace: the shared plant then holds exactly
    the state and history of a plant stepped once alone (one plant per thread, docs/reliability.md)."""
    import threading

    from flexbee_opt.concurrency import ConcurrentUseError

    model = FlexbeeModel(params, inputs="forces")
    # CasADi's rk (compiled=False): its integrator object is what this test holds the first thread inside
    plant, alone = Plant(model, method="rk4", compiled=False), Plant(model, method="rk4", compiled=False)
    x0 = _tumbling_state(model)
    plant.reset(x0)
    alone.reset(x0)
    u = np.full(model.nu, 0.3)
    integrator = plant._integrator
    inside, release = threading.Event(), threading.Event()

    def slow_integrator(**kwargs):  # hold the first thread inside step()
        inside.set()
        release.wait(10)
        return integrator(**kwargs)

    plant._integrator = slow_integrator
    first = threading.Thread(target=plant.step, args=(u, 0.05))
    first.start()
    try:
        assert inside.wait(10)
        with pytest.raises(ConcurrentUseError, match="one plant per thread"):
            plant.step(u, 0.05)
        with pytest.raises(ConcurrentUseError):
            plant.reset(model.hover_state())
        with pytest.raises(ConcurrentUseError):
            plant.set_parameters(plant.p * 2)
    finally:
        release.set()
        first.join()
    plant._integrator = integrator
    np.testing.assert_array_equal(plant.x, alone.step(u, 0.05))
    np.testing.assert_array_equal(plant.p, alone.p)
    assert plant.history.t.tolist() == alone.history.t.tolist()
    # handing over is not sharing: once the first thread has left, this thread steps it
    np.testing.assert_array_equal(plant.step(u, 0.05), alone.step(u, 0.05))


@pytest.mark.parametrize("conditions", ["ideal", "lab"])
def test_the_scenarios_fixed_step_plant_flies_the_cvodes_flight(params, conditions):
    """Scenario files default to fixed-step RK4 (scenarios.SCENARIO_PLANT_METHOD) for speed; it must fly the
    same closed-loop flight as cvodes at 1e-10: same trajectory to micrometres, same RMSE (under lab, with
    the actuator pipeline's shorter pieces, sensors and the EKF in the loop)."""
    import dataclasses

    from flexbee_opt.scenarios import SCENARIO_PLANT_METHOD, load_scenario
    from flexbee_opt.simulation import simulate

    scenario = load_scenario("circle")
    assert scenario.plant.method == SCENARIO_PLANT_METHOD == "rk4"
    logs = {method: simulate(dataclasses.replace(scenario, plant=dataclasses.replace(scenario.plant, method=method)),
                             "pid", duration=4.0, params=params, conditions=conditions, seed=0)
            for method in ("cvodes", "rk4")}
    fixed, reference = logs["rk4"], logs["cvodes"]
    assert np.max(np.abs(fixed.position - reference.position)) < 1e-6  # [m]; measured 1e-9 over 15 s
    assert np.max(np.abs(fixed.quaternion - reference.quaternion)) < 1e-6

    def rmse(log):
        return np.sqrt(np.mean(np.sum((log.position - log.position_ref) ** 2, axis=1)))

    assert rmse(fixed) == pytest.approx(rmse(reference), rel=1e-5)


def test_a_bounded_rk4_step_splits_a_call_by_its_length(params):
    """With rk4_max_step a call takes ceil(dt / max_step) steps: a whole period is exactly the rk4_steps plant
    (bit for bit), and a period flown as pieces lands where one call lands to RK4's error."""
    model = FlexbeeModel(params, inputs="forces")
    fixed, bounded = Plant(model, method="rk4", rk4_steps=4), Plant(model, method="rk4", rk4_max_step=0.005)
    x0 = _tumbling_state(model)
    u = np.full(model.nu, 0.3)
    for plant in (fixed, bounded):
        plant.reset(x0)
    np.testing.assert_array_equal(fixed.step(u, 0.02), bounded.step(u, 0.02))
    whole, pieces = Plant(model, method="rk4", rk4_max_step=0.005), Plant(model, method="rk4", rk4_max_step=0.005)
    for plant in (whole, pieces):
        plant.reset(x0)
    x_whole = whole.step(u, 0.02)
    for piece in (0.005, 0.001, 0.014):  # what lab's actuator pipeline does to a period: 1 + 1 + 3 steps
        x_pieces = pieces.step(u, piece)
    assert pieces.t == pytest.approx(whole.t)
    np.testing.assert_allclose(x_pieces, x_whole, atol=1e-8)
    with pytest.raises(ValueError, match="rk4_max_step"):
        Plant(model, method="rk4", rk4_max_step=0.0)
