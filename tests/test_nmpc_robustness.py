"""NMPC under mismatch: fallback takeover from the disturbance estimate, the locked tilt reference, the servo gate."""

import numpy as np
import pytest

from flexbee_opt.control.base import Reference
from flexbee_opt.control.nmpc import NmpcController
from flexbee_opt.control.pid import CascadedPid
from flexbee_opt.rotations import quat_from_euler

HOVER_POSITION = np.array([0.0, 0.0, 1.0])


def _failing_state(controller):
    """Rolled 60 deg and spinning at 20 rad/s: the 30 deg attitude limit cannot hold one stage later."""
    x = controller.ocp.model.hover_state(HOVER_POSITION)
    x[6:10] = quat_from_euler(np.radians(60.0), 0.0, 0.0)
    x[10] = 20.0
    return x


def test_fallback_takes_over_with_the_estimated_disturbance_not_stale_integrators(params):
    pid = CascadedPid(params)
    # an iteration cap the QP cannot meet from this state makes the solve fail (the QP itself is feasible)
    controller = NmpcController(params, fallback=pid, solver_options={"qp_max_iterations": 1})
    x = _failing_state(controller)
    controller.reset(x)
    wind = np.array([0.6, -0.4, -1.2])  # what the NMPC has learnt [N, world]
    controller.disturbance_estimate = wind.copy()
    pid.translation.integral = np.array([2.5, 2.5, 2.5])  # stale, from an old use
    reference = Reference(position=HOVER_POSITION)
    out = controller.compute(0.0, x, reference)
    assert out.status == "fallback"
    # one PID step from integrators -d/m: the same as a fresh PID seeded by hand
    seeded = CascadedPid(params)
    seeded.reset(x)
    seeded.translation.integral = -wind / params.mass
    expected = seeded.compute(0.0, x, reference)
    np.testing.assert_allclose(out.commands, expected.commands, atol=1e-12)
    np.testing.assert_allclose(pid.translation.integral, seeded.translation.integral, atol=1e-12)
    # consecutive failures: the fallback stays warm (its integrators are not re-seeded every step)
    pid.translation.integral = np.array([0.3, 0.0, 0.0])
    controller.compute(controller.dt, x, reference)
    assert abs(pid.translation.integral[0] - 0.3) < 0.2


def test_locked_stages_reference_the_tilt_that_balances_the_estimated_wind(params):
    from flexbee_opt.control.base import Mode
    from flexbee_opt.shapes import grasp_shape
    from flexbee_opt.rotations import rotation_from_quat_np

    controller = NmpcController(params)
    wind = np.array([0.6, -0.4, 0.0])
    controller.disturbance_estimate = wind.copy()
    shape = grasp_shape(params, np.radians(30), skew=np.radians(10))
    refs = [Reference(position=HOVER_POSITION, mode=Mode.LOCKED, nozzle_shape=shape),
            Reference(position=HOVER_POSITION)]
    blocks, locked = controller._stage_blocks(refs, np.array([1.0, 0.0, 0.0, 0.0]))
    stage = controller.ocp.layout.stage
    assert list(locked) == [True, False]
    # locked: the body z axis along the force that cancels the wind and carries the weight
    z_axis = rotation_from_quat_np(blocks[0, stage.attitude])[:, 2]
    needed = params.mass * params.gravity * np.array([0, 0, 1.0]) - wind
    np.testing.assert_allclose(z_axis, needed / np.linalg.norm(needed), atol=1e-9)
    # fully actuated: the nozzles tilt instead, the body keeps the reference's level attitude
    np.testing.assert_allclose(blocks[1, stage.attitude], [1.0, 0.0, 0.0, 0.0])


def test_disturbance_estimate_holds_while_the_nozzles_are_re_aimed(params):
    from flexbee_opt.allocation import forces_from_commands

    controller = NmpcController(params)
    x = controller.ocp.model.hover_state(HOVER_POSITION)
    controller.reset(x)
    controller.compute(0.0, x, Reference(position=HOVER_POSITION))
    # the servos are being re-aimed by 10 deg: a velocity error now is their lag, not a disturbance
    controller._earlier_forces = controller._applied_forces.copy()
    hover = params.hover_thrust
    controller._applied_forces = forces_from_commands(np.full(4, np.radians(10)), np.zeros(4),
                                                      np.full(4, hover)).reshape(-1)
    x_next = x.copy()
    x_next[3] = 0.05
    controller._update_disturbance(controller.dt, x_next)
    np.testing.assert_array_equal(controller.disturbance_estimate, 0.0)
    assert controller.disturbance_holds == 1


def _circle_fast_rmse(log):
    return float(np.sqrt(np.mean(np.sum((log.position - log.position_ref) ** 2, axis=1))))


def test_circle_fast_under_lab_flies_without_fallback_or_tumble(params):
    """The realistic lab flight (EKF estimate, 5 ms delay, servo PWM frames, a drawn vehicle): with ideal
    actuators in the prediction this tumbled within 0.5 s (68 fallbacks in 3 s); the actuator states keep
    the loop within what the servos and fans can follow."""
    from flexbee_opt.simulation import simulate

    log = simulate("circle_fast", "nmpc", duration=2.5, conditions="lab", seed=0)
    assert all(status == "ok" for status in log.status)
    assert np.degrees(np.max(np.abs(log.euler[:, 0:2]))) < 5.0
    assert _circle_fast_rmse(log) < 0.02  # m; measured 0.5-0.7 cm


