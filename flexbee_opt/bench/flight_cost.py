"""Flight cost: wall seconds per simulated second of one flight of ``circle``, per controller (issue 14).

    flexbee bench flight-cost [--quick] [--seed 0] [--out benchmarks/results] [--baseline CHECKOUT]
    python benchmarks/bench_flight_cost.py [--quick] [--seed 0] [--out benchmarks/results] [--baseline CHECKOUT]

Side by side in one run (the machine is shared, so only rows of the same run compare): ``pid`` and ``nmpc``
under ``ideal`` and ``lab``, each on the fixed-step RK4 plant with the compiled kernels (the default: plant and EKF
as C, docs/flight-cost.md), on the same plant and filter uncompiled (CasADi's rk, the NumPy EKF: the reference
the kernels are tested against, and the code before them) and on cvodes at 1e-10, and the plant alone (the PID's ideal flight's commands replayed through a fresh
plant, no controller). Each flight is flown ``repeats`` times; the table gives the fastest and the median
(wall time of the loop only: building the controller or loading the NMPC's compiled library is left out).
Then one PID flight under ``lab`` is profiled (cProfile), compiled and uncompiled, and split into where the
time goes. The load average
is recorded before and after. Writes ``flight_cost.json`` and ``flight_cost.md`` (atomically).
"""

from __future__ import annotations

import cProfile
import dataclasses
import json
import logging
import os
import platform
import pstats
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ..io_safety import prepare_output_dir
from ..params import FlexbeeParams
from ..plant import Plant
from ..scenarios import load_scenario
from ..simulation import build_controller, nmpc_available, simulate
from . import write_report

SCENARIO = "circle"
CONTROLLERS = ("pid", "nmpc")
CONDITIONS = ("ideal", "lab")
#: (label, plant method, compiled kernels): the default (compiled RK4 plant and EKF), the same flight on the
#: reference methods (CasADi's rk integrator, the NumPy EKF: the code before the kernels) and on cvodes
PLANTS = (("rk4", "rk4", None), ("rk4 uncompiled", "rk4", False), ("cvodes", "cvodes", None))
NMPC_OPTIONS = {"compiled": True}  # as the controller and conditions benchmarks
GOAL_PID_LAB = 0.02  # wall s per simulated s (issue 14: 50x real time)
#: Where the time of a flight goes: component -> the functions (file suffix, name) whose cumulative time it is.
COMPONENTS = {
    "plant integration": [("plant.py", "step"), ("plant.py", "advance")],
    "estimator (EKF predict, fuse)": [("estimator.py", "predict"), ("estimator.py", "fuse")],
    "estimator logging (error, NEES)": [("estimator.py", "error"), ("estimator.py", "nees_of_error")],
    "sensors (IMU, pose)": [("sensors.py", "measure"), ("sensors.py", "sample"), ("runtime.py", "_imu_truth")],
    "actuator pipeline (delay, servos)": [("latency.py", "segments")],
    "controller (PID loops)": [("pid.py", "body_wrench"), ("pid.py", "_body_wrench_floats")],
    "allocator (pinv + mixer)": [("base.py", "allocate")],
    "reference": [("scenarios.py", "reference")],
    "log rows": [("simulation.py", "add")],
}


def _scenario(plant: str):
    scenario = load_scenario(SCENARIO)
    return dataclasses.replace(scenario, plant=dataclasses.replace(scenario.plant, method=plant))


def fly(controller: str, conditions: str, plant: str, seed: int, duration: float, params: FlexbeeParams,
        compiled: bool | None = None):
    """One flight; the controller is built before the clock starts."""
    scenario = _scenario(plant)
    ready = build_controller(controller, scenario, params, nmpc_options=NMPC_OPTIONS if controller == "nmpc" else None)
    return simulate(scenario, ready, params=params, duration=duration, conditions=conditions, seed=seed,
                    compiled=compiled)


def plant_alone(commands: np.ndarray, dt: float, plant: str, params: FlexbeeParams,
                compiled: bool | None = None) -> float:
    """Wall seconds per simulated second of the plant stepped through ``commands`` (one per period), alone."""
    scenario = _scenario(plant)
    model = scenario.plant_model(params)
    integrator = Plant(model, scenario.plant_parameters(model), method=plant, abstol=scenario.plant.tolerance,
                       reltol=scenario.plant.tolerance, compiled=compiled)
    integrator.reset(scenario.initial_state(model))
    start = time.perf_counter()
    for u in commands:
        integrator.step(u, dt)
    return (time.perf_counter() - start) / (len(commands) * dt)


#: One PID flight of the baseline tree, in a process of its own (its package on PYTHONPATH): prints the loop's wall
#: seconds per simulated second and the position RMSE as JSON. Only API every version has is used.
_BASELINE_FLIGHT = """
import json, sys
import numpy as np
from flexbee_opt.params import FlexbeeParams
from flexbee_opt.scenarios import load_scenario
from flexbee_opt.simulation import build_controller, simulate
conditions, seed, duration = sys.argv[1], int(sys.argv[2]), (float(sys.argv[3]) if sys.argv[3] != "None" else None)
params, scenario = FlexbeeParams(), load_scenario("circle")
log = simulate(scenario, build_controller("pid", scenario, params), params=params, duration=duration,
               conditions=conditions, seed=seed)
e = log.position - log.position_ref
print(json.dumps({"wall_per_sim": log.wall_time / log.simulated_time,
                  "rmse_position_m": float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))}))
"""


