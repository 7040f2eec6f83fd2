"""The body-rate band power of issue 13's oscillation target: closed-form sine powers, the window after the last
return to full actuation, and the benchmark's seed pairing."""

import numpy as np
import pytest

from flexbee_opt.control.base import Mode
from flexbee_opt.metrics import band_power, body_rate_band_power, last_return_to_full_actuation
from flexbee_opt.simulation import FlightLog

DT = 0.02


def _sine(frequency, amplitude, seconds=10.0, phase=0.3):
    t = np.arange(0.0, seconds, DT)
    return amplitude * np.sin(2 * np.pi * frequency * t + phase)


def test_a_sine_in_the_band_has_its_mean_square_and_one_outside_none():
    amplitude = 0.2  # rad/s
    inside = band_power(_sine(5.0, amplitude), DT, (3.0, 8.0))
    assert inside == pytest.approx(amplitude ** 2 / 2, rel=0.02)  # A^2 / 2
    outside = band_power(_sine(1.0, amplitude), DT, (3.0, 8.0))
    assert outside < 1e-3 * amplitude ** 2 / 2
    # the axes add; a constant offset (a steady rate) is not band power
    both = band_power(np.stack([_sine(5.0, amplitude), 0.1 + _sine(4.0, 2 * amplitude, phase=1.0)], axis=1), DT,
                      (3.0, 8.0))
    assert both == pytest.approx(amplitude ** 2 / 2 + 2 * amplitude ** 2, rel=0.02)


def _log(modes, rates):
    n = len(modes)
    state = np.zeros((n, 13))
    state[:, 6] = 1.0
    state[:, 10:13] = rates
    zeros = np.zeros((n, 3))
    return FlightLog(scenario="synthetic", controller="nmpc", allocator="qp", dt=DT, t=DT * np.arange(n), state=state,
                     position_ref=zeros, attitude_ref=state[:, 6:10], mode=list(modes), commands=np.zeros((n, 12)),
                     saturated=np.zeros(n, bool), status=["ok"] * n, solve_time=np.zeros(n), wrench=np.zeros((n, 6)))


def test_the_window_starts_at_the_last_return_to_full_actuation():
    """Fully actuated, locked, fully actuated again (from 4 s): a large 5 Hz rate before the return is not
    counted, a small one after it is."""
    t = DT * np.arange(700)
    modes = np.where(t < 2.0, Mode.FULLY_ACTUATED.value, np.where(t < 4.0, Mode.LOCKED.value,
                                                                  Mode.FULLY_ACTUATED.value))
    rates = np.zeros((len(t), 3))
    rates[:, 0] = np.where(t < 4.0, 1.0, 0.05) * np.sin(2 * np.pi * 5.0 * t)
    log = _log(modes, rates)
    assert last_return_to_full_actuation(log) == pytest.approx(4.0)
    assert body_rate_band_power(log) == pytest.approx(0.05 ** 2 / 2, rel=0.05)


def test_no_return_and_short_windows_are_errors():
    log = _log([Mode.FULLY_ACTUATED.value] * 100, np.zeros((100, 3)))
    with pytest.raises(ValueError, match="no return to full actuation"):
        last_return_to_full_actuation(log)
    with pytest.raises(ValueError, match="at least 64 samples"):
        band_power(np.zeros(10), DT, (3.0, 8.0))
    with pytest.raises(ValueError, match="Nyquist"):
        band_power(np.zeros(100), DT, (3.0, 30.0))


def test_the_benchmark_pairs_scenarios_by_seed():
    """Each seed's disturbed flight over its own nominal one: powers that differ by seed but are exactly twice
    the nominal on every seed give 2 with a CI of zero width."""
    from flexbee_opt.bench.nmpc_rate_power import RateFlight, summarise

    powers = [1e-3, 4e-3, 2e-4]
    flights = [RateFlight("transition", k, p, 7.0, 0.1, 0.01, 0, False, 1.0) for k, p in enumerate(powers)]
    flights += [RateFlight("transition_disturbed", k, 2 * p, 7.0, 0.1, 0.01, 0, False, 1.0)
                for k, p in reversed(list(enumerate(powers)))]
    summary = summarise(flights)
    assert summary["ratio_median"] == pytest.approx(2.0) and summary["ratio_ci95"] == pytest.approx([2.0, 2.0])
    assert summary["target_met"]
