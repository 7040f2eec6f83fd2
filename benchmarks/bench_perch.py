"""The perching benchmark (flexbee_opt.bench.perch): prints JSON and a markdown table.

    python benchmarks/bench_perch.py [--runs 50] [--quick] [--seed 0] [--out benchmarks/results]

Same as ``flexbee bench perch`` (which runs the default 50, or 5 with ``--quick``) plus ``--runs``;
writes perch.json and perch.md (docs/grasping.md says what each number means).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flexbee_opt.bench.perch import main

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=None, help="number of seeded perches (default 50)")
    parser.add_argument("--quick", action="store_true", help="5 runs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args()
    sys.exit(main(quick=args.quick, out=args.out, seed=args.seed, runs=args.runs))
