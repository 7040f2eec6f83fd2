"""The fuzz benchmark (flexbee_opt.bench.fuzz): prints JSON and a markdown table.

    python benchmarks/bench_fuzz.py [--quick] [--scale 1.0] [--out benchmarks/results]

Same as ``flexbee bench fuzz`` (needs the dev extras: hypothesis); writes fuzz.json and fuzz.md.
"""

from __future__ import annotations

import sys

from flexbee_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "fuzz", *sys.argv[1:]]))
