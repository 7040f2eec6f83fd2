"""The constrained QP allocator: pinv where nothing saturates, limits always held, priorities, back-ends."""

import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flexbee_opt import FlexbeeParams
from flexbee_opt.allocation import (
    AllocatorNotFound,
    BackendNotFound,
    RateLimits,
    Status,
    available_backends,
    limit_violation,
    make_allocator,
)
from flexbee_opt.allocation.qp_backends import QPSolution
from flexbee_opt.allocation.qp_problem import AllocationQP, nozzle_polytope, polytope_vertices

PARAMS = FlexbeeParams()
MG = PARAMS.mass * PARAMS.gravity
HOVER = np.array([0.0, 0.0, MG, 0.0, 0.0, 0.0])
LIMIT_TOLERANCE = 1e-9  # N: "never breaks a limit", to round-off


@pytest.fixture(scope="module")
def pinv():
    return make_allocator("pinv", PARAMS)


@pytest.fixture(scope="module")
def qp():
    return make_allocator("qp", PARAMS)


@pytest.fixture(scope="module")
def qp_solver_only():
    """The QP solved by the default back-end every time (no presolve shortcut)."""
    return make_allocator("qp", PARAMS, presolve=False)


def demands_near_hover(seed, n, scale=(4, 4, 4, 0.2, 0.2, 0.2)):
    rng = np.random.default_rng(seed)
    return HOVER + rng.uniform(-1, 1, (n, 6)) * np.array(scale)


def demands_saturating(seed, n):
    """A box well beyond what pinv keeps within limits: many limits active, some demands unattainable."""
    rng = np.random.default_rng(seed)
    return HOVER + np.array([0, 0, 4, 0, 0, 0]) + rng.uniform(-1, 1, (n, 6)) * np.array([12, 12, 16, 0.6, 0.6, 0.6])


def test_inner_polytope_lies_inside_the_true_limits():
    """Every vertex of the nozzle polytope is on |f| = T_max inside the cone; points inside it break nothing."""
    G, h = nozzle_polytope(PARAMS.alpha_max, PARAMS.thrust_max, 16, 3)
    vertices = polytope_vertices(PARAMS.alpha_max, PARAMS.thrust_max, 16, 3)
    assert np.max(vertices @ G.T - h) < 1e-12
    assert np.allclose(np.linalg.norm(vertices, axis=1), PARAMS.thrust_max)
    rng = np.random.default_rng(0)
    points = rng.uniform([-6, -6, 0], [6, 6, 8.5], (100_000, 3))
    inside = points[np.all(points @ G.T <= h, axis=1)]
    assert len(inside) > 10_000
    four = np.zeros((len(inside), 12))
    for i in range(4):
        four[:, 3 * i:3 * i + 3] = inside
    limits = make_allocator("pinv", PARAMS).limits
    assert max(limit_violation(f, limits) for f in four[::20]) == 0.0


def test_qp_equals_pinv_when_nothing_saturates(pinv, qp, qp_solver_only):
    """When A+ w lies inside the polytope it is the QP's optimum: the solver itself must return it."""
    checked = 0
    for w in demands_near_hover(1, 60):
        reference = pinv.allocate(w)
        if qp.problem.violation(reference.forces_flat) > 0:
            continue
        checked += 1
        solved = qp_solver_only.allocate(w)
        assert np.max(np.abs(solved.forces - reference.forces)) < 1e-7  # N; DAQP at P's condition 4e8
        assert solved.status is Status.OK
        presolved = qp.allocate(w)
        assert np.array_equal(presolved.forces, reference.forces)
    assert checked >= 30


def test_commands_reproduce_the_achieved_wrench(effectiveness, pinv, qp):
    """(alpha, beta, thrust) of the result through the paper model give the reported achieved wrench."""
    for w in np.vstack([demands_near_hover(2, 10), demands_saturating(3, 10)]):
        for allocator in (pinv, qp):
            r = allocator.allocate(w)
            wrench = np.asarray(effectiveness.wrench_from_commands_paper(r.alpha, r.beta, r.thrust)).reshape(6)
            assert np.allclose(wrench, r.wrench_achieved, atol=1e-9)
            assert np.allclose(r.wrench_achieved + r.wrench_unallocated, w)


wrench_component = st.one_of(
    st.floats(-50, 50, allow_nan=False),
    st.floats(-1e6, 1e6, allow_nan=False),
    st.floats(-1e-9, 1e-9, allow_nan=False),
    st.sampled_from([0.0, 1e300, -1e300]),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(wrench_component, min_size=6, max_size=6))
