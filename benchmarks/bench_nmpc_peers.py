"""The project's NMPC vs acados on the same OCP (flexbee_opt.bench.nmpc_peers): prints JSON and a markdown table.

    python benchmarks/bench_nmpc_peers.py [--acados-python /work/venvs/acados/bin/python] [--quick]
        [--scenarios circle_fast transition] [--duration 5] [--conditions lab] [--out DIR]

Same as ``flexbee bench nmpc-peers``; writes nmpc_peers.json and nmpc_peers.md (docs/nmpc.md says how to
make the acados venv and what each number means).
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "nmpc-peers", *sys.argv[1:]]))
