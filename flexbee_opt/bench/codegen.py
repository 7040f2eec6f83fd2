"""The embedded allocator benchmark: generated C (qp and the paper's pinv) against the Python ``qp``,
and the trade-off of the QP's polytope size (facets, cap rings) against speed, size and coverage.

- double vs float32 builds of the formulations (weighted, hierarchy, levels) side by side on the instruction
  counters' seeded sets: agreement with the Python twin, host time, coverage, M4F size and the
  ``make run-m4-count`` / ``run-m7-count`` JSON lines (issue 15);
- host time per call of ``flexbee_alloc`` and ``flexbee_alloc_pinv`` (double build, -O2), timed
  inside C with clock_gettime around each call, over seeded demands in two orders: independent
  draws from the box around hover (every call starts far from the last) and a random walk from
  hover (a controller's consecutive demands; the warm start then pays). Two timings of each call:
  ``single`` (one shot: what this shared machine gives, OS preemptions included) and ``compute``
  (shortest of REPEATS shots from the same solver state: the allocator's own time);
- the Python ``qp`` allocator (``allocate()`` wall time, default daqp back-end) on a subset;
- the sweep over (facets, cap_rings): constraints, the fraction of attainable demands met (the
  allocation benchmark's box set and SOCP verdicts, ``demand_sets.attainable_box_demands``; met as
  there in the paper model, by the Python qp with those options: ``polytope_cost.coverage``), the C's agreement with
  that Python qp, its host
  compute time, and the Cortex-M4F float32 build's flash/RAM: the allocator alone (size probe minus
  the empty probe) and the whole semihosting test image (printf, newlib-nano); worst stack.

Run: ``python benchmarks/bench_codegen.py`` or ``flexbee bench codegen [--quick] [--out DIR]``.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..allocation import make_allocator
from ..allocation.limits import limit_violation
from ..analysis.attainable import AttainabilityProblem, AttainabilitySolver
from ..analysis.demand_sets import DemandSetSizes, attainable_box_demands, codegen_orders
from . import write_report
from .polytope_cost import coverage, meets
from ..codegen import EMBEDDED_PROFILE, generate_allocator, write_demo_demands
from ..codegen.generator import count_sets
from ..codegen import toolchain as tc
from ..params import FlexbeeParams

TARGETS = {"host_median_us": 5.0, "host_max_us": 20.0, "m4_flash_bytes": 64 * 1024, "m4_ram_bytes": 8 * 1024}
#: (facets, cap_rings) of the sweep; (16, 5) is the Python qp's default.
SWEEP = ((8, 1), (8, 2), (12, 3), (16, 3), (16, 4), (16, 5))
DEFAULT_CONFIG = (16, 5)
#: Timings per call for the compute time (each from the same solver state).
REPEATS = 5
#: The default problem's variants are timed in turn this many times (compute time: shortest over all).
ROUNDS = 3
#: The C is compared with the Python qp (same options, daqp at the C's primal tolerance) on this many box demands.
N_AGREEMENT = 300


@dataclass(frozen=True)
class TimeStats:
    label: str
    calls: int
    median_us: float
    p99_us: float
    p999_us: float
    max_us: float

    @classmethod
    def of(cls, label: str, seconds) -> TimeStats:
        us = np.asarray(seconds) * 1e6
        return cls(label, len(us), float(np.median(us)), float(np.percentile(us, 99)), float(np.percentile(us, 99.9)),
                   float(us.max()))


@dataclass(frozen=True)
class IterationStats:
    """DAQP iterations of the calls that ran the QP (the presolve answers the others with 0)."""

    qp_calls: int
    median: float
    p99: float
    max: int

    @classmethod
    def of(cls, iterations) -> IterationStats:
        solved = np.asarray(iterations)[np.asarray(iterations) > 0]
        if len(solved) == 0:
            return cls(0, 0.0, 0.0, 0)
        return cls(len(solved), float(np.median(solved)), float(np.percentile(solved, 99)), int(solved.max()))


#: Demands of each order run through the Cortex-M instruction counter (QEMU -icount; seconds each).
N_COUNT = 300
#: Clock rates [Hz] of typical flight-controller parts for the time bounds: STM32F4 (M4F), STM32H7 (M7).
CORE_CLOCKS = {"m4": 168e6, "m7": 480e6}


@dataclass(frozen=True)
class InstructionRow:
    """Instructions per call on one core (embedded profile, float32 build), one demand order."""

    core: str
    order: str
    calls: int
    qp_calls: int
    median: float
    p99: float
    max: float
    pinv_median: float
    clock_hz: float

    @classmethod
    def of(cls, counts, order: str) -> InstructionRow:
        return cls(core=counts.core, order=order, calls=len(counts.qp), qp_calls=int((counts.iterations > 0).sum()),
                   median=float(np.median(counts.qp)), p99=float(np.percentile(counts.qp, 99)),
                   max=float(counts.qp.max()), pinv_median=float(np.median(counts.pinv)),
                   clock_hz=CORE_CLOCKS[counts.core])


def instruction_rows(tmp: Path, orders) -> list[InstructionRow]:
    """The embedded-profile float32 allocator on a Cortex-M4F and a Cortex-M7 (QEMU -icount)."""
    rows = []
    for order, wrenches in orders.items():
        project = generate_allocator(tmp / f"count_{order}", float32=True, **EMBEDDED_PROFILE)
        # box: the first demands; walk: its last stretch (the walk starts at hover, where the presolve answers)
        write_demo_demands(project.path, wrenches[:N_COUNT] if order == "box" else wrenches[-N_COUNT:])
        for core in ("m4", "m7"):
            rows.append(InstructionRow.of(tc.count_instructions(project.path, core), order))
    return rows


@dataclass(frozen=True)
class SweepRow:
    """One (facets, cap_rings) configuration."""

    facets: int
    cap_rings: int
    constraints: int
    coverage: float  # fraction of the attainable demands the Python qp meets with these options
    agreement_n: float  # max |f_C - f_Python| [N] on N_AGREEMENT box demands (same options)
    statuses_agree: bool
    box_warm: TimeStats  # compute time, independent box demands, warm start
    box_cold: TimeStats
    walk_warm: TimeStats
    max_iterations: int
    m4: dict | None  # M4Size fields without the stack frames (float32 build)

    def meets(self) -> dict:
        m4 = self.m4 or {}
        return {"host_median": self.box_warm.median_us <= TARGETS["host_median_us"],
                "host_max": self.box_warm.max_us <= TARGETS["host_max_us"],
                "m4_flash": bool(m4) and m4["allocator_flash"] <= TARGETS["m4_flash_bytes"],
                "m4_ram": bool(m4) and m4["allocator_ram"] <= TARGETS["m4_ram_bytes"]}


def agreement(project_dir, wrenches, facets: int, cap_rings: int) -> tuple[float, bool]:
    python = make_allocator("qp", backend="daqp", backend_settings={"primal_tol": 1e-9}, facets=facets,
                            cap_rings=cap_rings)
    results = [python.allocate(w) for w in wrenches]
    c = tc.run_harness(project_dir, wrenches)
    codes = {"ok": 0, "degraded": 1, "fallback": 2}
    gap = float(np.abs(c.forces - np.array([r.forces_flat for r in results])).max())
    return gap, bool(np.array_equal(c.status, [codes[r.status.value] for r in results]))


def shortest_times(runs: dict) -> dict:
    """Compute times [s] of timing runs (key -> (project path, bench harness, demands)): each call's
    shortest of REPEATS shots, over ROUNDS rounds in which the runs take turns, so a slow spell of this
    shared machine does not fall on one run only. Returns key -> (flexbee_alloc, flexbee_alloc_pinv)."""
    best: dict = {}
    for _ in range(ROUNDS):
        for key, (path, harness, wrenches) in runs.items():
            qp_s, pinv_s, _ = tc.time_host(path, wrenches, repeats=REPEATS, harness=harness)
            best[key] = (qp_s, pinv_s) if key not in best else (np.minimum(best[key][0], qp_s),
                                                                  np.minimum(best[key][1], pinv_s))
    return best


def sweep_rows(tmp: Path, orders, attainable, m4_tools: bool) -> list[SweepRow]:
    """One SweepRow per SWEEP configuration; the C timings take turns over all configurations
    (shortest_times), as for the default problem."""
    projects = {}
    for facets, cap_rings in SWEEP:
        for warm in (True, False):
            project = generate_allocator(tmp / f"d_{facets}_{cap_rings}_{int(warm)}", warm_start=warm, facets=facets,
                                         cap_rings=cap_rings)
            tc.make(project.path, "bench", "host")
            projects[(facets, cap_rings, warm)] = project
    runs = [(key, order) for key in projects for order in (("box", "walk") if key[2] else ("box",))]
    best = shortest_times({(key, order): (projects[key].path, tc.BENCH_HARNESS, orders[order]) for key, order in runs})
    rows = []
    for facets, cap_rings in SWEEP:
        def stats(warm: bool, order: str) -> TimeStats:
            label = f"C qp {facets}/{cap_rings} {'warm' if warm else 'cold'} {order}"
            return TimeStats.of(label, best[((facets, cap_rings, warm), order)][0])

        iterations = max(int(tc.run_harness(projects[key].path, orders[order]).iterations.max())
                         for key, order in runs if key[:2] == (facets, cap_rings))
        warm_project = projects[(facets, cap_rings, True)]
        gap, same = agreement(warm_project.path, orders["box"][:N_AGREEMENT], facets, cap_rings)
        m4 = None
        if m4_tools:
            project = generate_allocator(tmp / f"f_{facets}_{cap_rings}", float32=True, facets=facets,
                                         cap_rings=cap_rings)
            tc.make(project.path, "m4")
            m4 = {k: v for k, v in asdict(tc.m4_size(project.path)).items() if k != "stack_frames"}
        rows.append(SweepRow(facets=facets, cap_rings=cap_rings, constraints=warm_project.tables.n_constraints,
                             coverage=coverage(attainable, facets, cap_rings), agreement_n=gap, statuses_agree=same,
                             box_warm=stats(True, "box"), box_cold=stats(False, "box"), walk_warm=stats(True, "walk"),
                             max_iterations=iterations, m4=m4))
    return rows


#: Issue 15's targets for the single-precision allocator (the builds below are measured against them).
FLOAT32_TARGETS = {"m4_box_median": 100_000, "m4_box_max": 400_000, "m4_walk_median": 30_000,
                   "status_share": 0.995, "coverage": 0.99, "flash_bytes": 40 * 1024, "ram_bytes": 8 * 1024,
                   "host_median_us": 5.0}
#: (priorities, float32) of the precision comparison, default profile 16/5.
#: The float32 build of "levels" has the single-precision solver core (tables.single_precision_core).
PRECISION_VARIANTS = (("weighted", False), ("weighted", True), ("hierarchy", False), ("hierarchy", True),
                      ("levels", False), ("levels", True))


def forces_agree(c_forces, py_forces) -> np.ndarray:
    """Per demand: every force within max(1e-3 x the largest force, 5 mN) of Python (issue 15)."""
    tolerance = np.maximum(1e-3 * np.abs(py_forces).max(axis=1, keepdims=True), 5e-3)
    return (np.abs(c_forces - py_forces) <= tolerance).all(axis=1)


def precision_rows(tmp: Path, attainable: np.ndarray, m4_tools: bool) -> list[dict]:
    """Double vs float32 builds of both formulations, side by side, on the counters' seeded sets."""
    params = FlexbeeParams()
    sets = count_sets(params)
    codes = {"ok": 0, "degraded": 1, "fallback": 2}
    rows = []
    for priorities, float32 in PRECISION_VARIANTS:
        project = generate_allocator(tmp / f"precision_{priorities}_{int(float32)}", float32=float32,
                                     priorities=priorities)
        tc.make(project.path, "bench", "host")
        options = {"priorities": priorities} if priorities != "weighted" else {
            "backend": "daqp", "backend_settings": {"primal_tol": 1e-9}}
        python = make_allocator("qp", **options)
        row = {"priorities": priorities, "precision": "float32" if float32 else "double",
               "solver_core": "float" if project.tables.single_precision_core else "double"}
        for name, wrenches in sets.items():
            results = [python.allocate(w) for w in wrenches]
            c = tc.run_harness(project.path, wrenches)
            row[f"{name}_status_share"] = float(np.mean(c.status == [codes[r.status.value] for r in results]))
            row[f"{name}_forces_share"] = float(np.mean(forces_agree(c.forces, np.array([r.forces_flat for r in results]))))
            row[f"{name}_fallbacks"] = int(np.sum(c.status == codes["fallback"]))
            # the C's outputs checked in double: the largest breach of a limit [N]
            row[f"{name}_limit_violation"] = float(max(limit_violation(f, python.limits) for f in c.forces))
            compute, _, _ = tc.time_host(project.path, wrenches, repeats=REPEATS)
            row[f"{name}_host"] = asdict(TimeStats.of(f"{priorities} {row['precision']} {name}", compute))
        row["coverage"] = float(np.mean([meets(python.allocate(w), python.effectiveness, "paper") for w in attainable]))
        if m4_tools:
            tc.make(project.path, "m4")
            size = tc.m4_size(project.path)
            row["m4_allocator_flash"], row["m4_allocator_ram"] = size.allocator_flash, size.allocator_ram
            row["counts"] = [line for core in ("m4", "m7") for line in tc.count_instructions(project.path, core).sets]
        rows.append(row)
    return rows


