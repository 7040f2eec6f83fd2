"""The README's tables of a campaign: per cell, and each controller and allocator against a reference, in words.

``flexbee campaign report DIR --tables PATH`` writes PATH (markdown) and PATH with ``.json`` (the same
numbers); ``DIR/_report/tables.md`` is written on every report. Three parts:

- per cell (scenario, conditions, controller, allocator, sweep point): flights, success / crash rates and,
  for the NMPC, the share of flights whose PID fallback ran, each with its 95 % Wilson interval; median
  [bootstrap 95 % CI of the median] / p95 of the position RMSE and of the max attitude error; the flight
  cost (median wall s per simulated s), the worker time and the machine load of the cell's flights;
- the flight cost per controller and conditions (what sizes a campaign);
- paired comparisons on the same seeds against a reference (A / B, B the reference: NMPC / PID under each
  allocator; every allocator / the reference allocator under each controller), with the ratio of medians
  and its paired bootstrap 95 % CI (:func:`flexbee_opt.campaign.stats.ratio_ci`), one sentence each;
  where the CI contains 1 the sentence says "no difference shown".

Statistics are :mod:`flexbee_opt.campaign.stats`; this module lays them out.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..io_safety import write_text_atomic
from .spec import CampaignSpec, scenario_name
from .stats import (CampaignStats, CellKey, CellStats, Comparison, FlightTable, MetricSummary, Rate,
                    fallback_pairs, reference_comparisons, wilson)

#: The metrics the tables show: (column, label in the tables, unit, scale from the stored SI unit).
TABLE_METRICS = (("rmse_position_m", "position RMSE", "cm", 100.0),
                 ("max_attitude_error_deg", "max attitude error", "deg", 1.0))
COST_METRIC = "wall_time_per_simulated_s"
#: Below this many pairs a CI that excludes 1 is not taken as a difference (it is still shown), identical flights
#: aside: the percentile bootstrap of a median rests on a handful of distinct values there. Its coverage, measured
#: on lognormal samples (400 trials, 1000 resamples): 78 % at n = 3, 94.5 % at 5, 95.5 % at 10, 91 % at 20; a
#: conservative floor, so that a smoke run's 2-3 seeds are never read as a result.
MIN_PAIRS = 10
NAMES = {"pid": "PID", "nmpc": "NMPC", "pid-feedback": "PID without feed-forward"}
METHOD = ("Ratio A / B = median of A over median of B, over the seeds where both flights finished (a ratio of "
          "medians, not a median of per-seed ratios); 95 % CI: paired percentile bootstrap, seeds resampled "
          "with both their flights ({resamples} resamples, seeded). Where the CI contains 1: no difference shown; "
          f"below {MIN_PAIRS} pairs a CI that excludes 1 is not taken as a difference (too few pairs for a verdict).")


def default_reference_allocator(spec: CampaignSpec) -> str:
    """The allocator the others are compared with: the paper's ``pinv`` when flown, else the first listed."""
    return "pinv" if "pinv" in spec.allocators else spec.allocators[0]


def check_references(spec: CampaignSpec, controller: str, allocator: str) -> None:
    if controller not in spec.controllers:
        raise ValueError(f"--reference-controller {controller!r} is not a controller of this campaign "
                         f"({', '.join(spec.controllers)})")
    if allocator not in spec.allocators:
        raise ValueError(f"--reference-allocator {allocator!r} is not an allocator of this campaign "
                         f"({', '.join(spec.allocators)})")


# --------------------------------------------------------------------------------------------------- per cell
@dataclass(frozen=True)
class CellCost:
    """What a cell's flights cost and under which load."""

    wall_per_simulated_median: float  # wall s per simulated s (the simulate loop, metrics.json's figure)
    worker_minutes: float  # sum of flight_wall_time_s (building the controller and flying) / 60
    load_median: float  # 1-minute load average at the flights' start


def _rows_by_cell(flights: FlightTable) -> dict[CellKey, np.ndarray]:
    rows: dict[CellKey, list[int]] = {}
    for i, key in enumerate(flights.keys):
        rows.setdefault(CellKey.of(key), []).append(i)
    return {cell: np.array(index) for cell, index in rows.items()}


