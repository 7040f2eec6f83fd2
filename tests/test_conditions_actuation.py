"""Command delay, servo PWM frames, quantisation and deadband; parameter draws from TOML spreads."""

import math

import numpy as np
import pytest

from flexbee_opt.conditions.latency import ActuatorPipeline, LatencySettings, ServoBank
from flexbee_opt.conditions.streams import stream
from flexbee_opt.conditions.uncertainty import Spread, draw_vehicle
from flexbee_opt.params import FlexbeeParams

PARAMS = FlexbeeParams()
HOVER = np.concatenate([np.zeros(8), np.full(4, 2.94)])


def _command(alpha, beta, thrust):
    return np.concatenate([np.full(4, alpha), np.full(4, beta), np.full(4, thrust)])


def test_ideal_pipeline_passes_the_command_through_unchanged():
    pipe = ActuatorPipeline(LatencySettings(), PARAMS, HOVER)
    u = _command(0.2, 0.3, 3.1)
    assert pipe.segments(0.0, 0.02, u) == [(0.02, pytest.approx(u, abs=0))]
    assert np.array_equal(pipe.segments(0.02, 0.02, u)[0][1], u)


def test_a_fractional_delay_splits_the_period_and_holds_the_previous_command():
    pipe = ActuatorPipeline(LatencySettings(compute_delay=0.005), PARAMS, HOVER)
    first, second = _command(0.1, 0.0, 3.0), _command(0.2, 0.0, 3.2)
    pieces = pipe.segments(0.0, 0.02, first)
    assert [d for d, _ in pieces] == pytest.approx([0.005, 0.015])
    assert np.array_equal(pieces[0][1], HOVER) and np.array_equal(pieces[1][1], first)
    pieces = pipe.segments(0.02, 0.02, second)
    assert np.array_equal(pieces[0][1], first) and np.array_equal(pieces[1][1], second)
    assert sum(d for d, _ in pieces) == pytest.approx(0.02)


def test_delay_of_two_periods_shifts_the_commands_by_two_steps():
    pipe = ActuatorPipeline(LatencySettings(compute_delay=0.04), PARAMS, HOVER)
    commands = [_command(0.01 * k, 0.0, 3.0) for k in range(6)]
    applied = [pipe.segments(0.02 * k, 0.02, commands[k]) for k in range(6)]
    assert all(len(p) == 1 for p in applied)
    assert np.array_equal(applied[1][0][1], HOVER) and np.array_equal(applied[5][0][1], commands[3])


def test_servos_take_a_new_shape_only_at_pwm_frames_but_the_fans_at_once():
    pipe = ActuatorPipeline(LatencySettings(servo_pwm_rate=50.0), PARAMS, HOVER)
    pipe.segments(0.0, 0.02, HOVER)
    pieces = pipe.segments(0.02, 0.01, _command(0.3, 0.0, 3.5))  # frame at 0.02: latched at once
    assert pieces[0][1][0] == 0.3
    pieces = pipe.segments(0.03, 0.01, _command(0.1, 0.0, 3.6))  # no frame in [0.03, 0.04)
    assert pieces[0][1][0] == 0.3 and pieces[0][1][8] == 3.6


def test_quantisation_and_deadband_in_servo_angles():
    step = math.radians(0.12)  # 1 us of a 1000 us, 120 deg servo
    bank = ServoBank(LatencySettings(servo_resolution=step), PARAMS)
    held = bank.apply(_command(0.2, 0.7, 3.0))
    # the tilt error is at most half a step per servo, mapped back to tilt by reel_radius / rope_radius
    bound = 0.5 * step * PARAMS.reel_radius / PARAMS.rope_radius * math.sqrt(2)
    tilt = lambda a, b: a * np.array([math.cos(b), math.sin(b)])
    assert 0 < np.linalg.norm(tilt(held[0], held[4]) - tilt(0.2, 0.7)) <= bound
    band = ServoBank(LatencySettings(servo_deadband=math.radians(1.0)), PARAMS)
    first = band.apply(_command(0.2, 0.7, 3.0))
    small_change = band.apply(_command(0.2 + 1e-3, 0.7, 3.0))
    assert np.array_equal(first[0:8], small_change[0:8])  # within the band: the servos stay
    assert band.apply(_command(0.3, 0.7, 3.0))[0] == pytest.approx(0.3, abs=1e-12)


