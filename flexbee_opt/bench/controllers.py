"""The controller benchmark: PID and NMPC on every scenario, side by side in one process.

Per (scenario, controller): position RMSE, max attitude error, max altitude error (whole run and
from the first mode switch on), solve time per step (median, p99, max; the PID's is its allocator's
or thrust solve's), wall time per simulated second, steps not ok / fallback. Scenarios run in turn,
each with both controllers, so machine noise hits both alike. The targets of issue 4 are checked
and reported (met / missed) with the numbers, never asserted.

Run: ``python benchmarks/bench_controllers.py`` or ``flexbee bench controllers [--quick] [--out DIR]``.
``--quick`` flies 3 s of each scenario (seconds, for CI and a first look; the targets then do not apply).
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from ..io_safety import prepare_output_dir, write_text_atomic
from ..metrics import FlightMetrics, compute_metrics
from ..params import FlexbeeParams
from ..scenarios import load_scenario
from ..simulation import DEFAULT_ALLOCATOR, ControllerUnavailable, build_controller, nmpc_available, simulate

SCENARIOS = ("circle", "circle_fast", "circle_disturbed", "transition", "transition_disturbed")
CONTROLLERS = ("pid", "pid-feedback", "nmpc")
#: ``pid-feedback``: the PID without the reference-acceleration feed-forward (pure feedback on
#: position and velocity, as the paper's planner feeds it); not part of the targets, shown for scale.
_PID_FEEDFORWARD = {"pid": True, "pid-feedback": False}
QUICK_DURATION = 3.0
#: The NMPC configuration benchmarked: the NMPC's default solver, its functions compiled to C.
NMPC_OPTIONS = {"compiled": True}


@dataclass(frozen=True)
class BenchRun:
    scenario: str
    controller: str
    metrics: FlightMetrics | None
    error: str = ""


@dataclass(frozen=True)
class TargetCheck:
    target: str
    value: str
    met: bool | None  # None: could not be checked (a run is missing)


def run_benchmark(scenarios=SCENARIOS, controllers=CONTROLLERS, *, quick: bool = False,
                  allocator: str = DEFAULT_ALLOCATOR, nmpc_options: dict | None = None, progress: bool = False
                  ) -> list[BenchRun]:
    params = FlexbeeParams()
    runs = []
    for name in scenarios:
        scenario = load_scenario(name)
        for controller_name in controllers:
            try:
                controller = build_controller("nmpc" if controller_name == "nmpc" else "pid", scenario, params,
                                              allocator,
                                              nmpc_options=NMPC_OPTIONS if nmpc_options is None else nmpc_options,
                                              acceleration_feedforward=_PID_FEEDFORWARD.get(controller_name, True))
            except ControllerUnavailable as error:
                runs.append(BenchRun(name, controller_name, None, str(error)))
                continue
            log = simulate(scenario, controller, allocator=allocator, params=params,
                           duration=QUICK_DURATION if quick else None, progress=progress,
                           conditions="ideal")  # the published controller table is the ideal world's
            log.controller = controller_name
            runs.append(BenchRun(name, controller_name, compute_metrics(log)))
    return runs


def _find(runs, scenario, controller) -> FlightMetrics | None:
    for run in runs:
        if run.scenario == scenario and run.controller == controller:
            return run.metrics
    return None


def check_targets(runs: list[BenchRun]) -> list[TargetCheck]:
    """Issue 4's targets against the measured numbers."""
    checks = []
    for controller in ("pid", "nmpc"):
        m = _find(runs, "circle", controller)
        checks.append(TargetCheck(f"circle 0.5 m/s: {controller} max attitude error <= 0.5 deg",
                                  "n/a" if m is None else f"{m.max_attitude_error_deg:.3f} deg",
                                  None if m is None else m.max_attitude_error_deg <= 0.5))
    pid, nmpc = _find(runs, "circle_fast", "pid"), _find(runs, "circle_fast", "nmpc")
    ratio = None if pid is None or nmpc is None else pid.rmse_position_m / max(nmpc.rmse_position_m, 1e-12)
    checks.append(TargetCheck("circle 2 m/s: NMPC RMSE at least 3x smaller than PID's",
                              "n/a" if ratio is None else f"PID/NMPC = {ratio:.2f}", None if ratio is None else ratio >= 3))
    pid, nmpc = _find(runs, "transition", "pid"), _find(runs, "transition", "nmpc")
    if nmpc is None:
        checks.append(TargetCheck("transition: NMPC altitude within 1 cm", "n/a", None))
        checks.append(TargetCheck("transition: NMPC altitude deviation <= 1/3 of PID's", "n/a", None))
    else:
        nmpc_alt = nmpc.max_altitude_error_after_switch_m or 0.0
        checks.append(TargetCheck("transition: NMPC altitude within 1 cm", f"{nmpc_alt * 100:.3f} cm", nmpc_alt <= 0.01))
        pid_alt = None if pid is None else (pid.max_altitude_error_after_switch_m or 0.0)
        checks.append(TargetCheck("transition: NMPC altitude deviation <= 1/3 of PID's",
                                  "n/a" if pid_alt is None else f"NMPC {nmpc_alt * 100:.3f} cm vs PID {pid_alt * 100:.3f} cm",
                                  None if pid_alt is None else nmpc_alt <= pid_alt / 3))
    solves = [r.metrics.solve_time_ms for r in runs if r.controller == "nmpc" and r.metrics is not None]
    if solves:
        median = max(s.median for s in solves)
        p99 = max(s.p99 for s in solves)
        checks.append(TargetCheck("NMPC median solve <= 5 ms (worst scenario)", f"{median:.2f} ms", median <= 5.0))
        checks.append(TargetCheck("NMPC p99 solve <= 10 ms (worst scenario)", f"{p99:.2f} ms", p99 <= 10.0))
    else:
        checks.append(TargetCheck("NMPC solve time targets", "n/a", None))
    return checks


