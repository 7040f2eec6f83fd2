"""The rotation matrix, its NumPy twin, the balancing attitude and the one RK4 step."""

import math

import casadi as ca
import numpy as np
import pytest

from flexbee_opt.rk4 import rk4_states
from flexbee_opt.rotations import (
    balancing_attitude,
    euler_from_quat,
    quat_from_euler,
    quat_multiply,
    quat_multiply_np,
    rotation_from_quat,
    rotation_from_quat_np,
)


def _random_quaternions(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_numpy_rotation_is_the_casadi_rotation():
    quaternions = _random_quaternions(50)
    batched = rotation_from_quat_np(quaternions)
    assert batched.shape == (50, 3, 3)
    for q, R in zip(quaternions, batched):
        casadi = np.array(ca.DM(rotation_from_quat(ca.DM(q))))
        np.testing.assert_allclose(R, casadi, atol=1e-15)
        np.testing.assert_allclose(rotation_from_quat_np(q), casadi, atol=1e-15)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)  # a rotation: orthonormal, det +1
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)


def test_numpy_quaternion_product_is_the_casadi_product():
    """The written-out twin against the CasADi product, and the product's own facts: the rotation of the
    product is the product of the rotations, and unit quaternions stay unit."""
    left, right = _random_quaternions(50, seed=1), _random_quaternions(50, seed=2) * 3.0  # non-unit too
    for q, r in zip(left, right):
        casadi = np.array(ca.DM(quat_multiply(ca.DM(q), ca.DM(r)))).ravel()
        np.testing.assert_allclose(quat_multiply_np(q, r), casadi, atol=1e-12)
        np.testing.assert_allclose(quat_multiply_np(list(q), tuple(r)), casadi, atol=1e-12)  # any sequence
        unit = r / np.linalg.norm(r)
        np.testing.assert_allclose(rotation_from_quat_np(quat_multiply_np(q, unit)),
                                   rotation_from_quat_np(q) @ rotation_from_quat_np(unit), atol=1e-14)
        assert np.linalg.norm(quat_multiply_np(q, unit)) == pytest.approx(1.0, abs=1e-14)


def test_rotation_of_euler_angles_is_rz_ry_rx():
    roll, pitch, yaw = 0.3, -0.2, 2.0
    c, s = math.cos, math.sin
    rx = np.array([[1, 0, 0], [0, c(roll), -s(roll)], [0, s(roll), c(roll)]])
    ry = np.array([[c(pitch), 0, s(pitch)], [0, 1, 0], [-s(pitch), 0, c(pitch)]])
    rz = np.array([[c(yaw), -s(yaw), 0], [s(yaw), c(yaw), 0], [0, 0, 1]])
    np.testing.assert_allclose(rotation_from_quat_np(quat_from_euler(roll, pitch, yaw)), rz @ ry @ rx, atol=1e-15)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_balancing_attitude_puts_body_z_along_the_force_at_the_yaw(yaw):
    limit = math.radians(30)
    force = np.array([2.0, -1.5, 9.0])
    q = balancing_attitude(force, yaw, limit, limit)
    body_z = rotation_from_quat_np(q)[:, 2]
    np.testing.assert_allclose(body_z, force / np.linalg.norm(force), atol=1e-14)
    assert euler_from_quat(q)[2] == pytest.approx(yaw, abs=1e-12)


def test_balancing_attitude_clips_roll_and_pitch_and_never_flips():
    limit = math.radians(30)
    roll, pitch, _ = euler_from_quat(balancing_attitude(np.array([50.0, -50.0, 1.0]), 0.0, limit, limit))
    assert abs(roll) == pytest.approx(limit) and abs(pitch) == pytest.approx(limit)
    down = balancing_attitude(np.array([0.0, 0.0, -5.0]), 0.3, limit, limit)  # a downward force: stay level
    np.testing.assert_allclose(euler_from_quat(down), [0.0, 0.0, 0.3], atol=1e-12)


def test_rk4_step_is_the_fourth_order_taylor_polynomial_of_a_linear_ode():
    rate_constant, h = -3.0, 0.1
    z = rate_constant * h
    (x1,) = rk4_states(lambda x: rate_constant * x, 1.0, (), h, 1)
    assert x1 == pytest.approx(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24, abs=1e-15)


def test_rk4_converges_at_fourth_order_on_a_harmonic_oscillator_and_works_on_casadi():
    x, omega = ca.SX.sym("x", 2), ca.SX.sym("omega")
    rate = ca.Function("oscillator", [x, omega], [ca.vertcat(x[1], -omega**2 * x[0])])
    errors = []
    for steps in (10, 20):
        end = np.array(rk4_states(rate, ca.DM([1.0, 0.0]), (2.0,), 1.0 / steps, steps)[-1]).ravel()
        errors.append(abs(end[0] - math.cos(2.0)))
    assert 14.0 < errors[0] / errors[1] < 18.0  # halving h divides the error by about 2^4
    with pytest.raises(ValueError, match="steps"):
        rk4_states(rate, ca.DM([1.0, 0.0]), (2.0,), 0.1, 0)


def test_balancing_attitude_of_one_force_is_the_array_forms_row():
    """The scalar path (one force, one yaw: the locked controller every period) gives the array form's answer,
    clipped and unclipped, down and sideways forces included."""
    rng = np.random.default_rng(3)
    forces = rng.normal(size=(300, 3)) * [4.0, 4.0, 8.0] + [0.0, 0.0, 3.0]
    yaws = rng.uniform(-np.pi, np.pi, 300)
    many = balancing_attitude(forces, yaws, 0.5, 0.6)
    for force, yaw, expected in zip(forces, yaws, many):
        np.testing.assert_allclose(balancing_attitude(force, float(yaw), 0.5, 0.6), expected, rtol=0, atol=1e-15)
