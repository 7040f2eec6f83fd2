"""Figures of attainable-set slices: what the SOCP says is attainable, and what each allocator meets.

One panel per allocator over the same grid. Cell colours: green = attainable and met by the
allocator (within the wrench tolerance and the limits); grey = attainable but not met; yellow =
ambiguous (decided by T_min, see analysis.attainable), olive when an allocator meets it (so it was
attainable: ``exact`` uses the true T_min bound); white = unattainable; red = met although the SOCP
says unattainable (only possible within the tolerances at the rim, or under the exact model).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.patches import Patch

from ..analysis.attainable import Verdict
from ..analysis.demand_sets import WrenchSlice
from . import save_figure

_COLOURS = ("white", "#f3e08a", "0.82", "tab:green", "tab:olive", "tab:red")
_LABELS = ("unattainable", "ambiguous", "attainable, not met", "attainable, met", "ambiguous, met",
           "met, SOCP says not")
_DEFAULT_AXES = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")


def slice_categories(verdicts: np.ndarray, reached: np.ndarray) -> np.ndarray:
    """Integer category per cell (index into the colours above)."""
    attainable = verdicts == Verdict.ATTAINABLE.value
    ambiguous = verdicts == Verdict.AMBIGUOUS.value
    category = np.where(ambiguous, np.where(reached, 4, 1), 0)
    category = np.where(attainable, np.where(reached, 3, 2), category)
    return np.where(~attainable & ~ambiguous & reached, 5, category)


def slice_figure(grid: WrenchSlice, reached: dict[str, np.ndarray], axis_names=_DEFAULT_AXES, columns: int | None = None):
    """Matplotlib figure: one panel per allocator label in ``reached`` (bool grids shaped like the slice)."""
    labels = list(reached)
    if not labels:
        raise ValueError("reached must name at least one allocator")
    columns = int(np.ceil(np.sqrt(len(labels)))) if columns is None else min(columns, len(labels))
    rows = int(np.ceil(len(labels) / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(3.6 * columns, 3.4 * rows + 0.6), squeeze=False,
                             sharex=True, sharey=True)
    cmap = ListedColormap(_COLOURS)
    norm = BoundaryNorm(np.arange(len(_COLOURS) + 1) - 0.5, cmap.N)
    units = [("N" if k < 3 else "N m") for k in range(6)]
    attainable = (grid.verdicts == Verdict.ATTAINABLE.value).astype(float)
    for ax, label in zip(axes.flat, labels):
        ax.pcolormesh(grid.first, grid.second, slice_categories(grid.verdicts, reached[label]), cmap=cmap, norm=norm,
                      shading="nearest")
        if 0 < attainable.sum() < attainable.size:
            ax.contour(grid.first, grid.second, attainable, levels=[0.5], colors="k", linewidths=0.8)
        met_share = reached[label][attainable > 0].mean() if attainable.any() else 0.0
        ax.set_title(f"{label}: {100 * met_share:.0f} % met", fontsize=10)
    for ax in axes.flat[len(labels):]:
        ax.set_visible(False)
    i, j = grid.axes
    for ax in axes[-1]:
        ax.set_xlabel(f"{axis_names[i]} [{units[i]}]")
    for ax in axes[:, 0]:
        ax.set_ylabel(f"{axis_names[j]} [{units[j]}]")
    fig.legend(handles=[Patch(facecolor=c, edgecolor="0.5", label=t) for c, t in zip(_COLOURS, _LABELS)],
               loc="lower center", ncol=len(_COLOURS) if columns > 2 else 3, fontsize=7, frameon=False)
    fig.suptitle(f"{grid.name}: SOCP attainable set (black outline) and what each allocator meets", fontsize=11)
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    return fig


def save_slice_figure(grid: WrenchSlice, reached: dict[str, np.ndarray], path: Path, axis_names=_DEFAULT_AXES) -> Path:
    fig = slice_figure(grid, reached, axis_names)
    return save_figure(fig, path, tight=False)
