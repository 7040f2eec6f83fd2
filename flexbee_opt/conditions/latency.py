"""What lies between a controller's command and the plant's input: a compute delay, the servos' PWM frames
(sample and hold), their quantisation and deadband, and each fan's thrust gain.

The servo part works in servo angles: nozzle i's rope k has length m_k = s - h (a . d_k) (tilt vector a,
rope azimuth d_k; docs/conventions.md "Ropes and servos"), so its servo turns h (a . d_k) / reel_radius.
Quantisation rounds each servo angle to the PWM step; the deadband keeps a servo where it is while the new
angle is within the band of the held one; the tilt the nozzle then takes is the least-squares tilt of the three
held angles. Over one control period the plant input is piecewise constant: :meth:`ActuatorPipeline.segments`
returns the pieces, which the loop integrates one after the other (one piece when nothing is configured).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..params import FlexbeeParams

ROPE_AZIMUTHS = np.radians([90.0, 210.0, 330.0])  # relative to the nozzle's mount offset gamma_i


@dataclass(frozen=True)
class FanFault:
    """From ``t`` [s] on, nozzle ``nozzle`` (1..4) gives ``gain`` times the thrust it is asked for (0.6: a fan at
    60 %)."""

    t: float
    nozzle: int
    gain: float

    def __post_init__(self):
        if not (np.isfinite(self.t) and self.t >= 0):
            raise ValueError(f"fan fault t must be >= 0 s, got {self.t!r}")
        if self.nozzle not in (1, 2, 3, 4):
            raise ValueError(f"fan fault nozzle must be 1..4, got {self.nozzle!r}")
        if not (np.isfinite(self.gain) and self.gain >= 0):
            raise ValueError(f"fan fault gain must be >= 0, got {self.gain!r}")


@dataclass(frozen=True)
class LatencySettings:
    """``compute_delay`` [s]: the command acts this long after the state it was computed from;
    ``measured_solve_time``: use each step's measured solve time instead (opt-in; breaks reproducibility);
    ``servo_pwm_rate`` [Hz] (0: servos take commands continuously); ``servo_resolution`` [rad of servo angle per
    PWM step] (0: none); ``servo_deadband`` [rad] (0: none)."""

    compute_delay: float = 0.0
    measured_solve_time: bool = False
    servo_pwm_rate: float = 0.0
    servo_resolution: float = 0.0
    servo_deadband: float = 0.0

    def __post_init__(self):
        for name in ("compute_delay", "servo_pwm_rate", "servo_resolution", "servo_deadband"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"[latency] {name} must be a non-negative finite number, got {value!r}")

    @property
    def ideal(self) -> bool:
        return (self.compute_delay == 0 and not self.measured_solve_time and self.servo_pwm_rate == 0
                and self.servo_resolution == 0 and self.servo_deadband == 0)


_ROUNDING = 6755399441055744.0  # 1.5 * 2^52: x + it - it rounds x to an integer, half to even, for |x| < 2^51


def _rint(x: float) -> float:
    """np.rint of a finite float: half to even, the sign of a zero kept (the magic-number form, cheaper than
    round(); beyond 2^51, where it would not hold, round())."""
    if x > 0.0:
        return (x + _ROUNDING) - _ROUNDING if x < 2251799813685248.0 else float(round(x))
    if x < 0.0:
        return -((_ROUNDING - x) - _ROUNDING) if x > -2251799813685248.0 else float(round(x))
    return x  # +-0.0 as it is


class ServoBank:
    """The twelve rope servos' held angles [rad]; :meth:`apply` turns alpha/beta commands into what they hold.

    The four nozzles at once (arrays 4 x 3 servos): one call per servo frame, so per-nozzle Python loops
    were most of its cost; tests/test_conditions_actuation.py checks it against the nozzle-by-nozzle form.
    """

    def __init__(self, settings: LatencySettings, params: FlexbeeParams):
        self.settings, self.params = settings, params
        self._directions = np.array([np.stack([np.cos(g + ROPE_AZIMUTHS), np.sin(g + ROPE_AZIMUTHS)], axis=1)
                                     for g in params.mount_offsets])  # 4 x 3 x 2
        self._inverses = np.array([np.linalg.pinv(d) for d in self._directions])  # 4 x 2 x 3: least-squares tilt
        self._scale = params.rope_radius / params.reel_radius  # servo angle per unit tilt projection
        self._held: list[float] | None = None  # 12 held angles, nozzle-major
        # the two products above written out term by term (einsum's order, without its per-call cost)
        self._direction_columns = [self._directions[:, :, j].copy() for j in range(2)]  # 4 x 3 each
        self._inverse_columns = [self._inverses[:, :, k].copy() for k in range(3)]  # 4 x 2 each
        # the same as Python floats per nozzle: (d_x (3), d_y (3)) and the inverse's two rows (3 each)
        self._direction_rows = [(self._directions[i, :, 0].tolist(), self._directions[i, :, 1].tolist())
                                for i in range(4)]
        self._inverse_rows = [(self._inverses[i, 0].tolist(), self._inverses[i, 1].tolist()) for i in range(4)]

    def apply(self, command: np.ndarray) -> np.ndarray:
        """The plant input whose alpha/beta are what the servos hold for ``command`` (its thrusts unchanged).

        A finite 12-command takes :meth:`_apply_floats` (the same operations on Python floats, NumPy only for the
        trigonometry: bit-identical, tests/test_conditions_actuation.py); anything else the array form."""
        u = np.array(command, dtype=float)
        values = u.tolist() if u.shape == (12,) else None
        if values is not None and all(map(math.isfinite, values)):
            return self._apply_floats(u, values)
        return self._apply_arrays(u)

    def _apply_floats(self, u: np.ndarray, values: list) -> np.ndarray:
        s, scale = self.settings, self._scale
        resolution, deadband = s.servo_resolution, s.servo_deadband
        held = self._held if deadband > 0 else None
        bend = u[4:8] + math.pi
        cosines, sines = np.cos(bend).tolist(), np.sin(bend).tolist()
        angles, tilts_x, tilts_y = [], [], []
        for i in range(4):
            tilt_x, tilt_y = values[i] * cosines[i], values[i] * sines[i]
            (x_0, x_1, x_2), (y_0, y_1, y_2) = self._direction_rows[i]
            servo = [scale * (x_0 * tilt_x + y_0 * tilt_y), scale * (x_1 * tilt_x + y_1 * tilt_y),
                     scale * (x_2 * tilt_x + y_2 * tilt_y)]
            if resolution > 0:
                servo = [_rint(angle / resolution) * resolution for angle in servo]
            if held is not None:
                for k in range(3):
                    kept = held[3 * i + k]
                    if -deadband <= servo[k] - kept <= deadband:  # abs(angle - held) <= deadband
                        servo[k] = kept
            angles += servo
            p_0, p_1, p_2 = servo[0] / scale, servo[1] / scale, servo[2] / scale
            (a_0, a_1, a_2), (b_0, b_1, b_2) = self._inverse_rows[i]
            tilts_x.append((a_0 * p_0 + a_2 * p_2) + a_1 * p_1)
            tilts_y.append((b_0 * p_0 + b_2 * p_2) + b_1 * p_1)
        self._held = angles
        tilt_x, tilt_y = np.array(tilts_x), np.array(tilts_y)
        alpha_held = np.hypot(tilt_x, tilt_y).tolist()
        azimuth = np.arctan2(tilt_y, tilt_x).tolist()
        beta = [azimuth[i] - math.pi if alpha_held[i] > 1e-12 else values[4 + i] for i in range(4)]
        return np.array(alpha_held + beta + values[8:12])

    def _apply_arrays(self, u: np.ndarray) -> np.ndarray:
        """:meth:`apply` on arrays (the general form, e.g. for a NaN command)."""
        s = self.settings
        alpha, beta = u[0:4], u[4:8]
        bend = beta + math.pi
        tilt_x, tilt_y = (alpha * np.cos(bend))[:, None], (alpha * np.sin(bend))[:, None]
        d_x, d_y = self._direction_columns
        angles = self._scale * (d_x * tilt_x + d_y * tilt_y)  # 4 x 3
        if s.servo_resolution > 0:
            angles = np.round(angles / s.servo_resolution) * s.servo_resolution
        if self._held is not None and s.servo_deadband > 0:
            held = np.reshape(self._held, (4, 3))
            angles = np.where(np.abs(angles - held) <= s.servo_deadband, held, angles)
        self._held = angles.reshape(12).tolist()
        projections = angles / self._scale
        i_0, i_1, i_2 = self._inverse_columns
        # (0 + 2) + 1: the order einsum sums three terms in here (bit-identical; tests/test_conditions_actuation.py)
        tilt = (i_0 * projections[:, 0:1] + i_2 * projections[:, 2:3]) + i_1 * projections[:, 1:2]  # 4 x 2
        alpha_held = np.hypot(tilt[:, 0], tilt[:, 1])
        u[4:8] = np.where(alpha_held > 1e-12, np.arctan2(tilt[:, 1], tilt[:, 0]) - math.pi, beta)
        u[0:4] = alpha_held
        return u


class ActuatorPipeline:
    """Delay, servo frames and fan gains between the controller and the plant (one per flight; not thread-safe).

    ``initial_command``: what the actuators do before the first command acts (the hover input);
    ``thrust_gains`` (4): each fan's thrust over the commanded thrust (dispersion); ``fan_faults``: scheduled
    changes of one fan's gain (multiplying its dispersion), applied from their exact time.
    """

    def __init__(self, settings: LatencySettings, params: FlexbeeParams, initial_command, thrust_gains=(1, 1, 1, 1),
                 fan_faults: tuple[FanFault, ...] = ()):
        self.settings = settings
        self.thrust_gains = np.asarray(thrust_gains, dtype=float)
        if self.thrust_gains.shape != (4,) or np.any(~np.isfinite(self.thrust_gains)) or np.any(self.thrust_gains < 0):
            raise ValueError(f"thrust_gains must be 4 non-negative numbers, got {thrust_gains!r}")
        self.fan_faults = tuple(sorted(fan_faults, key=lambda f: f.t))
        self._servos = ServoBank(settings, params)
        self._quantised = settings.servo_resolution > 0 or settings.servo_deadband > 0
        initial = np.asarray(initial_command, dtype=float)
        self._queue: deque[tuple[float, np.ndarray]] = deque([(-math.inf, initial)])
        self._latched_command = None
        self._thrust_cache = None  # (acting command, gains, their thrusts): see _thrusts
        self._shape = self._servo_shape(initial)
        self._next_frame = 0.0

    def _servo_shape(self, command: np.ndarray) -> np.ndarray:
        if command is self._latched_command:  # the same command again: the servos hold (apply is idempotent)
            return self._shape
        self._latched_command = command
        return (self._servos.apply(command) if self._quantised else command.copy())[0:8]

    def _thrusts(self, acting: np.ndarray, gains: np.ndarray) -> np.ndarray:
        """gains * acting[8:12], kept while the acting command and the gains are the same objects (a command acts
        over several pieces: the delay's and the servo frames')."""
        cached = self._thrust_cache
        if cached is None or cached[0] is not acting or cached[1] is not gains:
            cached = self._thrust_cache = (acting, gains, gains * acting[8:12])
        return cached[2]

    def _gains_at(self, t: float) -> np.ndarray:
        gains = self.thrust_gains.copy()
        for fault in self.fan_faults:
            if fault.t <= t:
                gains[fault.nozzle - 1] = self.thrust_gains[fault.nozzle - 1] * fault.gain
        return gains

    def segments(self, t: float, dt: float, command, solve_time: float = 0.0) -> list[tuple[float, np.ndarray]]:
        """Pieces (duration [s], plant input) covering [t, t + dt) for ``command`` computed at ``t``."""
        s = self.settings
        delay = solve_time if s.measured_solve_time else s.compute_delay
        self._queue.append((t + delay, np.asarray(command, dtype=float)))
        end, eps = t + dt, 1e-9 * max(dt, 1e-3)
        points = {t} | {a for a, _ in self._queue if t < a < end - eps} | {f.t for f in self.fan_faults
                                                                              if t < f.t < end - eps}
        frames = []
        if s.servo_pwm_rate > 0:
            period = 1.0 / s.servo_pwm_rate
            while self._next_frame < end - eps:
                frames.append(self._next_frame)
                self._next_frame += period
            points |= {f for f in frames if f > t + eps}
        pieces: list[tuple[float, np.ndarray]] = []
        starts = sorted(points)
        last_shape = last_acting = last_gains = last_values = None  # the objects the last piece was built from
        frame, n_frames = 0, len(frames)  # frames and starts both ascend: one pass finds the starts on a frame
        queue, continuous, faults, shape = self._queue, s.servo_pwm_rate == 0, self.fan_faults, self._shape
        n_starts = len(starts)
        for j, start in enumerate(starts):
            stop = starts[j + 1] if j + 1 < n_starts else end
            while len(queue) > 1 and queue[1][0] <= start + eps:
                queue.popleft()
            acting = queue[0][1]
            while frame < n_frames and frames[frame] < start - eps:
                frame += 1
            if continuous or (frame < n_frames and frames[frame] <= start + eps):
                shape = self._shape = self._servo_shape(acting)
            gains = self._gains_at(start + eps) if faults else self.thrust_gains
            if shape is last_shape and acting is last_acting and gains is last_gains:
                # the same objects give the same input: extend the last piece without building it again
                pieces[-1] = (pieces[-1][0] + stop - start, pieces[-1][1])
                continue
            u = np.concatenate([shape, self._thrusts(acting, gains)])
            values = u.tolist()
            if pieces and values == last_values:  # np.array_equal (NaN unequal, -0.0 == 0.0), without its overhead
                pieces[-1] = (pieces[-1][0] + stop - start, u)
            else:
                pieces.append((stop - start, u))
            last_shape, last_acting, last_gains, last_values = shape, acting, gains, values
        return pieces
