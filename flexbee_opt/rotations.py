"""Unit quaternions [qw, qx, qy, qz] (Hamilton, body-to-world) and roll-pitch-yaw (ZYX) at the edges.

The CasADi versions build expressions for the models; the NumPy versions serve references,
logs and reports. Euler angles are only ever for reports and references (docs/conventions.md section 2).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np


def quat_multiply(q, r):
    """Hamilton product q (x) r of CasADi 4-vectors."""
    qw, qv = q[0], q[1:4]
    rw, rv = r[0], r[1:4]
    return ca.vertcat(qw * rw - ca.dot(qv, rv), qw * rv + rw * qv + ca.cross(qv, rv))


def rotation_from_quat(q):
    """Rotation matrix R(q) (body to world) of a CasADi unit quaternion."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def quat_multiply_np(q, r) -> np.ndarray:
    """Hamilton product q (x) r of NumPy 4-vectors: :func:`quat_multiply` written out on Python floats.

    Written out for speed (the estimator calls it several times per IMU sample; ``np.cross`` made it
    about 30 us a call, this is about 1 us); tested equal to the CasADi original (tests/test_rotations.py).
    """
    return np.array(quat_multiply_floats(np.asarray(q, dtype=float).reshape(4).tolist(),
                                         np.asarray(r, dtype=float).reshape(4).tolist()))


def quat_multiply_floats(q, r) -> list:
    """:func:`quat_multiply_np` of two sequences of 4 Python floats, as a list (for chains of rotations that stay on
    floats: the estimator's and the PID's, each conversion to and from NumPy costing more than the product)."""
    qw, qx, qy, qz = q
    rw, rx, ry, rz = r
    return [qw * rw - qx * rx - qy * ry - qz * rz, qw * rx + rw * qx + qy * rz - qz * ry,
            qw * ry + rw * qy + qz * rx - qx * rz, qw * rz + rw * qz + qx * ry - qy * rx]


def quat_relative_floats(q, r) -> list:
    """conj(q) (x) r (the rotation from q to r, in q's frame) of two quaternions given as 4 Python floats each."""
    w, x, y, z = q
    return quat_multiply_floats([w, -x, -y, -z], r)


def quat_conjugate_np(q) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def rotation_from_quat_np(q) -> np.ndarray:
    """R(q) of NumPy quaternions, (..., 4) -> (..., 3, 3): :func:`rotation_from_quat` written out again.

    The twin is for speed (evaluating the CasADi expression costs 0.4-0.5 ms a call, this about 10 us)
    and is tested equal to it (tests/test_rotations.py).
    """
    q = np.asarray(q, dtype=float)
    if q.shape == (4,):  # one quaternion on Python floats (the estimator's per-IMU-sample call): ~2 us
        return np.array(rotation_rows_floats(q.tolist()))
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    matrix = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    return np.moveaxis(matrix, (0, 1), (-2, -1))


def rotation_rows_floats(q) -> list:
    """The rows of R(q) (:func:`rotation_from_quat_np`) of one quaternion given as 4 Python floats."""
    w, x, y, z = q
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def quat_from_euler(roll, pitch, yaw) -> np.ndarray:
    """Quaternion of R = Rz(yaw) Ry(pitch) Rx(roll); angles of one shape (...) give quaternions (..., 4)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ], axis=-1)


def balancing_attitude(force_world, yaw, roll_max: float, pitch_max: float) -> np.ndarray:
    """The attitude at ``yaw`` whose body z lies along ``force_world`` (world ENU), roll and pitch clipped.

    What a vehicle that can only push along body z must tilt to: the quadrotor's attitude reference.
    A force pointing down or sideways is taken as pointing up by at least 1e-6 N (no flip). Forces (..., 3)
    and yaws (...) give quaternions (..., 4) (the NMPC's scheduled stages, all at once).
    """
    force_world = np.asarray(force_world, dtype=float)
    if force_world.ndim == 1 and np.ndim(yaw) == 0:  # one force (the locked controller, every period): scalar math
        return _balancing_attitude_one(force_world, float(yaw), roll_max, pitch_max)
    c, s = np.cos(yaw), np.sin(yaw)
    east, north = force_world[..., 0], force_world[..., 1]
    forward, left = c * east + s * north, -s * east + c * north
    up = np.maximum(force_world[..., 2], 1e-6)
    pitch = np.arctan2(forward, up)
    roll = np.arctan2(-left, np.hypot(forward, up))
    return quat_from_euler(np.clip(roll, -roll_max, roll_max), np.clip(pitch, -pitch_max, pitch_max), yaw)


def _balancing_attitude_one(force_world: np.ndarray, yaw: float, roll_max: float, pitch_max: float) -> np.ndarray:
    """:func:`balancing_attitude` of one force in math-module scalars (the array form costs 40 us a call here)."""
    c, s = math.cos(yaw), math.sin(yaw)
    east, north = float(force_world[0]), float(force_world[1])
    forward, left = c * east + s * north, -s * east + c * north
    up = max(float(force_world[2]), 1e-6)
    pitch = math.atan2(forward, up)
    roll = math.atan2(-left, math.hypot(forward, up))
    return quat_from_euler(min(max(roll, -roll_max), roll_max), min(max(pitch, -pitch_max), pitch_max), yaw)


def euler_from_quat(q) -> np.ndarray:
    """(roll, pitch, yaw) [rad] of quaternions, shape (..., 4) -> (..., 3)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_error_angle(q, q_ref) -> np.ndarray:
    """Angle [rad] of the rotation between two quaternions, shape (..., 4) -> (...)."""
    dot = np.abs(np.sum(np.asarray(q) * np.asarray(q_ref), axis=-1))
    return 2 * np.arccos(np.clip(dot, 0.0, 1.0))
