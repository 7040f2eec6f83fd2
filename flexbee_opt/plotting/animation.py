"""An animated GIF of one flight, from its ``log.csv``: the vehicle with its nozzle shapes, the reference, the estimate.

Left: the 3D scene, the vehicle drawn at its true pose with each nozzle bent as the log's alpha/beta command it
(beta is the thrust azimuth; the bend is opposite, docs/conventions.md section 3) and its thrust arrows, the path
flown so far (true), the reference path (whole flight, dashed) and the estimate the controller read (x_est..). Right:
the tracking error |p - p_ref| and the estimation error |p_est - p| over time, with a cursor. Drawn by
matplotlib.animation with the Pillow writer; the GIF carries a comment (:data:`GIF_COMMENT`) so that a later run
recognises its own file and overwrites nothing else.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter

from ..io_safety import atomic_path
from ..params import FlexbeeParams
from ..rotations import rotation_from_quat_np
from .vehicle import draw_vehicle

#: The GIF comment that marks a file written by :func:`animate_flight` (and so safe for it to overwrite).
GIF_COMMENT = b"flexbee animate"


@dataclass(frozen=True)
class FlightFrames:
    """The columns of a log.csv an animation needs (SI units, radians, world ENU)."""

    t: np.ndarray
    position: np.ndarray  # (n, 3)
    quaternion: np.ndarray  # (n, 4)
    position_ref: np.ndarray  # (n, 3)
    position_est: np.ndarray | None  # (n, 3); None for logs without the estimate columns
    alpha: np.ndarray  # (n, 4)
    beta: np.ndarray  # (n, 4): thrust azimuth
    thrust: np.ndarray  # (n, 4)
    mode: list[str]

    def until(self, t_end: float | None) -> FlightFrames:
        """The rows up to ``t_end`` [s] (all of them when None)."""
        if t_end is None:
            return self
        keep = self.t <= t_end + 1e-9
        if keep.sum() < 2:
            raise ValueError(f"--until {t_end} s keeps fewer than 2 rows of a flight from t = {self.t[0]} s")
        n = int(keep.sum())
        return FlightFrames(t=self.t[:n], position=self.position[:n], quaternion=self.quaternion[:n],
                            position_ref=self.position_ref[:n],
                            position_est=None if self.position_est is None else self.position_est[:n],
                            alpha=self.alpha[:n], beta=self.beta[:n], thrust=self.thrust[:n], mode=self.mode[:n])

    @classmethod
    def read(cls, path: Path) -> FlightFrames:
        with open(path, newline="") as handle:
            reader = csv.DictReader(handle)
            rows = list(reader)
            header = reader.fieldnames or []
        needed = (["t", "x", "y", "z", "qw", "qx", "qy", "qz", "x_ref", "y_ref", "z_ref", "mode"]
                  + [f"{n}{i}" for n in ("alpha", "beta", "thrust") for i in range(1, 5)])
        missing = [c for c in needed if c not in header]
        if missing:
            raise ValueError(f"{path}: not a flexbee flight log, missing columns {', '.join(missing)}")
        if len(rows) < 2:
            raise ValueError(f"{path}: needs at least 2 rows to animate, has {len(rows)}")

        def cols(names):
            try:
                return np.array([[float(r[n]) for n in names] for r in rows])
            except ValueError as error:
                raise ValueError(f"{path}: a non-numeric value in {', '.join(names)} ({error})") from None

        estimate = cols(["x_est", "y_est", "z_est"]) if {"x_est", "y_est", "z_est"} <= set(header) else None
        return cls(t=cols(["t"])[:, 0], position=cols(["x", "y", "z"]), quaternion=cols(["qw", "qx", "qy", "qz"]),
                   position_ref=cols(["x_ref", "y_ref", "z_ref"]), position_est=estimate,
                   alpha=cols([f"alpha{i}" for i in range(1, 5)]), beta=cols([f"beta{i}" for i in range(1, 5)]),
                   thrust=cols([f"thrust{i}" for i in range(1, 5)]), mode=[r["mode"] for r in rows])


def is_own_animation(path: Path) -> bool:
    """Whether ``path`` is a GIF this module wrote (its comment says so)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            return image.format == "GIF" and image.info.get("comment", b"").startswith(GIF_COMMENT)
    except (OSError, UnidentifiedImageError):
        return False


class _CommentedPillowWriter(PillowWriter):
    """matplotlib's Pillow writer, with the GIF comment that marks the file as ours."""

    def __init__(self, *args, comment: bytes = GIF_COMMENT, **kwargs):
        super().__init__(*args, **kwargs)
        self.comment = comment

    def finish(self):
        self._frames[0].save(self.outfile, save_all=True, append_images=self._frames[1:],
                             duration=int(1000 / self.fps), loop=0, comment=self.comment, optimize=True)




def frame_rows(t: np.ndarray, fps: float, speed: float = 1.0) -> np.ndarray:
    """Log rows shown, one a frame: every 1 / (fps / speed) seconds of flight, the last row included."""
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"speed must be a positive number, got {speed!r}")
    times = np.arange(t[0], t[-1], speed / fps)
    rows = np.unique(np.searchsorted(t, times - 1e-9, side="left").clip(0, len(t) - 1))  # 1e-9: round-off of t
    return rows if rows[-1] == len(t) - 1 else np.append(rows, len(t) - 1)


