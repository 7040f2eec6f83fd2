"""The generated C allocator equals the Python ``qp`` allocator, has no heap, survives bad input and
sanitizers, and gives the same commands on a Cortex-M4F (QEMU mps2-an386) as on the host."""

from __future__ import annotations

import math
import re
import shutil
import subprocess

import numpy as np
import pytest

from flexbee_opt.allocation import make_allocator
from flexbee_opt.allocation.qp_problem import polytope_vertices
from flexbee_opt.cli import main as cli_main
from flexbee_opt.codegen import EMBEDDED_PROFILE, AllocatorTables, generate_allocator
from flexbee_opt.codegen import toolchain as tc
from flexbee_opt.codegen.generator import DEFAULT_DEMO_WRENCHES

STATUS_CODE = {"ok": 0, "degraded": 1, "fallback": 2}
HOVER = np.array([0.0, 0.0, 11.76, 0.0, 0.0, 0.0])
HALF_WIDTH = np.array([12.0, 12.0, 16.0, 0.6, 0.6, 0.6])
#: The reference: the Python qp allocator on the exact active-set back-end at the C's primal tolerance.
REFERENCE_OPTIONS = dict(backend="daqp", backend_settings={"primal_tol": 1e-9})

needs_cc = pytest.mark.skipif(shutil.which("cc") is None or shutil.which("make") is None,
                              reason="needs a host C compiler and make")


def seeded_demands(allocator, n_rays: int = 60, n_box: int = 120, seed: int = 5) -> np.ndarray:
    """Box demands, and along random rays from hover: deep inside, at the edge of and beyond the set."""
    rng = np.random.default_rng(seed)
    box = HOVER + rng.uniform(-1, 1, (n_box, 6)) * HALF_WIDTH
    directions = rng.normal(size=(n_rays, 6)) * HALF_WIDTH
    rays = []
    for d in directions:
        lo, hi = 0.0, 20.0  # bisect the largest attained multiple of d (status ok)
        for _ in range(18):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if allocator.allocate(HOVER + mid * d).status.value == "ok" else (lo, mid)
        rays += [HOVER + k * lo * d for k in (0.3, 0.97, 1.6)]
    return np.vstack([box, np.array(rays)])


@pytest.fixture(scope="module")
def reference():
    allocator = make_allocator("qp", **REFERENCE_OPTIONS)
    wrenches = seeded_demands(allocator)
    results = [allocator.allocate(w) for w in wrenches]
    return wrenches, results


@pytest.fixture(scope="module")
def double_project(tmp_path_factory):
    project = generate_allocator(tmp_path_factory.mktemp("alloc_double"))
    tc.make(project.path)
    return project


@pytest.fixture(scope="module")
def float_project(tmp_path_factory):
    project = generate_allocator(tmp_path_factory.mktemp("alloc_float"), float32=True)
    tc.make(project.path)
    return project


def stack(results, name):
    return np.array([np.asarray(getattr(r, name)).reshape(-1) for r in results])


def relative_error(c_values, py_values):
    scale = np.maximum(1.0, np.abs(py_values).max(axis=1, keepdims=True))
    return np.abs(c_values - py_values) / scale


def test_demands_cover_inside_edge_and_outside(reference):
    _, results = reference
    statuses = [r.status.value for r in results]
    presolved = sum(r.extras.get("backend") == "presolve" for r in results)
    solved_ok = sum(r.status.value == "ok" and r.extras.get("backend") == "daqp" for r in results)
    assert presolved >= 30 and solved_ok >= 30 and statuses.count("degraded") >= 30


