"""``flexbee bench <target>``: run a benchmark; each target is a function registered by name.

A benchmark module whose ``main(quick, out, seed)`` needs nothing more is one line of
:data:`SIMPLE_TARGETS`; one with options of its own is a function registered with the decorator, in
this module, importing the benchmark lazily inside the function (so ``flexbee --help`` stays fast)::

    @bench_target("perch", "seeded perches ...", arguments=_perch_arguments)
    def _perch(options: BenchOptions) -> int:
        from ..bench.perch import main
        return main(quick=options.quick, out=options.out, seed=options.seed, runs=options.target_args.runs)

Every target gets the same options: ``--quick`` (small sets, for CI and a first look), ``--out DIR``
(where JSON, markdown and figures go, written atomically; default ``benchmarks/results``, created if
its parent exists, checked before the benchmark runs) and ``--seed``. A target with
options of its own passes ``arguments=`` (a function adding them to its parser); it finds their values
in ``options.target_args``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

DEFAULT_OUT = Path("benchmarks/results")


@dataclass(frozen=True)
class BenchOptions:
    quick: bool
    out: Path
    seed: int
    target_args: argparse.Namespace = field(default_factory=argparse.Namespace)  # the target's own options


@dataclass(frozen=True)
class BenchTarget:
    name: str
    summary: str
    run: Callable[[BenchOptions], int]
    arguments: Callable[[argparse.ArgumentParser], None] | None = None


_TARGETS: dict[str, BenchTarget] = {}


def bench_target(name: str, summary: str, arguments: Callable[[argparse.ArgumentParser], None] | None = None):
    """Decorator: register ``run(options) -> exit code`` as ``flexbee bench <name>``."""
    def register_target(run: Callable[[BenchOptions], int]) -> Callable[[BenchOptions], int]:
        if name in _TARGETS:
            raise ValueError(f"bench target {name!r} is registered twice")
        _TARGETS[name] = BenchTarget(name=name, summary=summary, run=run, arguments=arguments)
        return run
    return register_target


def available_targets() -> list[str]:
    return sorted(_TARGETS)


#: Targets whose module's ``main(quick, out, seed)`` takes only the common options: name -> (module, summary).
SIMPLE_TARGETS = {
    "allocation": ("allocation", "allocators on seeded demand sets against the SOCP attainable set"),
    "controllers": ("controllers", "PID vs NMPC in closed loop on every scenario of problems/"),
    "codegen": ("codegen", "generated C allocator vs C pinv vs Python qp; Cortex-M4F size and stack"),
    "codegen-routes": ("codegen_routes", "the QP's C routes side by side: OSQP and CasADi qrqp codegen vs the DAQP project"),
    "allocation-timing": ("allocation_timing", "time per allocate() call of every allocator and QP back-end"),
    "polytope-cost": ("polytope_cost", "attainable box demands the QP's inner polytope misses, per facets / cap rings"),
    "campaign": ("campaign", "campaign machinery: flights/hour with 1 and 2 workers, client memory, resume time"),
    "conditions": ("conditions", "every scenario under lab and outdoor with pid and nmpc, one seeded run each"),
}


def _simple_target(module: str) -> Callable[[BenchOptions], int]:
    def run(options: BenchOptions) -> int:
        main = importlib.import_module(f"flexbee_opt.bench.{module}").main  # lazily: `flexbee --help` stays fast
        return main(quick=options.quick, out=options.out, seed=options.seed)
    return run


for _name, (_module, _summary) in SIMPLE_TARGETS.items():
    bench_target(_name, _summary)(_simple_target(_module))


def _nmpc_solver_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--solvers", nargs="+", metavar="SOLVER",
                        help="back-ends, plus the variants rti-speed (HPIPM speed mode) and rti-no-lookahead (the "
                             "controller is not given the schedule); default all (--quick: rti gn-sqp)")
    parser.add_argument("--speed", type=float, default=2.0, help="circle speed [m/s] (default 2)")
    parser.add_argument("--circle-duration", type=float, help="[s] (default 10: 500 steps at 50 Hz; --quick: 3)")
    parser.add_argument("--wind", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("FX", "FY", "FZ"),
                        help="constant world force on the plant [N], unknown to the controller's model")
    parser.add_argument("--no-compile", action="store_true", help="run the CasADi functions uncompiled")
    parser.add_argument("--json", type=Path, help="also write the JSON here")


@bench_target("nmpc-solvers", "NMPC back-ends in closed loop on problems/circle and transition",
              arguments=_nmpc_solver_arguments)
def _nmpc_solvers(options: BenchOptions) -> int:
    from ..bench.nmpc_solvers import QUICK_SOLVERS, SOLVERS, check_options, main

    extra = options.target_args
    try:
        check_options(extra.solvers or (QUICK_SOLVERS if options.quick else SOLVERS), extra.speed, extra.circle_duration)
    except ValueError as error:
        print(f"flexbee bench nmpc-solvers: {error}", file=sys.stderr)
        return 2
    return main(quick=options.quick, out=options.out, seed=options.seed, solvers=extra.solvers, speed=extra.speed,
                circle_duration=extra.circle_duration, wind=tuple(extra.wind), compiled=not extra.no_compile,
                json_path=extra.json)


def _flight_cost_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--baseline", type=Path, metavar="CHECKOUT",
                        help="a checkout of the package (e.g. a worktree of main) whose PID flights are flown "
                             "interleaved with this tree's, in processes of their own, and tabled beside them")
    parser.add_argument("--instructions", action="store_true",
                        help="also count the instructions per simulated second of a PID lab flight under callgrind "
                             "(valgrind), this tree's and the --baseline's: a figure the machine's load does not move")


def _run_checked(target: str, main, **options) -> int:
    """Run a benchmark's ``main``; a bad option (its ValueError) is printed naming the target: exit status 2."""
    try:
        return main(**options)
    except ValueError as error:
        print(f"flexbee bench {target}: {error}", file=sys.stderr)
        return 2


