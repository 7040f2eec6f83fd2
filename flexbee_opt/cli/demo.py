"""``flexbee demo``: the main job a new user runs first; it writes its plots and tables to --out.

1. hover in the shared plant and a drawing of the nozzle shapes;
2. the allocators (paper's pinv, clipped pinv, qp, exact) on small seeded demand sets, scored against
   the exact SOCP attainable set, with slices of that set;
3. the paper's circle and the full-actuation -> locked -> back transition, flown with the paper's PID
   and with the NMPC against the one plant.

Everything lands in ``--out`` (default ``flexbee-demo/``, created only if its parent exists; checked
before anything is computed), with ``summary.md`` collecting the tables; every file is written
atomically (io_safety).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..dynamics import FlexbeeModel
from ..io_safety import check_output_dir, prepare_output_dir, write_text_atomic
from ..params import FlexbeeParams
from ..plant import Plant

#: (scenario, controller, allocator) flown by the demo.
FLIGHTS = (("circle", "pid", "pinv"), ("circle", "nmpc", "pinv"), ("transition", "pid", "qp"),
           ("transition", "nmpc", "qp"))


def register(subparsers) -> None:
    parser = subparsers.add_parser("demo", help="hover, allocator comparison and closed-loop flights; plots and tables")
    parser.add_argument("--params", type=Path, help="vehicle parameters (TOML); defaults to the paper's vehicle")
    parser.add_argument("--out", type=Path, default=Path("flexbee-demo"), help="output folder (default flexbee-demo)")
    parser.add_argument("--skip-flights", action="store_true", help="only hover and allocation (a few seconds)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        params = FlexbeeParams.from_toml(args.params) if args.params else FlexbeeParams()
    except (OSError, ValueError) as error:  # the parameter file: unreadable or invalid values
        print(f"flexbee demo: cannot use parameters {args.params}: {error}", file=sys.stderr)
        return 2
    try:
        prepare_folders(args.out, args.params, flights=not args.skip_flights)
    except (OSError, ValueError) as error:  # OutputError is a ValueError
        print(f"flexbee demo: {error}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    sections = ["# flexbee demo\n", hover_section(params, args.out), allocation_section(params, args.out / "allocation")]
    if not args.skip_flights:
        sections.append(flight_section(params, args.out / "flights"))
    summary = write_text_atomic(args.out / "summary.md", "\n".join(sections))
    print(f"\nwrote {summary} and the figures beside it ({time.perf_counter() - start:.0f} s)")
    return 0


def prepare_folders(out: Path, params_file: Path | None, *, flights: bool) -> None:
    """Check (before minutes of work) and create ``out`` and the subfolders the demo writes into:
    never a missing parent of ``out``; a file where a folder is wanted is refused (io_safety)."""
    prepare_output_dir(out, inputs=(params_file,))
    prepare_output_dir(out / "allocation")
    if flights:
        prepare_output_dir(out / "flights")
        for name, controller_name, _ in FLIGHTS:
            check_output_dir(out / "flights" / f"{name}_{controller_name}")


def hover_section(params: FlexbeeParams, out: Path) -> str:
    from ..plotting.vehicle import plot_nozzle_shapes

    model = FlexbeeModel(params, thrust_lag=True, servo_dynamics=True)
    plant = Plant(model)
    plant.reset(model.hover_state(position=(0.0, 0.0, 1.0)))
    for _ in range(100):
        x = plant.step(model.hover_input(), 0.01)
    drift = float(np.linalg.norm(x[model.state.position] - [0.0, 0.0, 1.0]))
    bend = math.radians(30)
    inward = [psi + math.pi for psi in params.nozzle_azimuths]
    cases = [("hover", [0.0] * 4, [0.0] * 4, [params.hover_thrust] * 4),
             ("grasp shape: 30 deg, exits inward", [bend] * 4, inward, [params.hover_thrust] * 4)]
    plot_nozzle_shapes(params, cases, out / "nozzle_shapes.png")
    line = (f"hover: 4 x {params.hover_thrust:.3f} N straight down the nozzles; position drift after 1 s in the "
            f"plant: {drift:.2e} m")
    print(line)
    return f"## Hover\n\n{line}\n\n![nozzle shapes](nozzle_shapes.png)\n"


def allocation_section(params: FlexbeeParams, out: Path) -> str:
    from ..bench.allocation import AllocatorSpec, BenchConfig, run_benchmark

    specs = [AllocatorSpec("pinv", "pinv"), AllocatorSpec("pinv-clip", "pinv", (("saturate", "clip"),)),
             AllocatorSpec("qp", "qp"), AllocatorSpec("exact", "exact")]
    print("allocation: scoring pinv, pinv-clip, qp and exact on seeded demand sets ...")
    report = run_benchmark(BenchConfig.quick(), params, specs, out=out)
    tables = report.to_markdown()
    print(tables.split("\n\n")[2] if tables.count("\n\n") >= 2 else tables)
    figures = "".join(f"\n![{s.figure}](allocation/{s.figure})\n" for s in report.slices if s.figure)
    return f"## Allocation (quick sets; `flexbee bench allocation` runs the full ones)\n\n{tables}\n{figures}"


def flight_section(params: FlexbeeParams, out: Path) -> str:
    from ..scenarios import load_scenario
    from ..simulation import build_controller, simulate
    from .simulate import write_run

    rows = ["| scenario | controller | allocator | position RMSE [cm] | max attitude error [deg] | "
            "max altitude error [cm] | NMPC solve median / p99 [ms] | folder |",
            "|---|---|---|---|---|---|---|---|"]
    for name, controller_name, allocator in FLIGHTS:
        scenario = load_scenario(name)
        controller = build_controller(controller_name, scenario, params, allocator)
        log = simulate(scenario, controller, allocator=allocator, params=params, progress=True,
                       conditions="ideal")  # the README figures are the ideal world's (docs/conditions.md)
        log.controller = controller_name
        folder = out / f"{name}_{controller_name}"
        metrics, _ = write_run(log, folder, params)
        solve = metrics.solve_time_ms
        timing = f"{solve.median:.2f} / {solve.p99:.2f}" if controller_name == "nmpc" else "-"
        rows.append(f"| {name} | {controller_name} | {allocator} | {metrics.rmse_position_m * 100:.3f} | "
                    f"{metrics.max_attitude_error_deg:.3f} | {metrics.max_altitude_error_m * 100:.3f} | {timing} | "
                    f"flights/{folder.name} |")
        print(f"{name} with {controller_name}: RMSE {metrics.rmse_position_m * 100:.3f} cm, max attitude error "
              f"{metrics.max_attitude_error_deg:.3f} deg -> {folder}")
    table = "\n".join(rows)
    return (f"## Flights (the shared plant, fan lag and servo slew included)\n\n{table}\n\n"
            "Each folder holds log.csv, metrics.json and the figures (3D path, position errors, attitude, nozzles).\n")
