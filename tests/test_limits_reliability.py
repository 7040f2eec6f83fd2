"""Servo travel, the mixer as the hardware boundary and pinv's non-finite/downward cases (issue 11)."""

import math

import numpy as np
import pytest

from flexbee_opt import FlexbeeParams
from flexbee_opt.allocation import Status, forces_from_commands, make_allocator

PARAMS = FlexbeeParams()


def test_default_reel_and_travel_reach_exactly_alpha_max():
    """docs/conventions.md section 1: a 12.5 mm reel and +-90 deg of servo reach h alpha_max = 19.6 mm of rope."""
    assert PARAMS.reel_radius == 0.0125 and PARAMS.servo_travel == pytest.approx(math.pi / 2)
    assert PARAMS.rope_radius * PARAMS.alpha_max == pytest.approx(PARAMS.reel_radius * PARAMS.servo_travel)
    assert PARAMS.alpha_reachable == pytest.approx(PARAMS.alpha_max, rel=1e-12)


def test_an_alpha_max_the_ropes_cannot_reach_is_refused():
    with pytest.raises(ValueError, match="beyond what the ropes can reach"):
        FlexbeeParams(reel_radius=0.008)  # the old reel: 45 deg needs +-140 deg of servo
    with pytest.raises(ValueError, match="alpha_max"):
        PARAMS.with_(servo_travel=math.radians(60))
    assert PARAMS.with_(servo_travel=math.radians(60), alpha_max=math.radians(30)).alpha_max > 0


def consistent(result, params=PARAMS):
    """The commands' own forces are the reported forces, and no command breaks a limit."""
    np.testing.assert_allclose(forces_from_commands(result.alpha, result.beta, result.thrust), result.forces,
                               atol=1e-9)
    assert result.alpha.max() <= params.alpha_max and result.alpha.min() >= 0.0
    assert params.thrust_min <= result.thrust.min() and result.thrust.max() <= params.thrust_max
    assert np.abs(result.servo_angles).max() <= params.servo_travel
    for value in (result.alpha, result.beta, result.thrust, result.omega, result.ropes, result.servo_angles,
                  result.wrench_achieved, np.array([result.limit_violation])):
        assert np.isfinite(value).all()


def test_zero_thrust_min_and_a_downward_demand_keep_idle_nozzles_straight():
    """Observed: nozzle 3 at alpha = 1.87 rad and servos at +-5.9 rad for qp with thrust_min = 0."""
    params = PARAMS.with_(thrust_min=0.0)
    for name in ("qp", "pinv", "exact"):
        result = make_allocator(name, params).allocate([0, 0, -5, 0, 0, 0])
        consistent(result, params)
        assert result.status is Status.DEGRADED
        # nothing can push down: the best the nozzles can do is no vertical force at all
        assert result.wrench_achieved[2] >= -1e-9


def test_pinv_downward_force_is_a_broken_limit_with_consistent_outputs():
    """Observed: alpha = 0 with positive thrust, the opposite of the (downward) force it reported."""
    allocator = make_allocator("pinv", PARAMS)
    result = allocator.allocate([0, 0, -12, 0, 0, 0])
    consistent(result)
    requested = result.extras["requested_forces"]
    np.testing.assert_allclose(requested, (allocator.pseudo_inverse @ [0, 0, -12, 0, 0, 0]).reshape(4, 3))
    # the paper's forces point down by 3 N per nozzle: the cone is broken by tan(alpha_max) x 3 N
    assert result.limit_violation == pytest.approx(math.tan(PARAMS.alpha_max) * 3.0, rel=1e-9)
    assert result.status is Status.DEGRADED
    np.testing.assert_allclose(result.thrust, PARAMS.thrust_min)  # closest feasible force: idle, straight
    np.testing.assert_allclose(result.alpha, 0.0)


def test_pinv_overflow_is_never_ok_with_inf():
    allocator = make_allocator("pinv", PARAMS)
    huge = allocator.allocate([1e308, 0, 0, 0, 0, 0])  # finite forces, squares would overflow
    consistent(huge)
    assert huge.status is Status.DEGRADED and huge.limit_violation > 1e300
    overflow = allocator.allocate([1e308] * 6)  # A+ w itself overflows
    consistent(overflow)
    assert overflow.status is Status.INVALID and "overflow" in overflow.message
    np.testing.assert_allclose(overflow.alpha, 0.0)  # the documented safe command: straight, Fz/4 clipped
    np.testing.assert_allclose(overflow.thrust, PARAMS.thrust_max)


def _limit_violation_arrays(forces, limits):
    """limit_violation as NumPy reductions (its earlier form): the reference for the Python-float one."""
    import math

    from flexbee_opt.allocation.limits import BREACH_OVERFLOW

    f = np.asarray(forces, dtype=float).reshape(4, 3)
    horizontal = np.hypot(f[:, 0], f[:, 1])
    norm = np.hypot(horizontal, f[:, 2])
    with np.errstate(over="ignore", invalid="ignore"):
        cone = float((horizontal - limits.tan_alpha_max * f[:, 2]).max())
    breach = max(0.0, cone, limits.thrust_min - float(norm.min()), float(norm.max()) - limits.thrust_max)
    if not math.isfinite(breach) or not (math.isfinite(cone) and math.isfinite(float(norm.max()))):
        return BREACH_OVERFLOW
    return breach


def test_limit_violation_equals_its_array_form_bit_for_bit():
    """Inside and outside the limits, at the float range's edge, with inf and NaN entries: the same float."""
    from flexbee_opt.allocation.limits import NozzleLimits, limit_violation

    limits, rng = NozzleLimits.from_params(FlexbeeParams()), np.random.default_rng(2)
    cases = [rng.normal(0.0, scale, 12) + np.tile([0.0, 0.0, 3.0], 4) for scale in (0.1, 1.0, 10.0) for _ in range(30)]
    cases += [np.zeros(12), np.tile([0.0, 0.0, 1e308], 4), np.tile([1e308, 1e308, -1e308], 4),
              np.array([1.0, 0.0, 3.0] * 3 + [np.inf, 0.0, 3.0]), np.array([1.0, 0.0, 3.0] * 3 + [0.0, 0.0, -np.inf]),
              np.array([1.0, 0.0, 3.0] * 3 + [0.0, 0.0, np.nan]), np.array([0.2, 0.1, 3.0] * 3 + [0.0, 0.0, 1.8e308])]
    for forces in cases:
        assert np.float64(limit_violation(forces, limits)).tobytes() == \
            np.float64(_limit_violation_arrays(forces, limits)).tobytes(), forces
