"""NMPC solver back-ends side by side in closed loop: solve time median/p99/max and tracking.

Each back-end flies the same two runs against the shared plant (cvodes, commands input, exact arm):
- ``circle``: the paper's 1 m circle about (2.3, 2.8, 1.0) m, attitude held at zero, speed ramped
  from 0 to ``--speed`` (default 2 m/s, the issue's fast variant) over the first second;
- ``transition``: hover at 1 m, bend all nozzles to alpha = 30 deg (exits inward, alternate +-10 deg
  skew) over 1 s, hold locked, then straighten again over 1 s.
Times are wall-clock per control step around ``NmpcController.compute`` (what a real loop pays,
Python overhead included) and the back-end's own solve time. Prints JSON, then a markdown table.

    python benchmarks/bench_nmpc_solvers.py                      # all back-ends, compiled
    python benchmarks/bench_nmpc_solvers.py --solvers rti gn-sqp --no-compile --json out.json
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass

import numpy as np

from flexbee_opt.control.base import Mode, NozzleShape, Reference
from flexbee_opt.control.nmpc import NmpcController
from flexbee_opt.control.nmpc_solvers import available_solvers
from flexbee_opt.dynamics import FlexbeeModel
from flexbee_opt.params import FlexbeeParams
from flexbee_opt.plant import Plant
from flexbee_opt.rotations import quat_error_angle

CENTRE = np.array([2.3, 2.8, 1.0])


@dataclass(frozen=True)
class RampedCircle:
    radius: float = 1.0
    speed: float = 2.0
    ramp: float = 1.0

    def reference(self, t: float) -> Reference:
        w_max = self.speed / self.radius
        # phase of an angular rate ramped linearly from 0 to w_max over `ramp` seconds
        if t < self.ramp:
            phase, rate, rate_dot = 0.5 * w_max * t * t / self.ramp, w_max * t / self.ramp, w_max / self.ramp
        else:
            phase, rate, rate_dot = w_max * (t - 0.5 * self.ramp), w_max, 0.0
        c, s = math.cos(phase), math.sin(phase)
        r = self.radius
        return Reference(position=CENTRE + [r * c, r * s, 0.0], velocity=np.array([-r * s * rate, r * c * rate, 0.0]),
                         acceleration=np.array([-r * (c * rate ** 2 + s * rate_dot), r * (-s * rate ** 2 + c * rate_dot),
                                                0.0]))


@dataclass(frozen=True)
class BendAndBack:
    start: float = 0.5
    bend: float = 1.0
    hold: float = 1.5
    alpha: float = math.radians(30.0)
    skew: float = math.radians(10.0)

    def reference(self, t: float) -> Reference:
        position = np.array([0.0, 0.0, 1.0])
        t_locked, t_release = self.start + self.bend, self.start + self.bend + self.hold
        if t < self.start or t >= t_release + self.bend:
            return Reference(position=position)
        if t < t_locked:
            progress, mode = (t - self.start) / self.bend, Mode.TRANSITION
        elif t < t_release:
            progress, mode = 1.0, Mode.LOCKED
        else:
            progress, mode = 1.0 - (t - t_release) / self.bend, Mode.TRANSITION
        beta = np.radians([45.0, 135.0, 225.0, 315.0]) + self.skew * np.array([1.0, -1.0, 1.0, -1.0])
        return Reference(position=position, mode=mode,
                         nozzle_shape=NozzleShape(alpha=np.full(4, self.alpha * progress), beta=beta))

    @property
    def duration(self) -> float:
        return self.start + 2 * self.bend + self.hold + 0.5


def fly(solver: str, trajectory, duration: float, params: FlexbeeParams, compiled: bool, options: dict | None,
        lookahead: bool = True, wind=(0.0, 0.0, 0.0)):
    """One closed-loop run; ``lookahead=False`` hides the schedule (the horizon holds the reference of now)."""
    built = time.perf_counter()
    controller = NmpcController(params, trajectory=trajectory if lookahead else None, solver=solver,
                                solver_options=options, compiled=compiled)
    build_time = time.perf_counter() - built
    model = FlexbeeModel(params)
    plant = Plant(model, model.default_parameters(wind=wind))  # the NMPC's model knows no wind
    start = trajectory.reference(0.0)
    x0 = plant.model.hover_state(start.position)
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
        position_errors.append(np.linalg.norm(x[0:3] - after.position))
        altitude_errors.append(abs(x[2] - after.position[2]))
        attitude_errors.append(float(quat_error_angle(x[6:10], after.attitude)))

    def stats(values):
        ms = 1e3 * np.asarray(values)
        return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99)), "max": float(np.max(ms))}

    return {"solver": solver if lookahead else f"{solver} (no look-ahead)", "options": options or {},
            "compiled": compiled, "build_s": build_time,
            "steps": len(wall), "step_ms": stats(wall), "solve_ms": stats(solve),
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
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solvers", nargs="+", default=["rti", "rti-speed", "rti-no-lookahead", "gn-sqp", "ipopt",
                                                         "fatrop"],
                        help="back-ends, plus the variants rti-speed (HPIPM speed mode) and rti-no-lookahead "
                             "(the controller is not given the schedule)")
    parser.add_argument("--speed", type=float, default=2.0, help="circle speed [m/s]")
    parser.add_argument("--circle-duration", type=float, default=10.0, help="[s]; 500 steps at 50 Hz")
    parser.add_argument("--wind", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("FX", "FY", "FZ"),
                        help="constant world force on the plant [N], unknown to the controller's model")
    parser.add_argument("--no-compile", action="store_true", help="run the CasADi functions uncompiled")
    parser.add_argument("--json", help="also write the JSON here")
    args = parser.parse_args()
    variants = {"rti-speed": ("rti", {"hpipm_mode": "speed"}, True), "rti-no-lookahead": ("rti", None, False)}
    unknown = sorted(set(args.solvers) - set(available_solvers()) - set(variants))
    if unknown:
        parser.error(f"unknown solver(s) {unknown}; available: {available_solvers() + sorted(variants)}")
    params = FlexbeeParams()
    transition = BendAndBack()
    runs = [("circle", RampedCircle(speed=args.speed), args.circle_duration),
            ("transition", transition, transition.duration)]
    rows = []
    for name in args.solvers:
        solver, options, lookahead = variants.get(name, (name, None, True))
        for run, trajectory, duration in runs:
            row = fly(solver, trajectory, duration, params, not args.no_compile, options, lookahead, args.wind)
            row["run"] = run
            rows.append(row)
    result = {"machine_cores": __import__("os").cpu_count(), "horizon": 20, "dt": 0.02,
              "circle_speed_m_s": args.speed, "wind_n": list(args.wind), "rows": rows}
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as handle:
            handle.write(text + "\n")
    print()
    print(markdown(rows))


if __name__ == "__main__":
    main()
