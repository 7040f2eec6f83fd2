"""Bit-identical flights against a baseline checkout (flexbee_opt.bench.compare_flights): prints JSON and a table.

    python benchmarks/bench_compare_flights.py --baseline CHECKOUT [--save-dir DIR] [--out benchmarks/results]

Same as ``flexbee bench compare-flights``; writes compare_flights.json and compare_flights.md (docs/flight-cost.md
says what it checks).
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "compare-flights", *sys.argv[1:]]))
