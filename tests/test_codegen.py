"""The generated C allocator equals the Python ``qp`` allocator, has no heap, survives bad input and
sanitizers, and gives the same commands on a Cortex-M4F (QEMU mps2-an386) as on the host."""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from flexbee_opt.allocation import make_allocator
from flexbee_opt.allocation.limits import limit_violation
from flexbee_opt.allocation.qp_problem import polytope_vertices
from flexbee_opt.cli import main as cli_main
from flexbee_opt.codegen import EMBEDDED_PROFILE, AllocatorTables, generate_allocator
from flexbee_opt.codegen import toolchain as tc
from flexbee_opt.codegen import write_demo_demands
from flexbee_opt.codegen.generator import DEFAULT_DEMO_WRENCHES, count_sets, project_file_names
from flexbee_opt.codegen.output import MANIFEST_NAME, OutputLocationError
from flexbee_opt.params import FlexbeeParams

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
    # issue 15: float outputs stay within the limits to 1e-6 N when checked in double precision
    from flexbee_opt.allocation.limits import NozzleLimits, limit_violation
    limits = NozzleLimits.from_params(make_allocator("qp").params)
    assert max(limit_violation(f, limits) for f in c.forces) <= 1e-6


#: Python pinv status -> the C's return value (FLEXBEE_ALLOC_LIMIT = 3 is pinv's degraded, docs/codegen.md).
PINV_STATUS_CODE = {"ok": 0, "degraded": 3, "invalid": -1}
#: Rows beyond the seeded demands: a downward force, a tilt past a right angle, hover, and demands whose
#: A+ w saturates far beyond the limits (finite: degraded) or overflows (invalid, the safe command), per precision.
PINV_EDGE_ROWS = {
    False: [[0, 0, -12.0, 0, 0, 0], [1.0, 0, -12.0, 0, 0, 0], [0, 0, 11.76, 0, 0, 0], [1e308, 0, 12.0, 0, 0, 0],
            [1e200, -1e200, 0, 0, 0, 0], [0, 0, -1e308, 0, 0, 0], [0, 0, 12.0, 0, 0, 1e308], [0, 0, 12.0, 1e308, 0, 0]],
    True: [[0, 0, -12.0, 0, 0, 0], [1.0, 0, -12.0, 0, 0, 0], [0, 0, 11.76, 0, 0, 0], [1e38, 0, 12.0, 0, 0, 0],
           [1e30, -1e30, 0, 0, 0, 0], [0, 0, -1e38, 0, 0, 0], [0, 0, 12.0, 0, 0, 1e308], [0, 0, 12.0, 1e308, 0, 0]],
}


def assert_c_is_python_pinv(c, py, tolerance):
    """The C pinv's outputs are the Python pinv's: status, commands, forces and limit_violation."""
    np.testing.assert_array_equal(c.status, [PINV_STATUS_CODE[r.status.value] for r in py])
    assert relative_error(c.forces, stack(py, "forces")).max() <= tolerance
    assert relative_error(c.omega, stack(py, "omega")).max() <= tolerance
    assert np.abs(c.alpha - stack(py, "alpha")).max() <= tolerance
    assert np.abs(c.servo - stack(py, "servo_angles")).max() <= 100 * tolerance  # rope / 12.5 mm reel
    straight = stack(py, "alpha") < 1e-5  # beta of a straight nozzle is held (both hold the same)
    beta_gap = np.angle(np.exp(1j * (c.beta - stack(py, "beta"))))
    assert np.abs(beta_gap[~straight]).max() <= tolerance
    violation = np.array([r.limit_violation for r in py])
    assert np.all(np.abs(c.limit_violation - violation) <= tolerance * np.maximum(1.0, violation))


@needs_cc
def test_pinv_baseline_matches_python_pinv(double_project, reference):
    # flexbee_alloc_pinv() of a qp project is the same function as flexbee_alloc() of a --method pinv one
    wrenches, _ = reference
    pinv = make_allocator("pinv")
    c = tc.run_harness(double_project.path, wrenches, pinv=True)
    assert_c_is_python_pinv(c, [pinv.allocate(w) for w in wrenches], 1e-9)


