"""A campaign's results: a folder of flat Parquet files, one row per flight, appended as flights finish.

Layout of DIR: ``part-NNNNNN.parquet`` files (each a batch of rows carrying every column, key columns
first) and, for everything else, names starting with ``_`` or ``.`` (``_spec.toml``, ``_report/``,
``_run.lock``, temporary ``.*.part`` files), which ``pyarrow.dataset.dataset(DIR)`` skips: it reads the results
and nothing else. Every file is written under a temporary name and renamed into place, so a
client killed at any instant leaves whole files only; the rows it had not flushed are the flights
that ``--resume`` flies again.

Columns (:func:`results_schema`): ``scenario, controller, allocator, conditions, seed``; the sweep
values and the sampled parameters (float, the override's unit); every field of metrics.json
(:class:`~flexbee_opt.metrics.FlightMetrics`) under its own name (a nested record such as
``solve_time_ms`` as a struct column, a list such as ``mode_switches`` as JSON text; its
scenario/controller/allocator are the key columns); ``flight_wall_time_s``, ``status``, ``error``;
provenance (``package_version, git_commit, casadi_version, daqp_version, host, load_1min``).
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import re
import time
import types
import typing
from pathlib import Path

import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from ..io_safety import write_bytes_atomic
from ..metrics import FlightMetrics
from .flight import STATUS_ERROR, FlightResult, Provenance
from .spec import CampaignSpec, FlightKey

KEY_COLUMNS = ("scenario", "controller", "allocator", "conditions", "seed")
SPEC_FILE = "_spec.toml"
LOCK_FILE = "_run.lock"
PART_PATTERN = re.compile(r"^part-(\d{6})\.parquet$")
#: Columns that differ between two runs of the same flight (wall-clock measurements and the machine's state).
TIMING_COLUMNS = ("flight_wall_time_s", "wall_time_s", "wall_time_per_simulated_s", "solve_time_ms", "load_1min",
                  "host")


class StoreError(ValueError):
    """A results folder that cannot be used as asked (the message says why)."""


# --------------------------------------------------------------------------------------------------- files
def write_parquet_atomic(path: Path, table: pa.Table) -> None:
    """A Parquet file written in memory, then under a hidden temporary name, then renamed into place
    (:func:`flexbee_opt.io_safety.write_bytes_atomic`): a reader never sees half a part file."""
    buffer = pa.BufferOutputStream()
    pq.write_table(table, buffer)
    write_bytes_atomic(path, buffer.getvalue().to_pybytes())


class FolderLock:
    """Held by the one run that writes a results folder: a second run on the same folder is refused.

    An advisory ``flock`` on DIR/_run.lock: the system releases it when the holder exits, even when
    killed, so a resume after a crash never finds a stale lock."""

    def __init__(self, directory: Path):
        self.path = Path(directory) / LOCK_FILE
        self._handle = None

    def __enter__(self) -> FolderLock:
        handle = open(self.path, "a+")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            handle.close()
            raise StoreError(f"{self.path.parent} is being written by another run ({holder}); "
                             f"wait for it or stop it before resuming") from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()} on {os.uname().nodename}\n")
        handle.flush()
        self._handle = handle
        return self

    def __exit__(self, *exc) -> None:
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None


def part_files(directory: Path) -> list[Path]:
    return sorted(p for p in Path(directory).iterdir() if PART_PATTERN.match(p.name))


# --------------------------------------------------------------------------------------------------- schema
def _arrow_type(hint) -> pa.DataType:
    """The Arrow type of a metrics field from its annotation; anything not a plain scalar is JSON text."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and len(args) == 1:  # X | None: nullable X
        hint = args[0]
    if dataclasses.is_dataclass(hint):
        hints = typing.get_type_hints(hint)
        return pa.struct([pa.field(f.name, _arrow_type(hints[f.name])) for f in dataclasses.fields(hint)])
    return {float: pa.float64(), int: pa.int64(), str: pa.string(), bool: pa.bool_()}.get(hint, pa.string())


def metric_fields() -> list[pa.Field]:
    """metrics.json's fields as columns, in their order (the key columns carry scenario/controller/allocator)."""
    hints = typing.get_type_hints(FlightMetrics)
    return [pa.field(f.name, _arrow_type(hints[f.name])) for f in dataclasses.fields(FlightMetrics)
            if f.name not in KEY_COLUMNS]


def results_schema(spec: CampaignSpec) -> pa.Schema:
    keys = [pa.field("scenario", pa.string()), pa.field("controller", pa.string()),
            pa.field("allocator", pa.string()), pa.field("conditions", pa.string()), pa.field("seed", pa.int64())]
    varied = [pa.field(axis.name, pa.float64()) for axis in spec.sweep]
    varied += [pa.field(p.name, pa.float64()) for p in spec.parameters]
    outcome = [pa.field("flight_wall_time_s", pa.float64()), pa.field("status", pa.string()),
               pa.field("error", pa.string())]
    hints = typing.get_type_hints(Provenance)
    provenance = [pa.field(f.name, _arrow_type(hints[f.name])) for f in dataclasses.fields(Provenance)]
    return pa.schema(keys + varied + metric_fields() + outcome + provenance)


