"""The exact levels (qp priorities="levels") and their single-precision C core (issue 15).

Python: a level that can be met is met exactly (the min-norm forces of A f = w in the polytope on an
attainable demand), the moments keep their priority over the forces. C: the float32 build's solver
core is single precision and equals the Python twin (statuses, forces within max(1e-3 rel, 5 mN), no
limit broken in a double check), under ASan too, and on the Cortex-M4F under QEMU as on the host."""

from __future__ import annotations

import shutil

import daqp
import numpy as np
import pytest

from flexbee_opt.allocation import make_allocator
from flexbee_opt.allocation.limits import limit_violation
from flexbee_opt.analysis.wrench_tolerance import wrench_met
from flexbee_opt.codegen import generate_allocator, write_demo_demands
from flexbee_opt.codegen import toolchain as tc
from flexbee_opt.codegen.generator import count_sets
from flexbee_opt.codegen.output import read_manifest

STATUS_CODE = {"ok": 0, "degraded": 1, "fallback": 2}
needs_cc = pytest.mark.skipif(shutil.which("cc") is None or shutil.which("make") is None,
                              reason="needs a host C compiler and make")
#: Demands of the instruction counters' seeded sets (independent box demands, a controller-like walk).
N_BOX, N_WALK = 150, 100
#: Hover, more thrust than four fans give, a downward force, a large yaw moment, Fx beyond reach, and
#: demands far beyond anything attainable (clipped by qp.demand_cap before solving).
EDGE_DEMANDS = np.array([[0, 0, 11.76, 0, 0, 0], [0, 0, 40, 0, 0, 0], [0, 0, -12, 0, 0, 0], [0, 0, 12, 0, 0, 0.5],
                         [12, 0, 12, 0.3, 0, 0], [30, 30, 5, 1, 1, 1], [1e5, 0, 1e5, 0, 0, 1e4],
                         [-3e4, 2e4, -1e5, 5e3, 0, 0]])

#: An attainable demand the levels meet only thanks to the fine near-miss passes (index 138 of the allocation
#: benchmark's attainable box set; test_levels_meet_a_demand_just_within_reach_to_its_least_squares).
NEAR_MISS_DEMAND = np.array([-3.460280517, -6.2232754267, 24.2948626522, 0.1278311095, -0.080051344, 0.0890262398])


@pytest.fixture(scope="module")
def levels():
    return make_allocator("qp", priorities="levels")


@pytest.fixture(scope="module")
def seeded(levels):
    sets = count_sets(levels.params)
    wrenches = np.vstack([sets["box"][:N_BOX], sets["walk"][-N_WALK:]])
    return wrenches, [levels.allocate(w) for w in wrenches]


def forces_agree(c_forces, py_forces) -> np.ndarray:
    tolerance = np.maximum(1e-3 * np.abs(py_forces).max(axis=1, keepdims=True), 5e-3)
    return (np.abs(c_forces - py_forces) <= tolerance).all(axis=1)


def test_levels_meet_an_attainable_demand_exactly_with_the_min_norm_forces(levels, seeded):
    # cross-check with one LDP: min |f|^2 subject to A f = w (unit rows, hard) and the polytope
    wrenches, results = seeded
    hierarchy = levels.hierarchy
    rows = np.vstack([hierarchy.hard_rows, hierarchy.wrench_rows])
    weighted = make_allocator("qp")
    checked = 0
    for w, r in zip(wrenches, results):
        if weighted.allocate(w).status.value != "ok" or r.extras.get("backend") == "presolve":
            continue
        t = hierarchy.targets(w)
        upper = np.concatenate([hierarchy.hard_upper, t])
        lower = np.concatenate([np.full(len(hierarchy.hard_upper), -1e30), t])
        x, _, flag, _ = daqp.solve(np.eye(12), np.zeros(12), rows, upper, lower,
                                   np.zeros(len(upper), dtype=np.int32), primal_tol=1e-9)
        assert flag in (1, 2)  # attainable in the polytope
        assert r.status.value == "ok"
        # the met levels are held within their 1e-5 slab, so the forces are the LDP's to about that
        assert np.abs(r.forces_flat - np.asarray(x)).max() <= 1e-3
        assert np.abs(hierarchy.wrench_rows @ r.forces_flat - t).max() <= 3e-5
        checked += 1
    assert checked >= 5