@needs_cc
@pytest.mark.parametrize("float32", [False, True], ids=["double", "float32"])
def test_method_pinv_generates_the_papers_allocator_behind_the_same_contract(tmp_path, reference, float32):
    # flexbee_alloc() of a --method pinv project is the Python pinv: A+ w (the paper's forces, which meet the
    # wrench exactly and may break limits), then the saturating mixer; the outputs are the commands'
    wrenches, qp_results = reference
    wrenches = np.vstack([PINV_EDGE_ROWS[float32], wrenches])
    project = generate_allocator(tmp_path / "pinv", method="pinv", float32=float32)
    assert project.method == "pinv"
    assert "#define FB_METHOD_PINV 1" in (project.path / "flexbee_alloc_data.h").read_text()
    tc.make(project.path)
    c = tc.run_harness(project.path, wrenches)
    pinv = make_allocator("pinv")
    params = pinv.params
    py = [pinv.allocate(w) for w in wrenches]
    tolerance = 2e-6 if float32 else 1e-9
    assert_c_is_python_pinv(c, py, tolerance)
    assert np.all(c.iterations == 0)
    statuses = [r.status.value for r in py]
    assert statuses[:8] == ["degraded"] * 2 + ["ok"] + ["degraded"] * 3 + ["invalid"] * 2
    assert statuses.count("ok") >= 60 and statuses.count("degraded") >= 60
    # the hardware boundary: no tilt, thrust or servo angle beyond its limit, and the forces are the commands'
    thrust = params.thrust_coefficient * c.omega ** 2
    assert c.alpha.max() <= params.alpha_max * (1 + tolerance)
    assert thrust.min() >= params.thrust_min * (1 - 10 * tolerance) and thrust.max() <= params.thrust_max * (1 + 10 * tolerance)
    assert np.abs(c.servo).max() <= params.servo_travel * (1 + tolerance)  # float32: the travel rounded to float
    assert relative_error(thrust_direction_forces(c, params), c.forces).max() <= 10 * tolerance
    # what the paper's allocator asked for, A+ w, meets every demand in its model (Python's extras)
    found = c.status >= 0
    requested = np.array([r.extras.get("requested_forces", r.forces).reshape(12) for r in py])
    assert relative_error((requested @ pinv._A.T)[found], wrenches[found]).max() <= 1e-12
    # status 3 exactly where the commands miss the demand, which happens only where A+ w broke a limit
    missed = relative_error(c.forces @ pinv._A.T, wrenches).max(axis=1) > 1e-3
    np.testing.assert_array_equal((c.status == 3), missed & found)
    breach = np.array([limit_violation(f, pinv.limits) for f in requested])
    assert np.all(breach[c.status == 3] > 0) and np.all(c.limit_violation >= breach - tolerance * np.maximum(1.0, breach))
    assert np.abs(c.forces[8:] - stack(qp_results, "forces")).max() > 1.0
    if float32 and tc.have_m4_tools():  # and the same commands on the Cortex-M4F
        tc.make(project.path, "m4")
        m4 = tc.run_m4(project.path)
        host = tc.run_harness(project.path, np.array(DEFAULT_DEMO_WRENCHES))
        np.testing.assert_array_equal(m4.status, host.status)
        assert relative_error(m4.forces, host.forces).max() <= 1e-5


