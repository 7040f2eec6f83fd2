"""Figures of one flight (the paper's Figs. 10-14 and the nozzle commands), from a :class:`FlightLog`.

Every figure has a title naming the scenario and controller, axis labels with units, a legend, and
the non-fully-actuated phases shaded (transition orange, locked grey), so it reads without the code.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ..simulation import FlightLog
from . import save_figure

_MODE_COLOURS = {"transition": ("tab:orange", 0.15), "locked": ("0.5", 0.15)}
_NOZZLE_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red")


def _title(log: FlightLog, what: str) -> str:
    return f"{what} - {log.scenario}, {log.controller}" + (f" ({log.allocator})" if log.controller == "pid" else "")


def shade_modes(ax, log: FlightLog) -> None:
    """Shade the spans of time spent in each non-fully-actuated mode (one legend entry per mode)."""
    modes = np.array(log.mode)
    labelled = set()
    for mode, (colour, alpha) in _MODE_COLOURS.items():
        inside = np.flatnonzero(modes == mode)
        if inside.size == 0:
            continue
        breaks = np.flatnonzero(np.diff(inside) > 1)
        starts = np.concatenate([[inside[0]], inside[breaks + 1]])
        ends = np.concatenate([inside[breaks], [inside[-1]]])
        for a, b in zip(starts, ends):
            ax.axvspan(log.t[a], log.t[b] + log.dt, color=colour, alpha=alpha,
                       label=None if mode in labelled else f"{mode} mode")
            labelled.add(mode)


def _time_panels(log: FlightLog, height: float = 7.0):
    """Three stacked panels over the flight's time, mode spans shaded and a grid on each."""
    fig, axes = plt.subplots(3, 1, figsize=(8, height), sharex=True)
    for ax in axes:
        shade_modes(ax, log)
        ax.grid(alpha=0.3)
    return fig, axes


def _save_time_panels(fig, axes, log: FlightLog, title: str, path: Path, legend_fontsize: float = 8,
                      legend_columns: int = 1) -> Path:
    """Legends, the time label and the title of :func:`_time_panels`' figure, then save it."""
    for ax in axes:
        ax.legend(loc="upper right", fontsize=legend_fontsize, ncol=legend_columns)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(_title(log, title))
    return save_figure(fig, path)


def plot_path_3d(log: FlightLog, path: Path) -> Path:
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*log.position_ref.T, "k--", lw=1.5, label="reference")
    ax.plot(*log.position.T, color="tab:blue", lw=1.5, label="flown")
    ax.scatter(*log.position[0], color="tab:green", s=25, label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    span = np.ptp(np.vstack([log.position, log.position_ref]), axis=0).max() / 2 or 0.1
    centre = np.vstack([log.position, log.position_ref]).mean(axis=0)
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
        setter(c - 1.1 * span, c + 1.1 * span)
    ax.set_title(_title(log, "3D path vs reference (world ENU)"))
    ax.legend(loc="upper left")
    return save_figure(fig, path)


def plot_position_errors(log: FlightLog, path: Path) -> Path:
    error = log.position - log.position_ref
    fig, axes = _time_panels(log)
    for i, (ax, name) in enumerate(zip(axes, "xyz")):
        ax.plot(log.t, error[:, i] * 100, color="tab:blue", label=f"{name} - {name}_ref")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"{name} error [cm]")
    return _save_time_panels(fig, axes, log, "Position error (flown - reference), world axes", path)


def plot_attitude(log: FlightLog, path: Path) -> Path:
    euler, euler_ref = np.degrees(log.euler), np.degrees(log.euler_ref)
    fig, axes = _time_panels(log)
    for i, (ax, name) in enumerate(zip(axes, ("roll", "pitch", "yaw"))):
        ax.plot(log.t, euler_ref[:, i], "k--", lw=1, label=f"{name} reference")
        ax.plot(log.t, euler[:, i], color="tab:blue", label=name)
        ax.set_ylabel(f"{name} [deg]")
    return _save_time_panels(fig, axes, log, "Attitude (roll, pitch, yaw; ZYX)", path)


def plot_nozzles(log: FlightLog, path: Path, thrust_limits: tuple[float, float] | None = None,
                 alpha_max: float | None = None) -> Path:
    u = log.commands
    fig, axes = _time_panels(log, height=8.0)
    panels = [(np.degrees(u[:, 0:4]), "tilt alpha [deg]"), (np.degrees(u[:, 4:8]), "thrust azimuth beta [deg]"),
              (u[:, 8:12], "thrust [N]")]
    for ax, (values, label) in zip(axes, panels):
        for i in range(4):
            ax.plot(log.t, values[:, i], color=_NOZZLE_COLOURS[i], lw=1.2, label=f"nozzle {i + 1}")
        ax.set_ylabel(label)
    if alpha_max is not None:
        axes[0].axhline(np.degrees(alpha_max), color="k", ls=":", lw=1, label="alpha_max")
    if thrust_limits is not None:
        for value, name in zip(thrust_limits, ("T_min", "T_max")):
            axes[2].axhline(value, color="k", ls=":", lw=1, label=name)
    return _save_time_panels(fig, axes, log, "Nozzle commands as applied", path, legend_fontsize=7, legend_columns=3)


def plot_flight(log: FlightLog, out: Path, thrust_limits: tuple[float, float] | None = None,
                alpha_max: float | None = None) -> list[Path]:
    """All four figures into ``out`` (created, never its parent): path_3d.png, position_error.png,
    attitude.png, nozzles.png; each written atomically (save_figure)."""
    out = Path(out)
    out.mkdir(exist_ok=True)
    return [plot_path_3d(log, out / "path_3d.png"), plot_position_errors(log, out / "position_error.png"),
            plot_attitude(log, out / "attitude.png"),
            plot_nozzles(log, out / "nozzles.png", thrust_limits=thrust_limits, alpha_max=alpha_max)]
