"""The controller benchmark (flexbee_opt.bench.controllers): prints JSON and a markdown table.

    python benchmarks/bench_controllers.py [--quick] [--out benchmarks/results]

Same as ``flexbee bench controllers``; writes controllers.json and controllers.md (docs/control.md
says what each number means).
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "controllers", *sys.argv[1:]]))
