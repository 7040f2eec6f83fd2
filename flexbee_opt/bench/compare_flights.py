"""Are this tree's flights bit-identical to a baseline checkout's? (docs/flight-cost.md: overhead removed, no answer moved)

    flexbee bench compare-flights --baseline CHECKOUT [--save-dir DIR] [--out benchmarks/results]
    python benchmarks/bench_compare_flights.py --baseline CHECKOUT

Flies the same flights with this tree's package and, in a process of its own (its package on PYTHONPATH), with the
baseline's (e.g. ``git archive main | tar -x -C /tmp/base``), and compares every logged array with
``np.array_equal`` (NaN equal to NaN): states, commands, demanded wrenches, references, modes, statuses, saturation,
the estimate, the wind, the estimator's error and NEES, and every metric of ``compute_metrics`` except the timing
ones (wall time, solve times). Prints a JSON line per flight and exits 1 when any differs. Only API every version
has is used, so any checkout serves as the baseline.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

#: (scenario, controller, conditions, seed, duration or None for the scenario's own, allocator); saturation_steps
#: drives the mixer's saturation branches, qp is the campaigns' allocator
FLIGHTS = (("circle", "pid", "lab", 3, None, "pinv"), ("circle", "pid", "ideal", 3, None, "pinv"),
           ("gust_locked", "pid", "outdoor", 3, None, "pinv"), ("fan_degraded", "pid", "lab", 3, None, "pinv"),
           ("saturation_steps", "pid", "lab", 3, None, "qp"), ("transition", "nmpc", "lab", 1, 4.0, "pinv"))
#: metrics that are wall-clock measurements, not answers
TIMING_METRICS = ("wall_time_s", "wall_time_per_simulated_s", "solve_time_ms")

#: Flies one flight with whatever flexbee_opt is importable and saves its arrays (run as a child process).
_FLY = """
import json, sys
import numpy as np
from flexbee_opt.metrics import compute_metrics
from flexbee_opt.simulation import simulate
scenario, controller, conditions, seed, duration, allocator, out = sys.argv[1:8]
log = simulate(scenario, controller, conditions=conditions, seed=int(seed), allocator=allocator,
               duration=None if duration == "None" else float(duration))
c = log.conditions_log
arrays = {"t": log.t, "state": log.state, "position_ref": log.position_ref, "attitude_ref": log.attitude_ref,
          "commands": log.commands, "saturated": log.saturated, "wrench": log.wrench,
          "mode": np.array(log.mode), "status": np.array(log.status)}
if c is not None:
    arrays.update(estimate=c.estimate, wind=c.wind)
    if c.error is not None:
        arrays.update(error=c.error, nees=c.nees)
metrics = compute_metrics(log).to_dict()
for name in ("wall_time_s", "wall_time_per_simulated_s", "solve_time_ms"):
    metrics.pop(name, None)
arrays["metrics"] = np.array(json.dumps(metrics, sort_keys=True, default=str))
np.savez(out, **arrays)
"""


def fly(pythonpath: Path, flight: tuple, out: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(pythonpath), "OPENBLAS_NUM_THREADS": "1"}
    subprocess.run([sys.executable, "-c", _FLY, *map(str, flight), str(out)], env=env, check=True,
                   cwd=str(pythonpath))


def compare(a: Path, b: Path) -> list[str]:
    """Names of the arrays that differ (or exist in one file only)."""
    with np.load(a) as left, np.load(b) as right:
        names = sorted(set(left.files) | set(right.files))
        return [n for n in names if n not in left.files or n not in right.files
                or not np.array_equal(left[n], right[n], equal_nan=left[n].dtype.kind == "f")]


def run(baseline: Path, save_dir: Path | None = None) -> list[dict]:
    """Fly :data:`FLIGHTS` with this tree's package and ``baseline``'s; one dict per flight (label, identical, the
    arrays that differ)."""
    if not (Path(baseline) / "flexbee_opt" / "__init__.py").is_file():
        raise ValueError(f"--baseline {baseline}: no flexbee_opt package there")
    this = Path(__file__).resolve().parents[2]
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        where = Path(save_dir) if save_dir is not None else Path(scratch)
        where.mkdir(parents=True, exist_ok=True)
        for flight in FLIGHTS:
            label = "_".join(map(str, flight))
            base, mine = where / f"{label}.baseline.npz", where / f"{label}.this.npz"
            fly(Path(baseline).resolve(), flight, base)
            fly(this, flight, mine)
            differ = compare(base, mine)
            rows.append({"flight": label, "identical": not differ, "differ": differ})
            print(json.dumps(rows[-1]), flush=True)
    return rows


def main(quick: bool = False, out: Path = Path("benchmarks/results"), seed: int = 0, baseline: Path | None = None,
         save_dir: Path | None = None) -> int:
    """``flexbee bench compare-flights``: the flights are fixed (``quick`` and ``seed`` do not change them)."""
    from ..io_safety import prepare_output_dir
    from . import write_report

    if baseline is None:
        raise ValueError("--baseline CHECKOUT is required (the tree to compare with)")
    prepare_output_dir(Path(out))
    rows = run(Path(baseline), save_dir)
    lines = ["| flight (scenario, controller, conditions, seed, duration, allocator) | bit-identical | differs in |",
             "|---|---|---|"] + [f"| {r['flight']} | {'yes' if r['identical'] else 'NO'} | {', '.join(r['differ'])} |"
                                 for r in rows]
    write_report(out, "compare_flights", {"benchmark": "compare_flights", "baseline": str(baseline), "rows": rows},
                 "\n".join(lines) + "\n")
    return 0 if all(r["identical"] for r in rows) else 1
