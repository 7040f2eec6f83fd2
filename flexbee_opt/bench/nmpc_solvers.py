"""NMPC solver back-ends side by side in closed loop: solve time median/p99/max and tracking.

Each back-end flies the same two scenarios of ``problems/`` (loaded with
:func:`~flexbee_opt.scenarios.load_scenario`, plant, path and mode schedule as there):

- ``circle``: ``problems/circle.toml`` (the paper's 1 m circle about (2.3, 2.8, 1.0) m, attitude
  zero, minimum-jerk speed ramp) flown at ``speed`` (default 2 m/s, the fast variant) for
  ``circle_duration`` (default 10 s, 500 steps at 50 Hz);
- ``transition``: ``problems/transition.toml`` (hover at 1 m, bend to the 30 deg inward grasp shape
  with alternate +-10 deg skew, hold locked, straighten again).

``wind`` is a constant world force [N] added to the scenario's, unknown to the controller's model.
Times are wall-clock per control step around ``NmpcController.compute`` (what a real loop pays,
Python overhead included) and the back-end's own solve time. ``--quick``: rti and gn-sqp only (unless
``--solvers``), 3 s of the circle and 4 s of the transition (into the locked phase).

Run: ``flexbee bench nmpc-solvers [--quick] [--solvers rti gn-sqp] [--speed 2] [--no-compile]``
(or ``python benchmarks/bench_nmpc_solvers.py``); writes nmpc_solvers.json and .md.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..control.nmpc import NmpcController
from ..control.nmpc_solvers import available_solvers
from ..control.ocp import NmpcSettings
from ..io_safety import write_text_atomic
from ..params import FlexbeeParams
from ..plant import Plant
from ..rotations import quat_error_angle
from ..scenarios import Scenario, load_scenario
from . import write_report

SOLVERS = ("rti", "rti-speed", "rti-no-lookahead", "gn-sqp", "ipopt", "fatrop")
QUICK_SOLVERS = ("rti", "gn-sqp")
#: Benchmark variants of a back-end: name -> (solver, solver options, look-ahead).
VARIANTS = {"rti-speed": ("rti", {"hpipm_mode": "speed"}, True), "rti-no-lookahead": ("rti", None, False)}
CIRCLE_DURATION = 10.0  # s: 500 steps at 50 Hz
QUICK_DURATIONS = {"circle": 3.0, "transition": 4.0}


def known_solvers() -> list[str]:
    return available_solvers() + sorted(VARIANTS)


def check_options(solvers: Sequence[str], speed: float, circle_duration: float | None) -> None:
    """ValueError naming the bad option, before anything is built or flown (None: the default duration)."""
    unknown = sorted(set(solvers) - set(known_solvers()))
    if unknown:
        raise ValueError(f"unknown solver(s) {unknown}; available: {known_solvers()}")
    if not (np.isfinite(speed) and speed > 0):
        raise ValueError(f"speed must be positive and finite [m/s], got {speed!r}")
    if circle_duration is not None and not (np.isfinite(circle_duration) and circle_duration > 0):
        raise ValueError(f"circle_duration must be positive and finite [s], got {circle_duration!r}")


def stats_ms(seconds) -> dict:
    """{median, p99, max} in milliseconds of times given in seconds."""
    ms = 1e3 * np.asarray(seconds, dtype=float)
    return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99)), "max": float(np.max(ms))}


def circle_at(speed: float) -> Scenario:
    """``problems/circle.toml`` with the path's speed set to ``speed`` [m/s]."""
    if not (np.isfinite(speed) and speed > 0):
        raise ValueError(f"speed must be positive and finite [m/s], got {speed!r}")
    scenario = load_scenario("circle")
    return dataclasses.replace(scenario, path=dataclasses.replace(scenario.path, speed=float(speed)))


