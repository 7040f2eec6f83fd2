"""States are read through the layouts: appended states (actuators, later estimators) shift nothing."""

import math

import numpy as np
import pytest

from flexbee_opt.control.base import Reference
from flexbee_opt.control.locked import LockedNozzleController
from flexbee_opt.control.pid import CascadedPid
from flexbee_opt.dynamics import PARAMETERS, STATE, FlexbeeModel
from flexbee_opt.rotations import quat_from_euler
from flexbee_opt.shapes import grasp_shape


def test_every_model_state_begins_with_the_rigid_body(params):
    for options in ({}, {"thrust_lag": True}, {"servo_dynamics": True}, {"thrust_lag": True, "servo_dynamics": True}):
        model = FlexbeeModel(params, **options)
        for part in ("position", "velocity", "quaternion", "angular_velocity", "rigid_body"):
            assert getattr(model.state, part) == getattr(STATE, part)
        appended = [s for s in (model.state.thrust, model.state.ropes) if s is not None]
        assert all(s.start >= STATE.rigid_body.stop for s in appended)
        assert model.nx == STATE.size + sum(s.stop - s.start for s in appended)
        assert model.parameters == PARAMETERS


def _moving_state(params):
    """A state off the reference in every rigid-body part, then the actuator states of a full model."""
    model = FlexbeeModel(params, thrust_lag=True, servo_dynamics=True)
    x = model.hover_state(position=(0.1, -0.2, 1.05))
    x[STATE.velocity] = [0.3, -0.1, 0.05]
    x[STATE.quaternion] = quat_from_euler(0.05, -0.03, 0.2)
    x[STATE.angular_velocity] = [0.1, 0.2, -0.3]
    x[model.state.thrust] = [2.0, 3.0, 4.0, 5.0]  # far from hover: a controller reading these would notice
    return x


@pytest.mark.parametrize("make", [lambda p: CascadedPid(p),
                                  lambda p: LockedNozzleController(p, grasp_shape(p, math.radians(30),
                                                                                  skew=math.radians(10)))])
def test_controllers_read_the_rigid_body_only(params, make):
    x_full = _moving_state(params)
    reference = Reference(position=np.array([0.0, 0.0, 1.0]))
    outputs = []
    for x in (x_full, x_full[STATE.rigid_body]):
        controller = make(params)
        controller.reset(x)
        outputs.append([controller.compute(k * controller.dt, x, reference).commands for k in range(3)])
    np.testing.assert_array_equal(np.array(outputs[0]), np.array(outputs[1]))
    # and the state matters: a different attitude gives a different command
    other = x_full.copy()
    other[STATE.quaternion] = quat_from_euler(-0.05, 0.03, 0.2)
    controller = make(params)
    controller.reset(other)
    assert not np.allclose(controller.compute(0.0, other, reference).commands, outputs[0][0])
