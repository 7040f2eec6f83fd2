"""The allocation benchmark: every allocator on the seeded demand sets, scored against the SOCP.

Per allocator and demand set (see docs/benchmarks.md for the definitions):

- ``met``: share of the attainable demands (SOCP verdict) whose commanded forces, under the exact
  model the plant flies (alpha-dependent arm, the plant's reaction-torque setting:
  ``Effectiveness.wrench_from_forces_exact``), meet the demand's force and its moment each within
  their own tolerance (:func:`~flexbee_opt.analysis.wrench_tolerance.wrench_met`, default
  :class:`~flexbee_opt.analysis.wrench_tolerance.WrenchTolerance`) *and* break no limit by more than
  VIOLATION_TOLERANCE (1e-6 N). ``wrench_met`` and ``within_limits`` are the two halves alone.
  ``met_exact_model`` is ``met`` again (the key of earlier reports, kept).
- ``met_paper_model``, ``wrench_met_paper_model``: the same in the paper's model (the constant A,
  fixed arm 0.5135 s), for every allocator, the exact one included.
- ``met_exact_model_coarse``: ``met`` with COARSE_WRENCH_TOLERANCE (1 % of each part, same floors):
  how many paper-model allocations the plant gets close to, when at 1e-3 the fixed arm fails them.
- ``met_mixed_units``: the rule of earlier reports, kept for comparison: relative wrench error
  |w - w_a| / max(|w|, 1) <= ATTAINED_TOLERANCE (1e-3, newtons and newton metres added) in the
  allocator's own model, and no limit broken. It is also what the allocators' ``ok`` status means.
- ``max_violation`` [N]: the largest limit breach over all the set's demands.
- ``unattainable_error``: mean |demand - achieved| per axis over the set's unattainable demands.
- time per call [us]: wall time of ``allocate()`` from Python, median and p99, measured twice.
  Interleaved: the allocators take turns per demand in a rotating order, so machine noise hits all of
  them alike, but each call starts with caches cooled by the others' (millisecond) solves.
  Back to back: each allocator runs a block of BLOCK_CALLS consecutive demands, the allocators taking
  turns per block, as a controller calls one allocator every period (up to BACK_TO_BACK_CALLS each).

Run: ``python benchmarks/bench_allocation.py`` or ``flexbee bench allocation [--quick] [--out DIR]``.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..allocation import ATTAINED_TOLERANCE, Allocator, available_allocators, make_allocator
from ..analysis.attainable import AttainabilityProblem, AttainabilitySolver, Verdict, hover_wrench
from ..analysis.demand_sets import DemandSet, DemandSetSizes, WrenchSlice, make_demand_sets, wrench_slice
from ..analysis.wrench_tolerance import (
    COARSE_WRENCH_TOLERANCE,
    DEFAULT_WRENCH_TOLERANCE,
    WrenchTolerance,
    wrench_met,
)
from ..io_safety import prepare_output_dir, write_text_atomic
from ..params import FlexbeeParams

#: A result breaks a limit when limit_violation exceeds this [N] (solver round-off stays far below).
VIOLATION_TOLERANCE = 1e-6
AXES = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
#: Bins of depth (demand_sets: 1 = on the inner set's rim) for counting the attainable demands missed.
DEPTH_EDGES = (0.9, 0.98, 0.995)
WARMUP_CALLS = 20
#: Back-to-back timing: consecutive calls per block, and calls per allocator at most.
BLOCK_CALLS = 50
BACK_TO_BACK_CALLS = 1000


@dataclass(frozen=True)
class AllocatorSpec:
    """One benchmarked configuration: a registered allocator name and its options."""

    label: str
    name: str
    options: tuple[tuple[str, object], ...] = ()

    def build(self, params: FlexbeeParams) -> Allocator:
        return make_allocator(self.name, params, **dict(self.options))


def default_specs(all_qp_backends: bool = True) -> list[AllocatorSpec]:
    """pinv, pinv with clipping, qp with each fixed-name back-end (default first; only it when
    ``all_qp_backends`` is False), exact: those that are registered."""
    registered = available_allocators()
    specs = [AllocatorSpec("pinv", "pinv"), AllocatorSpec("pinv-clip", "pinv", (("saturate", "clip"),))]
    if "qp" in registered:
        from ..allocation import qp_backends

        fixed = [name for name in qp_backends.available_backends() if ":" not in name] if all_qp_backends else []
        ordered = [qp_backends.DEFAULT_BACKEND] + [name for name in fixed if name != qp_backends.DEFAULT_BACKEND]
        specs += [AllocatorSpec(f"qp[{name}]", "qp", (("backend", name),)) for name in ordered]
    if "exact" in registered:
        specs.append(AllocatorSpec("exact", "exact"))
    return specs


@dataclass(frozen=True)
class BenchConfig:
    sizes: DemandSetSizes = field(default_factory=DemandSetSizes)
    seed: int = 0
    slice_points: int = 41  # grid points per side of each attainable-set slice (0: no slices)

    @classmethod
    def quick(cls, seed: int = 0) -> BenchConfig:
        return cls(sizes=DemandSetSizes(box=200, boundary=50, unattainable=50), seed=seed, slice_points=15)


@dataclass(frozen=True)
class Calls:
    """Raw per-demand outcomes of one allocator on one set of demands."""

    demands: np.ndarray  # (n, 6)
    achieved_exact: np.ndarray  # (n, 6) wrench of the commanded forces, exact model (the plant's)
    achieved_paper: np.ndarray  # (n, 6) the same in the paper model (constant A)
    relative_error: np.ndarray  # (n) own model, mixed units (the status rule)
    violation: np.ndarray  # (n) [N]
    error: np.ndarray  # (n, 6) demand - achieved, own model
    seconds: np.ndarray  # (n) wall time of allocate()
    solve_seconds: np.ndarray  # (n) the solver's part of it (AllocationResult.solve_time)
    fallback: np.ndarray  # (n) bool

    def wrench_met(self, model: str = "exact", tolerance: WrenchTolerance = DEFAULT_WRENCH_TOLERANCE) -> np.ndarray:
        """Force and moment each within ``tolerance`` in the ``exact`` or ``paper`` model."""
        if model not in ("exact", "paper"):
            raise ValueError(f"model must be 'exact' or 'paper', got {model!r}")
        achieved = self.achieved_exact if model == "exact" else self.achieved_paper
        return np.asarray(wrench_met(self.demands, achieved, tolerance), dtype=bool).reshape(len(self.demands))

    def met(self, model: str = "exact", tolerance: WrenchTolerance = DEFAULT_WRENCH_TOLERANCE) -> np.ndarray:
        return self.wrench_met(model, tolerance) & (self.violation <= VIOLATION_TOLERANCE)

    def met_mixed_units(self) -> np.ndarray:
        """The earlier reports' rule (module docstring), own model."""
        return (self.relative_error <= ATTAINED_TOLERANCE) & (self.violation <= VIOLATION_TOLERANCE)


