"""Perch benchmark: seeded random starts and pipe radii, planned then flown, with and without plant mismatch.

    flexbee bench perch [--quick] [--seed 0] [--out benchmarks/results]
    python benchmarks/bench_perch.py [--runs 50] [--seed 0] [--out benchmarks/results]

Each run: a pipe of radius R ~ U[0.035, 0.065] m at (0, 0, 1) along x, perched from R + 0.09 m above
its axis; a hover start ~ U([-2, 2] x [-1.5, 1.5] x [1.3, 2.0]) m (redrawn inside the pipe's clearance);
the minimum-energy approach at 0.8 m/s average over the straight distance (at least 2 s), checked in the
plant; then the whole perch flown by ``simulate()`` (the ``pid`` stack's mode manager: PID, locked-nozzle
controller, idle fans while perched; plant with fan lag, rope servos and the pipe contact) nominal and
with the controller issue's mismatch (wind (0.6, -0.4, 0) N, mass and inertia +10 %). Prints JSON and a
markdown table; writes perch.json and perch.md to ``out``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ..contact import Pipe
from ..io_safety import prepare_output_dir, write_text_atomic
from ..params import FlexbeeParams
from ..perching import solve_perch, verify_plan
from ..perching.flight import PerchTimings, fly_perch
from ..perching.problem import PerchScenario, build_perch_scenario
from ..scenarios import Disturbance

MISMATCH = Disturbance(wind_force=np.array([0.6, -0.4, 0.0]), mass_scale=1.1, inertia_scale=1.1)
RUNS, QUICK_RUNS = 50, 5
TIMINGS = PerchTimings(hold=1.5, hover=1.0)


def draw_perch(rng: np.random.Generator, params: FlexbeeParams) -> PerchScenario:
    """One seeded perch: the pipe's radius, a start clear of it, the minimum-energy approach problem."""
    radius = float(rng.uniform(0.035, 0.065))
    pipe = Pipe(centre=[0.0, 0.0, 1.0], radius=radius)
    while True:
        start = rng.uniform([-2.0, -1.5, 1.3], [2.0, 1.5, 2.0])
        if np.hypot(start[1], start[2] - 1.0) > radius + 0.3:
            break
    target = np.array([0.0, 0.0, 1.0 + radius + 0.19])
    duration = max(2.0, float(np.linalg.norm(target - start)) / 0.8)
    return build_perch_scenario(params, pipe, start, height=radius + 0.09, hold_time=1.5, objective="energy",
                                duration=duration, nodes=30, substeps=2)


def one_run(rng: np.random.Generator, params: FlexbeeParams) -> dict:
    scenario = draw_perch(rng, params)
    row = {"radius_m": scenario.problem.pipe.radius, "start": scenario.problem.start_position.tolist(),
           "grasp": scenario.grasp.feasible}
    if not scenario.grasp.feasible:
        return {**row, "planned": False, "reason": scenario.grasp.reason}
    plan = solve_perch(scenario.problem)
    check = verify_plan(plan) if plan.success else None
    row.update(planned=bool(plan.success and check.ok), plan_time_s=plan.solve_time, plan_status=plan.status,
               duration_s=plan.duration)
    if not row["planned"]:
        return row
    for label, disturbance in (("nominal", None), ("mismatch", MISMATCH)):
        row[label] = fly_perch(plan, scenario, timings=TIMINGS, disturbance=disturbance).metrics.as_dict()
    return row


def summarise(rows: list[dict]) -> dict:
    planned = [r for r in rows if r.get("planned")]
    plan_times = np.array([r["plan_time_s"] for r in planned]) if planned else np.zeros(1)
    summary = {"runs": len(rows), "planned": len(planned),
               "plan_time_s": {"median": float(np.median(plan_times)), "max": float(np.max(plan_times))}}
    for label in ("nominal", "mismatch"):
        flights = [r[label] for r in planned]
        ok = [f for f in flights if f["success"]]
        perch_times = [f["time_to_perch_s"] for f in ok if f["time_to_perch_s"] is not None]
        summary[label] = {
            "success": len(ok), "success_rate": len(ok) / max(len(rows), 1),
            "time_to_perch_s_median": float(np.median(perch_times)) if perch_times else None,
            "perched_error_mm_max": float(max((f["perched_position_error_m"] for f in ok), default=float("nan")) * 1e3),
            "final_error_mm_max": float(max((f["final_hover_error_m"] for f in ok), default=float("nan")) * 1e3),
            "attitude_error_deg_max": float(max((f["max_attitude_error_deg"] for f in ok), default=float("nan"))),
            "failures": sorted({f["reason"] for f in flights if not f["success"]}),
        }
    return summary


def markdown(summary: dict) -> str:
    lines = [("| plant | perched and back | success rate | time to perch, median [s] | worst perched error [mm] | "
              "worst final error [mm] | worst attitude error [deg] |"), "|---|---|---|---|---|---|---|"]
    for label in ("nominal", "mismatch"):
        s = summary[label]
        median = "-" if s["time_to_perch_s_median"] is None else f"{s['time_to_perch_s_median']:.2f}"
        lines.append(f"| {label} | {s['success']}/{summary['runs']} | {100 * s['success_rate']:.0f} % | "
                     f"{median} | {s['perched_error_mm_max']:.1f} | "
                     f"{s['final_error_mm_max']:.1f} | {s['attitude_error_deg_max']:.2f} |")
    lines.append("")
    lines.append(f"Planned {summary['planned']}/{summary['runs']}; planning time median "
                 f"{summary['plan_time_s']['median']:.2f} s, max {summary['plan_time_s']['max']:.2f} s (IPOPT, 2 cores).")
    return "\n".join(lines)


def main(quick: bool = False, out: Path = Path("benchmarks/results"), seed: int = 0, runs: int | None = None) -> int:
    """Run ``runs`` perches (default 50, ``quick`` 5), print JSON and the table, write perch.json and perch.md."""
    runs = (QUICK_RUNS if quick else RUNS) if runs is None else int(runs)
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    out = prepare_output_dir(Path(out))  # before the minutes of runs, so a bad folder fails now
    rng = np.random.default_rng(seed)
    params = FlexbeeParams()
    started = time.perf_counter()
    rows = []
    for number in range(1, runs + 1):
        rows.append(one_run(rng, params))
        outcome = ", ".join(f"{label} {'ok' if rows[-1][label]['success'] else 'FAILED'}"
                            for label in ("nominal", "mismatch") if label in rows[-1]) or "not planned"
        print(f"perch {number}/{runs}: {outcome}", file=sys.stderr, flush=True)
    summary = {**summarise(rows), "seed": seed, "wall_time_s": time.perf_counter() - started}
    write_text_atomic(out / "perch.json", json.dumps({"summary": summary, "runs": rows}, indent=2))
    table = markdown(summary)
    write_text_atomic(out / "perch.md", table + "\n")
    print(json.dumps(summary, indent=2))
    print(table)
    return 0
