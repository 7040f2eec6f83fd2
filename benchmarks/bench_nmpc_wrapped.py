"""Issue 13's wrapped robustness test (flexbee_opt.bench.nmpc_wrapped): prints JSON and a markdown table.

    python benchmarks/bench_nmpc_wrapped.py [--quick] [--seeds 3] [--scenarios circle_fast transition] [--jobs 2]
        [--out DIR]

Same as ``flexbee bench nmpc-wrapped``; writes nmpc_wrapped.json and nmpc_wrapped.md.
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "nmpc-wrapped", *sys.argv[1:]]))
