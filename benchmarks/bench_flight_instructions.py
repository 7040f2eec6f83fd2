"""Instructions per simulated second of a PID lab flight, this tree against a baseline checkout (callgrind).

    python benchmarks/bench_flight_instructions.py [--baseline CHECKOUT] [--seed 0] [--conditions lab]

The count alone (about a minute a tree); ``flexbee bench flight-cost --instructions`` adds it to the flight-cost
report. docs/flight-cost.md says what it measures.
"""

from __future__ import annotations

import sys

from flexbee_opt.bench.flight_instructions import main

if __name__ == "__main__":
    sys.exit(main())
