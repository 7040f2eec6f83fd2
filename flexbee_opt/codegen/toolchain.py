"""Build a generated project (host, sanitizers, Cortex-M4F) and run its harnesses from Python.

The harnesses print one line a demand, ``status iterations forces(12) alpha(4) beta(4) omega(4)
ropes(12) servo(12) limit_violation``; :func:`parse_harness_output` turns that into :class:`HarnessResults`.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Debian packages that give the Cortex-M4F tools (.ci/run installs them).
M4_PACKAGES = ("gcc-arm-none-eabi", "libnewlib-arm-none-eabi", "qemu-system-arm")
HOST_HARNESS = "build/host/flexbee_alloc_host"
ASAN_HARNESS = "build/asan/flexbee_alloc_host"
BENCH_HARNESS = "build/host/flexbee_alloc_bench"
#: The same harnesses with DAQP's own constraint scan (``make daqp-scan``): the baseline of structured_m.h.
HOST_HARNESS_DAQP_SCAN = "build/host/flexbee_alloc_host_daqp_scan"
BENCH_HARNESS_DAQP_SCAN = "build/host/flexbee_alloc_bench_daqp_scan"
SHARED_LIBRARY = "build/host/libflexbee_alloc.so"
M4_HARNESS = "build/m4/flexbee_alloc_m4.elf"
M4_SIZE_PROBE = "build/m4/size_probe.elf"
M4_EMPTY_PROBE = "build/m4/empty_probe.elf"
QEMU_TIMEOUT = 60.0
VALUES_PER_LINE = 2 + 12 + 4 + 4 + 4 + 12 + 12 + 1


class BuildError(RuntimeError):
    """A make target of the generated project failed; the message carries the compiler's output."""


@dataclass(frozen=True)
class HarnessResults:
    """Results of n demands from a harness (arrays with n rows)."""

    status: np.ndarray  # (n,) int
    iterations: np.ndarray  # (n,) int
    forces: np.ndarray  # (n, 12) nozzle-major
    alpha: np.ndarray  # (n, 4)
    beta: np.ndarray  # (n, 4)
    omega: np.ndarray  # (n, 4)
    ropes: np.ndarray  # (n, 12)
    servo: np.ndarray  # (n, 12)
    limit_violation: np.ndarray  # (n,) [N] flexbee_alloc_limit_violation() after each call

    def __len__(self) -> int:
        return len(self.status)


@dataclass(frozen=True)
class M4Size:
    """Sizes [bytes] of the Cortex-M4F builds (arm-none-eabi-size; flash = text + data, RAM = data + bss).

    ``text``..``ram``: the size probe (one flexbee_alloc call, start-up, no stdio); ``allocator_*``:
    the probe minus the empty probe (same start-up, nothing called), i.e. what the allocator adds to a
    firmware, its libm / soft-float routines included; ``harness_*``: the semihosting test harness
    (printf of floats, newlib-nano, librdimon) as run under QEMU.
    """

    text: int
    data: int
    bss: int
    flash: int
    ram: int
    allocator_flash: int
    allocator_ram: int
    harness_flash: int
    harness_ram: int
    stack_frames: dict  # function -> static stack bytes (-fstack-usage), allocator objects only
    stack_worst_path: int  # bytes on the deepest call chain from flexbee_alloc (sum of frames)


def elf_size(path) -> tuple[int, int, int]:
    """(text, data, bss) of an ELF file by arm-none-eabi-size."""
    output = subprocess.run(["arm-none-eabi-size", str(path)], capture_output=True, text=True, check=True).stdout
    text, data, bss = (int(v) for v in output.splitlines()[1].split()[:3])
    return text, data, bss


def have_m4_tools() -> bool:
    return all(shutil.which(tool) for tool in ("arm-none-eabi-gcc", "arm-none-eabi-size", "qemu-system-arm"))


def make(project_dir, *targets: str, timeout: float = 300.0) -> str:
    """Run ``make`` in the project; raise BuildError with the output when it fails."""
    result = subprocess.run(["make", "-s", *targets], cwd=project_dir, capture_output=True, text=True, timeout=timeout)
    if result.returncode != 0:
        raise BuildError(f"make {' '.join(targets)} failed in {project_dir}:\n{result.stdout}\n{result.stderr}")
    return result.stdout


def demand_lines(wrenches, previous=None) -> str:
    """Harness input: one line a demand, the 6 wrench numbers then optionally 12 previous forces."""
    w = np.atleast_2d(np.asarray(wrenches, dtype=float))
    lines = []
    for i, row in enumerate(w):
        values = list(row)
        if previous is not None and previous[i] is not None:
            values += list(np.asarray(previous[i], dtype=float).reshape(12))
        lines.append(" ".join(_number(v) for v in values))
    return "\n".join(lines) + "\n"


