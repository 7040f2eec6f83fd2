"""The NMPC's prediction against the plant: its drag, and the drag it is handed by the flight."""

from __future__ import annotations

import numpy as np
import pytest

from flexbee_opt.allocation import forces_from_commands
from flexbee_opt.control.nmpc import NmpcController
from flexbee_opt.control.ocp import NX_BODY, NmpcOcp
from flexbee_opt.control.pid import CascadedPid
from flexbee_opt.dynamics import FlexbeeModel
from flexbee_opt.params import FlexbeeParams
from flexbee_opt.rotations import quat_from_euler
from flexbee_opt.simulation import simulate


@pytest.fixture(scope="module")
def params():
    return FlexbeeParams()


def test_prediction_drag_is_the_plants(params):
    # the OCP's rate with drag coefficients against the plant's conditions model (still air, CoM centred):
    # the same nozzle forces, so the velocity rates differ by nothing but round-off
    ocp = NmpcOcp(params)
    plant = FlexbeeModel(params, inputs="forces", flight_conditions=True)
    quadratic, linear = np.array([0.015, 0.02, 0.037]), np.array([0.34, 0.3, 0.05])
    p_plant = plant.default_parameters()
    c = plant.conditions
    p_plant[c.drag_quadratic], p_plant[c.drag_linear] = quadratic, linear
    body = plant.hover_state((0.0, 0.0, 1.0))
    body[3:6] = [2.1, -1.3, 0.4]
    body[6:10] = quat_from_euler(0.2, -0.1, 0.7)
    forces = forces_from_commands(np.full(4, 0.2), np.array([0.0, 1.0, 2.0, 3.0]), np.full(4, 3.1)).reshape(-1)
    p_ocp = np.zeros(ocp.n_model_parameters)
    p_ocp[0:plant.parameters.size] = plant.default_parameters()[0:plant.parameters.size]
    p_ocp[ocp.layout.drag] = np.concatenate([quadratic, linear])
    z = np.concatenate([body, forces])
    predicted = np.asarray(ocp.rate(z, np.append(forces, 0.0), p_ocp)).ravel()[0:NX_BODY]
    expected = np.asarray(plant.f(body, forces, p_plant)).ravel()
    np.testing.assert_allclose(predicted, expected, atol=1e-12)
    p_ocp[ocp.layout.drag] = 0.0
    undragged = np.asarray(ocp.rate(z, np.append(forces, 0.0), p_ocp)).ravel()[0:NX_BODY]
    assert np.linalg.norm(undragged[3:6] - expected[3:6]) > 0.5  # about 1 N of drag on 1.2 kg: not a trivial match


class _DragRecordingPid(CascadedPid):
    def adopt_drag(self, quadratic, linear) -> None:
        self.adopted = (tuple(quadratic), tuple(linear))


@pytest.mark.parametrize("conditions, expected", [
    ("lab", ((0.015, 0.015, 0.037), (0.34, 0.34, 0.0))),  # problems/conditions/lab.toml
    ("ideal", ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))),
])
def test_simulate_hands_the_conditions_drag_to_the_controller(params, conditions, expected):
    controller = _DragRecordingPid(params, "pinv")
    simulate("circle", controller, duration=0.04, conditions=conditions)
    np.testing.assert_allclose(controller.adopted, expected)


def test_nmpc_keeps_its_own_drag_and_names_bad_drag(params):
    own = ((0.01, 0.01, 0.02), (0.2, 0.2, 0.0))
    controller = NmpcController(params, compiled=False, drag=own)
    controller.adopt_drag((0.0,) * 3, (0.5,) * 3)
    np.testing.assert_allclose(controller.drag, np.concatenate(own))
    with pytest.raises(ValueError, match="drag"):
        NmpcController(params, compiled=False, drag=((0.1, 0.1), (0.2, 0.2, 0.0)))
    with pytest.raises(ValueError, match="drag"):
        NmpcController(params, compiled=False, drag=((0.1, 0.1, -0.1), (0.2, 0.2, 0.0)))


def test_reference_force_carries_the_drag_at_the_reference_velocity(params):
    # cruising level at 2 m/s along x: the nozzles must push m g up and the drag's c_l v + c_q v^2 forward;
    # without the drag in the reference force, the force cost would pull the plan off the model's equilibrium
    from flexbee_opt.control.base import Reference

    quadratic, linear = (0.015, 0.015, 0.037), (0.34, 0.34, 0.0)
    controller = NmpcController(params, compiled=False, drag=(quadratic, linear))
    cruise = Reference(position=np.array([0.0, 0.0, 1.0]), velocity=np.array([2.0, 0.0, 0.0]))
    blocks, _ = controller._stage_blocks([cruise] * (controller.ocp.N + 1), np.array([1.0, 0.0, 0.0, 0.0]))
    total = blocks[0, controller.ocp.layout.stage.force].reshape(4, 3).sum(axis=0)
    speed = np.sqrt(4.0 + 1e-6)
    np.testing.assert_allclose(total, [(speed * quadratic[0] + linear[0]) * 2.0, 0.0, params.mass * params.gravity],
                               atol=1e-9)
    # the same reference force holds the prediction's velocity: its rate there is (nearly) zero
    ocp = controller.ocp
    body = ocp.model.hover_state((0.0, 0.0, 1.0))
    body[3:6] = cruise.velocity
    forces = blocks[0, ocp.layout.stage.force]
    rate = np.asarray(ocp.rate(np.concatenate([body, forces]), np.append(forces, 0.0),
                               controller._prediction_parameters())).ravel()
    np.testing.assert_allclose(rate[3:6], 0.0, atol=1e-9)
