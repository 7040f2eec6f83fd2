"""``flexbee codegen allocator [--method qp] [--params file.toml] [--float32] --out DIR``: the embedded C allocator."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    parser = subparsers.add_parser("codegen", help="generate embedded C code")
    targets = parser.add_subparsers(dest="codegen_target", required=True, metavar="TARGET")
    alloc = targets.add_parser("allocator", help="self-contained C99 project of the allocation chain (see docs/codegen.md)")
    alloc.add_argument("--method", default="qp", choices=["qp"], help="allocator to generate (default qp)")
    alloc.add_argument("--params", type=Path, default=None, help="FlexbeeParams TOML file (default: built-in values)")
    alloc.add_argument("--float32", action="store_true", help="float interface and mixer (solver core stays double)")
    alloc.add_argument("--cold-start", action="store_true", help="no warm start from the previous solve's working set")
    alloc.add_argument("--out", type=Path, required=True, help="output folder (created)")
    alloc.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..codegen import generate_allocator
    from ..params import FlexbeeParams

    params = FlexbeeParams.from_toml(args.params) if args.params is not None else FlexbeeParams()
    project = generate_allocator(args.out, params, method=args.method, float32=args.float32,
                                 warm_start=not args.cold_start)
    print(f"wrote {len(project.files)} files to {project.path} ({'float32' if project.float32 else 'double'}, "
          f"{project.tables.n_constraints} constraints); build with: make -C {project.path}")
    return 0