@needs_cc
def test_compiles_with_werror_and_has_no_heap(double_project, tmp_path):
    # the build used -std=c99 -Wall -Wextra -Werror -O2 (-funroll-loops on daqp/); here every source with
    # exactly the flags, then: no heap anywhere, libm only
    sources = sorted(double_project.path.glob("*.c")) + sorted((double_project.path / "daqp").glob("*.c"))
    for source in sources:
        subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-I.", "-Idaqp", "-DDAQP_STRUCTURED_M",
                        "-c", str(source), "-o", str(tmp_path / (source.stem + ".o"))],
                       cwd=double_project.path, check=True, capture_output=True)
    for source in sources:
        assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", source.read_text()), source.name
    objects = sorted((double_project.path / "build" / "host").rglob("*.o"))
    undefined = set()
    for obj in objects:
        listing = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True, check=True).stdout
        undefined |= {line.split()[-1] for line in listing.splitlines() if line.strip()}
    external = {s for s in undefined if not s.startswith(("daqp_", "fb_", "reset_daqp", "ldp2qp", "flexbee_"))}
    assert external <= {"sqrt", "atan2", "sin", "cos", "sincos", "memset"}, external  # libm, libc memset


@needs_cc
def test_double_matches_python_qp(double_project, reference):
    wrenches, results = reference
    c = tc.run_harness(double_project.path, wrenches)
    np.testing.assert_array_equal(c.status, [STATUS_CODE[r.status.value] for r in results])
    assert np.abs(c.forces - stack(results, "forces")).max() <= 1e-6
    assert np.abs(c.ropes - stack(results, "ropes")).max() <= 1e-6
    assert relative_error(c.omega, stack(results, "omega")).max() <= 1e-6
    assert np.abs(c.servo - stack(results, "servo_angles")).max() <= 1e-4  # rope / 8 mm reel
    straight = stack(results, "alpha") < 1e-6  # beta of a straight nozzle is held, compared below
    assert np.abs(c.alpha - stack(results, "alpha")).max() <= 1e-6
    beta_gap = np.angle(np.exp(1j * (c.beta - stack(results, "beta"))))
    assert np.abs(beta_gap[~straight]).max() <= 1e-5


@needs_cc
def test_float32_matches_python_qp(float_project, reference):
    wrenches, results = reference
    c = tc.run_harness(float_project.path, wrenches)
    np.testing.assert_array_equal(c.status, [STATUS_CODE[r.status.value] for r in results])
    assert relative_error(c.forces, stack(results, "forces")).max() <= 1e-3
    assert relative_error(c.ropes, stack(results, "ropes")).max() <= 1e-3
    assert relative_error(c.omega, stack(results, "omega")).max() <= 1e-3


@needs_cc
def test_pinv_baseline_matches_python_pinv(double_project, reference):
    wrenches, _ = reference
    pinv = make_allocator("pinv")
    c = tc.run_harness(double_project.path, wrenches, pinv=True)
    # the C baseline is the paper's A+ w; Python's result carries the mixer-saturated commands' forces
    # and what pinv asked for in extras["requested_forces"] where they differ (docs/reliability.md)
    asked = [pinv.allocate(w) for w in wrenches]
    asked = np.array([r.extras.get("requested_forces", r.forces).reshape(12) for r in asked])
    assert np.abs(c.forces - asked).max() <= 1e-9


@needs_cc
def test_non_finite_inputs_give_negative_status_and_the_safe_command(double_project):
    allocator = make_allocator("qp", **REFERENCE_OPTIONS)
    previous = allocator.allocate([1.0, 0.5, 12.0, 0.02, 0.0, 0.01]).forces_flat
    bad = np.array([[math.nan, 0, 12.0, 0, 0, 0], [0, 0, math.inf, 0, 0, 0], [0, 0, 12.0, 0, -math.inf, 0],
                    [math.nan, 0, 12.0, 0, 0, 0], [1.0, 0, 12.0, 0, 0, 0]])
    prev_rows = [None, None, None, previous, np.where(np.arange(12) == 4, math.nan, previous)]
    c = tc.run_harness(double_project.path, bad, prev_rows)
    np.testing.assert_array_equal(c.status, [-1, -1, -1, -1, -2])
    for array in (c.forces, c.alpha, c.beta, c.omega, c.ropes, c.servo):
        assert np.all(np.isfinite(array))
    hover_each = allocator.params.mass * allocator.params.gravity / 4
    np.testing.assert_allclose(c.forces[0], np.tile([0, 0, 3.0], 4))  # Fz / 4, straight
    np.testing.assert_allclose(c.forces[1], np.tile([0, 0, hover_each], 4))  # Fz not finite: hover
    np.testing.assert_allclose(c.forces[3], previous, atol=1e-12)  # previous within limits: kept
    np.testing.assert_allclose(c.forces[4], np.tile([0, 0, 3.0], 4))  # bad previous: not used


