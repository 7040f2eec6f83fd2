"""The SOCP attainability verdict against physical facts and closed forms (docs/conventions.md sections 1 and 4).

Default vehicle: m g = 11.76 N, T_min = 0.2 N, T_max = 8 N, alpha_max = 45 deg, l = 0.1 m.
"""

import math

import numpy as np
import pytest

from flexbee_opt.allocation import NozzleLimits, limit_violation, make_allocator
from flexbee_opt.analysis import (
    AttainabilityProblem,
    AttainabilitySolver,
    ThrustFloor,
    Verdict,
    hover_wrench,
)
from flexbee_opt.analysis.demand_sets import (
    DemandSetSizes,
    attainable_box_demands,
    box_wrenches,
    make_demand_sets,
    wrench_slice,
)


@pytest.fixture(scope="module")
def solver(params):
    return AttainabilitySolver(AttainabilityProblem.from_params(params))


def test_hover_is_attainable_and_its_forces_reproduce_it(solver, params):
    result = solver.check(hover_wrench(params))
    assert result.verdict is Verdict.ATTAINABLE
    forces = result.forces.reshape(12)
    # second method: the SOCP's forces, pushed through A and the limit check of the allocators
    np.testing.assert_allclose(solver.problem.matrix @ forces, hover_wrench(params), atol=1e-7)
    assert limit_violation(forces, NozzleLimits.from_params(params)) <= 1e-8


def test_more_force_than_four_full_thrusts_is_unattainable(solver, params):
    total = 4 * params.thrust_max
    assert solver.check([0, 0, total * 1.01, 0, 0, 0]).verdict is Verdict.UNATTAINABLE
    # tilted total force beyond 4 T_max, also inside the 45 deg cone
    assert solver.check([0.7 * total, 0, 0.75 * total, 0, 0, 0]).verdict is Verdict.UNATTAINABLE


@pytest.mark.parametrize("fz", [0.0, -1.0, -11.76])
def test_no_downward_or_zero_lift_demand_is_attainable(solver, fz):
    """Every thrust lies in a 45 deg cone around body +z with |f| >= T_min: Fz > 0 always."""
    assert solver.check([0, 0, fz, 0, 0, 0]).verdict is Verdict.UNATTAINABLE
    assert solver.check([2.0, -1.0, fz, 0.1, 0, 0]).verdict is Verdict.UNATTAINABLE


def test_largest_pure_fz_is_four_full_thrusts(solver, params):
    extent = solver.ray_extent(hover_wrench(params), [0, 0, 1, 0, 0, 0])
    expected = 4 * params.thrust_max - params.mass * params.gravity
    assert extent.inner == pytest.approx(expected, rel=1e-6)
    assert extent.outer == pytest.approx(expected, rel=1e-6)


def test_largest_pure_fx_at_hover_is_the_cone_edge(solver, params):
    """Sum of cones is a cone: |F_xy| <= tan(alpha_max) Fz; at hover thrust the bound is reached.

    All four nozzles at exactly 45 deg, the pitch moment of the low arm compensated by moving f_z
    back (front 0.38 N, rear 5.50 N, within T_min and T_max / sqrt 2): so max Fx = tan(45 deg) m g.
    """
    extent = solver.ray_extent(hover_wrench(params), [1, 0, 0, 0, 0, 0])
    assert extent.inner == pytest.approx(math.tan(params.alpha_max) * params.mass * params.gravity, rel=1e-6)


def test_largest_yaw_moment_at_hover_is_tangential_cone_edge(solver, params):
    """Tangential horizontal forces f_z tan(alpha_max) at radius l: Mz = 4 l tan(alpha_max) m g / 4."""
    extent = solver.ray_extent(hover_wrench(params), [0, 0, 0, 0, 0, 1])
    assert extent.inner == pytest.approx(params.arm_length * math.tan(params.alpha_max) * params.mass * params.gravity,
                                         rel=1e-6)


