"""Sensor models: an IMU (Allan-variance parameters) and pose sources (motion capture, RTK GNSS, barometer,
magnetometer), each at its own rate and latency, with scheduled dropouts. Numbers: docs/conditions.md.

The closed loop knows the true state on the control grid only, so a sensor faster than the control loop
delivers one sample per control period: for the IMU that sample is the mean over the period (a delta-angle /
delta-velocity IMU, as PX4's EKF2 down-samples to its 10 ms prediction), whose white-noise sigma is
N / sqrt(period) whatever the raw rate; a slower sensor samples on the first control step at or after each of
its own sample instants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..fast_dataclass import fast_frozen_init
from ..floats import float_list
from ..rotations import quat_multiply_floats

MEASUREMENT_KINDS = ("pose", "position", "height", "yaw")


def _positive(where: str, value: float) -> float:
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{where} must be a positive finite number, got {value!r}")
    return float(value)


def _non_negative(where: str, value: float) -> float:
    if not (np.isfinite(value) and value >= 0):
        raise ValueError(f"{where} must be a non-negative finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class ImuSpec:
    """Allan-variance parameters of a 3-axis gyro and accelerometer.

    ``gyro_noise_density`` [rad/s/sqrt(Hz)] (the angle random walk N: Allan deviation N / sqrt(tau)),
    ``gyro_bias_random_walk`` [rad/s^2/sqrt(Hz)] (K: Allan deviation K sqrt(tau / 3)),
    ``gyro_bias_initial`` [rad/s] (sigma of the turn-on bias), likewise ``accel_*`` [m/s^2/sqrt(Hz)],
    [m/s^3/sqrt(Hz)], [m/s^2]; ``rate`` [Hz]: the raw output rate.
    """

    gyro_noise_density: float
    gyro_bias_random_walk: float
    gyro_bias_initial: float
    accel_noise_density: float
    accel_bias_random_walk: float
    accel_bias_initial: float
    rate: float

    def __post_init__(self):
        _positive("[sensors.imu] rate", self.rate)
        for name in ("gyro_noise_density", "gyro_bias_random_walk", "gyro_bias_initial", "accel_noise_density",
                     "accel_bias_random_walk", "accel_bias_initial"):
            _non_negative(f"[sensors.imu] {name}", getattr(self, name))


class Imu:
    """Gyro and accelerometer with white noise and bias random walks; ``rng``: this IMU's own stream."""

    def __init__(self, spec: ImuSpec, rng: np.random.Generator):
        self.spec, self._rng = spec, rng
        self.gyro_bias = spec.gyro_bias_initial * rng.standard_normal(3)
        self.accel_bias = spec.accel_bias_initial * rng.standard_normal(3)

    def measure(self, angular_rate, specific_force, period: float) -> tuple[np.ndarray, np.ndarray]:
        """(gyro [rad/s], accel [m/s^2]) averaged over ``period`` [s] given the true mean body rate and specific
        force over it; then the biases walk on by one period."""
        s, rng = self.spec, self._rng
        root = math.sqrt(period)
        # one draw of 12: the same numbers as four draws of 3 in this order (a Generator fills sequentially)
        n = rng.standard_normal(12).tolist()
        # on Python floats: the array form's element-wise operations, in its order, without a NumPy call each
        rate, force = float_list(angular_rate), float_list(specific_force)
        gyro_bias, accel_bias = float_list(self.gyro_bias), float_list(self.accel_bias)
        gyro_noise, accel_noise = s.gyro_noise_density / root, s.accel_noise_density / root
        gyro_walk, accel_walk = s.gyro_bias_random_walk * root, s.accel_bias_random_walk * root
        out = np.array([(rate[k] + gyro_bias[k]) + gyro_noise * n[k] for k in range(3)]
                       + [(force[k] + accel_bias[k]) + accel_noise * n[3 + k] for k in range(3)]
                       + [gyro_bias[k] + gyro_walk * n[6 + k] for k in range(3)]
                       + [accel_bias[k] + accel_walk * n[9 + k] for k in range(3)])  # one array, four views of it
        self.gyro_bias, self.accel_bias = out[6:9], out[9:12]
        return out[0:3], out[3:6]

    def raw(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) gyro and accel samples of a still IMU (zero rate and specific force) at its raw rate: the model
        of :meth:`measure`, drawn in blocks (for Allan deviation and spectra)."""
        s, rng, dt = self.spec, self._rng, 1.0 / self.spec.rate
        out = []
        for density, walk, bias in ((s.gyro_noise_density, s.gyro_bias_random_walk, self.gyro_bias),
                                    (s.accel_noise_density, s.accel_bias_random_walk, self.accel_bias)):
            steps = walk * math.sqrt(dt) * rng.standard_normal((n, 3))
            biases = bias + np.vstack([np.zeros(3), np.cumsum(steps, axis=0)[:-1]])
            out.append(biases + density / math.sqrt(dt) * rng.standard_normal((n, 3)))
            if density is s.gyro_noise_density:
                self.gyro_bias = biases[-1] + steps[-1]
            else:
                self.accel_bias = biases[-1] + steps[-1]
        return out[0], out[1]


@dataclass(frozen=True)
class Dropout:
    """No samples from ``start`` to ``end`` [s] (an occlusion, an outage)."""

    start: float
    end: float

    def __post_init__(self):
        if not (np.isfinite(self.start) and np.isfinite(self.end) and self.end > self.start):
            raise ValueError(f"dropout needs finite start < end [s], got {self.start!r}..{self.end!r}")

    def covers(self, t: float) -> bool:
        return self.start <= t < self.end


@dataclass(frozen=True)
class AidingSpec:
    """A pose source: ``kind`` ``pose`` (position and attitude: motion capture), ``position`` (GNSS),
    ``height`` (barometer: world z) or ``yaw`` (magnetometer heading); ``rate`` [Hz]; ``latency`` [s] from the
    time of validity to the time the estimator has it; ``position_sigma`` [m] per world axis (x, y, z; for
    ``height`` only z is read); ``angle_sigma`` [rad] per body axis (``pose``; for ``yaw`` the heading sigma
    is angle_sigma[2]); ``dropouts``."""

    kind: str
    rate: float
    latency: float
    position_sigma: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angle_sigma: tuple[float, float, float] = (0.0, 0.0, 0.0)
    dropouts: tuple[Dropout, ...] = field(default_factory=tuple)

    def __post_init__(self):
        if self.kind not in MEASUREMENT_KINDS:
            raise ValueError(f"sensor kind must be one of {MEASUREMENT_KINDS}, got {self.kind!r}")
        _positive(f"[sensors] {self.kind} rate", self.rate)
        _non_negative(f"[sensors] {self.kind} latency", self.latency)
        for name in ("position_sigma", "angle_sigma"):
            values = getattr(self, name)
            if len(values) != 3:
                raise ValueError(f"[sensors] {self.kind} {name} must have 3 entries, got {values!r}")
            for v in values:
                _non_negative(f"[sensors] {self.kind} {name}", v)
        used = {"pose": self.position_sigma + self.angle_sigma, "position": self.position_sigma,
                "height": self.position_sigma[2:], "yaw": self.angle_sigma[2:]}[self.kind]
        if min(used) <= 0:
            raise ValueError(f"[sensors] {self.kind}: the sigmas it measures must be > 0 (the estimator divides by them)")


@fast_frozen_init  # built every control period (fast_dataclass.py)
@dataclass(frozen=True)
class Measurement:
    """One aiding sample: valid at ``t``, usable from ``arrival`` on; ``value`` and its 1-sigma ``sigma``.

    ``pose``: value = position (3) + quaternion (4), sigma = position (3) + body angle (3);
    ``position``: 3 / 3; ``height``: z / sigma_z; ``yaw``: heading [rad] / sigma.
    """

    source: str
    kind: str
    t: float
    arrival: float
    value: np.ndarray
    sigma: np.ndarray


def small_rotation(angles) -> np.ndarray:
    """The unit quaternion of the rotation vector ``angles`` [rad]."""
    return np.array(small_rotation_floats(*np.asarray(angles, dtype=float).reshape(3).tolist()))


def small_rotation_floats(x: float, y: float, z: float) -> list:
    """:func:`small_rotation` of a rotation vector given as 3 Python floats, as a list (called per IMU sample)."""
    angle = math.sqrt(x * x + y * y + z * z)
    scale = 0.5 if angle < 1e-12 else math.sin(angle / 2) / angle
    return [1.0 if angle < 1e-12 else math.cos(angle / 2), scale * x, scale * y, scale * z]


class AidingSensor:
    """Samples one :class:`AidingSpec` on the control grid; ``rng``: this sensor's own stream."""

    def __init__(self, name: str, spec: AidingSpec, rng: np.random.Generator):
        self.name, self.spec, self._rng = name, spec, rng
        self._next_sample = 0.0
        self._sigma_lists = (np.asarray(spec.position_sigma).tolist(), np.asarray(spec.angle_sigma).tolist())
        # each kind's sigma array as sample() hands it out (a copy per measurement), built once
        self._sigma = {"pose": np.concatenate([spec.position_sigma, spec.angle_sigma]),
                       "position": np.asarray(spec.position_sigma, float), "height": np.array([spec.position_sigma[2]]),
                       "yaw": np.array([spec.angle_sigma[2]])}[spec.kind]

    def sample(self, t: float, position, quaternion, yaw: float) -> Measurement | None:
        """A measurement of the true state at ``t`` when one falls due and no dropout covers ``t``, else None.

        Noise is drawn for every due sample, dropped or not, so a dropout does not shift later noise.
        """
        if t + 1e-9 < self._next_sample:
            return None
        period = 1.0 / self.spec.rate
        while self._next_sample <= t + 1e-9:
            self._next_sample += period
        s, rng = self.spec, self._rng
        n = rng.standard_normal(6).tolist()  # the same numbers as two draws of 3
        if s.dropouts and any(d.covers(t) for d in s.dropouts):
            return None
        # on Python floats: the array form's element-wise operations, in its order (sigma times noise, then sums)
        sigma_p, sigma_a = self._sigma_lists
        noise_p = [sigma_p[k] * n[k] for k in range(3)]
        noise_a = [sigma_a[k] * n[3 + k] for k in range(3)]
        if s.kind == "pose":
            q = np.array(quat_multiply_floats(float_list(quaternion), small_rotation_floats(*noise_a)))
            norm = math.sqrt(q.dot(q))  # np.linalg.norm: sqrt of BLAS's dot
            p = float_list(position)
            value = np.array([p[k] + noise_p[k] for k in range(3)] + [v / norm for v in q.tolist()])
        elif s.kind == "position":
            p = float_list(position)
            value = np.array([p[k] + noise_p[k] for k in range(3)])
        elif s.kind == "height":
            value = np.array([position[2] + noise_p[2]])
        else:
            value = np.array([math.remainder(yaw + noise_a[2], 2 * math.pi)])
        return Measurement(self.name, s.kind, t, t + s.latency, value, self._sigma.copy())
