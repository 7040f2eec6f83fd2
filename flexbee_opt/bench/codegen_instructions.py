"""Host instructions per ``flexbee_alloc`` call (valgrind callgrind), by function, at the median call.

    flexbee bench codegen-instructions [--out DIR] [--baseline CHECKOUT]   (~1 min, 2 with a baseline;
                                                                            python benchmarks/bench_codegen_instructions.py)

Wall-clock time on this shared machine varies by half from minute to minute; callgrind's instruction
count (Ir) is load-independent and deterministic. Per build (default profile 16/5: the float32 levels
build of issue 15 and the weighted double build, its reference), the project is generated, its host
library built as ``make`` builds it (-O2, -funroll-loops on the solver core) plus ``-g``, and a small
driver (``CALLGRIND_DRIVER``) calls ``flexbee_alloc`` on the instruction counters' seeded sets
(``m4/count_sets.c``: ``box`` and ``walk``, 300 calls each, each set from ``flexbee_alloc_reset()``,
previous = NULL: the demands of ``make run-m4-count``). Collection is on only inside each call and a
profile is dumped after it, so every call has its own count and its own split by function (exclusive
Ir). Reported per set: median / p99 / max / mean instructions a call (median = the 151st smallest, as
count_m4.c), and the functions of the median call and of the whole set, largest first.
``--baseline CHECKOUT``: the same builds also from another checkout's generator (its own process, its
PYTHONPATH), profiled by this script: before / after side by side, e.g. against a worktree of main.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

from . import write_report
from .callgrind import valgrind_available
from ..codegen.generator import COUNT_CALLS
from ..codegen import toolchain as tc

#: The builds compared: name -> the ``flexbee codegen allocator`` options (default profile 16/5).
BUILDS = {
    "levels float32": ("--float32", "--priorities", "levels"),
    "weighted double": ("--priorities", "weighted"),
}
SETS = ("box", "walk")
TOP_FUNCTIONS = 12

#: Calls flexbee_alloc on count_sets.c's demands with callgrind collecting only inside each call.
CALLGRIND_DRIVER = r"""
#include "flexbee_alloc.h"
#include "count_sets.h"
#include <stddef.h>
#include <valgrind/callgrind.h>

