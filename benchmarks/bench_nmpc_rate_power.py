"""Issue 13's oscillation target (flexbee_opt.bench.nmpc_rate_power): prints JSON and a markdown table.

    python benchmarks/bench_nmpc_rate_power.py [--quick] [--seeds 5] [--conditions lab] [--jobs 2] [--allocator qp]
        [--no-adaptation] [--out DIR]

Same as ``flexbee bench nmpc-rate-power``; writes nmpc_rate_power.json and nmpc_rate_power.md.
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "nmpc-rate-power", *sys.argv[1:]]))
