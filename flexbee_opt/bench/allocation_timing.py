"""Time per ``allocate()`` call for every allocator and QP back-end, side by side in one process.

Run ``flexbee bench allocation-timing [--quick] [--out DIR] [--seed 0]``: writes allocation_timing.json
and .md. Two seeded demand orders (:func:`~flexbee_opt.analysis.demand_sets.allocation_timing_orders`):
``walk`` (a correlated random walk around hover, as a controller asks, each call warm-started from the
previous result) and ``box`` (independent demands over a box well beyond the limits: many active
constraints, about 60 % unattainable). Times are the whole ``allocate()`` call (checks, solve, mixer
down to servo angles), not the solver alone. Slow back-ends and ``exact`` get the first tenth.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..allocation import make_allocator
from ..analysis.demand_sets import allocation_timing_orders
from ..params import FlexbeeParams
from . import write_report

#: Demands per order: full run (docs/allocation.md's table) and --quick.
DEMANDS, QUICK_DEMANDS = 3000, 300


@dataclass(frozen=True)
class Timing:
    allocator: str
    demands: str
    calls: int
    median_us: float
    p99_us: float
    ok: float  # fractions of calls
    degraded: float
    fallback: float
    largest_violation: float  # N


def time_allocator(label: str, allocator, name: str, demands: np.ndarray) -> Timing:
    times, statuses, violation = [], [], 0.0
    previous = None
    for w in demands:
        start = time.perf_counter()
        result = allocator.allocate(w, previous=previous)
        times.append(time.perf_counter() - start)
        previous = result if name == "walk" else None
        statuses.append(result.status.value)
        violation = max(violation, result.limit_violation)
    times_us = 1e6 * np.array(times)
    fraction = {s: statuses.count(s) / len(statuses) for s in ("ok", "degraded", "fallback")}
    return Timing(label, name, len(demands), float(np.median(times_us)), float(np.percentile(times_us, 99)),
                  fraction["ok"], fraction["degraded"], fraction["fallback"], violation)


def configurations(params: FlexbeeParams):
    yield "pinv", lambda: make_allocator("pinv", params)
    for backend in ("daqp", "osqp", "qrqp", "qpsolvers:daqp", "qpsolvers:clarabel"):
        yield f"qp/{backend}", lambda backend=backend: make_allocator("qp", params, backend=backend)
    yield "qp/daqp, no presolve", lambda: make_allocator("qp", params, presolve=False)
    yield "exact/ipopt", lambda: make_allocator("exact", params)
    yield "exact/sqpmethod", lambda: make_allocator("exact", params, solver="sqpmethod")


def markdown(rows: list[Timing]) -> str:
    lines = ["| allocator | demands | median us | p99 us | ok | degraded | fallback | largest violation N |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.allocator} | {r.demands} | {r.median_us:.0f} | {r.p99_us:.0f} | {r.ok:.3f} "
                     f"| {r.degraded:.3f} | {r.fallback:.3f} | {r.largest_violation:.2g} |")
    return "\n".join(lines) + "\n"


def main(quick: bool = False, out: Path | str = "benchmarks/results", seed: int = 0) -> int:
    n = QUICK_DEMANDS if quick else DEMANDS
    params = FlexbeeParams()
    orders = allocation_timing_orders(params, n, seed)
    rows = []
    for label, build in configurations(params):
        allocator = build()
        slow = label.startswith(("exact", "qp/qrqp", "qp/qpsolvers:clarabel", "qp/osqp"))
        for name, demands in orders.items():
            rows.append(time_allocator(label, allocator, name, demands[: n // 10] if slow else demands))
    write_report(out, "allocation_timing", {"demands": n, "seed": seed, "rows": [asdict(r) for r in rows]},
                 markdown(rows))
    return 0
