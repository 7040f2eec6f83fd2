"""Error-state EKF: consistency (NEES within the 95 % chi-square bounds) on a trajectory known in closed form,
with motion capture and with delayed GNSS + baro + magnetometer; ignoring the delay breaks consistency."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from flexbee_opt.conditions.estimator import ErrorStateEkf, EstimatorSettings, rotation
from flexbee_opt.conditions.sensors import AidingSensor, AidingSpec, Dropout, Imu, ImuSpec, small_rotation
from flexbee_opt.conditions.streams import stream
from flexbee_opt.rotations import quat_from_euler, quat_multiply_np

G = 9.8
IMU = ImuSpec(gyro_noise_density=1.5e-3, gyro_bias_random_walk=3.9e-5, gyro_bias_initial=2e-3,
              accel_noise_density=0.035, accel_bias_random_walk=6e-4, accel_bias_initial=0.05, rate=400.0)
MOCAP = AidingSpec("pose", rate=100.0, latency=0.006, position_sigma=(1e-4,) * 3, angle_sigma=(1e-3,) * 3,
                   dropouts=(Dropout(20.0, 21.0),))
GNSS = AidingSpec("position", rate=10.0, latency=0.11, position_sigma=(0.0085, 0.0085, 0.015))
BARO = AidingSpec("height", rate=50.0, latency=0.02, position_sigma=(0.0, 0.0, 0.1))
MAG = AidingSpec("yaw", rate=50.0, latency=0.01, angle_sigma=(0.0, 0.0, 0.016))


def truth(t):
    """Position, velocity, acceleration (world), Euler angles and body rate of a circle with a bobbing climb and
    a wobbling attitude, all in closed form."""
    W = 0.8
    p = np.array([math.cos(W * t), math.sin(W * t), 1.0 + 0.2 * math.sin(2 * W * t)])
    v = np.array([-W * math.sin(W * t), W * math.cos(W * t), 0.4 * W * math.cos(2 * W * t)])
    a = np.array([-W * W * math.cos(W * t), -W * W * math.sin(W * t), -0.8 * W * W * math.sin(2 * W * t)])
    roll, droll = 0.1 * math.sin(1.3 * t), 0.13 * math.cos(1.3 * t)
    pitch, dpitch = 0.1 * math.cos(0.9 * t), -0.09 * math.sin(0.9 * t)
    yaw, dyaw = 0.5 * math.sin(0.4 * t), 0.2 * math.cos(0.4 * t)
    rate = np.array([droll - dyaw * math.sin(pitch),  # ZYX Euler rates to body rate
                     dpitch * math.cos(roll) + dyaw * math.sin(roll) * math.cos(pitch),
                     -dpitch * math.sin(roll) + dyaw * math.cos(roll) * math.cos(pitch)])
    return p, v, a, quat_from_euler(roll, pitch, yaw), rate, yaw


def fly(sources, seed=0, duration=40.0, dt=0.02, delay_compensation=True):
    imu = Imu(IMU, stream(seed, "imu"))
    sensors = [AidingSensor(name, spec, stream(seed, name)) for name, spec in sources.items()]
    settings = EstimatorSettings(gyro_noise=IMU.gyro_noise_density, accel_noise=IMU.accel_noise_density,
                                 gyro_bias_noise=IMU.gyro_bias_random_walk, accel_bias_noise=IMU.accel_bias_random_walk,
                                 initial_gyro_bias=IMU.gyro_bias_initial, initial_accel_bias=IMU.accel_bias_initial,
                                 delay_compensation=delay_compensation)
    ekf = ErrorStateEkf(settings)
    rng = stream(seed, "initial estimate")
    p, v, _, q, _, _ = truth(0.0)
    sig = np.sqrt(np.diag(settings.initial_covariance()))
    ekf.reset(0.0, p + sig[0:3] * rng.standard_normal(3), v + sig[3:6] * rng.standard_normal(3),
              quat_multiply_np(q, small_rotation(sig[6:9] * rng.standard_normal(3))))
    waiting, nees, errors = [], [], []
    for k in range(int(round(duration / dt))):
        t = k * dt
        p, v, _, q, _, yaw = truth(t)
        nees.append(ekf.nees(p, v, q, imu.gyro_bias, imu.accel_bias))
        errors.append(ekf.error(p, v, q, imu.gyro_bias, imu.accel_bias))
        waiting += [m for s in sensors if (m := s.sample(t, p, q, yaw)) is not None]
        _, _, a, q_mid, rate_mid, _ = truth(t + dt / 2)  # the IMU's mean over the period
        gyro, accel = imu.measure(rate_mid, rotation(q_mid).T @ (a + [0, 0, G]), dt)
        ekf.predict(gyro, accel, dt)
        arrived = [m for m in waiting if m.arrival <= t + dt + 1e-9]
        waiting = [m for m in waiting if m.arrival > t + dt + 1e-9]
        ekf.fuse(arrived)
    return np.array(nees), np.array(errors)


def fraction_in_bounds(nees, dim=15):
    low, high = chi2.ppf([0.025, 0.975], dim)
    return float(np.mean((nees >= low) & (nees <= high)))


@pytest.mark.parametrize("sources", [{"mocap": MOCAP}, {"gnss": GNSS, "baro": BARO, "mag": MAG}],
                         ids=["mocap", "gnss_baro_mag"])
def test_nees_within_95_percent_chi_square_bounds(sources):
    nees, errors = fly(sources)
    assert fraction_in_bounds(nees) >= 0.90
    t = 0.02 * np.arange(len(nees))
    settled = (t > 5.0) & ((t < 20.0) | (t > 23.0))  # after convergence, away from the mocap occlusion
    rms = np.sqrt(np.mean(errors[settled] ** 2, axis=0))
    position_sigma = next(iter(sources.values())).position_sigma[0]
    assert np.all(rms[0:3] < 3 * position_sigma)  # the estimate is as good as its aiding, one step late


def test_ignoring_the_gnss_delay_is_inconsistent():
    nees, _ = fly({"gnss": GNSS, "baro": BARO, "mag": MAG}, duration=10.0, delay_compensation=False)
    assert fraction_in_bounds(nees) < 0.5
