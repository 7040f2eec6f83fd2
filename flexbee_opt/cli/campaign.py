"""``flexbee campaign run SPEC.toml --out DIR [--workers N | --scheduler ADDRESS] [--resume]``,
``flexbee campaign report DIR`` and ``flexbee campaign replay DIR --row K --out RUN`` (docs/campaigns.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers) -> None:
    parser = subparsers.add_parser("campaign", help="many seeded flights on Dask: run, report, replay",
                                   description="Campaigns of seeded flights (docs/campaigns.md).")
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")

    run_parser = actions.add_parser("run", help="fly a campaign spec (what DIR lacks of it) on a Dask cluster")
    run_parser.add_argument("spec", type=Path, help="campaign spec (TOML)")
    run_parser.add_argument("--out", type=Path, required=True, help="results folder (Parquet dataset)")
    where = run_parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None,
                       help="local worker processes (default: the number of cores)")
    where.add_argument("--scheduler", default=None, help="address of a running Dask scheduler, e.g. tcp://host:8786")
    run_parser.add_argument("--resume", action="store_true", help="complete the campaign already in --out")
    run_parser.add_argument("--retry-failed", action="store_true",
                            help="with --resume: fly again the flights that raised (default: keep their errors)")
    run_parser.add_argument("--flush-rows", type=int, default=20, help="rows per Parquet part file (default 20)")
    run_parser.add_argument("--flush-seconds", type=float, default=10.0,
                            help="write finished rows at least this often [s] (default 10)")
    run_parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    run_parser.set_defaults(func=run)

    report_parser = actions.add_parser("report", help="statistics, paired comparisons and figures of a campaign")
    report_parser.add_argument("dir", type=Path, help="results folder of `flexbee campaign run`")
    report_parser.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples (default 2000)")
    report_parser.add_argument("--tables", type=Path, default=None, metavar="PATH.md",
                               help="also write the README's tables there (markdown, and PATH.json with their "
                                    "numbers); DIR/_report/tables.md is written in any case")
    report_parser.add_argument("--reference-controller", default="pid", metavar="NAME",
                               help="the controller the others are compared with (default pid)")
    report_parser.add_argument("--reference-allocator", default=None, metavar="NAME",
                               help="the allocator the others are compared with (default pinv if flown, else the "
                                    "first listed)")
    report_parser.set_defaults(func=report)

    replay_parser = actions.add_parser("replay", help="fly one stored flight again; write its log.csv")
    replay_parser.add_argument("dir", type=Path, help="results folder of `flexbee campaign run`")
    replay_parser.add_argument("--row", type=int, required=True,
                               help="row of the results in the spec's flight order (as in the report), from 0")
    replay_parser.add_argument("--out", type=Path, required=True, help="run folder for log.csv and metrics.json")
    replay_parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    replay_parser.set_defaults(func=replay)


def run(args: argparse.Namespace) -> int:
    from ..campaign import RunOptions, SpecError, load_spec, run_campaign
    from ..campaign.store import StoreError

    if args.retry_failed and not args.resume:
        print("flexbee campaign run: --retry-failed needs --resume", file=sys.stderr)
        return 2
    options = RunOptions(workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                         retry_failed=args.retry_failed, flush_rows=args.flush_rows, flush_seconds=args.flush_seconds,
                         progress=not args.no_progress)
    try:
        spec = load_spec(args.spec)
        summary = run_campaign(spec, args.out, options)
    except (SpecError, StoreError, ValueError) as error:
        print(f"flexbee campaign run: {error}", file=sys.stderr)
        return 2
    rate = summary.flown / summary.wall_time_s * 3600 if summary.flown else 0.0
    print(f"{summary.flights} flights: {summary.already_stored} already in {args.out}"
          + (f" ({summary.retried} failed rows removed to retry)" if summary.retried else "")
          + f", {summary.flown} flown ({summary.raised} raised) on {summary.workers} workers in "
            f"{summary.wall_time_s:.1f} s" + (f" ({rate:.0f} flights/h)" if summary.flown else ""))
    return 0


def report(args: argparse.Namespace) -> int:
    from ..campaign.report import write_report
    from ..campaign.spec import SpecError
    from ..campaign.store import StoreError

    try:
        written = write_report(args.dir, resamples=args.resamples, tables=args.tables,
                               reference_controller=args.reference_controller,
                               reference_allocator=args.reference_allocator)
    except (SpecError, StoreError, ValueError) as error:
        print(f"flexbee campaign report: {error}", file=sys.stderr)
        return 2
    print(f"wrote {', '.join(str(p) for p in written)}")
    return 0


def replay(args: argparse.Namespace) -> int:
    from ..campaign.replay import replay_row
    from ..campaign.spec import SpecError
    from ..campaign.store import StoreError

    try:
        outcome = replay_row(args.dir, args.row, args.out, figures=not args.no_figures)
    except (SpecError, StoreError, ValueError) as error:
        print(f"flexbee campaign replay: {error}", file=sys.stderr)
        return 2
    print(f"row {args.row}: {outcome.key.label()}: wrote {args.out / 'log.csv'}, {args.out / 'metrics.json'}")
    if outcome.differences:
        print("  differs from the stored row in: " + ", ".join(outcome.differences))
        return 1
    print("  metrics match the stored row (timing columns aside)")
    return 0