def _median(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else float("nan")


def cell_costs(flights: FlightTable) -> dict[CellKey, CellCost]:
    wall = flights.values("flight_wall_time_s")
    per_sim = flights.values(COST_METRIC) if flights.has(COST_METRIC) else np.full(len(flights), np.nan)
    load = flights.values("load_1min") if flights.has("load_1min") else np.full(len(flights), np.nan)
    return {cell: CellCost(_median(per_sim[rows]), float(np.nansum(wall[rows])) / 60.0, _median(load[rows]))
            for cell, rows in _rows_by_cell(flights).items()}


def fallback_rate(cell: CellStats) -> Rate | None:
    """NMPC flights (of those that finished) whose PID fallback ran at least once; None for other controllers."""
    if cell.cell.controller != "nmpc":
        return None
    finished = cell.flights - cell.raised.count
    return wilson(finished - cell.nmpc_no_fallback, finished)


# --------------------------------------------------------------------------------------------------- pairs
@dataclass(frozen=True)
class PairedComparison:
    """One comparison A / B in one context, over the table's metrics, with the seeds it rests on."""

    factor: str  # "controller" or "allocator"
    a: str
    b: str  # the reference
    cell: CellKey  # the context; the compared factor is "*"
    seeds: int  # seeds where both A and B have a row
    finished: int  # of those, where both flights finished
    same_flight: int  # NMPC allocator pairs left out: neither flight ran the fallback (one flight twice)
    metrics: dict  # metric name -> Comparison

    def sentence(self) -> str:
        where = (f"{scenario_name(self.cell.scenario)} under {self.cell.conditions}"
                 + "".join(f", {name} = {value:g}" for name, value in self.cell.sweep))
        if self.factor == "controller":
            where += f" (allocator `{self.cell.allocator}`)"
            a, b = _name(self.a), f"the {_name(self.b)}'s"
        else:
            where += f" ({_name(self.cell.controller)})"
            a, b = f"`{self.a}`", f"`{self.b}`'s"
        first = next(iter(self.metrics.values()), None)
        pairs = first.pairs if first is not None else 0
        basis = f"over {_seeds(pairs, 'paired seed')}"
        if self.same_flight:
            basis = (f"over the {_seeds(pairs, 'seed')} where the PID fallback ran under either allocator (the "
                     f"other {self.same_flight} fly the same NMPC flight under both and are left out)")
        if self.seeds > self.finished:
            left = _seeds(self.seeds - self.finished, "seed")
            basis += f", {left} left out where a flight raised (counted as crashes)"
        parts = [_phrase(label, self.metrics[m], b) for m, label, _, _ in TABLE_METRICS if m in self.metrics]
        return f"{where}, {basis}: {a}'s median " + "; its median ".join(parts) + "."


def _seeds(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def _name(name: str) -> str:
    return NAMES.get(name, f"`{name}`")


def verdict(c: Comparison) -> str:
    """The tables' verdict: the CI's (:attr:`Comparison.verdict`, names as the tables write them), or too few pairs."""
    if c.ci is not None and c.pairs < MIN_PAIRS and not c.identical:
        return "no difference shown (too few pairs)" if c.ci.contains(1.0) else "too few pairs for a verdict"
    if c.ci is None or c.ci.contains(1.0):
        return c.verdict  # "no difference shown" (perhaps "(identical flights)"), "undefined", "too few pairs"
    return f"{_name(c.a) if c.ci.high < 1.0 else _name(c.b)} lower"


def _phrase(label: str, c: Comparison, reference: str) -> str:
    """"position RMSE is 0.2x the PID's (95 % CI 0.18 to 0.23: NMPC lower)"; the verdict follows the CI."""
    if c.ci is None:
        return f"{label} ratio to {reference} is {_ratio(c.ratio)} ({verdict(c)})"
    if c.identical:
        return f"{label} equals {reference} (the same value on every seed: identical flights, no difference shown)"
    return (f"{label} is {_ratio(c.ratio)}x {reference} (95 % CI {_ratio(c.ci.low)} to {_ratio(c.ci.high)}: "
            f"{verdict(c)})")


def paired_comparisons(flights: FlightTable, *, controller: str, allocator: str, resamples: int,
                       seed: int = 0) -> list[PairedComparison]:
    comparisons = reference_comparisons(flights, controller=controller, allocator=allocator, resamples=resamples,
                                        seed=seed)
    grouped: dict[tuple, dict] = {}
    for c in comparisons:
        grouped.setdefault((c.factor, c.a, c.b, c.context), {})[c.metric] = c
    contexts = _contexts(flights)
    fallback = flights.values("steps_fallback") if flights.has("steps_fallback") else np.zeros(len(flights))
    out = []
    for (factor, a, b, context), metrics in grouped.items():
        cell, group = contexts[(factor, context)]
        seeds = sorted({s for (v, s) in group if v == a} & {s for (v, s) in group if v == b})
        both = [(group[(a, s)], group[(b, s)]) for s in seeds]
        both = [(i, j) for i, j in both if flights.ok[i] and flights.ok[j]]
        same = 0
        if factor == "allocator" and cell.controller == "nmpc":
            kept, _ = fallback_pairs([i for i, _ in both], [j for _, j in both], fallback)
            same = len(both) - len(kept)
        out.append(PairedComparison(factor, a, b, cell, len(seeds), len(both), same, metrics))
    return out


def _contexts(flights: FlightTable) -> dict[tuple, tuple[CellKey, dict]]:
    """(factor, context label) -> (the context as a CellKey with "*" for the factor, {(factor value, seed): row})."""
    out: dict[tuple, tuple[CellKey, dict]] = {}
    for i, key in enumerate(flights.keys):
        for factor, cell, value in (
                ("controller", CellKey(key.scenario, "*", key.allocator, key.conditions, key.sweep), key.controller),
                ("allocator", CellKey(key.scenario, key.controller, "*", key.conditions, key.sweep), key.allocator)):
            out.setdefault((factor, cell.label()), (cell, {}))[1][(value, key.seed)] = i
    return out


def nmpc_without_allocator_comparison(flights: FlightTable, made: list[PairedComparison]) -> list[CellKey]:
    """NMPC contexts with several allocators where no seed ran the fallback: nothing to compare, one flight."""
    if "nmpc" not in flights.spec.controllers or len(flights.spec.allocators) < 2:
        return []
    compared = {p.cell for p in made if p.factor == "allocator"}
    contexts = {CellKey(k.scenario, "nmpc", "*", k.conditions, k.sweep) for k in flights.keys if k.controller == "nmpc"}
    return sorted(contexts - compared, key=lambda c: c.label())


# --------------------------------------------------------------------------------------------------- layout
def _ratio(value: float) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value:.3g}"


def _num(value: float, scale: float = 1.0) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value * scale:.3g}"


