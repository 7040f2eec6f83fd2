"""Every scenario under ``lab`` and ``outdoor`` with both controllers, one seeded run each (issue 12).

    flexbee bench conditions [--quick] [--seed 0] [--out benchmarks/results]
    python benchmarks/bench_conditions.py [--quick] [--seed 0] [--out benchmarks/results]

Per (scenario, conditions, controller): position RMSE and largest position error, largest attitude error, the
steps the controller fell back or the actuators saturated, the estimator's position error RMS, and whether the
plant integration gave up (a vehicle that tumbled). Scenarios are every flight scenario of ``problems/`` with the
default allocator (the paper's ``pinv``) and, as extra rows, the allocator comparisons the stress scenarios are
for: ``saturation_steps`` with pinv-clip, qp and exact; ``fan_degraded`` with qp told and not told of the fault.
``perch_pipe`` is planned once (nominal model) and flown by :func:`~flexbee_opt.perching.flight.fly_perch`
(the ``pid`` stack only: the perch has no NMPC). ``--quick`` flies 2 s of each (for CI and a first look).
Writes ``conditions.json`` and ``conditions.md`` into ``out`` (atomically; the folder is checked first).
"""

from __future__ import annotations

import logging
import math
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

from ..io_safety import prepare_output_dir
from ..metrics import compute_metrics
from ..params import FlexbeeParams
from ..scenarios import available_scenarios, load_scenario
from ..simulation import DEFAULT_ALLOCATOR, PlantFailure, build_controller, nmpc_available, simulate
from . import write_report

CONDITIONS = ("lab", "outdoor")
CONTROLLERS = ("pid", "nmpc")
NMPC_OPTIONS = {"compiled": True}  # as the controller benchmark: same controller, C-compiled functions
QUICK_DURATION = 2.0
#: (scenario, allocator, told of fan faults): the PID-only extra rows
EXTRA_RUNS = (("saturation_steps", "pinv-clip", False), ("saturation_steps", "qp", False),
              ("saturation_steps", "exact", False), ("fan_degraded", "qp", False), ("fan_degraded", "qp", True))


@dataclass(frozen=True)
class ConditionsRun:
    scenario: str
    conditions: str
    controller: str
    allocator: str
    seed: int
    simulated_s: float = 0.0
    rmse_position_m: float | None = None
    max_position_error_m: float | None = None
    max_attitude_error_deg: float | None = None
    steps_fallback: int = 0
    steps_saturated: int = 0
    estimate_rms_position_m: float | None = None
    failure: str = ""  # the plant gave up (a tumble) or the run could not start
    wall_time_s: float = 0.0
    note: str = ""


def _from_log(log, run: dict, failure: str = "") -> ConditionsRun:
    metrics = compute_metrics(log)
    estimate = metrics.estimator.get("estimate_rms_position_m") if metrics.estimator else None
    return ConditionsRun(**run, simulated_s=log.simulated_time, rmse_position_m=metrics.rmse_position_m,
                         max_position_error_m=metrics.max_position_error_m,
                         max_attitude_error_deg=metrics.max_attitude_error_deg, steps_fallback=metrics.steps_fallback,
                         steps_saturated=metrics.steps_saturated, estimate_rms_position_m=estimate, failure=failure,
                         wall_time_s=log.wall_time)


def fly(name: str, conditions: str, controller: str, seed: int, *, allocator: str = DEFAULT_ALLOCATOR,
        told: bool = False, duration: float | None = None, params: FlexbeeParams | None = None) -> ConditionsRun:
    """One flight of a scenario of ``problems/``; a plant failure is a result (the log up to it), not an error."""
    params = params if params is not None else FlexbeeParams()
    scenario = load_scenario(name)
    label = f"{allocator} (told)" if told else allocator
    run = dict(scenario=name, conditions=conditions, controller=controller, allocator=label, seed=seed)
    if told:
        from ..control.fault_aware import fault_informed_pid, scheduled_fan_faults

        ready = fault_informed_pid(scenario, params, scheduled_fan_faults(scenario, conditions), base=allocator)
    else:
        ready = build_controller(controller, scenario, params, allocator,
                                 nmpc_options=NMPC_OPTIONS if controller == "nmpc" else None)
    try:
        log = simulate(scenario, ready, allocator=allocator, params=params, duration=duration,
                       conditions=conditions, seed=seed)
    except PlantFailure as failure:
        return _from_log(failure.log, run, str(failure))
    return _from_log(log, run)


def fly_perch_pipe(conditions: str, seed: int, plan_and_scenario, *, quick: bool = False) -> ConditionsRun:
    """``perch_pipe`` as ``flexbee plan perch_pipe --conditions C --seed N`` flies it (pid stack)."""
    from ..perching.flight import PerchTimings, fly_perch

    plan, scenario = plan_and_scenario
    run = dict(scenario="perch_pipe", conditions=conditions, controller="pid", allocator=DEFAULT_ALLOCATOR, seed=seed)
    timings = PerchTimings(hold=0.5, hover=0.5) if quick else None
    flight = fly_perch(plan, scenario, timings=timings, conditions=conditions, seed=seed)
    result = _from_log(flight.log, run, flight.metrics.reason if not flight.metrics.success else "")
    verdict = "perched and back" if flight.metrics.success else "perch failed"
    return ConditionsRun(**{**result.__dict__, "note": verdict})