def test_levels_keep_the_moments_first(levels, seeded):
    # where the demand cannot be met, the moments give way last: no less met than by the weighted qp
    # (whose moments weigh only ~10x Fz per newton at the nozzle), and no worse than the strict hierarchy
    # by more than the soft rows' trade-off
    wrenches, results = seeded
    weighted = [make_allocator("qp").allocate(w) for w in wrenches]
    strict = [make_allocator("qp", priorities="hierarchy").allocate(w) for w in wrenches]

    def moment_error(rs):
        return np.array([np.linalg.norm(r.wrench_unallocated[3:]) for r in rs])

    assert np.all(moment_error(results) <= moment_error(weighted) + 1e-4)
    assert np.all(moment_error(results) <= moment_error(strict) + 2e-4)
    assert np.sum(moment_error(results) < moment_error(weighted) - 1e-2) >= 5
    assert all(r.status.value != "fallback" for r in results)


@needs_cc
def test_float32_levels_build_a_single_precision_core_equal_to_the_python_twin(tmp_path, levels, seeded):
    wrenches, results = seeded
    project = generate_allocator(tmp_path / "levels_float", float32=True, priorities="levels")
    assert project.tables.single_precision_core
    assert read_manifest(project.path)["solver_core"] == "float"
    assert "-DDAQP_SINGLE_PRECISION" in (project.path / "Makefile").read_text()
    tc.make(project.path)
    c = tc.run_harness(project.path, wrenches)
    py_status = np.array([STATUS_CODE[r.status.value] for r in results])
    py_forces = np.array([r.forces_flat for r in results])
    assert np.mean(c.status == py_status) >= 0.995  # issue 15's target (measured: all equal)
    agree = forces_agree(c.forces, py_forces)
    assert np.mean(agree) >= 0.995  # measured: all of the 300 box and 300 walk demands, 999 of 1000 others
    assert np.abs(c.forces - py_forces).max() <= 0.02  # measured at most 0.01 N
    assert not np.any(c.status == STATUS_CODE["fallback"])
    # kept inside the limits: checked in double
    assert max(limit_violation(f, levels.limits) for f in c.forces) <= 1e-6
    # the working set stays within its static buffers (the structured search refuses to overflow them)
    tc.make(project.path, "sanitize")
    sanitized = tc.run_harness(project.path, wrenches, harness=tc.ASAN_HARNESS)
    np.testing.assert_array_equal(sanitized.status, c.status)
    # far beyond the attainable set too (the soft levels' rho grows with such targets: qp_hierarchy level_rho)
    # a demand within reach of being met (the fine near-miss passes; test below) is met by the float C too
    near = tc.run_harness(project.path, NEAR_MISS_DEMAND[None, :])
    assert near.status[0] == STATUS_CODE["ok"]
    assert wrench_met(NEAR_MISS_DEMAND, levels.effectiveness.matrix_paper @ near.forces[0])
    edge = tc.run_harness(project.path, EDGE_DEMANDS)
    edge_py = [levels.allocate(w) for w in EDGE_DEMANDS]
    np.testing.assert_array_equal(edge.status, [STATUS_CODE[r.status.value] for r in edge_py])
    assert forces_agree(edge.forces, np.array([r.forces_flat for r in edge_py])).all()
    # the double build of the same formulation is the twin to round-off
    double = generate_allocator(tmp_path / "levels_double", priorities="levels")
    assert not double.tables.single_precision_core
    tc.make(double.path)
    d = tc.run_harness(double.path, wrenches)
    np.testing.assert_array_equal(d.status, py_status)
    assert np.abs(d.forces - py_forces).max() <= 1e-6
    # the weighted float32 build keeps the double core (cond P ~4e8)
    assert not generate_allocator(tmp_path / "weighted_float", float32=True).tables.single_precision_core


