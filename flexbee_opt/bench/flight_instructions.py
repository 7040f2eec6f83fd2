"""Instructions per simulated second of one PID flight, counted by callgrind: a load-independent flight cost.

    flexbee bench flight-instructions [--baseline CHECKOUT] [--seed 0] [--conditions lab]
    flexbee bench flight-cost --instructions [--baseline CHECKOUT]   # the same count inside the flight-cost report

Wall time on a shared machine moves by +-30 % from minute to minute (docs/flight-cost.md); the number of
instructions a flight executes does not. Each tree's flight runs under ``valgrind --tool=callgrind
--instr-atstart=no`` in a process of its own: after the imports and a warm-up flight (kernels loaded, caches
filled) a small C helper issues callgrind's client requests, so only the flights are counted. Two flights of
``circle`` (``short`` and ``long`` seconds, the same seed and conditions) are counted separately and their
difference divided by the difference of their durations: the cost of a simulated second, with building the
controller, plant and conditions left out. Counts under valgrind are those of its CPU model (no AVX-512, so
NumPy takes its AVX2 loops): compare trees with each other in one run, not with hardware counters.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from .callgrind import valgrind_available

SCENARIO = "circle"
#: the two flights whose difference is counted [s of simulated time]
SHORT_S, LONG_S = 1.0, 5.0

_HELPER_C = """
#include <valgrind/callgrind.h>
void flexbee_count_start(void) { CALLGRIND_START_INSTRUMENTATION; CALLGRIND_ZERO_STATS; }
void flexbee_count_dump(const char *label) { CALLGRIND_DUMP_STATS_AT(label); }
void flexbee_count_stop(void) { CALLGRIND_STOP_INSTRUMENTATION; }
"""

#: One tree's flights under callgrind (its package on PYTHONPATH); only API every version has is used.
_FLIGHTS = """
import ctypes, sys
from flexbee_opt.params import FlexbeeParams
from flexbee_opt.scenarios import load_scenario
from flexbee_opt.simulation import build_controller, simulate
helper, controller, conditions, seed = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
durations = [float(d) for d in sys.argv[5:]]
count = ctypes.CDLL(helper)
params, scenario = FlexbeeParams(), load_scenario("circle")
simulate(scenario, build_controller(controller, scenario, params), params=params, duration=0.5,
         conditions=conditions, seed=seed)  # warm-up: kernels built and loaded, lazy imports done
ready = [build_controller(controller, scenario, params) for _ in durations]
count.flexbee_count_start()
for duration, built in zip(durations, ready):
    simulate(scenario, built, params=params, duration=duration, conditions=conditions, seed=seed)
    count.flexbee_count_dump(f"flight {duration}".encode())
count.flexbee_count_stop()
"""


def _helper(directory: Path) -> Path:
    source, library = directory / "count.c", directory / "libflexbee_count.so"
    source.write_text(_HELPER_C)
    subprocess.run(["gcc", "-O1", "-shared", "-fPIC", str(source), "-o", str(library)], check=True,
                   capture_output=True, text=True)
    return library


def _totals(dump: Path) -> int:
    """The instruction count (Ir) of one callgrind dump file."""
    for line in dump.read_text().splitlines():
        match = re.match(r"(?:summary|totals):\s+(\d+)", line)
        if match:
            return int(match.group(1))
    raise ValueError(f"{dump}: no totals line")


def count_tree(tree: Path, *, controller: str = "pid", conditions: str = "lab", seed: int = 0,
               durations: tuple[float, float] = (SHORT_S, LONG_S)) -> dict:
    """Instructions of each of ``durations``' flights of ``tree``'s package, and per simulated second."""
    with tempfile.TemporaryDirectory(prefix="flexbee-count-") as scratch:
        scratch = Path(scratch)
        helper = _helper(scratch)
        out = scratch / "callgrind.out"
        env = {**os.environ, "PYTHONPATH": str(tree), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
               "PYTHONHASHSEED": "0"}  # the same string hashes in every run: counts repeat to ~0.1 %
        command = ["valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={out}.%p",
                   sys.executable, "-c", _FLIGHTS, str(helper), controller, conditions, str(seed),
                   *map(str, durations)]
        subprocess.run(command, env=env, cwd=str(tree), check=True, capture_output=True, text=True)
        dumps = sorted(scratch.glob("callgrind.out.*.*"), key=lambda p: int(p.name.rsplit(".", 1)[1]))
        counts = [_totals(d) for d in dumps if d.name.rsplit(".", 1)[1] != "0"]
    if len(counts) != len(durations):
        raise RuntimeError(f"expected {len(durations)} callgrind dumps of {tree}, found {len(counts)}")
    per_second = (counts[1] - counts[0]) / (durations[1] - durations[0])
    return {"tree": str(tree), "controller": controller, "conditions": conditions, "seed": seed,
            "durations_s": list(durations), "instructions": counts, "instructions_per_simulated_s": per_second,
            "load_average_1min": os.getloadavg()[0]}


def compare(this: Path, baseline: Path | None, **options) -> dict:
    """Counts of this tree and (optionally) a baseline checkout, and the ratio."""
    why = valgrind_available()
    if why:
        return {"skipped": why}
    result = {"this": count_tree(this, **options)}
    if baseline is not None:
        result["baseline"] = count_tree(baseline, **options)
        result["ratio_this_over_baseline"] = (result["this"]["instructions_per_simulated_s"]
                                              / result["baseline"]["instructions_per_simulated_s"])
    return result


def markdown(result: dict) -> str:
    if "skipped" in result:
        return f"Instruction counts skipped: {result['skipped']}.\n"
    lines = ["| tree | flight | instructions per simulated s | load (1 min) |", "|---|---|---|---|"]
    for key in ("baseline", "this"):
        if key in result:
            r = result[key]
            lines.append(f"| {key} ({r['tree']}) | {SCENARIO} {r['controller']} {r['conditions']} seed {r['seed']}, "
                         f"{r['durations_s'][1]:g} s - {r['durations_s'][0]:g} s | "
                         f"{r['instructions_per_simulated_s'] / 1e6:.1f} M | {r['load_average_1min']:.2f} |")
    if "ratio_this_over_baseline" in result:
        lines += ["", f"This tree executes {result['ratio_this_over_baseline']:.3f} of the baseline's instructions "
                      f"per simulated second ({(1 - result['ratio_this_over_baseline']) * 100:.1f} % fewer)."]
    return "\n".join(lines) + "\n"


def main(quick: bool = False, out: Path = Path("benchmarks/results"), seed: int = 0, baseline: Path | None = None,
         conditions: str = "lab") -> int:
    """``flexbee bench flight-instructions``: the count of this tree and (optionally) ``baseline``; writes
    ``flight_instructions.json`` and ``.md``. ``quick`` counts a 1 s minus a 0.5 s flight."""
    from ..io_safety import prepare_output_dir
    from . import write_report

    if baseline is not None and not (Path(baseline) / "flexbee_opt" / "__init__.py").is_file():
        raise ValueError(f"--baseline {baseline}: no flexbee_opt package there")
    prepare_output_dir(Path(out))
    this = Path(__file__).resolve().parents[2]
    durations = (0.5, 1.0) if quick else (SHORT_S, LONG_S)
    result = compare(this, None if baseline is None else Path(baseline).resolve(), seed=seed, conditions=conditions,
                     durations=durations)
    write_report(out, "flight_instructions", {"benchmark": "flight_instructions", **result}, markdown(result))
    return 0