def test_qp_never_breaks_a_limit(qp, wrench):
    r = qp.allocate(wrench)
    assert r.status in (Status.OK, Status.DEGRADED), r.message
    assert r.limit_violation <= LIMIT_TOLERANCE
    assert np.all(np.isfinite(r.forces)) and np.all(np.isfinite(r.ropes)) and np.all(np.isfinite(r.omega))
    assert np.isfinite(r.relative_wrench_error())


def test_unattainable_fx_degrades_along_the_priorities(qp):
    """30 N sideways at Fz = 20 N cannot be met: the shortfall stays in Fx, the moments and Fz hold."""
    r = qp.allocate([30.0, 0.0, 20.0, 0.0, 0.0, 0.0])
    assert r.status is Status.DEGRADED
    error = r.wrench_unallocated
    assert error[0] > 15.0
    assert np.max(np.abs(error[3:])) < 1e-3  # N m
    assert abs(error[2]) < 1e-2 and abs(error[1]) < 1e-9  # N
    assert r.limit_violation <= LIMIT_TOLERANCE


def test_unattainable_fz_keeps_the_moments(qp):
    """More than 4 T_max upward: the QP gives all it has, straight and level."""
    r = qp.allocate([0.0, 0.0, 40.0, 0.0, 0.0, 0.0])
    assert r.status is Status.DEGRADED
    assert r.wrench_achieved[2] == pytest.approx(4 * PARAMS.thrust_max, abs=1e-6)
    assert np.max(np.abs(r.wrench_achieved[3:])) < 1e-9


def test_pinv_breaks_a_limit_that_qp_keeps_while_meeting_the_demand(pinv, qp):
    w = [8.0, 0.0, MG, 0.0, 0.0, 0.3]  # sideways force with yaw moment at hover thrust
    paper = pinv.allocate(w)
    constrained = qp.allocate(w)
    assert paper.limit_violation > 1.0  # N beyond the tilt cone
    assert constrained.limit_violation <= LIMIT_TOLERANCE
    assert constrained.status is Status.OK
    assert constrained.relative_wrench_error() < 3e-4  # the regulariser's trade, rho |N f| / W_Fx


def test_rate_limits_hold_between_calls():
    """With dt, each nozzle's thrust and tilt vector move no more than the fan and servos can."""
    dt = 0.01
    allocator = make_allocator("qp", PARAMS, dt=dt)
    rate = RateLimits.from_params(PARAMS, dt)
    previous = allocator.allocate(HOVER)
    for w in [[6, 0, MG, 0, 0, 0.3], [-6, 3, 18, 0.2, 0, 0], [0, 0, 25, 0, 0, 0]]:
        r = allocator.allocate(w, previous=previous)
        tilt = -r.alpha[:, None] * np.column_stack([np.cos(r.beta), np.sin(r.beta)])
        tilt_prev = -previous.alpha[:, None] * np.column_stack([np.cos(previous.beta), np.sin(previous.beta)])
        assert np.all(np.abs(r.thrust - previous.thrust) <= rate.thrust_step + 1e-9)
        assert np.all(np.linalg.norm(tilt - tilt_prev, axis=1) <= rate.tilt_step + 1e-9)
        assert r.status is Status.DEGRADED  # a step this large cannot be met in one period
        previous = r
    # given time (many periods) the demand is reached
    for _ in range(200):
        previous = allocator.allocate([6, 0, MG, 0, 0, 0.3], previous=previous)
    assert previous.status is Status.OK


def kkt_residual(allocator, wrench, forces, previous=None) -> tuple[float, int]:
    """(relative stationarity residual, active constraints) of ``forces`` for the allocation QP.

    The QP is convex, so f is its minimiser iff some multipliers lambda >= 0 on the active rows of
    C f <= d (polytope G f <= h and the bounds) give P f + q + C_A' lambda = 0. The best lambda >= 0
    is a bounded least-squares problem (BVLS), solved apart from any QP back-end; the residual is
    relative to |q|. Active: slack below 1e-7 N (the solutions' slacks are 1e-15 or above 3e-3 N).
    """
    problem = allocator.problem
    lower, upper, _ = allocator.bounds(previous)
    seen = np.clip(wrench, -allocator.demand_cap, allocator.demand_cap)  # the demand the solver is given
    gradient = problem.P @ forces + problem.q(seen)
    rows = np.vstack([problem.G, np.eye(12), -np.eye(12)])
    slack = np.concatenate([problem.h, upper, -lower]) - rows @ forces
    assert slack.min() > -1e-9  # feasible
    active = rows[slack < 1e-7]
    if len(active) == 0:
        return float(np.linalg.norm(gradient) / np.linalg.norm(problem.q(seen))), 0
    multipliers = lsq_linear(active.T, -gradient, bounds=(0.0, np.inf), method="bvls", tol=1e-14).x
    residual = np.linalg.norm(active.T @ multipliers + gradient)
    return float(residual / np.linalg.norm(problem.q(seen))), len(active)