@needs_cc
def test_no_thrust_nozzle_is_straight_keeping_the_previous_azimuth_as_in_python(tmp_path, reference):
    # thrust_min = 0 (valid): a nozzle asked for no thrust, or for a force whose closest point in the cone
    # is the apex (downward), has no direction; both mixers command it straight at the previous azimuth
    params = FlexbeeParams().with_(thrust_min=0.0)
    wrenches, _ = reference
    rng = np.random.default_rng(11)
    demands = np.vstack([np.zeros(6), [0, 0, -5.0, 0, 0, 0], [0, 0, 0, 0, 0, 0.3], [0, 0, 0, 0.2, 0, 0],
                         wrenches[::10]])
    previous = rng.normal(size=(len(demands), 12)) + np.tile([0, 0, 4.0], 4)  # tilted, azimuths all round
    project = generate_allocator(tmp_path / "pinv_idle", params, method="pinv")
    tc.make(project.path)
    c = tc.run_harness(project.path, demands, previous)
    pinv = make_allocator("pinv", params)
    py = [pinv.allocate(w, previous=p) for w, p in zip(demands, previous)]
    assert_c_is_python_pinv(c, py, 1e-9)
    thrust = params.thrust_coefficient * c.omega ** 2
    idle = thrust <= 1e-9 * params.thrust_max
    assert idle[:2].all() and idle.sum() >= 8  # zero demand and the downward one: every nozzle idle
    held = np.arctan2(previous.reshape(-1, 4, 3)[:, :, 1], previous.reshape(-1, 4, 3)[:, :, 0])
    np.testing.assert_array_equal(c.alpha[idle], 0.0)
    # no direction asked for (zero, straight down): the previous azimuth; a force projected onto the apex
    # keeps its own azimuth, in both (mixer.py); either way the straight nozzle's ropes are nominal
    np.testing.assert_allclose(c.beta[:2], held[:2], atol=1e-15)
    np.testing.assert_allclose(c.beta[idle], stack(py, "beta")[idle], atol=1e-15)
    np.testing.assert_allclose(c.ropes.reshape(-1, 4, 3)[idle], params.nozzle_length, atol=1e-15)
    assert c.alpha.max() <= params.alpha_max * (1 + 1e-12) and np.abs(c.servo).max() <= params.servo_travel
    # the qp row (thrust_min = 0, Fz = -5 N: once alpha = 1.87 rad in Python): C and Python agree
    qp_project = generate_allocator(tmp_path / "qp_idle", params)
    tc.make(qp_project.path)
    qp = make_allocator("qp", params, **REFERENCE_OPTIONS)
    qp_c = tc.run_harness(qp_project.path, demands, previous)
    qp_py = [qp.allocate(w, previous=p) for w, p in zip(demands, previous)]
    np.testing.assert_array_equal(qp_c.status, [STATUS_CODE[r.status.value] for r in qp_py])
    assert np.abs(qp_c.forces - stack(qp_py, "forces")).max() <= 1e-6
    assert qp_c.alpha.max() <= params.alpha_max * (1 + 1e-12) and np.abs(qp_c.servo).max() <= params.servo_travel


