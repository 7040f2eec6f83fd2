"""Instructions per simulated second of a PID lab flight under callgrind (flexbee_opt.bench.flight_instructions).

    python benchmarks/bench_flight_instructions.py [--baseline CHECKOUT] [--conditions lab] [--seed 0] [--out benchmarks/results]

Same as ``flexbee bench flight-instructions``; writes flight_instructions.json and .md (docs/flight-cost.md
says what it counts).
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "flight-instructions", *sys.argv[1:]]))
