"""The NMPC's thrust-gain and CoM-offset estimate: its regressor is the prediction's physics, it converges to the
vehicle's error on a circle, stays at zero without one, and is frozen at hover."""

import numpy as np
import pytest

from flexbee_opt.control.adaptation import ActuationEstimator, AdaptationSettings
from flexbee_opt.control.base import Reference
from flexbee_opt.control.nmpc import NmpcController
from flexbee_opt.control.ocp import NmpcOcp
from flexbee_opt.dynamics import FlexbeeModel
from flexbee_opt.plant import Plant
from flexbee_opt.rotations import quat_from_euler, rotation_from_quat_np
from flexbee_opt.scenarios import load_scenario

HOVER_POSITION = np.array([0.0, 0.0, 1.0])


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def test_sensitivity_is_the_force_and_the_moment_about_the_offset_centre(params):
    """d(m v')/dg = R F (the whole force scales with the gain), d(J w')/dr = [F]x (M = -r x F); d(J w')/dg the
    nozzles' own moment; and the Function agrees with finite differences of the prediction's rate."""
    ocp = NmpcOcp(params)
    rng = np.random.default_rng(3)
    z = np.zeros(25)
    z[6:10] = quat_from_euler(0.1, -0.05, 0.3)
    z[13:25] = np.tile([0.8, -0.5, params.hover_thrust], 4) + rng.normal(0.0, 0.2, 12)
    p = np.zeros(ocp.n_model_parameters)
    p[ocp.layout.model] = ocp.model.default_parameters()
    p[ocp.layout.com_offset] = [0.002, -0.001, 0.003]
    s = np.asarray(ocp.adaptation_sensitivity(z, p))
    force = z[13:25].reshape(4, 3).sum(axis=0)
    np.testing.assert_allclose(s[0:3, 0], rotation_from_quat_np(z[6:10]) @ force, rtol=1e-12)
    np.testing.assert_allclose(s[0:3, 1:4], 0.0, atol=1e-15)  # the CoM moves no force
    np.testing.assert_allclose(s[3:6, 1:4], _skew(force), rtol=1e-12)
    nozzle_moment = np.asarray(ocp.model.wrench(z[0:13], z[13:25])).ravel()[3:6]
    np.testing.assert_allclose(s[3:6, 0], nozzle_moment - np.cross(p[ocp.layout.com_offset], force), rtol=1e-10)
    mass, inertia = p[0], p[1:4]
    for column, (where, step) in enumerate([(ocp.layout.thrust_gain, 1e-6)] + [
            (slice(ocp.layout.com_offset.start + j, ocp.layout.com_offset.start + j + 1), 1e-7) for j in range(3)]):
        up, down = p.copy(), p.copy()
        up[where] += step
        down[where] -= step
        rate = (np.asarray(ocp.rate(z, np.zeros(13), up)) - np.asarray(ocp.rate(z, np.zeros(13), down))).ravel()
        rate /= 2 * step
        np.testing.assert_allclose(np.concatenate([mass * rate[3:6], inertia * rate[10:13]]), s[:, column],
                                   rtol=1e-6, atol=1e-9)


def _fly_circle(params, gain: float, offset, adaptation: bool = True, seconds: float = 5.0):
    """circle_fast (2 m/s) on a plant whose four fans give ``gain`` times the commanded thrust (as the latency
    layer's thrust gains do) and whose CoM sits at ``offset`` [m, body]; returns the controller and the RMSE."""
    scenario = load_scenario("circle_fast")
    model = FlexbeeModel(params, flight_conditions=True)
    p = model.default_parameters()
    p[model.conditions.com_offset] = offset
    plant = Plant(model, p)
    trajectory = scenario.trajectory(params)
    controller = NmpcController(params, trajectory=trajectory, adaptation=adaptation)
    x0 = scenario.initial_state(model)
    plant.reset(x0)
    controller.reset(x0)
    errors = []
    for k in range(int(round(seconds / controller.dt))):
        t = k * controller.dt
        reference = trajectory.reference(t)
        out = controller.compute(t, plant.x, reference)
        assert out.status == "ok"
        commands = np.array(out.commands, dtype=float)
        commands[8:12] *= gain
        plant.step(commands, controller.dt)
        errors.append(plant.x[0:3] - reference.position)
    return controller, float(np.sqrt(np.mean(np.sum(np.array(errors[-100:]) ** 2, axis=1))))


