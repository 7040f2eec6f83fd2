"""The flight-cost benchmark (flexbee_opt.bench.flight_cost): prints JSON and a markdown table.

    python benchmarks/bench_flight_cost.py [--quick] [--seed 0] [--out benchmarks/results] [--baseline CHECKOUT]

Same as ``flexbee bench flight-cost``; writes flight_cost.json and flight_cost.md (docs/flight-cost.md says what
the runs show).
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "flight-cost", *sys.argv[1:]]))
