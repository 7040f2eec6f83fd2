"""Figures of a perch: the planned approach in 3D with the vehicle drawn at key instants, its time
series, and grasp shapes around an object in the body frame."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ..effectiveness import duct_centres
from ..dynamics import STATE
from ..rotations import euler_from_quat, rotation_from_quat_np
from . import save_figure
from .vehicle import draw_vehicle, nozzle_centreline


def _draw_pipe(ax, pipe, half_length: float = 0.6) -> None:
    axis = pipe.axis
    side = np.cross(axis, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    up = np.cross(side, axis)
    angle, along = np.meshgrid(np.linspace(0, 2 * np.pi, 30), np.linspace(-half_length, half_length, 2))
    points = (pipe.centre[:, None, None] + axis[:, None, None] * along
              + pipe.radius * (side[:, None, None] * np.cos(angle) + up[:, None, None] * np.sin(angle)))
    ax.plot_surface(*points, color="0.6", alpha=0.5, linewidth=0)


def _shape_of(tilts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.linalg.norm(tilts, axis=1), np.arctan2(tilts[:, 1], tilts[:, 0])


def plot_plan_3d(plan, path, perch_position=None, grip=None, instants: int = 4) -> None:
    """The path, the pipe, the vehicle with its nozzle shapes at ``instants`` times, and the perch."""
    problem = plan.problem
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*plan.states[:, STATE.position].T, color="tab:green", lw=1.5, label="planned path")
    _draw_pipe(ax, problem.pipe)
    colours = plt.cm.viridis(np.linspace(0.0, 0.85, instants))
    for colour, k in zip(colours, np.linspace(0, len(plan.tilts), instants).round().astype(int)):
        tilts = plan.tilts[min(k, len(plan.tilts) - 1)] if k > 0 else np.zeros((4, 2))
        alpha, beta_bend = _shape_of(tilts)
        draw_vehicle(ax, problem.params, alpha, beta_bend,
                     rotation=rotation_from_quat_np(plan.states[k, STATE.quaternion]),
                     position=plan.states[k, STATE.position], colour=colour)
        ax.text(*plan.states[k, STATE.position] + [0, 0, 0.08], f"t = {plan.times[k]:.2f} s", fontsize=8)
    if perch_position is not None and grip is not None:
        rotation = rotation_from_quat_np(plan.states[-1, STATE.quaternion])
        draw_vehicle(ax, problem.params, grip.alpha, grip.beta_bend, rotation=rotation, position=perch_position,
                     colour="tab:red")
        ax.text(*np.asarray(perch_position) + [0.1, 0, 0], "perched (grip)", fontsize=8, color="tab:red")
    lows = np.minimum(plan.states[:, STATE.position].min(axis=0), problem.pipe.centre) - 0.2
    highs = np.maximum(plan.states[:, STATE.position].max(axis=0), problem.pipe.centre) + 0.2
    span = float(np.max(highs - lows))
    middle = (lows + highs) / 2
    ax.set_xlim(middle[0] - span / 2, middle[0] + span / 2)
    ax.set_ylim(middle[1] - span / 2, middle[1] + span / 2)
    ax.set_zlim(middle[2] - span / 2, middle[2] + span / 2)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(f"perch approach, minimum {problem.objective}: {plan.duration:.2f} s")
    ax.legend(loc="upper left")
    save_figure(fig, path, dpi=120)


def plot_plan_timeseries(plan, path) -> None:
    problem = plan.problem
    prm, limits = problem.params, problem.limits
    t, x = plan.times, plan.states
    t_in = np.repeat(t, 2)[1:-1]  # inputs are held: draw them as steps

    def held(values):
        return np.repeat(values, 2, axis=0)

    euler = np.degrees(euler_from_quat(x[:, STATE.quaternion]))
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    axes[0, 0].plot(t, x[:, STATE.position], label=["x", "y", "z"])
    axes[0, 0].set_ylabel("position [m]")
    axes[0, 1].plot(t, np.linalg.norm(x[:, STATE.velocity], axis=1), label="speed")
    axes[0, 1].axhline(limits.speed_max, color="k", ls="--", lw=0.8, label="limit")
    axes[0, 1].set_ylabel("speed [m/s]")
    axes[1, 0].plot(t, euler, label=["roll", "pitch", "yaw"])
    for sign in (-1, 1):
        axes[1, 0].axhline(sign * np.degrees(prm.roll_max), color="k", ls="--", lw=0.8)
    axes[1, 0].set_ylabel("attitude [deg]")
    axes[1, 1].plot(t, x[:, STATE.angular_velocity], label=["wx", "wy", "wz"])
    for sign in (-1, 1):
        axes[1, 1].axhline(sign * limits.rate_max, color="k", ls="--", lw=0.8)
    axes[1, 1].set_ylabel("body rate [rad/s]")
    axes[2, 0].plot(t_in, held(plan.thrusts), label=[f"T{i}" for i in range(1, 5)])
    for bound in (prm.thrust_min, prm.thrust_max):
        axes[2, 0].axhline(bound, color="k", ls="--", lw=0.8)
    axes[2, 0].set_ylabel("thrust [N]")
    axes[2, 1].plot(t_in, held(np.degrees(np.linalg.norm(plan.tilts, axis=2))), label=[f"alpha{i}" for i in range(1, 5)])
    axes[2, 1].axhline(np.degrees(prm.alpha_max), color="k", ls="--", lw=0.8)
    axes[2, 1].set_ylabel("nozzle bend [deg]")
    for ax in axes.ravel():
        ax.legend(fontsize=7, loc="best")
        ax.grid(alpha=0.3)
    for ax in axes[2]:
        ax.set_xlabel("t [s]")
    save_figure(fig, path, dpi=120)


def plot_grasp_side_view(params, grasp, obj_outline, path, title: str = "") -> None:
    """Body-frame side view (y-z) of the pre-grasp, grasp and grip nozzle arcs over an object outline."""
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(*obj_outline, color="0.4", lw=2, label="object")
    centres = duct_centres(params)
    for shape, colour, label in ((grasp.pre_grasp, "tab:orange", "pre-grasp"), (grasp.grasp, "tab:blue", "grasp"),
                                 (grasp.grip, "tab:red", "grip")):
        for i in range(4):
            arc = nozzle_centreline(shape.alpha[i], shape.beta_bend[i], shape.s[i], centres[i])
            ax.plot(arc[:, 1], arc[:, 2], color=colour, lw=2, label=label if i == 0 else None)
    ax.plot([-params.arm_length, params.arm_length], [0, 0], color="k", lw=3, label="body")
    ax.set_aspect("equal")
    ax.set_xlabel("y body [m]")
    ax.set_ylabel("z body [m]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    save_figure(fig, path, dpi=120)


def plot_flight(log, trajectory, contact_force, path) -> None:
    """The flown perch: height against the reference with the phases shaded, thrusts, nozzle bends, contact force."""
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    t = log.t
    axes[0].plot(t, log.position[:, 2], label="z flown")
    axes[0].plot(t, log.position_ref[:, 2], "--", label="z reference")
    axes[0].axhline(trajectory.perch[2], color="tab:red", lw=0.8, ls=":", label="perch height")
    axes[0].set_ylabel("z [m]")
    axes[1].plot(t, log.commands[:, 8:12], label=[f"T{i}" for i in range(1, 5)])
    axes[1].set_ylabel("thrust [N]")
    axes[2].plot(t, np.degrees(log.commands[:, 0:4]), label=[f"alpha{i}" for i in range(1, 5)])
    axes[2].set_ylabel("tilt command [deg]")
    axes[3].plot(t, contact_force, color="k", label="|pipe force|")
    axes[3].set_ylabel("contact [N]")
    axes[3].set_xlabel("t [s]")
    shades = plt.cm.Pastel1(np.linspace(0, 1, len(trajectory.phases)))
    for ax in axes:
        for shade, phase in zip(shades, trajectory.phases):
            ax.axvspan(phase.start, phase.end, color=shade, alpha=0.5, lw=0)
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
    for phase in trajectory.phases:
        axes[0].text((phase.start + phase.end) / 2, axes[0].get_ylim()[1], phase.name, ha="center", va="bottom",
                     fontsize=7, rotation=30)
    save_figure(fig, path, dpi=120)


def plot_flight_3d(log, trajectory, params, path, pipe) -> None:
    """Left: the flown path. Right: close to the pipe, the vehicle with its commanded nozzle shapes
    open above the pipe (end of ``open``) and gripping it (end of ``perched``)."""
    fig = plt.figure(figsize=(13, 6))
    whole = fig.add_subplot(1, 2, 1, projection="3d")
    whole.plot(*log.position.T, color="tab:green", lw=1.2, label="flown path")
    _draw_pipe(whole, pipe, half_length=0.4)
    lows, highs = log.position.min(axis=0) - 0.15, log.position.max(axis=0) + 0.15
    span, middle = float(np.max(highs - lows)), (lows + highs) / 2
    close = fig.add_subplot(1, 2, 2, projection="3d")
    _draw_pipe(close, pipe, half_length=0.2)
    close.plot(*log.position.T, color="tab:green", lw=1.0)
    for name, colour, side in (("open", "tab:orange", 0.12), ("perched", "tab:red", -0.12)):
        phase = next(p for p in trajectory.phases if p.name == name)
        k = min(int(np.searchsorted(log.t, phase.end - 1e-9)) - 1, len(log.t) - 1)
        u = log.commands[k]
        draw_vehicle(close, params, u[0:4], u[4:8] + np.pi,
                     rotation=rotation_from_quat_np(log.state[k, STATE.quaternion]),
                     position=log.state[k, STATE.position], colour=colour)
        close.text(*log.state[k, STATE.position] + [0.0, side, 0.03], f"{name}, t = {log.t[k]:.1f} s", fontsize=8,
                   color=colour)
    for ax, centre, size in ((whole, middle, span), (close, trajectory.perch, 0.4)):
        for setter, m in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
            setter(m - size / 2, m + size / 2)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
    whole.set_title("flown perch")
    close.set_title("at the pipe: open (pre-grasp) and perched (grip)")
    whole.legend(loc="upper left")
    save_figure(fig, path, dpi=120)