def test_low_lift_band_is_where_t_min_decides(solver, params):
    """Pure Fz: the inner set needs Fz >= 4 T_min, the outer 4 T_min cos(alpha_max).

    The true least Fz is 4 T_min cos(alpha_max) (four radial 45 deg tilts cancel), so between the
    two the exact answer needs the non-convex bound and the verdict says ambiguous.
    """
    low, high = 4 * params.thrust_min * math.cos(params.alpha_max), 4 * params.thrust_min
    assert solver.check([0, 0, 0.9 * low, 0, 0, 0]).verdict is Verdict.UNATTAINABLE
    assert solver.check([0, 0, 0.5 * (low + high), 0, 0, 0]).verdict is Verdict.AMBIGUOUS
    assert solver.check([0, 0, 1.1 * high, 0, 0, 0]).verdict is Verdict.ATTAINABLE
    assert solver.problem.floor(ThrustFloor.OUTER) == pytest.approx(low / 4)


def test_unattainable_residual_is_the_distance_to_the_cap(solver, params):
    """Along pure Fz above 4 T_max the closest attainable wrench is Fz = 4 T_max: residual = excess."""
    result = solver.check([0, 0, 4 * params.thrust_max + 0.5, 0, 0, 0])
    assert result.inner.residual == pytest.approx(0.5, rel=1e-5)


def test_verdict_agrees_with_the_pseudo_inverse_where_it_is_within_limits(solver, params):
    """Wherever pinv's own forces keep every limit, the demand is attainable (pinv is a witness)."""
    pinv = make_allocator("pinv", params)
    rng = np.random.default_rng(3)
    witnessed = 0
    for _ in range(60):
        demand = hover_wrench(params) + rng.uniform(-1, 1, 6) * [4, 4, 6, 0.3, 0.3, 0.3]
        result = pinv.allocate(demand)
        if result.limit_violation == 0.0 and result.forces[:, 2].min() >= params.thrust_min:
            witnessed += 1
            assert solver.check(demand).verdict is Verdict.ATTAINABLE
    assert witnessed >= 10


