"""``flexbee plan SCENARIO --out DIR``: plan a perch approach (an OCP) and write plan.csv, metrics.json, figures.

SCENARIO is a name in ``problems/`` (e.g. ``perch_pipe``) or a path to a perch TOML. The plan is
checked by flying its commands open loop in the shared plant at ten steps per interval; the limits'
margins go to metrics.json. Exit code 0 when the plan was found and passed that check, 1 otherwise.
--out is checked before the solve (exit 2: a file, a missing parent folder, an input); every file is
written atomically (io_safety).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

def register(subparsers) -> None:
    parser = subparsers.add_parser("plan", help="plan a perch approach (minimum time or energy); write plan.csv, "
                                                "metrics.json and figures")
    parser.add_argument("scenario", help="perch scenario name in problems/ (e.g. perch_pipe) or TOML path")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--objective", choices=("time", "energy"), default=None, help="default: the scenario's")
    parser.add_argument("--duration", type=float, default=None, help="duration [s] for the energy objective")
    parser.add_argument("--nodes", type=int, default=None, help="shooting intervals (default: the scenario's)")
    parser.add_argument("--params", type=Path, help="vehicle parameters (TOML); defaults to the paper's vehicle")
    parser.add_argument("--no-fly", action="store_true",
                        help="plan only; by default the whole perch is then flown in closed loop (log.csv)")
    parser.add_argument("--allocator", default="pinv", help="allocator of the fully-actuated PID (default pinv)")
    parser.add_argument("--conditions", default="ideal", choices=("ideal", "lab", "outdoor"),
                        help="conditions of the closed-loop flight (problems/conditions/; docs/conditions.md); default "
                             "ideal, the perch benchmark's (the plan itself is the nominal model's)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the flight's random sources (default 0)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..io_safety import check_output_dir, write_text_atomic
    from ..metrics import compute_metrics
    from ..params import FlexbeeParams
    from ..perching import load_perch_scenario, solve_perch, verify_plan

    if args.seed < 0:
        print(f"flexbee plan: --seed must be >= 0, got {args.seed}", file=sys.stderr)
        return 2
    try:
        params = FlexbeeParams.from_toml(args.params) if args.params else None
    except (OSError, ValueError) as error:  # the parameter file: unreadable or invalid values
        print(f"flexbee plan: cannot use parameters {args.params}: {error}", file=sys.stderr)
        return 2
    overrides = {}
    if args.objective is not None:
        overrides["objective"] = args.objective
    if args.duration is not None:
        overrides["duration"] = args.duration
    if args.nodes is not None:
        overrides["nodes"] = args.nodes
    try:
        scenario = load_perch_scenario(args.scenario, params, **overrides)
        check_output_dir(args.out, inputs=(_scenario_file(args.scenario), args.params))  # before the solve
        plan = solve_perch(scenario.problem)
    except ValueError as error:  # OutputError is a ValueError
        print(f"flexbee plan: {error}", file=sys.stderr)
        return 2
    args.out.mkdir(exist_ok=True)  # checked above: its parent exists
    plan.write_csv(args.out / "plan.csv")
    check = verify_plan(plan) if plan.success else None
    grasp = scenario.grasp
    flight = None
    if plan.success and check.ok and not args.no_fly:
        from ..perching.flight import fly_perch
        from ..simulation import write_csv

        flight = fly_perch(plan, scenario, allocator=args.allocator, name=Path(args.scenario).stem,
                           conditions=args.conditions, seed=args.seed)
        write_csv(flight.log, args.out / "log.csv")
    planned = plan.success and check is not None and check.ok
    flown = flight.metrics if flight else None
    metrics = {
        "scenario": str(args.scenario),
        "conditions": args.conditions,
        "seed": args.seed,
        "success": planned and (args.no_fly or (flown is not None and flown.success)),
        "time_to_perch_s": flown.time_to_perch_s if flown else None,
        "perched_position_error_m": flown.perched_position_error_m if flown else None,
        "final_position_error_m": flown.final_hover_error_m if flown else None,
        "max_attitude_error_deg": flown.max_attitude_error_deg if flown else None,
        "flight": flown.as_dict() if flown else None,
        # the figures `flexbee simulate` gives every scenario, from the same log
        "log_metrics": compute_metrics(flight.log).to_dict() if flight else None,
        "plan": plan.summary(),
        "plant_check": check.as_dict() if check else None,
        "grasp": {"alpha_deg": [math.degrees(a) for a in grasp.grip.alpha],
                  "beta_bend_deg": [math.degrees(b) for b in grasp.grip.beta_bend],
                  "s_m": float(grasp.grip.s[0]), "locked_rank": int(grasp.controllability.rank),
                  "uncontrollable_axes": list(grasp.controllability.uncontrollable_axes)},
        "perch_position": [float(v) for v in scenario.perch_position],
    }
    write_text_atomic(args.out / "metrics.json", json.dumps(metrics, indent=2))
    if not args.no_figures:
        from ..plotting.perch import plot_plan_3d, plot_plan_timeseries

        plot_plan_3d(plan, args.out / "perch_3d.png", perch_position=scenario.perch_position, grip=grasp.grip)
        plot_plan_timeseries(plan, args.out / "perch_timeseries.png")
        if flight:
            from ..plotting.perch import plot_flight, plot_flight_3d

            plot_flight(flight.log, flight.trajectory, flight.contact_force, args.out / "perch_flight.png")
            plot_flight_3d(flight.log, flight.trajectory, plan.problem.params, args.out / "perch_flight_3d.png",
                           plan.problem.pipe)
    state = "ok" if metrics["success"] else "FAILED"
    print(f"plan {state}: minimum {plan.problem.objective}, {plan.duration:.2f} s, {plan.iterations} iterations, "
          f"{plan.solve_time:.1f} s to solve; status {plan.status}" + (f" ({plan.message})" if plan.message else ""))
    if check:
        print(f"plant check: {'every limit holds' if check.ok else 'LIMITS BROKEN'} on {check.samples} samples; "
              f"final position error {check.final_position_error:.2e} m; margins "
              + ", ".join(f"{k} {v:.3g}" for k, v in check.margins.items()))
    if flown:
        print(f"flight {'ok' if flown.success else 'FAILED'} ({flown.reason}): perched at {flown.time_to_perch_s} s, "
              f"{flown.perched_position_error_m * 1e3:.1f} mm from the perch pose while idle; back at the target "
              f"within {flown.final_hover_error_m * 1e3:.1f} mm; largest attitude error {flown.max_attitude_error_deg:.2f} deg")
    print(f"wrote {args.out}: plan.csv, metrics.json" + (", log.csv" if flight else "")
          + ("" if args.no_figures else ", figures"))
    return 0 if state == "ok" else 1


def _scenario_file(scenario: str) -> Path | None:
    return Path(scenario) if Path(scenario).suffix == ".toml" else None