def _rate(rate: Rate | None) -> str:
    if rate is None or rate.of == 0:
        return "-"
    return f"{100 * rate.value:.1f} % [{100 * rate.ci.low:.1f}, {100 * rate.ci.high:.1f}]"  # 1 in 200 shows


def _summary(m: MetricSummary | None, scale: float) -> str:
    if m is None or m.n == 0:
        return "-"
    ci = f" [{_num(m.median_ci.low, scale)}, {_num(m.median_ci.high, scale)}]" if m.median_ci is not None else ""
    return f"{_num(m.median, scale)}{ci} / {_num(m.p95, scale)}"


def _sweep(cell: CellKey) -> str:
    return " ".join(f"{name}={value:g}" for name, value in cell.sweep) or "-"


def cells_table(spec: CampaignSpec, result: CampaignStats, costs: dict[CellKey, CellCost]) -> list[str]:
    swept = bool(spec.sweep)
    head = ["scenario", "conditions", *(["sweep"] if swept else []), "controller", "allocator", "flights",
            "success", "crash", "NMPC fallback ran"]
    head += [f"{label} [{unit}]" for _, label, unit, _ in TABLE_METRICS]
    head += ["wall s per sim s", "worker-min", "load"]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    order = {name: k for k, name in enumerate(spec.scenarios)}
    cells = sorted(result.cells, key=lambda c: (order.get(c.cell.scenario, 0), spec.conditions.index(c.cell.conditions),
                                                 c.cell.sweep, spec.controllers.index(c.cell.controller),
                                                 spec.allocators.index(c.cell.allocator)))
    for c in cells:
        by_name = {m.metric: m for m in c.metrics}
        cost = costs[c.cell]
        row = [scenario_name(c.cell.scenario), c.cell.conditions, *([_sweep(c.cell)] if swept else []),
               c.cell.controller, c.cell.allocator, str(c.flights), _rate(c.success), _rate(c.crash),
               _rate(fallback_rate(c))]
        row += [_summary(by_name.get(m), scale) for m, _, _, scale in TABLE_METRICS]
        row += [_num(cost.wall_per_simulated_median), _num(cost.worker_minutes), f"{cost.load_median:.2f}"]
        lines.append("| " + " | ".join(row) + " |")
    return lines


