"""The paper's cascaded PID: hover equilibrium, step responses, limits and anti-windup (physics, closed loop)."""

import math

import numpy as np
import pytest

from flexbee_opt.control.base import Reference
from flexbee_opt.control.base import Mode
from flexbee_opt.control.pid import CascadedPid, attitude_error, feasible_horizontal_ratio, limit_tilt, moment_floor
from flexbee_opt.allocation import make_allocator
from flexbee_opt.dynamics import FlexbeeModel
from flexbee_opt.params import FlexbeeParams
from flexbee_opt.rotations import euler_from_quat, quat_from_euler
from flexbee_opt.scenarios import load_scenario
from flexbee_opt.rotations import quat_error_angle
from flexbee_opt.simulation import build_pid, simulate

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


def test_at_idle_fans_the_only_pitch_lever_is_the_lateral_force(params):
    # Every fan at T_min (F_z = 4 T_min): no thrust difference is left, so whatever the allocator does,
    # M_y = -a F_x and M_x = a F_y (a: the nozzle exits' offset below the centre), up to what thrust differences
    # give above 4 T_min: (F_z - 4 T_min) l cos 45 deg. The PID's demand of lab seed 2
    # at 4.26 s after the braking step (saturation_steps, qp tumbled 0.2 s later) asks F_x < 0 and M_y < 0: the
    # moment-first qp meets the moment by tilting every nozzle the other way (F_x > 0).
    qp = make_allocator("qp", params)
    floor = 4 * params.thrust_min
    demand = [-0.76, 0.0, floor, 0.0, -0.039, 0.0]
    at_idle = qp.allocate(demand)
    fx, fy, fz, mx, my, _ = at_idle.wrench_achieved
    differences = (fz - floor) * params.arm_length * math.cos(math.pi / 4)
    assert differences < 2e-4  # [N m]: F_z is met, the fans idle
    assert abs(my + params.arm_paper * fx) <= differences + 1e-12
    assert abs(mx - params.arm_paper * fy) <= differences + 1e-12
    assert my == pytest.approx(-0.039, abs=1e-4) and fx > 0.5  # the moment met, the lateral force reversed
    # At the PID's floor thrust differences give the moment and the lateral force keeps its sign.
    pid_floor = CascadedPid(params, qp).vertical_floor
    assert pid_floor == pytest.approx(moment_floor(params))
    above = qp.allocate([-0.76, 0.0, pid_floor, 0.0, -0.039, 0.0])
    assert above.wrench_achieved[4] == pytest.approx(-0.039, abs=1e-4) and above.wrench_achieved[0] < -0.7


def test_the_vertical_floor_leaves_the_moment_reserve_to_thrust_differences(params):
    # the paper's X layout: each newton above 4 T_min buys l cos 45 deg of roll or pitch moment
    lever = params.arm_length * math.cos(math.pi / 4)
    for reserve in (0.05, 0.1):
        floor = moment_floor(params, reserve)
        assert floor == pytest.approx(4 * params.thrust_min + reserve / lever, abs=2e-4)
        for name in ("qp", "exact"):  # the limit-keeping allocators meet the pure moment there, within limits
            allocator = make_allocator(name, params)
            for axis in (3, 4):
                wrench = np.zeros(6)
                wrench[2], wrench[axis] = floor + 1e-3, -reserve
                result = allocator.allocate(wrench)
                assert result.status == "ok" and result.limit_violation <= 1e-9
    assert moment_floor(params, 0.0) == 4 * params.thrust_min
    assert CascadedPid(params, moment_reserve=0.0).vertical_floor == 4 * params.thrust_min
    with pytest.raises(ValueError, match="vertical_floor"):
        CascadedPid(params, vertical_floor=0.1)
    with pytest.raises(ValueError, match="moment_reserve"):
        CascadedPid(params, moment_reserve=-1.0)


def test_qp_does_not_tumble_leaving_the_floor_after_the_braking_step(params):
    # saturation_steps under lab, seed 2 (campaign_allocators: qp tumbled to 179 deg at 4.46 s, pinv 29 deg).
    # Until 5.5 s: the braking step at 4 s and the climb out of the floor. With the floor at 4 T_min it tumbles.
    scenario = load_scenario("saturation_steps")
    worst = {}
    for floor in ("auto", 4 * params.thrust_min):
        controller = build_pid(scenario, params, "qp")
        pid = controller.controllers[Mode.FULLY_ACTUATED]
        if floor != "auto":
            pid.vertical_floor = floor
        log = simulate(scenario, controller, allocator="qp", params=params, conditions="lab", seed=2, duration=5.5)
        worst[floor] = math.degrees(max(quat_error_angle(q, r) for q, r in zip(log.quaternion, log.attitude_ref)))
    assert worst[4 * params.thrust_min] > 90.0  # the tumble, at the old floor
    assert worst["auto"] < 45.0
