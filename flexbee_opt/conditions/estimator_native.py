"""The error-state EKF's propagation and measurement update as compiled kernels (:mod:`flexbee_opt.native`).

The same formulas as :class:`~flexbee_opt.conditions.estimator.ErrorStateEkf`'s ``_propagate`` and ``_update``
(Sola 2017; the mid-period rotation, F's blocks, Q from ``_noise``, the Joseph form and the attitude-error reset),
written once more in CasADi SX (straight-line C once generated) so that one call does what took about forty NumPy calls on 3-vectors and 15 x 15
matrices. The nominal state travels as one 16-vector (position, velocity, quaternion, gyro bias, accel bias).
Only the summation order of the products differs, so the estimates agree to round-off
(tests/test_conditions_estimator_native.py checks both against each other over a flight).
The measurement update is generic in (H, residual, sigma) of m rows; the caller builds H and the residual
(pose, position, height or yaw) exactly as the NumPy filter does.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .. import native
from ..rotations import quat_multiply, rotation_from_quat

STEM = "flexbee_ekf"
N_ERROR = 15
N_NOMINAL = 16
UPDATE_ROWS = (1, 3, 6)  # yaw or height, position, pose


def _small_rotation(angles):
    """:func:`~flexbee_opt.conditions.sensors.small_rotation` in CasADi (the same small-angle branch)."""
    angle = ca.sqrt(ca.sumsqr(angles))
    tiny = angle < 1e-12
    scale = ca.if_else(tiny, 0.5, ca.sin(angle / 2) / ca.if_else(tiny, 1.0, angle))
    return ca.vertcat(ca.if_else(tiny, 1.0, ca.cos(angle / 2)), scale * angles)


def _skew(w):
    return ca.vertcat(ca.horzcat(0, -w[2], w[1]), ca.horzcat(w[2], 0, -w[0]), ca.horzcat(-w[1], w[0], 0))


def _unit(q):
    return q / ca.norm_2(q)


def propagate_function() -> ca.Function:
    """(s, P, gyro, accel, dt, gravity, Q) -> (s+, P+): one IMU sample over ``dt``."""
    s, P = ca.SX.sym("s", N_NOMINAL), ca.SX.sym("P", N_ERROR, N_ERROR)
    gyro, accel, dt, gravity = ca.SX.sym("gyro", 3), ca.SX.sym("accel", 3), ca.SX.sym("dt"), ca.SX.sym("gravity")
    Q = ca.SX.sym("Q", N_ERROR, N_ERROR)
    position, velocity, q, gyro_bias, accel_bias = s[0:3], s[3:6], s[6:10], s[10:13], s[13:16]
    w, f = gyro - gyro_bias, accel - accel_bias
    dq = _small_rotation(w * dt)
    R_mid = rotation_from_quat(quat_multiply(q, _small_rotation(0.5 * w * dt)))
    a = ca.mtimes(R_mid, f) - ca.vertcat(0, 0, gravity)
    new = ca.vertcat(position + velocity * dt + 0.5 * a * dt * dt, velocity + a * dt, _unit(quat_multiply(q, dq)),
                     gyro_bias, accel_bias)
    Rf = ca.mtimes(R_mid, _skew(f))
    zero, eye = ca.SX(3, 3), ca.SX.eye(3)
    F = ca.blockcat([[eye, dt * eye, -0.5 * dt * dt * Rf, zero, -0.5 * dt * dt * R_mid],
                     [zero, eye, -dt * Rf, zero, -dt * R_mid],
                     [zero, zero, rotation_from_quat(dq).T, -dt * eye, zero],
                     [zero, zero, zero, eye, zero],
                     [zero, zero, zero, zero, eye]])
    Pn = ca.mtimes([F, P, F.T]) + Q
    return ca.Function("ekf_propagate", [s, P, gyro, accel, dt, gravity, Q], [new, 0.5 * (Pn + Pn.T)])


def update_function(rows: int) -> ca.Function:
    """(s, P, H (rows x 15), residual, sigma) -> (s+, P+): Joseph-form update and the attitude-error reset."""
    s, P = ca.SX.sym("s", N_NOMINAL), ca.SX.sym("P", N_ERROR, N_ERROR)
    H, residual, sigma = ca.SX.sym("H", rows, N_ERROR), ca.SX.sym("residual", rows), ca.SX.sym("sigma", rows)
    Rm = ca.diag(sigma ** 2)
    S = ca.mtimes([H, P, H.T]) + Rm
    K = ca.solve(S, ca.mtimes(H, P)).T  # SX: a symbolic QR of the m x m S
    dx = ca.mtimes(K, residual)
    IKH = ca.SX.eye(N_ERROR) - ca.mtimes(K, H)
    Pn = ca.mtimes([IKH, P, IKH.T]) + ca.mtimes([K, Rm, K.T])
    new = ca.vertcat(s[0:3] + dx[0:3], s[3:6] + dx[3:6], _unit(quat_multiply(s[6:10], _small_rotation(dx[6:9]))),
                     s[10:13] + dx[9:12], s[13:16] + dx[12:15])
    zero, eye = ca.SX(3, 3), ca.SX.eye(3)
    G = ca.blockcat([[eye, zero, zero, zero, zero], [zero, eye, zero, zero, zero],
                     [zero, zero, eye - 0.5 * _skew(dx[6:9]), zero, zero], [zero, zero, zero, eye, zero],
                     [zero, zero, zero, zero, eye]])
    Pn = ca.mtimes([G, Pn, G.T])
    return ca.Function(f"ekf_update{rows}", [s, P, H, residual, sigma], [new, 0.5 * (Pn + Pn.T)])


def _build() -> list[ca.Function]:
    return [native.dense(propagate_function())] + [native.dense(update_function(m)) for m in UPDATE_ROWS]


class EkfKernels:
    """The compiled propagation and updates of one filter (buffers of its own: one per filter)."""

    def __init__(self):
        path, functions = native.library("v1", STEM, _build)
        self.propagate = native.NativeKernel(path, functions[0], STEM)
        self.updates = {m: native.NativeKernel(path, f, STEM) for m, f in zip(UPDATE_ROWS, functions[1:])}
        # what each kernel's slowly changing inputs hold (dt, gravity, Q; H and sigma): rewritten only on a change
        self._propagate_held: tuple | None = None
        self._update_held: dict[int, tuple] = {}

    def run_propagate(self, s: np.ndarray, P: np.ndarray, gyro, accel, dt: float, gravity: float,
                      Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s+, P+) of one IMU sample. ``Q`` is not copied again while it is the same (unchanged) array."""
        k = self.propagate
        k.inputs[0][:], k.inputs[1][:], k.inputs[2][:], k.inputs[3][:] = s, P, gyro, accel
        held = self._propagate_held
        if held is None or held[0] != dt or held[1] != gravity or held[2] is not Q:
            k.inputs[4][...], k.inputs[5][...], k.inputs[6][:] = dt, gravity, Q
            self._propagate_held = (dt, gravity, Q)
        k()
        return k.outputs[0].copy(), k.outputs[1].copy()

    def run_update(self, s: np.ndarray, P: np.ndarray, H: np.ndarray, residual, sigma) -> tuple[np.ndarray, np.ndarray]:
        """(s+, P+) of one measurement. ``H`` is not copied again while it is the same read-only array, nor ``sigma``
        while its values are."""
        k = self.updates[H.shape[0]]
        k.inputs[0][:], k.inputs[1][:], k.inputs[3][:] = s, P, residual
        sigmas = np.asarray(sigma, dtype=float).tolist()
        held = self._update_held.get(H.shape[0])
        if held is None or held[0] is not H or H.flags.writeable or held[1] != sigmas:
            k.inputs[2][:], k.inputs[4][:] = H, sigmas
            self._update_held[H.shape[0]] = (H, sigmas)
        k()
        return k.outputs[0].copy(), k.outputs[1].copy()
