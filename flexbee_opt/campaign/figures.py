"""A campaign's figures: the CDF of a metric per controller, and a heat map of its median over two sweep axes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import plotting  # noqa: F401  (selects matplotlib's Agg backend)
from ..io_safety import write_bytes_atomic
from .stats import CampaignStats, CellKey, FlightTable

MAX_PANELS = 12
#: The heat map's preferred axes (issue 14: wind intensity x mass error); else the first two sweep axes.
HEATMAP_AXES = ("w20_kt", "mass_error")


def _panels(n: int):
    import matplotlib.pyplot as plt

    columns = min(n, 3)
    rows = -(-n // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(max(6.0, 4.6 * columns), 3.8 * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:n])


def _save(fig, path: Path, *, tight: bool = True) -> Path:
    """The figure as PNG bytes, written atomically (io_safety), and closed."""
    import io

    import matplotlib.pyplot as plt

    if tight:
        fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    write_bytes_atomic(path, buffer.getvalue())
    return path


def cdf_figure(flights: FlightTable, result: CampaignStats, metric: str, path: Path) -> Path | None:
    """One panel per (scenario, conditions), one line per controller/allocator, pooled over the sweep points.

    NMPC flights that never ran the fallback are one flight whatever the allocator: drawn once, as
    ``nmpc (no fallback)``; the NMPC flights whose fallback ran keep their allocator's line."""
    if not flights.has(metric):
        return None
    values = flights.values(metric)
    fallback = flights.values("steps_fallback") if flights.has("steps_fallback") else np.ones(len(flights))
    panels: dict[tuple[str, str], dict[str, list[float]]] = {}
    for i, key in enumerate(flights.keys):
        if not flights.ok[i] or not np.isfinite(values[i]) or i in result.nmpc.duplicate_rows:
            continue
        if key.controller == "nmpc" and fallback[i] == 0 and len(flights.spec.allocators) > 1:
            line = "nmpc (no fallback)"
        else:
            line = f"{key.controller}/{key.allocator}"
        panels.setdefault((key.scenario, key.conditions), {}).setdefault(line, []).append(float(values[i]))
    if not panels:
        return None
    chosen = list(panels.items())[:MAX_PANELS]
    fig, axes = _panels(len(chosen))
    styles = ("-", "--", ":", "-.")  # lines of identical flights lie on each other: the dashes show both
    for ax, ((scenario, conditions), lines) in zip(axes, chosen):
        every = np.concatenate([np.asarray(d) for d in lines.values()])
        for number, (line, data) in enumerate(sorted(lines.items())):
            x = np.sort(data)
            ax.step(np.concatenate([[x[0]], x]), np.arange(x.size + 1) / x.size, where="post",
                    linestyle=styles[number % len(styles)], label=f"{line} (n={x.size})")
        if every.min() > 0 and every.max() / every.min() > 100:
            ax.set_xscale("log")
        ax.set_title(f"{Path(scenario).stem}, {conditions}")
        ax.set_xlabel(metric)
        ax.set_ylabel("fraction of flights")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"CDF of {metric}\nper controller, flights that finished", fontsize=10)
    return _save(fig, path)


def heatmap_axes(flights: FlightTable) -> tuple[str, str] | None:
    names = [axis.name for axis in flights.spec.sweep]
    if all(name in names for name in HEATMAP_AXES):
        return HEATMAP_AXES
    return (names[0], names[1]) if len(names) >= 2 else None


def heatmap_figure(flights: FlightTable, result: CampaignStats, metric: str, path: Path) -> Path | None:
    """Median of ``metric`` per sweep point over two axes, a panel per (scenario, controller, allocator, conditions)."""
    axes_names = heatmap_axes(flights)
    if axes_names is None or metric not in result.metrics:
        return None
    x_name, y_name = axes_names
    sweep = {axis.name: axis.values for axis in flights.spec.sweep}
    xs, ys = sweep[x_name], sweep[y_name]
    position = result.metrics.index(metric)
    panels: dict[tuple, np.ndarray] = {}
    for stats in result.cells:
        cell = stats.cell
        point = dict(cell.sweep)
        group = (cell.scenario, cell.controller, cell.allocator, cell.conditions)
        grid = panels.setdefault(group, np.full((len(ys), len(xs)), np.nan))
        # other sweep axes: the panel shows the first of their values
        if any(point[a.name] != a.values[0] for a in flights.spec.sweep if a.name not in axes_names):
            continue
        grid[ys.index(point[y_name]), xs.index(point[x_name])] = stats.metrics[position].median
    chosen = list(panels.items())[:MAX_PANELS]
    fig, axes = _panels(len(chosen))
    finite = np.concatenate([g[np.isfinite(g)] for _, g in chosen]) if chosen else np.array([])
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    image = None
    for ax, ((scenario, controller, allocator, conditions), grid) in zip(axes, chosen):
        image = ax.imshow(grid, origin="lower", aspect="auto", vmin=vmin, vmax=vmax, cmap="viridis")
        ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
        ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
        ax.set_xlabel(x_name)
        ax.set_ylabel(y_name)
        ax.set_title(CellKey(Path(scenario).stem, controller, allocator, conditions, ()).label(), fontsize=9)
        for (r, c), value in np.ndenumerate(grid):
            if np.isfinite(value):
                bright = (value - vmin) / (vmax - vmin) > 0.6 if vmax > vmin else False  # viridis turns yellow
                ax.text(c, r, f"{value:.3g}", ha="center", va="center", fontsize=7, color="k" if bright else "w")
    if image is not None:
        fig.colorbar(image, ax=axes, label=f"median {metric}")
    fig.suptitle(f"median {metric} over {x_name} x {y_name}")
    fig.set_layout_engine("constrained")
    return _save(fig, path, tight=False)