int main(void) {
    int set, d;
    for (set = 0; set < FLEXBEE_COUNT_SETS; set++) {
        flexbee_alloc_reset();
        for (d = 0; d < FLEXBEE_COUNT_CALLS; d++) {
            flexbee_real forces[12], alpha[4], beta[4], omega[4], ropes[12];
            CALLGRIND_TOGGLE_COLLECT;
            (void)flexbee_alloc(flexbee_count_wrenches[set][d], NULL, forces, alpha, beta, omega, ropes);
            CALLGRIND_TOGGLE_COLLECT;
            CALLGRIND_DUMP_STATS;
        }
    }
    return 0;
}
"""


def exclusive_by_function(dump_text: str) -> Counter:
    """Exclusive Ir per function of one callgrind dump (the cost lines under ``fn=``, not a ``calls=``'s)."""
    names: dict[str, str] = {}
    costs: Counter = Counter()
    function = None
    after_calls = False
    for line in dump_text.splitlines():
        if line.startswith("fn="):
            match = re.match(r"fn=\((\d+)\)(?: (.*))?", line)
            if match:
                if match.group(2):
                    names[match.group(1)] = match.group(2)
                function = names[match.group(1)]
            else:
                function = line[3:]
            after_calls = False
        elif line.startswith("calls="):
            after_calls = True
        elif line and (line[0].isdigit() or line[0] in "+-*") and function is not None:
            if after_calls:  # the inclusive cost of that call: not this function's own
                after_calls = False
                continue
            fields = line.split()
            if len(fields) >= 2:
                costs[function] += int(fields[1])
    return costs


def build_driver(project: Path) -> Path:
    """The host library (``make``, with -g) and the driver linked against it."""
    tc.make(project, "build/host/libflexbee_alloc.a", "CFLAGS=-std=c99 -Wall -Wextra -Werror -O2 -g")
    source = project / "build" / "callgrind_driver.c"
    source.write_text(CALLGRIND_DRIVER)
    driver = project / "build" / "callgrind_driver"
    defines = ["-DDAQP_SINGLE_PRECISION"] if "-DDAQP_SINGLE_PRECISION" in (project / "Makefile").read_text() else []
    subprocess.run(["cc", "-std=c99", "-O2", "-g", "-I.", "-Idaqp", "-Im4", *defines, str(source), "m4/count_sets.c",
                    "build/host/libflexbee_alloc.a", "-lm", "-o", str(driver)], cwd=project, check=True)
    return driver


def profile_calls(project: Path) -> list[Counter]:
    """One Counter of exclusive Ir by function per call, sets in order (box, then walk)."""
    driver = build_driver(project)
    dumps = project / "build" / "callgrind"
    shutil.rmtree(dumps, ignore_errors=True)
    dumps.mkdir()
    subprocess.run(["valgrind", "--tool=callgrind", "--dump-instr=no", "--compress-strings=no", "--compress-pos=no",
                    "--collect-atstart=no",
                    f"--callgrind-out-file={dumps}/callgrind.out", str(driver)], cwd=project, check=True,
                   capture_output=True, timeout=1800)
    files = sorted(dumps.glob("callgrind.out.*"), key=lambda p: int(p.name.rsplit(".", 1)[-1]))
    calls = [exclusive_by_function(p.read_text()) for p in files]
    expected = len(SETS) * COUNT_CALLS
    if len(calls) != expected:
        raise RuntimeError(f"callgrind wrote {len(calls)} per-call dumps, expected {expected}")
    return calls


def summarise(calls: list[Counter]) -> dict:
    if not calls:
        raise ValueError("calls: no profiled call to summarise")
    totals = np.array([sum(c.values()) for c in calls])
    order = np.argsort(totals, kind="stable")
    median_call = int(order[len(totals) // 2])
    whole = sum(calls, Counter())
    return {"calls": len(calls), "median": int(np.sort(totals)[len(totals) // 2]),
            "p99": int(np.sort(totals)[(99 * len(totals) + 99) // 100 - 1]), "max": int(totals.max()),
            "mean": float(totals.mean()), "median_call_index": median_call,
            "median_call_functions": dict(calls[median_call].most_common(TOP_FUNCTIONS)),
            "set_functions_per_call": {k: v / len(calls) for k, v in whole.most_common(TOP_FUNCTIONS)}}


def measure_build(options: tuple, workdir: Path, checkout: Path | None = None) -> dict:
    """Generate the build (with this tree's generator, or ``checkout``'s in a process of its own) and
    profile it: per set the summary of :func:`summarise`."""
    project = workdir / ("baseline" if checkout else "tree") / re.sub(r"\W+", "_", " ".join(options))
    project.parent.mkdir(parents=True, exist_ok=True)
    if checkout is None:
        generate_codegen(options, project)
    else:
        subprocess.run([sys.executable, "-m", "flexbee_opt", "codegen", "allocator", *options, "--out", str(project)],
                       env={**os.environ, "PYTHONPATH": str(checkout)}, cwd=checkout,  # (-m puts cwd first)
                       check=True, capture_output=True)
    calls = profile_calls(project)
    n = len(calls) // len(SETS)
    return {name: summarise(calls[i * n:(i + 1) * n]) for i, name in enumerate(SETS)}


def generate_codegen(options: tuple, project: Path) -> None:
    """``flexbee codegen allocator OPTIONS --out project`` in this process (this tree's generator)."""
    from ..cli import main as cli_main

    with contextlib.redirect_stdout(io.StringIO()):
        status = cli_main(["codegen", "allocator", *options, "--out", str(project)])
    if status:
        raise RuntimeError(f"flexbee codegen allocator {' '.join(options)} exited with {status}")


def markdown_table(report: dict) -> str:
    lines = ["| build | set | median | p99 | max | mean |", "|---|---|---|---|---|---|"]
    for build, sets in report["builds"].items():
        for name, s in sets.items():
            lines.append(f"| {build} | {name} | {s['median']:,} | {s['p99']:,} | {s['max']:,} | {s['mean']:,.0f} |"
                         .replace(",", " "))
    for build, sets in report["builds"].items():
        box = sets["box"]
        lines += ["", f"{build}, box: the median call (index {box['median_call_index']}) by function, exclusive Ir "
                      "(and the set's mean a call)", "", "| function | median call | share | set mean a call |",
                  "|---|---|---|---|"]
        for function, ir in box["median_call_functions"].items():
            mean = box["set_functions_per_call"].get(function)
            lines.append(f"| {function} | {ir} | {ir / box['median']:.1%} | {'' if mean is None else f'{mean:.0f}'} |")
    return "\n".join(lines) + "\n"


def main(quick: bool = False, out=Path("benchmarks/results"), seed: int = 0, baseline: Path | None = None) -> int:
    del quick, seed  # the counters' sets are fixed (count_seed 0); a run takes ~1-2 min either way
    why = valgrind_available()
    if why:
        raise RuntimeError(f"callgrind is needed: {why}")
    if baseline is not None and not (Path(baseline) / "flexbee_opt" / "codegen").is_dir():
        raise ValueError(f"baseline: {baseline} is not a checkout of the package (no flexbee_opt/codegen)")
    builds = {}
    with tempfile.TemporaryDirectory(prefix="flexbee_callgrind_") as tmp:
        for name, options in BUILDS.items():
            builds[name] = measure_build(options, Path(tmp))
            if baseline is not None:
                builds[f"{name} (baseline)"] = measure_build(options, Path(tmp), Path(baseline).resolve())
    report = {"tool": "valgrind --tool=callgrind --dump-instr=no, Ir inside flexbee_alloc per call",
              "sets": "m4/count_sets.c (box, walk; 300 calls each; count_seed 0)",
              "baseline": None if baseline is None else str(baseline), "builds": builds}
    write_report(out, "codegen_instructions", report, markdown_table(report))
    return 0
