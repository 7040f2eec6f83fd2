"""The polytope-cost benchmark (flexbee_opt.bench.polytope_cost): writes polytope_cost.json and polytope_cost.md.

    python benchmarks/bench_polytope_cost.py [--quick] [--out benchmarks/results] [--seed 0]

Same as ``flexbee bench polytope-cost``.
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "polytope-cost", *sys.argv[1:]]))