@needs_cc
def test_qp_path_shares_the_mixer_and_its_saturation_is_round_off(double_project, reference):
    # the qp's forces lie within the polytope (inside the true limits): the shared saturating mixer
    # changes them by round-off at most, in C as in Python, and the outputs remain the commands' forces
    wrenches, results = reference
    params = make_allocator("qp").params
    c = tc.run_harness(double_project.path, wrenches)
    moved = [np.abs(r.forces - r.extras["requested_forces"]).max() for r in results if "requested_forces" in r.extras]
    assert max(moved, default=0.0) <= 1e-12
    np.testing.assert_allclose(thrust_direction_forces(c, params), c.forces, atol=1e-9)
    assert c.limit_violation.max() <= 1e-9
    assert np.abs(c.limit_violation - [r.limit_violation for r in results]).max() <= 1e-9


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
    # the pinv through the saturating mixer, downward and overflowing demands included
    edge = np.vstack([PINV_EDGE_ROWS[False], demands])
    sanitized = tc.run_harness(double_project.path, edge, harness=tc.ASAN_HARNESS, pinv=True)
    plain = tc.run_harness(double_project.path, edge, pinv=True)
    np.testing.assert_array_equal(sanitized.status, plain.status)
    assert relative_error(sanitized.forces, plain.forces).max() <= 1e-9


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
    # and a seeded set: the first 40 box demands of the instruction counters (m4/count_sets.c)
    seeded = count_sets(make_allocator("qp").params)["box"][:40]
    write_demo_demands(float_project.path, seeded)
    try:
        tc.make(float_project.path, "m4")
        m4 = tc.run_m4(float_project.path)
        host = tc.run_harness(float_project.path, seeded)
        np.testing.assert_array_equal(m4.status, host.status)
        assert len(set(host.status)) >= 2  # ok and degraded demands among them
        assert relative_error(m4.forces, host.forces).max() <= 1e-4
    finally:  # the module's project is shared: back to the demo demands
        write_demo_demands(float_project.path, DEFAULT_DEMO_WRENCHES)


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
    assert cli_main(["codegen", "allocator", "--method", "pinv", "--out", str(tmp_path / "pinv")]) == 0
    assert "make_allocator('pinv')" in capsys.readouterr().out
    assert "Method: pinv" in (tmp_path / "pinv" / "flexbee_alloc.h").read_text()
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
    # the output ends with one JSON line per seeded set (issue 15 contract: exactly these keys)
    for core, target in (("m4", "m4f"), ("m7", "m7")):
        sets = counts[core].sets
        assert [line["set"] for line in sets] == ["box", "walk"]
        for line in sets:
            assert list(line) == ["target", "precision", "set", "calls", "median", "p99", "max"]
            assert line["target"] == target and line["precision"] == "float32" and line["calls"] == 300
            assert all(isinstance(line[k], int) for k in ("calls", "median", "p99", "max"))
            assert 0 < line["median"] <= line["p99"] <= line["max"]
        box, walk = sets
        assert walk["median"] < box["median"]  # consecutive demands: the warm start saves iterations
    assert counts["m4"].sets[0]["median"] > 5 * counts["m7"].sets[0]["median"]  # soft vs hardware double