def draw_pipe(ax, pipe, half_length: float, points: int = 24) -> None:
    """A perch's pipe (:class:`~flexbee_opt.contact.Pipe`) as a cylinder of ``2 half_length`` about its centre."""
    axis = np.asarray(pipe.axis, dtype=float) / np.linalg.norm(pipe.axis)
    side = np.cross(axis, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    up = np.cross(side, axis)
    angle, along = np.meshgrid(np.linspace(0, 2 * np.pi, points), np.array([-half_length, half_length]))
    surface = (np.asarray(pipe.centre, dtype=float)[:, None, None] + axis[:, None, None] * along
               + pipe.radius * (side[:, None, None] * np.cos(angle) + up[:, None, None] * np.sin(angle)))
    ax.plot_surface(*surface, color="0.6", alpha=0.5, linewidth=0)


def animate_flight(log_csv: Path, out: Path, *, params: FlexbeeParams | None = None, fps: float = 10.0,
                   dpi: int = 60, speed: float = 1.0, title: str = "", until: float | None = None, pipe=None) -> int:
    """Write the GIF of the flight in ``log_csv`` to ``out`` (atomically); return the number of frames.

    Refuses (``FileExistsError``) to replace an existing file it did not write. ``speed``: flight seconds per
    second of GIF (2: twice as fast); ``until``: the last flight second shown (the scene's bounds are those of the
    rows shown); ``pipe``: a perch's :class:`~flexbee_opt.contact.Pipe` to draw (it is not in the log).
    """
    out = Path(out)
    if out.suffix.lower() != ".gif":
        raise ValueError(f"the animation is a GIF: --out must end in .gif, got {out}")
    if out.exists() and not (out.is_file() and is_own_animation(out)):
        raise FileExistsError(f"{out} exists and is not an animation this command wrote; refusing to overwrite it")
    if not out.parent.is_dir():
        raise ValueError(f"the folder of {out} does not exist")
    frames = FlightFrames.read(Path(log_csv)).until(until)
    params = params if params is not None else FlexbeeParams()
    rows = frame_rows(frames.t, fps, speed)

    fig = plt.figure(figsize=(9.0, 4.5))
    scene = fig.add_subplot(1, 2, 1, projection="3d")
    errors = fig.add_subplot(1, 2, 2)
    points = np.vstack([frames.position, frames.position_ref])
    centre = 0.5 * (points.max(axis=0) + points.min(axis=0))
    half = max(0.5 * float(np.max(points.max(axis=0) - points.min(axis=0))), 0.25) + 0.15
    true_error = np.linalg.norm(frames.position - frames.position_ref, axis=1) * 100
    errors.plot(frames.t, true_error, color="tab:blue", label="true |p - p_ref|")
    if frames.position_est is not None:
        estimate_error = np.linalg.norm(frames.position_est - frames.position, axis=1) * 100
        errors.plot(frames.t, estimate_error, color="tab:green", ls="--", label="estimate error |p_est - p|")
    errors.set_xlabel("t [s]")
    errors.set_ylabel("position error [cm]")
    errors.set_yscale("symlog", linthresh=1.0)
    errors.grid(alpha=0.3)
    errors.legend(loc="upper left", fontsize=7)
    cursor = errors.axvline(frames.t[0], color="k", lw=1)
    fig.suptitle(title or Path(log_csv).parent.name, fontsize=10)
    fig.subplots_adjust(left=0.02, right=0.97, wspace=0.3)

    def draw(k: int):
        scene.cla()
        if pipe is not None:
            draw_pipe(scene, pipe, half)
        scene.plot(*frames.position_ref.T, color="0.4", ls="--", lw=1, label="reference")
        scene.plot(*frames.position[:k + 1].T, color="tab:blue", lw=1.5, label="flown (true)")
        if frames.position_est is not None:
            scene.plot(*frames.position_est[:k + 1].T, color="tab:green", lw=1, alpha=0.8, label="estimate")
        draw_vehicle(scene, params, frames.alpha[k], frames.beta[k] - np.pi, rotation=rotation_from_quat_np(
            frames.quaternion[k]), position=frames.position[k], thrust=frames.thrust[k])
        scene.set_xlim(centre[0] - half, centre[0] + half)
        scene.set_ylim(centre[1] - half, centre[1] + half)
        scene.set_zlim(centre[2] - half, centre[2] + half)
        scene.set_xlabel("x [m]", fontsize=8)
        scene.set_ylabel("y [m]", fontsize=8)
        scene.set_zlabel("z [m]", fontsize=8)
        scene.tick_params(labelsize=6)
        scene.set_title(f"t = {frames.t[k]:.2f} s, {frames.mode[k]}", fontsize=9)
        scene.legend(loc="upper left", fontsize=6)
        cursor.set_xdata([frames.t[k], frames.t[k]])
        return ()

    animation = FuncAnimation(fig, draw, frames=list(rows), blit=False, repeat=False)
    try:
        with atomic_path(out, suffix=".gif") as temporary:
            animation.save(str(temporary), writer=_CommentedPillowWriter(fps=fps), dpi=dpi)
    finally:
        plt.close(fig)
    return len(rows)