def test_bad_input_is_a_value_error(solver):
    with pytest.raises(ValueError, match="wrench"):
        solver.check([0, 0, np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match="wrench"):
        solver.check([0, 0, 1])
    with pytest.raises(ValueError, match="direction"):
        solver.ray_extent(np.zeros(6), np.zeros(6))
    with pytest.raises(ValueError, match="tolerance"):
        AttainabilitySolver(solver.problem, tolerance=0.0)


def test_a_solver_failure_is_reported_as_undecided(params):
    """Clarabel stopped after one iteration: no verdict is guessed, the status is in the message."""
    starved = AttainabilitySolver(AttainabilityProblem.from_params(params))
    starved.settings.max_iter = 1
    result = starved.check(hover_wrench(params))
    assert result.verdict is Verdict.UNDECIDED
    assert "MaxIterations" in result.message and result.forces is None


def test_demand_sets_are_seeded_and_classified_as_built(solver, params):
    sizes = DemandSetSizes(box=20, boundary=6, unattainable=10)
    first = make_demand_sets(params, sizes, seed=5, solver=solver)
    again = make_demand_sets(params, sizes, seed=5, solver=solver)
    other = make_demand_sets(params, sizes, seed=6, solver=solver)
    for a, b, c in zip(first, again, other):
        np.testing.assert_array_equal(a.wrenches, b.wrenches)
        assert not np.allclose(a.wrenches, c.wrenches)
    box, boundary, beyond = first
    assert [len(box), len(boundary), len(beyond)] == [20, 6, 10]
    assert np.all(np.abs(box.wrenches[:, [0, 1]]) <= 12) and np.all((box.wrenches[:, 2] >= 0) & (box.wrenches[:, 2] <= 32))
    # inside a convex set containing hover / beyond the outer set: the SOCP confirms the construction
    assert boundary.count(Verdict.ATTAINABLE) == len(boundary)
    assert beyond.count(Verdict.UNATTAINABLE) == len(beyond)
    # depth is the fraction of the way to the rim the set was built at: 0.98 .. 0.999
    assert np.all((boundary.depths > 0.98 - 1e-6) & (boundary.depths < 0.999 + 1e-6))
    # two SOCPs, one answer: the residual verdict and the ray depth (< 1 inside the convex inner set)
    for demands in first:
        decided = demands.mask(Verdict.ATTAINABLE) | demands.mask(Verdict.UNATTAINABLE)
        np.testing.assert_array_equal(demands.depths[decided] <= 1 + 1e-6, demands.mask(Verdict.ATTAINABLE)[decided])
    with pytest.raises(ValueError, match="box"):
        DemandSetSizes(box=0)


def test_coverage_sets_are_the_box_sets_attainable_demands(solver, params):
    """One demand set: the coverage benchmarks' attainable demands are the allocation benchmark's box
    set for the same seed, those the checker decides attainable; a larger set starts with the smaller."""
    box = make_demand_sets(params, DemandSetSizes(box=60, boundary=1, unattainable=1), seed=4, solver=solver)[0]
    attainable = attainable_box_demands(solver, 60, seed=4)
    np.testing.assert_array_equal(attainable, box.wrenches[box.mask(Verdict.ATTAINABLE)])
    assert 0 < len(attainable) < 60
    np.testing.assert_array_equal(box_wrenches(90, seed=4)[:60], box.wrenches)
    # the verdict is backed by forces that produce the demand and keep every limit
    limits = NozzleLimits.from_params(params)
    for w in attainable[:5]:
        forces = solver.check(w).forces
        np.testing.assert_allclose(solver.problem.matrix @ forces.reshape(-1), w, atol=1e-5)
        assert limit_violation(forces, limits) <= 1e-6


def test_mx_my_slice_at_hover_is_symmetric(solver, params):
    """The layout is symmetric under Mx <-> -Mx and My <-> -My at hover: so is the attainable slice."""
    grid = wrench_slice(solver, "Mx-My", hover_wrench(params), (3, 4), 9)
    attainable = grid.verdicts == Verdict.ATTAINABLE.value
    assert attainable[4, 4] and not attainable[0, 0]
    np.testing.assert_array_equal(attainable, attainable[::-1, :])
    np.testing.assert_array_equal(attainable, attainable[:, ::-1])


def test_verdicts_use_the_per_part_tolerance_three_orders_tighter(solver, params):
    """The verdict does not mix units: an attainable verdict's forces meet force and moment each within
    the benchmarks' WrenchTolerance scaled by 1e-3 (1e-6 relative, floors 1 uN and 0.1 uN m), and an
    unattainable one's outer residual exceeds the largest error that tolerance allows."""
    import math

    from flexbee_opt.analysis import DEFAULT_WRENCH_TOLERANCE, wrench_met
    from flexbee_opt.analysis.attainable import hover_wrench

    tolerance = solver.wrench_tolerance
    assert tolerance == DEFAULT_WRENCH_TOLERANCE.scaled(1e-3)
    assert tolerance.force_floor == pytest.approx(1e-6) and tolerance.moment_floor == pytest.approx(1e-7)
    hover = hover_wrench(params)
    demands = [hover, hover + [0, 0, 0, 0.3, -0.2, 0.1], hover + [2.0, -1.0, 3.0, 0, 0, 0.05],
               hover + [0, 0, 0, 3.0, 0, 0], hover + [30.0, 0, 0, 0, 0, 0]]
    verdicts = []
    for w in demands:
        result = solver.check(w)
        verdicts.append(result.verdict)
        achieved = solver.problem.matrix @ result.inner.forces.reshape(-1)
        if result.verdict is Verdict.ATTAINABLE:
            assert wrench_met(w, achieved, tolerance)
        if result.verdict is Verdict.UNATTAINABLE:
            bound = math.hypot(float(tolerance.force_bound(w)), float(tolerance.moment_bound(w)))
            assert result.outer.residual > bound
            assert not wrench_met(w, achieved, tolerance)
    assert verdicts[:3] == [Verdict.ATTAINABLE] * 3
    assert verdicts[3:] == [Verdict.UNATTAINABLE] * 2  # 3 N m of roll, 30 N sideways: far beyond the rim
