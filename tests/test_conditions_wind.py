"""Dryden turbulence and 1-cosine gusts: spectra against MIL-F-8785C's analytic PSD, variance independent of dt."""

import math

import numpy as np
import pytest
from scipy.integrate import trapezoid
from scipy.signal import welch

from flexbee_opt.conditions.streams import stream
from flexbee_opt.conditions.wind import (KNOT, DrydenParameters, DrydenTurbulence, Gust, WindField,
                                         WindSettings, exact_discretisation)

LIGHT = DrydenParameters.low_altitude(altitude=2.0, w20=15 * KNOT, airspeed=5.0)


def test_low_altitude_values_match_the_standard():
    # h = 2 m clamps to 10 ft: L_w = 10 ft, L_u = 10 / 0.18523^1.2 ft, sigma_u / sigma_w = 1 / 0.18523^0.4
    assert LIGHT.length_w == pytest.approx(3.048, rel=1e-9)
    assert LIGHT.length_u == pytest.approx(23.1, abs=0.05)
    assert LIGHT.sigma_w == pytest.approx(0.772, abs=1e-3)
    assert LIGHT.sigma_u / LIGHT.sigma_w == pytest.approx(1.963, abs=2e-3)
    at_10m = DrydenParameters.low_altitude(altitude=10.0, w20=15 * KNOT, airspeed=5.0)
    assert at_10m.length_u == pytest.approx(67.4, abs=0.1)
    assert at_10m.length_w == pytest.approx(10.0, rel=1e-9)


@pytest.mark.parametrize("component", "uvw")
def test_psd_integrates_to_sigma_squared(component):
    omega = np.logspace(-5, 5, 200001)
    length, sigma = LIGHT._component(component)
    assert trapezoid(LIGHT.psd(component, omega), omega) == pytest.approx(sigma ** 2, rel=2e-3)


def test_exact_discretisation_of_a_first_order_lag_closed_form():
    a, dt = 0.7, 0.05
    Ad, Qd = exact_discretisation(np.array([[-a]]), np.array([[1.0]]), dt, intensity=math.pi)
    assert Ad[0, 0] == pytest.approx(math.exp(-a * dt), rel=1e-12)
    assert Qd[0, 0] == pytest.approx(math.pi * (1 - math.exp(-2 * a * dt)) / (2 * a), rel=1e-12)


def test_averaged_periodogram_within_20_percent_of_the_analytic_psd_over_a_decade():
    dt, n = 0.05, 2 ** 17
    samples = DrydenTurbulence(LIGHT, dt, heading=0.0, rng=stream(0, "wind")).sample(n)
    f, pxx = welch(samples, fs=1 / dt, nperseg=2048, axis=0)
    omega = 2 * math.pi * f
    bands = {"u": (0.05, 0.5), "v": (0.05, 0.5), "w": (0.1, 1.0)}  # Hz: a decade around each corner
    for axis, component in enumerate("uvw"):
        low, high = bands[component]
        edges = np.geomspace(low, high, 11)  # ten log bands, each averaging several Welch bins
        for lo, hi in zip(edges[:-1], edges[1:]):
            inside = (f >= lo) & (f < hi)
            measured = np.mean(pxx[inside, axis]) / (2 * math.pi)  # per Hz -> per rad/s
            analytic = np.mean(LIGHT.psd(component, omega[inside]))
            assert measured == pytest.approx(analytic, rel=0.20), (component, lo, hi)


@pytest.mark.parametrize("dt", [0.005, 0.02, 0.1])
def test_variance_is_sigma_squared_whatever_dt(dt):
    # the mistake docs/conditions.md warns of (unscaled noise) gives a std that is a few % of sigma and moves with dt
    params = DrydenParameters.low_altitude(altitude=2.0, w20=30 * KNOT, airspeed=4.0)
    samples = DrydenTurbulence(params, dt, heading=0.0, rng=stream(3, "wind")).sample(int(round(400 / dt)))
    duration_per_correlation = 400 / (params.length_u / params.airspeed)
    tolerance = 3 / math.sqrt(duration_per_correlation)  # about 3 sigma of the variance estimate
    assert np.std(samples[:, 0]) == pytest.approx(params.sigma_u, rel=tolerance)
    assert np.std(samples[:, 2]) == pytest.approx(params.sigma_w, rel=0.1)


def test_turbulence_axes_follow_the_mean_wind_and_the_seed():
    settings = WindSettings(mean=(0.0, 3.0, 0.0), turbulence=True, w20=15 * KNOT)
    a = np.array([WindField(settings, 0.02, seed=5).velocity(0.0)])
    b = np.array([WindField(settings, 0.02, seed=5).velocity(0.0)])
    assert np.array_equal(a, b)
    field = WindField(settings, 0.02, seed=5)
    winds = np.array([field.velocity(k * 0.02) for k in range(20000)])
    # along the mean wind (world y) the longitudinal sigma_u, across it (world x) sigma_v: both 1.96 sigma_w
    assert np.mean(winds[:, 1]) == pytest.approx(3.0, abs=0.8)
    assert np.std(winds[:, 2]) == pytest.approx(0.1 * 15 * KNOT, rel=0.2)


def test_one_cosine_gust_shape():
    gust = Gust(start=1.0, amplitude=(0.0, 3.0, 0.0), rise_time=0.5, hold=0.2)
    assert np.all(gust.velocity(0.99) == 0)
    assert gust.velocity(1.25)[1] == pytest.approx(1.5)  # half-way up the 1-cosine
    assert gust.velocity(1.6)[1] == pytest.approx(3.0)
    assert gust.velocity(1.95)[1] == pytest.approx(1.5)
    assert np.all(gust.velocity(2.3) == 0)
    step_like = Gust(start=0.0, amplitude=(1.0, 0.0, 0.0), rise_time=1.0, hold=math.inf)
    assert step_like.velocity(100.0)[0] == 1.0
    with pytest.raises(ValueError, match="rise_time"):
        Gust(start=0.0, amplitude=(1.0, 0.0, 0.0), rise_time=0.0)
