"""``flexbee campaign replay DIR --row K --out RUN``: fly one stored flight again, as ``flexbee simulate`` writes it.

Row K is the K-th row of the results in the spec's flight order (the order of ``report.md`` and of
:func:`~flexbee_opt.campaign.store.read_results`). The flight is rebuilt from its key exactly as the
worker built it (:func:`~flexbee_opt.campaign.flight.fly_log`), so RUN/log.csv is the log the
campaign flew (timing columns aside); RUN/metrics.json is checked against the stored row and any
non-timing metric that differs is listed.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from ..metrics import FlightMetrics
from .flight import fly_log
from .report import load_campaign
from .spec import FlightKey
from .stats import FlightTable
from .store import KEY_COLUMNS, TIMING_COLUMNS, StoreError

#: Relative tolerance of the metrics check (the same machine reproduces them bit for bit; another
#: machine's libm/BLAS may move the last digits).
RELATIVE_TOLERANCE = 1e-9


class ReplayError(ValueError):
    """A row that cannot be replayed into RUN (the message says why)."""


@dataclass(frozen=True)
class ReplayOutcome:
    key: FlightKey
    row: int
    metrics: FlightMetrics
    differences: tuple[str, ...]  # non-timing metrics that differ from the stored row


def replay_row(directory: Path, row: int, out: Path, *, figures: bool = True) -> ReplayOutcome:
    from ..cli.simulate import write_run
    from ..params import FlexbeeParams

    spec, flights = load_campaign(directory)
    if not 0 <= row < len(flights):
        raise StoreError(f"--row {row}: {directory} has rows 0..{len(flights) - 1}")
    out = Path(out)
    clobbered = [name for name in ("log.csv", "metrics.json") if (out / name).exists()]
    if clobbered:
        raise ReplayError(f"--out {out} already holds {', '.join(clobbered)}; choose a new folder")
    key = flights.keys[row]
    try:
        log = fly_log(spec, key)
    except Exception as error:  # noqa: BLE001 -- reported with the stored error beside it
        stored = flights.table.column("error")[row].as_py()
        raise ReplayError(f"row {row} ({key.label()}) raised: {type(error).__name__}: {error}; "
                          f"stored: {stored or 'no error (the flight finished in the campaign)'}") from error
    metrics, _ = write_run(log, out, FlexbeeParams(), figures=figures)
    return ReplayOutcome(key, row, metrics, tuple(metric_differences(metrics, flights, row)))


def metric_differences(metrics: FlightMetrics, flights: FlightTable, row: int) -> list[str]:
    """Non-timing metrics of ``metrics`` that differ from row ``row`` of the table."""
    differences = []
    for name, value in metrics.to_dict().items():
        if name in KEY_COLUMNS or name in TIMING_COLUMNS:
            continue
        if isinstance(value, dict) and not flights.is_json(name):  # a struct column, flattened as name.key
            pairs = [(f"{name}.{k}", v) for k, v in value.items()]
        else:
            pairs = [(name, value)]
        for column, mine in pairs:
            if not flights.has(column):
                differences.append(f"{column} (not stored)")
                continue
            stored = flights.table.column(column)[row].as_py()
            if flights.is_json(column):
                mine, stored = mine, json.loads(stored) if stored is not None else None
            if not _same(mine, stored):
                differences.append(f"{column} ({mine!r} vs stored {stored!r})")
    return differences


def _same(mine, stored) -> bool:
    if isinstance(mine, float) and isinstance(stored, float):
        return math.isclose(mine, stored, rel_tol=RELATIVE_TOLERANCE, abs_tol=0.0) or mine == stored
    return mine == stored
