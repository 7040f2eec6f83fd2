"""``flexbee campaign report DIR``: DIR/_report/ with report.md, report.json, cells.csv, comparisons.csv and figures.

The statistics are :mod:`flexbee_opt.campaign.stats`; this module lays them out. Everything is
rewritten on each call (the folder is the report's own, inside the results folder, named with a
leading ``_`` so the Parquet dataset never reads it).
"""

from __future__ import annotations

import csv
import io
import json
from collections import Counter
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..io_safety import check_output_file, write_text_atomic
from .figures import cdf_figure, heatmap_axes, heatmap_figure
from .spec import CampaignSpec, OutcomeCriteria, load_spec, scenario_name
from .stats import HEADLINE_METRICS, CampaignStats, FlightTable, Interval, MetricSummary, campaign_stats
from .store import SPEC_FILE, StoreError, read_results
from .tables import campaign_tables, check_references, default_reference_allocator, write_tables

REPORT_DIR = "_report"
FIGURE_METRIC = "rmse_position_m"


def load_campaign(directory: Path) -> tuple[CampaignSpec, FlightTable]:
    directory = Path(directory)
    if not (directory / SPEC_FILE).is_file():
        raise StoreError(f"{directory} is not a campaign folder (no {SPEC_FILE}); run `flexbee campaign run` first")
    spec = load_spec(directory / SPEC_FILE)
    return spec, FlightTable(read_results(directory, spec), spec)


def write_report(directory: Path, *, resamples: int = 2000, tables: Path | None = None,
                 reference_controller: str = "pid", reference_allocator: str | None = None) -> list[Path]:
    """Compute the statistics of DIR and write DIR/_report/* (the README's tables too: _report/tables.md,
    and ``tables`` with its .json beside it when given); return the files written."""
    if resamples < 100:
        raise ValueError(f"--resamples must be >= 100 for a 95 % interval, got {resamples}")
    directory = Path(directory)
    if tables is not None:
        _check_tables_path(Path(tables), directory)
    spec, flights = load_campaign(directory)
    if len(flights) == 0:
        raise StoreError(f"{directory} holds no results yet")
    if reference_allocator is not None or reference_controller != "pid":
        check_references(spec, reference_controller, reference_allocator or default_reference_allocator(spec))
    result = campaign_stats(flights, resamples=resamples)
    out = directory / REPORT_DIR
    out.mkdir(exist_ok=True)
    figures = [f for f in (cdf_figure(flights, result, FIGURE_METRIC, out / f"cdf_{FIGURE_METRIC}.png"),
                           heatmap_figure(flights, result, FIGURE_METRIC, out / f"heatmap_{FIGURE_METRIC}.png"))
               if f is not None]
    written = [out / "report.json", out / "cells.csv", out / "comparisons.csv", out / "report.md"]
    write_text_atomic(written[0], json.dumps(_finite(_json(result)), indent=1) + "\n")
    write_text_atomic(written[1], _cells_csv(result))
    write_text_atomic(written[2], _comparisons_csv(result))
    write_text_atomic(written[3], markdown(spec, flights, result, figures))
    readme = campaign_tables(spec, flights, result, title=f"Campaign {directory.name}",
                             provenance=provenance_lines(flights), spec_lines=spec_lines(spec),
                             controller=reference_controller, allocator=reference_allocator, resamples=resamples)
    written += write_tables(out / "tables.md", readme, _finite)
    if tables is not None:
        written += write_tables(Path(tables), readme, _finite)
    return written + figures


def _check_tables_path(path: Path, directory: Path) -> None:
    """--tables: a markdown file in an existing folder, not among the results (the dataset would read it)."""
    if path.suffix != ".md":
        raise ValueError(f"--tables {path}: expected a markdown file name (.md); its numbers go beside it as .json")
    check_output_file(path)
    check_output_file(path.with_suffix(".json"))
    if directory.resolve() in (path.resolve().parent, path.with_suffix(".json").resolve().parent):
        raise ValueError(f"--tables {path}: not inside the results folder {directory} (only results may be "
                         f"there; the report writes {directory / REPORT_DIR / 'tables.md'} itself)")