def test_codegen_writes_a_manifest_and_refuses_a_folder_it_did_not_generate(tmp_path, capsys):
    user = tmp_path / "user"
    user.mkdir()
    (user / "Makefile").write_text("my own Makefile\n")
    (user / "README.md").write_text("my notes\n")
    with pytest.raises(OutputLocationError, match="not empty"):
        generate_allocator(user)
    capsys.readouterr()
    assert cli_main(["codegen", "allocator", "--out", str(user)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--force" in err and "Traceback" not in err
    assert (user / "Makefile").read_text() == "my own Makefile\n" and sorted(p.name for p in user.iterdir()) == [
        "Makefile", "README.md"]  # nothing written
    # a folder it generated: regenerated in place, the manifest lists every file with its hash, others untouched
    project = generate_allocator(tmp_path / "gen")
    manifest = json.loads((project.path / MANIFEST_NAME).read_text())
    assert set(manifest["files"]) == set(project_file_names()) == set(project.files)
    for name, digest in manifest["files"].items():
        assert hashlib.sha256((project.path / name).read_bytes()).hexdigest() == digest, name
    (project.path / "notes.txt").write_text("mine\n")
    generate_allocator(project.path, float32=True)
    assert (project.path / "notes.txt").read_text() == "mine\n"
    assert json.loads((project.path / MANIFEST_NAME).read_text())["precision"] == "float32"
    # --force writes the generated files into the user's folder and leaves its other files alone
    (user / "data.csv").write_text("1,2\n")
    assert cli_main(["codegen", "allocator", "--force", "--out", str(user)]) == 0
    assert (user / "data.csv").read_text() == "1,2\n" and (user / MANIFEST_NAME).is_file()
    assert not list(user.rglob("*.tmp"))


def test_codegen_never_writes_into_the_root_or_a_home_folder(tmp_path, monkeypatch):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    for folder in ("/", home, "~"):
        with pytest.raises(OutputLocationError, match="root folder|home folder"):
            generate_allocator(folder, force=True)
    assert not any(home.iterdir())
    with pytest.raises(OutputLocationError, match="parent folder"):
        generate_allocator(tmp_path / "missing" / "project")
    assert not (tmp_path / "missing").exists()


def test_generated_files_are_written_atomically(tmp_path, monkeypatch):
    # a rename that fails (disk full, killed) leaves the file as it was and no temporary file behind
    project = generate_allocator(tmp_path / "p")
    before = {name: (project.path / name).read_bytes() for name in project.files}
    calls = []

    def failing_replace(source, target):
        calls.append(target)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        return real_replace(source, target)

    real_replace = os.replace  # the generator writes through flexbee_opt.io_safety, which renames with os.replace
    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError, match="No space"):
        generate_allocator(project.path, float32=True)
    monkeypatch.undo()
    for name, data in before.items():
        current = (project.path / name).read_bytes()
        assert current == data or name in {Path(c).relative_to(project.path).as_posix() for c in calls[:2]}, name
    assert not [p for p in project.path.rglob("*") if p.name.endswith((".tmp", ".part"))]


def test_cli_missing_params_file_exits_2_with_one_line(tmp_path, capsys):
    assert cli_main(["codegen", "allocator", "--params", str(tmp_path / "missing.toml"), "--out",
                     str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "missing.toml" in err and "Traceback" not in err
    assert not (tmp_path / "p").exists()  # checked before anything is written


def thrust_direction_forces(c, params):
    """Forces rebuilt from the commands: T (sin a cos b, sin a sin b, cos a) with T = k omega^2."""
    thrust = params.thrust_coefficient * c.omega ** 2
    return np.stack([thrust * np.sin(c.alpha) * np.cos(c.beta), thrust * np.sin(c.alpha) * np.sin(c.beta),
                     thrust * np.cos(c.alpha)], axis=2).reshape(len(c), 12)


@needs_cc
@pytest.mark.parametrize("precision", ["double", "float32"])
def test_pinv_overflowing_demand_is_invalid_with_the_safe_command(precision, double_project, float_project):
    # finite demands whose pseudo-inverse forces overflow (a moment of 1e308, 1e38 in float: A+ has entries
    # of 3.5 m^-1): never ok with inf: invalid (-1) and the documented safe command (Fz / 4, straight)
    project, huge = (double_project, 1e308) if precision == "double" else (float_project, 1e38)
    demands = np.array([[0, 0, 12.0, huge, 0, 0], [0, 0, 12.0, 0, -huge, 0], [0, 0, 12.0, huge, huge, 0]])
    c = tc.run_harness(project.path, demands, pinv=True)
    np.testing.assert_array_equal(c.status, [-1, -1, -1])
    for array in (c.forces, c.alpha, c.beta, c.omega, c.ropes, c.servo):
        assert np.all(np.isfinite(array))
    np.testing.assert_allclose(c.forces, np.tile([0, 0, 3.0], (3, 4)))
    assert np.all(c.limit_violation == 0)  # of the safe command, as Python's
    # a force that huge but finite is saturated to the cone's edge at full thrust: a broken limit
    edge = tc.run_harness(project.path, [[huge, 0, 12.0, 0, 0, 0]], pinv=True)
    params = make_allocator("pinv").params
    assert edge.status[0] == 3 and edge.limit_violation[0] > 0.1 * huge
    np.testing.assert_allclose(edge.alpha[0], params.alpha_max, rtol=1e-6)
    np.testing.assert_allclose(params.thrust_coefficient * edge.omega[0] ** 2, params.thrust_max, rtol=1e-5)
    qp = tc.run_harness(project.path, demands)  # the qp clips such demands before solving: degraded, finite
    np.testing.assert_array_equal(qp.status, [1, 1, 1])


@needs_cc
def test_pinv_downward_force_is_a_broken_limit_with_consistent_outputs(double_project, reference):
    params = make_allocator("pinv").params
    wrenches, _ = reference
    demands = np.vstack([[0, 0, -12.0, 0, 0, 0], [1.0, 0, -12.0, 0, 0, 0], [0, 0, 11.76, 0, 0, 0], wrenches])
    c = tc.run_harness(double_project.path, demands, pinv=True)
    assert c.status[0] == c.status[1] == 3  # FLEXBEE_ALLOC_LIMIT: a force no nozzle produces
    assert c.status[2] == 0
    # the closest force the cone holds to a downward one is its apex: straight, idle thrust
    np.testing.assert_allclose(c.forces[0], np.tile([0, 0, params.thrust_min], 4), atol=1e-12)
    np.testing.assert_allclose(c.alpha[:2], 0.0)
    np.testing.assert_allclose(c.limit_violation[0], 3.0 * math.tan(params.alpha_max), rtol=1e-12)  # A+ w's cone breach
    # every output agrees with the forces it reports, downward or not
    np.testing.assert_allclose(thrust_direction_forces(c, params), c.forces, atol=1e-9)
    # the status says limit exactly where the paper's forces break the limits beyond what the wrench error allows
    py = [make_allocator("pinv").allocate(w) for w in demands]
    np.testing.assert_array_equal(c.status == 3, [r.status.value == "degraded" for r in py])
    np.testing.assert_allclose(c.limit_violation, [r.limit_violation for r in py], rtol=1e-9, atol=1e-12)


@needs_cc
def test_priority_hierarchy_c_equals_its_python_twin_and_keeps_moments_first(tmp_path, reference):
    # --priorities hierarchy: the levels of qp_hierarchy (moments, then Fz, then Fx/Fy, identity
    # Hessian) in the generated C (double core) equal the Python qp(priorities="hierarchy")
    wrenches, weighted = reference
    project = generate_allocator(tmp_path / "hierarchy", priorities="hierarchy")
    tc.make(project.path)
    c = tc.run_harness(project.path, wrenches)
    python = make_allocator("qp", priorities="hierarchy")
    py = [python.allocate(w) for w in wrenches]
    np.testing.assert_array_equal(c.status, [STATUS_CODE[r.status.value] for r in py])
    assert np.abs(c.forces - stack(py, "forces")).max() <= 1e-5
    # strict priorities: where the weighted QP gives up moment to save Fz (its moments weigh only ~10x
    # Fz per newton at the nozzle), the hierarchy keeps the moments whenever the polytope allows them
    # (level 1 minimises the moment rows' least squares, so no allocation within the polytope does better)
    scale = python.hierarchy.wrench_scale[:3]
    moment_error = np.linalg.norm(stack(py, "wrench_unallocated")[:, 3:] * scale, axis=1)
    weighted_error = np.linalg.norm(stack(weighted, "wrench_unallocated")[:, 3:] * scale, axis=1)
    assert np.all(moment_error <= weighted_error + 2e-3)  # soft rows: met to ~rho |lambda| (qp_hierarchy)
    assert np.sum(moment_error < weighted_error - 1e-2) >= 10
    # where the weighted QP meets the demand, so does the hierarchy (the levels do not conflict)
    met = np.array([r.status.value == "ok" for r in weighted])
    assert np.all(c.status[met] == 0)
    assert max(r.limit_violation for r in py) <= 1e-9
    tc.make(project.path, "sanitize")  # the level loop keeps within the static workspace
    sanitized = tc.run_harness(project.path, wrenches, harness=tc.ASAN_HARNESS)
    np.testing.assert_array_equal(sanitized.status, c.status)
    assert cli_main(["codegen", "allocator", "--priorities", "hierarchy", "--float32", "--out",
                     str(tmp_path / "cli_hierarchy")]) == 0
    assert "#define FB_HIERARCHY 1" in (tmp_path / "cli_hierarchy" / "flexbee_alloc_data.h").read_text()
    for bad in ({"priorities": "strict"}, {"priorities": "hierarchy", "dt": 0.02}):
        with pytest.raises(ValueError, match="priorities|dt"):
            make_allocator("qp", **bad)


def test_rate_box_keeps_fan_lag_and_servo_slew_apart():
    # (issue 15 item 3; the Python qp's rate box, qp_problem.nozzle_rate_half_widths: belongs with
    # tests/test_allocation_qp.py.) A pure thrust step is limited by the fans' lag, not the servos':
    # hover to Fz = 20 N at dt = 0.02 s took 19 periods with the old cube sized by the servo rate
    from flexbee_opt.allocation.limits import RateLimits
    from flexbee_opt.analysis.demand_sets import box_demands

    dt = 0.02
    allocator = make_allocator("qp", dt=dt)
    rate = RateLimits.from_params(allocator.params, dt)
    previous = allocator.allocate(HOVER)
    for period in range(1, 20):
        previous = allocator.allocate([0, 0, 20.0, 0, 0, 0], previous=previous)
        if previous.status.value == "ok":
            break
    assert period <= 2
    # on independent box demands, every step keeps both limits and the QP stays feasible
    previous = allocator.allocate(HOVER)
    for w in box_demands(np.random.default_rng(3), 150):
        r = allocator.allocate(w, previous=previous)
        assert r.status.value in ("ok", "degraded"), r.message
        tilt = -r.alpha[:, None] * np.column_stack([np.cos(r.beta), np.sin(r.beta)])
        tilt_prev = -previous.alpha[:, None] * np.column_stack([np.cos(previous.beta), np.sin(previous.beta)])
        assert np.all(np.abs(r.thrust - previous.thrust) <= rate.thrust_step + 1e-9)
        assert np.all(np.linalg.norm(tilt - tilt_prev, axis=1) <= rate.tilt_step + 1e-9)
        previous = r


@needs_cc
@pytest.mark.parametrize("float32", [False, True], ids=["double", "float32"])
def test_rate_limits_generated_with_dt_equal_the_python_qp(tmp_path, float32):
    # --dt fixes the control period at generation time; flexbee_alloc's signature is unchanged and
    # `previous` is what the rate box is taken around (qp_problem.AllocationQP.rate_box), as in Python
    from flexbee_opt.allocation.limits import RateLimits
    from flexbee_opt.analysis.demand_sets import box_demands

    dt = 0.02
    project = generate_allocator(tmp_path / "rate", dt=dt, float32=float32)
    tc.make(project.path)
    assert (project.path / "build" / "host" / "libflexbee_alloc.a").is_file()
    python = make_allocator("qp", dt=dt, **REFERENCE_OPTIONS)
    wrenches = np.vstack([HOVER, np.tile([0, 0, 20.0, 0, 0, 0], (3, 1)), box_demands(np.random.default_rng(2), 80)])
    results, previous = [], [None]
    for w in wrenches:
        results.append(python.allocate(w, previous=results[-1] if results else None))
        previous.append(results[-1].forces_flat)
    c = tc.run_harness(project.path, wrenches, previous[:-1])
    np.testing.assert_array_equal(c.status, [STATUS_CODE[r.status.value] for r in results])
    assert np.abs(c.forces - stack(results, "forces")).max() <= (2e-5 if float32 else 1e-6)
    rate = RateLimits.from_params(python.params, dt)
    thrust = np.linalg.norm(c.forces.reshape(-1, 4, 3), axis=2)
    prev_thrust = np.linalg.norm(np.array(previous[1:-1]).reshape(-1, 4, 3), axis=2)
    assert np.all(np.abs(thrust[1:] - prev_thrust) <= rate.thrust_step + 1e-5)
    assert list(c.status[:3]) == [0, 1, 0]  # hover to Fz = 20 N in two periods (the fans' lag)
    # without previous no rate box: the unconstrained project's answer
    free = tc.run_harness(project.path, wrenches[1:2])
    assert free.status[0] == 0
    assert cli_main(["codegen", "allocator", "--dt", "0", "--out", str(tmp_path / "bad_dt")]) == 2