@bench_target("flight-cost", "wall s per simulated s of circle: pid/nmpc x ideal/lab x compiled/uncompiled rk4/cvodes, "
              "profiled", arguments=_flight_cost_arguments)
def _flight_cost(options: BenchOptions) -> int:
    from ..bench.flight_cost import main

    return _run_checked("flight-cost", main, quick=options.quick, out=options.out, seed=options.seed,
                        baseline=options.target_args.baseline, instructions=options.target_args.instructions)


def _flight_instructions_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--baseline", type=Path, metavar="CHECKOUT", help="a checkout of the package counted beside this tree")
    parser.add_argument("--conditions", default="lab", help="conditions preset of the counted PID flight (default lab)")


def _run_bench_module(target: str, module: str, options: BenchOptions, **extra) -> int:
    """``flexbee_opt.bench.<module>.main`` (imported now) with the common options and ``extra``, as _run_checked."""
    main = importlib.import_module(f"..bench.{module}", __package__).main
    return _run_checked(target, main, quick=options.quick, out=options.out, seed=options.seed, **extra)


@bench_target("flight-instructions", "instructions per simulated s of a PID circle flight under callgrind, this tree "
              "and a --baseline checkout (load-independent)", arguments=_flight_instructions_arguments)
def _flight_instructions(options: BenchOptions) -> int:
    extra = options.target_args
    return _run_bench_module("flight-instructions", "flight_instructions", options, baseline=extra.baseline,
                             conditions=extra.conditions)


def _compare_flights_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--baseline", type=Path, metavar="CHECKOUT", required=True,
                        help="a checkout of the package whose flights this tree's must equal to the last bit")
    parser.add_argument("--save-dir", type=Path, metavar="DIR", help="keep the flights' .npz files here")


@bench_target("compare-flights", "are this tree's PID/NMPC flights bit-identical to a --baseline checkout's "
              "(every logged array, np.array_equal)", arguments=_compare_flights_arguments)
