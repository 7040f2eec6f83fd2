"""The statistics of a campaign's table: per cell, paired on seeds, and which NMPC flights are one flight.

- Per cell (scenario, controller, allocator, conditions, sweep point): each metric's median, p95 and a
  bootstrap 95 % confidence interval of the median (``scipy.stats.bootstrap``, percentile method,
  seeded), over the flights that finished; success, crash and raise rates with their 95 % binomial
  (Wilson) intervals. Outcomes follow the spec's ``[outcome]`` thresholds (:class:`OutcomeCriteria`), or a
  scenario's own ``[outcome.NAME]``.
- Paired comparisons on the same seeds: PID vs NMPC (same allocator) and every pair of allocators
  (same controller), as the ratio of medians A / B with a paired bootstrap 95 % CI; a CI that
  contains 1 is "no difference shown". :func:`reference_comparisons` gives the same against a reference
  (the README's tables, :mod:`flexbee_opt.campaign.tables`: NMPC / PID, each allocator / the reference one).
- NMPC flights whose fallback never ran (``steps_fallback == 0``) are the same flight whatever
  allocator is listed: they are found, checked identical, counted once where flights are pooled,
  and left out of the NMPC's allocator comparisons.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from scipy import stats

from .flight import STATUS_OK
from .spec import CampaignSpec, FlightKey, OutcomeCriteria, Overrides, scenario_name
from .store import TIMING_COLUMNS, metric_fields, row_keys

#: Metrics the paired comparisons and the markdown tables show (all numeric metrics are in the JSON/CSV).
HEADLINE_METRICS = ("rmse_position_m", "max_position_error_m", "max_attitude_error_deg", "max_altitude_error_m",
                    "wall_time_per_simulated_s")
#: Metrics that describe the run, not the flight's quality.
_NOT_STATISTICS = ("duration_s", "steps")
CONFIDENCE = 0.95


@dataclass(frozen=True)
class CellKey:
    scenario: str
    controller: str
    allocator: str
    conditions: str
    sweep: Overrides

    @classmethod
    def of(cls, key: FlightKey) -> CellKey:
        return cls(key.scenario, key.controller, key.allocator, key.conditions, key.sweep)

    def label(self) -> str:
        swept = "".join(f" {name}={value:g}" for name, value in self.sweep)
        return f"{scenario_name(self.scenario)} {self.controller}/{self.allocator} {self.conditions}{swept}"


@dataclass(frozen=True)
class Interval:
    low: float
    high: float

    def contains(self, value: float) -> bool:
        return self.low <= value <= self.high


@dataclass(frozen=True)
class MetricSummary:
    metric: str
    n: int  # finite values
    median: float
    p95: float
    median_ci: Interval | None  # None below two values


@dataclass(frozen=True)
class Rate:
    count: int
    of: int
    ci: Interval

    @property
    def value(self) -> float:
        return self.count / self.of if self.of else float("nan")


@dataclass(frozen=True)
class CellStats:
    cell: CellKey
    flights: int
    success: Rate
    crash: Rate  # raised, lost (position error) or tumbled (attitude error)
    raised: Rate
    nmpc_no_fallback: int  # NMPC flights of this cell that never ran the fallback (same in every allocator's cell)
    metrics: tuple[MetricSummary, ...]


@dataclass(frozen=True)
class Comparison:
    factor: str  # "controller" or "allocator"
    a: str
    b: str
    context: str  # what the two cells share (scenario, the other factor, conditions, sweep point)
    metric: str
    pairs: int  # seeds where both flights finished
    ratio: float  # median(A) / median(B)
    ci: Interval | None  # None when the ratio is undefined (a zero median) or fewer than two pairs
    identical: bool  # every pair has the same value: the two cells flew the same flights

    @property
    def verdict(self) -> str:
        if self.ci is None:
            return "undefined" if self.pairs >= 2 else "too few pairs"
        if self.ci.contains(1.0):
            return "no difference shown" + (" (identical flights)" if self.identical else "")
        return f"{self.a} lower" if self.ci.high < 1.0 else f"{self.b} lower"


@dataclass(frozen=True)
class NmpcSharing:
    """NMPC flights that never ran the fallback, in groups of the same flight under every listed allocator."""

    groups: int  # (scenario, conditions, sweep point, seed) whose NMPC flights all skipped the fallback
    rows: int  # NMPC rows in those groups
    mismatched: int  # groups whose rows differ in a non-timing metric (should be 0: the same flight)
    duplicate_rows: frozenset[int]  # rows counted once elsewhere: all but the first of each group


@dataclass(frozen=True)
class CampaignStats:
    cells: tuple[CellStats, ...]
    comparisons: tuple[Comparison, ...]
    nmpc: NmpcSharing
    metrics: tuple[str, ...]


# --------------------------------------------------------------------------------------------------- table
class FlightTable:
    """A results table (spec order) with struct columns flattened (``solve_time_ms.median``) and row keys."""

    def __init__(self, table: pa.Table, spec: CampaignSpec):
        self.table = table.flatten() if table.num_rows else table
        self.spec = spec
        self.keys = row_keys(table, spec)
        self.ok = (np.array(self.table.column("status").to_pylist()) == STATUS_OK) if self.keys else np.zeros(0, bool)
        self._json = {f.name for f in metric_fields() if pa.types.is_string(f.type)} & set(self.table.column_names)
        self._json_numbers = self._expand_json_records()

    def is_json(self, column: str) -> bool:
        """A metric stored as JSON text (a list or a record of metrics.json whose fields the type does not fix)."""
        return column in self._json

    def _expand_json_records(self) -> tuple[str, ...]:
        """Numeric fields of JSON records (e.g. the estimator's RMS errors) as float columns ``name.field``."""
        added = []
        for name in sorted(self._json):
            records = [json.loads(v) if v is not None else None for v in self.table.column(name).to_pylist()]
            fields = sorted({k for r in records if isinstance(r, dict) for k, v in r.items()
                             if isinstance(v, (int, float)) and not isinstance(v, bool)})
            for key in fields:
                values = [float(r[key]) if isinstance(r, dict) and isinstance(r.get(key), (int, float)) else None
                          for r in records]
                self.table = self.table.append_column(f"{name}.{key}", pa.array(values, pa.float64()))
                added.append(f"{name}.{key}")
        return tuple(added)

    def __len__(self) -> int:
        return len(self.keys)

    def has(self, column: str) -> bool:
        return column in self.table.column_names

    def values(self, column: str) -> np.ndarray:
        """A numeric column as floats (NaN where null, e.g. the metrics of a flight that raised)."""
        return pc.cast(self.table.column(column), pa.float64()).to_numpy(zero_copy_only=False).astype(float)

    def metric_names(self) -> tuple[str, ...]:
        names = []
        for f in metric_fields():
            if f.name in _NOT_STATISTICS:
                continue
            if pa.types.is_struct(f.type):
                names += [f"{f.name}.{c.name}" for c in f.type if pa.types.is_floating(c.type) or
                          pa.types.is_integer(c.type)]
            elif pa.types.is_floating(f.type) or pa.types.is_integer(f.type):
                names.append(f.name)
            elif f.name in self._json:
                names += [n for n in self._json_numbers if n.startswith(f"{f.name}.")]
        return tuple(n for n in names if self.has(n))


def outcomes(flights: FlightTable, criteria: OutcomeCriteria | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(success, crash, raised) per row, by ``criteria`` or else by the spec's thresholds of each row's scenario."""
    raised = ~flights.ok
    position = flights.values("max_position_error_m")
    attitude = flights.values("max_attitude_error_deg")
    per_row = [criteria or flights.spec.outcome_for(key.scenario) for key in flights.keys]

    def threshold(name: str) -> np.ndarray:
        return np.array([getattr(c, name) for c in per_row], dtype=float)

    with np.errstate(invalid="ignore"):
        lost = ~np.isfinite(position) | ~np.isfinite(attitude) | (position > threshold("crash_position_error_m")) | (
            attitude > threshold("crash_attitude_error_deg"))
        crash = raised | lost
        success = ~crash & (position <= threshold("success_position_error_m")) & (
            attitude <= threshold("success_attitude_error_deg"))
    return success, crash, raised


# --------------------------------------------------------------------------------------------------- statistics
def wilson(count: int, of: int) -> Rate:
    if of == 0:
        return Rate(0, 0, Interval(float("nan"), float("nan")))
    ci = stats.binomtest(count, of).proportion_ci(confidence_level=CONFIDENCE, method="wilson")
    return Rate(count, of, Interval(float(ci.low), float(ci.high)))


def summarize(metric: str, values: np.ndarray, rng: np.random.Generator, resamples: int) -> MetricSummary:
    x = values[np.isfinite(values)]
    if x.size == 0:
        return MetricSummary(metric, 0, float("nan"), float("nan"), None)
    median, p95 = float(np.median(x)), float(np.percentile(x, 95))
    if x.size < 2:
        return MetricSummary(metric, 1, median, p95, None)
    if np.all(x == x[0]):  # every resample has this median
        return MetricSummary(metric, int(x.size), median, p95, Interval(median, median))
    result = stats.bootstrap((x,), np.median, n_resamples=resamples, confidence_level=CONFIDENCE,
                             method="percentile", vectorized=True, rng=rng)
    ci = result.confidence_interval
    return MetricSummary(metric, int(x.size), median, p95, Interval(float(ci.low), float(ci.high)))


def _median_ratio(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.median(a, axis=axis) / np.median(b, axis=axis)


def ratio_ci(a: np.ndarray, b: np.ndarray, rng: np.random.Generator, resamples: int) -> tuple[float, Interval | None]:
    """median(a) / median(b) and its paired bootstrap CI (None when undefined)."""
    ratio = float(_median_ratio(a, b))
    if a.size < 2 or not np.isfinite(ratio) or ratio == 0.0:
        return ratio, None
    if np.array_equal(a, b):  # the same flights: every resample gives exactly 1
        return ratio, Interval(1.0, 1.0)
    if np.all(a == a[0]) and np.all(b == b[0]):
        return ratio, Interval(ratio, ratio)
    result = stats.bootstrap((a, b), _median_ratio, paired=True, n_resamples=resamples, vectorized=True,
                             confidence_level=CONFIDENCE, method="percentile", rng=rng)
    distribution = result.bootstrap_distribution
    if not np.all(np.isfinite(distribution)):  # a resample with a zero median in b
        return ratio, None
    ci = result.confidence_interval
    return ratio, Interval(float(ci.low), float(ci.high))


# --------------------------------------------------------------------------------------------------- NMPC sharing
def nmpc_sharing(flights: FlightTable) -> NmpcSharing:
    if not flights.has("steps_fallback"):
        return NmpcSharing(0, 0, 0, frozenset())
    fallback = flights.values("steps_fallback")
    groups: dict[tuple, list[int]] = {}
    for i, key in enumerate(flights.keys):
        if key.controller == "nmpc":
            groups.setdefault((key.scenario, key.conditions, key.sweep, key.seed), []).append(i)
    compared = [n for n in flights.metric_names() if n.split(".")[0] not in TIMING_COLUMNS]
    columns = {name: flights.values(name) for name in compared}
    shared, rows, mismatched, duplicates = 0, 0, 0, set()
    for members in groups.values():
        if len(members) < 2 or not all(flights.ok[i] and fallback[i] == 0 for i in members):
            continue
        shared += 1
        rows += len(members)
        first = members[0]
        same = all(np.array_equal(columns[n][first], columns[n][i], equal_nan=True) for n in compared
                   for i in members[1:])
        mismatched += not same
        duplicates.update(members[1:])
    return NmpcSharing(shared, rows, mismatched, frozenset(duplicates))


# --------------------------------------------------------------------------------------------------- cells
def campaign_stats(flights: FlightTable, *, resamples: int = 2000, seed: int = 0) -> CampaignStats:
    rng = np.random.default_rng(seed)
    spec = flights.spec
    metrics = flights.metric_names()
    sharing = nmpc_sharing(flights)
    success, crash, raised = outcomes(flights)
    fallback = flights.values("steps_fallback") if flights.has("steps_fallback") else np.zeros(len(flights))
    by_cell: dict[CellKey, list[int]] = {}
    for i, key in enumerate(flights.keys):
        by_cell.setdefault(CellKey.of(key), []).append(i)
    columns = {name: flights.values(name) for name in metrics}
    cells = []
    for cell, rows in by_cell.items():
        index = np.array(rows)
        finished = index[flights.ok[index]]
        no_fallback = int(np.sum(fallback[finished] == 0)) if cell.controller == "nmpc" else 0
        cells.append(CellStats(
            cell, len(rows), wilson(int(success[index].sum()), len(rows)), wilson(int(crash[index].sum()), len(rows)),
            wilson(int(raised[index].sum()), len(rows)), no_fallback,
            tuple(summarize(name, columns[name][finished], rng, resamples) for name in metrics)))
    comparisons = _controller_pairs(flights, columns, rng, resamples) + _allocator_pairs(
        flights, columns, fallback, rng, resamples)
    return CampaignStats(tuple(cells), tuple(comparisons), sharing, metrics)


def _paired_rows(flights: FlightTable, group, a: str, b: str) -> tuple[list[int], list[int]]:
    """Rows of A and B (same seed, both finished) among ``group``: {(value of the factor, seed): row}."""
    rows_a, rows_b = [], []
    for (value, seed), i in sorted(group.items(), key=lambda item: item[0][1]):
        if value == a and (b, seed) in group:
            j = group[(b, seed)]
            if flights.ok[i] and flights.ok[j]:
                rows_a.append(i)
                rows_b.append(j)
    return rows_a, rows_b


def _compare(factor, a, b, context, rows_a, rows_b, columns, rng, resamples) -> list[Comparison]:
    out = []
    for metric in HEADLINE_METRICS:
        if metric not in columns:
            continue
        x, y = columns[metric][rows_a], columns[metric][rows_b]
        finite = np.isfinite(x) & np.isfinite(y)
        ratio, ci = ratio_ci(x[finite], y[finite], rng, resamples)
        identical = bool(finite.any()) and np.array_equal(x[finite], y[finite])
        out.append(Comparison(factor, a, b, context, metric, int(finite.sum()), ratio, ci, identical))
    return out


def _controller_pairs(flights, columns, rng, resamples, pairs=None) -> list[Comparison]:
    """Controller A vs B on the same seeds, under the same allocator; ``pairs``: (A, B) names, default PID vs NMPC."""
    spec = flights.spec
    pairs = [p for p in (pairs if pairs is not None else [("pid", "nmpc")]) if set(p) <= set(spec.controllers)]
    groups: dict[tuple, dict] = {}
    for i, key in enumerate(flights.keys):
        groups.setdefault((key.scenario, key.allocator, key.conditions, key.sweep), {})[(key.controller, key.seed)] = i
    out = []
    for (scenario, allocator, conditions, sweep), group in groups.items():
        for a, b in pairs:
            rows_a, rows_b = _paired_rows(flights, group, a, b)
            context = CellKey(scenario, "*", allocator, conditions, sweep).label()
            out += _compare("controller", a, b, context, rows_a, rows_b, columns, rng, resamples)
    return out


def _allocator_pairs(flights, columns, fallback, rng, resamples, pairs=None) -> list[Comparison]:
    """Allocator A vs B on the same seeds, under the same controller; ``pairs``: (A, B) names, default every pair
    of the listed allocators in the spec's order."""
    spec = flights.spec
    if pairs is None:
        pairs = [(a, b) for ia, a in enumerate(spec.allocators) for b in spec.allocators[ia + 1:]]
    groups: dict[tuple, dict] = {}
    for i, key in enumerate(flights.keys):
        groups.setdefault((key.scenario, key.controller, key.conditions, key.sweep), {})[(key.allocator, key.seed)] = i
    out = []
    for (scenario, controller, conditions, sweep), group in groups.items():
        for a, b in pairs:
            rows_a, rows_b = _paired_rows(flights, group, a, b)
            if controller == "nmpc":  # a pair where neither ran the fallback is one flight twice
                rows_a, rows_b = fallback_pairs(rows_a, rows_b, fallback)
                if not rows_a:
                    continue
            context = CellKey(scenario, controller, "*", conditions, sweep).label()
            out += _compare("allocator", a, b, context, rows_a, rows_b, columns, rng, resamples)
    return out


def fallback_pairs(rows_a: list[int], rows_b: list[int], fallback: np.ndarray) -> tuple[list[int], list[int]]:
    """The NMPC pairs where the fallback (and so the allocator) ran in at least one of the two flights."""
    kept = [(i, j) for i, j in zip(rows_a, rows_b) if fallback[i] > 0 or fallback[j] > 0]
    return [i for i, _ in kept], [j for _, j in kept]


def reference_comparisons(flights: FlightTable, *, controller: str = "pid", allocator: str, resamples: int = 2000,
                          seed: int = 0) -> tuple[Comparison, ...]:
    """Every other controller against ``controller`` and every other allocator against ``allocator``: A = the
    other, B = the reference, so each ratio reads "A's median in units of the reference's" (same seeds, as
    :func:`campaign_stats`'s comparisons, the NMPC's same-flight pairs left out of the allocator ones)."""
    spec = flights.spec
    rng = np.random.default_rng(seed)
    columns = {name: flights.values(name) for name in HEADLINE_METRICS if flights.has(name)}
    fallback = flights.values("steps_fallback") if flights.has("steps_fallback") else np.zeros(len(flights))
    controllers = [(c, controller) for c in spec.controllers if c != controller] if controller in spec.controllers \
        else []
    allocators = [(a, allocator) for a in spec.allocators if a != allocator] if allocator in spec.allocators else []
    return tuple(_controller_pairs(flights, columns, rng, resamples, controllers)
                 + _allocator_pairs(flights, columns, fallback, rng, resamples, allocators))


__all__ = ["CampaignStats", "CellKey", "CellStats", "Comparison", "FlightTable", "Interval",
           "MetricSummary", "NmpcSharing", "Rate", "campaign_stats", "fallback_pairs", "nmpc_sharing", "outcomes",
           "ratio_ci", "reference_comparisons", "summarize", "wilson"]
