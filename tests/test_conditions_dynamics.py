"""The plant's flight-conditions terms: airspeed drag, CoM offset moment, a time constant per fan."""

import numpy as np
import pytest

from flexbee_opt.dynamics import FlexbeeModel
from flexbee_opt.rotations import quat_from_euler


def _models():
    ideal = FlexbeeModel(thrust_lag=True, servo_dynamics=True)
    extended = FlexbeeModel(thrust_lag=True, servo_dynamics=True, flight_conditions=True)
    return ideal, extended


def test_default_conditions_leave_the_model_exactly_ideal():
    ideal, extended = _models()
    rng = np.random.default_rng(0)
    x = ideal.hover_state(position=(1.0, 2.0, 3.0))
    x[3:6] = rng.normal(size=3)
    x[6:10] = quat_from_euler(0.2, -0.1, 0.4)
    x[10:13] = rng.normal(size=3)
    u = ideal.hover_input() + 0.05 * rng.normal(size=12)
    a = np.array(ideal.f(x, u, ideal.default_parameters(wind=(0.1, 0.0, 0.0)))).ravel()
    b = np.array(extended.f(x, u, extended.default_parameters(wind=(0.1, 0.0, 0.0)))).ravel()
    assert np.array_equal(a, b)


def test_wind_pushes_a_hovering_vehicle_by_its_drag():
    _, model = _models()
    c = model.conditions
    p = model.default_parameters()
    wind = np.array([3.0, -1.0, 0.0])
    p[c.wind_velocity], p[c.drag_quadratic], p[c.drag_linear] = wind, [0.02, 0.03, 0.05], [0.4, 0.4, 0.1]
    xdot = np.array(model.f(model.hover_state(), model.hover_input(), p)).ravel()
    airspeed = -wind  # body = world at level, zero yaw
    force = -(np.sqrt(airspeed @ airspeed + 1e-6) * np.array([0.02, 0.03, 0.05]) + [0.4, 0.4, 0.1]) * airspeed
    assert xdot[3:6] == pytest.approx(force / model.params.mass, rel=1e-9, abs=1e-12)
    assert np.allclose(xdot[10:13], 0.0, atol=1e-12)  # drag acts at the CoM


def test_an_offset_centre_of_mass_tips_a_level_hover():
    _, model = _models()
    p = model.default_parameters()
    p[model.conditions.com_offset] = [0.01, 0.0, 0.0]  # CoM 1 cm forward of the ducts' centre
    xdot = np.array(model.f(model.hover_state(), model.hover_input(), p)).ravel()
    weight = model.params.mass * model.params.gravity
    # thrust behind the CoM lifts the tail: nose-down pitch moment +0.01 m * m g about body y (FLU)
    assert xdot[11] * model.params.inertia[1] == pytest.approx(0.01 * weight, rel=1e-9)


def test_each_fan_lags_with_its_own_time_constant():
    _, model = _models()
    p = model.default_parameters()
    taus = np.array([0.02, 0.03, 0.04, 0.05])
    p[model.conditions.fan_time_constants] = taus
    u = model.hover_input()
    u[8:12] += 1.0
    xdot = np.array(model.f(model.hover_state(), u, p)).ravel()
    assert xdot[model.state.thrust] == pytest.approx(1.0 / taus, rel=1e-12)
