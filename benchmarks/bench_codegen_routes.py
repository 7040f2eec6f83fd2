"""The code-generation routes benchmark (flexbee_opt.bench.codegen_routes): prints JSON and a markdown table.

    python benchmarks/bench_codegen_routes.py [--quick] [--out benchmarks/results] [--seed 0]

Same as ``flexbee bench codegen-routes``; see docs/codegen.md for what each number means.
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "codegen-routes", *sys.argv[1:]]))