@needs_cc
def test_levels_near_calls_start_at_the_first_unmet_level_with_the_same_answers(tmp_path, levels, seeded):
    # A controller's walk: a near call holds the levels the last one met at their targets and solves the
    # first one it could not meet at once, from the working set that level ended with (one LDP instead of
    # one a level, retried level by level if the guess fails); a far call guesses that only the last
    # level cannot be met. History-free (cold) and warm builds give the Python twin's answers, and the
    # warm build needs far fewer iterations on the walk.
    wrenches, results = seeded
    walk = slice(N_BOX, None)
    py_status = np.array([STATUS_CODE[r.status.value] for r in results])
    py_forces = np.array([r.forces_flat for r in results])
    runs = {}
    for warm in (True, False):
        project = generate_allocator(tmp_path / f"levels_{warm}", float32=True, priorities="levels", warm_start=warm)
        tc.make(project.path)
        runs[warm] = tc.run_harness(project.path, wrenches)
        assert np.mean(runs[warm].status == py_status) >= 0.995
        assert np.mean(forces_agree(runs[warm].forces, py_forces)) >= 0.995
        assert not np.any(runs[warm].status == STATUS_CODE["fallback"])
    # the walk demands the twin cannot meet fully: the warm build's near calls skip the levels met
    unmet = py_status[walk] == STATUS_CODE["degraded"]
    assert unmet.sum() >= 50
    warm_iterations, cold_iterations = runs[True].iterations[walk][unmet], runs[False].iterations[walk][unmet]
    assert np.median(warm_iterations) * 5 <= np.median(cold_iterations)  # measured: 1 against 19


@needs_cc
def test_two_sided_rows_changing_side_give_the_same_optimum_in_fewer_iterations(tmp_path, levels, seeded):
    # The fifth DAQP patch (FB_FLIP_TWO_SIDED): a wrench row whose multiplier reaches zero changes side
    # instead of leaving the working set. Each LDP is strictly convex, so the path changes, not the
    # answer: the double build with and without the patch gives the same forces to round-off and the
    # twin's statuses, and with it fewer iterations on the box demands.
    wrenches, results = seeded
    box = wrenches[:N_BOX]
    runs = {}
    for flip in (1, 0):
        project = generate_allocator(tmp_path / f"levels_flip_{flip}", priorities="levels")
        tc.make(project.path, f"CPPFLAGS_ALL=-I. -Idaqp -DDAQP_STRUCTURED_M -DFB_FLIP_TWO_SIDED={flip}")
        runs[flip] = tc.run_harness(project.path, box)
    np.testing.assert_array_equal(runs[1].status, [STATUS_CODE[r.status.value] for r in results[:N_BOX]])
    np.testing.assert_array_equal(runs[1].status, runs[0].status)
    assert np.abs(runs[1].forces - runs[0].forces).max() <= 1e-9  # measured 3e-13 N on 300 box demands
    assert runs[1].iterations.sum() < runs[0].iterations.sum()  # measured 8276 against 8842 on 300


@needs_cc
def test_start_factored_by_blocks_gives_the_row_by_row_answers(tmp_path, levels, seeded):
    # The start's LDL' by blocks (FB_BLOCK_START, flexbee_alloc.c): a start that begins with the wrench
    # rows copies their factorisation (formed when generating as the core forms it row by row), and a
    # restart whose rows only changed rho (the near-miss passes, the hard attempt after a soft LDP) updates
    # it by rank-one changes instead of adding its rows again. The same LDL' up to round-off, so the same
    # answers; and the core's products straight from the generated rows' nonzeros (FB_ROW_PRODUCTS) are
    # the same numbers as through the row buffers.
    wrenches, results = seeded
    box = wrenches[:N_BOX]
    py_status = np.array([STATUS_CODE[r.status.value] for r in results[:N_BOX]])
    single = "-I. -Idaqp -DDAQP_STRUCTURED_M -DDAQP_SINGLE_PRECISION"
    runs = {}
    for name, float32, flags in (("blocks", True, ""), ("rows", True, "-DFB_BLOCK_START=0"),
                                 ("buffers", True, "-DFB_BLOCK_START=0 -DFB_ROW_PRODUCTS=0"),
                                 ("double blocks", False, ""), ("double rows", False, "-DFB_BLOCK_START=0")):
        project = generate_allocator(tmp_path / name.replace(" ", "_"), float32=float32, priorities="levels")
        tc.make(project.path, f"CPPFLAGS_ALL={single if float32 else '-I. -Idaqp -DDAQP_STRUCTURED_M'} {flags}")
        runs[name] = tc.run_harness(project.path, box)
    np.testing.assert_array_equal(runs["rows"].forces, runs["buffers"].forces)
    np.testing.assert_array_equal(runs["rows"].iterations, runs["buffers"].iterations)
    for blocks, rows, tolerance in (("blocks", "rows", 2e-3), ("double blocks", "double rows", 1e-9)):
        np.testing.assert_array_equal(runs[blocks].status, py_status)
        np.testing.assert_array_equal(runs[blocks].status, runs[rows].status)
        # measured on the counters' 300 box demands: float 4.7e-4 N (the float core's round-off through
        # another path), double 4e-13 N
        assert np.abs(runs[blocks].forces - runs[rows].forces).max() <= tolerance
        assert abs(int(runs[blocks].iterations.sum()) - int(runs[rows].iterations.sum())) <= 0.02 * runs[rows].iterations.sum()


