"""``flexbee allocate``: allocate a CSV file of wrench demands, one row at a time, into commands.

Contract (issue 3): input header ``fx,fy,fz,mx,my,mz`` (body frame, N and N m; other columns are
ignored); output one row per input row, in order, with the columns of :data:`OUTPUT_COLUMNS`.
A row with a missing, non-number or non-finite value gets status ``invalid`` and empty commands;
numbers must be plain decimals (``1_000`` and ``0x10`` are not); the other rows are still solved,
each warm-started from the last valid one. A UTF-8 byte-order mark before the header is read; a
duplicated input column is an error. The exit code is non-zero only when the input cannot be read
or the output not written: 2, with the reason on one line of stderr; Ctrl-C: 130, the rows so far in
OUTPUT and a sidecar OUTPUT.incomplete. OUTPUT is checked before anything is computed (never an
input, its folder must exist) and written atomically (io_safety.py).
"""

from __future__ import annotations

import argparse
import csv
import math
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..allocation import AllocationResult, Status, available_allocators, make_allocator
from ..io_safety import (
    EXIT_INTERRUPTED,
    AtomicFile,
    OutputError,
    check_output_file,
    write_text_atomic,
)
from ..params import FlexbeeParams

INPUT_COLUMNS = ("fx", "fy", "fz", "mx", "my", "mz")
_NOZZLES = range(1, 5)
COMMAND_COLUMNS = (
    tuple(f"f{i}{axis}" for i in _NOZZLES for axis in "xyz")
    + tuple(f"alpha{i}" for i in _NOZZLES) + tuple(f"beta{i}" for i in _NOZZLES)
    + tuple(f"thrust{i}" for i in _NOZZLES) + tuple(f"omega{i}" for i in _NOZZLES)
    + tuple(f"rope{i}{k}" for i in _NOZZLES for k in (1, 2, 3))
)
#: Beyond the contract, after ``status``: servo angles [rad], achieved and unallocated wrench, breach [N].
EXTRA_COLUMNS = (
    tuple(f"servo{i}{k}" for i in _NOZZLES for k in (1, 2, 3))
    + tuple(f"achieved_{c}" for c in INPUT_COLUMNS) + tuple(f"unallocated_{c}" for c in INPUT_COLUMNS)
    + ("limit_violation", "message")
)
OUTPUT_COLUMNS = COMMAND_COLUMNS + ("status",) + EXTRA_COLUMNS
EXIT_UNREADABLE = 2
#: A plain decimal number: what a CSV of demands may hold (no ``1_000``, no ``0x10``).
PLAIN_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
NON_FINITE = {"inf", "+inf", "-inf", "infinity", "+infinity", "-infinity", "nan", "+nan", "-nan"}


class UnreadableInput(Exception):
    """The demands file cannot be used at all (missing, not CSV, no fx..mz header)."""


def register(subparsers) -> None:
    parser = subparsers.add_parser("allocate", help="allocate a CSV of wrench demands into nozzle commands")
    parser.add_argument("--method", required=True, choices=available_allocators(), help="allocator")
    parser.add_argument("--params", type=Path, help="vehicle parameters (TOML); default: the built-in ones")
    parser.add_argument("--input", required=True, type=Path, help="CSV with header fx,fy,fz,mx,my,mz")
    parser.add_argument("--output", required=True, type=Path, help="CSV to write, one row per input row")
    parser.add_argument("--backend", help="QP back-end for qp/exact (see flexbee_opt.allocation.available_backends)")
    parser.add_argument("--dt", type=float, help="control period [s] between rows: rate limits for qp/exact")
    parser.set_defaults(func=run)


@dataclass(frozen=True)
class DemandRow:
    """One data row: the six numbers, or None and what is wrong with the row."""

    wrench: list[float] | None
    problem: str = ""


def read_demands(path: Path) -> list[DemandRow]:
    """One entry a data row (blank lines are not rows)."""
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:  # -sig: a spreadsheet's byte-order mark
            reader = csv.reader(handle)
            header = [name.strip().lower() for name in next(reader, [])]
            missing = [name for name in INPUT_COLUMNS if name not in header]
            if missing:
                raise UnreadableInput(
                    f"{path}: header must name {','.join(INPUT_COLUMNS)}; missing {','.join(missing)}")
            duplicated = [name for name in INPUT_COLUMNS if header.count(name) > 1]
            if duplicated:
                raise UnreadableInput(f"{path}: duplicated column {','.join(duplicated)} in the header")
            index = [header.index(name) for name in INPUT_COLUMNS]
            return [_parse_row(row, index) for row in reader if row]
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise UnreadableInput(f"cannot read {path}: {error}") from error


