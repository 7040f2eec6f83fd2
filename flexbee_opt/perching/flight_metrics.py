"""Figures of merit of one flown perch, from its log (the ``flexbee simulate`` log of the perch scenario).

``success`` needs all three: perched within the tolerance of the perch pose through the whole hold
(measured across the pipe: the offset along its axis is free), back within the tolerance of the target
at the end, and no touch of the pipe in free flight (approach, open, restore, hover).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..rotations import quat_error_angle
from ..simulation import FlightLog

if TYPE_CHECKING:
    from .flight import PerchTrajectory


@dataclass(frozen=True)
class PerchFlightMetrics:
    """One perch's figures (SI; errors in metres, angles in degrees); ``reason``: why it failed, or ``ok``."""

    success: bool
    reason: str
    time_to_perch_s: float | None
    perched_position_error_m: float
    perched_drift_m: float
    final_hover_error_m: float
    max_attitude_error_deg: float
    max_attitude_error_in_flight_deg: float
    max_contact_force_in_flight_N: float
    wall_time_s: float

    def as_dict(self) -> dict:
        return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in self.__dict__.items()}


def perch_metrics(log: FlightLog, trajectory: PerchTrajectory, phases: np.ndarray, contact_force: np.ndarray,
                  perch_tolerance: float, hover_tolerance: float, failure: str = "") -> PerchFlightMetrics:
    """The metrics of a flown perch from its log, the phase of each row and the pipe's force [N] at each row;
    ``failure``: why the run ended early ("" when it did not)."""
    perched = phases == "perched"
    if not perched.any():
        attitude = np.degrees(quat_error_angle(log.quaternion, log.attitude_ref))
        return PerchFlightMetrics(
            success=False, reason=failure or "never perched", time_to_perch_s=None, perched_position_error_m=np.inf,
            perched_drift_m=np.inf, final_hover_error_m=float(np.linalg.norm(log.position[-1] - trajectory.target)),
            max_attitude_error_deg=float(np.max(attitude)), max_attitude_error_in_flight_deg=float(np.max(attitude)),
            max_contact_force_in_flight_N=float(np.max(contact_force)), wall_time_s=log.wall_time)
    # Relative to the pipe: where along its (endless) axis the vehicle sits does not matter.
    axis = trajectory.plan.problem.pipe.axis
    offset = log.position - trajectory.perch
    error_to_perch = np.linalg.norm(offset - np.outer(offset @ axis, axis), axis=1)
    perched_error = float(np.max(error_to_perch[perched]))
    drift = float(np.linalg.norm(log.position[perched][-1] - log.position[perched][0]))
    # Time to perch: the first moment from which the vehicle stays within tolerance of the perch until
    # the end of the hold (it settles during the grip).
    holding = np.flatnonzero((phases == "grip") | perched)
    inside = error_to_perch[holding] < perch_tolerance
    settled = None
    if inside[-1]:
        outside = np.flatnonzero(~inside)
        settled = float(log.t[holding[outside[-1] + 1]]) if outside.size else float(log.t[holding[0]])
    final_error = float(np.linalg.norm(log.position[-1] - trajectory.target))
    attitude = np.degrees(quat_error_angle(log.quaternion, log.attitude_ref))
    flying = np.isin(phases, ("approach", "open", "descend", "align", "climb", "restore", "hover"))
    free = np.isin(phases, ("approach", "open", "restore", "hover"))
    touching_in_flight = float(np.max(contact_force[free])) if free.any() else 0.0
    reasons = [failure] if failure else []
    if perched_error >= perch_tolerance:
        reasons.append(f"left the perch by {perched_error:.3f} m during the hold")
    if final_error >= hover_tolerance:
        reasons.append(f"ended {final_error:.3f} m from the target after take-off")
    if touching_in_flight > 1e-3:
        reasons.append(f"touched the pipe in free flight ({touching_in_flight:.2f} N)")
    return PerchFlightMetrics(
        success=not reasons, reason="; ".join(reasons) or "ok", time_to_perch_s=settled,
        perched_position_error_m=perched_error, perched_drift_m=drift, final_hover_error_m=final_error,
        max_attitude_error_deg=float(np.max(attitude)), max_attitude_error_in_flight_deg=float(np.max(attitude[flying])),
        max_contact_force_in_flight_N=touching_in_flight, wall_time_s=log.wall_time)
