"""The campaign benchmark: flights per hour with 1 and 2 local workers, the client's memory over a long
campaign, and the time to resume a finished one.

- Scaling: the same campaign (``circle``, PID, pinv, ``lab``, 4 s flights) on a LocalCluster of 1 and
  then of 2 worker processes; flights per hour over the flight phase (cluster start-up timed apart).
- Memory: a long campaign of short flights (0.1 s: the per-flight overheads of Dask, the store and the
  worker dominate, the worst case for the client), the client process's resident memory sampled
  every 0.2 s; its growth from the first quarter to the end of the run, per 1000 flights.
- Resume: ``run_campaign(resume=True)`` on the finished memory campaign (no flight may be flown).

Timings are only comparable on an idle machine: the report carries the 1-minute load averages and
the core count. Run: ``flexbee bench campaign [--quick] [--out DIR]`` (JSON + markdown into DIR).
"""

from __future__ import annotations

import importlib
import json
import os
import platform
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import psutil

from ..campaign import RunOptions, parse_spec, run_campaign
from ..campaign.runner import local_cluster
from ..io_safety import prepare_output_dir, write_text_atomic

SCALING_FLIGHTS = (24, 160)  # (quick, full)
#: a campaign's kind of flight: sensors, EKF and delays of `lab`, 4 s (about 0.1 s of work with the compiled
#: kernels). 1-s `ideal` flights (0.0125 s of work) measured Dask's and the client's per-flight overhead instead:
#: 1.66x on 2 workers.
SCALING_DURATION, SCALING_CONDITIONS = 4.0, "lab"
MEMORY_FLIGHTS = (200, 2000)  # (quick, full), 0.1 s each
SAMPLE_PERIOD_S = 0.2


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
    rss_first_quarter_mb: float  # median RSS over the first quarter of the run [MB]
    rss_last_quarter_mb: float  # median RSS over the last quarter [MB]
    rss_peak_mb: float
    growth_mb_per_1000_flights: float  # (last quarter - first quarter) per 1000 flights in between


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


def _timed_campaign(spec, out: Path, workers: int, sampler: _RssSampler | None = None):
    from distributed import Client

    started = time.perf_counter()
    cluster = local_cluster(workers)
    try:
        with Client(cluster) as client:
            client.wait_for_workers(workers)
            # the workers' imports (casadi, the package) count as start-up, not as flight time
            client.run(importlib.import_module, "flexbee_opt.campaign.flight")
            ready = time.perf_counter()
            if sampler is not None:
                sampler.start()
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


def memory(flights: int, folder: Path) -> tuple[MemoryRun, ResumeRun]:
    import numpy as np

    spec = _spec(flights, 0.1)
    out = folder / "memory"
    sampler = _RssSampler()
    _, phase = _timed_campaign(spec, out, 2, sampler)
    samples = np.array(sampler.stop())
    t, rss = samples[:, 0] - samples[0, 0], samples[:, 1]
    quarter = max(1, len(t) // 4)
    first, last = float(np.median(rss[:quarter])), float(np.median(rss[-quarter:]))
    # flights between the middles of the first and last quarters, at the run's mean rate
    span = (t[-quarter // 2 - 1] - t[quarter // 2]) if len(t) > 2 else phase
    between = max(flights * span / phase, 1.0)
    run = MemoryRun(flights, 2, phase, float(rss[0]), first, last, float(rss.max()), (last - first) / between * 1000)
    started = time.perf_counter()
    summary = run_campaign(spec, out, RunOptions(resume=True, progress=False))
    return run, ResumeRun(flights, time.perf_counter() - started, summary.flown)


def markdown(scaling_runs: list[ScalingRun], memory_run: MemoryRun, resume: ResumeRun, machine: dict) -> str:
    lines = [f"Machine: {machine['cores']} cores, 1-minute load average {machine['load_before']:.2f} before and "
             f"{machine['load_after']:.2f} after (other processes share the cores: rates are lower bounds).", "",
             f"| workers | flights ({SCALING_DURATION:g} s under {SCALING_CONDITIONS}) | cluster start [s] | flight phase [s] | flights/hour | speed-up |",
             "|---|---|---|---|---|---|"]
    base = scaling_runs[0].flights_per_hour
    for r in scaling_runs:
        lines.append(f"| {r.workers} | {r.flights} | {r.cluster_start_s:.1f} | {r.flight_phase_s:.1f} | "
                     f"{r.flights_per_hour:.0f} | {r.flights_per_hour / base:.2f}x |")
    m = memory_run
    lines += ["", "| client memory, 2 workers | value |", "|---|---|",
              f"| flights (0.1 s each) | {m.flights} |", f"| flight phase | {m.flight_phase_s:.1f} s |",
              f"| RSS at submission | {m.rss_start_mb:.0f} MB |",
              f"| RSS median, first / last quarter | {m.rss_first_quarter_mb:.0f} / {m.rss_last_quarter_mb:.0f} MB |",
              f"| RSS peak | {m.rss_peak_mb:.0f} MB |",
              f"| growth | {m.growth_mb_per_1000_flights:+.1f} MB per 1000 flights |",
              "", f"Resume of the finished {resume.flights}-flight campaign: {resume.seconds:.2f} s, "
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
        memory_run, resume = memory(MEMORY_FLIGHTS[not quick], Path(scratch))
    machine = {"cores": os.cpu_count(), "python": platform.python_version(), "load_before": load_before,
               "load_after": os.getloadavg()[0]}
    report = {"benchmark": "campaign", "quick": quick, "machine": machine,
              "wall_time_s": time.perf_counter() - started, "scaling": [asdict(r) for r in scaling_runs],
              "speed_up_2_workers": scaling_runs[1].flights_per_hour / scaling_runs[0].flights_per_hour,
              "memory": asdict(memory_run), "resume": asdict(resume)}
    table = markdown(scaling_runs, memory_run, resume, machine)
    write_text_atomic(out / "campaign.json", json.dumps(report, indent=2) + "\n")
    write_text_atomic(out / "campaign.md", table)
    print(json.dumps(report, indent=2))
    print(table)
    return 0 if resume.flown == 0 else 1
