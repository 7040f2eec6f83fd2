"""Figures of merit of one flight, computed from its log (the same numbers from log.csv read back).

- ``rmse_position_m``: root mean square of |p - p_ref| over every logged step.
- ``max_attitude_error_deg``: largest rotation angle between the attitude and the reference attitude.
- ``max_altitude_error_m``: largest |z - z_ref|.
- ``max_altitude_error_after_switch_m``: the same from the first mode switch on (through the
  transition, the locked phase and the return); None when the run never leaves full actuation.
- ``solve_time_ms``: {median, p99, max} of the controller's reported solve time per step.
- counts of steps whose status was not ``ok`` and of steps the actuators saturated.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .rotations import quat_error_angle
from .simulation import FlightLog


@dataclass(frozen=True)
class SolveTimes:
    median: float
    p99: float
    max: float


@dataclass(frozen=True)
class FlightMetrics:
    scenario: str
    controller: str
    allocator: str
    duration_s: float
    steps: int
    rmse_position_m: float
    max_position_error_m: float
    max_attitude_error_deg: float
    max_altitude_error_m: float
    max_altitude_error_after_switch_m: float | None
    solve_time_ms: SolveTimes
    steps_not_ok: int
    steps_fallback: int
    steps_saturated: int
    mode_switches: list
    wall_time_s: float
    wall_time_per_simulated_s: float
    conditions: str = "ideal"  # the conditions preset (flexbee_opt.conditions)
    seed: int = 0
    estimator: dict = field(default_factory=dict)  # estimate error RMS and NEES consistency, when estimated

    def to_dict(self) -> dict:
        return asdict(self)


def compute_metrics(log: FlightLog) -> FlightMetrics:
    if len(log.t) == 0:
        raise ValueError("the log has no rows")
    error = log.position - log.position_ref
    distance = np.linalg.norm(error, axis=1)
    attitude = quat_error_angle(log.quaternion, log.attitude_ref)
    altitude = np.abs(error[:, 2])
    switched = np.flatnonzero(np.array(log.mode) != log.mode[0])
    after = float(altitude[switched[0]:].max()) if switched.size else None
    solve_ms = log.solve_time * 1e3
    switches = [{"t": e.t, "from": None if e.previous is None else e.previous.value, "to": e.mode.value,
                 "controller": e.controller} for e in log.events if e.previous is not None]
    simulated = log.simulated_time
    return FlightMetrics(
        scenario=log.scenario, controller=log.controller, allocator=log.allocator, duration_s=simulated,
        steps=len(log.t), rmse_position_m=float(np.sqrt(np.mean(distance ** 2))),
        max_position_error_m=float(distance.max()), max_attitude_error_deg=float(np.degrees(attitude.max())),
        max_altitude_error_m=float(altitude.max()), max_altitude_error_after_switch_m=after,
        solve_time_ms=SolveTimes(median=float(np.median(solve_ms)), p99=float(np.percentile(solve_ms, 99)),
                                 max=float(solve_ms.max())),
        steps_not_ok=int(sum(s != "ok" for s in log.status)),
        steps_fallback=int(sum(s.startswith("fallback") for s in log.status)),
        steps_saturated=int(log.saturated.sum()), mode_switches=switches, wall_time_s=log.wall_time,
        wall_time_per_simulated_s=log.wall_time / simulated if simulated > 0 else 0.0,
        conditions=log.conditions, seed=log.seed,
        estimator=log.conditions_log.summary() if log.conditions_log is not None else {})
