"""The perching benchmark (flexbee_opt.bench.perch): prints JSON and a markdown table.

    python benchmarks/bench_perch.py [--runs 50] [--quick] [--seed 0] [--out benchmarks/results]

Same as ``flexbee bench perch``; writes perch.json and perch.md (docs/grasping.md says what each
number means).
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "perch", *sys.argv[1:]]))
