"""The ``flexbee`` command line: one sub-command a module, each registering its own parser."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from . import allocate, animate, bench, campaign, codegen, demo, params_cmd, plan, simulate

#: Modules with ``register(subparsers)``; each sets ``func`` on its parser, returning an exit code.
COMMANDS = (demo, params_cmd, bench, allocate, simulate, codegen, plan, animate, campaign)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="flexbee", description="Optimal control and allocation for Flexbee.")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:  # before a command's own handling (e.g. while a solver is being built)
        print(f"flexbee {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