def cost_table(flights: FlightTable) -> list[str]:
    """Flight cost per controller and conditions, pooled over the cells."""
    per_sim = flights.values(COST_METRIC) if flights.has(COST_METRIC) else np.full(len(flights), np.nan)
    wall = flights.values("flight_wall_time_s")
    simulated = flights.values("duration_s") if flights.has("duration_s") else np.full(len(flights), np.nan)
    load = flights.values("load_1min") if flights.has("load_1min") else np.full(len(flights), np.nan)
    groups: dict[tuple[str, str], list[int]] = {}
    for i, key in enumerate(flights.keys):
        groups.setdefault((key.controller, key.conditions), []).append(i)
    lines = ["| controller | conditions | flights | wall s per sim s: median / p95 | simulated s | worker-min | "
             "load: median / max |", "|---|---|---|---|---|---|---|"]
    for (controller, conditions), rows in sorted(groups.items()):
        x = per_sim[rows][np.isfinite(per_sim[rows])]
        p95 = float(np.percentile(x, 95)) if x.size else float("nan")
        lo = load[rows][np.isfinite(load[rows])]
        lines.append(f"| {controller} | {conditions} | {len(rows)} | {_num(_median(x))} / {_num(p95)} | "
                     f"{np.nansum(simulated[rows]):.0f} | {_num(np.nansum(wall[rows]) / 60)} | "
                     f"{_num(_median(lo))} / {_num(lo.max() if lo.size else float('nan'))} |")
    return lines


def comparisons_table(pairs: list[PairedComparison]) -> list[str]:
    head = ["scenario", "conditions", "A / B", "under", "pairs"]
    head += [f"{label}: ratio [95 % CI]" for _, label, _, _ in TABLE_METRICS]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for p in pairs:
        under = p.cell.allocator if p.factor == "controller" else p.cell.controller
        first = next(iter(p.metrics.values()), None)
        row = [scenario_name(p.cell.scenario), p.cell.conditions + "".join(f" {k}={v:g}" for k, v in p.cell.sweep),
               f"{p.a} / {p.b}", under, str(first.pairs if first else 0)]
        for m, _, _, _ in TABLE_METRICS:
            c = p.metrics.get(m)
            if c is None:
                row.append("-")
                continue
            ci = f" [{_ratio(c.ci.low)}, {_ratio(c.ci.high)}]" if c.ci is not None else ""
            row.append(f"{_ratio(c.ratio)}{ci}: {verdict(c)}")
        lines.append("| " + " | ".join(row) + " |")
    return lines


@dataclass(frozen=True)
class Tables:
    markdown: str
    data: dict


