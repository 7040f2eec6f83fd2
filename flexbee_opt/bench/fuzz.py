"""Fuzz benchmark: the properties of :mod:`flexbee_opt.bench.fuzzing` on >= 10^4 generated inputs in all.

    flexbee bench fuzz [--quick] [--scale 1.0] [--out benchmarks/results]

Each property runs its share of :data:`EXAMPLES` (times ``scale``; ``--quick`` a tenth), derandomised
(seed 0) so a rerun meets the same inputs; a failure stops the run with hypothesis's shrunk
counterexample. Prints JSON and a markdown table; writes fuzz.json and fuzz.md (atomically).
Needs the dev extras (hypothesis).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from ..io_safety import check_output_dir, write_text_atomic

#: Examples per property: 11 000 in all; "allocators" allocates up to 8 demands with each of 3
#: allocators per example (random parameters), so it is the slow one.
EXAMPLES = {"allocators": 1000, "exact": 500, "csv": 3000, "params_toml": 4000, "scenario_toml": 2500}
QUICK_SCALE = 0.1


def main(quick: bool = False, out: Path = Path("benchmarks/results"), seed: int = 0, scale: float | None = None) -> int:
    from . import fuzzing  # hypothesis is a dev extra: imported only when the benchmark runs

    scale = (QUICK_SCALE if quick else 1.0) if scale is None else float(scale)
    out = Path(out)
    check_output_dir(out)
    results = []
    for name, examples in EXAMPLES.items():
        start = time.perf_counter()
        ran = fuzzing.run(name, max(1, round(examples * scale)), seed=seed)
        results.append({"property": name, "examples": ran, "seconds": round(time.perf_counter() - start, 2),
                        "failures": 0})
    report = {"total_examples": sum(r["examples"] for r in results), "results": results,
              "limit_tolerance_N": fuzzing.LIMIT_TOLERANCE, "seed": seed}
    lines = ["| property | examples | seconds | failures |", "|---|---|---|---|"]
    lines += [f"| {r['property']} | {r['examples']} | {r['seconds']:.1f} | {r['failures']} |" for r in results]
    lines.append(f"| total | {report['total_examples']} | {sum(r['seconds'] for r in results):.1f} | 0 |")
    table = "\n".join(lines)
    print(json.dumps(report, indent=2))
    print(table)
    out.mkdir(exist_ok=True)
    write_text_atomic(out / "fuzz.json", json.dumps(report, indent=2) + "\n")
    write_text_atomic(out / "fuzz.md", "# Fuzz benchmark (`flexbee bench fuzz`)\n\n" + table + "\n")
    return 0