@needs_cc
def test_host_loops_and_scan_shortcuts_give_the_same_numbers(tmp_path, levels, seeded):
    # The second host round (docs/codegen.md) changes how the numbers are computed, not the numbers: the
    # backward substitution vectorised on an x86-64 host (DAQP_HOST_VECTORIZE, each entry's operations as
    # the scalar loop) and the structured search's shortcuts (FB_SCAN_SHORTCUTS: a quadrant's facet from
    # three projections, the cap candidates skipped inside the sphere their rows hold). Built without
    # them, the float levels build gives the same statuses, forces and iterations on the seeded demands and
    # the edge demands, and both are the twin's statuses.
    wrenches, results = seeded
    demands = np.vstack([wrenches, EDGE_DEMANDS])
    py_status = np.array([STATUS_CODE[r.status.value] for r in results])
    single = "-I. -Idaqp -DDAQP_STRUCTURED_M -DDAQP_SINGLE_PRECISION"
    runs = {}
    for name, flags in (("shortcuts", ""), ("plain", "-DFB_SCAN_SHORTCUTS=0 -DDAQP_HOST_VECTORIZE=")):
        project = generate_allocator(tmp_path / name, float32=True, priorities="levels")
        tc.make(project.path, f"CPPFLAGS_ALL={single} {flags}")
        runs[name] = tc.run_harness(project.path, demands)
    np.testing.assert_array_equal(runs["shortcuts"].status, runs["plain"].status)
    np.testing.assert_array_equal(runs["shortcuts"].forces, runs["plain"].forces)
    np.testing.assert_array_equal(runs["shortcuts"].iterations, runs["plain"].iterations)
    assert (runs["shortcuts"].iterations[:len(wrenches)] > 0).sum() > len(wrenches) // 2  # mostly QP calls
    np.testing.assert_array_equal(runs["shortcuts"].status[:len(wrenches)], py_status)


@pytest.mark.parametrize("facets, cap_rings", [(8, 1), (12, 3), (16, 5)])
def test_cap_sphere_of_the_search_lies_inside_every_cap_row(facets, cap_rings):
    # structured_m.h skips a nozzle's cap candidates when its (projection, f_z) lies inside the sphere of
    # radius^2 = min_g rhs_g^2 / (radial_g^2 + vertical_g^2) over the cap groups: by Cauchy-Schwarz no cap
    # row is violated there. Checked against all the polytope's cap rows: forces anywhere on that sphere
    # (with the projection p <= |f_xy|) break none, and the sphere is the largest such: just outside it,
    # along the binding row's normal, that row is broken.
    from flexbee_opt.codegen import AllocatorTables

    tables = AllocatorTables.from_params(facets=facets, cap_rings=cap_rings)
    sector, rows, rhs = tables.sector, tables.nozzle_rows, tables.nozzle_rhs
    caps = slice(facets, None)  # the groups after the cone
    bounds = sector.rhs[1:] ** 2 / (sector.radial[1:] ** 2 + sector.vertical[1:] ** 2)
    radius = np.sqrt(bounds.min())
    assert np.all(sector.rhs[1:] > 0) and 0.5 * tables.thrust_max < radius <= tables.thrust_max
    rng = np.random.default_rng(5)
    directions = rng.normal(size=(4000, 3))
    on_sphere = radius * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    assert (on_sphere @ rows[caps].T - rhs[caps]).max() <= 1e-12
    g = 1 + int(np.argmin(bounds))
    normal = np.array([sector.radial[g] * sector.directions[0, 0], sector.radial[g] * sector.directions[0, 1],
                       sector.vertical[g]])
    outside = 1.001 * radius * normal / np.linalg.norm(normal)
    assert rows[g * facets] @ outside - rhs[g * facets] > 0


