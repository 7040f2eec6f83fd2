"""The flight loop's Python-float fast paths give the flights of the array forms, to the last bit (docs/flight-cost.md).

Each fast path does the element-wise arithmetic of its NumPy form on Python floats in the same order; a flight is
chaotic enough that any reordering shows in its last bits within a second. Here the array forms that stay in the
package (mixer, servo bank) are patched into a lab flight, and the estimator's float wrappers are checked against
their NumPy expressions (the code before them)."""

import math

import numpy as np
import pytest

from flexbee_opt.allocation.mixer import SoftMixer
from flexbee_opt.conditions.estimator import ErrorStateEkf, rotation_log
from flexbee_opt.conditions.latency import ServoBank
from flexbee_opt.conditions.presets import load_conditions
from flexbee_opt.conditions.runtime import FlightConditions
from flexbee_opt.conditions.sensors import AidingSensor, Imu, small_rotation
from flexbee_opt.params import FlexbeeParams
from flexbee_opt.rotations import quat_conjugate_np, quat_multiply_np, rotation_from_quat_np
from flexbee_opt.simulation import simulate

PARAMS = FlexbeeParams()


def _log_arrays(log):
    c = log.conditions_log
    return [log.state, log.commands, log.wrench, log.saturated, c.estimate, c.error, c.nees]


def test_a_lab_flight_through_the_array_forms_is_the_same_flight(monkeypatch):
    """circle, PID, lab, 2 s: the default fast paths against the mixer's and servo bank's array forms."""
    fast = simulate("circle", "pid", conditions="lab", seed=1, duration=2.0)
    monkeypatch.setattr(SoftMixer, "mix", lambda self, forces, previous_beta=None, lengths=None: self._mix_arrays(
        np.asarray(forces, dtype=float).reshape(4, 3), previous_beta, lengths))
    monkeypatch.setattr(ServoBank, "apply", lambda self, command: self._apply_arrays(np.array(command, dtype=float)))
    general = simulate("circle", "pid", conditions="lab", seed=1, duration=2.0)
    assert np.abs(fast.position - fast.position_ref).max() < 0.05  # it flew the circle
    for a, b in zip(_log_arrays(fast), _log_arrays(general)):
        assert np.array_equal(a, b)


@pytest.fixture
def lab():
    return load_conditions("lab")


def test_the_imu_and_pose_source_on_floats_draw_what_the_array_forms_drew(lab):
    rng = np.random.default_rng(8)
    floats, arrays = Imu(lab.imu, np.random.default_rng(3)), Imu(lab.imu, np.random.default_rng(3))
    for _ in range(20):
        rate, force = rng.normal(0, 1, 3), rng.normal(0, 1, 3) + [0.0, 0.0, 9.8]
        gyro, accel = floats.measure(rate.tolist(), force, 0.02)
        s, root, n = arrays.spec, math.sqrt(0.02), arrays._rng.standard_normal(12)  # the array form, as it was
        expected_gyro = rate + arrays.gyro_bias + s.gyro_noise_density / root * n[0:3]
        expected_accel = force + arrays.accel_bias + s.accel_noise_density / root * n[3:6]
        arrays.gyro_bias = arrays.gyro_bias + s.gyro_bias_random_walk * root * n[6:9]
        arrays.accel_bias = arrays.accel_bias + s.accel_bias_random_walk * root * n[9:12]
        assert gyro.tobytes() == expected_gyro.tobytes() and accel.tobytes() == expected_accel.tobytes()
        assert floats.gyro_bias.tobytes() == arrays.gyro_bias.tobytes()
    name, spec = next((n, sp) for n, sp in lab.aiding.items() if sp.kind == "pose")
    sensor, twin = AidingSensor(name, spec, np.random.default_rng(5)), np.random.default_rng(5)
    for k in range(10):
        t = k / spec.rate
        position, q = rng.normal(0, 1, 3), rng.normal(0, 1, 4)
        q /= np.linalg.norm(q)
        m = sensor.sample(t, position.tolist(), q.tolist(), 0.0)
        n = twin.standard_normal(6)
        noisy = quat_multiply_np(q, small_rotation(np.asarray(spec.angle_sigma) * n[3:6]))
        expected = np.concatenate([position + np.asarray(spec.position_sigma) * n[0:3], noisy / np.linalg.norm(noisy)])
        assert m is not None and m.value.tobytes() == expected.tobytes()


def test_the_estimators_float_wrappers_are_its_array_expressions(lab):
    """The estimate's error, the pose residual and the IMU's truth against the NumPy expressions they replace."""
    conditions = FlightConditions(lab, PARAMS, 0.02, seed=2)
    ekf = ErrorStateEkf(lab.estimator_settings(PARAMS.gravity), compiled=False)
    rng = np.random.default_rng(6)
    q = rng.normal(0, 1, 4)
    ekf.reset(0.0, rng.normal(0, 1, 3), rng.normal(0, 1, 3), q / np.linalg.norm(q))
    for _ in range(10):
        truth = [rng.normal(0, 1, 3), rng.normal(0, 1, 3), rng.normal(0, 1, 4), rng.normal(0, 1e-3, 3),
                 rng.normal(0, 1e-2, 3)]
        truth[2] /= np.linalg.norm(truth[2])
        s = ekf.state
        q_err = quat_multiply_np(quat_conjugate_np(s.quaternion), truth[2])
        expected = np.concatenate([truth[0] - s.position, truth[1] - s.velocity, rotation_log(q_err),
                                   truth[3] - s.gyro_bias, truth[4] - s.accel_bias])
        assert ekf.error(*truth).tobytes() == expected.tobytes()
        ekf.predict(rng.normal(0, 0.1, 3), rng.normal(0, 0.1, 3) + [0.0, 0.0, 9.8], 0.02)
        previous, x = rng.normal(0, 1, 13), rng.normal(0, 1, 13)
        previous[6:10] /= np.linalg.norm(previous[6:10])
        x[6:10] /= np.linalg.norm(x[6:10])
        rate, force = conditions._imu_truth(previous.tolist(), x.tolist(), 0.02)
        expected_rate = rotation_log(quat_multiply_np(quat_conjugate_np(previous[6:10]), x[6:10])) / 0.02
        R_mid = rotation_from_quat_np(quat_multiply_np(previous[6:10], small_rotation(0.5 * expected_rate * 0.02)))
        expected_force = R_mid.T @ ((x[3:6] - previous[3:6]) / 0.02 + np.array([0.0, 0.0, PARAMS.gravity]))
        assert np.array(rate).tobytes() == expected_rate.tobytes() and force.tobytes() == expected_force.tobytes()