def _servo_bank_nozzle_by_nozzle(settings, params, commands):
    """The servo bank written one nozzle at a time (its earlier form): the reference for the vectorised one."""
    from flexbee_opt.conditions.latency import ROPE_AZIMUTHS

    directions = [np.stack([np.cos(g + ROPE_AZIMUTHS), np.sin(g + ROPE_AZIMUTHS)], axis=1)
                  for g in params.mount_offsets]
    scale, held, out = params.rope_radius / params.reel_radius, [None] * 4, []
    for command in commands:
        u = np.array(command, dtype=float)
        for i in range(4):
            tilt = u[i] * np.array([math.cos(u[4 + i] + math.pi), math.sin(u[4 + i] + math.pi)])
            angles = scale * (directions[i] @ tilt)
            if settings.servo_resolution > 0:
                angles = np.round(angles / settings.servo_resolution) * settings.servo_resolution
            if held[i] is not None and settings.servo_deadband > 0:
                angles = np.where(np.abs(angles - held[i]) <= settings.servo_deadband, held[i], angles)
            held[i] = angles
            tilt = np.linalg.pinv(directions[i]) @ (angles / scale)
            u[i] = float(np.hypot(*tilt))
            if u[i] > 1e-12:
                u[4 + i] = math.atan2(tilt[1], tilt[0]) - math.pi
        out.append(u)
    return out


@pytest.mark.parametrize("settings", [LatencySettings(), LatencySettings(servo_resolution=math.radians(0.12)),
                                      LatencySettings(servo_resolution=math.radians(0.12),
                                                      servo_deadband=math.radians(0.5))])
def test_the_vectorised_servo_bank_is_the_nozzle_by_nozzle_one(settings):
    rng = np.random.default_rng(3)
    commands = [np.concatenate([rng.uniform(0, 0.6, 4), rng.uniform(-math.pi, math.pi, 4), rng.uniform(2, 4, 4)])
                for _ in range(40)]
    commands += [commands[-1] + np.concatenate([np.full(8, 1e-4), np.zeros(4)])]  # a small change: deadband holds
    commands += [np.concatenate([np.zeros(4), np.full(4, 0.3), np.full(4, 3.0)])]  # straight nozzles keep beta
    bank = ServoBank(settings, PARAMS)
    for fast, slow in zip([bank.apply(c) for c in commands], _servo_bank_nozzle_by_nozzle(settings, PARAMS, commands)):
        np.testing.assert_allclose(fast, slow, atol=1e-12)


def test_fan_gains_scale_the_thrust():
    pipe = ActuatorPipeline(LatencySettings(), PARAMS, HOVER, thrust_gains=(1.0, 0.6, 1.0, 1.0))
    u = pipe.segments(0.0, 0.02, _command(0.0, 0.0, 3.0))[0][1]
    assert u[8:12] == pytest.approx([3.0, 1.8, 3.0, 3.0])


def test_parameter_draws_follow_their_spreads_and_the_seed():
    spreads = {"mass": Spread.from_table("mass", {"relative_sigma": 0.02}),
               "com_offset": Spread.from_table("com_offset", {"sigma": [0.003, 0.003, 0.002]}),
               "nozzle_thrust": Spread.from_table("nozzle_thrust", {"relative_half_width": 0.05})}
    draws = [draw_vehicle(spreads, PARAMS, stream(seed, "vehicle")) for seed in range(2000)]
    masses = np.array([d.mass for d in draws])
    assert np.mean(masses) == pytest.approx(PARAMS.mass, rel=2e-3)
    assert np.std(masses) == pytest.approx(0.02 * PARAMS.mass, rel=0.08)
    assert np.all(np.abs(masses / PARAMS.mass - 1) <= 0.06 + 1e-12)  # truncated at 3 sigma
    gains = np.array([d.thrust_gains for d in draws])
    assert gains.min() >= 0.95 and gains.max() <= 1.05 and np.std(gains) == pytest.approx(0.05 / math.sqrt(3), rel=0.05)
    assert np.std([d.com_offset for d in draws], axis=0) == pytest.approx([0.003, 0.003, 0.002], rel=0.08)
    assert all(d.params.arm_length == PARAMS.arm_length for d in draws[:5])  # no spread: nominal
    again = draw_vehicle(spreads, PARAMS, stream(0, "vehicle"))
    assert again.mass == draws[0].mass and np.array_equal(again.com_offset, draws[0].com_offset)
    # adding a spread for one quantity leaves the others' draws alone
    more = dict(spreads, inertia=Spread.from_table("inertia", {"relative_sigma": 0.05}))
    assert draw_vehicle(more, PARAMS, stream(0, "vehicle")).mass == draws[0].mass