def markdown(runs: list[BenchRun], checks: list[TargetCheck], quick: bool) -> str:
    lines = ["| scenario | controller | position RMSE [cm] | max attitude error [deg] | max altitude error [cm] "
             "| altitude error after switch [cm] | solve median / p99 / max [ms] | wall s per sim s | steps not ok |",
             "|---|---|---|---|---|---|---|---|---|"]
    for run in runs:
        m = run.metrics
        if m is None:
            lines.append(f"| {run.scenario} | {run.controller} | unavailable: {run.error} | | | | | | |")
            continue
        after = "-" if m.max_altitude_error_after_switch_m is None else f"{m.max_altitude_error_after_switch_m * 100:.3f}"
        s = m.solve_time_ms
        lines.append(f"| {run.scenario} | {run.controller} | {m.rmse_position_m * 100:.3f} | {m.max_attitude_error_deg:.3f} "
                     f"| {m.max_altitude_error_m * 100:.3f} | {after} | {s.median:.2f} / {s.p99:.2f} / {s.max:.2f} "
                     f"| {m.wall_time_per_simulated_s:.3f} | {m.steps_not_ok} |")
    lines += ["", "| target | measured | met |", "|---|---|---|"]
    for check in checks:
        verdict = "n/a" if check.met is None else ("yes" if check.met else "**no**")
        lines.append(f"| {check.target} | {check.value} | {verdict} |")
    if quick:
        lines += ["", f"(--quick: {QUICK_DURATION:g} s of each scenario; the targets are for full runs.)"]
    lines += ["", f"(1-minute load average when the run ended: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; "
              "solve and wall times are only meaningful on an otherwise idle machine.)"]
    return "\n".join(lines) + "\n"


def main(quick: bool = False, out: Path = Path("benchmarks/results"), seed: int = 0) -> int:
    """Run, print the table, write ``controllers.json`` and ``controllers.md`` into ``out``. ``seed`` is unused
    (the scenarios are deterministic); it is accepted for the common bench options."""
    available, why = nmpc_available()
    if not available:
        print(f"NMPC unavailable ({why}): the benchmark runs the PID only")
    started, load_before = time.perf_counter(), os.getloadavg()
    runs = run_benchmark(quick=quick, progress=not quick)
    checks = check_targets(runs)
    table = markdown(runs, checks, quick)
    out = prepare_output_dir(Path(out))
    report = {
        "benchmark": "controllers", "quick": quick, "allocator": DEFAULT_ALLOCATOR, "nmpc_options": NMPC_OPTIONS,
        "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine()},
        "wall_time_s": time.perf_counter() - started,
        # solve and wall times are only comparable on an otherwise idle machine: 1-minute load averages
        "load_average_before_after": [load_before[0], os.getloadavg()[0]],
        "runs": [{"scenario": r.scenario, "controller": r.controller, "error": r.error,
                  "metrics": None if r.metrics is None else r.metrics.to_dict()} for r in runs],
        "targets": [asdict(c) for c in checks],
    }
    write_text_atomic(out / "controllers.json", json.dumps(report, indent=2) + "\n")
    write_text_atomic(out / "controllers.md", table)
    print(json.dumps({"targets": report["targets"]}, indent=2))
    print(table)
    return 0
