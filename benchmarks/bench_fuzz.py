"""Fuzz benchmark: the properties of flexbee_opt/fuzzing.py on >= 10^4 generated inputs in all.

    python benchmarks/bench_fuzz.py [--scale 1.0] [--out benchmarks/results]

Each property runs its share of EXAMPLES (times --scale), derandomised (seed 0) so a rerun meets the
same inputs; a failure stops the run with hypothesis's shrunk counterexample. Prints JSON and a
markdown table; writes fuzz.json and fuzz.md to --out (atomically).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from flexbee_opt import fuzzing
from flexbee_opt.io_safety import check_output_dir, write_text_atomic

#: Examples per property: 11 000 in all; "allocators" allocates up to 8 demands with each of 3
#: allocators per example (random parameters), so it is the slow one.
EXAMPLES = {"allocators": 1000, "exact": 500, "csv": 3000, "params_toml": 4000, "scenario_toml": 2500}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, default=1.0, help="multiply every property's example count")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args()
    check_output_dir(args.out)
    results = []
    for name, examples in EXAMPLES.items():
        start = time.perf_counter()
        ran = fuzzing.run(name, max(1, round(examples * args.scale)))
        results.append({"property": name, "examples": ran, "seconds": round(time.perf_counter() - start, 2),
                        "failures": 0})
    report = {"total_examples": sum(r["examples"] for r in results), "results": results,
              "limit_tolerance_N": fuzzing.LIMIT_TOLERANCE}
    lines = ["| property | examples | seconds | failures |", "|---|---|---|---|"]
    lines += [f"| {r['property']} | {r['examples']} | {r['seconds']:.1f} | {r['failures']} |" for r in results]
    lines.append(f"| total | {report['total_examples']} | {sum(r['seconds'] for r in results):.1f} | 0 |")
    table = "\n".join(lines)
    print(json.dumps(report, indent=2))
    print(table)
    args.out.mkdir(exist_ok=True)
    write_text_atomic(args.out / "fuzz.json", json.dumps(report, indent=2) + "\n")
    write_text_atomic(args.out / "fuzz.md", "# Fuzz benchmark (benchmarks/bench_fuzz.py)\n\n" + table + "\n")


if __name__ == "__main__":
    main()
