"""The allocation benchmark (flexbee_opt.bench.allocation): prints JSON and a markdown table.

    python benchmarks/bench_allocation.py [--quick] [--out benchmarks/results] [--seed 0]

Same as ``flexbee bench allocation``; see docs/benchmarks.md for what each number means.
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "allocation", *sys.argv[1:]]))
