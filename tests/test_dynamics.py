"""Rigid-body and actuator dynamics: equilibria, closed forms, symmetry."""

import math

import numpy as np
import pytest

from flexbee_opt import FlexbeeModel
from flexbee_opt.rotations import quat_from_euler


def _xdot(model, x, u, p=None):
    return np.array(model.f(x, u, model.default_parameters() if p is None else p)).ravel()


@pytest.mark.parametrize("options", [
    {"inputs": "commands"},
    {"inputs": "commands", "arm": "paper"},
    {"inputs": "forces"},
    {"inputs": "commands", "thrust_lag": True, "servo_dynamics": True},
])
def test_hover_is_an_equilibrium(params, options):
    model = FlexbeeModel(params, **options)
    x = model.hover_state(position=(1.0, -2.0, 3.0), yaw=0.7)
    np.testing.assert_allclose(_xdot(model, x, model.hover_input()), 0.0, atol=1e-12)


def test_hover_needs_exactly_mg(params):
    model = FlexbeeModel(params)
    u = model.hover_input()
    u[8:] *= 1.01
    xdot = _xdot(model, model.hover_state(), u)
    assert xdot[5] == pytest.approx(0.01 * params.gravity)
    np.testing.assert_allclose(xdot[10:13], 0.0, atol=1e-12)


def test_tilted_hover_with_all_nozzles_leaning_holds_position(params):
    # Full actuation: a body pitched by 20 deg hovers when every nozzle tilts its thrust back to vertical.
    model = FlexbeeModel(params, inputs="forces")
    pitch = math.radians(20)
    x = model.hover_state()
    x[6:10] = quat_from_euler(0.0, pitch, 0.0)
    vertical_in_body = np.array([-math.sin(pitch), 0.0, math.cos(pitch)])
    u = np.tile(params.hover_thrust * vertical_in_body, 4)
    xdot = _xdot(model, x, u)
    np.testing.assert_allclose(xdot[3:6], 0.0, atol=1e-12)
    # The duct centres are symmetric, so only the horizontal parts, acting at depth a(20 deg), give a
    # moment: My = 4 a T sin(pitch). An allocator must cancel it; the model must show it.
    arm = params.nozzle_length * math.tan(pitch / 2) / pitch
    expected = 4 * arm * params.hover_thrust * math.sin(pitch) / params.inertia[1]
    assert xdot[11] == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(xdot[[10, 12]], 0.0, atol=1e-12)


def test_wind_force_accelerates_by_f_over_m(params):
    model = FlexbeeModel(params)
    wind = np.array([0.6, -0.3, 0.0])
    xdot = _xdot(model, model.hover_state(), model.hover_input(), model.default_parameters(wind=wind))
    np.testing.assert_allclose(xdot[3:6], wind / params.mass, atol=1e-12)


def test_gyroscopic_term(params):
    model = FlexbeeModel(params, inputs="forces")
    x = model.hover_state()
    w = np.array([0.4, -0.7, 1.3])
    x[10:13] = w
    J = np.array(params.inertia)
    expected = -np.cross(w, J * w) / J
    xdot = _xdot(model, x, model.hover_input())
    np.testing.assert_allclose(xdot[10:13], expected, rtol=1e-12)
    # q' = 1/2 q (x) (0, w) at identity attitude
    np.testing.assert_allclose(xdot[6:10], [0, *(0.5 * w)], atol=1e-15)


def test_differential_thrust_rolls_the_right_way(params):
    # Nozzles 1, 2 sit at +y (45, 135 deg): more thrust there rolls the body positively about x (FLU).
    model = FlexbeeModel(params)
    u = model.hover_input()
    u[8:10] += 0.1
    u[10:12] -= 0.1
    xdot = _xdot(model, model.hover_state(), u)
    expected = 4 * 0.1 * params.arm_length * math.sqrt(2) / 2 / params.inertia[0]
    assert xdot[10] == pytest.approx(expected)
    np.testing.assert_allclose(xdot[11:13], 0.0, atol=1e-12)


def test_thrust_lag_rate(params):
    model = FlexbeeModel(params, thrust_lag=True)
    x = model.hover_state()
    u = model.hover_input()
    u[8:] += 1.0
    xdot = _xdot(model, x, u)
    np.testing.assert_allclose(xdot[model.state.thrust], 1.0 / params.motor_time_constant)


def test_servo_rate_is_limited_by_slew(params):
    model = FlexbeeModel(params, servo_dynamics=True)
    u = model.hover_input()
    u[0:4] = params.alpha_max  # a large step in bend
    xdot = _xdot(model, model.hover_state(), u)
    rope_rates = xdot[model.state.ropes]
    assert np.max(np.abs(rope_rates)) <= params.servo_rope_rate_max * (1 + 1e-12)
    assert np.max(np.abs(rope_rates)) > 0.9 * params.servo_rope_rate_max
    # a tiny step follows the linear servo loop instead
    u[0:4] = 1e-4
    small = _xdot(model, model.hover_state(), u)[model.state.ropes]
    target = params.rope_radius * 1e-4
    assert np.max(np.abs(small)) == pytest.approx(target / params.servo_time_constant, rel=1e-3)


def test_bad_options_are_named(params):
    with pytest.raises(ValueError, match="inputs"):
        FlexbeeModel(params, inputs="torques")
    with pytest.raises(ValueError, match="arm"):
        FlexbeeModel(params, arm="linear")
    with pytest.raises(ValueError, match="thrust_lag"):
        FlexbeeModel(params, inputs="forces", thrust_lag=True)
