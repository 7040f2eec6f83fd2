"""NMPC against the paper's PID over seeds under realistic conditions: paired position RMSE ratios.

For each scenario and seed, both controllers fly the same ``simulate(scenario, controller, conditions=...,
seed=seed)`` (the same drawn vehicle, sensor noise and wind for both); per flight: position RMSE, max
attitude, NMPC fallbacks and plant failures. Per scenario: the median RMSE of each, the median of the paired
ratio NMPC / PID and its bootstrap 95 % confidence interval (``scipy.stats.bootstrap``, percentile method,
the median of the ratios resampled over seeds), and the NMPC's fallback count (the issue's targets:
ratio <= 0.5 with the CI below 1 under ``lab``; no fallback). Scenarios of :data:`SCENARIOS` that are not in
``problems/`` are skipped (named in the report). Flights run in ``jobs`` processes.

Run: ``flexbee bench nmpc-robustness [--quick] [--seeds 20] [--conditions lab] [--jobs 2] [--allocator qp]``;
writes nmpc_robustness.{json,md}. ``--allocator``: the PID's (and the NMPC fallback's) allocator, default the
paper's pinv; the controller campaign flies qp. ``--no-adaptation``: the NMPC without its thrust-gain and CoM
estimate (docs/nmpc.md), to pair against the default on the same seeds.
"""

from __future__ import annotations

import logging
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy.stats import bootstrap

from . import write_report

#: the issue's scenarios; those another branch adds (the stress set) are used when present
SCENARIOS = ("circle_fast", "transition", "transition_aggressive", "circle_limit", "gust_locked")
QUICK = {"seeds": 3, "duration": 3.0}
CONTROLLERS = ("pid", "nmpc")


@dataclass(frozen=True)
class Flight:
    scenario: str
    controller: str
    seed: int
    rmse_m: float
    max_tilt_deg: float
    fallbacks: int
    plant_failure: bool
    wall_s: float
    simulated_s: float


def fly_log(scenario: str, controller: str, conditions: str, seed: int, duration: float | None,
             allocator: str = "pinv", nmpc_options: dict | None = None):
    """One flight's log and whether the plant failed (the log then ends there); ``nmpc_options`` go to the
    NMPC (``NmpcController`` keywords, e.g. ``{"adaptation": False}``)."""
    from ..params import FlexbeeParams
    from ..scenarios import load_scenario
    from ..simulation import PlantFailure, build_controller, simulate

    logging.getLogger("flexbee_opt.control.nmpc").setLevel(logging.ERROR)  # fallbacks are counted, not printed
    flown = controller
    if controller == "nmpc" and nmpc_options:  # else simulate() builds the same controller from its name
        flown = build_controller("nmpc", load_scenario(scenario), FlexbeeParams(), allocator, nmpc_options=nmpc_options)
    try:
        return simulate(scenario, flown, allocator=allocator, duration=duration, conditions=conditions,
                        seed=seed), False
    except PlantFailure as failure:
        return failure.log, True


def fly(scenario: str, controller: str, conditions: str, seed: int, duration: float | None,
        allocator: str = "pinv", nmpc_options: dict | None = None) -> Flight:
    started = time.perf_counter()
    log, failed = fly_log(scenario, controller, conditions, seed, duration, allocator, nmpc_options)
    error = log.position - log.position_ref
    fallbacks = sum(status == "fallback" for status in log.status) if controller == "nmpc" else 0
    return Flight(scenario, controller, seed, float(np.sqrt(np.mean(np.sum(error ** 2, axis=1)))),
                  float(np.degrees(np.max(np.abs(log.euler[:, 0:2])))), int(fallbacks), failed,
                  time.perf_counter() - started, log.simulated_time)


def run_flights(flight, tasks: list[tuple], jobs: int) -> list:
    """``flight(*task)`` for each task, in ``jobs`` processes (results in task order)."""
    if jobs == 1:
        return [flight(*task) for task in tasks]
    fly_log("circle_fast", "nmpc", "ideal", 0, 0.04)  # build (or load) the compiled NMPC once, before the workers
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(flight, *zip(*tasks)))


def median_ci(values: np.ndarray) -> list[float]:
    """Bootstrap 95 % CI of the median of ``values`` (percentile method, 5000 resamples, seeded); the range of the
    values when they cannot be resampled (one value, or all equal)."""
    values = np.asarray(values, dtype=float)
    if len(values) >= 2 and np.ptp(values) > 0:
        ci = bootstrap((values,), np.median, confidence_level=0.95, method="percentile", n_resamples=5000,
                       random_state=np.random.default_rng(0)).confidence_interval
        return [float(ci.low), float(ci.high)]
    return [float(np.min(values)), float(np.max(values))]