def main(quick: bool = False, out: Path | str = "benchmarks/results", seed: int = 0) -> int:
    n = 1000 if quick else 10000
    n_python = 50 if quick else 200
    n_coverage = 200 if quick else DemandSetSizes().box  # the allocation benchmark's box set
    orders = codegen_orders(n, seed)
    rows: list[TimeStats] = []
    attainable = attainable_box_demands(AttainabilitySolver(AttainabilityProblem.from_params(FlexbeeParams())),
                                        n_coverage, seed)
    m4_tools = tc.have_m4_tools()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        project = generate_allocator(tmp / "default_warm")
        tc.make(project.path, "bench", "host", "daqp-scan")
        # the same generated C with plain -O2 for the solver core too (the Makefile's SOLVER_CFLAGS emptied)
        plain = generate_allocator(tmp / "default_plain_o2")
        tc.make(plain.path, "bench", "SOLVER_CFLAGS=")
        iterations = {}
        for order, wrenches in orders.items():
            # side by side: the structured search, DAQP's own scan (the baseline) and plain -O2, run in
            # turn ROUNDS times; each call's compute time is its shortest over the rounds too, so a slow
            # spell of this shared machine does not fall on one variant only
            qp_single, pinv_single, _ = tc.time_host(project.path, wrenches)
            best = shortest_times({"qp": (project.path, tc.BENCH_HARNESS, wrenches),
                                   "scan": (project.path, tc.BENCH_HARNESS_DAQP_SCAN, wrenches),
                                   "plain": (plain.path, tc.BENCH_HARNESS, wrenches)})
            (qp_compute, pinv_compute), (scan_compute, _), (plain_compute, _) = best["qp"], best["scan"], best["plain"]
            rows += [TimeStats.of(f"C qp 16/5, {order}, single", qp_single),
                     TimeStats.of(f"C qp 16/5, {order}, compute", qp_compute),
                     TimeStats.of(f"C qp 16/5, DAQP's own scan, {order}, compute", scan_compute),
                     TimeStats.of(f"C qp 16/5, plain -O2, {order}, compute", plain_compute),
                     TimeStats.of(f"C pinv, {order}, single", pinv_single),
                     TimeStats.of(f"C pinv, {order}, compute", pinv_compute)]
            iterations[order] = {
                name: IterationStats.of(tc.run_harness(project.path, wrenches, harness=harness).iterations)
                for name, harness in (("structured search", tc.HOST_HARNESS),
                                      ("DAQP's own scan", tc.HOST_HARNESS_DAQP_SCAN))}
        # the history-free start from the rows the presolve's A+ w violates most (docs/codegen.md)
        pinv_start = generate_allocator(tmp / "default_pinv_start", pinv_start=True)
        tc.make(pinv_start.path, "bench", "host")
        for order, wrenches in orders.items():
            qp_compute, _, _ = tc.time_host(pinv_start.path, wrenches, repeats=REPEATS)
            rows.append(TimeStats.of(f"C qp 16/5 (pinv start), {order}, compute", qp_compute))
        allocator = make_allocator("qp")
        for order, wrenches in orders.items():
            seconds = []
            previous = None
            for w in wrenches[:n_python]:
                start = time.perf_counter()
                previous = allocator.allocate(w, previous=previous)
                seconds.append(time.perf_counter() - start)
            rows.append(TimeStats.of(f"Python qp 16/5 [daqp], {order} (first {n_python}), single", seconds))
        sweep = sweep_rows(tmp, orders, attainable, m4_tools)
        counts = instruction_rows(tmp, orders) if m4_tools else []
        precision = precision_rows(tmp, attainable, m4_tools)
    default_row = next(r for r in sweep if (r.facets, r.cap_rings) == DEFAULT_CONFIG)
    report = {
        "demands": n, "seed": seed, "repeats": REPEATS, "rounds": ROUNDS, "targets": TARGETS,
        "coverage_demands": n_coverage, "attainable": int(len(attainable)),
        "embedded_profile": dict(EMBEDDED_PROFILE),
        "host_times": [asdict(r) for r in rows],
        "iterations": {order: {name: asdict(s) for name, s in by.items()} for order, by in iterations.items()},
        "sweep": [{**asdict(r), "meets": r.meets()} for r in sweep],
        "instructions": [asdict(r) for r in counts],
        "precision": precision, "float32_targets": FLOAT32_TARGETS,
        "worst_stack_bytes": None if default_row.m4 is None else max(r.m4["stack_worst_path"] for r in sweep),
    }
    write_report(out, "codegen", report, markdown(report))
    return 0


