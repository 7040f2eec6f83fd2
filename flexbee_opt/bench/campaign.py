"""The campaign benchmark: flights per hour with 1 and 2 local workers, the client's memory over a long
campaign, and the time to resume a finished one.

- Scaling: the same campaign (``circle``, PID, pinv, ``lab``, 4 s flights) on a LocalCluster of 1 and
  then of 2 worker processes; flights per hour over the flight phase (cluster start-up timed apart).
- Memory: a long campaign of short flights (0.1 s: the per-flight overheads of Dask, the store and the
  worker dominate, the worst case for the client), each in a fresh interpreter, twice side by side: under
  Dask's default developer logs and under the campaign's bound (``runner.dask_config``: the local
  scheduler lives in the client process and its logs hold the last batches of tasks sent to each worker).
  The client's resident memory is sampled after every flight; the trend is the least-squares slope after
  the warm-up (the first quarter of the flights, while bounded buffers fill), with the old first-to-last-quarter
  growth beside it, and the Python objects (``gc.get_objects()`` by type) that grew most in number between the
  end of the warm-up and the end name what grows (they named the cause: copies of the flights' tasks). Not
  tracemalloc: its snapshots twice stalled a 2000-flight run under load (workers idle, the client waiting).
- Resume: ``run_campaign(resume=True)`` on the finished memory campaign (no flight may be flown).

Timings are only comparable on an idle machine: the report carries the 1-minute load averages and
the core count. Run: ``flexbee bench campaign [--quick] [--out DIR]`` (JSON + markdown into DIR).
"""

from __future__ import annotations

import collections
import contextlib
import gc
import importlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import psutil

from ..campaign import RunOptions, parse_spec, run_campaign
from ..campaign.runner import dask_config, local_cluster
from ..io_safety import prepare_output_dir, write_text_atomic

SCALING_FLIGHTS = (24, 160)  # (quick, full)
#: a campaign's kind of flight: sensors, EKF and delays of `lab`, 4 s (about 0.1 s of work with the compiled
#: kernels). 1-s `ideal` flights (0.0125 s of work) measured Dask's and the client's per-flight overhead instead:
#: 1.66x on 2 workers.
SCALING_DURATION, SCALING_CONDITIONS = 4.0, "lab"
MEMORY_FLIGHTS = (200, 2000)  # (quick, full), 0.1 s each
SAMPLE_PERIOD_S = 0.2
WARMUP_FRACTION = 0.25  # the first quarter of the flights: bounded buffers filling, not a trend
TOP_GROWING_TYPES = 5
RSS_POINTS = 9  # RSS by flights in the report: 0, 1/8, ..., all
#: the two memory runs side by side: Dask's own default developer logs, and the campaign's bound
MEMORY_SETUPS = ("dask-default-logs", "campaign")


@dataclass(frozen=True)
class ScalingRun:
    workers: int
    flights: int
    cluster_start_s: float
    flight_phase_s: float  # submitting, flying and storing every flight [s]
    flights_per_hour: float
    load_1min_after: float


@dataclass(frozen=True)
class MemoryRun:
    flights: int
    workers: int
    flight_phase_s: float
    rss_start_mb: float  # client RSS when the flights were submitted [MB]
    rss_first_quarter_mb: float  # median RSS over the first quarter of the flights [MB]
    rss_last_quarter_mb: float  # median RSS over the last quarter [MB]
    rss_peak_mb: float
    growth_mb_per_1000_flights: float  # (last quarter - first quarter) per 1000 flights in between
    setup: str  # one of MEMORY_SETUPS
    dask_log_length: int  # distributed.admin.low-level-log-length the run had
    warmup_flights: int
    rss_by_flights: list  # [[flights done, RSS MB], ...] at RSS_POINTS points
    rss_end_mb: float
    slope_after_warmup_mb_per_1000_flights: float  # least squares over every flight after the warm-up
    objects_after_warmup: int  # live Python objects (gc) at the end less at the warm-up's end
    top_growing_types: list  # [[type name, more objects at the end than at the warm-up's end], ...], most first


@dataclass(frozen=True)
class ResumeRun:
    flights: int
    seconds: float
    flown: int  # must be 0


def _spec(flights: int, duration: float, conditions: str = "ideal"):
    return parse_spec({"scenarios": ["circle"], "controllers": ["pid"], "allocators": ["pinv"],
                       "conditions": [conditions], "seeds": flights, "duration": duration}, base_dir=Path("."))


class _RssSampler(threading.Thread):
    """Samples this process's resident memory (MB) every SAMPLE_PERIOD_S until stopped."""

    def __init__(self):
        super().__init__(daemon=True)
        self.samples: list[tuple[float, float]] = []
        self._stop_event = threading.Event()
        self._process = psutil.Process()

    def run(self) -> None:
        while not self._stop_event.is_set():
            self.samples.append((time.perf_counter(), self._process.memory_info().rss / 1e6))
            self._stop_event.wait(SAMPLE_PERIOD_S)

    def stop(self) -> list[tuple[float, float]]:
        self._stop_event.set()
        self.join()
        return self.samples