def fly(solver: str, scenario: Scenario, duration: float, params: FlexbeeParams, compiled: bool,
        options: dict | None, lookahead: bool = True, wind=(0.0, 0.0, 0.0)) -> dict:
    """One closed-loop run; ``lookahead=False`` hides the schedule (the horizon holds the reference of now)."""
    trajectory = scenario.trajectory(params)
    built = time.perf_counter()
    controller = NmpcController(params, trajectory=trajectory if lookahead else None, solver=solver,
                                solver_options=options, compiled=compiled,
                                settings=NmpcSettings(dt=scenario.control_period))
    build_time = time.perf_counter() - built
    model = scenario.plant_model(params)
    p = scenario.plant_parameters(model)
    p[model.parameters.wind] += np.asarray(wind, dtype=float)
    plant = Plant(model, p, method=scenario.plant.method)  # the NMPC's model knows no wind
    x0 = scenario.initial_state(model)
    plant.reset(x0)
    controller.reset(x0)
    wall, solve, iterations, fallbacks = [], [], [], 0
    position_errors, attitude_errors, altitude_errors = [], [], []
    for k in range(int(round(duration / controller.dt))):
        t = k * controller.dt
        reference = trajectory.reference(t)
        started = time.perf_counter()
        out = controller.compute(t, plant.x, reference)
        wall.append(time.perf_counter() - started)
        solve.append(out.solve_time)
        iterations.append(out.iterations)
        fallbacks += out.status != "ok"
        x = plant.step(out.commands, controller.dt)
        after = trajectory.reference(t + controller.dt)
        layout = model.state
        position_errors.append(np.linalg.norm(x[layout.position] - after.position))
        altitude_errors.append(abs(x[layout.position][2] - after.position[2]))
        attitude_errors.append(float(quat_error_angle(x[layout.quaternion], after.attitude)))

    return {"solver": solver if lookahead else f"{solver} (no look-ahead)", "options": options or {},
            "compiled": compiled, "build_s": build_time,
            "steps": len(wall), "step_ms": stats_ms(wall), "solve_ms": stats_ms(solve),
            "iterations_median": float(np.median(iterations)), "iterations_max": int(np.max(iterations)),
            "fallbacks": int(fallbacks), "rmse_position_m": float(np.sqrt(np.mean(np.square(position_errors)))),
            "max_altitude_error_m": float(np.max(altitude_errors)),
            "max_attitude_error_deg": float(np.degrees(np.max(attitude_errors)))}


def markdown(rows) -> str:
    lines = ["| run | solver | step median ms | step p99 ms | step max ms | solve median ms | iterations (median/max) "
             "| fallbacks | position RMSE m | max altitude error m | max attitude error deg |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        label = row["solver"] + "".join(f" {k}={v}" for k, v in row["options"].items())
        lines.append(f"| {row['run']} | {label} | {row['step_ms']['median']:.2f} | {row['step_ms']['p99']:.2f} | "
                     f"{row['step_ms']['max']:.2f} | {row['solve_ms']['median']:.2f} | "
                     f"{row['iterations_median']:.0f}/{row['iterations_max']} | {row['fallbacks']} | "
                     f"{row['rmse_position_m']:.4f} | {row['max_altitude_error_m']:.4f} | "
                     f"{row['max_attitude_error_deg']:.3f} |")
    return "\n".join(lines) + "\n"


def main(quick: bool = False, out: Path | str = "benchmarks/results", seed: int = 0, *,
         solvers: Sequence[str] | None = None, speed: float = 2.0, circle_duration: float | None = None,
         wind=(0.0, 0.0, 0.0), compiled: bool = True, json_path: Path | str | None = None) -> int:
    """Fly every solver on both scenarios; ``seed`` is unused (nothing here is random). ``circle_duration``
    [s]: default CIRCLE_DURATION (--quick: QUICK_DURATIONS)."""
    solvers = list(solvers) if solvers else list(QUICK_SOLVERS if quick else SOLVERS)
    check_options(solvers, speed, circle_duration)
    if circle_duration is None:
        circle_duration = QUICK_DURATIONS["circle"] if quick else CIRCLE_DURATION
    params, settings = FlexbeeParams(), NmpcSettings()  # the controller's defaults (dt: each scenario's)
    transition = load_scenario("transition")
    runs = [("circle", circle_at(speed), circle_duration),
            ("transition", transition, QUICK_DURATIONS["transition"] if quick else transition.duration)]
    rows = []
    for name in solvers:
        solver, options, lookahead = VARIANTS.get(name, (name, None, True))
        for run, scenario, duration in runs:
            row = fly(solver, scenario, duration, params, compiled, options, lookahead, wind)
            rows.append({"run": run, **row})
    report = {"machine_cores": os.cpu_count(), "load_average_end": os.getloadavg()[0], "quick": quick,
              "horizon": settings.horizon, "dt": settings.dt, "circle_speed_m_s": speed, "wind_n": list(wind),
              "scenarios": {run: str(scenario.source.name) for run, scenario, _ in runs}, "rows": rows}
    write_report(out, "nmpc_solvers", report, markdown(rows))
    if json_path is not None:
        write_text_atomic(Path(json_path), json.dumps(report, indent=2) + "\n")
    return 0
