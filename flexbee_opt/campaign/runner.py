"""Run a campaign on Dask: the flights a results folder lacks, sent as keys to a cluster, stored as they finish.

Without a scheduler address it starts a ``distributed.LocalCluster`` of worker processes (one thread
each, one BLAS thread each); with one, it connects to that scheduler and its workers (which need
this package installed, see docs/campaigns.md). A worker that dies has its flights rerun by Dask
(``distributed.scheduler.allowed-failures`` times; a flight that keeps killing workers is stored as
an error). Each result goes to :class:`~flexbee_opt.campaign.store.ResultWriter` as it arrives
(``as_completed``), so a killed client loses only the flights in progress and those not yet
flushed, and ``resume`` flies exactly those again.
"""

from __future__ import annotations

import os
import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

from ..io_safety import write_text_atomic
from .flight import STATUS_ERROR, FlightResult, check_conditions, fly, nmpc_options, worker_provenance
from .overrides import apply_conditions_overrides, conditions_overrides, get_override
from .spec import CampaignSpec, FlightKey, SpecError, load_spec
from .store import SPEC_FILE, FolderLock, ResultWriter, StoreError, drop_failed, stored_flights

#: Flights submitted ahead of the results: at least MIN_WINDOW, else WINDOW_PER_WORKER per worker.
MIN_WINDOW, WINDOW_PER_WORKER = 256, 32
#: One BLAS/OpenMP thread per worker process: the flights are the parallelism.
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: Dask's developer logs (``distributed.admin.low-level-log-length``, 1000 by default) keep the last entries of
#: every comm's sent batches (``BatchedSend.recent_message_log``: each batch with its flights' tasks, the scheduler's
#: unpickled copies of the spec and the key), of the scheduler's transitions and of its events. A local cluster's
#: scheduler lives in the client process, so at Dask's default the client grew from 169 MB at flight 200 to
#: 178 MB at flight 1000 of a 2000-flight run (2 workers), 178.6 MB at flight 2000; more with more workers (one
#: log per worker comm). The campaign keeps this many entries (``flexbee bench campaign`` measures both bounds).
DASK_LOG_LENGTH = 100


@dataclass(frozen=True)
class RunOptions:
    workers: int | None = None  # local worker processes; None: the number of cores
    scheduler: str | None = None  # address of a running Dask scheduler instead of a local cluster
    resume: bool = False  # complete a campaign already in the folder
    retry_failed: bool = False  # with resume: fly again the flights that raised
    flush_rows: int = 20  # a part file every this many finished flights ...
    flush_seconds: float = 10.0  # ... or when the oldest unwritten one is this old [s] (checked as flights arrive)
    progress: bool = True
    window: int | None = None  # flights submitted ahead of the results; None: MIN_WINDOW or WINDOW_PER_WORKER each
    # called in the client's result loop with the number of flights this run has received (stored or buffered),
    # after each one: e.g. the benchmark samples the client's memory by flights
    on_flight_done: Callable[[int], None] | None = None


@dataclass(frozen=True)
class CampaignSummary:
    flights: int  # in the spec
    already_stored: int  # found in the folder at the start
    flown: int  # flown by this run
    raised: int  # of those, flights that raised
    retried: int  # error rows removed for --retry-failed
    workers: int  # workers the cluster had when flights were submitted (0 when nothing was flown)
    wall_time_s: float  # the whole run, cluster start included [s]