def _number(value: float) -> str:
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return repr(float(value))


def parse_harness_output(text: str) -> HarnessResults:
    rows = [line.split() for line in text.splitlines() if line.strip()]
    for row in rows:
        if len(row) != VALUES_PER_LINE:
            raise ValueError(f"harness line has {len(row)} values, expected {VALUES_PER_LINE}: {' '.join(row)[:200]}")
    if not rows:
        raise ValueError("harness printed no results")
    values = np.array([[float(v) for v in row[2:]] for row in rows])
    cuts = np.cumsum([12, 4, 4, 4, 12, 12])
    forces, alpha, beta, omega, ropes, servo, violation = np.split(values, cuts, axis=1)
    return HarnessResults(status=np.array([int(row[0]) for row in rows]),
                          iterations=np.array([int(row[1]) for row in rows]),
                          forces=forces, alpha=alpha, beta=beta, omega=omega, ropes=ropes, servo=servo,
                          limit_violation=violation[:, 0])


def run_harness(project_dir, wrenches, previous=None, *, harness: str = HOST_HARNESS, pinv: bool = False,
                timeout: float = 120.0) -> HarnessResults:
    """Feed the demands to a built host harness (``HOST_HARNESS`` or ``ASAN_HARNESS``) and parse its output."""
    command = [str(Path(project_dir) / harness)] + (["--pinv"] if pinv else [])
    result = subprocess.run(command, input=demand_lines(wrenches, previous), capture_output=True, text=True,
                            timeout=timeout)
    if result.returncode != 0:
        raise BuildError(f"{harness} exited with {result.returncode}:\n{result.stderr[-4000:]}")
    return parse_harness_output(result.stdout)


