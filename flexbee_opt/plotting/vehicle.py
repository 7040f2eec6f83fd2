"""3D drawing of Flexbee with its four bent nozzles, from the SVPN forward kinematics."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .. import svpn
from ..effectiveness import duct_centres
from ..params import FlexbeeParams
from . import save_figure


def nozzle_centreline(alpha: float, beta_bend: float, s: float, centre, points: int = 30) -> np.ndarray:
    """Points (n x 3, body axes) along a nozzle's arc: the arc up to length sigma bends by alpha sigma / s."""
    sigmas = np.linspace(0.0, s, points)
    tilt = np.array(svpn.tilt_vector(alpha, beta_bend)).ravel()
    return np.array([np.array(svpn.tip_position(tilt * sg / s, sg, centre)).ravel() for sg in sigmas])


def draw_vehicle(ax, params: FlexbeeParams, alpha, beta_bend, s=None, rotation=None, position=None,
                 thrust=None, colour: str = "tab:blue") -> None:
    """Draw the body cross, the ducts and the nozzles on a 3D axis, optionally posed in the world."""
    rotation = np.eye(3) if rotation is None else np.asarray(rotation)
    position = np.zeros(3) if position is None else np.asarray(position)
    lengths = np.full(4, params.nozzle_length) if s is None else np.asarray(s)

    def world(points):
        return np.atleast_2d(points) @ rotation.T + position

    centres = duct_centres(params)
    for i in range(4):
        arm = world(np.vstack([np.zeros(3), centres[i]]))
        ax.plot(*arm.T, color="0.3", lw=2)
        angle = np.linspace(0, 2 * np.pi, 40)
        ring = world(centres[i] + 0.03 * np.column_stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)]))
        ax.plot(*ring.T, color="0.5", lw=1)
        line = world(nozzle_centreline(alpha[i], beta_bend[i], lengths[i], centres[i]))
        ax.plot(*line.T, color=colour, lw=3)
        ax.text(*world(centres[i] + [0, 0, 0.02])[0], f"{i + 1}", fontsize=8)
        if thrust is not None:
            # The thrust pushes the body at the duct: draw it there, 1 cm per newton.
            u = np.array(svpn.thrust_direction(alpha[i], beta_bend[i] - np.pi)).ravel()
            ax.quiver(*world(centres[i])[0], *(rotation @ u * 0.01 * thrust[i]), color="tab:red", lw=1)


def plot_nozzle_shapes(params: FlexbeeParams, cases, path) -> None:
    """One 3D panel per (title, alpha[4], beta_bend[4], thrust[4]) case, saved to ``path``."""
    fig = plt.figure(figsize=(5 * len(cases), 5))
    for k, (title, alpha, beta_bend, thrust) in enumerate(cases):
        ax = fig.add_subplot(1, len(cases), k + 1, projection="3d")
        draw_vehicle(ax, params, alpha, beta_bend, thrust=thrust)
        ax.set_title(title)
        ax.set_xlabel("x body [m]")
        ax.set_ylabel("y body [m]")
        ax.set_zlabel("z body [m]")
        ax.set_xlim(-0.2, 0.2)
        ax.set_ylim(-0.2, 0.2)
        ax.set_zlim(-0.2, 0.1)
        ax.set_box_aspect((1, 1, 0.75))
    save_figure(fig, path, dpi=120)
