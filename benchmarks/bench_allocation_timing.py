"""The allocation-timing benchmark (flexbee_opt.bench.allocation_timing): writes allocation_timing.json and allocation_timing.md.

    python benchmarks/bench_allocation_timing.py [--quick] [--out benchmarks/results] [--seed 0]

Same as ``flexbee bench allocation-timing``.
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "allocation-timing", *sys.argv[1:]]))