def _parse_row(row: list[str], index: list[int]) -> DemandRow:
    values = []
    for name, i in zip(INPUT_COLUMNS, index):
        if i >= len(row):
            return DemandRow(None, f"{name} missing")
        text = row[i].strip()
        if text.lower() in NON_FINITE:
            return DemandRow(None, f"{name} is not finite: {row[i]!r}")
        if not PLAIN_NUMBER.fullmatch(text):
            return DemandRow(None, f"{name} is not a number: {row[i]!r} (plain decimals only)")
        value = float(text)
        if not math.isfinite(value):  # e.g. 1e999
            return DemandRow(None, f"{name} is not finite: {row[i]!r}")
        values.append(value)
    return DemandRow(values)


def result_row(result: AllocationResult) -> list:
    commands = [*result.forces.reshape(-1), *result.alpha, *result.beta, *result.thrust, *result.omega,
                *result.ropes.reshape(-1)]
    extras = [*result.servo_angles.reshape(-1), *result.wrench_achieved, *result.wrench_unallocated,
              result.limit_violation]
    return ([repr(float(v)) for v in commands] + [result.status.value] + [repr(float(v)) for v in extras]
            + [result.message])


def invalid_row(problem: str) -> list:
    return [""] * len(COMMAND_COLUMNS) + [Status.INVALID.value] + [""] * (len(EXTRA_COLUMNS) - 1) + [problem]


def run(args: argparse.Namespace) -> int:
    try:
        check_output_file(args.output, inputs=(args.input, args.params))
        demands = read_demands(args.input)
        params = FlexbeeParams.from_toml(args.params) if args.params else FlexbeeParams()
    except (UnreadableInput, OutputError) as error:
        print(f"flexbee allocate: {error}", file=sys.stderr)
        return EXIT_UNREADABLE
    except (OSError, ValueError) as error:  # the parameter file: unreadable or invalid values
        print(f"flexbee allocate: cannot use parameters {args.params}: {error}", file=sys.stderr)
        return EXIT_UNREADABLE
    options = {}
    if args.backend is not None:
        if args.method == "pinv":
            print("flexbee allocate: --backend applies to qp and exact only", file=sys.stderr)
            return EXIT_UNREADABLE
        options = {"backend": args.backend} if args.method == "qp" else {"qp_options": {"backend": args.backend}}
    if args.dt is not None and args.method != "pinv":
        options["dt"] = args.dt
    try:
        allocator = make_allocator(args.method, params, **options)
    except ValueError as error:
        print(f"flexbee allocate: {error}", file=sys.stderr)
        return EXIT_UNREADABLE
    start = time.perf_counter()
    counts = {status.value: 0 for status in Status}
    sidecar = args.output.with_name(args.output.name + ".incomplete")
    try:
        output = AtomicFile(args.output, newline="")
    except OSError as error:
        print(f"flexbee allocate: cannot write {args.output}: {error}", file=sys.stderr)
        return EXIT_UNREADABLE
    done = 0
    try:
        writer = csv.writer(output.handle)
        writer.writerow(OUTPUT_COLUMNS)
        previous = None
        for demand in demands:
            if demand.wrench is None:
                writer.writerow(invalid_row(demand.problem))
                counts[Status.INVALID.value] += 1
            else:
                result = allocator.allocate(demand.wrench, previous=previous)
                previous = result
                counts[result.status.value] += 1
                writer.writerow(result_row(result))
            done += 1
        output.commit()
        sidecar.unlink(missing_ok=True)  # a complete run clears the mark of an earlier interrupted one
    except KeyboardInterrupt:
        output.commit()  # the rows so far, in place, and marked incomplete
        write_text_atomic(sidecar, f"incomplete: interrupted after {done} of {len(demands)} rows\n")
        print(f"flexbee allocate: interrupted; {done} of {len(demands)} rows in {args.output}, "
              f"marked by {sidecar.name}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as error:
        output.discard()
        print(f"flexbee allocate: cannot write {args.output}: {error}", file=sys.stderr)
        return EXIT_UNREADABLE
    finally:
        output.discard()  # no-op once committed
    summary = ", ".join(f"{n} {status}" for status, n in counts.items() if n)
    print(f"{len(demands)} rows -> {args.output} ({summary}) in {time.perf_counter() - start:.2f} s")
    return 0
