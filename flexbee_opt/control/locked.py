"""Locked-nozzle (grasping/perching) control: the shapes are fixed, only the four thrusts move.

With the shapes locked the vehicle is a quadrotor (docs/conventions.md section 6): the four thrusts reach
(Fz, Mx, My, Mz) through a 4x4 map B (columns = thrusts), built from the effectiveness model at
the locked shape, and the horizontal force comes from tilting the body. :func:`check_locked_shape`
reports the rank of B and which axes it cannot move: all-radial bends lose yaw unless k_q > 0;
skewing the bends alternately by +d, -d restores it; a uniform skew does not.

The controller: the same translation loop as the PID gives a world force; its direction sets the
roll and pitch references (clipped to roll_max, pitch_max) around the reference yaw; its projection
on the body z axis is the collective. The rotation loop gives the moments. Thrusts solve B T = demand
within [T_min, T_max] by priority: collective first, then roll/pitch, then yaw (each scaled down
only as far as the thrust band needs), the classic quadrotor mixer desaturation. Axes B cannot move
are dropped from the solve (truncated pseudo-inverse) rather than fought for. A disturbance observer
(the force imbalance the last command left, low-passed) feeds the translation integrator, so a steady
wind is cancelled in about 0.15 s instead of the soft cascade's many seconds (docs/control.md).
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..dynamics import STATE
from ..params import FlexbeeParams
from ..rotations import balancing_attitude, euler_from_quat, rotation_from_quat_np
from ..shapes import NozzleShape, ThrustMap, check_locked_shape, shape_arrays
from .base import ControlOutput, Controller, Mode, Reference
from .pid import IntegratorState, RotationGains, RotationLoop, TranslationGains, TranslationLoop


def solve_thrusts(matrix: np.ndarray, demand: np.ndarray, rank: int, thrust_min: float, thrust_max: float
                  ) -> np.ndarray:
    """Thrusts (4) for demand (Fz, Mx, My, Mz) inside [thrust_min, thrust_max], by priority.

    The demand is split into collective, roll/pitch and yaw parts, each solved through the truncated
    pseudo-inverse of ``matrix``; the roll/pitch and yaw parts are scaled by the largest factors in
    [0, 1] (roll/pitch first) that keep every thrust in the band; what still breaks it is clipped.
    """
    u, s, vt = np.linalg.svd(matrix)
    s_inv = np.where(np.arange(4) < rank, 1.0 / np.where(s > 0, s, 1.0), 0.0)
    pinv = vt.T @ np.diag(s_inv) @ u.T
    parts = [pinv @ (demand * mask) for mask in (np.array([1, 0, 0, 0.0]), np.array([0, 1, 1, 0.0]),
                                                  np.array([0, 0, 0, 1.0]))]
    thrust = parts[0]
    for part in parts[1:]:
        thrust = thrust + _largest_fraction(thrust, part, thrust_min, thrust_max) * part
    return np.clip(thrust, thrust_min, thrust_max)


def _largest_fraction(base: np.ndarray, step: np.ndarray, low: float, high: float) -> float:
    """Largest k in [0, 1] with low <= base + k step <= high wherever base itself is inside."""
    k = 1.0
    for b, d in zip(base, step):
        if d > 1e-15 and b + d > high:
            k = min(k, max(0.0, (high - b) / d))
        elif d < -1e-15 and b + d < low:
            k = min(k, max(0.0, (low - b) / d))
    return k


#: Softer horizontal gains than the fully-actuated PID: the attitude loop sits inside the position loop
#: here (position through tilt), and the PID's gains overshoot 22 % on a 0.2 m step with 21 deg of tilt;
#: these give 5 % and 6 deg (tests/test_locked.py).
LOCKED_TRANSLATION_GAINS = TranslationGains(position_p=(1.5, 1.5, 4.0), velocity_p=(3.0, 3.0, 8.0),
                                            velocity_i=(0.8, 0.8, 6.0))

#: Time constant [s] of the disturbance observer that drives the translation integrator (see
#: :class:`LockedNozzleController`): with only the PI integrator (0.8 1/s^2) a 0.4 N crosswind was still
#: 3.4 cm off after 8 s (the cascade's slowest pole is at -0.25 1/s); the observer sees the force
#: imbalance itself, one step after it appears, instead of waiting for the position error it causes.
DISTURBANCE_TIME_CONSTANT = 0.15

#: Largest rate of the tilt reference [rad/s]: at a handover from full actuation in wind the needed
#: tilt appears at once; slewing to it avoids a thrust kick to T_min/T_max (30 deg/s).
TILT_RATE_MAX = math.radians(30.0)


def _lagged(state: np.ndarray, command: np.ndarray, time_constant: float, dt: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """A first-order lag driven by a held ``command`` for ``dt``: (mean over the period, value at its end)."""
    if time_constant <= 0:
        return command, command
    decay = np.exp(-dt / time_constant)
    return command + (state - command) * (time_constant / dt) * (1.0 - decay), command + (state - command) * decay


def slerp_toward(q_from: np.ndarray, q_to: np.ndarray, max_angle: float) -> np.ndarray:
    """``q_to`` if within ``max_angle`` of ``q_from``, else the attitude ``max_angle`` along the way."""
    dot = float(np.dot(q_from, q_to))
    if dot < 0:
        q_to, dot = -q_to, -dot
    angle = 2.0 * math.acos(min(1.0, dot))
    if angle <= max_angle or angle < 1e-12:
        return q_to
    half, fraction = angle / 2.0, max_angle / angle
    q = (math.sin((1 - fraction) * half) * q_from + math.sin(fraction * half) * q_to) / math.sin(half)
    return q / np.linalg.norm(q)


class LockedNozzleController(Controller):
    """Quadrotor-like control at a locked nozzle shape (or the reference's scheduled shape, if it has one).

    On construction the locked shape is checked (:attr:`report`); a rank-deficient shape is accepted
    (the axes it cannot move are named in the report and left to drift) but never hidden.

    Disturbance observer (``disturbance_time_constant`` tau [s]; None = the plain PI integrator): the
    world acceleration the body had over the last period, (v_k - v_{k-1}) / dt, minus what the
    delivered force gives on the nominal model, F_w / m - g e_z (F_w: the period's mean thrusts through
    the locked map, rotated by the mean of the two attitudes; the thrusts are the commands through the
    fans' first-order lag ``motor_time_constant``, which matters where the shape turns thrust
    differences into horizontal force, as the perch's pre-grasp shape does, and the map goes through
    the servos' ``servo_time_constant``, which matters while a transition bends the nozzles), is the unknown disturbance per unit mass d (wind,
    mass mismatch, the servos still moving). Its low-pass d_hat (rate dt / tau) is cancelled through
    the translation integrator: I = I_pi - d_hat, where I_pi is the usual K_i (v_cmd - v) integral.
    I is the state the loop uses and the PID hands over; :meth:`load_integrators` takes the handed I
    as all disturbance (d_hat = -I, I_pi = 0), which is what the PID's integrator holds in steady state.
    The force imbalance is so cancelled within about tau instead of the cascade's slow integral pole
    (-0.25 1/s), while I_pi still removes whatever bias d_hat has (the locked map's force against the
    plant's): zero steady-state offset. It uses the *delivered* force, so thrust saturation does not
    wind it up; a contact that holds the vehicle would, so :meth:`hold_disturbance_estimate` freezes it
    (the perch flight does, while gripped).
    """

    name = "locked"

    def __init__(self, params: FlexbeeParams | None, shape: NozzleShape, *,
                 translation: TranslationGains | None = None, rotation: RotationGains | None = None,
                 dt: float = 0.02, anti_windup: bool = True, acceleration_feedforward: bool = True,
                 tilt_rate_max: float = TILT_RATE_MAX,
                 disturbance_time_constant: float | None = DISTURBANCE_TIME_CONSTANT):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive finite period, got {dt!r}")
        self.params = params if params is not None else FlexbeeParams()
        self.thrust_map = ThrustMap(self.params)
        self.shape = shape
        self.report = check_locked_shape(self.params, shape, self.thrust_map)
        self.dt, self.anti_windup = dt, anti_windup
        self.translation = TranslationLoop(translation or LOCKED_TRANSLATION_GAINS, dt, acceleration_feedforward)
        self.rotation = RotationLoop(rotation or RotationGains(), self.params.inertia, dt)
        self._cache: tuple[bytes, np.ndarray, int] | None = None
        if not (np.isfinite(tilt_rate_max) and tilt_rate_max > 0):
            raise ValueError(f"tilt_rate_max must be a positive rate [rad/s], got {tilt_rate_max!r}")
        self.tilt_rate_max = float(tilt_rate_max)
        if disturbance_time_constant is not None and not (np.isfinite(disturbance_time_constant)
                                                          and disturbance_time_constant > 0):
            raise ValueError(f"disturbance_time_constant must be a positive time [s] or None, "
                             f"got {disturbance_time_constant!r}")
        self.disturbance_time_constant = disturbance_time_constant
        self.disturbance_frozen = False
        self.attitude_reference = np.array([1.0, 0.0, 0.0, 0.0])
        self._last_t: float | None = None
        self._last_step: tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._fan_thrust = np.full(4, self.params.hover_thrust)
        self._servo_map = np.zeros((3, 4))
        self.disturbance_estimate = np.zeros(3)

    def hold_disturbance_estimate(self, frozen: bool = True) -> None:
        """Freeze (or release) the disturbance observer, e.g. while a contact holds the vehicle."""
        self.disturbance_frozen = bool(frozen)

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        self.translation.reset()
        self.rotation.reset()
        q = np.asarray(x0, dtype=float)[STATE.quaternion]
        self.attitude_reference = q / np.linalg.norm(q)
        self._last_t: float | None = None
        # (t, velocity, R, body force per thrust 3x4, thrust command) of the last compute
        self._last_step = None
        self._fan_thrust = np.full(4, self.params.hover_thrust)  # the observer's model of the fans [N]
        self._servo_map = np.zeros((3, 4))  # ... and of the nozzles: body force per newton of thrust
        self.disturbance_estimate = np.zeros(3)  #: d_hat, world disturbance acceleration [m/s^2]

    def _observe_disturbance(self, t: float, velocity: np.ndarray, R: np.ndarray) -> None:
        """Low-pass the disturbance seen over the last period into d_hat and cancel its change through I."""
        last, tau = self._last_step, self.disturbance_time_constant
        if tau is None or last is None or abs(t - last[0] - self.dt) > 1e-9:
            return
        prm = self.params
        _, previous_velocity, previous_R, body_force_per_thrust, command = last
        # fans and servos: first-order lags toward the held command (mean over the period, value at its end)
        mean_thrust, self._fan_thrust = _lagged(self._fan_thrust, command, prm.motor_time_constant, self.dt)
        mean_map, self._servo_map = _lagged(self._servo_map, body_force_per_thrust, prm.servo_time_constant, self.dt)
        if self.disturbance_frozen:
            return
        force_world = 0.5 * (previous_R + R) @ (mean_map @ mean_thrust)
        seen = (velocity - previous_velocity) / self.dt - force_world / prm.mass + np.array([0.0, 0.0, prm.gravity])
        limit = np.asarray(self.translation.gains.integral_limit)
        estimate = np.clip(self.disturbance_estimate + min(1.0, self.dt / tau) * (seen - self.disturbance_estimate),
                           -limit, limit)
        self.translation.integral = np.clip(self.translation.integral - (estimate - self.disturbance_estimate),
                                            -limit, limit)
        self.disturbance_estimate = estimate

    def integrators(self) -> IntegratorState:
        return IntegratorState(self.translation.integral.copy(), self.rotation.integral.copy())

    def load_integrators(self, state: IntegratorState) -> None:
        self.translation.set_integral(state.translation)
        if self.disturbance_time_constant is not None:  # what the integrator cancels is the disturbance
            self.disturbance_estimate = -self.translation.integral.copy()
        self.rotation.set_integral(state.rotation)

    def _map(self, shape: NozzleShape) -> tuple[np.ndarray, int]:
        alpha, beta = shape_arrays(shape)
        key = np.concatenate([alpha, beta]).tobytes()
        if self._cache is None or self._cache[0] != key:
            full = self.thrust_map(shape)
            rank = check_locked_shape(self.params, shape, self.thrust_map).rank
            self._cache = (key, full, rank)
        return self._cache[1], self._cache[2]

    def tilt_reference(self, force_world: np.ndarray, yaw: float) -> np.ndarray:
        """Attitude whose body z lies along ``force_world`` at ``yaw``, roll and pitch clipped."""
        return balancing_attitude(force_world, yaw, self.params.roll_max, self.params.pitch_max)

    def compute(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        prm = self.params
        x = np.asarray(x, dtype=float)
        shape = reference.nozzle_shape if reference.nozzle_shape is not None else self.shape
        full, rank = self._map(shape)
        matrix = full[2:6, :]
        position, velocity = x[STATE.position], x[STATE.velocity]
        q, omega = x[STATE.quaternion], x[STATE.angular_velocity]
        R = rotation_from_quat_np(q)
        self._observe_disturbance(t, velocity, R)
        acceleration = self.translation.acceleration(position, velocity, reference)
        force_world = prm.mass * (acceleration + np.array([0.0, 0.0, prm.gravity]))
        yaw = float(euler_from_quat(reference.attitude)[2])
        if self._last_t is None or t - self._last_t > 1.5 * self.dt:
            # first call, or called again after a pause (e.g. as an NMPC's fallback): slew from the body's attitude
            self.attitude_reference = q / np.linalg.norm(q)
        self._last_t = t
        q_ref = slerp_toward(self.attitude_reference, self.tilt_reference(force_world, yaw),
                             self.tilt_rate_max * self.dt)
        self.attitude_reference = q_ref
        collective = float(force_world @ R[:, 2])
        moment = self.rotation.moment(q, omega, q_ref, reference.angular_velocity)
        demand = np.concatenate([[collective], moment])
        started = time.perf_counter()
        thrust = solve_thrusts(matrix, demand, rank, prm.thrust_min, prm.thrust_max)
        solve_time = time.perf_counter() - started
        achieved = full @ thrust
        if self._last_step is None:  # first call: take the fans and servos as at the command
            self._fan_thrust, self._servo_map = thrust.copy(), full[0:3, :].copy()
        self._last_step = (t, velocity.copy(), R, full[0:3, :].copy(), thrust.copy())
        unallocated_moment = moment - achieved[3:6]
        # Translation: what the reference tilt and the delivered thrust give, against what was asked.
        force_delivered = rotation_from_quat_np(q_ref) @ achieved[0:3]
        self.translation.integrate((force_world - force_delivered) / prm.mass, self.anti_windup)
        self.rotation.integrate(unallocated_moment, self.anti_windup)
        alpha, beta = shape_arrays(shape)
        wrench = np.concatenate([[0.0, 0.0, collective], moment])
        mode = reference.mode if reference.mode in (Mode.TRANSITION, Mode.LOCKED) else Mode.LOCKED
        missed = demand - achieved[2:6]
        scale = np.array([1.0, prm.arm_length, prm.arm_length, prm.arm_length])
        status = "ok" if np.all(np.abs(missed) <= 1e-3 * scale * max(1.0, abs(collective))) else "degraded"
        message = "" if status == "ok" else "demand outside the locked shape's thrust band or rank"
        return ControlOutput(commands=np.concatenate([alpha, beta, thrust]), wrench=wrench, mode=mode,
                             status=status, message=message, solve_time=solve_time)
