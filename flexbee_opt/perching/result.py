"""One perching plan: the trajectory on the shooting grid, the plant commands and the solve stats."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..control.base import Mode, Reference
from ..dynamics import STATE
from ..rotations import euler_from_quat
from ..shapes import NozzleShape
from .problem import PerchProblem

STATE_COLUMNS = ("x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz")


def commands_from_tilts(tilts: np.ndarray, thrust: np.ndarray) -> np.ndarray:
    """Plant input [alpha(4), beta(4), thrust(4)] from tilt vectors (4 x 2): beta = bend azimuth + pi."""
    alpha = np.linalg.norm(tilts, axis=1)
    beta = np.arctan2(-tilts[:, 1], -tilts[:, 0])  # thrust azimuth, opposite the bend
    beta = np.where(alpha > 1e-12, beta, 0.0)
    return np.concatenate([alpha, beta, thrust])


@dataclass(frozen=True)
class PerchPlan:
    """The solution of a :class:`PerchProblem`, or the solver's last iterate when ``success`` is False.

    ``times`` (N+1) [s], ``states`` (N+1 x 13), ``tilts`` (N x 4 x 2) and ``thrusts`` (N x 4) held
    over each interval; ``commands`` (N x 12) the same inputs as plant commands. ``status`` is the
    solver's return status; ``message`` explains a failure; ``max_violation`` is the largest
    constraint violation at the returned point (nodes and RK4 sub-steps).
    """

    problem: PerchProblem
    success: bool
    status: str
    message: str
    times: np.ndarray
    states: np.ndarray
    tilts: np.ndarray
    thrusts: np.ndarray
    objective_value: float
    solve_time: float
    iterations: int
    max_violation: float

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def commands(self) -> np.ndarray:
        return np.array([commands_from_tilts(self.tilts[k], self.thrusts[k]) for k in range(len(self.thrusts))])

    @property
    def energy(self) -> float:
        """Integral of sum T_i^1.5 [N^1.5 s] (induced power up to the constant 1/sqrt(2 rho A))."""
        return float(np.sum(np.diff(self.times) * np.sum(self.thrusts ** 1.5, axis=1)))

    def interval(self, t: float) -> int:
        return int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.thrusts) - 1))

    def reference(self, t: float) -> Reference:
        """A Trajectory: the planned state at ``t`` (linear between nodes), its scheduled nozzle shape."""
        t = float(np.clip(t, self.times[0], self.times[-1]))
        state = np.array([np.interp(t, self.times, self.states[:, j]) for j in range(self.states.shape[1])])
        k = self.interval(t)
        velocity = self.states[:, STATE.velocity]
        acceleration = (velocity[k + 1] - velocity[k]) / (self.times[k + 1] - self.times[k])
        command = commands_from_tilts(self.tilts[k], self.thrusts[k])
        quaternion = state[STATE.quaternion] / np.linalg.norm(state[STATE.quaternion])
        return Reference(position=state[STATE.position], velocity=state[STATE.velocity], acceleration=acceleration,
                         attitude=quaternion, angular_velocity=state[STATE.angular_velocity], mode=Mode.FULLY_ACTUATED,
                         nozzle_shape=NozzleShape(alpha=command[0:4], beta=command[4:8]))

    def write_csv(self, path: str | Path) -> None:
        """plan.csv: one row a node; SI units, radians; the inputs held from that node (last row repeats).

        Written atomically (io_safety.AtomicFile): an error leaves no partial file under ``path``."""
        from ..io_safety import AtomicFile

        commands = self.commands
        euler = euler_from_quat(self.states[:, STATE.quaternion])
        header = ["t", *STATE_COLUMNS, "roll", "pitch", "yaw", *[f"alpha{i}" for i in range(1, 5)],
                  *[f"beta{i}" for i in range(1, 5)], *[f"thrust{i}" for i in range(1, 5)]]
        with AtomicFile(Path(path), newline="") as stream:
            writer = csv.writer(stream)
            writer.writerow(header)
            for k, t in enumerate(self.times):
                u = commands[min(k, len(commands) - 1)]
                writer.writerow([f"{t:.6f}", *(f"{v:.9g}" for v in self.states[k]), *(f"{v:.9g}" for v in euler[k]),
                                 *(f"{v:.9g}" for v in u)])

    def summary(self) -> dict:
        euler = euler_from_quat(self.states[:, STATE.quaternion])
        return {
            "success": bool(self.success), "status": self.status, "message": self.message,
            "objective": self.problem.objective, "objective_value": float(self.objective_value),
            "duration_s": self.duration, "energy_N1.5s": self.energy, "solve_time_s": float(self.solve_time),
            "iterations": int(self.iterations), "max_constraint_violation": float(self.max_violation),
            "nodes": int(self.problem.nodes), "substeps": int(self.problem.substeps),
            "max_tilt_deg": float(np.degrees(np.max(np.linalg.norm(self.tilts, axis=2)))),
            "max_thrust_N": float(np.max(self.thrusts)), "min_thrust_N": float(np.min(self.thrusts)),
            "max_roll_deg": float(np.degrees(np.max(np.abs(euler[:, 0])))),
            "max_pitch_deg": float(np.degrees(np.max(np.abs(euler[:, 1])))),
            "max_speed_m_s": float(np.max(np.linalg.norm(self.states[:, STATE.velocity], axis=1))),
            "max_rate_rad_s": float(np.max(np.abs(self.states[:, STATE.angular_velocity]))),
            "final_position_error_m": float(np.linalg.norm(self.states[-1, STATE.position]
                                                           - self.problem.target_position)),
            "yaw_change_deg": float(math.degrees(euler[-1, 2] - euler[0, 2])),
        }