@pytest.mark.parametrize("gain, offset", [(0.92, (0.004, -0.003, 0.005)), (1.0, (0.0, 0.0, 0.0))],
                         ids=["thrust gain and com offset", "none"])
def test_the_estimate_converges_to_the_vehicle_on_a_circle(params, gain, offset):
    """Both at once (each alone converged the same way, 2026-12-20): no cross-talk between gain and offset."""
    controller, rmse = _fly_circle(params, gain, offset)
    estimator = controller.adaptation
    assert estimator.updates > 100  # the turning force excites it
    assert abs(estimator.gain_error - (gain - 1.0)) < 0.01  # of 0.08
    np.testing.assert_allclose(estimator.com_offset, offset, atol=1e-3)  # m, of 3-5 mm
    if gain != 1.0 or any(offset):
        _, without = _fly_circle(params, gain, offset, adaptation=False)
        assert rmse < without  # the last 2 s: the constant estimates alone lag the turning error


def test_the_estimate_is_frozen_at_hover(params):
    """At hover the regressor does not move: the 5 mm CoM offset is left to the constant moment estimate (the
    hover test of tests/test_nmpc_robustness.py), the gain and offset estimate stay exactly zero."""
    model = FlexbeeModel(params, flight_conditions=True)
    p = model.default_parameters()
    p[model.conditions.com_offset] = [0.005, 0.0, 0.0]
    plant = Plant(model, p)
    x0 = model.hover_state(HOVER_POSITION)
    controller = NmpcController(params)
    plant.reset(x0)
    controller.reset(x0)
    for k in range(100):
        out = controller.compute(k * controller.dt, plant.x, Reference(position=HOVER_POSITION))
        plant.step(out.commands, controller.dt)
    assert controller.adaptation.updates == 0
    np.testing.assert_array_equal(controller.adaptation.theta, 0.0)
    assert abs(controller.moment_estimate[1]) > 0.5 * 0.005 * params.mass * params.gravity


def test_estimator_is_bounded_and_its_covariance_capped():
    """An error no gain can explain drives the estimate to its bound, not beyond; forgetting never lets the
    covariance grow past the prior (no wind-up while the regressor says nothing in some direction)."""
    settings = AdaptationSettings()
    estimator = ActuationEstimator(settings)
    sensitivity = np.zeros((6, 4))
    sensitivity[0, 0] = 10.0  # only the gain is seen
    for _ in range(500):
        estimator.update(sensitivity, np.array([50.0, 0, 0, 0, 0, 0]))
    assert estimator.gain_error == pytest.approx(settings.gain_bound)
    prior = np.array([settings.gain_prior] + [settings.offset_prior] * 3) ** 2
    assert np.all(np.diag(estimator.covariance) <= prior * (1 + 1e-12))
    np.testing.assert_array_equal(estimator.com_offset, 0.0)


def test_bad_adaptation_options_are_named(params):
    with pytest.raises(ValueError, match="forgetting"):
        AdaptationSettings(forgetting=1.5)
    with pytest.raises(ValueError, match="adaptation must be True or False"):
        NmpcController(params, adaptation="yes", compiled=False)
    with pytest.raises(ValueError, match="regressor must be finite"):
        ActuationEstimator().update(np.zeros((6, 3)), np.zeros(6))
    with pytest.raises(ValueError, match="sensitivity must be finite"):
        ActuationEstimator().step(np.full((6, 4), np.nan), np.zeros(6), np.zeros(6), np.zeros(3), 0.02, 11.76)
