"""``flexbee params``: print the vehicle parameters with units and sources, or write them to TOML."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..io_safety import EXIT_USAGE, OutputError, check_output_file
from ..params import FlexbeeParams


def register(subparsers) -> None:
    parser = subparsers.add_parser("params", help="show the vehicle parameters (units, paper or assumed)")
    parser.add_argument("--params", type=Path, help="read this TOML file instead of the defaults")
    parser.add_argument("--write", type=Path, help="write the parameters to this TOML file")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        if args.write:
            check_output_file(args.write, inputs=(args.params,))
        params = FlexbeeParams.from_toml(args.params) if args.params else FlexbeeParams()
    except OutputError as error:
        print(f"flexbee params: {error}", file=sys.stderr)
        return EXIT_USAGE
    except (OSError, ValueError) as error:  # unreadable file, not TOML, invalid or unknown fields
        print(f"flexbee params: cannot use parameters {args.params}: {error}", file=sys.stderr)
        return EXIT_USAGE
    values = params.as_dict()
    print(f"{'field':30s} {'value':>40s}  {'unit':12s} {'source':10s} meaning")
    for name, unit, source, doc in FlexbeeParams.describe():
        print(f"{name:30s} {str(values[name]):>40s}  {unit:12s} {source:10s} {doc}")
    if args.write:
        params.to_toml(args.write)
        print(f"wrote {args.write}")
    return 0