def baseline_flight(baseline: Path, conditions: str, seed: int, duration: float | None) -> dict:
    """The PID flight of ``circle`` flown by the package in ``baseline`` (a checkout, e.g. a worktree of main)."""
    env = {**os.environ, "PYTHONPATH": str(baseline)}
    done = subprocess.run([sys.executable, "-c", _BASELINE_FLIGHT, conditions, str(seed), str(duration)], env=env,
                          capture_output=True, text=True, check=True, cwd=str(baseline))
    return json.loads(done.stdout.strip().splitlines()[-1])


def _commit(path: Path) -> str:
    try:
        return subprocess.run(["git", "-C", str(path), "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def where_time_goes(seed: int, duration: float, params: FlexbeeParams, compiled: bool | None = None) -> dict:
    """cProfile of one PID flight under ``lab`` (default plant): each component's share of the loop."""
    scenario = load_scenario(SCENARIO)
    ready = build_controller("pid", scenario, params)
    profile = cProfile.Profile()
    profile.enable()
    log = simulate(scenario, ready, params=params, duration=duration, conditions="lab", seed=seed, compiled=compiled)
    profile.disable()
    stats = pstats.Stats(profile).stats  # (file, line, name) -> (calls, primitive calls, own, cumulative, callers)
    loop = max(cumulative for (file, _, name), (_, _, _, cumulative, _) in stats.items()
               if file.endswith("simulation.py") and name == "simulate")
    shares = {}
    for component, functions in COMPONENTS.items():
        seconds = sum(cumulative for (file, _, name), (_, _, _, cumulative, _) in stats.items()
                      if (os.path.basename(file), name) in functions)
        shares[component] = {"profiled_s": seconds, "share": seconds / loop}
    shares["other (loop glue, command clipping, conditions' wind)"] = {
        "profiled_s": loop - sum(v["profiled_s"] for v in shares.values()),
        "share": 1.0 - sum(v["share"] for v in shares.values())}
    kernels = "compiled kernels" if compiled is not False else "uncompiled (CasADi rk, NumPy EKF)"
    return {"flight": f"{SCENARIO} pid lab seed {seed}, {log.simulated_time:g} s, default plant "
                      f"({scenario.plant.method}), {kernels}", "profiled_loop_s": loop, "components": shares}


def run_benchmark(seed: int = 0, *, quick: bool = False, baseline: Path | None = None) -> dict:
    params = FlexbeeParams()
    duration = 3.0 if quick else None
    repeats = 1 if quick else 3
    nmpc, why = nmpc_available()
    rows, commands, dt = [], None, None
    for controller in CONTROLLERS:
        if controller == "nmpc" and not nmpc:
            rows.append({"controller": controller, "skipped": why})
            continue
        for conditions in CONDITIONS:
            if baseline is not None and controller == "pid":  # the baseline's flight interleaved with this tree's
                walls, this, base = [], [], None
                for _ in range(repeats):
                    base = baseline_flight(baseline, conditions, seed, duration)
                    walls.append(base["wall_per_sim"])
                    log = fly(controller, conditions, "rk4", seed, duration, params)
                    this.append(log.wall_time / log.simulated_time)
                rows.append({"controller": controller, "conditions": conditions,
                             "plant": f"baseline {baseline.name} @ {_commit(baseline)} (interleaved with rk4: "
                                      f"{min(this):.4f})",
                             "simulated_s": log.simulated_time, "wall_per_sim_min": min(walls),
                             "wall_per_sim_median": statistics.median(walls), "repeats": repeats,
                             "interleaved_rk4_min": min(this), "rmse_position_m": base["rmse_position_m"],
                             "load_average_1min": os.getloadavg()[0], "baseline": str(baseline)})
                print(f"  {controller} {conditions} baseline: {min(walls):.4f} s/s (this tree {min(this):.4f})",
                      flush=True)
            for plant, method, compiled in PLANTS:
                walls, log = [], None
                for _ in range(repeats):
                    log = fly(controller, conditions, method, seed, duration, params, compiled)
                    walls.append(log.wall_time / log.simulated_time)
                e = log.position - log.position_ref
                rows.append({"controller": controller, "conditions": conditions, "plant": plant,
                             "simulated_s": log.simulated_time, "wall_per_sim_min": min(walls),
                             "wall_per_sim_median": statistics.median(walls), "repeats": repeats,
                             "rmse_position_m": float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))),
                             "load_average_1min": os.getloadavg()[0]})
                print(f"  {controller} {conditions} {plant}: {min(walls):.4f} s/s", flush=True)
                if controller == "pid" and conditions == "ideal" and plant == PLANTS[0][0]:
                    commands, dt = log.commands, log.dt
    alone = {plant: min(plant_alone(commands, dt, method, params, compiled) for _ in range(repeats))
             for plant, method, compiled in PLANTS}
    return {"rows": rows, "plant_alone": alone, "profile": where_time_goes(seed, duration, params),
            "profile_uncompiled": where_time_goes(seed, duration, params, compiled=False)}