@needs_cc
def test_previous_holds_the_azimuth_of_a_straight_nozzle(double_project):
    allocator = make_allocator("qp", **REFERENCE_OPTIONS)
    previous = allocator.allocate([1.0, -2.0, 12.0, 0.0, 0.0, 0.05]).forces_flat
    py = allocator.allocate(HOVER, previous=previous)
    c = tc.run_harness(double_project.path, [HOVER], [previous])
    assert np.all(py.alpha == 0)
    np.testing.assert_allclose(c.beta[0], py.beta, atol=1e-12)
    np.testing.assert_allclose(c.beta[0], np.arctan2(previous[1::3], previous[0::3]), atol=1e-12)


@needs_cc
def test_clean_under_address_and_undefined_behaviour_sanitizers(double_project, reference):
    wrenches, _ = reference
    tc.make(double_project.path, "sanitize")
    bad = np.array([[math.nan, 0, 12.0, 0, 0, 0], [0, 0, math.inf, 0, 0, 0]])
    demands = np.vstack([wrenches, bad])
    sanitized = tc.run_harness(double_project.path, demands, harness=tc.ASAN_HARNESS)  # raises on a report
    plain = tc.run_harness(double_project.path, demands)
    np.testing.assert_array_equal(sanitized.status, plain.status)
    assert np.abs(sanitized.forces - plain.forces).max() <= 1e-9


@pytest.mark.skipif(not tc.have_m4_tools(),
                    reason=f"needs arm-none-eabi-gcc and qemu-system-arm (Debian: {' '.join(tc.M4_PACKAGES)})")
def test_cortex_m4f_under_qemu_prints_the_host_float32_commands(float_project):
    tc.make(float_project.path, "m4")
    m4 = tc.run_m4(float_project.path)
    host = tc.run_harness(float_project.path, np.array(DEFAULT_DEMO_WRENCHES))
    assert len(m4) == len(DEFAULT_DEMO_WRENCHES)
    np.testing.assert_array_equal(m4.status, host.status)
    assert set(m4.status) >= {0, 1, -1}
    for name in ("forces", "alpha", "omega", "ropes", "servo"):
        assert relative_error(getattr(m4, name), getattr(host, name)).max() <= 1e-5, name
    size = tc.m4_size(float_project.path)
    assert size.flash > 0 and size.stack_worst_path > 0


#: Far beyond anything attainable (qp.demand_cap clips these before solving; the status still sees them).
HUGE_DEMANDS = np.array([[1e5, 0, 1e5, 0, 0, 1e4], [-3e4, 2e4, -1e5, 5e3, 0, 0]])


@pytest.fixture(scope="module")
def embedded_reference():
    allocator = make_allocator("qp", **REFERENCE_OPTIONS, **EMBEDDED_PROFILE)
    wrenches = np.vstack([seeded_demands(allocator, n_rays=40, n_box=80, seed=11), HUGE_DEMANDS])
    return wrenches, [allocator.allocate(w) for w in wrenches]


