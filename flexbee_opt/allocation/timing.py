"""Time per ``allocate()`` call for every allocator and QP back-end, side by side in one process.

Run ``python -m flexbee_opt.allocation.timing [--n 2000] [--json out.json]``: prints a markdown table
and the JSON. Two seeded demand sets: ``walk`` (a correlated random walk around hover, as a controller
asks, each call warm-started from the previous result) and ``box`` (independent demands over a box well
beyond the limits: many active constraints, about 60 % unattainable). Times are the whole
``allocate()`` call (checks, solve, mixer down to servo angles), not the solver alone.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass

import numpy as np

from ..params import FlexbeeParams
from . import make_allocator


@dataclass(frozen=True)
class Timing:
    allocator: str
    demands: str
    median_us: float
    p99_us: float
    ok: float  # fractions of calls
    degraded: float
    fallback: float
    largest_violation: float  # N


def demand_sets(params: FlexbeeParams, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    hover = np.array([0.0, 0.0, params.mass * params.gravity, 0.0, 0.0, 0.0])
    # Ornstein-Uhlenbeck around hover: correlated from call to call, spread (2.5, 2.5, 3 N, 0.12 N m), so
    # that the walk keeps touching the limits (pinv leaves the QP polytope on about a quarter of them).
    spread, reversion = np.array([2.5, 2.5, 3, 0.12, 0.12, 0.12]), 0.02
    walk = np.empty((n, 6))
    state = np.zeros(6)
    for k in range(n):
        state = (1 - reversion) * state + spread * np.sqrt(2 * reversion) * rng.normal(size=6)
        walk[k] = hover + state
    box = hover + np.array([0, 0, 4, 0, 0, 0]) + rng.uniform(-1, 1, (n, 6)) * np.array([12, 12, 16, 0.6, 0.6, 0.6])
    return {"walk": walk, "box": box}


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
    return Timing(label, name, float(np.median(times_us)), float(np.percentile(times_us, 99)), fraction["ok"],
                  fraction["degraded"], fraction["fallback"], violation)


def configurations(params: FlexbeeParams):
    yield "pinv", lambda: make_allocator("pinv", params)
    for backend in ("daqp", "osqp", "qrqp", "qpsolvers:daqp", "qpsolvers:clarabel"):
        yield f"qp/{backend}", lambda backend=backend: make_allocator("qp", params, backend=backend)
    yield "qp/daqp, no presolve", lambda: make_allocator("qp", params, presolve=False)
    yield "exact/ipopt", lambda: make_allocator("exact", params)
    yield "exact/sqpmethod", lambda: make_allocator("exact", params, solver="sqpmethod")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="demands per set (exact and slow back-ends: n / 10)")
    parser.add_argument("--json", help="also write the JSON here")
    args = parser.parse_args(argv)
    params = FlexbeeParams()
    sets = demand_sets(params, args.n)
    rows = []
    for label, build in configurations(params):
        allocator = build()
        slow = label.startswith(("exact", "qp/qrqp", "qp/qpsolvers:clarabel", "qp/osqp"))
        for name, demands in sets.items():
            rows.append(time_allocator(label, allocator, name, demands[: args.n // 10] if slow else demands))
    print("| allocator | demands | median us | p99 us | ok | degraded | fallback | largest violation N |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r.allocator} | {r.demands} | {r.median_us:.0f} | {r.p99_us:.0f} | {r.ok:.3f} | {r.degraded:.3f} "
              f"| {r.fallback:.3f} | {r.largest_violation:.2g} |")
    text = json.dumps([asdict(r) for r in rows], indent=1)
    print(text)
    if args.json:
        with open(args.json, "w") as handle:
            handle.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
