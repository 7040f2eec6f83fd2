"""Locked-nozzle control: rank of the (Fz, Mx, My, Mz) map (docs/conventions.md section 6), hover, thrust solve, steps."""

import math

import numpy as np
import pytest

from flexbee_opt.control.base import Reference
from flexbee_opt.control.locked import (
    LockedNozzleController,
    check_locked_shape,
    solve_thrusts,
)
from flexbee_opt.dynamics import FlexbeeModel
from flexbee_opt.params import FlexbeeParams
from flexbee_opt.rotations import euler_from_quat
from flexbee_opt.scenarios import load_scenario
from flexbee_opt.shapes import grasp_shape
from flexbee_opt.simulation import simulate

ALPHA, SKEW = math.radians(30), math.radians(10)
HOVER = np.array([0.0, 0.0, 1.0])


def test_radial_bends_lose_yaw(params):
    report = check_locked_shape(params, grasp_shape(params, ALPHA))
    assert report.rank == 3 and report.uncontrollable_axes == ("Mz",)
    np.testing.assert_allclose(report.matrix[3], 0.0, atol=1e-15)  # radial thrusts: no yaw moment at all
    assert "Mz" in report.describe()


def test_alternate_skew_restores_yaw_with_the_closed_form_moment(params):
    report = check_locked_shape(params, grasp_shape(params, ALPHA, skew=SKEW))
    assert report.rank == 4 and report.uncontrollable_axes == ()
    # a tangential component T sin(alpha) sin(d) at arm l, sign alternating with the skew
    expected = params.arm_length * math.sin(ALPHA) * math.sin(SKEW) * np.array([1, -1, 1, -1])
    np.testing.assert_allclose(report.matrix[3], expected, rtol=1e-12)
    np.testing.assert_allclose(report.matrix[0], math.cos(ALPHA), rtol=1e-12)  # Fz per newton of thrust


def test_uniform_skew_does_not_restore_yaw(params):
    report = check_locked_shape(params, grasp_shape(params, ALPHA, skew=SKEW, pattern="uniform"))
    assert report.rank == 3 and report.uncontrollable_axes == ("Mz",)  # Mz is tied to Fz


def test_reaction_torque_restores_yaw_of_radial_bends():
    spinning = FlexbeeParams(reaction_torque_coefficient=0.01)
    report = check_locked_shape(spinning, grasp_shape(spinning, ALPHA))
    assert report.rank == 4
    np.testing.assert_allclose(report.matrix[3], 0.01 * np.array(spinning.spin_directions), rtol=1e-12)


def test_straight_nozzles_are_a_quadrotor_without_yaw(params):
    report = check_locked_shape(params, grasp_shape(params, 0.0))
    assert report.rank == 3 and report.uncontrollable_axes == ("Mz",)


def test_hover_is_an_equilibrium(params):
    shape = grasp_shape(params, ALPHA, skew=SKEW)
    controller = LockedNozzleController(params, shape)
    x = FlexbeeModel(params).hover_state(position=HOVER)
    controller.reset(x)
    out = controller.compute(0.0, x, Reference(position=HOVER))
    # equal thrusts m g / (4 cos alpha): the radial and tangential parts cancel in pairs
    np.testing.assert_allclose(out.commands[8:12], params.mass * params.gravity / (4 * math.cos(ALPHA)), rtol=1e-9)
    np.testing.assert_allclose(out.commands[0:4], shape.alpha)
    np.testing.assert_allclose(out.commands[4:8], shape.beta)
    np.testing.assert_allclose(out.wrench[3:6], 0.0, atol=1e-12)
    assert out.status == "ok"


def test_thrust_solve_keeps_the_band_and_sacrifices_yaw_first(params):
    report = check_locked_shape(params, grasp_shape(params, ALPHA, skew=SKEW))
    weight = params.mass * params.gravity
    demand = np.array([weight, 0.02, 0.0, 0.5])  # far more yaw than the skew can give
    thrust = solve_thrusts(report.matrix, demand, 4, params.thrust_min, params.thrust_max)
    assert np.all(thrust >= params.thrust_min - 1e-12) and np.all(thrust <= params.thrust_max + 1e-12)
    achieved = report.matrix @ thrust
    np.testing.assert_allclose(achieved[0:3], demand[0:3], atol=1e-9)  # collective and roll/pitch kept
    assert 0 < achieved[3] < demand[3]  # yaw: as much as the band allows