def prepare_directory(out: Path, spec: CampaignSpec, options: RunOptions) -> None:
    """Check the output folder before any flight: new, empty, or this spec's campaign when resuming."""
    out = Path(out)
    stored_spec = out / SPEC_FILE
    if options.retry_failed and not options.resume:
        raise StoreError("--retry-failed needs --resume")
    if out.exists() and not out.is_dir():
        raise StoreError(f"--out {out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not stored_spec.is_file():
            raise StoreError(f"--out {out} is not empty and holds no campaign ({SPEC_FILE}); "
                             f"choose a new or empty folder")
        if not options.resume:
            raise StoreError(f"--out {out} already holds a campaign; add --resume to complete it, "
                             f"or choose another folder")
        previous = load_spec(stored_spec)
        if previous != spec:
            changed = [name for name in spec.__dataclass_fields__ if getattr(previous, name) != getattr(spec, name)]
            raise StoreError(f"--resume: the spec differs from the one {out} was run with ({SPEC_FILE}) in "
                             f"{', '.join(changed)}; a resumed campaign flies the same spec")
    else:
        if not out.parent.is_dir():
            raise StoreError(f"--out {out}: its folder {out.parent} does not exist (it is not created)")
        out.mkdir(exist_ok=True)
        write_text_atomic(stored_spec, spec.to_toml())


def missing_flights(out: Path, spec: CampaignSpec, options: RunOptions) -> tuple[list[FlightKey], int, int]:
    """(flights to fly in submission order, how many are stored, error rows dropped for a retry)."""
    retried = drop_failed(out, spec) if options.retry_failed else 0
    stored = stored_flights(out, spec)
    return [key for key in spec.submission_order() if key not in stored], len(stored), retried


def check_runnable(spec: CampaignSpec) -> None:
    """Refuse before the first flight what no flight could fly here (unavailable conditions, a conditions
    override under ``ideal``)."""
    for conditions in spec.conditions:
        try:
            check_conditions(conditions)
        except ValueError as error:
            raise SpecError(f"key 'conditions': {error}") from None
    varied = [a.name for a in spec.sweep if any(a.values)] + [p.name for p in spec.parameters]
    of_conditions = [name for name in varied if get_override(name, "spec").of_conditions]
    if of_conditions and "ideal" in spec.conditions:
        raise SpecError(f"key(s) {', '.join(of_conditions)} vary the flight conditions' wind, which 'ideal' does "
                        f"not have (no wind, no drag): fly them under lab or outdoor, not in a spec with "
                        f"conditions = 'ideal'")
    if of_conditions:
        _check_wind_points(spec)


def _check_wind_points(spec: CampaignSpec) -> None:
    """Build each sweep point's wind once per scenario and conditions: e.g. Dryden turbulence needs a mean wind,
    which ``lab`` does not have; better said now than by every flight."""
    from ..conditions import load_conditions
    from ..conditions.wind import WindField
    from ..scenarios import load_scenario

    points = [point for point in spec.sweep_points() if any(v for _, v in conditions_overrides(point))]
    for name in spec.scenarios:
        scenario = load_scenario(name)
        for conditions in spec.conditions:
            base = load_conditions(conditions, getattr(scenario, "conditions_tables", None))
            for point in points:
                try:
                    WindField(apply_conditions_overrides(base, point).wind, scenario.control_period, 0)
                except ValueError as error:
                    swept = ", ".join(f"{k} = {v:g}" for k, v in conditions_overrides(point))
                    raise SpecError(f"key 'sweep': {swept} under conditions {conditions!r} ({scenario.name}): "
                                    f"{error}") from None


def warm_nmpc(spec: CampaignSpec) -> None:
    """Build the NMPC of each scenario once here, so its compiled library is in this machine's cache
    before any worker asks for it (workers then load it in milliseconds instead of compiling it each)."""
    if "nmpc" not in spec.controllers:
        return
    from ..params import FlexbeeParams
    from ..scenarios import load_scenario
    from ..simulation import build_controller

    for scenario in spec.scenarios:
        build_controller("nmpc", load_scenario(scenario), FlexbeeParams(), spec.allocators[0],
                         nmpc_options=nmpc_options(spec))


def dask_config():
    """The Dask configuration a campaign's client, local cluster and their workers are made under (a context
    manager): bounded developer logs (:data:`DASK_LOG_LENGTH`). Dask reads it when each comm opens, also that of a
    worker restarted mid-run, so it must span the whole run."""
    import dask

    return dask.config.set({"distributed.admin.low-level-log-length": DASK_LOG_LENGTH})


def local_cluster(workers: int | None):
    from distributed import LocalCluster

    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    if n_workers < 1:
        raise ValueError(f"--workers must be >= 1, got {n_workers}")
    return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None,
                        env=WORKER_ENV)


