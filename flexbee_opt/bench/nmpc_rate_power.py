"""Issue 13's oscillation target: the NMPC's body-rate power between 3 and 8 Hz after the return to full
actuation, in ``transition_disturbed`` (wind, +10 % mass and inertia) against the nominal ``transition``.

For each seed the NMPC flies both scenarios under the same conditions (``simulate(..., conditions=..., seed=seed)``:
the same drawn vehicle and sensor noise); per flight :func:`flexbee_opt.metrics.body_rate_band_power` (Welch, 64
samples at 50 Hz, summed over the three axes, from the first fully actuated row after the last locked or
transition row: t = 7 s in both). Per seed the ratio disturbed / nominal; over seeds its median with a bootstrap
95 % CI (:func:`flexbee_opt.bench.nmpc_robustness.median_ci`). The target: at most 2.

Run: ``flexbee bench nmpc-rate-power [--quick] [--seeds 5] [--conditions lab] [--jobs 2] [--allocator qp]
[--no-adaptation]``; writes nmpc_rate_power.{json,md}.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from . import write_report
from .nmpc_robustness import fly_log, median_ci, run_flights

SCENARIOS = ("transition", "transition_disturbed")  #: nominal first: the ratio is the second over the first
BAND_HZ = (3.0, 8.0)
TARGET_RATIO = 2.0
QUICK_SEEDS = 2


@dataclass(frozen=True)
class RateFlight:
    scenario: str
    seed: int
    band_power: float  #: [(rad/s)^2]
    after_s: float  #: the window's start (the return to full actuation) [s]
    max_rate: float  #: largest |body rate| component in that window [rad/s]
    rmse_m: float
    fallbacks: int
    plant_failure: bool
    wall_s: float


def fly(scenario: str, conditions: str, seed: int, allocator: str, nmpc_options: dict | None) -> RateFlight:
    from ..dynamics import STATE
    from ..metrics import body_rate_band_power, compute_metrics, last_return_to_full_actuation

    started = time.perf_counter()
    log, failed = fly_log(scenario, "nmpc", conditions, seed, None, allocator, nmpc_options)
    metrics = compute_metrics(log)
    try:
        after = last_return_to_full_actuation(log)
        power = body_rate_band_power(log, BAND_HZ, after)
        max_rate = float(np.max(np.abs(log.state[log.t >= after - 1e-9][:, STATE.angular_velocity])))
    except ValueError:  # the plant failed before a whole window after the return: no power to report
        if not failed:
            raise
        after, power, max_rate = float("nan"), float("nan"), float("nan")
    return RateFlight(scenario, seed, power, after, max_rate, metrics.rmse_position_m, metrics.steps_fallback, failed,
                      time.perf_counter() - started)


def summarise(flights: list[RateFlight]) -> dict:
    """Per seed the ratio of transition_disturbed's band power over transition's; its median and bootstrap CI."""
    by = {(f.scenario, f.seed): f for f in flights}
    seeds = sorted({f.seed for f in flights})
    rows = []
    for seed in seeds:
        nominal, disturbed = by[(SCENARIOS[0], seed)], by[(SCENARIOS[1], seed)]
        rows.append({"seed": seed, "nominal_power": nominal.band_power, "disturbed_power": disturbed.band_power,
                     "ratio": disturbed.band_power / nominal.band_power,
                     "fallbacks": {s: by[(s, seed)].fallbacks for s in SCENARIOS},
                     "max_rate_rad_s": {s: by[(s, seed)].max_rate for s in SCENARIOS}})
    ratios = np.array([r["ratio"] for r in rows])
    failed = [r["seed"] for r in rows if not np.isfinite(r["ratio"])]  # a plant failure: no window (counted below)
    ratios = ratios[np.isfinite(ratios)]
    median = float(np.median(ratios)) if ratios.size else float("nan")
    return {"seeds": rows, "ratio_median": median, "ratio_ci95": median_ci(ratios) if ratios.size else [median] * 2,
            "seeds_without_window": failed, "target_ratio": TARGET_RATIO,
            "target_met": bool(ratios.size and median <= TARGET_RATIO and not failed),
            "nmpc_fallbacks": int(sum(f.fallbacks for f in flights)),
            "plant_failures": int(sum(f.plant_failure for f in flights))}


def markdown(summary: dict, conditions: str, allocator: str, adaptation: bool) -> str:
    lines = [f"NMPC under `{conditions}` (fallback allocator `{allocator}`, adaptation {'on' if adaptation else 'off'}): "
             f"body-rate power {BAND_HZ[0]:g}-{BAND_HZ[1]:g} Hz after the return to full actuation, summed over the "
             "three axes [(rad/s)^2]", "",
             "| seed | transition | transition_disturbed | ratio | max rate rad/s (nominal/disturbed) | fallbacks |",
             "|---|---|---|---|---|---|"]
    for r in summary["seeds"]:
        rates, falls = r["max_rate_rad_s"], r["fallbacks"]
        lines.append(f"| {r['seed']} | {r['nominal_power']:.3e} | {r['disturbed_power']:.3e} | {r['ratio']:.2f} | "
                     f"{rates[SCENARIOS[0]]:.3f}/{rates[SCENARIOS[1]]:.3f} | "
                     f"{falls[SCENARIOS[0]] + falls[SCENARIOS[1]]} |")
    low, high = summary["ratio_ci95"]
    lines += ["", f"Ratio median {summary['ratio_median']:.2f}, bootstrap 95 % CI [{low:.2f}, {high:.2f}] "
                  f"(target <= {TARGET_RATIO:g}: {'met' if summary['target_met'] else 'not met'}); "
                  f"{summary['nmpc_fallbacks']} fallbacks, {summary['plant_failures']} plant failures."]
    return "\n".join(lines) + "\n"


def main(quick: bool = False, out="benchmarks/results", seed: int = 0, *, seeds: int | None = None,
         conditions: str = "lab", jobs: int = 1, allocator: str = "qp", adaptation: bool = True) -> int:
    """Seeds ``seed .. seed + seeds - 1`` (default 5; --quick 2) of both scenarios, full length."""
    from ..allocation import available_allocators
    from ..conditions.presets import available_conditions

    if conditions not in available_conditions():
        raise ValueError(f"unknown conditions {conditions!r}; available: {available_conditions()}")
    if allocator not in available_allocators():
        raise ValueError(f"unknown allocator {allocator!r}; available: {available_allocators()}")
    seeds = seeds if seeds is not None else (QUICK_SEEDS if quick else 5)
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds!r}")
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs!r}")
    options = None if adaptation else {"adaptation": False}
    tasks = [(s, conditions, seed + k, allocator, options) for k in range(seeds) for s in SCENARIOS]
    started = time.perf_counter()
    flights = run_flights(fly, tasks, jobs)
    summary = summarise(flights)
    report = {"conditions": conditions, "allocator": allocator, "nmpc_adaptation": adaptation,
              "band_hz": list(BAND_HZ), "seeds": list(range(seed, seed + seeds)), "jobs": jobs,
              "machine_cores": os.cpu_count(), "load_average_end": os.getloadavg()[0],
              "wall_s": time.perf_counter() - started, **summary, "flights": [f.__dict__ for f in flights]}
    write_report(out, "nmpc_rate_power", report, markdown(summary, conditions, allocator, adaptation))
    return 0