def test_dropped_bounds_are_implied_by_the_polytope():
    # the C's LDP keeps G f <= h and f_z >= T_min only: the Python problem's other bounds must hold at
    # every vertex of the nozzle polytope (then everywhere in it), so the feasible set is the same
    for facets, cap_rings in [(8, 1), (16, 4), (16, 5)]:
        tables = AllocatorTables.from_params(facets=facets, cap_rings=cap_rings)
        p = tables.problem
        vertices = np.vstack([np.zeros(3), polytope_vertices(p.alpha_max, p.thrust_max, facets, cap_rings)])
        assert np.all(vertices @ tables.nozzle_rows.T <= tables.nozzle_rhs + 1e-12)  # they are its vertices
        assert np.all(np.abs(vertices[:, :2]) <= p.upper[:2] + 1e-12) and np.all(vertices[:, 2] <= p.upper[2] + 1e-12)
        assert tables.n_constraints == 4 * len(tables.nozzle_rhs) + 4
        # the LDP rows are C Rinv scaled to unit length, C = [G; -E_z], b = [h; -T_min]
        C = tables.M / tables.scaling[:, None] @ np.linalg.inv(tables.Rinv)
        np.testing.assert_allclose(C[:-4], p.G, atol=1e-9)
        np.testing.assert_allclose(tables.ldp_upper[:-4], p.h, atol=0)


@needs_cc
def test_embedded_profile_matches_python_qp_with_the_same_options(tmp_path, embedded_reference):
    wrenches, results = embedded_reference
    project = generate_allocator(tmp_path / "embedded", **EMBEDDED_PROFILE)
    tc.make(project.path)
    c = tc.run_harness(project.path, wrenches)
    np.testing.assert_array_equal(c.status, [STATUS_CODE[r.status.value] for r in results])
    assert set(c.status) >= {0, 1}
    assert np.abs(c.forces - stack(results, "forces")).max() <= 1e-6
    assert np.abs(c.ropes - stack(results, "ropes")).max() <= 1e-6
    assert relative_error(c.omega, stack(results, "omega")).max() <= 1e-6


@needs_cc
def test_huge_demands_are_capped_as_in_python(double_project):
    allocator = make_allocator("qp", **REFERENCE_OPTIONS)
    results = [allocator.allocate(w) for w in HUGE_DEMANDS]
    c = tc.run_harness(double_project.path, HUGE_DEMANDS)
    np.testing.assert_array_equal(c.status, [STATUS_CODE[r.status.value] for r in results])
    assert np.all(c.status == 1)
    assert np.abs(c.forces - stack(results, "forces")).max() <= 1e-6


def test_cli_facets_and_cap_rings_override_the_profile(tmp_path, capsys):
    assert cli_main(["codegen", "allocator", "--profile", "embedded", "--facets", "8", "--out", str(tmp_path / "p")]) == 0
    data = (tmp_path / "p" / "flexbee_alloc_data.h").read_text()
    rows = 8 * (1 + EMBEDDED_PROFILE["cap_rings"])
    assert f"#define FB_NC {4 * rows + 4}" in data and f"#define FB_ROWS_PER_NOZZLE {rows}" in data
    assert cli_main(["codegen", "allocator", "--facets", "6", "--out", str(tmp_path / "q")]) == 2
    assert "facets" in capsys.readouterr().err


@pytest.mark.skipif(not tc.have_m4_tools(),
                    reason=f"needs arm-none-eabi-gcc and qemu-system-arm (Debian: {' '.join(tc.M4_PACKAGES)})")
def test_embedded_profile_fits_the_m4f_budget_and_runs_there(tmp_path):
    project = generate_allocator(tmp_path / "embedded_f32", float32=True, **EMBEDDED_PROFILE)
    tc.make(project.path, "host", "m4")
    size = tc.m4_size(project.path)
    assert size.allocator_flash <= 64 * 1024 and size.allocator_ram <= 8 * 1024, size
    assert size.allocator_flash < size.flash < size.harness_flash  # start-up, then printf and semihosting on top
    m4 = tc.run_m4(project.path)
    host = tc.run_harness(project.path, np.array(DEFAULT_DEMO_WRENCHES))
    np.testing.assert_array_equal(m4.status, host.status)
    assert relative_error(m4.forces, host.forces).max() <= 1e-5