def test_twice_the_issue_noise_and_one_period_late_do_not_break_it(params):
    """Issue 13's wrapped test at twice its noise (2 mm, 2 cm/s, 0.4 deg, 0.02 rad/s) with the command one
    period late, the controller told its delay: no fallback, centimetre tracking (main tumbled at 1x)."""
    from flexbee_opt.bench.nmpc_wrapped import NoisyAndLate
    from flexbee_opt.scenarios import load_scenario
    from flexbee_opt.simulation import build_pid, simulate

    scenario = load_scenario("circle_fast")
    nmpc = NmpcController(params, trajectory=scenario.trajectory(params), fallback=build_pid(scenario, params),
                          delay=scenario.control_period)
    wrapped = NoisyAndLate(nmpc, (2e-3, 2e-2, np.radians(0.4), 2e-2), late=True, seed=0)
    log = simulate(scenario, wrapped, duration=2.5, conditions="ideal", seed=0)
    assert all(status == "ok" for status in log.status)
    assert np.degrees(np.max(np.abs(log.euler[:, 0:2]))) < 5.0
    assert _circle_fast_rmse(log) < 0.03  # m; measured about 1.2 cm


def test_soft_attitude_limit_keeps_the_qp_feasible_and_is_exact_inside(params):
    """Rolled 60 deg and spinning: the hard limit was infeasible (the PID took over); the slack carries the
    excess and the solve succeeds. From hover the limit can hold: every slack is zero (exact penalty)."""
    # solved to convergence, so the slack is the nonlinear shortfall (one RTI step gives its linearisation)
    controller = NmpcController(params, solver="ipopt", solver_options={"max_iterations": 300})
    x = _failing_state(controller)
    controller.reset(x)
    out = controller.compute(0.0, x, Reference(position=HOVER_POSITION))
    assert out.status == "ok"
    slack = controller.prediction.slack
    assert np.max(slack) > 0.1  # R33 short of cos(30 deg) by that much somewhere along the horizon
    plan = controller.prediction.x
    body_z = 1 - 2 * (plan[1:-1, 7] ** 2 + plan[1:-1, 8] ** 2)
    np.testing.assert_allclose(np.maximum(np.cos(controller.ocp.attitude_max) - body_z, 0.0), slack[1:], atol=1e-4)
    hover = controller.ocp.model.hover_state(HOVER_POSITION)
    controller.reset(hover)
    controller.compute(0.0, hover, Reference(position=HOVER_POSITION + [0.3, 0.0, 0.0]))
    np.testing.assert_allclose(controller.prediction.slack, 0.0, atol=1e-6)


def test_moment_estimate_learns_a_centre_of_mass_offset(params):
    """A 5 mm CoM offset along body x: the weight acts about it, M = -r x F = (0, r m g, 0). The moment
    estimate converges to it and the attitude holds level; without it the vehicle keeps a tilt."""
    from flexbee_opt.dynamics import FlexbeeModel
    from flexbee_opt.plant import Plant
    from flexbee_opt.rotations import euler_from_quat

    model = FlexbeeModel(params, flight_conditions=True)
    p = model.default_parameters()
    offset = 0.005
    p[model.conditions.com_offset] = [offset, 0.0, 0.0]
    plant = Plant(model, p)
    x0 = model.hover_state(HOVER_POSITION)
    tilts = {}
    for gain in (0.1, 0.0):
        controller = NmpcController(params, moment_gain=gain)
        plant.reset(x0)
        controller.reset(x0)
        for k in range(150):
            out = controller.compute(k * controller.dt, plant.x, Reference(position=HOVER_POSITION))
            plant.step(out.commands, controller.dt)
        tilts[gain] = float(np.max(np.abs(euler_from_quat(plant.x[6:10])[0:2])))
        if gain > 0:
            np.testing.assert_allclose(controller.moment_estimate, [0.0, offset * params.mass * params.gravity, 0.0],
                                       atol=2e-3)
    assert tilts[0.1] < 0.2 * tilts[0.0]


def test_robustness_benchmark_pairs_flights_by_seed():
    """The paired ratio is taken seed by seed: NMPC exactly half the PID on every seed gives 0.5 with a CI of
    zero width, whatever the spread of the RMSE over seeds."""
    from flexbee_opt.bench.nmpc_robustness import Flight, summarise

    rmse = np.linspace(0.005, 0.02, 6)
    flights = [Flight("circle_fast", "pid", k, r, 1.0, 0, False, 1.0, 1.0) for k, r in enumerate(rmse)]
    # the NMPC's flights listed in reverse seed order: pairing by list position would give other ratios
    flights += [Flight("circle_fast", "nmpc", k, r / 2, 1.0, 0, False, 1.0, 1.0)
                for k, r in reversed(list(enumerate(rmse)))]
    row = summarise(flights, "circle_fast")
    assert row["ratio_median"] == 0.5 and row["ratio_ci95"] == [0.5, 0.5]


def test_robustness_benchmark_names_an_unknown_allocator(tmp_path):
    from flexbee_opt.bench.nmpc_robustness import main

    with pytest.raises(ValueError, match="allocator 'nope'"):
        main(out=tmp_path, seeds=2, scenarios=["circle_limit"], allocator="nope")
    assert not any(tmp_path.iterdir())  # refused before any flight or report