def _timed_campaign(spec, out: Path, workers: int):
    from distributed import Client

    started = time.perf_counter()
    with dask_config():  # the campaign's own Dask configuration, as `flexbee campaign run` has it
        cluster = local_cluster(workers)
        try:
            with Client(cluster) as client:
                client.wait_for_workers(workers)
                # the workers' imports (casadi, the package) count as start-up, not as flight time
                client.run(importlib.import_module, "flexbee_opt.campaign.flight")
                ready = time.perf_counter()
                summary = run_campaign(spec, out, RunOptions(workers=workers, progress=False), client=client)
                done = time.perf_counter()
        finally:
            cluster.close()
    if summary.flown != len(spec.flights()):
        raise RuntimeError(f"{summary.flown} of {len(spec.flights())} flights flown")
    return ready - started, done - ready


def scaling(flights: int, folder: Path) -> list[ScalingRun]:
    runs = []
    for workers in (1, 2):
        start, phase = _timed_campaign(_spec(flights, SCALING_DURATION, SCALING_CONDITIONS),
                                       folder / f"scaling-{workers}", workers)
        runs.append(ScalingRun(workers, flights, start, phase, flights / phase * 3600, os.getloadavg()[0]))
    return runs


class _FlightMemoryProbe:
    """``RunOptions.on_flight_done``: the client's RSS after every flight, and the live Python objects by type at
    the end of the warm-up and at the last flight."""

    def __init__(self, flights: int, warmup: int):
        self.flights, self.warmup = flights, warmup
        self._process = psutil.Process()
        self.samples: list[tuple[int, float]] = []
        self.objects: dict[str, collections.Counter] = {}

    def rss_mb(self) -> float:
        return self._process.memory_info().rss / 1e6

    def __call__(self, done: int) -> None:
        for name, at in (("warmup", self.warmup), ("end", self.flights)):
            if done == at:
                gc.collect()
                self.objects[name] = collections.Counter(type(o).__name__ for o in gc.get_objects())
        self.samples.append((done, self.rss_mb()))

    def growth(self) -> tuple[int, list]:
        grown = self.objects["end"] - self.objects["warmup"]  # Counter subtraction keeps the positive counts
        total = sum(self.objects["end"].values()) - sum(self.objects["warmup"].values())
        return total, [[name, count] for name, count in grown.most_common(TOP_GROWING_TYPES)]


def memory_run(flights: int, folder: Path, setup: str) -> MemoryRun:
    """One memory campaign in this process (see :func:`memory`, which gives it a fresh interpreter)."""
    import dask
    import numpy as np
    from distributed import Client

    if setup not in MEMORY_SETUPS:
        raise ValueError(f"setup must be one of {MEMORY_SETUPS}, got {setup!r}")
    spec, workers, warmup = _spec(flights, 0.1), 2, max(1, int(flights * WARMUP_FRACTION))
    probe = _FlightMemoryProbe(flights, warmup)
    with dask_config() if setup == "campaign" else contextlib.nullcontext():
        log_length = dask.config.get("distributed.admin.low-level-log-length")
        cluster = local_cluster(workers)
        try:
            with Client(cluster) as client:
                client.wait_for_workers(workers)
                client.run(importlib.import_module, "flexbee_opt.campaign.flight")
                sampler = _RssSampler()  # for the peak, between flights too
                sampler.start()
                probe.samples.append((0, probe.rss_mb()))
                started = time.perf_counter()
                summary = run_campaign(spec, folder / "memory", RunOptions(workers=workers, progress=False,
                                                                           on_flight_done=probe), client=client)
                phase = time.perf_counter() - started
                peak = max(rss for _, rss in sampler.stop())
        finally:
            cluster.close()
    if summary.flown != flights:
        raise RuntimeError(f"{summary.flown} of {flights} flights flown")
    done, rss = np.array(probe.samples).T
    first, last = done <= flights * 0.25, done >= flights * 0.75
    between = max(float(done[last].mean() - done[first].mean()), 1.0)
    after = done >= warmup
    slope = float(np.polyfit(done[after], rss[after], 1)[0]) * 1000 if after.sum() > 1 else float("nan")
    points = np.linspace(0, flights, RSS_POINTS).round().astype(int)
    return MemoryRun(
        flights, workers, phase, float(rss[0]), float(np.median(rss[first])), float(np.median(rss[last])),
        max(peak, float(rss.max())),
        (float(np.median(rss[last])) - float(np.median(rss[first]))) / between * 1000,
        setup, int(log_length), warmup, [[int(n), round(float(rss[done == n][-1]), 1)] for n in points],
        float(rss[-1]), slope, *probe.growth())


def _memory_child() -> None:
    """Entry point of the fresh interpreter: argv = flights, folder, setup, JSON file to write."""
    flights, folder, setup, result = int(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], Path(sys.argv[4])
    write_text_atomic(result, json.dumps(asdict(memory_run(flights, folder, setup))))