def test_bad_spreads_are_named():
    with pytest.raises(ValueError, match="unknown quantity 'massa'"):
        Spread.from_table("massa", {"relative_sigma": 0.1})
    with pytest.raises(ValueError, match="com_offset is absolute"):
        Spread.from_table("com_offset", {"relative_sigma": 0.1})
    with pytest.raises(ValueError, match="non-positive mass"):
        Spread.from_table("mass", {"relative_sigma": 0.5})


def test_measured_solve_time_is_an_opt_in_delay():
    pipe = ActuatorPipeline(LatencySettings(measured_solve_time=True), PARAMS, HOVER)
    pieces = pipe.segments(0.0, 0.02, _command(0.1, 0.0, 3.0), solve_time=0.012)
    assert [d for d, _ in pieces] == pytest.approx([0.012, 0.008])
    fixed = ActuatorPipeline(LatencySettings(compute_delay=0.0), PARAMS, HOVER)
    assert len(fixed.segments(0.0, 0.02, _command(0.1, 0.0, 3.0), solve_time=0.012)) == 1  # ignored when off


def test_a_fan_fault_takes_effect_at_its_time_on_its_nozzle():
    from flexbee_opt.conditions.latency import FanFault

    pipe = ActuatorPipeline(LatencySettings(), PARAMS, HOVER, thrust_gains=(1.0, 1.02, 1.0, 1.0),
                            fan_faults=(FanFault(t=0.03, nozzle=2, gain=0.6),))
    assert pipe.segments(0.0, 0.02, _command(0.0, 0.0, 3.0))[0][1][9] == pytest.approx(3.06)
    pieces = pipe.segments(0.02, 0.02, _command(0.0, 0.0, 3.0))
    assert [d for d, _ in pieces] == pytest.approx([0.01, 0.01])
    assert pieces[1][1][8:12] == pytest.approx([3.0, 3.0 * 1.02 * 0.6, 3.0, 3.0])


@pytest.mark.parametrize("settings", [LatencySettings(), LatencySettings(servo_resolution=math.radians(0.12)),
                                      LatencySettings(servo_deadband=math.radians(0.5)),
                                      LatencySettings(servo_resolution=math.radians(0.12),
                                                      servo_deadband=math.radians(0.5))])
def test_the_servo_banks_float_path_is_its_array_path_bit_for_bit(settings):
    """apply() on Python floats (finite commands) against the NumPy form, held angles carried along: equal to the
    last bit, zeros' signs included (tiny tilts round to -0.0 or 0.0, which decides atan2's branch)."""
    rng = np.random.default_rng(11)
    commands = [np.concatenate([rng.uniform(0, 0.6, 4), rng.uniform(-math.pi, math.pi, 4), rng.uniform(2, 4, 4)])
                for _ in range(60)]
    commands += [commands[-1] + np.concatenate([np.full(8, 1e-4), np.zeros(4)])]  # within the deadband
    commands += [np.concatenate([np.full(4, 1e-9), [0.1, -3.0, 2.0, -0.5], np.full(4, 3.0)]),  # rounds to +-0
                 np.concatenate([np.zeros(4), np.full(4, 0.3), np.full(4, 3.0)]),  # straight: beta kept
                 np.concatenate([[0.2, 0.0, -0.0, 0.4], [-0.0, math.pi, -math.pi, 0.0], np.full(4, 3.0)])]
    floats, arrays = ServoBank(settings, PARAMS), ServoBank(settings, PARAMS)
    for command in commands:
        fast, general = floats.apply(command), arrays._apply_arrays(np.array(command, dtype=float))
        assert fast.tobytes() == general.tobytes()
        assert np.array(floats._held).tobytes() == np.array(arrays._held).tobytes()
    nan = ServoBank(settings, PARAMS).apply(np.full(12, np.nan))  # not finite: the array form, NaN out
    assert np.isnan(nan[0:8]).all()


def test_the_servo_rounding_is_numpys_rint_bit_for_bit():
    """Half to even, zeros' signs, the magic-number form's edge at 2^51 and beyond."""
    from flexbee_opt.conditions.latency import _rint

    rng = np.random.default_rng(4)
    edge = 2.0 ** 51
    values = np.concatenate([rng.uniform(-1e4, 1e4, 20000), np.arange(-200, 200) * 0.5, rng.uniform(-3, 3, 5000),
                             [0.0, -0.0, edge - 0.5, edge + 0.5, -edge + 0.5, -edge - 0.5, 2.0 ** 52 - 0.5, 1e300]])
    for x in values.tolist():
        assert np.float64(_rint(x)).tobytes() == np.rint(np.float64(x)).tobytes(), x
