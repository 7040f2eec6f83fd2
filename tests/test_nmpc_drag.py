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
