"""Figures of merit of one flight, computed from its log (the same numbers from log.csv read back).

- ``rmse_position_m``: root mean square of |p - p_ref| over every logged step.
- ``max_attitude_error_deg``: largest rotation angle between the attitude and the reference attitude.
- ``max_altitude_error_m``: largest |z - z_ref|.
- ``max_altitude_error_after_switch_m``: the same from the first mode switch on (through the
  transition, the locked phase and the return); None when the run never leaves full actuation.
- ``solve_time_ms``: {median, p99, max} of the controller's reported solve time per step.
- counts of steps whose status was not ``ok`` and of steps the actuators saturated.

Apart from :class:`FlightMetrics` (a field there would change the metrics.json contract of every flight):
:func:`body_rate_band_power`, the body-rate power in a frequency band after the last return to full actuation
(issue 13's oscillation target, ``flexbee bench nmpc-rate-power``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .control.base import Mode
from .dynamics import STATE
from .rotations import quat_error_angle
from .simulation import FlightLog

#: Welch segment of the band power [samples]: 1.28 s at 50 Hz, 0.78 Hz bins (the scratch measurement's choice)
RATE_POWER_SEGMENT = 64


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


def last_return_to_full_actuation(log: FlightLog) -> float:
    """Time [s] of the first fully actuated row after the last row in another mode (ValueError if none)."""
    fully = np.array([mode == Mode.FULLY_ACTUATED.value for mode in log.mode])
    other = np.flatnonzero(~fully)
    if other.size == 0 or other[-1] + 1 >= len(fully):
        raise ValueError(f"log of {log.scenario!r} has no return to full actuation (mode column)")
    return float(log.t[other[-1] + 1])


def band_power(signal: np.ndarray, dt: float, band: tuple[float, float],
               segment: int = RATE_POWER_SEGMENT) -> float:
    """Power of ``signal`` (n, axes) in ``band`` [Hz], summed over its columns [unit^2]: Welch's density (Hann
    segments of ``segment`` samples, half overlap, each segment's mean removed) integrated over the bins in the
    band. A sine of amplitude A inside the band (its main lobe, +-2 bins, too) gives A^2 / 2."""
    from scipy.signal import welch

    signal = np.asarray(signal, dtype=float)
    signal = signal[:, None] if signal.ndim == 1 else signal
    low, high = (float(f) for f in band)
    if not (0.0 <= low < high <= 0.5 / dt):
        raise ValueError(f"band must be 0 <= low < high <= the Nyquist frequency {0.5 / dt:g} Hz, got {band!r}")
    if signal.shape[0] < segment:
        raise ValueError(f"band power needs at least {segment} samples (one Welch segment), got {signal.shape[0]}")
    if not np.all(np.isfinite(signal)):
        raise ValueError("band power of a signal with non-finite samples")
    frequency, density = welch(signal, fs=1.0 / dt, nperseg=segment, axis=0, detrend="constant")
    inside = (frequency >= low) & (frequency <= high)
    return float(np.sum(density[inside]) * (frequency[1] - frequency[0]))


def body_rate_band_power(log: FlightLog, band: tuple[float, float] = (3.0, 8.0), after: float | None = None,
                         segment: int = RATE_POWER_SEGMENT) -> float:
    """Body-rate power [(rad/s)^2] in ``band`` [Hz] over the rows from ``after`` [s] on (default: the last return
    to full actuation), summed over the three axes (:func:`band_power`)."""
    start = last_return_to_full_actuation(log) if after is None else float(after)
    rows = log.t >= start - 1e-9
    return band_power(log.state[rows][:, STATE.angular_velocity], log.dt, band, segment)
