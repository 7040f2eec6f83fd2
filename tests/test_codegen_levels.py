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
