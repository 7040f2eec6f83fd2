"""The NMPC's prediction against the plant: its actuator models (fans and rope servos) and its drag."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from flexbee_opt import svpn
from flexbee_opt.allocation import forces_from_commands
from flexbee_opt.control.nmpc import NmpcController
from flexbee_opt.control.ocp import NX_BODY, NmpcOcp, NmpcSettings
from flexbee_opt.control.pid import CascadedPid
from flexbee_opt.dynamics import FlexbeeModel
from flexbee_opt.params import FlexbeeParams
from flexbee_opt.rotations import quat_from_euler
from flexbee_opt.simulation import simulate


@pytest.fixture(scope="module")
def params():
    return FlexbeeParams()


def _plant_forces(plant: FlexbeeModel, x: np.ndarray, params: FlexbeeParams) -> np.ndarray:
    """The twelve nozzle forces the plant applies: its fans' thrusts along the tilt its ropes give."""
    ropes, thrust, forces = x[plant.state.ropes].reshape(4, 3), x[plant.state.thrust], []
    for i in range(4):
        tilt, _ = svpn.tilt_from_ropes(ca.DM(ropes[i]), params.mount_offsets[i], params.rope_radius)
        tilt = np.asarray(tilt).ravel()  # of the bend: the force points the other way
        forces.append(forces_from_commands([np.hypot(*tilt)], [np.arctan2(tilt[1], tilt[0]) - np.pi], [thrust[i]]))
    return np.concatenate(forces).ravel()


def test_split_model_follows_the_plants_fans_and_servos_closer_than_one_lag(params):
    # a step inside the servos' linear range (a few degrees of tilt at four azimuths, thrust steps): the plant's
    # fans (0.03 s) and rope servos (0.02 s loop, tanh slew) integrated by cvodes, against each actuator model
    alpha, beta = np.radians([4.0, 3.0, 4.0, 2.0]), np.array([0.7, -2.0, 3.0, 1.0])
    thrust = np.array([3.0, 3.6, 2.8, 3.3])
    command = forces_from_commands(alpha, beta, thrust).reshape(-1)
    plant = FlexbeeModel(params, inputs="commands", thrust_lag=True, servo_dynamics=True)
    xs = ca.SX.sym("x", plant.nx)
    ode = plant.f(xs, np.concatenate([alpha, beta, thrust]), plant.default_parameters())
    step = ca.integrator("plant", "cvodes", {"x": xs, "ode": ode}, 0.0, 0.005, {"abstol": 1e-11, "reltol": 1e-11})
    models = {name: NmpcOcp(params, NmpcSettings(actuator_model=name)) for name in ("split", "lag")}
    x = plant.hover_state()
    hover = forces_from_commands(np.zeros(4), np.zeros(4), np.full(4, params.hover_thrust)).reshape(-1)
    applied = {name: hover.copy() for name in models}
    worst = dict.fromkeys(models, 0.0)
    for _ in range(30):  # 0.15 s: the step is over
        x = np.asarray(step(x0=x)["xf"]).ravel()
        truth = _plant_forces(plant, x, params)
        for name, ocp in models.items():
            applied[name] = np.asarray(ocp.actuator_advance(applied[name], command, 0.005)).ravel()
            worst[name] = max(worst[name], float(np.max(np.abs(truth - applied[name]))))
    size = float(np.max(np.abs(command - hover)))
    assert worst["split"] < 0.03 * size  # 1.1e-2 N on a 0.66 N step
    assert worst["split"] < 0.5 * worst["lag"]  # one 0.03 s lag on everything: 2.8e-2 N
    # the lag model's advance is its closed form
    lag = models["lag"]
    np.testing.assert_allclose(np.asarray(lag.actuator_advance(hover, command, 0.01)).ravel(),
                               command + (hover - command) * np.exp(-0.01 / lag.actuator_time_constant), atol=1e-6)


def test_split_model_keeps_a_pure_thrust_change_on_its_axis_and_turns_at_the_servo_loop(params):
    ocp = NmpcOcp(params, NmpcSettings(actuator_model="split"))
    applied = forces_from_commands(np.full(4, 0.3), np.array([0.0, 1.0, 2.0, 3.0]), np.full(4, 3.0)).reshape(-1)
    h = 1e-6  # the rate at the start, by a short advance
    rate = (np.asarray(ocp.actuator_advance(applied, 1.2 * applied, h)).ravel() - applied) / h
    np.testing.assert_allclose(rate, 0.2 * applied / params.motor_time_constant, rtol=1e-4)
    turned = forces_from_commands(np.full(4, 0.32), np.array([0.0, 1.0, 2.0, 3.0]), np.full(4, 3.0)).reshape(-1)
    rate = (np.asarray(ocp.actuator_advance(applied, turned, h)).ravel() - applied) / h
    across = (turned - applied).reshape(4, 3)
    unit = applied.reshape(4, 3) / np.linalg.norm(applied.reshape(4, 3), axis=1, keepdims=True)
    across -= unit * np.sum(across * unit, axis=1, keepdims=True)
    np.testing.assert_allclose(rate.reshape(4, 3) - unit * np.sum(rate.reshape(4, 3) * unit, axis=1, keepdims=True),
                               across / params.servo_time_constant, rtol=2e-3, atol=1e-6)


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