def _compare_flights(options: BenchOptions) -> int:
    return _run_bench_module("compare-flights", "compare_flights", options, baseline=options.target_args.baseline,
                             save_dir=options.target_args.save_dir)


def _codegen_instructions_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--baseline", type=Path, metavar="CHECKOUT",
                        help="a checkout of the package (e.g. a worktree of main) whose generator writes the same "
                             "builds, profiled beside this tree's")


@bench_target("codegen-instructions", "host instructions per generated-C allocator call by function (callgrind): "
              "float32 levels vs weighted double build", arguments=_codegen_instructions_arguments)
def _codegen_instructions(options: BenchOptions) -> int:
    from ..bench.codegen_instructions import main

    return _run_checked("codegen-instructions", main, quick=options.quick, out=options.out, seed=options.seed,
                        baseline=options.target_args.baseline)


def _nmpc_robustness_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, help="seeds per scenario (default 20; --quick: 3 of 3 s)")
    parser.add_argument("--conditions", default="lab", help="conditions preset (default lab)")
    parser.add_argument("--scenarios", nargs="+", help="default: circle_fast, transition and the stress set")
    parser.add_argument("--jobs", type=int, default=1, help="flights in parallel processes (default 1)")
    parser.add_argument("--allocator", default="pinv",
                        help="the PID's and the NMPC fallback's allocator (default pinv, the paper's; the controller "
                             "campaign flies qp)")
    _no_adaptation_argument(parser)


def _no_adaptation_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-adaptation", action="store_true",
                        help="fly the NMPC without its thrust-gain and CoM estimate (docs/nmpc.md)")


@bench_target("nmpc-robustness", "NMPC vs PID over seeds under lab: paired RMSE ratio, bootstrap CI, fallbacks",
              arguments=_nmpc_robustness_arguments)
def _nmpc_robustness(options: BenchOptions) -> int:
    from ..bench.nmpc_robustness import main

    extra = options.target_args
    return _run_checked("nmpc-robustness", main, quick=options.quick, out=options.out, seed=options.seed,
                        seeds=extra.seeds, conditions=extra.conditions, scenarios=extra.scenarios, jobs=extra.jobs,
                        allocator=extra.allocator, adaptation=not extra.no_adaptation)


def _nmpc_rate_power_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, help="seeds (default 5: 0-4 from --seed; --quick: 2)")
    parser.add_argument("--conditions", default="lab", help="conditions preset (default lab)")
    parser.add_argument("--jobs", type=int, default=1, help="flights in parallel processes (default 1)")
    parser.add_argument("--allocator", default="qp", help="the NMPC fallback's allocator (default qp)")
    _no_adaptation_argument(parser)


@bench_target("nmpc-rate-power", "NMPC body-rate power 3-8 Hz after the return to full actuation: "
              "transition_disturbed over transition, per seed, bootstrap CI", arguments=_nmpc_rate_power_arguments)
def _nmpc_rate_power(options: BenchOptions) -> int:
    from ..bench.nmpc_rate_power import main

    extra = options.target_args
    return _run_checked("nmpc-rate-power", main, quick=options.quick, out=options.out, seed=options.seed,
                        seeds=extra.seeds, conditions=extra.conditions, jobs=extra.jobs, allocator=extra.allocator,
                        adaptation=not extra.no_adaptation)


def _nmpc_wrapped_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, help="seeds per scenario (default 3; --quick: 1 of 2 s)")
    parser.add_argument("--scenarios", nargs="+", help="default: circle_fast transition")
    parser.add_argument("--jobs", type=int, default=1, help="flights in parallel processes (default 1)")


@bench_target("nmpc-wrapped", "issue 13's wrapped test: PID and NMPC reading a noisy state, commands a period late",
              arguments=_nmpc_wrapped_arguments)
def _nmpc_wrapped(options: BenchOptions) -> int:
    from ..bench.nmpc_wrapped import main

    extra = options.target_args
    return _run_checked("nmpc-wrapped", main, quick=options.quick, out=options.out, seed=options.seed,
                        seeds=extra.seeds, scenarios=extra.scenarios, jobs=extra.jobs)


