"""Embedded allocator benchmark (see flexbee_opt/bench/codegen.py): ``python benchmarks/bench_codegen.py [--quick]``."""

import argparse
import sys

from flexbee_opt.bench.codegen import main

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    sys.exit(main(quick=args.quick, out=args.out, seed=args.seed))