def memory(flights: int, folder: Path) -> tuple[list[MemoryRun], ResumeRun]:
    """The memory campaign under each of MEMORY_SETUPS, each in a fresh interpreter (the allocator's state of a
    previous run must not flatter the next), then the resume of the last one's finished campaign."""
    runs = []
    for setup in MEMORY_SETUPS:
        run_folder = folder / f"memory-{setup}"
        run_folder.mkdir()
        result = run_folder / "_memory.json"
        subprocess.run([sys.executable, "-c", "from flexbee_opt.bench.campaign import _memory_child; "
                        "_memory_child()", str(flights), str(run_folder), setup, str(result)], check=True)
        runs.append(MemoryRun(**json.loads(result.read_text())))
    started = time.perf_counter()
    summary = run_campaign(_spec(flights, 0.1), run_folder / "memory", RunOptions(resume=True, progress=False))
    return runs, ResumeRun(flights, time.perf_counter() - started, summary.flown)


def markdown(scaling_runs: list[ScalingRun], memory_runs: list[MemoryRun], resume: ResumeRun, machine: dict) -> str:
    lines = [f"Machine: {machine['cores']} cores, 1-minute load average {machine['load_before']:.2f} before and "
             f"{machine['load_after']:.2f} after (other processes share the cores: rates are lower bounds).", "",
             f"| workers | flights ({SCALING_DURATION:g} s under {SCALING_CONDITIONS}) | cluster start [s] | flight phase [s] | flights/hour | speed-up |",
             "|---|---|---|---|---|---|"]
    base = scaling_runs[0].flights_per_hour
    for r in scaling_runs:
        lines.append(f"| {r.workers} | {r.flights} | {r.cluster_start_s:.1f} | {r.flight_phase_s:.1f} | "
                     f"{r.flights_per_hour:.0f} | {r.flights_per_hour / base:.2f}x |")
    m = memory_runs
    lines += ["", f"Client memory over {m[0].flights} flights of 0.1 s on {m[0].workers} workers, each run in a fresh "
              f"interpreter (warm-up: the first {m[0].warmup_flights} flights):",
              "", "| client memory | " + " | ".join(f"{r.setup} (log length {r.dask_log_length})" for r in m) + " |",
              "|---|" + "---|" * len(m)]

    def row(label, values):
        lines.append(f"| {label} | " + " | ".join(values) + " |")

    row("flight phase", [f"{r.flight_phase_s:.1f} s" for r in m])
    row("RSS by flights done [MB]", [", ".join(f"{n}: {v:.0f}" for n, v in r.rss_by_flights) for r in m])
    row("RSS at submission / end / peak", [f"{r.rss_start_mb:.0f} / {r.rss_end_mb:.0f} / {r.rss_peak_mb:.0f} MB"
                                           for r in m])
    row("RSS median, first / last quarter", [f"{r.rss_first_quarter_mb:.0f} / {r.rss_last_quarter_mb:.0f} MB"
                                             for r in m])
    row("growth, first to last quarter", [f"{r.growth_mb_per_1000_flights:+.1f} MB per 1000 flights" for r in m])
    row("**slope after the warm-up**", [f"**{r.slope_after_warmup_mb_per_1000_flights:+.2f} MB per 1000 flights**"
                                        for r in m])
    row("Python objects, end less warm-up", [f"{r.objects_after_warmup:+d}" for r in m])
    row("types that grew most after the warm-up", [", ".join(f"{name} {count:+d}" for name, count in
                                                             r.top_growing_types) or "none" for r in m])
    lines += ["", f"Resume of the finished {resume.flights}-flight campaign: {resume.seconds:.2f} s, "
                  f"{resume.flown} flights flown."]
    return "\n".join(lines) + "\n"


def main(quick: bool = False, out: Path = Path("benchmarks/results"), seed: int = 0) -> int:
    """Run, print JSON and the table, write ``campaign.json`` and ``campaign.md`` into ``out``.
    ``seed`` is unused (the flights are deterministic); it is accepted for the common bench options."""
    out = prepare_output_dir(Path(out))  # before the minutes of flights
    load_before = os.getloadavg()[0]
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="flexbee-bench-campaign-") as scratch:
        scaling_runs = scaling(SCALING_FLIGHTS[not quick], Path(scratch))
        memory_runs, resume = memory(MEMORY_FLIGHTS[not quick], Path(scratch))
    machine = {"cores": os.cpu_count(), "python": platform.python_version(), "load_before": load_before,
               "load_after": os.getloadavg()[0]}
    report = {"benchmark": "campaign", "quick": quick, "machine": machine,
              "wall_time_s": time.perf_counter() - started, "scaling": [asdict(r) for r in scaling_runs],
              "speed_up_2_workers": scaling_runs[1].flights_per_hour / scaling_runs[0].flights_per_hour,
              "memory": asdict(memory_runs[-1]), "memory_side_by_side": [asdict(r) for r in memory_runs],
              "resume": asdict(resume)}
    table = markdown(scaling_runs, memory_runs, resume, machine)
    write_text_atomic(out / "campaign.json", json.dumps(report, indent=2) + "\n")
    write_text_atomic(out / "campaign.md", table)
    print(json.dumps(report, indent=2))
    print(table)
    return 0 if resume.flown == 0 else 1