def campaign_tables(spec: CampaignSpec, flights: FlightTable, result: CampaignStats, *, title: str,
                    provenance: list[str], spec_lines: list[str], controller: str = "pid",
                    allocator: str | None = None, resamples: int = 2000) -> Tables:
    """The tables' markdown and their numbers (``data``, JSON-ready)."""
    allocator = allocator if allocator is not None else default_reference_allocator(spec)
    controller = controller if controller in spec.controllers else spec.controllers[0]
    check_references(spec, controller, allocator)
    costs = cell_costs(flights)
    order = {(f, a): k for k, (f, a) in enumerate([("controller", c) for c in spec.controllers]
                                                  + [("allocator", a) for a in spec.allocators])}
    pairs = sorted(paired_comparisons(flights, controller=controller, allocator=allocator, resamples=resamples),
                   key=lambda p: (p.factor != "controller", spec.scenarios.index(p.cell.scenario),
                                  spec.conditions.index(p.cell.conditions), p.cell.sweep,
                                  order[("allocator", p.cell.allocator) if p.factor == "controller" else
                                        ("controller", p.cell.controller)], order[(p.factor, p.a)]))
    expected = len(spec.flights())
    lines = [f"# {title}", "", *spec_lines, "",
             f"{len(flights)} of {expected} flights stored; {int((~flights.ok).sum())} raised.", "",
             "## Provenance", "", *provenance, "",
             "## Per cell", "",
             "Rates: share of the cell's flights, 95 % Wilson interval; \"NMPC fallback ran\": NMPC flights that "
             "handed at least one step to the PID. Metrics: median [bootstrap 95 % CI of the median] / p95 over the "
             "flights that finished. Cost: median wall s per simulated s, the cell's worker time (building the "
             "controller and flying) and the median 1-minute load average at the flights' start (wall times "
             "compare only at similar load).", "", *cells_table(spec, result, costs), "",
             "## Flight cost", "", *cost_table(flights), ""]
    untouched = nmpc_without_allocator_comparison(flights, pairs)
    if result.nmpc.groups:
        lines += [f"NMPC flights that never ran the PID fallback are one flight whichever allocator is listed: "
                  f"{result.nmpc.groups} (cell, seed) pairs, {result.nmpc.rows} rows; each allocator's NMPC row "
                  f"above lists them, the comparisons below leave them out.", ""]
    lines += ["## Paired comparisons (same seeds)", "", METHOD.format(resamples=resamples), "",
              f"References: controller `{controller}`, allocator `{allocator}`.", ""]
    if pairs:
        lines += comparisons_table(pairs) + [""] + [f"- {p.sentence()}" for p in pairs]
    elif not untouched:
        lines.append("Nothing to pair (one controller and one allocator).")
    lines += [f"- {scenario_name(c.scenario)} under {c.conditions} (NMPC): no seed ran the PID fallback under any "
              f"allocator, so the allocators fly the same NMPC flights: nothing to compare." for c in untouched]
    data = {"title": title, "flights": len(flights), "expected": expected,
            "references": {"controller": controller, "allocator": allocator}, "method": METHOD.format(
                resamples=resamples),
            "cells": [{"cell": c.cell.label(), "flights": c.flights, "success": _rate_data(c.success),
                       "crash": _rate_data(c.crash), "fallback": _rate_data(fallback_rate(c)),
                       **{m.metric: asdict(m) for m in c.metrics if m.metric in dict_metrics()},
                       "cost": asdict(costs[c.cell])} for c in result.cells],
            "comparisons": [{"factor": p.factor, "a": p.a, "b": p.b, "context": p.cell.label(), "seeds": p.seeds,
                             "finished": p.finished, "same_flight": p.same_flight, "sentence": p.sentence(),
                             "metrics": {m: asdict(c) | {"verdict": verdict(c)} for m, c in p.metrics.items()}}
                            for p in pairs]}
    return Tables("\n".join(lines) + "\n", data)


def dict_metrics() -> tuple[str, ...]:
    return tuple(m for m, _, _, _ in TABLE_METRICS) + (COST_METRIC,)


def _rate_data(rate: Rate | None) -> dict | None:
    if rate is None:
        return None
    return {"count": rate.count, "of": rate.of, "value": rate.value, "ci": [rate.ci.low, rate.ci.high]}


def write_tables(path: Path, tables: Tables, finite) -> list[Path]:
    """PATH (markdown) and PATH.json; ``finite``: the report's NaN-to-null mapping for strict JSON."""
    path = Path(path)
    written = [path, path.with_suffix(".json")]
    write_text_atomic(written[0], tables.markdown)
    write_text_atomic(written[1], json.dumps(finite(tables.data), indent=1) + "\n")
    return written
