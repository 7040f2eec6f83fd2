"""``flexbee animate RUN_DIR [--out FILE.gif] [--fps F] [--dpi D] [--speed S] [--until S] [--perch SCENARIO]``: a GIF.

Reads RUN_DIR/log.csv (as ``flexbee simulate`` or ``flexbee plan`` write it) and draws the vehicle with its
nozzle shapes, the reference and the estimate (flexbee_opt/plotting/animation.py). Default output:
RUN_DIR/animation.gif. The file is written atomically; an existing file is replaced only if this command wrote it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers) -> None:
    parser = subparsers.add_parser("animate", help="an animated GIF of a flight (RUN_DIR/log.csv)",
                                   description="Animate a flight: the vehicle with its nozzle shapes, the reference "
                                               "and the estimate, from RUN_DIR/log.csv.")
    parser.add_argument("run_dir", type=Path, help="a folder with log.csv (flexbee simulate / flexbee plan --out)")
    parser.add_argument("--out", type=Path, default=None, help="the GIF to write (default RUN_DIR/animation.gif)")
    parser.add_argument("--fps", type=float, default=10.0, help="frames per second of the GIF (default 10)")
    parser.add_argument("--dpi", type=int, default=60, help="resolution of the frames (default 60: a small file)")
    parser.add_argument("--speed", type=float, default=1.0,
                        help="flight seconds per GIF second (default 1: real time)")
    parser.add_argument("--until", type=float, default=None, help="last flight second shown (default: the whole log)")
    parser.add_argument("--perch", default=None, metavar="SCENARIO",
                        help="draw the pipe of this perch scenario (e.g. perch_pipe: what flexbee plan flew)")
    parser.add_argument("--params", type=Path, help="vehicle parameters (TOML) for the drawing; default the paper's")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..params import FlexbeeParams
    from ..plotting.animation import animate_flight

    log = args.run_dir / "log.csv"
    if not log.is_file():
        print(f"flexbee animate: {log} does not exist (RUN_DIR is the --out folder of flexbee simulate or plan)",
              file=sys.stderr)
        return 2
    if args.dpi <= 0:
        print(f"flexbee animate: --dpi must be > 0, got {args.dpi}", file=sys.stderr)
        return 2
    out = args.out if args.out is not None else args.run_dir / "animation.gif"
    try:
        params = FlexbeeParams.from_toml(args.params) if args.params else FlexbeeParams()
        pipe = None
        if args.perch is not None:
            from ..perching import load_perch_scenario

            pipe = load_perch_scenario(args.perch, params).problem.pipe
        frames = animate_flight(log, out, params=params, fps=args.fps, dpi=args.dpi, speed=args.speed,
                                title=f"{args.run_dir.name}", until=args.until, pipe=pipe)
    except FileExistsError as error:
        print(f"flexbee animate: {error}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as error:
        print(f"flexbee animate: {error}", file=sys.stderr)
        return 2
    print(f"wrote {out}: {frames} frames at {args.fps:g} fps ({out.stat().st_size / 1e6:.2f} MB)")
    return 0
