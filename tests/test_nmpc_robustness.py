"""NMPC under mismatch: fallback takeover from the disturbance estimate, the locked tilt reference, the servo gate."""

import numpy as np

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
    controller = NmpcController(params, fallback=pid)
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
