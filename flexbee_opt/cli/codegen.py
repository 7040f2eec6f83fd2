"""``flexbee codegen allocator [--method qp|pinv] [--params file.toml] [--float32] [--cold-start | --pinv-start]
[--warm-radius N] [--profile NAME | --facets N --cap-rings N] [--force] --out DIR``: the embedded C allocator (docs/codegen.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers) -> None:
    from ..codegen import PROFILES
    from ..codegen.generator import DEFAULT_WARM_RADIUS, METHODS

    parser = subparsers.add_parser("codegen", help="generate embedded C code")
    targets = parser.add_subparsers(dest="codegen_target", required=True, metavar="TARGET")
    alloc = targets.add_parser("allocator", help="self-contained C99 project of the allocation chain (see docs/codegen.md)")
    alloc.add_argument("--method", default="qp", choices=list(METHODS),
                       help="allocator behind flexbee_alloc(): qp (default, the constrained QP) or pinv (the paper's "
                            "pseudo-inverse, limits ignored; same header, status codes and safe command)")
    alloc.add_argument("--priorities", default="weighted", choices=["weighted", "hierarchy", "levels"],
                       help="weighted (default): the qp's weighted wrench errors; hierarchy: strict levels moments > "
                            "Fz > Fx/Fy (the Python qp with priorities='hierarchy'); levels: those levels met exactly "
                            "when they can be (priorities='levels'). The solver core is double, except for "
                            "--float32 --priorities levels: single precision (the Cortex-M4F's FPU)")
    alloc.add_argument("--dt", type=float, default=None, metavar="SECONDS",
                       help="control period for rate limits relative to previous (the Python qp's dt), fixed in "
                            "the generated code (default: none)")
    alloc.add_argument("--params", type=Path, default=None, help="FlexbeeParams TOML file (default: built-in values)")
    alloc.add_argument("--float32", action="store_true", help="float interface and mixer (solver core stays double)")
    start = alloc.add_mutually_exclusive_group()
    start.add_argument("--cold-start", action="store_true", help="no warm start from the previous solve's working set")
    start.add_argument("--pinv-start", action="store_true",
                       help="start each solve from the rows the unconstrained A+ w violates most (history-free; "
                            "fewer iterations than cold on independent demands, more than warm on a walk)")
    alloc.add_argument("--warm-radius", type=float, default=DEFAULT_WARM_RADIUS, metavar="NEWTONS",
                       help="warm start only when no nozzle's unconstrained force A+ w moved more than this since the "
                            f"last solve (default {DEFAULT_WARM_RADIUS} N; inf: always)")
    alloc.add_argument("--profile", choices=sorted(PROFILES), default="default",
                       help="; ".join(f"{p.name}: {p.facets} facets, {p.cap_rings} cap rings, {p.why}"
                                      for p in PROFILES.values()))
    alloc.add_argument("--facets", type=int, default=None,
                       help="tilt-cone polygon facets (multiple of 4; overrides the profile; the Python qp "
                            "needs the same facets= to give the same answers)")
    alloc.add_argument("--cap-rings", type=int, default=None, help="thrust-cap rings (>= 1; overrides the profile)")
    alloc.add_argument("--out", type=Path, required=True,
                       help="output folder (created; its parent must exist): new, empty, or generated before "
                            "(it holds flexbee_codegen_manifest.json); never / or a home folder")
    alloc.add_argument("--force", action="store_true",
                       help="write into a non-empty folder that was not generated (files of the same names are "
                            "overwritten, others left alone)")
    alloc.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..codegen import PROFILES, generate_allocator
    from ..params import FlexbeeParams

    profile = PROFILES[args.profile]
    facets = profile.facets if args.facets is None else args.facets
    cap_rings = profile.cap_rings if args.cap_rings is None else args.cap_rings
    try:
        params = FlexbeeParams.from_toml(args.params) if args.params is not None else FlexbeeParams()
    except OSError as error:  # missing or unreadable file: one line, no traceback
        print(f"flexbee codegen allocator: --params {args.params}: {error.strerror or error}", file=sys.stderr)
        return 2
    except ValueError as error:  # bad TOML or a bad field: the message names it
        print(f"flexbee codegen allocator: --params {args.params}: {str(error).splitlines()[0]}", file=sys.stderr)
        return 2
    try:
        project = generate_allocator(args.out, params, method=args.method, float32=args.float32,
                                     warm_start=not args.cold_start, pinv_start=args.pinv_start,
                                     warm_radius=args.warm_radius, force=args.force, priorities=args.priorities,
                                     dt=args.dt, facets=facets,
                                     cap_rings=cap_rings)
    except ValueError as error:  # bad options or output folder: the message names the field or the reason
        print(f"flexbee codegen allocator: {str(error).splitlines()[0]}", file=sys.stderr)
        return 2
    except OSError as error:  # the output folder could not be written
        print(f"flexbee codegen allocator: {error.filename or args.out}: {error.strerror or error}", file=sys.stderr)
        return 2
    print(f"wrote {len(project.files)} files to {project.path} ({'float32' if project.float32 else 'double'}, "
          f"{facets} facets, {cap_rings} cap rings, {project.tables.n_constraints} constraints); "
          f"build with: make -C {project.path}; the matching Python allocator is "
          + (f"make_allocator('qp', facets={facets}, cap_rings={cap_rings}"
             + (f", priorities='{args.priorities}')" if args.priorities != "weighted" else ")") if args.method == "qp"
             else "make_allocator('pinv')"))
    return 0
