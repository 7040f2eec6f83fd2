"""The compiled fixed-step plant and the compiled EKF kernels against the methods they replace.

The compiled plant runs the same RK4 steps as CasADi's ``rk`` integrator and the EKF kernels the same
formulas as the NumPy filter; only round-off may differ. Checked here: per period (pieces as lab cuts them)
to 1e-12, a whole lab flight to 1e-9 m, and the drawn arm as a parameter against the arm baked in.
"""

import dataclasses

import numpy as np
import pytest

from flexbee_opt import FlexbeeModel, Plant, native
from flexbee_opt.conditions.estimator import ErrorStateEkf, EstimatorSettings
from flexbee_opt.conditions.runtime import FlightConditions
from flexbee_opt.conditions.presets import load_conditions
from flexbee_opt.conditions.sensors import Measurement, small_rotation
from flexbee_opt.rotations import quat_multiply_np
from flexbee_opt.scenarios import load_scenario
from flexbee_opt.simulation import simulate

needs_compiler = pytest.mark.skipif(not native.available(), reason="no C compiler for the compiled kernels")


def _lab_model(params, arm_parameter=True):
    return FlexbeeModel(params, inputs="commands", thrust_lag=True, servo_dynamics=True, flight_conditions=True,
                        arm_parameter=arm_parameter)


def _moving_state(model, rng):
    x = model.hover_state(position=(0.3, -0.2, 1.0))
    x[3:6] = rng.normal(0, 0.5, 3)
    q = rng.normal(size=4)
    x[6:10] = q / np.linalg.norm(q)
    x[10:13] = rng.normal(0, 1.0, 3)
    x[model.state.thrust] = rng.uniform(2.0, 4.0, 4)
    x[model.state.ropes] += rng.normal(0, 2e-3, 12)
    return x


def _command(params, rng):
    return np.concatenate([rng.uniform(0, 0.6, 4), rng.uniform(-np.pi, np.pi, 4), rng.uniform(1.0, 5.0, 4)])