@needs_cc
def test_pinv_start_matches_python_qp_and_forgets_the_history(tmp_path, reference):
    # The start only picks DAQP's first working set (the rows A+ w violates most); the optimum is
    # unique, so the answers are the Python qp's, and with no history the order of the demands is moot.
    wrenches, results = reference
    project = generate_allocator(tmp_path / "pinv_start", pinv_start=True)
    assert project.pinv_start and not project.warm_start
    tc.make(project.path)
    c = tc.run_harness(project.path, wrenches)
    np.testing.assert_array_equal(c.status, [STATUS_CODE[r.status.value] for r in results])
    assert np.abs(c.forces - stack(results, "forces")).max() <= 1e-6
    assert np.abs(c.ropes - stack(results, "ropes")).max() <= 1e-6
    backwards = tc.run_harness(project.path, wrenches[::-1])
    np.testing.assert_array_equal(backwards.iterations[::-1], c.iterations)
    assert np.abs(backwards.forces[::-1] - c.forces).max() <= 1e-9
    cold = generate_allocator(tmp_path / "cold_start", warm_start=False)
    tc.make(cold.path)
    assert np.any(tc.run_harness(cold.path, wrenches).iterations != c.iterations)  # the start took effect
    with pytest.raises(ValueError, match="pinv_start"):
        generate_allocator(tmp_path / "bad", pinv_start=1)


@pytest.mark.parametrize("facets, cap_rings", [(8, 1), (12, 3), (16, 5)])
def test_sector_search_finds_the_most_violated_row_of_a_full_scan(facets, cap_rings):
    # The generated constraint search (structured_m.h) looks at one facet a group: the one whose
    # direction has the largest projection of f_xy. SectorForm.most_violated is that rule in NumPy;
    # here against all rows, with forces anywhere, on facet boundaries and on the axis.
    tables = AllocatorTables.from_params(facets=facets, cap_rings=cap_rings)
    rows, rhs, sector = tables.nozzle_rows, tables.nozzle_rhs, tables.sector
    rng = np.random.default_rng(3)
    forces = list(rng.normal(0.0, 8.0, (400, 3)))
    boundary_azimuths = 2 * np.pi * np.arange(facets) / facets  # between two facets: a tie
    forces += [np.array([r * np.cos(b), r * np.sin(b), z]) for b in boundary_azimuths for r, z in ((3.0, 1.0), (9.0, 9.0))]
    forces += [np.array([0.0, 0.0, z]) for z in (-1.0, 0.0, 5.0, 20.0)]
    for f in forces:
        row, raw = sector.most_violated(f)
        full = rows @ f - rhs
        assert raw == pytest.approx(full.max(), abs=1e-12)
        assert full[row] == pytest.approx(full.max(), abs=1e-12)


def test_sector_form_refuses_rows_of_another_form():
    from flexbee_opt.codegen.tables import SectorForm

    tables = AllocatorTables.from_params()
    rows, rhs, facets = tables.nozzle_rows, tables.nozzle_rhs, tables.problem.facets
    SectorForm.of(rows, rhs, facets)  # the real rows pass
    tilted = rows.copy()
    tilted[facets + 3, 2] += 1e-6  # one cap row no longer a turned copy of its group's first row
    shuffled = np.vstack([rows[1:facets], rows[:1], rows[facets:]])  # facet 0 moved into the wrong quadrant
    other_rhs = rhs.copy()
    other_rhs[-1] *= 1.001
    for bad_rows, bad_rhs in ((tilted, rhs), (shuffled, rhs), (rows, other_rhs)):
        with pytest.raises(ValueError, match="sector form"):
            SectorForm.of(bad_rows, bad_rhs, facets)
    with pytest.raises(ValueError, match="multiple of 4"):
        SectorForm.of(rows[:-2], rhs[:-2], facets)