def result_row(result: FlightResult, schema: pa.Schema) -> dict:
    """One result as {column: value} for ``pa.Table.from_pylist`` (the write boundary, nowhere else)."""
    key = result.key
    row: dict = {"scenario": key.scenario, "controller": key.controller, "allocator": key.allocator,
                 "conditions": key.conditions, "seed": key.seed, **dict(key.sweep), **dict(result.parameters),
                 "flight_wall_time_s": result.flight_wall_time_s, "status": result.status, "error": result.error,
                 **dataclasses.asdict(result.provenance)}
    if result.metrics is not None:
        for name, value in result.metrics.to_dict().items():
            if name in KEY_COLUMNS or name not in schema.names:
                continue
            row[name] = json.dumps(value) if pa.types.is_string(schema.field(name).type) and not isinstance(
                value, str) and value is not None else value
    return row


# --------------------------------------------------------------------------------------------------- writing
class ResultWriter:
    """Buffers finished flights and writes them as a new part file every ``flush_rows`` rows or ``flush_seconds``.

    One writer per folder, used from one thread (the client's result loop; :class:`FolderLock` keeps
    other runs out)."""

    def __init__(self, directory: Path, spec: CampaignSpec, *, flush_rows: int = 20, flush_seconds: float = 10.0):
        if flush_rows < 1 or not flush_seconds > 0:
            raise ValueError(f"flush_rows must be >= 1 and flush_seconds > 0, got {flush_rows}, {flush_seconds}")
        self.directory = Path(directory)
        self.schema = results_schema(spec)
        self.flush_rows, self.flush_seconds = flush_rows, flush_seconds
        self._rows: list[dict] = []
        self._last_flush = time.monotonic()
        existing = [int(PART_PATTERN.match(p.name).group(1)) for p in part_files(self.directory)]
        self._next_part = max(existing, default=-1) + 1
        self.rows_written = 0

    def add(self, result: FlightResult) -> None:
        self._rows.append(result_row(result, self.schema))
        if len(self._rows) >= self.flush_rows or time.monotonic() - self._last_flush >= self.flush_seconds:
            self.flush()

    def flush(self) -> None:
        self._last_flush = time.monotonic()
        if not self._rows:
            return
        table = pa.Table.from_pylist(self._rows, schema=self.schema)
        path = self.directory / f"part-{self._next_part:06d}.parquet"
        write_parquet_atomic(path, table)
        self._next_part += 1
        self.rows_written += len(self._rows)
        self._rows = []


# --------------------------------------------------------------------------------------------------- reading
def read_table(directory: Path) -> pa.Table:
    """Every row of DIR as stored (file order), through ``pyarrow.dataset`` as a user would read it."""
    dataset = ds.dataset(directory, format="parquet")
    if not dataset.files:
        return pa.table({})
    schemas = [pq.read_schema(f) for f in dataset.files]
    if any(s != schemas[0] for s in schemas[1:]):  # e.g. resumed by a version with more metrics
        dataset = ds.dataset(directory, format="parquet", schema=pa.unify_schemas(schemas))
    return dataset.to_table()


def row_keys(table: pa.Table, spec: CampaignSpec) -> list[FlightKey]:
    if table.num_rows == 0:
        return []
    columns = {name: table.column(name).to_pylist() for name in KEY_COLUMNS + tuple(a.name for a in spec.sweep)}
    return [FlightKey(columns["scenario"][i], columns["controller"][i], columns["allocator"][i],
                      columns["conditions"][i], int(columns["seed"][i]),
                      tuple((a.name, float(columns[a.name][i])) for a in spec.sweep))
            for i in range(table.num_rows)]


def read_results(directory: Path, spec: CampaignSpec) -> pa.Table:
    """The results in the spec's flight order (cell by cell, seeds ascending); a flight stored twice is an error."""
    table = read_table(directory)
    keys = row_keys(table, spec)
    order = {key: i for i, key in enumerate(spec.flights())}
    seen: dict[FlightKey, int] = {}
    for key in keys:
        if key not in order:
            raise StoreError(f"{directory}: a row ({key.label()}) is not a flight of {SPEC_FILE}")
        if key in seen:
            raise StoreError(f"{directory}: flight {key.label()} is stored twice")
        seen[key] = 1
    if not keys:
        return table
    return table.take(sorted(range(len(keys)), key=lambda i: order[keys[i]]))


def stored_flights(directory: Path, spec: CampaignSpec) -> dict[FlightKey, str]:
    """{flight: status} of every stored row."""
    table = read_table(directory)
    return dict(zip(row_keys(table, spec), table.column("status").to_pylist())) if table.num_rows else {}


def drop_failed(directory: Path, spec: CampaignSpec) -> int:
    """Remove the rows of flights that raised (each file rewritten atomically); return how many."""
    dropped = 0
    for path in part_files(directory):
        table = pq.read_table(path)
        keep = [i for i, status in enumerate(table.column("status").to_pylist()) if status != STATUS_ERROR]
        if len(keep) == table.num_rows:
            continue
        dropped += table.num_rows - len(keep)
        if keep:
            write_parquet_atomic(path, table.take(keep))
        else:
            path.unlink()
    return dropped