def summarise(flights: list[Flight], scenario: str) -> dict:
    by = {c: sorted((f for f in flights if f.scenario == scenario and f.controller == c), key=lambda f: f.seed)
          for c in CONTROLLERS}
    pid, nmpc = (np.array([f.rmse_m for f in by[c]]) for c in CONTROLLERS)
    ratios = nmpc / pid
    ci = median_ci(ratios)
    nmpc_flights = by["nmpc"]
    return {"scenario": scenario, "seeds": len(ratios), "pid_rmse_median_m": float(np.median(pid)),
            "nmpc_rmse_median_m": float(np.median(nmpc)), "ratio_median": float(np.median(ratios)),
            "ratio_ci95": ci, "nmpc_fallbacks": int(sum(f.fallbacks for f in nmpc_flights)),
            "nmpc_flights_with_fallback": int(sum(f.fallbacks > 0 for f in nmpc_flights)),
            "plant_failures": {c: int(sum(f.plant_failure for f in by[c])) for c in CONTROLLERS},
            "max_tilt_deg": {c: float(max(f.max_tilt_deg for f in by[c])) for c in CONTROLLERS},
            "nmpc_wall_per_simulated_s": float(sum(f.wall_s for f in nmpc_flights)
                                               / sum(f.simulated_s for f in nmpc_flights))}


def markdown(rows: list[dict], conditions: str, allocator: str = "pinv") -> str:
    lines = [f"Under `{conditions}`, allocator `{allocator}` (PID and NMPC fallback): position RMSE median over seeds, paired ratio NMPC / PID (bootstrap 95 % CI "
             "of its median)", "",
             "| scenario | seeds | PID RMSE cm | NMPC RMSE cm | ratio median | ratio 95 % CI | NMPC fallbacks "
             "(flights) | plant failures PID/NMPC | max tilt deg PID/NMPC | NMPC wall s per sim s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scenario']} | {r['seeds']} | {100 * r['pid_rmse_median_m']:.3f} | "
                     f"{100 * r['nmpc_rmse_median_m']:.3f} | {r['ratio_median']:.2f} | "
                     f"[{r['ratio_ci95'][0]:.2f}, {r['ratio_ci95'][1]:.2f}] | {r['nmpc_fallbacks']} "
                     f"({r['nmpc_flights_with_fallback']}) | "
                     f"{r['plant_failures']['pid']}/{r['plant_failures']['nmpc']} | "
                     f"{r['max_tilt_deg']['pid']:.1f}/{r['max_tilt_deg']['nmpc']:.1f} | "
                     f"{r['nmpc_wall_per_simulated_s']:.2f} |")
    return "\n".join(lines) + "\n"


def main(quick: bool = False, out="benchmarks/results", seed: int = 0, *, seeds: int | None = None,
         conditions: str = "lab", scenarios=None, jobs: int = 1, duration: float | None = None,
         allocator: str = "pinv", adaptation: bool = True) -> int:
    """Seeds ``seed .. seed + seeds - 1`` (default 20; --quick 3 seeds of 3 s) of each scenario, both controllers;
    ``adaptation=False``: the NMPC without its thrust-gain and CoM estimate (the prediction's nominal vehicle)."""
    from ..conditions.presets import available_conditions
    from ..scenarios import PROBLEMS_DIR

    if conditions not in available_conditions():
        raise ValueError(f"unknown conditions {conditions!r}; available: {available_conditions()}")
    seeds = seeds if seeds is not None else (QUICK["seeds"] if quick else 20)
    if seeds < 2:
        raise ValueError(f"seeds must be >= 2 for a confidence interval, got {seeds!r}")
    from ..allocation import available_allocators

    if allocator not in available_allocators():
        raise ValueError(f"unknown allocator {allocator!r}; available: {available_allocators()}")
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs!r}")
    duration = duration if duration is not None else (QUICK["duration"] if quick else None)
    wanted = list(scenarios) if scenarios else list(SCENARIOS)
    present = [s for s in wanted if (PROBLEMS_DIR / f"{s}.toml").is_file()]
    missing = [s for s in wanted if s not in present]
    if scenarios and missing:
        raise ValueError(f"unknown scenario(s) {missing}; problems/ has none of that name")
    nmpc_options = None if adaptation else {"adaptation": False}
    tasks = [(s, c, conditions, seed + k, duration, allocator, nmpc_options) for s in present for k in range(seeds)
             for c in CONTROLLERS]
    started = time.perf_counter()
    flights = run_flights(fly, tasks, jobs)
    rows = [summarise(flights, s) for s in present]
    report = {"conditions": conditions, "allocator": allocator, "nmpc_adaptation": adaptation, "seeds": list(range(seed, seed + seeds)), "duration_s": duration,
              "skipped_scenarios": missing, "jobs": jobs, "machine_cores": os.cpu_count(),
              "load_average_end": os.getloadavg()[0], "wall_s": time.perf_counter() - started, "rows": rows,
              "flights": [f.__dict__ for f in flights]}
    write_report(out, "nmpc_robustness", report, markdown(rows, conditions, allocator))
    return 0
