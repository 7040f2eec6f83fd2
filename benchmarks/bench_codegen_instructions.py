"""Host instructions per flexbee_alloc call by function (flexbee_opt.bench.codegen_instructions): JSON and a table.

    python benchmarks/bench_codegen_instructions.py [--out benchmarks/results]

Same as ``flexbee bench codegen-instructions``; see docs/codegen.md for what each number means.
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "codegen-instructions", *sys.argv[1:]]))
