"""The conditions benchmark (flexbee_opt.bench.conditions): prints JSON and a markdown table.

    python benchmarks/bench_conditions.py [--quick] [--seed 0] [--out benchmarks/results]

Same as ``flexbee bench conditions``; writes conditions.json and conditions.md (docs/conditions.md says what
the runs show).
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "conditions", *sys.argv[1:]]))
