"""Error-state EKF (the kind PX4's EKF2 is): IMU-driven prediction, pose-source updates fused at their time.

Nominal state: position p and velocity v (world ENU), attitude q (body to world), gyro bias b_g, accel bias
b_a. Error state (15): dp, dv, dtheta (local: q_true = q (x) Exp(dtheta)), db_g, db_a (Sola, "Quaternion
kinematics for the error-state Kalman filter", 2017, sections 5 and 6). The IMU sample over a period is its
mean rate and specific force; the prediction integrates it with the mid-period rotation.

Latency: every control step keeps (t, nominal state, covariance) and the IMU sample that followed, for
``buffer_time`` seconds. A measurement that arrives late is fused at its time of validity, after which the
buffered IMU samples re-propagate state and covariance to now (one forward sweep for all the measurements
that arrived in a step, oldest first). PX4's EKF2 fuses on a delayed horizon and predicts forward with an
output predictor instead; both fuse each measurement at the state it describes, which is what consistency
needs. ``delay_compensation=False`` fuses on arrival against the current state (what a filter that ignores
latency does), for comparison.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .. import native
from ..floats import float_list
from ..rotations import quat_multiply_np as quat_multiply
from ..rotations import quat_relative_floats, rotation_from_quat_np
from .sensors import Measurement, small_rotation

P, V, TH, BG, BA = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15))
N_ERROR = 15
#: The constant measurement Jacobians (read-only: shared by every filter)
_POSE_H, _POSITION_H, _HEIGHT_H = np.zeros((6, N_ERROR)), np.zeros((3, N_ERROR)), np.zeros((1, N_ERROR))
_POSE_H[0:3, P], _POSE_H[3:6, TH], _POSITION_H[:, P], _HEIGHT_H[0, 2] = np.eye(3), np.eye(3), np.eye(3), 1.0
for _jacobian in (_POSE_H, _POSITION_H, _HEIGHT_H):
    _jacobian.flags.writeable = False


def skew(w) -> np.ndarray:
    x, y, z = np.asarray(w, dtype=float).tolist()
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


#: R(q), body to world (the one rotation matrix of the package, its single-quaternion fast path)
rotation = rotation_from_quat_np


def rotation_log(q) -> np.ndarray:
    """The rotation vector of a unit quaternion (shortest way round)."""
    return np.array(rotation_log_floats(np.asarray(q, dtype=float).tolist()))


def rotation_log_floats(q) -> list:
    """:func:`rotation_log` of a quaternion given as 4 Python floats, as a list."""
    w, x, y, z = q
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    scale = 2.0 if s < 1e-12 else 2.0 * math.atan2(s, w) / s
    return [scale * x, scale * y, scale * z]


def yaw_of(q) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@dataclass(frozen=True)
class EstimatorSettings:
    """Process noise (densities, as the IMU's Allan parameters: ``gyro_noise`` [rad/s/sqrt(Hz)], ``accel_noise``
    [m/s^2/sqrt(Hz)], ``gyro_bias_noise`` [rad/s^2/sqrt(Hz)], ``accel_bias_noise`` [m/s^3/sqrt(Hz)]), initial
    1-sigma uncertainty (``initial_position`` [m], ``initial_velocity`` [m/s], ``initial_angle`` [rad],
    ``initial_gyro_bias`` [rad/s], ``initial_accel_bias`` [m/s^2]), ``buffer_time`` [s] of the delay buffer,
    ``gravity`` [m/s^2] and ``delay_compensation``."""

    gyro_noise: float
    accel_noise: float
    gyro_bias_noise: float
    accel_bias_noise: float
    initial_position: float = 0.01
    initial_velocity: float = 0.01
    initial_angle: float = 0.01
    initial_gyro_bias: float = 1e-3
    initial_accel_bias: float = 0.02
    buffer_time: float = 0.5
    gravity: float = 9.8
    delay_compensation: bool = True

    def __post_init__(self):
        for name in ("gyro_noise", "accel_noise", "gyro_bias_noise", "accel_bias_noise", "initial_position",
                     "initial_velocity", "initial_angle", "initial_gyro_bias", "initial_accel_bias", "buffer_time",
                     "gravity"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"[estimator] {name} must be a non-negative finite number, got {value!r}")

    def initial_covariance(self) -> np.ndarray:
        sigmas = np.repeat([self.initial_position, self.initial_velocity, self.initial_angle,
                            self.initial_gyro_bias, self.initial_accel_bias], 3)
        return np.diag(sigmas ** 2)


@dataclass
class NominalState:
    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray

    def copy(self) -> "NominalState":
        return NominalState(self.position.copy(), self.velocity.copy(), self.quaternion.copy(),
                            self.gyro_bias.copy(), self.accel_bias.copy())


def _ekf_kernels():
    from .estimator_native import EkfKernels  # here: generating its C is only for filters that use it

    return EkfKernels()


def _nominal_vector(s: NominalState) -> np.ndarray:
    """The 16-vector of ``s``: the array a kernel filled, when ``s`` is still the five views of it that
    :func:`_nominal_state` made (a field replaced since is another array, and the vector is built again)."""
    v = s.__dict__.get("_vector")
    if (v is not None and s.position.base is v and s.velocity.base is v and s.quaternion.base is v
            and s.gyro_bias.base is v and s.accel_bias.base is v):
        return v
    return np.concatenate([s.position, s.velocity, s.quaternion, s.gyro_bias, s.accel_bias])


def _nominal_state(v: np.ndarray) -> NominalState:
    state = NominalState(v[0:3], v[3:6], v[6:10], v[10:13], v[13:16])
    state.__dict__["_vector"] = v  # not a field: equality, repr and copy() ignore it
    return state


@dataclass
class _Record:
    t: float
    state: NominalState | None  # None: predicted but not yet propagated (ErrorStateEkf._newest)
    covariance: np.ndarray | None
    imu: tuple[np.ndarray, np.ndarray, float] | None = None  # the sample over [t, t + period)


class ErrorStateEkf:
    """``reset`` at a first estimate, then per control step ``predict(gyro, accel, period)`` and
    ``fuse(measurements, now)`` with whatever has arrived. Not thread-safe: one filter per flight."""

    def __init__(self, settings: EstimatorSettings, *, compiled: bool | None = None):
        self.settings = settings
        self.rejected_late = 0  # measurements older than the buffer
        self._constant: dict[float, tuple[np.ndarray, np.ndarray]] = {}  # F's fixed blocks and Q by period
        # compiled: the same propagation and update as C kernels (estimator_native; equal to round-off).
        # None: when a C compiler is on PATH; False: NumPy (the reference the kernels are tested against)
        self._kernels = native.kernels_or_none(_ekf_kernels, compiled, "estimator")

    @property
    def compiled(self) -> bool:
        return self._kernels is not None

    def reset(self, t: float, position, velocity, quaternion, gyro_bias=(0, 0, 0), accel_bias=(0, 0, 0)) -> None:
        q = np.asarray(quaternion, float)
        state = NominalState(np.asarray(position, float).copy(), np.asarray(velocity, float).copy(),
                             q / np.linalg.norm(q), np.asarray(gyro_bias, float).copy(),
                             np.asarray(accel_bias, float).copy())
        self._history: deque[_Record] = deque([_Record(float(t), state, self.settings.initial_covariance())])
        self._last_rate = np.zeros(3)
        self._last_gyro = np.zeros(3)

    # -- state -----------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self._history[-1].t

    @property
    def state(self) -> NominalState:
        return self._newest().state

    @property
    def covariance(self) -> np.ndarray:
        return self._newest().covariance

    def _newest(self) -> _Record:
        """The newest record, propagated now if :meth:`predict` left it pending. A prediction is computed when
        read, so the one a delayed measurement is about to replace (the usual case under ``lab``: the pose of
        the previous step arrives each step) is never computed twice; the arithmetic is the same."""
        newest = self._history[-1]
        if newest.state is None:
            previous = self._history[-2]
            gyro, accel, period = previous.imu
            newest.state, newest.covariance = self._propagate(previous.state, previous.covariance, gyro, accel,
                                                              period)
        return newest

    @property
    def angular_rate(self) -> np.ndarray:
        """The last gyro sample less the estimated bias [rad/s, body]."""
        return self._last_rate

    def estimate_vector(self) -> np.ndarray:
        """(13,) position, velocity, quaternion, angular rate: what a controller reads in place of the true state."""
        s = self.state
        return np.concatenate([s.position, s.velocity, s.quaternion, self._last_rate])

    def error(self, position, velocity, quaternion, gyro_bias, accel_bias) -> np.ndarray:
        """The 15-vector true minus estimate (the attitude as the local rotation vector)."""
        # on Python floats: the array form's differences and rotation, without a NumPy call each
        e = _nominal_vector(self.state).tolist()
        p, v, g, a = float_list(position), float_list(velocity), float_list(gyro_bias), float_list(accel_bias)
        return np.array([p[0] - e[0], p[1] - e[1], p[2] - e[2], v[0] - e[3], v[1] - e[4], v[2] - e[5],
                         *rotation_log_floats(quat_relative_floats(e[6:10], float_list(quaternion))),
                         g[0] - e[10], g[1] - e[11], g[2] - e[12], a[0] - e[13], a[1] - e[14], a[2] - e[15]])

    def nees(self, *truth) -> float:
        """Normalised estimation error squared of the true state ``truth`` (as :meth:`error` takes it)."""
        return self.nees_of_error(self.error(*truth))

    def nees_of_error(self, error: np.ndarray) -> float:
        """The NEES of an :meth:`error` vector already computed (the loop logs both)."""
        return float(error @ np.linalg.solve(self.covariance, error))

    # -- prediction ------------------------------------------------------------------------------
    def predict(self, gyro, accel, period: float) -> None:
        """Advance by ``period`` [s] with the IMU's mean rate ``gyro`` [rad/s] and specific force ``accel``."""
        gyro, accel = np.asarray(gyro, float), np.asarray(accel, float)
        last = self._newest()  # so that only the newest record is ever pending
        last.imu = (gyro, accel, float(period))
        self._history.append(_Record(last.t + period, None, None))  # propagated when read (_newest)
        self._last_gyro = gyro
        self._last_rate = gyro - last.state.gyro_bias  # the propagation carries the biases over unchanged
        while self._history[-1].t - self._history[0].t > self.settings.buffer_time + 1e-9:
            if len(self._history) == 2:  # the pending record's predecessor is about to go: propagate first
                self._newest()
            self._history.popleft()

    def _propagate(self, s: NominalState, Pk: np.ndarray, gyro, accel, dt: float):
        if self._kernels is not None:
            nominal, Pn = self._kernels.run_propagate(_nominal_vector(s), Pk, gyro, accel, dt, self.settings.gravity,
                                                      self._constant_entry(dt)[1])
            return _nominal_state(nominal), Pn
        cfg = self.settings
        w = gyro - s.gyro_bias
        f = accel - s.accel_bias
        dq = small_rotation(w * dt)
        R_mid = rotation(quat_multiply(s.quaternion, small_rotation(0.5 * w * dt)))
        a = R_mid @ f - np.array([0.0, 0.0, cfg.gravity])
        q = quat_multiply(s.quaternion, dq)
        new = NominalState(s.position + s.velocity * dt + 0.5 * a * dt * dt, s.velocity + a * dt,
                           q / np.linalg.norm(q), s.gyro_bias.copy(), s.accel_bias.copy())
        F, Q = self._constant_parts(dt)
        Rf = R_mid @ skew(f)
        F[P, TH], F[P, BA] = -0.5 * dt * dt * Rf, -0.5 * dt * dt * R_mid
        F[V, TH], F[V, BA] = -dt * Rf, -dt * R_mid
        F[TH, TH] = rotation(dq).T
        Pn = F @ Pk @ F.T + Q
        return new, 0.5 * (Pn + Pn.T)

    def _constant_parts(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(a fresh F holding its state-independent blocks: I, dt I, -dt I; Q) for a period ``dt``."""
        parts = self._constant_entry(dt)
        return parts[0].copy(), parts[1]

    def _constant_entry(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(F's constant blocks, Q) of a period ``dt``, cached (the kernels read Q only, never a copy of F)."""
        parts = self._constant.get(dt)
        if parts is None:
            F = np.eye(N_ERROR)
            F[P, V] = dt * np.eye(3)
            F[TH, BG] = -dt * np.eye(3)
            parts = (F, self._noise(dt))
            if len(self._constant) < 64:  # periods are few (the control period, its pieces)
                self._constant[dt] = parts
        return parts

    def _noise(self, dt: float) -> np.ndarray:
        """Q = G diag(sample) G^T + bias walks over one period ``dt``.

        G's accelerometer columns are the rotation R_mid times scalars and the noise is isotropic, so
        R_mid sigma^2 I R_mid^T = sigma^2 I: Q does not depend on the attitude. The sample noise
        (density / sqrt(dt)) enters over one dt; the biases walk density * sqrt(dt).
        """
        cfg, eye = self.settings, np.eye(3)
        accel, gyro = cfg.accel_noise ** 2 / dt, cfg.gyro_noise ** 2 / dt
        Q = np.zeros((N_ERROR, N_ERROR))
        Q[P, P] = (0.5 * dt * dt) ** 2 * accel * eye
        Q[P, V] = Q[V, P] = 0.5 * dt ** 3 * accel * eye
        Q[V, V] = dt * dt * accel * eye
        Q[TH, TH] = dt * dt * gyro * eye
        Q[BG, BG] = cfg.gyro_bias_noise ** 2 * dt * eye
        Q[BA, BA] = cfg.accel_bias_noise ** 2 * dt * eye
        return Q

    # -- updates ---------------------------------------------------------------------------------
    def fuse(self, measurements: list[Measurement]) -> int:
        """Fuse the measurements that have arrived (each at its time of validity); returns how many were fused."""
        if not measurements:
            return 0
        if not self.settings.delay_compensation:
            last = self._newest()
            for m in measurements:
                last.state, last.covariance = self._update(last.state, last.covariance, m)
            return len(measurements)
        history = self._history
        t0, tol = history[0].t, 1e-6
        pending = sorted((m for m in measurements if m.t >= t0 - tol), key=lambda m: m.t)
        self.rejected_late += len(measurements) - len(pending)
        if not pending:
            return 0
        # the record each measurement belongs to: the last one at or before its time of validity (searched from
        # the newest: a measurement is a few records old; the filter above keeps every one at or after record 0)
        slots = []
        for m in pending:
            i = len(history) - 1
            while i > 0 and history[i].t > m.t + tol:
                i -= 1
            slots.append(i)
        first = slots[0]
        record = history[first] if first < len(history) - 1 else self._newest()
        state, covariance = record.state, record.covariance
        j = 0
        for i in range(first, len(history)):
            if i > first:
                previous = history[i - 1]
                gyro, accel, period = previous.imu
                state, covariance = self._propagate(previous.state, previous.covariance, gyro, accel, period)
            while j < len(pending) and slots[j] == i:
                state, covariance = self._update(state, covariance, pending[j])
                j += 1
            history[i].state, history[i].covariance = state, covariance
        self._last_rate = self._last_gyro - state.gyro_bias
        return len(pending)

    def _update(self, s: NominalState, Pk: np.ndarray, m: Measurement):
        H, residual = self._innovation(s, m)
        if self._kernels is not None:
            nominal, Pn = self._kernels.run_update(_nominal_vector(s), Pk, H, residual, m.sigma)
            return _nominal_state(nominal), Pn
        Rm = np.diag(np.asarray(m.sigma, float) ** 2)
        S = H @ Pk @ H.T + Rm
        K = np.linalg.solve(S, H @ Pk).T
        dx = K @ residual
        IKH = np.eye(N_ERROR) - K @ H
        Pn = IKH @ Pk @ IKH.T + K @ Rm @ K.T  # Joseph form
        q = quat_multiply(s.quaternion, small_rotation(dx[TH]))
        new = NominalState(s.position + dx[P], s.velocity + dx[V], q / np.linalg.norm(q),
                           s.gyro_bias + dx[BG], s.accel_bias + dx[BA])
        G = np.eye(N_ERROR)
        G[TH, TH] = np.eye(3) - 0.5 * skew(dx[TH])  # reset of the local attitude error
        Pn = G @ Pn @ G.T
        return new, 0.5 * (Pn + Pn.T)

    @staticmethod
    def _innovation(s: NominalState, m: Measurement) -> tuple[np.ndarray, np.ndarray]:
        if m.kind == "pose":  # on Python floats: the array form's difference and rotation
            value, e = float_list(m.value), _nominal_vector(s).tolist()
            return _POSE_H, np.array([value[k] - e[k] for k in range(3)]
                                     + rotation_log_floats(quat_relative_floats(e[6:10], value[3:7])))
        if m.kind == "position":
            return _POSITION_H, m.value - s.position
        if m.kind == "height":
            return _HEIGHT_H, np.array([m.value[0] - s.position[2]])
        if m.kind == "yaw":
            H = np.zeros((1, N_ERROR))
            yaw, h = yaw_of(s.quaternion), 1e-6
            for axis in range(3):  # d yaw / d dtheta by central differences (the closed form is long)
                e = np.zeros(3)
                e[axis] = h
                up = yaw_of(quat_multiply(s.quaternion, small_rotation(e)))
                down = yaw_of(quat_multiply(s.quaternion, small_rotation(-e)))
                H[0, 6 + axis] = math.remainder(up - down, 2 * math.pi) / (2 * h)
            return H, np.array([math.remainder(m.value[0] - yaw, 2 * math.pi)])
        raise ValueError(f"measurement kind {m.kind!r} unknown to the estimator")