def markdown(result: dict, seed: int, quick: bool, load: tuple[float, float]) -> str:
    alone = result["plant_alone"]
    lines = [f"`{SCENARIO}`, seed {seed}: wall seconds per simulated second of the closed loop (sensors, estimator, "
             f"controller, allocator, actuators, plant, logging), fastest and median of the repeats; the plant alone "
             f"replays the PID's ideal commands. Load average (1 min) {load[0]:.2f} before, {load[1]:.2f} after, "
             f"on {os.cpu_count()} cores.", "",
             "| controller | conditions | plant | wall/sim fastest | wall/sim median | x real time | plant alone "
             "| position RMSE [cm] | load (1 min) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        if "skipped" in r:
            lines.append(f"| {r['controller']} | | | | | | | | skipped: {r['skipped']} |")
            continue
        lines.append(f"| {r['controller']} | {r['conditions']} | {r['plant']} | {r['wall_per_sim_min']:.4f} | "
                     f"{r['wall_per_sim_median']:.4f} | {1 / r['wall_per_sim_min']:.0f} | "
                     f"{alone[r['plant']] if r['plant'] in alone else float('nan'):.4f} | "
                     f"{r['rmse_position_m'] * 100:.4f} | {r['load_average_1min']:.2f} |")
    before, after = result["profile_uncompiled"], result["profile"]
    lines += ["", f"Where the time goes: {SCENARIO} pid lab seed {seed}, cProfile (its overhead inflates small Python "
                  f"calls; shares, not seconds, are the figure), with the compiled kernels (profiled loop "
                  f"{after['profiled_loop_s']:.2f} s) and without them (CasADi rk, NumPy EKF: "
                  f"{before['profiled_loop_s']:.2f} s).", "",
              "| component | compiled [s] | share | uncompiled [s] | share |", "|---|---|---|---|---|"]
    for component, v in sorted(after["components"].items(), key=lambda kv: -kv[1]["share"]):
        b = before["components"][component]
        lines.append(f"| {component} | {v['profiled_s']:.3f} | {v['share'] * 100:.0f} % | {b['profiled_s']:.3f} | "
                     f"{b['share'] * 100:.0f} % |")
    if "instructions" in result:
        from .flight_instructions import markdown as instruction_table

        lines += ["", "Instructions per simulated second (callgrind; the load does not move them):", "",
                  instruction_table(result["instructions"]).rstrip()]
    lines += ["", f"Goal (issue 14): pid under lab <= {GOAL_PID_LAB} s/s."]
    if quick:
        lines += ["", "(--quick: 3 s flights, one repeat.)"]
    return "\n".join(lines) + "\n"


def main(quick: bool = False, out: Path = Path("benchmarks/results"), seed: int = 0,
         baseline: Path | None = None, instructions: bool = False) -> int:
    """Run, print the JSON and the table, write ``flight_cost.json`` and ``flight_cost.md`` into ``out``.

    ``baseline``: a checkout of the package (e.g. ``git worktree add /tmp/base main``) whose PID flights are flown
    in processes of their own, interleaved with this tree's, and tabled beside them. ``instructions``: also the
    instructions per simulated second of a PID ``lab`` flight, this tree's and the baseline's, counted by callgrind
    (:mod:`flexbee_opt.bench.flight_instructions`; skipped with the reason when valgrind is missing)."""
    out = Path(out)
    if baseline is not None and not (Path(baseline) / "flexbee_opt" / "__init__.py").is_file():
        raise ValueError(f"--baseline {baseline}: no flexbee_opt package there")
    prepare_output_dir(out)
    logging.getLogger("flexbee_opt.control.nmpc").setLevel(logging.ERROR)
    started, load_before = time.perf_counter(), os.getloadavg()[0]
    result = run_benchmark(seed, quick=quick, baseline=None if baseline is None else Path(baseline).resolve())
    if instructions:
        from .flight_instructions import compare

        result["instructions"] = compare(Path(__file__).resolve().parents[2],
                                         None if baseline is None else Path(baseline).resolve(), seed=seed)
    load = (load_before, os.getloadavg()[0])
    report = {"benchmark": "flight_cost", "quick": quick, "seed": seed, "scenario": SCENARIO,
              "unit": "wall seconds per simulated second", "nmpc_options": NMPC_OPTIONS,
              "goal_pid_lab": GOAL_PID_LAB,
              "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine(),
                          "cores": os.cpu_count()},
              "load_average_before_after": list(load), "wall_time_s": time.perf_counter() - started, **result}
    write_report(out, "flight_cost", report, markdown(result, seed, quick, load))
    return 0