@needs_compiler
def test_compiled_rk4_is_casadi_rk_to_round_off_over_lab_pieces(params):
    rng = np.random.default_rng(4)
    model = _lab_model(params)
    p = model.default_parameters(mass=1.3, inertia=(0.011, 0.012, 0.02))
    p[model.conditions.wind_velocity] = (3.0, -1.0, 0.5)
    p[model.conditions.drag_quadratic], p[model.conditions.drag_linear] = 0.02, 0.3
    p[model.arm_index] = 0.1006
    compiled = Plant(model, p, method="rk4", rk4_max_step=0.005, compiled=True)
    reference = Plant(model, p, method="rk4", rk4_max_step=0.005, compiled=False)
    assert compiled.compiled and not reference.compiled
    for trial in range(20):
        x0 = _moving_state(model, rng)
        compiled.reset(x0)
        reference.reset(x0)
        # a lab period: 5 ms of the old command, a sliver to the next servo frame, the rest (1, 1 and 3 RK4 steps),
        # and a long piece that needs chained calls (0.1 s: 20 steps, more than one call holds)
        pieces = [(0.005, _command(params, rng)), (0.0013, _command(params, rng)), (0.0137, _command(params, rng))]
        if trial % 5 == 0:
            pieces.append((0.1, _command(params, rng)))
        x_compiled = compiled.advance(pieces)
        for duration, u in pieces:
            x_reference = reference.step(u, duration)
        scale = np.maximum(np.abs(x_reference), 1.0)
        assert np.max(np.abs(x_compiled - x_reference) / scale) < 1e-12
        history, expected = compiled.history, reference.history
        np.testing.assert_allclose(history.t, expected.t, rtol=0, atol=1e-15)
        np.testing.assert_allclose(history.x, expected.x, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(history.u, expected.u)
        assert abs(np.linalg.norm(x_compiled[6:10]) - 1.0) < 1e-15  # renormalised at each piece's end


@needs_compiler
def test_a_non_finite_compiled_step_keeps_the_state(params):
    model = _lab_model(params)
    plant = Plant(model, method="rk4", rk4_max_step=0.005, compiled=True)
    x0 = plant.x.copy()
    p = plant.p.copy()
    p[model.parameters.mass] = 1e-300  # any force gives an infinite acceleration
    plant.set_parameters(p)
    with pytest.raises(FloatingPointError):
        plant.advance([(0.005, model.hover_input()), (0.015, model.hover_input())])
    np.testing.assert_array_equal(plant.x, x0)
    assert plant.t == 0.0 and len(plant.history.t) == 1


def test_the_arm_as_a_parameter_is_the_arm_baked_in(params):
    drawn = dataclasses.replace(params, arm_length=0.1013)
    baked, symbolic = _lab_model(drawn, arm_parameter=False), _lab_model(drawn)
    assert symbolic.np == baked.np + 1 and symbolic.default_parameters()[symbolic.arm_index] == 0.1013
    rng = np.random.default_rng(1)
    for _ in range(20):
        x, u = _moving_state(baked, rng), _command(params, rng)
        p = baked.default_parameters(mass=1.25)
        p[baked.conditions.com_offset] = rng.normal(0, 3e-3, 3)
        p_symbolic = np.append(p, 0.1013)
        np.testing.assert_array_equal(np.array(symbolic.f(x, u, p_symbolic)), np.array(baked.f(x, u, p)))
        np.testing.assert_array_equal(np.array(symbolic.wrench(x, u)), np.array(baked.wrench(x, u)))
    # another arm in p moves the moments, not the forces (the nozzles' forces do not depend on where they sit)
    x, u = _moving_state(baked, rng), _command(params, rng)
    p = symbolic.default_parameters()
    other = p.copy()
    other[symbolic.arm_index] = 0.11
    rates, other_rates = np.array(symbolic.f(x, u, p)).ravel(), np.array(symbolic.f(x, u, other)).ravel()
    np.testing.assert_array_equal(rates[3:6], other_rates[3:6])
    assert np.max(np.abs(rates[10:13] - other_rates[10:13])) > 1e-3


def test_every_lab_seed_flies_one_plant_expression(params):
    """The drawn vehicle is all in p: the plant model's expression (hence its compiled library) is the same for
    every seed, while the arms drawn differ."""
    scenario = load_scenario("circle")
    settings = load_conditions("lab", {})
    arms, sources = [], set()
    for seed in range(3):
        flight = FlightConditions(settings, params, scenario.control_period, seed)
        model = flight.plant_model(scenario)
        arms.append(flight.plant_parameters(scenario, model)[model.arm_index])
        sources.add(model.f.serialize())
    assert len(sources) == 1
    assert len(set(arms)) == 3 and all(abs(a - params.arm_length) < 3 * 0.005 * params.arm_length for a in arms)


@needs_compiler
def test_lab_flight_compiled_and_uncompiled_agree(params):
    """The compiled plant and EKF against CasADi's rk and the NumPy filter: the same flight to 1e-9 m."""
    flights = {compiled: simulate("circle", "pid", conditions="lab", seed=2, duration=4.0, compiled=compiled)
               for compiled in (True, False)}
    fast, reference = flights[True], flights[False]
    assert np.max(np.abs(fast.state[:, 0:3] - reference.state[:, 0:3])) < 1e-9
    assert np.max(np.abs(fast.conditions_log.estimate - reference.conditions_log.estimate)) < 1e-9
    np.testing.assert_allclose(fast.conditions_log.nees, reference.conditions_log.nees, rtol=1e-6)
    np.testing.assert_allclose(fast.commands, reference.commands, rtol=0, atol=1e-8)


def _filter_settings():
    return EstimatorSettings(gyro_noise=1.5e-3, accel_noise=3.5e-2, gyro_bias_noise=3.9e-5, accel_bias_noise=6e-4)


@needs_compiler
def test_ekf_kernels_follow_the_numpy_filter(params):
    """Predictions and every kind of update, delayed ones included, through both filters side by side."""
    rng = np.random.default_rng(8)
    filters = [ErrorStateEkf(_filter_settings(), compiled=True), ErrorStateEkf(_filter_settings(), compiled=False)]
    assert filters[0].compiled and not filters[1].compiled
    q0 = small_rotation([0.1, -0.05, 0.3])
    for ekf in filters:
        ekf.reset(0.0, [0.1, 0.2, 1.0], [0.0, 0.1, 0.0], q0, gyro_bias=(1e-3, 0, 0))
    truth_q = q0
    sigmas = {"pose": np.array([1e-4] * 3 + [1e-3] * 3), "position": np.array([8e-3, 8e-3, 1.2e-2]),
              "height": np.array([0.1]), "yaw": np.array([0.03])}
    for k in range(200):
        gyro, accel = rng.normal(0, 0.3, 3), np.array([0, 0, 9.8]) + rng.normal(0, 0.5, 3)
        truth_q = quat_multiply_np(truth_q, small_rotation(gyro * 0.02))
        for ekf in filters:
            ekf.predict(gyro, accel, 0.02)
        t = filters[0].t
        kind = ("pose", "position", "height", "yaw")[k % 4]
        valid = t - 0.02 * (k % 3)  # now, or one or two records back (delayed)
        value = {"pose": np.concatenate([rng.normal(0, 0.1, 3), truth_q]), "position": rng.normal(0, 0.1, 3),
                 "height": rng.normal(1.0, 0.1, 1), "yaw": np.array([rng.uniform(-3, 3)])}[kind]
        measurement = Measurement("test", kind, valid, t, value, sigmas[kind])
        for ekf in filters:
            ekf.fuse([measurement])
        fast, reference = filters
        np.testing.assert_allclose(fast.estimate_vector(), reference.estimate_vector(), rtol=0, atol=1e-11)
        np.testing.assert_allclose(fast.covariance, reference.covariance, rtol=1e-9, atol=1e-18)


def test_an_unusable_cache_falls_back_to_the_reference_plant_unless_compiled_is_required(params, tmp_path, monkeypatch,
                                                                                          caplog):
    """compiled=None never fails a flight for want of kernels: a cache others may write is refused (its libraries
    cannot be trusted), the plant runs CasADi's rk with a warning; compiled=True raises the refusal."""
    from flexbee_opt.control.compiled import UnsafeCache

    unsafe = tmp_path / "cache"
    unsafe.mkdir()
    unsafe.chmod(0o777)
    monkeypatch.setenv("FLEXBEE_OPT_CACHE", str(unsafe))
    monkeypatch.setattr(native, "_LIBRARIES", {})  # nothing built in this process yet
    model = _lab_model(params)
    with caplog.at_level("WARNING", logger="flexbee_opt.native"):
        plant = Plant(model, method="rk4", rk4_max_step=0.005)
    assert not plant.compiled and "uncompiled reference" in caplog.text
    reference = Plant(model, method="rk4", rk4_max_step=0.005, compiled=False)
    u = model.hover_input()
    np.testing.assert_array_equal(plant.advance([(0.005, u), (0.015, u)]), reference.advance([(0.005, u), (0.015, u)]))
    with pytest.raises(UnsafeCache):
        Plant(model, method="rk4", rk4_max_step=0.005, compiled=True)