def _nmpc_peers_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--acados-python", metavar="PYTHON",
                        help="the Python of a venv with acados (docs/nmpc.md says how to make it); without it only "
                             "the project's NMPC runs")
    parser.add_argument("--scenarios", nargs="+", help="scenarios of problems/ (default circle_fast)")
    parser.add_argument("--duration", type=float, help="[s] of each scenario (default 5; --quick: 1)")
    parser.add_argument("--conditions", default="lab", help="conditions preset (default lab)")
    parser.add_argument("--repeat", type=int, default=1,
                        help="fly each solver this many times, in turn (timings pooled; default 1)")
    parser.add_argument("--no-compile", action="store_true", help="run our NMPC's CasADi functions uncompiled")


@bench_target("nmpc-peers", "the project's NMPC vs acados on the same OCP: whole step and solve timed, ratios",
              arguments=_nmpc_peers_arguments)
def _nmpc_peers(options: BenchOptions) -> int:
    from ..bench.nmpc_peers import DEFAULT_SCENARIOS, PeerError, check_options, main

    extra = options.target_args
    scenarios = extra.scenarios or list(DEFAULT_SCENARIOS)
    try:
        check_options(extra.acados_python, scenarios, extra.duration, extra.conditions, extra.repeat)
        return main(quick=options.quick, out=options.out, seed=options.seed, acados_python=extra.acados_python,
                    scenarios=scenarios, duration=extra.duration, conditions=extra.conditions,
                    compiled=not extra.no_compile, repeats=extra.repeat)
    except (ValueError, PeerError) as error:
        print(f"flexbee bench nmpc-peers: {error}", file=sys.stderr)
        return 2


def _perch_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=None, help="number of seeded perches (default 50; --quick: 5)")


@bench_target("perch", "seeded perches planned and flown by simulate(), nominal and with plant mismatch",
              arguments=_perch_arguments)
def _perch(options: BenchOptions) -> int:
    from ..bench.perch import main

    runs = options.target_args.runs
    if runs is not None and runs < 1:
        print(f"flexbee bench perch: --runs must be >= 1, got {runs}", file=sys.stderr)
        return 2
    return main(quick=options.quick, out=options.out, seed=options.seed, runs=runs)


def _fuzz_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scale", type=float, default=None,
                        help="multiply every property's example count (default 1: 11 000 in all; --quick: 0.1)")


@bench_target("fuzz", "hypothesis properties of the CSV reader, TOML loaders and allocators (needs the dev extras)",
              arguments=_fuzz_arguments)
def _fuzz(options: BenchOptions) -> int:
    from ..bench.fuzz import main

    scale = options.target_args.scale
    if scale is not None and not scale > 0:
        print(f"flexbee bench fuzz: --scale must be > 0, got {scale}", file=sys.stderr)
        return 2
    return main(quick=options.quick, out=options.out, seed=options.seed, scale=scale)


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark (JSON, markdown table and figures)")
    targets = parser.add_subparsers(dest="target", required=True, metavar="TARGET")
    for target in _TARGETS.values():
        sub = targets.add_parser(target.name, help=target.summary)
        sub.add_argument("--quick", action="store_true", help="small sets: seconds, not minutes")
        sub.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
        sub.add_argument("--seed", type=int, default=0, help="seed of the demand sets (default 0)")
        if target.arguments is not None:
            target.arguments(sub)
        sub.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..io_safety import OutputError, check_output_dir, check_output_file

    target = _TARGETS[args.target]
    try:  # before a run of minutes, not after it; the folder is created by the writers, never its parent
        check_output_dir(args.out)
        if getattr(args, "json", None) is not None:
            check_output_file(args.json)
    except OutputError as error:
        print(f"flexbee bench {target.name}: {error}", file=sys.stderr)
        return 2
    return target.run(BenchOptions(quick=args.quick, out=args.out, seed=args.seed, target_args=args))