def test_small_step_settles_by_tilting(params):
    scenario = load_scenario("transition")
    controller = LockedNozzleController(params, grasp_shape(params, ALPHA, skew=SKEW))
    x0 = FlexbeeModel(params, thrust_lag=True, servo_dynamics=True).hover_state(position=HOVER - [0.2, 0, 0])
    log = simulate(scenario, controller, duration=2.5, params=params, initial_state=x0, conditions="ideal")
    error = (log.position - log.position_ref)[:, 0] / -0.2
    assert log.t[np.flatnonzero(np.abs(error) > 0.05)[-1]] < 2.0
    assert -error.min() < 0.10
    pitch = np.degrees(np.abs(log.euler[:, 1]).max())
    assert 2.0 < pitch < 30.0  # under-actuated: x moves through pitch, within the limit


def test_tilt_reference_respects_the_30_deg_limit(params):
    controller = LockedNozzleController(params, grasp_shape(params, ALPHA, skew=SKEW), tilt_rate_max=100.0)
    x = FlexbeeModel(params).hover_state(position=HOVER)
    controller.reset(x)
    controller.compute(0.0, x, Reference(position=HOVER + [20.0, -20.0, 0.0]))
    roll, pitch, _ = euler_from_quat(controller.attitude_reference)
    assert abs(roll) == pytest.approx(params.roll_max) and abs(pitch) == pytest.approx(params.pitch_max)


def test_bad_shape_is_rejected(params):
    from flexbee_opt.shapes import NozzleShape

    with pytest.raises(ValueError, match="4 finite alpha"):
        LockedNozzleController(params, NozzleShape(alpha=np.zeros(3), beta=np.zeros(4)))


def _hover_in_crosswind(params, controller, wind, seconds):
    """Locked hover at the grasp shape with a constant wind force and +10 % mass/inertia in the plant."""
    from flexbee_opt.plant import Plant
    from flexbee_opt.simulation import saturate_commands

    model = FlexbeeModel(params, thrust_lag=True, servo_dynamics=True)
    plant = Plant(model, model.default_parameters(mass=1.1 * params.mass, inertia=1.1 * np.asarray(params.inertia),
                                                  wind=wind))
    x = plant.reset(model.hover_state(position=HOVER))
    controller.reset(x)
    reference = Reference(position=HOVER, nozzle_shape=controller.shape)
    errors = []
    for k in range(int(round(seconds / controller.dt))):
        u, _ = saturate_commands(controller.compute(k * controller.dt, x, reference).commands, params)
        x = plant.step(u, controller.dt)
        errors.append(x[0:3] - HOVER)
    return np.array(errors)


def test_disturbance_observer_rejects_a_crosswind_and_leaves_no_offset(params):
    shape = grasp_shape(params, ALPHA, skew=SKEW)
    wind = np.array([0.0, 0.5, 0.0])
    observed = _hover_in_crosswind(params, LockedNozzleController(params, shape), wind, 6.0)
    plain = _hover_in_crosswind(params, LockedNozzleController(params, shape, disturbance_time_constant=None),
                                wind, 6.0)
    at = {s: int(round(s / 0.02)) - 1 for s in (2.0, 6.0)}
    # the plain PI cascade: the static stiffness m Kp Kv = 5.4 N/m gives ~9 cm, its slow integral pole
    # (-0.25 1/s) takes many seconds to remove it
    assert np.linalg.norm(plain[at[2.0]]) > 0.05 and np.linalg.norm(plain[at[6.0]]) > 0.02
    # the observer cancels the 0.5 N (and the 10 % weight) within ~tau: the peak is the first 0.3 s of drift
    assert np.abs(observed).max() < 0.06
    assert np.linalg.norm(observed[at[2.0]]) < 0.015
    # and zero steady-state offset (integral action on top): within 2 mm after 6 s, the wind pushes +y
    assert np.linalg.norm(observed[at[6.0]]) < 0.002
    assert observed[:, 1].max() > 0.01  # the wind did push (the test is not vacuous)


def test_disturbance_observer_learns_the_wind_and_can_be_frozen(params):
    controller = LockedNozzleController(params, grasp_shape(params, ALPHA, skew=SKEW))
    _hover_in_crosswind(params, controller, np.array([0.0, 0.5, 0.0]), 3.0)
    # the estimate is the wind per unit (nominal) mass, plus the 10 % mass mismatch seen as a downward pull
    expected = np.array([0.0, 0.5, -0.1 * params.mass * params.gravity]) / params.mass
    np.testing.assert_allclose(controller.disturbance_estimate, expected, atol=0.03)
    controller.hold_disturbance_estimate(True)
    frozen = controller.disturbance_estimate.copy()
    x = FlexbeeModel(params).hover_state(position=HOVER)
    for k in range(10):  # held by a contact: no motion although the thrust does not carry the weight
        controller.compute(3.0 + k * controller.dt, x, Reference(position=HOVER, nozzle_shape=controller.shape))
    np.testing.assert_array_equal(controller.disturbance_estimate, frozen)
    with pytest.raises(ValueError, match="disturbance_time_constant"):
        LockedNozzleController(params, controller.shape, disturbance_time_constant=0.0)
