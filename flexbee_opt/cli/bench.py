"""``flexbee bench <target>``: run a benchmark; each target is a function registered by name.

Add a target with the decorator, in this module, importing the benchmark lazily inside the function
(so ``flexbee --help`` stays fast)::

    @bench_target("controllers", "closed-loop controller comparison")
    def _controllers(options: BenchOptions) -> int:
        from ..bench.controllers import main
        return main(quick=options.quick, out=options.out, seed=options.seed)

Every target gets the same options: ``--quick`` (small sets, for CI and a first look), ``--out DIR``
(where JSON, markdown and figures go; default ``benchmarks/results``) and ``--seed``.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

DEFAULT_OUT = Path("benchmarks/results")


@dataclass(frozen=True)
class BenchOptions:
    quick: bool
    out: Path
    seed: int


@dataclass(frozen=True)
class BenchTarget:
    name: str
    summary: str
    run: Callable[[BenchOptions], int]


_TARGETS: dict[str, BenchTarget] = {}


def bench_target(name: str, summary: str):
    """Decorator: register ``run(options) -> exit code`` as ``flexbee bench <name>``."""
    def register_target(run: Callable[[BenchOptions], int]) -> Callable[[BenchOptions], int]:
        if name in _TARGETS:
            raise ValueError(f"bench target {name!r} is registered twice")
        _TARGETS[name] = BenchTarget(name=name, summary=summary, run=run)
        return run
    return register_target


def available_targets() -> list[str]:
    return sorted(_TARGETS)


@bench_target("allocation", "allocators on seeded demand sets against the SOCP attainable set")
def _allocation(options: BenchOptions) -> int:
    from ..bench.allocation import main

    return main(quick=options.quick, out=options.out, seed=options.seed)


@bench_target("controllers", "PID vs NMPC in closed loop on every scenario of problems/")
def _controllers(options: BenchOptions) -> int:
    from ..bench.controllers import main

    return main(quick=options.quick, out=options.out, seed=options.seed)


@bench_target("codegen", "generated C allocator vs C pinv vs Python qp; Cortex-M4F size and stack")
def _codegen(options: BenchOptions) -> int:
    from ..bench.codegen import main

    return main(quick=options.quick, out=options.out, seed=options.seed)


@bench_target("codegen-routes", "the QP's C routes side by side: OSQP and CasADi qrqp codegen vs the DAQP project")
def _codegen_routes(options: BenchOptions) -> int:
    from ..bench.codegen_routes import main

    return main(quick=options.quick, out=options.out, seed=options.seed)


@bench_target("campaign", "campaign machinery: flights/hour with 1 and 2 workers, client memory, resume time")
def _campaign(options: BenchOptions) -> int:
    from ..bench.campaign import main

    return main(quick=options.quick, out=options.out, seed=options.seed)


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark (JSON, markdown table and figures)")
    targets = parser.add_subparsers(dest="target", required=True, metavar="TARGET")
    for target in _TARGETS.values():
        sub = targets.add_parser(target.name, help=target.summary)
        sub.add_argument("--quick", action="store_true", help="small sets: seconds, not minutes")
        sub.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
        sub.add_argument("--seed", type=int, default=0, help="seed of the demand sets (default 0)")
        sub.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    target = _TARGETS[args.target]
    return target.run(BenchOptions(quick=args.quick, out=args.out, seed=args.seed))