# --------------------------------------------------------------------------------------------------- machine-readable
def _finite(value):
    """The same structure with NaN and infinities as null (strict JSON has neither)."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _json(result: CampaignStats) -> dict:
    return {"cells": [asdict(c) | {"cell_label": c.cell.label()} for c in result.cells],
            "comparisons": [asdict(c) | {"verdict": c.verdict} for c in result.comparisons],
            "nmpc_no_fallback": {"groups": result.nmpc.groups, "rows": result.nmpc.rows,
                                 "mismatched": result.nmpc.mismatched}}


def _csv(header: list[str], rows: list[list]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(header)
    writer.writerows(rows)
    return buffer.getvalue()


def _ci(ci: Interval | None) -> list:
    return [ci.low, ci.high] if ci is not None else ["", ""]


def _cells_csv(result: CampaignStats) -> str:
    rows = []
    for c in result.cells:
        for m in c.metrics:
            rows.append([c.cell.scenario, c.cell.controller, c.cell.allocator, c.cell.conditions,
                         " ".join(f"{k}={v:g}" for k, v in c.cell.sweep), c.flights, c.success.value,
                         c.crash.value, c.raised.value, m.metric, m.n, m.median, m.p95, *_ci(m.median_ci)])
    return _csv(["scenario", "controller", "allocator", "conditions", "sweep", "flights", "success_rate",
                 "crash_rate", "raised_rate", "metric", "n", "median", "p95", "median_ci_low", "median_ci_high"], rows)


def _comparisons_csv(result: CampaignStats) -> str:
    rows = [[c.factor, c.context, c.a, c.b, c.metric, c.pairs, c.ratio, *_ci(c.ci), c.verdict]
            for c in result.comparisons]
    return _csv(["factor", "context", "a", "b", "metric", "pairs", "ratio_a_over_b", "ci_low", "ci_high", "verdict"],
                rows)


# --------------------------------------------------------------------------------------------------- markdown
def _g(value: float) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value:.4g}"


def _count(n: int, thing: str) -> str:
    return f"{n} {thing}" + ("" if n == 1 else "s")


def _pct(rate) -> str:
    if rate.of == 0:
        return "-"
    return f"{100 * rate.value:.0f} % [{100 * rate.ci.low:.0f}, {100 * rate.ci.high:.0f}]"


def _summary_cell(m: MetricSummary) -> str:
    ci = f" [{_g(m.median_ci.low)}, {_g(m.median_ci.high)}]" if m.median_ci is not None else ""
    return f"{_g(m.median)}{ci} / {_g(m.p95)}"


def spec_lines(spec: CampaignSpec) -> list[str]:
    lines = [f"- scenarios: {', '.join(scenario_name(s) for s in spec.scenarios)}",
             f"- controllers: {', '.join(spec.controllers)}; allocators: {', '.join(spec.allocators)}",
             f"- conditions: {', '.join(spec.conditions)}; seeds {spec.seeds.start}.."
             f"{spec.seeds.start + spec.seeds.count - 1}",
             f"- duration: {'each scenario' + chr(39) + 's own' if spec.duration is None else f'{spec.duration:g} s'}"]
    lines += [f"- sweep {a.name}: {', '.join(f'{v:g}' for v in a.values)}" for a in spec.sweep]
    lines += [f"- parameter {p.name}: {type(p.distribution).__name__.replace('Distribution', '').lower()} "
              + ", ".join(f"{k} = {v:g}" for k, v in asdict(p.distribution).items()) for p in spec.parameters]
    lines.append(f"- {outcome_rule(spec.outcome)}")
    lines += [f"- {scenario_name(s)}: {outcome_rule(o)}" for s, o in spec.scenario_outcomes]
    return lines


def outcome_rule(o: OutcomeCriteria) -> str:
    return (f"success: max position error <= {o.success_position_error_m:g} m and max attitude error <= "
            f"{o.success_attitude_error_deg:g} deg; crash: the flight raised, or > {o.crash_position_error_m:g} m"
            f" or > {o.crash_attitude_error_deg:g} deg")


def provenance_lines(flights: FlightTable) -> list[str]:
    lines = []
    for column in ("package_version", "git_commit", "casadi_version", "daqp_version", "host"):
        if flights.has(column):
            counts = Counter(flights.table.column(column).to_pylist())
            lines.append(f"- {column}: " + ", ".join(f"{v} ({n})" for v, n in counts.most_common()))
    if flights.has("load_1min"):
        load = flights.values("load_1min")
        load = load[np.isfinite(load)]
        if load.size:
            lines.append(f"- machine load (1-minute load average at each flight's start): median {np.median(load):.2f},"
                         f" max {load.max():.2f}")
    wall = flights.values("flight_wall_time_s")
    wall = wall[np.isfinite(wall)]
    if wall.size:
        lines.append(f"- flight wall time: median {np.median(wall):.2f} s, total {wall.sum():.0f} s "
                     f"({wall.sum() / 3600:.2f} worker-hours)")
    return lines


def markdown(spec: CampaignSpec, flights: FlightTable, result: CampaignStats, figures: list[Path]) -> str:
    expected = len(spec.flights())
    raised = int((~flights.ok).sum())
    lines = ["# Campaign report", "", *spec_lines(spec), "",
             f"{len(flights)} of {expected} flights stored" + (" (incomplete: `flexbee campaign run --resume` "
                                                              "flies the rest)" if len(flights) < expected else "")
             + f"; {raised} raised.", "", "## Provenance", "", *provenance_lines(flights), ""]
    lines += ["## Outcomes per cell", "", "Rates with their 95 % (Wilson) interval.", "",
              "| cell | flights | success | crash | raised | NMPC without fallback |", "|---|---|---|---|---|---|"]
    for c in result.cells:
        lines.append(f"| {c.cell.label()} | {c.flights} | {_pct(c.success)} | {_pct(c.crash)} | {_pct(c.raised)} | "
                     + (f"{c.nmpc_no_fallback}" if c.cell.controller == "nmpc" else "-") + " |")
    lines += ["", "## Metrics per cell", "",
              "Median [bootstrap 95 % CI of the median] / p95 over the flights that finished; every numeric metric "
              "is in `cells.csv`.", ""]
    shown = [m for m in HEADLINE_METRICS if m in result.metrics]
    lines += ["| cell | n | " + " | ".join(shown) + " |", "|---" * (len(shown) + 2) + "|"]
    for c in result.cells:
        by_name = {m.metric: m for m in c.metrics}
        n = by_name[shown[0]].n if shown else 0
        lines.append(f"| {c.cell.label()} | {n} | " + " | ".join(_summary_cell(by_name[m]) for m in shown) + " |")
    lines += ["", "## NMPC flights that never ran the fallback", ""]
    if "nmpc" not in spec.controllers or len(spec.allocators) < 2:
        lines.append("Not applicable (no NMPC, or a single allocator).")
    else:
        n = result.nmpc
        lines.append(f"For {_count(n.groups, '(cell, seed) pair')} the NMPC never ran its PID fallback under any "
                     f"of the {len(spec.allocators)} allocators ({n.rows} rows): the allocator is unused there, so "
                     f"they are {_count(n.groups, 'flight')}, not {n.rows}. They are counted once in the CDF figure "
                     f"and left out of the NMPC's allocator comparisons; each allocator's NMPC cell above still lists "
                     f"them. "
                     + ("Their non-timing metrics agree exactly." if n.mismatched == 0 else
                        f"**{n.mismatched} groups differ in a non-timing metric** (nondeterminism to investigate)."))
    lines += ["", "## Paired comparisons (same seeds)", "",
              "Ratio of medians A / B over the seeds where both flights finished, paired bootstrap 95 % CI; "
              "where the CI contains 1: no difference shown.", "",
              "| factor | context | A vs B | metric | pairs | ratio A/B | 95 % CI | verdict |", "|---" * 8 + "|"]
    for c in result.comparisons:
        ci = f"[{_g(c.ci.low)}, {_g(c.ci.high)}]" if c.ci is not None else "-"
        lines.append(f"| {c.factor} | {c.context} | {c.a} vs {c.b} | {c.metric} | {c.pairs} | {_g(c.ratio)} | {ci} | "
                     f"{c.verdict} |")
    if not result.comparisons:
        lines.append("| - | - | - | - | - | - | - | nothing to pair (one controller and one allocator) |")
    lines += ["", "## Figures", ""]
    lines += [f"![{f.stem}]({f.name})" for f in figures]
    if heatmap_axes(flights) is None:
        lines.append("No heat map: the spec sweeps fewer than two axes.")
    errors = _errors(flights)
    if errors:
        lines += ["", "## Flights that raised", "", "| error | flights | rows (replay with `--row`) |", "|---|---|---|"]
        lines += [f"| {text} | {len(rows)} | {', '.join(map(str, rows[:10]))}{' ...' if len(rows) > 10 else ''} |"
                  for text, rows in errors]
    return "\n".join(lines) + "\n"


def _errors(flights: FlightTable) -> list[tuple[str, list[int]]]:
    if not flights.has("error"):
        return []
    grouped: dict[str, list[int]] = {}
    for row, (ok, text) in enumerate(zip(flights.ok, flights.table.column("error").to_pylist())):
        if not ok:
            grouped.setdefault((text or "").replace("|", "/").replace("\n", " "), []).append(row)
    return sorted(grouped.items(), key=lambda item: -len(item[1]))