def run_benchmark(seed: int = 0, *, quick: bool = False, progress: bool = True) -> list[ConditionsRun]:
    from ..perching import load_perch_scenario, solve_perch

    nmpc, why = nmpc_available()
    duration = QUICK_DURATION if quick else None
    runs: list[ConditionsRun] = []

    def report(run: ConditionsRun) -> None:
        runs.append(run)
        if progress:
            state = f"FAILED ({run.failure})" if run.failure else "ok"
            rmse = "n/a" if run.rmse_position_m is None else f"{run.rmse_position_m * 100:.2f} cm"
            print(f"  {run.scenario} {run.conditions} {run.controller} {run.allocator}: RMSE {rmse}, {state} "
                  f"[{run.wall_time_s:.0f} s]", flush=True)

    for name in available_scenarios():
        for conditions in CONDITIONS:
            for controller in CONTROLLERS:
                if controller == "nmpc" and not nmpc:
                    report(ConditionsRun(name, conditions, controller, DEFAULT_ALLOCATOR, seed, failure=why))
                    continue
                report(fly(name, conditions, controller, seed, duration=duration))
    for name, allocator, told in EXTRA_RUNS:
        for conditions in CONDITIONS:
            report(fly(name, conditions, "pid", seed, allocator=allocator, told=told, duration=duration))
    perch = load_perch_scenario("perch_pipe")
    plan = solve_perch(perch.problem)
    for conditions in CONDITIONS:
        if plan.success:
            report(fly_perch_pipe(conditions, seed, (plan, perch), quick=quick))
        else:
            report(ConditionsRun("perch_pipe", conditions, "pid", DEFAULT_ALLOCATOR, seed,
                                 failure=f"no plan ({plan.status})"))
        report(ConditionsRun("perch_pipe", conditions, "nmpc", "-", seed, note="not flown: the perch has no NMPC"))
    return runs


def _cm(value: float | None) -> str:
    return "" if value is None or not math.isfinite(value) else f"{value * 100:.2f}"


def markdown(runs: list[ConditionsRun], seed: int, quick: bool) -> str:
    lines = [f"Seed {seed}. One run per row; the default allocator is the paper's `{DEFAULT_ALLOCATOR}`.",
             "",
             "| scenario | conditions | controller | allocator | flown [s] | position RMSE [cm] | max position error "
             "[cm] | max attitude error [deg] | fallback steps | saturated steps | estimate RMS [mm] | outcome |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        if r.rmse_position_m is None:
            lines.append(f"| {r.scenario} | {r.conditions} | {r.controller} | {r.allocator} | | | | | | | | "
                         f"{r.note or r.failure} |")
            continue
        outcome = f"plant gave up: {r.failure}" if r.failure else "completed"
        if r.note:
            outcome = f"{r.note}" + (f" ({r.failure})" if r.failure else "")
        estimate = "" if r.estimate_rms_position_m is None else f"{r.estimate_rms_position_m * 1e3:.2f}"
        lines.append(f"| {r.scenario} | {r.conditions} | {r.controller} | {r.allocator} | {r.simulated_s:.2f} | "
                     f"{_cm(r.rmse_position_m)} | {_cm(r.max_position_error_m)} | {r.max_attitude_error_deg:.2f} | "
                     f"{r.steps_fallback} | {r.steps_saturated} | {estimate} | {outcome} |")
    if quick:
        lines += ["", f"(--quick: {QUICK_DURATION:g} s of each scenario, a short perch hold.)"]
    return "\n".join(lines) + "\n"


def main(quick: bool = False, out: Path = Path("benchmarks/results"), seed: int = 0) -> int:
    """Run, print the JSON and the table, write ``conditions.json`` and ``conditions.md`` into ``out``."""
    out = Path(out)
    prepare_output_dir(out)  # before a run of many minutes, not after it
    logging.getLogger("flexbee_opt.control.nmpc").setLevel(logging.ERROR)  # each fallback is counted in the table
    started, load_before = time.perf_counter(), os.getloadavg()
    runs = run_benchmark(seed, quick=quick)
    table = markdown(runs, seed, quick)
    report = {"benchmark": "conditions", "quick": quick, "seed": seed, "conditions": list(CONDITIONS),
              "nmpc_options": NMPC_OPTIONS,
              "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine()},
              "wall_time_s": time.perf_counter() - started,
              "load_average_before_after": [load_before[0], os.getloadavg()[0]],
              "runs": [r.__dict__ for r in runs]}
    write_report(out, "conditions", report, table)
    return 0
