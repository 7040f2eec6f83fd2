"""``flexbee simulate SCENARIO --controller {pid,nmpc} [--allocator NAME] [--conditions {ideal,lab,outdoor}]
[--seed N] [--duration S] [--params FILE] --out DIR``.

Writes DIR/log.csv (one row per control step; columns in ``simulation.CSV_COLUMNS``, SI units,
radians), DIR/metrics.json (``metrics.compute_metrics`` of that log) and DIR/*.png (3D path,
position errors, attitude, nozzle commands). A progress bar shows on runs longer than
:data:`PROGRESS_AFTER_S` simulated seconds.

DIR is checked before the flight is computed (an existing file, a missing parent folder or an
input are refused: exit 2); the durations and control periods of scenarios.DURATION_RANGE and
CONTROL_PERIOD_RANGE are enforced up front. log.csv and metrics.json are written atomically; on
Ctrl-C the steps computed so far are written with ``"complete": false`` in metrics.json, exit 130.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

PROGRESS_AFTER_S = 3.0


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "simulate", help="fly a scenario of problems/ in closed loop; write log.csv, metrics.json and figures",
        description="Fly a scenario (a name from problems/ or a path to a TOML file) with a controller against "
                    "the shared plant, and write DIR/log.csv, DIR/metrics.json and DIR/*.png.")
    parser.add_argument("scenario", help="scenario name (e.g. circle, circle_fast, transition) or TOML path")
    parser.add_argument("--controller", choices=("pid", "nmpc"), default="pid",
                        help="pid: the paper's cascaded PID (+ locked-nozzle controller); nmpc: nonlinear MPC")
    parser.add_argument("--allocator", default=None,
                        help="allocator of the PID (and of the NMPC's PID fallback); default pinv (the paper's)")
    parser.add_argument("--tell-allocator", action="store_true",
                        help="pid: tell the allocator of the scenario's scheduled fan faults (from each fault's time on "
                             "it allocates with that nozzle's thrust band lowered; flexbee_opt/control/fault_aware.py)")
    parser.add_argument("--solver", default=None, help="NMPC solver back-end (default: the NMPC's own default)")
    parser.add_argument("--compiled", action="store_true",
                        help="NMPC: run its functions as C compiled with gcc (built once, then cached)")
    parser.add_argument("--conditions", default="lab", choices=("ideal", "lab", "outdoor"),
                        help="flight conditions preset (problems/conditions/; docs/conditions.md): ideal = true state, "
                             "no noise, no delay; lab = mocap + IMU + EKF, delays, dispersion; outdoor = RTK GNSS, "
                             "wind, turbulence, gusts (default lab)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random source (default 0)")
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    parser.add_argument("--params", type=Path, help="vehicle parameters (TOML) of the plant and the controller; "
                                                    "defaults to the paper's vehicle")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..allocation import available_allocators
    from ..io_safety import EXIT_INTERRUPTED, OutputError, check_output_dir
    from ..params import FlexbeeParams
    from ..scenarios import check_timing, load_scenario
    from ..simulation import (
        DEFAULT_ALLOCATOR,
        ControllerUnavailable,
        build_controller,
        simulate,
    )

    try:
        scenario = load_scenario(args.scenario)
        scenario_file = Path(args.scenario) if Path(args.scenario).suffix == ".toml" else None
        check_output_dir(args.out, inputs=(scenario_file, args.params))
        check_timing("--", scenario.duration if args.duration is None else args.duration, scenario.control_period)
    except (ValueError, OutputError) as error:
        print(f"flexbee simulate: {error}", file=sys.stderr)
        return 2
    allocator = args.allocator or DEFAULT_ALLOCATOR
    if allocator not in available_allocators():
        print(f"flexbee simulate: unknown allocator {allocator!r}; available: {', '.join(available_allocators())}",
              file=sys.stderr)
        return 2
    if args.duration is not None and not args.duration > 0:
        print(f"flexbee simulate: --duration must be > 0 seconds, got {args.duration}", file=sys.stderr)
        return 2
    if args.seed < 0:
        print(f"flexbee simulate: --seed must be >= 0, got {args.seed}", file=sys.stderr)
        return 2
    try:
        params = FlexbeeParams.from_toml(args.params) if args.params else FlexbeeParams()
    except (OSError, ValueError) as error:  # the parameter file: unreadable or invalid values
        print(f"flexbee simulate: cannot use parameters {args.params}: {error}", file=sys.stderr)
        return 2
    nmpc_options = {}
    if args.solver:
        nmpc_options["solver"] = args.solver
    if args.compiled:
        nmpc_options["compiled"] = True
    try:
        controller = build_controller(args.controller, scenario, params, allocator, nmpc_options=nmpc_options)
        if args.tell_allocator:
            controller = _told(args, scenario, params, allocator)
    except ControllerUnavailable as error:
        print(f"flexbee simulate: {error}", file=sys.stderr)
        return 3
    except ValueError as error:  # e.g. an unknown --solver
        print(f"flexbee simulate: {error}", file=sys.stderr)
        return 2
    duration = scenario.duration if args.duration is None else args.duration
    args.out.mkdir(exist_ok=True)  # checked above: its parent exists
    try:
        log = simulate(scenario, controller, allocator=allocator, duration=duration, params=params,
                       progress=duration > PROGRESS_AFTER_S and not args.no_progress, conditions=args.conditions,
                       seed=args.seed)
    except ValueError as error:  # e.g. a bad [sensors] table in the scenario
        print(f"flexbee simulate: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        from ..simulation import interrupted_log

        partial = interrupted_log(scenario.control_period, scenario.name, args.controller, allocator)
        if partial is not None:
            write_run(partial, args.out, params, figures=False, complete=False)
        steps = 0 if partial is None else len(partial.t)
        print(f"flexbee simulate: interrupted after {steps} steps; "
              + (f"{args.out / 'log.csv'} and metrics.json written, marked incomplete" if steps else "nothing written"),
              file=sys.stderr)
        return EXIT_INTERRUPTED
    log.controller = args.controller
    if args.tell_allocator:
        log.allocator = controller.allocator.name
    metrics, figures = write_run(log, args.out, params, figures=not args.no_figures)
    print(f"{scenario.name} with {args.controller}" + (f" ({allocator})" if args.controller == "pid" else "")
          + f", conditions {args.conditions}, seed {args.seed}: {duration:g} s simulated in {log.wall_time:.1f} s")
    print(f"  position RMSE {metrics.rmse_position_m * 100:.2f} cm, max attitude error "
          f"{metrics.max_attitude_error_deg:.3f} deg, max altitude error {metrics.max_altitude_error_m * 100:.2f} cm")
    if metrics.estimator:
        e = metrics.estimator
        print(f"  estimate error RMS {e['estimate_rms_position_m'] * 1e3:.2f} mm, "
              f"{e['estimate_rms_attitude_rad'] * 180 / 3.141592653589793:.3f} deg; "
              f"NEES in its 95 % bounds on {e['nees_fraction_in_95_bounds'] * 100:.1f} % of steps")
    if metrics.steps_not_ok:
        print(f"  {metrics.steps_not_ok} steps not ok ({metrics.steps_fallback} fallback); see the status column")
    for switch in metrics.mode_switches:
        print(f"  t = {switch['t']:.2f} s: {switch['from']} -> {switch['to']} ({switch['controller']})")
    print(f"  wrote {args.out / 'log.csv'}, {args.out / 'metrics.json'}"
          + "".join(f", {f.name}" for f in figures))
    return 0


def _told(args, scenario, params, allocator: str):
    """The pid stack with its allocator told of the fan faults (``--tell-allocator``); ValueError says why not."""
    from ..control.fault_aware import fault_informed_pid, scheduled_fan_faults

    if args.controller != "pid" or allocator != "qp":
        raise ValueError("--tell-allocator needs --controller pid --allocator qp (the told allocator is the QP's)")
    return fault_informed_pid(scenario, params, scheduled_fan_faults(scenario, args.conditions))


def write_run(log, out: Path, params, *, figures: bool = True, complete: bool = True):
    """Write a flight's log.csv, metrics.json and (optionally) figures to ``out``; return (metrics, figure paths).

    ``out`` is created if needed, never its parent (``flexbee simulate`` checked it before flying;
    the demo its subfolders); log.csv, metrics.json and the figures are written atomically;
    metrics.json says whether the run is ``complete``.
    """
    from ..io_safety import write_text_atomic
    from ..metrics import compute_metrics
    from ..simulation import write_csv

    out.mkdir(exist_ok=True)
    write_csv(log, out / "log.csv")
    metrics = compute_metrics(log)
    write_text_atomic(out / "metrics.json", json.dumps({**metrics.to_dict(), "complete": complete}, indent=2) + "\n")
    written = []
    if figures:
        from ..plotting.flight import plot_flight

        written = plot_flight(log, out, thrust_limits=(params.thrust_min, params.thrust_max),
                              alpha_max=params.alpha_max)  # each figure atomic (plotting.save_figure)
    return metrics, written
