"""The embedded allocator benchmark (flexbee_opt.bench.codegen): prints JSON and a markdown table.

    python benchmarks/bench_codegen.py [--quick] [--out benchmarks/results] [--seed 0]

Same as ``flexbee bench codegen``; see docs/codegen.md for what each number means.
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "codegen", *sys.argv[1:]]))
