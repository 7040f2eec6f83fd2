"""The NMPC solver comparison (flexbee_opt.bench.nmpc_solvers): prints JSON and a markdown table.

    python benchmarks/bench_nmpc_solvers.py [--quick] [--solvers rti gn-sqp] [--no-compile] [--out DIR]

Same as ``flexbee bench nmpc-solvers``; writes nmpc_solvers.json and nmpc_solvers.md (docs/nmpc.md
says what each number means).
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "nmpc-solvers", *sys.argv[1:]]))