@needs_cc
def test_structured_search_equals_daqps_own_scan(double_project, reference):
    # The same project built with DAQP's unpatched scan over all rows (make daqp-scan): both solve the
    # same QP exactly, so they agree to the solver's tolerance, whatever rows each added on the way.
    wrenches, results = reference
    tc.make(double_project.path, "daqp-scan")
    structured = tc.run_harness(double_project.path, wrenches)
    scan = tc.run_harness(double_project.path, wrenches, harness=tc.HOST_HARNESS_DAQP_SCAN)
    np.testing.assert_array_equal(structured.status, scan.status)
    assert np.abs(structured.forces - scan.forces).max() <= 1e-6
    assert np.abs(structured.ropes - scan.ropes).max() <= 1e-6
    solved = scan.iterations > 0
    assert solved.sum() > len(wrenches) // 2  # most of the reference demands go through the QP
    np.testing.assert_array_equal(structured.iterations > 0, solved)


@needs_cc
def test_warm_start_keeps_the_working_set_only_for_a_near_demand(tmp_path):
    # A controller-like walk: the warm start pays (far fewer iterations than cold, same answers). With a
    # radius below any change of A+ w every solve starts cold: the cold project's iterations exactly.
    from flexbee_opt.analysis.demand_sets import codegen_orders

    orders = codegen_orders(3000, 0)
    projects = {name: generate_allocator(tmp_path / name, **options) for name, options in (
        ("warm", {}), ("cold", {"warm_start": False}), ("never_near", {"warm_radius": 1e-12}))}
    for project in projects.values():
        tc.make(project.path)
    walk = {name: tc.run_harness(p.path, orders["walk"]) for name, p in projects.items()}
    assert walk["warm"].iterations.sum() < 0.2 * walk["cold"].iterations.sum()
    assert np.abs(walk["warm"].forces - walk["cold"].forces).max() <= 1e-7
    np.testing.assert_array_equal(walk["warm"].status, walk["cold"].status)
    box = {name: tc.run_harness(projects[name].path, orders["box"][:500]) for name in ("cold", "never_near")}
    np.testing.assert_array_equal(box["never_near"].iterations, box["cold"].iterations)
    np.testing.assert_array_equal(box["never_near"].forces, box["cold"].forces)
    for bad in (0.0, -1.0, math.nan, True):
        with pytest.raises(ValueError, match="warm_radius"):
            generate_allocator(tmp_path / "bad", warm_radius=bad)
    assert cli_main(["codegen", "allocator", "--warm-radius", "0", "--out", str(tmp_path / "cli_bad")]) == 2
    assert cli_main(["codegen", "allocator", "--warm-radius", "inf", "--out", str(tmp_path / "cli_always")]) == 0
    assert "INFINITY" in (tmp_path / "cli_always" / "flexbee_alloc_data.h").read_text()


@pytest.mark.skipif(not tc.have_m4_tools(),
                    reason="needs arm-none-eabi-gcc and qemu-system-arm (apt: " + " ".join(tc.M4_PACKAGES) + ")")
def test_instruction_counts_on_cortex_m4f_and_m7(float_project):
    # Under QEMU -icount the SysTick counts instructions: 40 a tick on the AN386/AN500 (25 MHz at 1 ns an
    # instruction). The M7's double-precision FPU runs the double solver core in hardware, the M4F in
    # software: the same QP call takes many times fewer instructions there, the pinv about as many.
    counts = {core: tc.count_instructions(float_project.path, core) for core in ("m4", "m7")}
    host = tc.run_harness(float_project.path, np.array(DEFAULT_DEMO_WRENCHES))
    for c in counts.values():
        assert c.instructions_per_tick == pytest.approx(40.0)
        np.testing.assert_array_equal(c.status, host.status)
        np.testing.assert_array_equal(c.iterations, host.iterations)
    solved = host.iterations > 0
    assert solved.sum() >= 2
    assert np.all(counts["m4"].qp[solved] > 5 * counts["m7"].qp[solved])
    assert np.all(counts["m4"].qp[solved] > 20 * counts["m4"].pinv[solved])
    assert np.all(np.abs(counts["m4"].pinv - counts["m7"].pinv) <= 0.5 * counts["m4"].pinv)
    with pytest.raises(ValueError, match="core"):
        tc.count_instructions(float_project.path, "m3")
