"""The soft mixer down to ropes, the azimuth hold at alpha = 0, and the paper's pinv with and without clipping."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexbee_opt import FlexbeeParams
from flexbee_opt.allocation import SoftMixer, Status, forces_from_commands, make_allocator

PARAMS = FlexbeeParams()
MG = PARAMS.mass * PARAMS.gravity


def test_mixer_ropes_give_back_the_shape(kinematics):
    """forces -> mixer ropes -> svpn.shape_from_ropes: alpha, the bend azimuth beta + pi, and s."""
    mixer = SoftMixer(PARAMS)
    rng = np.random.default_rng(0)
    for _ in range(10):
        alpha = rng.uniform(0.05, PARAMS.alpha_max, 4)
        beta = rng.uniform(-np.pi, np.pi, 4)
        thrust = rng.uniform(PARAMS.thrust_min, PARAMS.thrust_max, 4)
        out = mixer.mix(forces_from_commands(alpha, beta, thrust))
        assert np.allclose(out.alpha, alpha) and np.allclose(out.thrust, thrust)
        for i in range(4):
            a, bend, s, _ = (float(v) for v in kinematics.shape_from_ropes(out.ropes[i], PARAMS.mount_offsets[i]))
            assert a == pytest.approx(alpha[i], abs=1e-12)
            assert np.angle(np.exp(1j * (bend - beta[i] - np.pi))) == pytest.approx(0.0, abs=1e-9)
            assert s == pytest.approx(PARAMS.nozzle_length, abs=1e-15)
        # omega: T = c_t omega^2
        assert np.allclose(PARAMS.thrust_coefficient * out.omega**2, thrust)


def test_mixer_holds_the_azimuth_of_a_straight_nozzle():
    mixer = SoftMixer(PARAMS)
    forces = np.array([[0.0, 0.0, 3.0], [0.3, 0.1, 3.0], [0.0, 0.0, 3.0], [0.0, -0.2, 3.0]])
    held = np.array([0.7, -2.0, 1.3, 0.4])
    out = mixer.mix(forces, previous_beta=held)
    assert out.beta[0] == 0.7 and out.beta[2] == 1.3  # straight: the previous azimuth, not atan2(0, 0)
    assert out.beta[1] == pytest.approx(np.arctan2(0.1, 0.3)) and out.beta[3] == pytest.approx(-np.pi / 2)
    assert np.allclose(out.ropes[[0, 2]], PARAMS.nozzle_length)  # straight whatever the azimuth


def test_allocators_hold_the_azimuth_given_previous():
    pinv = make_allocator("pinv", PARAMS)
    previous = pinv.allocate([1.0, 1.0, MG, 0.0, 0.0, 0.0])
    r = pinv.allocate([0.0, 0.0, MG, 0.0, 0.0, 0.0], previous=previous)
    assert np.allclose(r.alpha, 0.0) and np.array_equal(r.beta, previous.beta)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-60, 60, allow_nan=False), min_size=6, max_size=6))
def test_clipped_pinv_never_breaks_a_limit(wrench):
    r = make_allocator("pinv", PARAMS, saturate="clip").allocate(wrench)
    assert r.limit_violation <= 1e-9


def test_pinv_matches_the_independent_vectors(vectors):
    """The paper's allocation of the test vectors (docs/conventions.md section 9), computed outside the project."""
    pinv = make_allocator("pinv", PARAMS)
    for case in vectors["pinv"]:
        r = pinv.allocate(case["wrench"])
        assert np.allclose(r.forces_flat, np.ravel(case["forces"]), atol=1e-9)
        assert r.status is Status.OK


@pytest.mark.parametrize("saturate", ["on", None, True])
def test_pinv_rejects_unknown_saturate(saturate):
    with pytest.raises(ValueError, match="saturate"):
        make_allocator("pinv", PARAMS, saturate=saturate)


def _same_output(a, b) -> bool:
    """Two MixerOutputs equal to the last bit (zeros' signs included)."""
    arrays = ("alpha", "beta", "thrust", "omega", "ropes", "servo_angles", "forces")
    return a.saturated == b.saturated and all(
        np.asarray(getattr(a, n), dtype=float).tobytes() == np.asarray(getattr(b, n), dtype=float).tobytes()
        for n in arrays)


def test_the_mixers_float_path_is_its_array_path_bit_for_bit():
    """mix() on Python floats (finite forces, default lengths) against the NumPy form: every output to the last bit,
    over forces inside the limits, straight up and down, at zero, outside the cone, beyond the thrust band."""
    mixer, rng = SoftMixer(PARAMS), np.random.default_rng(5)
    cases = [rng.normal(0.0, 1.0, 12) + np.tile([0.0, 0.0, 3.0], 4) for _ in range(40)]
    cases += [rng.normal(0.0, 6.0, 12) for _ in range(40)]  # downward, outside the cone, saturating
    cases += [np.tile([0.0, 0.0, 3.0], 4), np.tile([0.0, 0.0, -3.0], 4), np.zeros(12), -np.zeros(12),
              np.array([1e-12, 0.0, 3.0, 0.0, -0.0, 3.0, 5.0, 5.0, 0.1, 0.0, 0.0, 1e-12]),
              np.tile([0.0, 0.0, 1e3], 4), np.tile([3.0, 0.0, 0.0], 4)]
    for forces in cases:
        for previous in (None, rng.uniform(-3, 3, 4), 0.4):
            fast = mixer.mix(forces, previous_beta=previous)
            general = mixer._mix_arrays(np.asarray(forces, dtype=float).reshape(4, 3), previous)
            assert _same_output(fast, general), (forces, previous)
    nan = mixer.mix(np.full(12, np.nan))  # not finite: the array form
    assert np.isnan(nan.thrust).all()
