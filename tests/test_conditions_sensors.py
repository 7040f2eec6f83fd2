"""Sensors: Allan deviation of the IMU against its configured parameters; pose sources' rates, noise, dropouts."""

import math

import allantools
import numpy as np
import pytest

from flexbee_opt.conditions.sensors import AidingSensor, AidingSpec, Dropout, Imu, ImuSpec
from flexbee_opt.conditions.streams import stream
from flexbee_opt.rotations import quat_multiply_np

SPEC = ImuSpec(gyro_noise_density=1.5e-3, gyro_bias_random_walk=3.9e-5, gyro_bias_initial=0.0,
               accel_noise_density=0.035, accel_bias_random_walk=6e-4, accel_bias_initial=0.0, rate=200.0)


def test_allan_deviation_at_one_second_is_the_angle_random_walk():
    gyro, accel = Imu(SPEC, stream(0, "imu")).raw(int(1200 * SPEC.rate))  # 20 minutes at 200 Hz
    for data, density, walk in ((gyro, SPEC.gyro_noise_density, SPEC.gyro_bias_random_walk),
                                (accel, SPEC.accel_noise_density, SPEC.accel_bias_random_walk)):
        for axis in range(3):
            taus, adev, _, _ = allantools.oadev(data[:, axis], rate=SPEC.rate, data_type="freq", taus=[1.0, 100.0])
            assert adev[0] == pytest.approx(density, rel=0.10)
            # at long tau the bias random walk shows: sqrt(N^2 / tau + K^2 tau / 3) (loose: few samples of tau)
            expected = math.sqrt(density ** 2 / 100.0 + walk ** 2 * 100.0 / 3)
            assert adev[1] == pytest.approx(expected, rel=0.5)


def test_imu_measure_adds_noise_of_sigma_n_over_root_period():
    imu = Imu(SPEC, stream(1, "imu"))
    period = 0.02
    samples = np.array([imu.measure([0.1, 0.0, 0.0], [0.0, 0.0, 9.8], period)[0] for _ in range(20000)])
    assert np.mean(samples[:, 0]) == pytest.approx(0.1, abs=1e-3)
    assert np.std(samples[:, 1]) == pytest.approx(SPEC.gyro_noise_density / math.sqrt(period), rel=0.05)


def test_streams_are_independent_of_draw_order_and_of_other_sources():
    a = Imu(SPEC, stream(7, "imu")).raw(10)[0]
    mocap = AidingSensor("mocap", AidingSpec("pose", 100.0, 0.0, (1e-4,) * 3, (1e-3,) * 3), stream(7, "mocap"))
    mocap.sample(0.0, np.zeros(3), np.array([1.0, 0, 0, 0]), 0.0)
    b = Imu(SPEC, stream(7, "imu")).raw(10)[0]
    assert np.array_equal(a, b)
    assert not np.array_equal(a, Imu(SPEC, stream(8, "imu")).raw(10)[0])


def test_gnss_rate_latency_noise_and_outage():
    spec = AidingSpec("position", rate=10.0, latency=0.11, position_sigma=(0.0085, 0.0085, 0.015),
                      dropouts=(Dropout(2.0, 3.0),))
    gnss = AidingSensor("gnss", spec, stream(0, "gnss"))
    dt = 0.02
    samples = [m for k in range(1000) if (m := gnss.sample(k * dt, np.array([1.0, 2.0, 3.0]), None, 0.0))]
    times = np.array([m.t for m in samples])
    assert np.allclose(np.diff(times)[np.diff(times) < 0.5], 0.1, atol=1e-9)  # 10 Hz on the 50 Hz grid
    assert not np.any((times >= 2.0) & (times < 3.0)) and len(samples) == 200 - 10
    assert all(m.arrival == pytest.approx(m.t + 0.11) for m in samples)
    errors = np.array([m.value for m in samples]) - [1.0, 2.0, 3.0]
    assert np.std(errors, axis=0) == pytest.approx([0.0085, 0.0085, 0.015], rel=0.15)


def test_mocap_attitude_noise_is_a_small_body_rotation_of_the_configured_sigma():
    spec = AidingSpec("pose", rate=100.0, latency=0.006, position_sigma=(1e-4,) * 3, angle_sigma=(2e-3, 2e-3, 2e-3))
    mocap = AidingSensor("mocap", spec, stream(0, "mocap"))
    q_true = np.array([math.cos(0.3), 0.0, 0.0, math.sin(0.3)])
    angles = []
    for k in range(3000):
        m = mocap.sample(k * 0.01, np.zeros(3), q_true, 0.6)
        dq = np.array([q_true[0], *-q_true[1:]])
        e = quat_multiply_np(dq, m.value[3:7])
        angles.append(2 * e[1:4] * np.sign(e[0]))
    assert np.std(angles, axis=0) == pytest.approx([2e-3] * 3, rel=0.08)


def test_bad_sensor_fields_are_named():
    with pytest.raises(ValueError, match="rate"):
        AidingSpec("pose", rate=0.0, latency=0.0, position_sigma=(1e-4,) * 3, angle_sigma=(1e-3,) * 3)
    with pytest.raises(ValueError, match="gyro_noise_density"):
        ImuSpec(-1.0, 0, 0, 0, 0, 0, 100.0)
    with pytest.raises(ValueError, match="kind"):
        AidingSpec("lidar", rate=1.0, latency=0.0)