@dataclass(frozen=True)
class Score:
    """The scored row of one allocator on one demand set (module docstring)."""

    allocator: str
    demand_set: str
    demands: int
    attainable: int
    unattainable: int
    met: float | None  # exact model, per-part tolerance (module docstring)
    wrench_met: float | None  # exact model
    within_limits: float | None
    met_exact_model: float | None  # = met (earlier reports' key)
    met_paper_model: float | None
    wrench_met_paper_model: float | None
    met_exact_model_coarse: float | None  # exact model, COARSE_WRENCH_TOLERANCE
    met_mixed_units: float | None  # earlier reports' rule, own model
    max_violation: float
    unattainable_error: dict[str, float] | None  # axis -> mean |error|
    time_median_us: float
    time_p99_us: float
    fallbacks: int
    missed_by_depth: list[int]  # attainable demands not met, per bin of DEPTH_EDGES (len + 1 bins)


@dataclass(frozen=True)
class Timing:
    """Wall time of ``allocate()`` [us] for one allocator over every demand of every set."""

    allocator: str
    calls: int
    median_us: float
    p99_us: float
    max_us: float
    solver_median_us: float  # AllocationResult.solve_time: the solver alone, without checks, mixer and result
    solver_p99_us: float
    back_to_back_median_us: float | None = None  # blocks of consecutive calls (module docstring)
    back_to_back_p99_us: float | None = None
    back_to_back_calls: int = 0