def run_campaign(spec: CampaignSpec, out: Path, options: RunOptions = RunOptions(), *, client=None
                 ) -> CampaignSummary:
    """Fly what ``out`` lacks of ``spec``; ``client``: an existing ``distributed.Client`` (else one is made, under
    :func:`dask_config`; make your own client and local cluster under it too, or their logs are Dask's)."""
    started = time.perf_counter()
    check_runnable(spec)
    prepare_directory(out, spec, options)
    with FolderLock(out):
        missing, stored, retried = missing_flights(out, spec, options)
        if not missing:
            return CampaignSummary(len(spec.flights()), stored, 0, 0, retried, 0, time.perf_counter() - started)
        raised, workers = _fly_missing(spec, out, options, missing, client)
    return CampaignSummary(len(spec.flights()), stored, len(missing), raised, retried, workers,
                           time.perf_counter() - started)


def _fly_missing(spec: CampaignSpec, out: Path, options: RunOptions, missing: list[FlightKey], client
                 ) -> tuple[int, int]:
    warm_nmpc(spec)
    writer = ResultWriter(out, spec, flush_rows=options.flush_rows, flush_seconds=options.flush_seconds)
    if client is not None:
        _warm_remote(client, spec)
        return _fly_all(client, spec, missing, writer, options)
    from distributed import Client

    with dask_config():
        cluster = local_cluster(options.workers) if options.scheduler is None else None
        try:
            with Client(options.scheduler if cluster is None else cluster) as own_client:
                if cluster is None:
                    _warm_remote(own_client, spec)
                return _fly_all(own_client, spec, missing, writer, options)
        finally:
            if cluster is not None:
                cluster.close()


def _fly_all(client, spec: CampaignSpec, missing: list[FlightKey], writer: ResultWriter,
             options: RunOptions) -> tuple[int, int]:
    from distributed import as_completed
    from tqdm import tqdm

    workers = len(client.scheduler_info(n_workers=-1)["workers"])
    run = uuid.uuid4().hex[:8]  # task names unique to this run, so no other client's results are reused
    flight_of: dict[str, FlightKey] = {}
    queue = iter(enumerate(missing))

    def submit_next():
        index, key = next(queue, (None, None))
        if key is None:
            return None
        future = client.submit(fly, spec, key, key=f"flexbee-flight-{run}-{index}")
        flight_of[future.key] = key
        return future

    # a bounded window of submitted flights: the client's and the scheduler's memory do not grow with the
    # campaign's size, and every worker (also those an adaptive cluster adds) still has a queue
    window = options.window if options.window is not None else max(MIN_WINDOW, WINDOW_PER_WORKER * workers)
    if window < 1:
        raise ValueError(f"the submission window must be >= 1 flight, got {window}")
    completed = as_completed([f for f in (submit_next() for _ in range(window)) if f is not None],
                             with_results=True, raise_errors=False)
    raised = received = 0
    # disable=None: the bar shows on a terminal only, so redirected logs and CI output stay clean
    with tqdm(total=len(missing), desc="flights", unit="flight", disable=None if options.progress else True) as bar:
        try:
            for future, result in completed:
                if not isinstance(result, FlightResult):  # the task itself failed, e.g. it kept killing workers
                    result = _task_failure(spec, flight_of[future.key], result)
                raised += result.status == STATUS_ERROR
                writer.add(result)
                del flight_of[future.key]
                future.release()
                following = submit_next()
                if following is not None:
                    completed.add(following)
                bar.update(1)
                received += 1
                if options.on_flight_done is not None:
                    options.on_flight_done(received)
        finally:
            writer.flush()  # an interrupted run keeps every flight that finished
    return raised, workers


def _task_failure(spec: CampaignSpec, key: FlightKey, error) -> FlightResult:
    text = f"{type(error).__name__}: {error}" if isinstance(error, BaseException) else repr(error)
    provenance = replace(worker_provenance(float("nan")), host="unknown (no worker returned a result)")
    return FlightResult(key, spec.sampled_parameters(key.seed), None, float("nan"), STATUS_ERROR,
                        f"the flight's task failed on the cluster: {text}", provenance)


def _warm_remote(client, spec: CampaignSpec) -> None:
    """On a cluster not started here: warm the NMPC cache on one worker per host, all hosts at once (a worker
    that joins later builds or loads it at its first NMPC flight; the cache's atomic rename makes that safe)."""
    if "nmpc" not in spec.controllers:
        return
    hosts: dict[str, str] = {}
    for address, info in client.scheduler_info(n_workers=-1)["workers"].items():
        hosts.setdefault(info.get("host", address), address)
    if hosts:
        client.run(warm_nmpc, spec, workers=list(hosts.values()))