def markdown(report: dict) -> str:
    lines = [f"Host time per call, default problem 16 facets / 5 cap rings ({report['demands']} seeded demands; box: "
             "independent draws, walk: a controller-like random walk from hover; single: one shot each, OS "
             f"preemptions of this shared 2-core machine included; compute: shortest of {report['repeats']} shots "
             f"from the same solver state, in each of {report['rounds']} rounds over the variants; C qp: the generated project's default build, structured constraint search, "
             "solver core with -funroll-loops; DAQP's own scan: the same build with the unpatched scan; plain -O2: "
             "the structured search without -funroll-loops)", "",
             "| allocator | calls | median us | p99 us | p99.9 us | max us |", "|---|---|---|---|---|---|"]
    for r in report["host_times"]:
        lines.append(f"| {r['label']} | {r['calls']} | {r['median_us']:.2f} | {r['p99_us']:.2f} | {r['p999_us']:.2f} | "
                     f"{r['max_us']:.1f} |")
    lines += ["", "DAQP iterations of the calls that ran the QP (default problem, warm start):", "",
              "| order | search | QP calls | median | p99 | max |", "|---|---|---|---|---|---|"]
    for order, by in report["iterations"].items():
        for name, s in by.items():
            lines.append(f"| {order} | {name} | {s['qp_calls']} | {s['median']:.0f} | {s['p99']:.0f} | {s['max']} |")
    lines += ["", f"Configuration sweep (coverage: share of the {report['attainable']} attainable demands among "
              f"{report['coverage_demands']} of the issue's box that the Python qp with these options meets; C "
              f"compute time as above ({report['rounds']} rounds over the configurations), double, box demands unless walk; M4F: float32 build, -Os, flash/RAM in bytes; "
              "probe = text / data / bss of the size probe (one flexbee_alloc call, start-up, no stdio); "
              "alloc = size probe minus empty probe, image = semihosting test harness with printf)", "",
              "| facets | rings | constraints | coverage | C = Py [N] | warm median us | warm p99 us | warm max us "
              "| cold median us | cold max us | walk median us | max iter | M4 probe text / data / bss "
              "| M4 alloc flash | M4 alloc RAM | M4 image flash | M4 image RAM | stack B |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in report["sweep"]:
        m4 = r["m4"]
        sizes = ("| " + f"{m4['text']} / {m4['data']} / {m4['bss']} | "
                 + " | ".join(str(m4[k]) for k in ("allocator_flash", "allocator_ram", "harness_flash", "harness_ram",
                                                    "stack_worst_path")) if m4 else "| - | - | - | - | - | -")
        lines.append(f"| {r['facets']} | {r['cap_rings']} | {r['constraints']} | {r['coverage']:.3f} | "
                     f"{r['agreement_n']:.1e}{'' if r['statuses_agree'] else ' (statuses differ)'} | "
                     f"{r['box_warm']['median_us']:.2f} | {r['box_warm']['p99_us']:.2f} | {r['box_warm']['max_us']:.1f} | "
                     f"{r['box_cold']['median_us']:.2f} | {r['box_cold']['max_us']:.1f} | {r['walk_warm']['median_us']:.2f} | "
                     f"{r['max_iterations']} {sizes} |")
    if report["instructions"]:
        lines += ["", f"Instructions per call on Cortex-M cores (embedded profile, float32 build, first "
                  f"{report['instructions'][0]['calls']} demands of the box, last of the walk, under qemu-system-arm -icount: a "
                  "count, not cycles; time = instructions / clock is a lower bound). M4F: FPv4-SP, the double "
                  "solver core in software; M7: FPv5-D16, double in hardware", "",
                  "| core | order | QP calls | median | p99 | max | pinv median | at clock | median us (>=) | max us (>=) |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in report["instructions"]:
            mhz = r["clock_hz"] / 1e6
            lines.append(f"| {r['core']} | {r['order']} | {r['qp_calls']} | {r['median']:.0f} | {r['p99']:.0f} | "
                         f"{r['max']:.0f} | {r['pinv_median']:.0f} | {mhz:.0f} MHz | {r['median'] / mhz:.0f} | "
                         f"{r['max'] / mhz:.0f} |")
    lines += ["", "Double vs float32 builds (default profile 16/5; the solver core is double except in the float32 "
              "build of levels), weighted (today's qp), hierarchy (priorities='hierarchy') and levels "
              "(priorities='levels') formulations, on the instruction "
              "counters' seeded sets (m4/count_sets.c: 300 box demands, 300 of a walk): statuses and forces "
              "(within max(1e-3 rel, 5 mN)) equal to the Python qp of the same formulation; host compute time; "
              "coverage of the attainable demands; M4F allocator flash/RAM; instructions per call from "
              "`make run-m4-count` / `make run-m7-count` (their JSON lines)", "",
              "| formulation | build | solver core | box statuses = | box forces = | walk statuses = | walk forces = "
              "| fallbacks | breach in double N | host box median / max us "
              "| host walk median us | coverage | M4F flash / RAM B | M4F box median / p99 / max | M4F walk median "
              "| M7 box median / max | M7 walk median |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in report.get("precision", []):
        counts = {(c["target"], c["set"]): c for c in r.get("counts", [])}

        def count(target, name, keys=("median",)):
            line = counts.get((target, name))
            return " / ".join(f"{line[k]}" for k in keys) if line else "-"

        lines.append(f"| {r['priorities']} | {r['precision']} | {r['solver_core']} | {r['box_status_share']:.3f} | {r['box_forces_share']:.3f} | "
                     f"{r['walk_status_share']:.3f} | {r['walk_forces_share']:.3f} | {r['box_fallbacks'] + r['walk_fallbacks']} | "
                     f"{max(r['box_limit_violation'], r['walk_limit_violation']):.1e} | "
                     f"{r['box_host']['median_us']:.2f} / {r['box_host']['max_us']:.1f} | "
                     f"{r['walk_host']['median_us']:.2f} | {r['coverage']:.3f} | "
                     f"{r.get('m4_allocator_flash', '-')} / {r.get('m4_allocator_ram', '-')} | "
                     f"{count('m4f', 'box', ('median', 'p99', 'max'))} | {count('m4f', 'walk')} | "
                     f"{count('m7', 'box', ('median', 'max'))} | {count('m7', 'walk')} |")
    ft = report.get("float32_targets", FLOAT32_TARGETS)
    lines += ["", f"Issue 15 targets (float32): M4F box median <= {ft['m4_box_median']}, max <= {ft['m4_box_max']}, "
              f"walk median <= {ft['m4_walk_median']} instructions; statuses equal on >= {ft['status_share']}; "
              f"coverage >= {ft['coverage']}; flash <= {ft['flash_bytes']} B, RAM <= {ft['ram_bytes']} B; host median "
              f"<= {ft['host_median_us']} us."]
    t = report["targets"]
    lines += ["", f"Targets: host median <= {t['host_median_us']} us, max <= {t['host_max_us']} us; M4F flash <= "
              f"{t['m4_flash_bytes']} B, RAM <= {t['m4_ram_bytes']} B (the allocator). Embedded profile: "
              f"{report['embedded_profile']}. Worst stack (deepest static chain from flexbee_alloc): "
              f"{report['worst_stack_bytes']} B."]
    return "\n".join(lines) + "\n"