@pytest.mark.parametrize("rate_limited", [False, True])
def test_default_backend_meets_the_optimality_conditions(rate_limited):
    """The default back-end (DAQP) checked against the KKT conditions of the QP, not against itself:
    stationarity holds to 1e-12 of |q| with non-negative multipliers on the active limits, on demands
    that activate a dozen limits or more (the rate box among them); a point just off the optimum fails it."""
    allocator = make_allocator("qp", PARAMS, presolve=False, dt=0.01 if rate_limited else None)
    previous = allocator.allocate(HOVER) if rate_limited else None
    most_active = 0
    for w in demands_saturating(4, 25):
        solution = allocator.solve_forces(w, previous)
        assert solution.solved, solution.message
        residual, active = kkt_residual(allocator, w, solution.forces, previous)
        assert residual < 1e-12, (w, active)
        most_active = max(most_active, active)
        # control: 0.1 % of the way toward straight hover thrust (inside every limit) is not optimal
        inside = np.tile([0.0, 0.0, MG / 4], 4)
        off, _ = kkt_residual(allocator, w, 0.999 * solution.forces + 0.001 * inside, previous)
        assert off > 1e-6
    assert most_active >= 12  # as many active limits as forces: vertices, not only faces


@pytest.mark.parametrize("backend", ["qpsolvers:daqp", "qrqp"])
def test_active_set_backends_agree_with_the_default(qp_solver_only, backend):
    """Active-set solvers find the same vertex of the same QP: forces agree to 1e-6 N (qpsolvers:daqp
    is DAQP behind qpsolvers' dense interface; qrqp is CasADi's own active-set method)."""
    other = make_allocator("qp", PARAMS, backend=backend, presolve=False)
    agreed = 0
    for w in demands_saturating(4, 25):
        r = other.allocate(w)
        if backend == "qrqp" and r.status is Status.FALLBACK:
            continue  # qrqp fails on some degenerate vertices (docs/allocation.md); reported, not hidden
        reference = qp_solver_only.allocate(w)
        assert np.max(np.abs(r.forces - reference.forces)) < 1e-6
        agreed += 1
    assert agreed >= 5


@pytest.mark.parametrize("backend, settings", [
    ("osqp", {}),
    ("qpsolvers:clarabel", {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}),
])
def test_tolerance_backends_agree_in_objective(qp_solver_only, backend, settings):
    """OSQP (ADMM) and Clarabel (interior point) stop at a tolerance: where they report success the
    QP's objective agrees with DAQP's to 1e-5 (relative); where they fail it is a reported fallback.
    (Forces can differ more along the weakly regularised null space; docs/allocation.md.)"""
    other = make_allocator("qp", PARAMS, backend=backend, backend_settings=settings, presolve=False)
    problem = qp_solver_only.problem
    agreed = 0
    for w in demands_saturating(5, 8):
        r = other.allocate(w)
        assert r.limit_violation <= LIMIT_TOLERANCE
        if r.status is Status.FALLBACK:
            assert r.message.startswith(backend)
            continue
        reference = qp_solver_only.allocate(w)
        j, j_ref = problem.objective(r.forces_flat, w), problem.objective(reference.forces_flat, w)
        assert j_ref - 1e-9 <= j <= j_ref + 1e-5 * max(1.0, j_ref)
        agreed += 1
    assert agreed >= 3


def test_solver_failure_falls_back_to_a_safe_command(monkeypatch):
    allocator = make_allocator("qp", PARAMS, presolve=False)

    def failing(q, lower, upper, x0):
        return QPSolution(x=np.full(12, np.nan), solved=False, iterations=3, message="test: forced failure")

    monkeypatch.setattr(allocator.backend, "solve", failing)
    r = allocator.allocate([1.0, 0.0, 30.0, 0.0, 0.0, 0.0])
    assert r.status is Status.FALLBACK and "forced failure" in r.message
    assert np.all(np.isfinite(r.forces)) and r.limit_violation == 0.0
    assert np.allclose(r.forces[:, :2], 0.0) and np.allclose(r.thrust, 30.0 / 4)  # straight, F_z shared


