"""The exact nonlinear allocator: the true limits, the alpha-dependent arm, warm start and fallback."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flexbee_opt import Effectiveness, FlexbeeParams
from flexbee_opt.allocation import Status, make_allocator

PARAMS = FlexbeeParams()
MG = PARAMS.mass * PARAMS.gravity
HOVER = np.array([0.0, 0.0, MG, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def exact():
    return make_allocator("exact", PARAMS)


def test_hover_is_four_straight_nozzles_sharing_the_weight(exact):
    r = exact.allocate(HOVER)
    assert r.status is Status.OK
    assert np.allclose(r.thrust, MG / 4, atol=1e-8)
    assert np.allclose(r.alpha, 0.0, atol=1e-8)
    assert np.max(np.abs(r.wrench_unallocated)) < 1e-8


@pytest.mark.parametrize("reaction", [0.0, 0.01])
def test_commands_reproduce_the_achieved_wrench_in_the_exact_model(reaction):
    """(alpha, beta, thrust) through wrench_from_commands (exact arm, nominal s, fan torque) give achieved."""
    params = PARAMS.with_(reaction_torque_coefficient=reaction)
    allocator = make_allocator("exact", params)
    effectiveness = Effectiveness.from_params(params)
    s = effectiveness.default_lengths()
    rng = np.random.default_rng(3)
    for w in HOVER + rng.uniform(-1, 1, (6, 6)) * np.array([8, 8, 10, 0.4, 0.4, 0.4]):
        r = allocator.allocate(w)
        assert r.status is not Status.FALLBACK, r.message
        wrench = np.asarray(effectiveness.wrench_from_commands(r.alpha, r.beta, r.thrust, s)).reshape(6)
        assert np.allclose(wrench, r.wrench_achieved, atol=1e-9)


def test_exact_meets_what_the_paper_model_misses(exact, effectiveness):
    """qp's forces meet the demand in the paper model (fixed arm); through the exact arm they leave a
    moment error, which exact removes. (The fixed arm is within 2.7 % of a(alpha), docs/conventions.md section 3.)"""
    w = [6.0, -3.0, 14.0, 0.1, 0.05, 0.0]
    qp_forces = make_allocator("qp", PARAMS).allocate(w).forces_flat
    s = effectiveness.default_lengths()
    paper_in_exact = np.asarray(effectiveness.wrench_from_forces_exact(qp_forces, s)).reshape(6)
    assert np.max(np.abs(paper_in_exact - w)[3:]) > 5e-4  # N m: the arm matters at this tilt
    r = exact.allocate(w)
    assert r.status is Status.OK and np.max(np.abs(r.wrench_unallocated[3:])) < 1e-7
    assert r.relative_wrench_error() < 1e-4  # a limit is active: the regulariser's small trade in Fx, Fy


wrench_component = st.one_of(st.floats(-40, 40, allow_nan=False), st.floats(-1e5, 1e5, allow_nan=False),
                             st.floats(-1e-9, 1e-9, allow_nan=False), st.sampled_from([0.0, 1e300]))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(wrench_component, min_size=6, max_size=6))
def test_exact_never_breaks_a_limit(exact, wrench):
    r = exact.allocate(wrench)
    assert r.limit_violation <= 1e-9
    assert np.all(np.isfinite(r.forces)) and np.all(np.isfinite(r.ropes))
    if r.status is Status.FALLBACK:  # reported, and then the QP's command (within limits) is used
        assert "ipopt" in r.message


def test_unattainable_fx_leaves_the_moments_met(exact):
    r = exact.allocate([30.0, 0.0, 20.0, 0.0, 0.0, 0.0])
    assert r.status is Status.DEGRADED
    assert r.wrench_unallocated[0] > 15.0
    assert np.max(np.abs(r.wrench_unallocated[3:])) < 1e-3


def test_solver_failure_uses_the_qp_command():
    allocator = make_allocator("exact", PARAMS, solver_options={"ipopt.max_iter": 0})
    w = [6.0, -3.0, 14.0, 0.1, 0.05, 0.0]
    r = allocator.allocate(w)
    assert r.status is Status.FALLBACK and "ipopt" in r.message and "qp command" in r.message
    assert np.allclose(r.forces, make_allocator("qp", PARAMS).allocate(w).forces, atol=1e-9)
    assert r.limit_violation <= 1e-9


def test_rate_limits_hold_for_exact():
    dt = 0.01
    allocator = make_allocator("exact", PARAMS, dt=dt)
    rate = allocator.rate_limits
    previous = allocator.allocate(HOVER)
    r = allocator.allocate([6.0, 0.0, 18.0, 0.0, 0.0, 0.3], previous=previous)
    assert np.all(np.abs(r.thrust - previous.thrust) <= rate.thrust_step + 1e-9)
    assert r.limit_violation <= 1e-9


@pytest.mark.parametrize("options, field", [({"solver": "snopt"}, "solver"), ({"qp_options": {"dt": 0.01}}, "dt"),
                                            ({"dt": 0.0}, "dt"), ({"refine": "yes"}, "refine")])
def test_bad_options_name_the_field(options, field):
    with pytest.raises(ValueError, match=field):
        make_allocator("exact", PARAMS, **options)


#: Just past the exact model's rim (a box demand of the benchmark, seed 0, depth 0.9997 of the paper
#: model's attainable set): the weighted optimum leaves 6e-3 relative error, all in Fx and Fy.
PAST_THE_RIM = [-11.499, -7.838, 17.447, -0.222, 0.213, -0.521]


def test_refinement_meets_a_demand_just_past_the_exact_rim(exact, effectiveness):
    strict = make_allocator("exact", PARAMS, refine=False).allocate(PAST_THE_RIM)
    assert strict.status is Status.DEGRADED and 1e-3 < strict.relative_wrench_error() < 1e-2
    assert np.max(np.abs(strict.wrench_unallocated[2:])) < 1e-4  # the shortfall went to Fx, Fy (priorities)
    r = exact.allocate(PAST_THE_RIM)
    assert r.status is Status.OK and r.extras["refined"]
    assert r.relative_wrench_error() <= 1e-3 and r.limit_violation <= 1e-9
    # the achieved wrench is the exact model's, evaluated independently of the allocator's Function
    s = effectiveness.default_lengths()
    assert np.allclose(np.asarray(effectiveness.wrench_from_forces_exact(r.forces_flat, s)).reshape(6),
                       r.wrench_achieved, atol=1e-12)


def test_refinement_leaves_clearly_unattainable_demands_to_the_priorities(exact):
    r = exact.allocate([30.0, 0.0, 20.0, 0.0, 0.0, 0.0])
    assert r.status is Status.DEGRADED and not r.extras["refined"]


def test_a_stalled_first_solve_is_retried_instead_of_falling_back(exact):
    # IPOPT's monotone barrier update stops at max_iter on this unattainable demand (benchmark box,
    # seed 0); the adaptive one solves it, so the result is a degraded allocation, not the fallback.
    r = exact.allocate([-2.3022, -8.2208, 3.0975, 0.12269, -0.00958, -0.54754])
    assert r.status is Status.DEGRADED and r.extras["retried"]
    assert r.limit_violation <= 1e-9
    assert np.max(np.abs(r.wrench_unallocated[3:5])) < 1e-3  # roll and pitch kept first