@dataclass(frozen=True)
class SliceScore:
    """An attainable-set slice and the share of its attainable grid points each allocator meets."""

    slice: WrenchSlice
    reached: dict[str, np.ndarray]  # allocator label -> (points, points) bool grid, met in the exact model
    reached_share: dict[str, float]  # exact model
    figure: str | None
    reached_share_paper_model: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class BenchReport:
    config: BenchConfig
    specs: list[AllocatorSpec]
    sets: list[DemandSet]
    scores: list[Score]
    timing: list[Timing]
    slices: list[SliceScore]
    seconds: float
    load_average: tuple[float, float]  # 1-minute load average at the start and at the end of the run

    def score(self, allocator: str, demand_set: str) -> Score:
        return next(s for s in self.scores if s.allocator == allocator and s.demand_set == demand_set)

    def to_json(self) -> dict:
        box = [s for s in self.scores if s.demand_set == "box" and s.allocator == "pinv"]
        return {
            "config": {"sizes": asdict(self.config.sizes), "seed": self.config.seed,
                       "slice_points": self.config.slice_points, "attained_tolerance": ATTAINED_TOLERANCE,
                       "wrench_tolerance": DEFAULT_WRENCH_TOLERANCE.to_json(), "met_model": "exact",
                       "coarse_wrench_tolerance": COARSE_WRENCH_TOLERANCE.to_json(),
                       "violation_tolerance_N": VIOLATION_TOLERANCE, "depth_edges": list(DEPTH_EDGES)},
            "allocators": [{"label": s.label, "name": s.name, "options": dict(s.options)} for s in self.specs],
            "sets": [{"name": d.name, "description": d.description, "demands": len(d),
                      **{v.value: d.count(v) for v in Verdict}} for d in self.sets],
            "results": [asdict(s) for s in self.scores],
            "timing": [asdict(t) for t in self.timing],
            "slices": [{"name": s.slice.name, "axes": [AXES[k] for k in s.slice.axes],
                        "centre": s.slice.centre.tolist(), "points_per_side": int(s.slice.verdicts.shape[0]),
                        **{v.value: int((s.slice.verdicts == v.value).sum()) for v in Verdict},
                        "reached_share": s.reached_share, "reached_share_paper_model": s.reached_share_paper_model,
                        "figure": s.figure} for s in self.slices],
            "claims": {"pinv_within_limits_on_box_attainable": box[0].within_limits if box else None,
                       "model_md_value": 0.44},
            "environment": {"python": platform.python_version(), "machine": platform.machine(),
                            "processor": platform.processor() or "unknown", "numpy": np.__version__,
                            "cpus": os.cpu_count(), "load_average_start_end": list(self.load_average)},
            "seconds": self.seconds,
        }

    def to_markdown(self) -> str:
        return markdown_tables(self)


def _percent(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f} %"


