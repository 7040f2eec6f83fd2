"""The paper's cascaded PID: hover equilibrium, step responses, limits and anti-windup (physics, closed loop)."""

import math

import numpy as np
import pytest

from flexbee_opt.control.base import Reference
from flexbee_opt.control.pid import CascadedPid, attitude_error, feasible_horizontal_ratio, limit_tilt
from flexbee_opt.allocation import make_allocator
from flexbee_opt.dynamics import FlexbeeModel
from flexbee_opt.params import FlexbeeParams
from flexbee_opt.rotations import euler_from_quat, quat_from_euler
from flexbee_opt.scenarios import load_scenario
from flexbee_opt.simulation import simulate

HOVER = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def hover_scenario():
    return load_scenario("transition")  # hover at (0, 0, 1) m; fully actuated for its first 2 s


def hover_state(params, position=HOVER):
    return FlexbeeModel(params, thrust_lag=True, servo_dynamics=True).hover_state(position=position)


def test_hover_is_an_equilibrium(params):
    pid = CascadedPid(params)
    pid.reset(hover_state(params))
    out = pid.compute(0.0, hover_state(params), Reference(position=HOVER))
    np.testing.assert_allclose(out.wrench, [0, 0, params.mass * params.gravity, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(out.commands[0:4], 0.0, atol=1e-12)  # straight nozzles
    np.testing.assert_allclose(out.commands[8:12], params.hover_thrust, rtol=1e-12)
    assert out.status == "ok"
    # and it stays one: the integrators do not move at zero error
    again = pid.compute(0.02, hover_state(params), Reference(position=HOVER))
    np.testing.assert_allclose(again.commands, out.commands, atol=1e-12)


def test_attitude_error_is_the_rotation_vector(params):
    q = quat_from_euler(0.0, 0.0, 0.0)
    np.testing.assert_allclose(attitude_error(q, quat_from_euler(0.1, 0, 0)), [0.1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(attitude_error(q, quat_from_euler(0, 0, -0.3)), [0, 0, -0.3], atol=1e-12)
    # q and -q are the same attitude: the error takes the short way round
    np.testing.assert_allclose(attitude_error(q, -quat_from_euler(0, 0.2, 0)), [0, 0.2, 0], atol=1e-12)


def test_roll_and_pitch_references_are_clipped_to_30_deg(params):
    limited = euler_from_quat(limit_tilt(quat_from_euler(math.radians(50), math.radians(-40), 0.3), params))
    np.testing.assert_allclose(limited, [params.roll_max, -params.pitch_max, 0.3], atol=1e-12)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_small_step_settles_without_large_overshoot(params, hover_scenario, axis):
    x0 = hover_state(params)
    x0[axis] -= 0.2  # start 0.2 m off the reference
    log = simulate(hover_scenario, CascadedPid(params), duration=2.0, params=params, initial_state=x0,
                   conditions="ideal")
    error = (log.position - log.position_ref)[:, axis] / -0.2  # 1 at the start, 0 when there
    settled = np.flatnonzero(np.abs(error) > 0.05)
    assert log.t[settled[-1]] < 1.5, "0.2 m step not within 5 % after 1.5 s"
    assert -error.min() < 0.10, f"overshoot {-error.min():.1%}"
    assert np.degrees(np.abs(log.euler).max()) < 3.0  # fully actuated: translation does not need tilt


def test_horizontal_demand_stays_inside_what_the_allocator_can_deliver(params):
    pinv = make_allocator("pinv", params)
    ratio = feasible_horizontal_ratio(pinv, params, margin=0.0)
    hover = params.mass * params.gravity
    diagonal = np.array([1.0, 1.0]) / math.sqrt(2)  # pinv's worst direction: along the arms of nozzles 1 and 3
    inside = pinv.allocate([*(0.99 * ratio * hover * diagonal), hover, 0, 0, 0])
    outside = pinv.allocate([*(1.05 * ratio * hover * diagonal), hover, 0, 0, 0])
    assert inside.limit_violation == 0.0 < outside.limit_violation
    assert ratio < math.tan(params.alpha_max)  # pinv's uneven sharing leaves the cone early
    pid = CascadedPid(params)
    x = hover_state(params)
    out = pid.compute(0.0, x, Reference(position=HOVER + [5.0, 0.0, 0.0]))  # a far target
    assert np.hypot(*out.wrench[0:2]) <= pid.horizontal_ratio * out.wrench[2] + 1e-9
    assert out.allocation.limit_violation == 0.0


def test_anti_windup_keeps_the_integrator_bounded_when_thrust_saturates(hover_scenario):
    # 4 T_max = 12.8 N against a 11.76 N weight: a 3 m climb saturates the fans for seconds.
    weak = FlexbeeParams(thrust_max=3.2)
    x0 = hover_state(weak, position=(0.0, 0.0, -2.0))
    results = {}
    for anti_windup in (True, False):
        pid = CascadedPid(weak, make_allocator("pinv", weak, saturate="clip"), anti_windup=anti_windup)
        integral = []
        original = pid.translation.integrate

        def recording(unallocated, enabled, original=original, pid=pid, integral=integral):
            original(unallocated, enabled)
            integral.append(pid.translation.integral[2])

        pid.translation.integrate = recording
        log = simulate(hover_scenario, pid, duration=6.0, params=weak, initial_state=x0, conditions="ideal")
        saturated = np.all(log.commands[:, 8:12] >= weak.thrust_max - 1e-9, axis=1)
        assert saturated[:100].all()  # the climb is thrust-limited for its first 2 s
        results[anti_windup] = (np.array(integral)[saturated], log.position[:, 2].max() - HOVER[2])
    (with_aw, overshoot_with), (without_aw, overshoot_without) = results[True], results[False]
    assert np.abs(with_aw).max() < 1e-9  # frozen while the fans are at full thrust
    assert without_aw.max() == pytest.approx(3.0)  # without anti-windup it winds up to its clamp
    assert overshoot_with < 0.01 < overshoot_without  # and the wound-up integrator overshoots the target


def test_hover_stays_put_in_closed_loop_with_the_plant(params, hover_scenario):
    # lags, servo dynamics and the exact moment arm in the plant change nothing at the straight hover
    log = simulate(hover_scenario, CascadedPid(params), duration=1.0, params=params, conditions="ideal")
    assert np.abs(log.position - HOVER).max() < 1e-9
    assert np.abs(log.euler).max() < 1e-9
    assert not log.saturated.any()


def test_the_float_cross_product_is_numpys():
    from flexbee_opt.control.pid import cross3

    rng = np.random.default_rng(5)
    for a, b in rng.normal(size=(50, 2, 3)):
        np.testing.assert_allclose(cross3(a, b), np.cross(a, b), atol=1e-12)
        assert abs(cross3(a, b) @ a) < 1e-12 and abs(cross3(a, b) @ b) < 1e-12  # perpendicular to both