def test_wrench_rows_factor_is_the_ldl_of_their_products(tmp_path):
    # The numbers the block start copies (generator.wrench_factor): the LDL' of the wrench rows' M M' as the
    # core forms it in its own precision. Cross-checks: the rows are unit rows (scaled M), so the products'
    # diagonal is 1; L D L' gives back M M' in double to the core's precision; D is the Cholesky factor's
    # squared diagonal; the double build's numbers are the exact LDL' to round-off.
    from flexbee_opt.codegen.generator import wrench_factor, wrench_gram

    for float32, tolerance in ((True, 2e-6), (False, 1e-13)):
        tables = generate_allocator(tmp_path / f"factor_{float32}", float32=float32, priorities="levels").tables
        rows = np.asarray(tables.M[-6:], dtype=float)
        products = rows @ rows.T
        np.testing.assert_allclose(np.diag(products), 1.0, atol=1e-12)
        np.testing.assert_allclose(wrench_gram(tables).reshape(6, 6), products, atol=tolerance)
        packed, pivots = wrench_factor(tables)
        lower = np.zeros((6, 6))
        for k in range(6):
            lower[k, :k + 1] = packed[k * (k + 1) // 2:k * (k + 1) // 2 + k + 1]
        np.testing.assert_array_equal(np.diag(lower), 1.0)
        np.testing.assert_allclose(lower @ np.diag(pivots) @ lower.T, products, atol=5 * tolerance)
        np.testing.assert_allclose(pivots, np.diag(np.linalg.cholesky(products)) ** 2, rtol=20 * tolerance)
        assert pivots.min() >= tables.settings.pivot_tol  # else DAQP would reorder them: no block start


@pytest.mark.skipif(not tc.have_m4_tools(), reason="needs arm-none-eabi-gcc and qemu-system-arm")
def test_float32_levels_core_on_the_cortex_m4f_prints_the_host_statuses(tmp_path, levels):
    project = generate_allocator(tmp_path / "levels_m4", float32=True, priorities="levels")
    seeded = count_sets(levels.params)["box"][:40]
    write_demo_demands(project.path, seeded)
    tc.make(project.path, "host", "m4")
    m4 = tc.run_m4(project.path)
    host = tc.run_harness(project.path, seeded)
    np.testing.assert_array_equal(m4.status, host.status)
    assert len(set(host.status)) >= 2
    scale = np.maximum(1.0, np.abs(host.forces).max(axis=1, keepdims=True))
    assert (np.abs(m4.forces - host.forces) / scale).max() <= 1e-3
    counts = tc.count_instructions(project.path, "m4")
    assert [(line["target"], line["precision"], line["set"]) for line in counts.sets] == [
        ("m4f", "float32", "box"), ("m4f", "float32", "walk")]


def true_set_support(c, thrust_max, alpha_max):
    """NumPy mirror of the C's fb_nozzle_support: max c . f over {|f| <= T_max, tilt <= alpha_max}."""
    horizontal, norm = np.hypot(c[0], c[1]), np.linalg.norm(c)
    if c[2] >= norm * np.cos(alpha_max):
        return thrust_max * norm
    return max(0.0, thrust_max * (c[2] * np.cos(alpha_max) + horizontal * np.sin(alpha_max)))


def targets_cannot_be_met(hierarchy, problem, targets, offsets) -> bool:
    """NumPy mirror of the C's fb_targets_cannot_be_met for levels 1-2 (the moments, then Fz)."""
    rows = hierarchy.wrench_rows[:4]
    before = targets[:3] @ rows[:3]
    before_sq = float(targets[:3] @ targets[:3])
    margin = lambda y, t: abs(y) * (hierarchy.met_slab + 1e-4 * (4 * problem.thrust_max + abs(t)))
    slack_before = sum(margin(t, t) for t in targets[:3])
    for k in offsets:
        y = targets[3] + k * np.sqrt(before_sq)
        c = before + y * rows[3]
        most = sum(true_set_support(c[3 * i:3 * i + 3], problem.thrust_max, problem.alpha_max) for i in range(4))
        if before_sq + y * targets[3] > 0 and most < before_sq + y * targets[3] - slack_before - margin(y, targets[3]):
            return True
    return False


def test_far_calls_targets_test_certifies_only_moments_and_fz_that_cannot_be_met(levels):
    # Before a far call's shortcut (moments and Fz held at their targets, Fx/Fy soft) the C tries three
    # Farkas vectors: y = the targets, and Fz's multiplier lowered by one and two |moment targets| (a Fz
    # too small for the moments: they need more thrust than it leaves). Any y is a valid certificate, so
    # every demand certified must have no force in the polytope meeting moments and Fz (the hard LDP in
    # double is infeasible), and the lowered multipliers must certify demands y = t misses.
    hierarchy, problem = levels.hierarchy, levels.problem
    wrenches = count_sets(levels.params)["box"]
    rows = np.vstack([hierarchy.hard_rows, hierarchy.wrench_rows[:4]])
    certified = {offsets: 0 for offsets in ((0,), (0, -1, -2))}
    for w in wrenches:
        targets = hierarchy.targets(w)
        upper = np.concatenate([hierarchy.hard_upper, targets[:4] + hierarchy.met_slab])
        lower = np.concatenate([np.full(len(hierarchy.hard_upper), -1e30), targets[:4] - hierarchy.met_slab])
        _, _, flag, _ = daqp.solve(np.eye(12), np.zeros(12), rows, upper, lower,
                                   np.zeros(len(upper), dtype=np.int32), primal_tol=1e-9)
        for offsets in certified:
            if targets_cannot_be_met(hierarchy, problem, targets, offsets):
                assert flag == -1  # infeasible: the certificate was right
                certified[offsets] += 1
    assert certified[(0, -1, -2)] >= 3 * certified[(0,)] >= 30  # measured in the C: 56 against 12 of 300


def test_levels_meet_a_demand_just_within_reach_to_its_least_squares(levels, monkeypatch):
    # An attainable demand (the exact SOCP says so) whose Fx/Fy the levels meet only to the soft level's
    # least squares: after the near-miss passes its miss (84 mN) is within a few tolerances, and the fine
    # passes (qp_hierarchy within_reach) bring it within the benchmarks' 1e-3 (25 mN), as the weighted qp
    # meets it; without them it stays degraded. Index 138 of the allocation benchmark's attainable box set.
    from flexbee_opt.allocation import qp_hierarchy
    from flexbee_opt.analysis.attainable import AttainabilityProblem, AttainabilitySolver, Verdict

    w = NEAR_MISS_DEMAND
    assert AttainabilitySolver(AttainabilityProblem.from_params(levels.params)).check(w).verdict is Verdict.ATTAINABLE
    paper = levels.effectiveness.matrix_paper
    result = levels.allocate(w)
    assert result.status.value == "ok" and wrench_met(w, paper @ result.forces_flat)
    assert wrench_met(w, paper @ make_allocator("qp").allocate(w).forces_flat)
    monkeypatch.setattr(qp_hierarchy, "NEAR_MISS_REACH", 0.0)
    without = make_allocator("qp", priorities="levels").allocate(w)
    assert not wrench_met(w, paper @ without.forces_flat)
    assert np.linalg.norm((paper @ without.forces_flat - w)[:2]) > 3 * np.linalg.norm((paper @ result.forces_flat - w)[:2])