def test_real_solver_failure_is_reported():
    allocator = make_allocator("qp", PARAMS, backend="osqp", backend_settings={"max_iter": 1}, presolve=False)
    previous = make_allocator("qp", PARAMS).allocate(HOVER)
    r = allocator.allocate([10.0, 0.0, MG, 0.0, 0.3, 0.0], previous=previous)
    assert r.status is Status.FALLBACK and "osqp" in r.message
    assert np.array_equal(r.forces, previous.forces)  # the previous command was within limits


def test_unknown_names_list_what_is_available():
    with pytest.raises(AllocatorNotFound, match="available: exact, pinv, pinv-clip, qp"):
        make_allocator("lsq", PARAMS)
    with pytest.raises(BackendNotFound, match="daqp, osqp, qrqp"):
        make_allocator("qp", PARAMS, backend="gurobi")
    with pytest.raises(BackendNotFound, match="qpsolvers:"):
        make_allocator("qp", PARAMS, backend="qpsolvers:not-a-solver")
    assert "qpsolvers:daqp" in available_backends()


@pytest.mark.parametrize("options, field", [
    ({"facets": 6}, "facets"), ({"facets": 2.0}, "facets"), ({"cap_rings": 0}, "cap_rings"),
    ({"weights": (1, 1, 1, -1, 1, 1)}, "weights"), ({"weights": (1, 1, 1)}, "weights"),
    ({"regularisation": 0.0}, "regularisation"), ({"dt": -0.01}, "dt"), ({"dt": math.inf}, "dt"),
    ({"presolve": "yes"}, "presolve"),
])
def test_bad_options_name_the_field(options, field):
    with pytest.raises(ValueError, match=field):
        make_allocator("qp", PARAMS, **options)


@pytest.mark.parametrize("wrench", [[0, 0, math.nan, 0, 0, 0], [0, 0, math.inf, 0, 0, 0], [1, 2, 3], "hover",
                                    np.zeros((2, 6))])
def test_bad_wrench_raises(qp, wrench):
    with pytest.raises(ValueError, match="wrench"):
        qp.allocate(wrench)


def test_problem_objective_is_the_weighted_wrench_error():
    """1/2 f'Pf + q'f + const equals 1/2 |Af - w|_W^2 + rho/2 |N f|^2 at random points."""
    problem = AllocationQP.from_params(PARAMS)
    rng = np.random.default_rng(7)
    A = problem.A
    null = np.eye(12) - np.linalg.pinv(A) @ A
    for _ in range(5):
        f, w = rng.normal(size=12), rng.normal(size=6)
        expected = 0.5 * (A @ f - w) @ (problem.weights * (A @ f - w)) + 0.5 * problem.regularisation * f @ null @ f
        assert problem.objective(f, w) == pytest.approx(expected, rel=1e-9, abs=1e-9)


@pytest.fixture(scope="module")
def qp_rate_limited():
    return make_allocator("qp", PARAMS, dt=0.01)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.lists(st.floats(-40, 40, allow_nan=False), min_size=6, max_size=6), min_size=2, max_size=5))
def test_rate_limited_qp_stays_feasible_and_within_limits(qp_rate_limited, wrenches):
    """The rate box always contains the previous command, so the QP never becomes infeasible."""
    previous = qp_rate_limited.allocate(HOVER)
    for w in wrenches:
        r = qp_rate_limited.allocate(w, previous=previous)
        assert r.status in (Status.OK, Status.DEGRADED), r.message
        assert r.limit_violation <= LIMIT_TOLERANCE
        assert np.all(np.abs(r.thrust - previous.thrust) <= qp_rate_limited.rate_limits.thrust_step + 1e-9)
        previous = r


def test_osqp_prints_nothing_to_stdout(capfd):
    # At hover nothing is active, so OSQP's polish has no active set: OSQP 1.x then prints "Polishing
    # not needed" whatever verbose says (osqp/osqp#785), which corrupted the benchmark's JSON.
    allocator = make_allocator("qp", PARAMS, backend="osqp", presolve=False)
    r = allocator.allocate(HOVER)
    captured = capfd.readouterr()
    assert r.status is Status.OK and captured.out == ""
    print("stdout works again")  # sys.stdout was restored
    assert capfd.readouterr().out == "stdout works again\n"
