"""The benchmarks' "met": force and moment each within its own tolerance (analysis/wrench_tolerance.py).

Hand-made demands at the vehicle's scale (hover 11.76 N, moments up to 0.6 N m, inertia ~0.009 kg m^2)
show which part of the tolerance acts (relative or floor) and where the earlier mixed-unit rule,
|w - w_a| / max(|w|, 1) <= 1e-3, calls a demand met that the vehicle does not get (and the converse).
"""

import numpy as np
import pytest

from flexbee_opt.allocation import ATTAINED_TOLERANCE
from flexbee_opt.allocation.result import relative_error
from flexbee_opt.analysis import DEFAULT_WRENCH_TOLERANCE, WrenchTolerance, wrench_met
from flexbee_opt.analysis.attainable import hover_wrench


def old_rule(demand, achieved) -> bool:
    return relative_error(np.asarray(demand, float), np.asarray(achieved, float)) <= ATTAINED_TOLERANCE


def with_error(demand, force=(0.0, 0.0, 0.0), moment=(0.0, 0.0, 0.0)) -> np.ndarray:
    return np.asarray(demand, float) - np.concatenate([force, moment])


def test_hover_force_is_relative_moment_is_the_floor(params):
    """Hover: |F| = m g = 11.76 N gives 11.76 mN of force tolerance; |M| = 0 leaves the 0.1 mN m floor."""
    hover = hover_wrench(params)
    mg = params.mass * params.gravity
    assert DEFAULT_WRENCH_TOLERANCE.force_bound(hover) == pytest.approx(1e-3 * mg)
    assert DEFAULT_WRENCH_TOLERANCE.moment_bound(hover) == pytest.approx(1e-4)
    assert wrench_met(hover, with_error(hover, force=(0, 0, 0.99e-3 * mg)))
    assert not wrench_met(hover, with_error(hover, force=(0, 0, 1.01e-3 * mg)))
    assert wrench_met(hover, with_error(hover, moment=(0.6e-4, 0.6e-4, 0)))  # |0.85e-4| N m
    assert not wrench_met(hover, with_error(hover, moment=(0, 0, 1.2e-4)))


def test_pure_moment_demand_uses_the_force_floor():
    """No force demanded: the force error may reach 1 mN (floor), the moment error 1e-3 of 0.5 N m."""
    demand = np.array([0, 0, 0, 0.3, -0.4, 0.0])
    assert wrench_met(demand, with_error(demand, force=(0.9e-3, 0, 0), moment=(0, 0, 0.49e-3)))
    assert not wrench_met(demand, with_error(demand, force=(0, 1.1e-3, 0)))
    assert not wrench_met(demand, with_error(demand, moment=(0.51e-3, 0, 0)))


def test_pure_force_demand_uses_the_moment_floor():
    demand = np.array([3.0, 0, 4.0, 0, 0, 0])  # |F| = 5 N
    assert wrench_met(demand, with_error(demand, force=(0, 4.9e-3, 0), moment=(0, 0.99e-4, 0)))
    assert not wrench_met(demand, with_error(demand, force=(5.1e-3, 0, 0)))
    assert not wrench_met(demand, with_error(demand, moment=(0, 0, 1.01e-4)))


def test_old_rule_passes_a_lost_moment_the_new_one_fails(params):
    """Hover plus 0.02 N m of roll, achieved with 1 mN m less: 5 % of the demanded roll acceleration
    (2.2 rad/s^2 on Ixx = 0.00913 kg m^2) is lost. The mixed rule divides 1 mN m by |w| = 11.76 and
    calls it met (8.5e-5 <= 1e-3); the per-part rule does not (1 mN m > max(2e-5, 1e-4) N m)."""
    demand = hover_wrench(params) + np.array([0, 0, 0, 0.02, 0, 0])
    achieved = with_error(demand, moment=(1e-3, 0, 0))
    lost_share = 1e-3 / 0.02
    assert lost_share == pytest.approx(0.05)
    assert old_rule(demand, achieved)
    assert not wrench_met(demand, achieved)


def test_old_rule_fails_a_demand_the_new_one_meets():
    """A pure 0.5 N m moment met to 0.09 % with 0.9 mN of stray force (0.75 mm/s^2 on 1.2 kg): the mixed
    rule adds the two (1.006e-3 > 1e-3) and fails it; each part is within its own tolerance."""
    demand = np.array([0, 0, 0, 0, 0.5, 0])
    achieved = with_error(demand, force=(0.9e-3, 0, 0), moment=(0, 0.45e-3, 0))
    assert not old_rule(demand, achieved)
    assert wrench_met(demand, achieved)


def test_vectorised_equals_one_by_one(params):
    rng = np.random.default_rng(3)
    demands = hover_wrench(params) + rng.uniform(-1, 1, (200, 6)) * [5, 5, 5, 0.5, 0.5, 0.5]
    scale = np.where(np.arange(6) < 3, 1e-2, 1e-3)
    achieved = demands + rng.normal(size=(200, 6)) * scale * rng.uniform(0, 1, (200, 1))
    together = wrench_met(demands, achieved)
    assert together.shape == (200,) and 0 < together.sum() < 200
    assert together.tolist() == [wrench_met(w, a) for w, a in zip(demands, achieved)]
    assert wrench_met(demands.reshape(20, 10, 6), achieved.reshape(20, 10, 6)).reshape(200).tolist() == together.tolist()


def test_an_exact_answer_is_met_even_for_a_zero_demand():
    assert wrench_met(np.zeros(6), np.zeros(6))
    assert wrench_met(np.zeros(6), np.array([0.9e-3, 0, 0, 0, 0, 0.9e-4]))


def test_bad_tolerances_and_shapes_name_the_field():
    with pytest.raises(ValueError, match="moment_floor"):
        WrenchTolerance(moment_floor=-1e-4)
    with pytest.raises(ValueError, match="force_relative"):
        WrenchTolerance(force_relative=float("nan"))
    with pytest.raises(ValueError, match="meets nothing"):
        WrenchTolerance(force_relative=0.0, force_floor=0.0)
    with pytest.raises(ValueError, match="same shape"):
        wrench_met(np.zeros(6), np.zeros((2, 6)))
    with pytest.raises(ValueError, match="achieved"):
        wrench_met(np.zeros(6), np.zeros(5))
    with pytest.raises(ValueError, match="non-finite"):
        wrench_met(np.full(6, np.nan), np.zeros(6))