def markdown_tables(report: BenchReport) -> str:
    sizes = ", ".join(f"{d.name} {len(d)} ({d.count(Verdict.ATTAINABLE)} attainable, "
                      f"{d.count(Verdict.UNATTAINABLE)} unattainable, {d.count(Verdict.AMBIGUOUS)} ambiguous, "
                      f"{d.count(Verdict.UNDECIDED)} undecided)"
                      for d in report.sets)
    lines = [f"Demand sets (seed {report.config.seed}): {sizes}. Run: {report.seconds:.0f} s on {os.cpu_count()} "
             f"CPUs, load average {report.load_average[0]:.1f} at the start, {report.load_average[1]:.1f} at the end.", "",
             f"Met = {DEFAULT_WRENCH_TOLERANCE.describe()} (force and moment each within its own tolerance) "
             f"and no limit broken by more than {VIOLATION_TOLERANCE:g} N, as a share of the SOCP-attainable "
             "demands. Exact model: the wrench the commanded forces give with the alpha-dependent arm and the "
             "plant's reaction-torque setting (what the plant flies); paper model: the constant A (fixed arm "
             f"0.5135 s). Coarse: the same with {COARSE_WRENCH_TOLERANCE.describe()}. Old rule: relative wrench error |w - w_a| / max(|w|, 1) <= {ATTAINED_TOLERANCE:g} "
             "(N and N m added) in the allocator's own model, the figure of earlier reports.", "",
             "| allocator | set | met (exact model) | met (paper model) | wrench met (exact) | wrench met (paper) "
             "| within limits | met (exact, coarse) | old rule (own model) | max violation [N] | median [us] | p99 [us] "
             "| fallbacks |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in report.scores:
        lines.append(f"| {s.allocator} | {s.demand_set} | {_percent(s.met)} | {_percent(s.met_paper_model)} "
                     f"| {_percent(s.wrench_met)} | {_percent(s.wrench_met_paper_model)} "
                     f"| {_percent(s.within_limits)} | {_percent(s.met_exact_model_coarse)} "
                     f"| {_percent(s.met_mixed_units)} | {s.max_violation:.3g} "
                     f"| {s.time_median_us:.0f} | {s.time_p99_us:.0f} | {s.fallbacks} |")
    edges = (0.0, *DEPTH_EDGES)
    bins = [f"{lo:g}-{hi:g}" for lo, hi in zip(edges, DEPTH_EDGES)] + [f">= {DEPTH_EDGES[-1]:g}"]
    lines += ["", "Attainable demands missed (met, exact model), by depth (distance from hover as a fraction of the way to the rim):", "",
              "| allocator | set | attainable | " + " | ".join(bins) + " |", "|---|---|---|" + "---|" * len(bins)]
    for s in report.scores:
        if s.attainable:
            lines.append(f"| {s.allocator} | {s.demand_set} | {s.attainable} | "
                         + " | ".join(str(c) for c in s.missed_by_depth) + " |")
    lines += ["", "Time per `allocate()` call from Python over all the sets' demands: interleaved (allocators taking "
              f"turns per demand) and back to back (blocks of {BLOCK_CALLS} consecutive calls, allocators taking turns "
              "per block, on a shuffled mix of the sets):", "",
              "| allocator | calls | median [us] | p99 [us] | max [us] | solver alone: median [us] | p99 [us] "
              "| back to back: calls | median [us] | p99 [us] |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for t in report.timing:
        b2b = (f"{t.back_to_back_calls} | {t.back_to_back_median_us:.0f} | {t.back_to_back_p99_us:.0f}"
               if t.back_to_back_calls else "0 | - | -")
        lines.append(f"| {t.allocator} | {t.calls} | {t.median_us:.0f} | {t.p99_us:.0f} | {t.max_us:.0f} "
                     f"| {t.solver_median_us:.0f} | {t.solver_p99_us:.0f} | {b2b} |")
    lines += ["", "Mean |demand - achieved| per axis on the unattainable demands (N, N m):", "",
              "| allocator | set | n | " + " | ".join(AXES) + " |", "|---|---|---|" + "---|" * len(AXES)]
    for s in report.scores:
        if s.unattainable_error is not None:
            lines.append(f"| {s.allocator} | {s.demand_set} | {s.unattainable} | "
                         + " | ".join(f"{s.unattainable_error[a]:.3g}" for a in AXES) + " |")
    if report.slices:
        labels = list(report.slices[0].reached_share)
        lines += ["", "Share of the SOCP-attainable points of each slice that an allocator meets, exact model "
                  "(paper model in brackets):", "",
                  "| slice | attainable points | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(labels)]
        for s in report.slices:
            lines.append(f"| {s.slice.name} | {int((s.slice.verdicts == Verdict.ATTAINABLE.value).sum())} | "
                         + " | ".join(f"{_percent(s.reached_share[k])} ({_percent(s.reached_share_paper_model.get(k))})"
                                      for k in labels) + " |")
    return "\n".join(lines) + "\n"


def run_calls(allocators: list[Allocator], wrenches: np.ndarray) -> list[Calls]:
    """Every allocator on every demand, taking turns per demand in a rotating order."""
    wrenches = np.asarray(wrenches, dtype=float)
    n, k = len(wrenches), len(allocators)
    rel, viol = np.zeros((k, n)), np.zeros((k, n))
    exact, paper = np.zeros((k, n, 6)), np.zeros((k, n, 6))
    err, secs, solve, fallback = np.zeros((k, n, 6)), np.zeros((k, n)), np.zeros((k, n)), np.zeros((k, n), dtype=bool)
    exact_wrench = [a.effectiveness.wrench_from_forces_exact for a in allocators]
    lengths = [a.effectiveness.default_lengths() for a in allocators]
    matrix_paper = [a.effectiveness.matrix_paper for a in allocators]
    for j, wrench in enumerate(wrenches):
        for step in range(k):
            i = (j + step) % k
            start = time.perf_counter()
            result = allocators[i].allocate(wrench)
            secs[i, j] = time.perf_counter() - start
            solve[i, j] = result.solve_time
            rel[i, j] = result.relative_wrench_error()
            viol[i, j] = result.limit_violation
            err[i, j] = result.wrench_unallocated
            fallback[i, j] = not result.found
            exact[i, j] = np.asarray(exact_wrench[i](result.forces_flat, lengths[i])).reshape(6)
            paper[i, j] = matrix_paper[i] @ result.forces_flat
    return [Calls(wrenches, exact[i], paper[i], rel[i], viol[i], err[i], secs[i], solve[i], fallback[i])
            for i in range(k)]


def _share(mask: np.ndarray, among: np.ndarray) -> float | None:
    return float(mask[among].mean()) if among.any() else None


def score_calls(label: str, demands: DemandSet, calls: Calls) -> Score:
    attainable, unattainable = demands.mask(Verdict.ATTAINABLE), demands.mask(Verdict.UNATTAINABLE)
    within = calls.violation <= VIOLATION_TOLERANCE
    error = None
    if unattainable.any():
        mean_abs = np.abs(calls.error[unattainable]).mean(axis=0)
        error = {axis: float(v) for axis, v in zip(AXES, mean_abs)}
    micro = calls.seconds * 1e6
    met = _share(calls.met(), attainable)
    return Score(
        allocator=label, demand_set=demands.name, demands=len(demands), attainable=int(attainable.sum()),
        unattainable=int(unattainable.sum()), met=met, wrench_met=_share(calls.wrench_met(), attainable),
        within_limits=_share(within, attainable), met_exact_model=met,
        met_paper_model=_share(calls.met("paper"), attainable),
        wrench_met_paper_model=_share(calls.wrench_met("paper"), attainable),
        met_exact_model_coarse=_share(calls.met(tolerance=COARSE_WRENCH_TOLERANCE), attainable),
        met_mixed_units=_share(calls.met_mixed_units(), attainable),
        max_violation=float(calls.violation.max()), unattainable_error=error,
        time_median_us=float(np.median(micro)), time_p99_us=float(np.percentile(micro, 99)),
        fallbacks=int(calls.fallback.sum()),
        missed_by_depth=np.bincount(np.digitize(demands.depths[attainable & ~calls.met()], DEPTH_EDGES),
                                    minlength=len(DEPTH_EDGES) + 1).tolist())


def default_slices(params: FlexbeeParams, solver: AttainabilitySolver, points: int) -> list[WrenchSlice]:
    """Mx-My and Fx-Fz through hover (the other components zero)."""
    hover = hover_wrench(params)
    return [wrench_slice(solver, "Mx-My at hover thrust", hover, (3, 4), points),
            wrench_slice(solver, "Fx-Fz, moments zero", hover, (0, 2), points)]


def pooled_timing(label: str, calls: list[Calls], back_to_back: np.ndarray | None = None) -> Timing:
    micro = np.concatenate([c.seconds for c in calls]) * 1e6
    solver_micro = np.concatenate([c.solve_seconds for c in calls]) * 1e6
    consecutive = {}
    if back_to_back is not None and back_to_back.size:
        consecutive = {"back_to_back_median_us": float(np.median(back_to_back) * 1e6),
                       "back_to_back_p99_us": float(np.percentile(back_to_back, 99) * 1e6),
                       "back_to_back_calls": int(back_to_back.size)}
    return Timing(allocator=label, calls=int(micro.size), median_us=float(np.median(micro)),
                  p99_us=float(np.percentile(micro, 99)), max_us=float(micro.max()),
                  solver_median_us=float(np.median(solver_micro)), solver_p99_us=float(np.percentile(solver_micro, 99)),
                  **consecutive)


def time_back_to_back(allocators: list[Allocator], wrenches: np.ndarray, block: int = BLOCK_CALLS,
                      limit: int = BACK_TO_BACK_CALLS) -> list[np.ndarray]:
    """Seconds per call of each allocator on the first ``limit`` demands, in blocks of consecutive calls,
    the allocators taking turns per block in a rotating order."""
    wrenches = wrenches[:limit]
    seconds = [np.zeros(len(wrenches)) for _ in allocators]
    for b, first in enumerate(range(0, len(wrenches), block)):
        for step in range(len(allocators)):
            i = (b + step) % len(allocators)
            for j in range(first, min(first + block, len(wrenches))):
                start = time.perf_counter()
                allocators[i].allocate(wrenches[j])
                seconds[i][j] = time.perf_counter() - start
    return seconds


def score_slices(grids: list[WrenchSlice], specs: list[AllocatorSpec], allocators: list[Allocator]) -> list[SliceScore]:
    """What each allocator meets on each grid. One qp back-end (the first, i.e. the default): the
    figures compare allocators, not QP solvers."""
    first_qp = next((spec for spec in specs if spec.name == "qp"), None)
    shown = [(spec, a) for spec, a in zip(specs, allocators) if spec.name != "qp" or spec is first_qp]
    scored = []
    for grid in grids:
        attainable = grid.verdicts.reshape(-1) == Verdict.ATTAINABLE.value
        calls = run_calls([a for _, a in shown], grid.wrenches)
        reached = {spec.label: c.met().reshape(grid.verdicts.shape) for (spec, _), c in zip(shown, calls)}
        share = {spec.label: float(c.met()[attainable].mean()) if attainable.any() else 0.0
                 for (spec, _), c in zip(shown, calls)}
        paper = {spec.label: float(c.met("paper")[attainable].mean()) if attainable.any() else 0.0
                 for (spec, _), c in zip(shown, calls)}
        scored.append(SliceScore(slice=grid, reached=reached, reached_share=share, figure=None,
                                 reached_share_paper_model=paper))
    return scored


def run_benchmark(config: BenchConfig | None = None, params: FlexbeeParams | None = None,
                  specs: list[AllocatorSpec] | None = None, out: Path | None = None) -> BenchReport:
    """Build sets and allocators, run and score them; with ``out``, write JSON, markdown and figures there."""
    start, load_start = time.perf_counter(), os.getloadavg()[0]
    config = config if config is not None else BenchConfig()
    params = params if params is not None else FlexbeeParams()
    specs = specs if specs is not None else default_specs()
    solver = AttainabilitySolver(AttainabilityProblem.from_params(params))
    sets = make_demand_sets(params, config.sizes, config.seed, solver)
    allocators = [spec.build(params) for spec in specs]
    hover = hover_wrench(params)
    for allocator in allocators:  # first calls pay one-off costs (caches, factorisations)
        for _ in range(WARMUP_CALLS):
            allocator.allocate(hover)
    scores, per_allocator = [], {spec.label: [] for spec in specs}
    for demands in sets:
        for spec, calls in zip(specs, run_calls(allocators, demands.wrenches)):
            scores.append(score_calls(spec.label, demands, calls))
            per_allocator[spec.label].append(calls)
    # Back to back over a mix of every set's demands (shuffled with the seed, so each block mixes them).
    pooled = np.concatenate([d.wrenches for d in sets])
    pooled = pooled[np.random.default_rng(config.seed).permutation(len(pooled))]
    consecutive = time_back_to_back(allocators, pooled)
    timing = [pooled_timing(spec.label, per_allocator[spec.label], b2b) for spec, b2b in zip(specs, consecutive)]
    slices = []
    if config.slice_points > 0:
        slices = score_slices(default_slices(params, solver, config.slice_points), specs, allocators)
    if out is not None:
        slices = write_figures(slices, Path(out))
    report = BenchReport(config=config, specs=specs, sets=sets, scores=scores, timing=timing, slices=slices,
                         seconds=time.perf_counter() - start, load_average=(load_start, os.getloadavg()[0]))
    if out is not None:
        write_report(report, Path(out))
    return report


def write_figures(slices: list[SliceScore], out: Path) -> list[SliceScore]:
    from ..plotting.attainable import save_slice_figure

    prepare_output_dir(out)
    written = []
    for k, s in enumerate(slices):
        path = out / f"allocation_slice_{k + 1}_{'_'.join(AXES[a].lower() for a in s.slice.axes)}.png"
        # panel titles say the model the share is in (the exact one, as the table's first column)
        save_slice_figure(s.slice, {f"{k}, exact model": v for k, v in s.reached.items()}, path, axis_names=AXES)
        written.append(SliceScore(slice=s.slice, reached=s.reached, reached_share=s.reached_share, figure=path.name,
                                  reached_share_paper_model=s.reached_share_paper_model))
    return written


def write_report(report: BenchReport, out: Path) -> None:
    prepare_output_dir(out)
    write_text_atomic(out / "allocation.json", json.dumps(report.to_json(), indent=2) + "\n")
    write_text_atomic(out / "allocation.md", report.to_markdown())


def main(quick: bool = False, out: Path | None = Path("benchmarks/results"), seed: int = 0) -> int:
    config = BenchConfig.quick(seed) if quick else BenchConfig(seed=seed)
    report = run_benchmark(config, out=out)
    print(json.dumps(report.to_json(), indent=2))
    print(report.to_markdown())
    if out is not None:
        print(f"wrote {Path(out) / 'allocation.json'}, {Path(out) / 'allocation.md'} and the slice figures "
              f"({report.seconds:.0f} s)")
    return 0