def run_qemu(image, machine: str = "mps2-an386", *, icount: bool = False, timeout: float = QEMU_TIMEOUT) -> str:
    """Run a bare-metal image under qemu-system-arm with semihosting (the Makefile's run targets'
    command); ``icount``: 1 ns of virtual time per guest instruction. Returns what it printed."""
    command = ["qemu-system-arm", "-M", machine, "-nographic", "-monitor", "none", "-serial", "none",
               *(["-icount", "shift=0"] if icount else []), "-semihosting-config", "enable=on,target=native",
               "-kernel", str(image)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    if result.returncode != 0:
        raise BuildError(f"qemu ({machine}) exited with {result.returncode}:\n{result.stdout[-2000:]}\n"
                         f"{result.stderr[-2000:]}")
    return result.stdout


def run_m4(project_dir, timeout: float = QEMU_TIMEOUT) -> HarnessResults:
    """Run the M4F harness (build it with ``make m4`` first) under QEMU's mps2-an386 with semihosting."""
    return parse_harness_output(run_qemu(Path(project_dir) / M4_HARNESS, timeout=timeout))


#: Instruction-counting images (``make m4-count`` / ``make m7-count``) and the QEMU machine each runs on.
COUNT_TARGETS = {"m4": ("build/m4/flexbee_alloc_count.elf", "mps2-an386"),
                 "m7": ("build/m7/flexbee_alloc_count.elf", "mps2-an500")}


@dataclass(frozen=True)
class InstructionCounts:
    """Guest instructions per call on a Cortex-M under ``qemu-system-arm -icount shift=0`` (count_m4.c).

    QEMU then advances its virtual clock 1 ns per instruction, so the SysTick counts instructions at a
    fixed ratio, ``instructions_per_tick``, measured on a loop of known length. A count, not cycles: a
    Cortex-M needs at least a cycle per instruction, so count / clock is a lower bound on the time.
    """

    core: str  # "m4" or "m7"
    instructions_per_tick: float
    status: np.ndarray  # (n,)
    iterations: np.ndarray  # (n,)
    qp: np.ndarray  # (n,) instructions of flexbee_alloc (tick resolution: instructions_per_tick)
    pinv: np.ndarray  # (n,) instructions of flexbee_alloc_pinv
    sets: tuple = ()  # the JSON lines of the seeded sets (m4/count_sets.c), as dicts, in order


def count_instructions(project_dir, core: str = "m4", timeout: float = 600.0) -> InstructionCounts:
    """Build and run the instruction counter over the project's m4/demands.c (see write_demo_demands)."""
    if core not in COUNT_TARGETS:
        raise ValueError(f"core must be one of {sorted(COUNT_TARGETS)}, got {core!r}")
    image, machine = COUNT_TARGETS[core]
    make(project_dir, f"{core}-count", timeout=timeout)
    printed = run_qemu(Path(project_dir) / image, machine, icount=True, timeout=timeout)
    printed_lines = [line for line in printed.splitlines() if line.strip()]
    sets = tuple(json.loads(line) for line in printed_lines if line.startswith("{"))
    if sets and not all(line.startswith("{") for line in printed_lines[-len(sets):]):
        raise ValueError("the instruction counter's JSON lines are not the last lines of its output")
    lines = [line.split() for line in printed.splitlines() if line.strip() and not line.startswith("{")]
    if not lines or lines[0][0] != "calibrate" or len(lines[0]) != 4 or int(lines[0][3]) <= 0:
        raise ValueError(f"instruction counter printed no calibration line: {printed[:200]!r}")
    loops, per_loop, ticks = (int(v) for v in lines[0][1:])
    per_tick = loops * per_loop / ticks
    table = np.array([[int(v) for v in line] for line in lines[1:]])
    return InstructionCounts(core=core, instructions_per_tick=per_tick, status=table[:, 0], iterations=table[:, 1],
                             qp=table[:, 2] * per_tick, pinv=table[:, 3] * per_tick, sets=sets)


def time_host(project_dir, wrenches, repeats: int = 1, timeout: float = 300.0, *,
              harness: str = BENCH_HARNESS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-call times [s] of flexbee_alloc and flexbee_alloc_pinv (built with ``make bench``, or
    ``make daqp-scan`` for ``BENCH_HARNESS_DAQP_SCAN``) and the statuses.

    ``repeats`` > 1: each call's shortest of that many timings, every one from the same solver state
    (see harness/bench_host.c): the compute time without the operating system's preemptions.
    """
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be a positive integer, got {repeats!r}")
    w = np.atleast_2d(np.asarray(wrenches, dtype=float))
    result = subprocess.run([str(Path(project_dir) / harness), str(repeats)], input=demand_lines(w),
                            capture_output=True, text=True, timeout=timeout)
    if result.returncode != 0:
        raise BuildError(f"{harness} exited with {result.returncode}:\n{result.stderr[-2000:]}")
    table = np.array([[int(v) for v in line.split()] for line in result.stdout.splitlines() if line.strip()])
    return table[:, 0] * 1e-9, table[:, 1] * 1e-9, table[:, 2]


def m4_size(project_dir) -> M4Size:
    """Sizes of ``make m4``'s size probe (arm-none-eabi-size) and stack use of the allocator's objects."""
    project = Path(project_dir)
    text, data, bss = elf_size(project / M4_SIZE_PROBE)
    empty_text, empty_data, empty_bss = elf_size(project / M4_EMPTY_PROBE)
    harness_text, harness_data, harness_bss = elf_size(project / M4_HARNESS)
    frames = {}
    for su in sorted((project / "build" / "m4").rglob("*.su")):
        if su.name in ("size_probe.su", "empty_probe.su", "startup_bare.su", "startup.su", "main_m4.su", "demands.su"):
            continue
        for line in su.read_text().splitlines():
            location, size, _kind = line.split("\t")
            frames[location.rsplit(":", 1)[-1]] = max(int(size), frames.get(location.rsplit(":", 1)[-1], 0))
    return M4Size(text=text, data=data, bss=bss, flash=text + data, ram=data + bss,
                  allocator_flash=(text + data) - (empty_text + empty_data),
                  allocator_ram=(data + bss) - (empty_data + empty_bss),
                  harness_flash=harness_text + harness_data, harness_ram=harness_data + harness_bss,
                  stack_frames=frames, stack_worst_path=worst_stack_path(project, frames))


def worst_stack_path(project: Path, frames: dict) -> int:
    """Deepest chain of static frames from flexbee_alloc through the calls in the M4 objects' disassembly.

    The call graph is read from ``arm-none-eabi-objdump -d`` of the allocator objects (direct ``bl``
    calls; no indirect calls). Library calls (libm) are not counted, and a recursive call (DAQP's
    daqp_add_constraint_keep_slack) is counted once per chain: a lower bound there, not a proof.
    """
    calls: dict[str, set[str]] = {}
    for obj in sorted((project / "build" / "m4").rglob("*.o")):
        if obj.parent == project / "build" / "m4" / "m4":  # harness, start-up, size probe
            continue
        listing = subprocess.run(["arm-none-eabi-objdump", "-dr", str(obj)], capture_output=True, text=True,
                                 check=True).stdout
        current = None
        for line in listing.splitlines():
            header = re.match(r"^[0-9a-f]+ <([^>]+)>:", line)
            if header:
                current = header.group(1)
                calls.setdefault(current, set())
                continue
            target = re.search(r"R_ARM_THM_(?:CALL|JUMP24)\s+(\S+)", line)
            if target and current is not None:
                calls[current].add(target.group(1))

    def depth(function: str, seen: frozenset) -> int:
        if function in seen:  # DAQP's daqp_add_constraint_keep_slack re-enters itself: one frame counted
            return 0
        return frames.get(function, 0) + max((depth(c, seen | {function}) for c in calls.get(function, ())), default=0)

    return depth("flexbee_alloc", frozenset())
