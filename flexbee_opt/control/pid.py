"""The paper's fully-actuated controller: cascaded PID loops feeding an allocator by name.

Translation (world ENU): position P -> velocity PI -> acceleration; force F_w = m (a + g e_z)
(gravity feed-forward), rotated into body axes, its horizontal part kept inside the nozzles' tilt
cone. Rotation (body FLU): quaternion attitude error P -> rate PI -> moment M = J (...) + w x J w.
The wrench goes to the allocator (``make_allocator(name)``); the mixer's (alpha, beta, thrust) are
the plant input. Euler angles appear only at the edge: the reference's roll and pitch are clipped
to ``roll_max``/``pitch_max``.

Vertical floor: the body-vertical demand is kept at or above ``vertical_floor`` (``"auto"``: the lowest F_z at
which thrust differences still give a pure roll or pitch moment of ``moment_reserve``, the same for every allocator). At
F_z = 4 T_min every fan idles, so no thrust difference is left and the only roll/pitch lever is the lateral force
at the nozzle exits, a = 6.2 cm below the centre (M_y = -a F_x, M_x = a F_y, whatever the allocator): a
moment-first allocator then tilts every nozzle against the lateral demand, and leaving the floor the servos
(250 deg/s of tilt) lag the fans (30 ms) by tenths of a second, the fans' moment unbalanced (docs/control.md).

Anti-windup: integrators are advanced after the allocation, and an axis stops integrating while
its demand was not delivered in the direction the integrator pushes (conditional integration),
using the allocator's ``wrench_unallocated`` plus whatever the controller's own limits cut off.
Integrators are also clamped to ``integral_limit``.

The two loops are classes of their own because the locked-nozzle controller uses the same ones.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

from ..allocation import Allocator, AllocationResult, make_allocator
from ..params import FlexbeeParams
from ..floats import float_list
from ..rotations import euler_from_quat, quat_from_euler, quat_relative_floats, rotation_rows_floats
from .base import ControlOutput, Controller, Mode, Reference

#: An axis counts as saturated when more than this much of its demand was not delivered [N, N m].
SATURATION_TOLERANCE = 1e-6
#: Roll/pitch moment [N m] the vertical floor leaves to thrust differences (``CascadedPid(moment_reserve=...)``):
#: above the largest the rate loop asked for while the demand sat on 4 T_min in saturation_steps (0.09 N m,
#: lab seed 2). With a floor of 4 T_min (no reserve) qp tumbled in 16 of 100 lab flights; docs/control.md.
MOMENT_RESERVE = 0.1


def _vec3(name: str, value) -> np.ndarray:
    array = np.asarray(value, dtype=float).reshape(-1)
    if array.size == 1:
        array = np.repeat(array, 3)
    if array.size != 3 or not np.all(np.isfinite(array)) or np.any(array < 0):
        raise ValueError(f"{name} must be 3 finite non-negative gains, got {value!r}")
    return array


@dataclass(frozen=True)
class TranslationGains:
    """Position -> velocity -> acceleration gains, per world axis (x, y, z).

    ``position_p`` [1/s]; ``velocity_p`` [1/s]; ``velocity_i`` [1/s^2]; ``integral_limit`` [m/s^2].
    """

    position_p: tuple = (4.0, 4.0, 4.0)
    velocity_p: tuple = (8.0, 8.0, 8.0)
    velocity_i: tuple = (6.0, 6.0, 6.0)
    integral_limit: tuple = (3.0, 3.0, 3.0)

    def __post_init__(self):
        for name in ("position_p", "velocity_p", "velocity_i", "integral_limit"):
            object.__setattr__(self, name, tuple(_vec3(name, getattr(self, name))))


@dataclass(frozen=True)
class RotationGains:
    """Attitude -> rate -> angular acceleration gains, per body axis (roll, pitch, yaw).

    ``attitude_p`` [1/s]; ``rate_p`` [1/s]; ``rate_i`` [1/s^2]; ``integral_limit`` [rad/s^2].
    """

    attitude_p: tuple = (8.0, 8.0, 5.0)
    rate_p: tuple = (18.0, 18.0, 12.0)
    rate_i: tuple = (10.0, 10.0, 5.0)
    integral_limit: tuple = (20.0, 20.0, 10.0)

    def __post_init__(self):
        for name in ("attitude_p", "rate_p", "rate_i", "integral_limit"):
            object.__setattr__(self, name, tuple(_vec3(name, getattr(self, name))))


@dataclass(frozen=True)
class IntegratorState:
    """What a mode switch hands from one controller to the next for a bumpless transfer."""

    translation: np.ndarray  # world acceleration [m/s^2]
    rotation: np.ndarray  # body angular acceleration [rad/s^2]


def cross3(a, b) -> np.ndarray:
    """a x b of 3-vectors on Python floats (``np.cross`` costs about 30 us a call, this about 1 us)."""
    ax, ay, az = np.asarray(a, dtype=float).tolist()
    bx, by, bz = np.asarray(b, dtype=float).tolist()
    return np.array([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])


def attitude_error(q, q_ref) -> np.ndarray:
    """Rotation vector [rad] (body axes) that turns attitude ``q`` into ``q_ref``, shortest way."""
    return np.array(attitude_error_floats(np.asarray(q, dtype=float).reshape(4).tolist(),
                                          np.asarray(q_ref, dtype=float).reshape(4).tolist()))


def attitude_error_floats(q, q_ref) -> list:
    """:func:`attitude_error` of two quaternions given as 4 Python floats each, as a list. The norm is NumPy's
    (``np.linalg.norm`` is sqrt of BLAS's dot, whose summation order a Python sum need not share)."""
    error = quat_relative_floats(q, q_ref)
    if error[0] < 0:  # q and -q are the same attitude: take the short way round
        error = [-e for e in error]
    vector = error[1:4]
    array = np.array(vector)
    sin_half = math.sqrt(array.dot(array))
    if sin_half < 1e-12:
        return [2.0 * v for v in vector]
    turn = 2.0 * float(np.arctan2(sin_half, error[0]))
    return [turn * v / sin_half for v in vector]


def limit_tilt(q_ref, params: FlexbeeParams) -> np.ndarray:
    """The reference attitude with roll and pitch clipped to ``roll_max`` and ``pitch_max``."""
    roll, pitch, yaw = euler_from_quat(q_ref)
    roll = min(max(float(roll), -params.roll_max), params.roll_max)  # np.clip's value, without its cost
    pitch = min(max(float(pitch), -params.pitch_max), params.pitch_max)
    return quat_from_euler(roll, pitch, yaw)


def integrate_with_anti_windup(integral, error, gain, dt, unallocated, limit, enabled: bool) -> np.ndarray:
    """One step of I += K_i e dt, frozen on axes whose demand was cut in the direction I pushes.

    Per axis on Python floats (the NumPy form's ten calls on 3-vectors cost more than the arithmetic): the same
    products, comparisons and clipping, NaN included (a NaN never freezes an axis and stays NaN)."""
    return np.array(_integrate_floats(np.asarray(integral, float).tolist(), np.asarray(error, float).tolist(),
                                      np.asarray(gain, float).tolist(), dt, np.asarray(unallocated, float).tolist(),
                                      np.asarray(limit, float).tolist(), enabled))


def _integrate_floats(integral, error, gain, dt, unallocated, limit, enabled: bool) -> list:
    """:func:`integrate_with_anti_windup` on sequences of Python floats, as a list."""
    out = []
    for i_k, e_k, k_k, u_k, l_k in zip(integral, error, gain, unallocated, limit):
        increment = k_k * e_k * dt
        if enabled and abs(u_k) > SATURATION_TOLERANCE and _sign(u_k) == _sign(increment):
            increment = 0.0
        value = i_k + increment
        value = -l_k if -l_k > value else value  # min(max(value, -l), l): np.clip's value, without the builtins' cost
        out.append(l_k if l_k < value else value)
    return out


def _sign(value: float) -> float:
    """np.sign of a float (NaN for NaN, so it equals nothing)."""
    return value if value != value else float((value > 0) - (value < 0))


def gain_arrays(gains) -> dict[str, np.ndarray]:
    """Each field of a gains dataclass (tuples of 3) as a read-only float array (built once per gains object)."""
    arrays = {}
    for field in dataclasses.fields(gains):
        array = np.asarray(getattr(gains, field.name), dtype=float)
        array.flags.writeable = False
        arrays[field.name] = array
    return arrays


class _GainArrays:
    """``self._g``: the loop's gains as arrays (``self._gf``: as lists of floats), rebuilt only when ``self.gains`` is
    another object."""

    @property
    def _g(self) -> dict[str, np.ndarray]:
        return self._gain_entry()[1]

    @property
    def _gf(self) -> dict[str, list]:
        return self._gain_entry()[2]

    def _gain_entry(self):
        cached = getattr(self, "_gain_cache", None)
        if cached is None or cached[0] is not self.gains:
            arrays = gain_arrays(self.gains)
            cached = self._gain_cache = (self.gains, arrays, {k: v.tolist() for k, v in arrays.items()})
        return cached


class TranslationLoop(_GainArrays):
    """Position P -> velocity PI -> world acceleration command (without gravity)."""

    def __init__(self, gains: TranslationGains, dt: float, acceleration_feedforward: bool = False):
        self.gains, self.dt = gains, dt
        self.acceleration_feedforward = acceleration_feedforward
        self.integral = np.zeros(3)
        self._velocity_error = [0.0, 0.0, 0.0]

    @property
    def velocity_error(self) -> np.ndarray:
        """The last velocity error [m/s, world] (the integrator's input)."""
        return np.array(self._velocity_error)

    def reset(self) -> None:
        self.integral = np.zeros(3)
        self._velocity_error = [0.0, 0.0, 0.0]

    def set_integral(self, value) -> None:
        """Load an integrator state (a handover), clamped to ``integral_limit``."""
        limit = np.asarray(self.gains.integral_limit)
        self.integral = np.clip(np.asarray(value, dtype=float), -limit, limit)

    def acceleration(self, position, velocity, reference: Reference) -> np.ndarray:
        return np.array(self.acceleration_floats(np.asarray(position, float).tolist(),
                                                 np.asarray(velocity, float).tolist(), reference))

    def acceleration_floats(self, position, velocity, reference: Reference) -> list:
        """:meth:`acceleration` of position and velocity given as Python floats, as a list (the same operations)."""
        g = self._gf
        p_gain, v_gain = g["position_p"], g["velocity_p"]
        integral = np.asarray(self.integral, float).tolist()
        r_p, r_v = float_list(reference.position), float_list(reference.velocity)
        error = [(r_v[k] + p_gain[k] * (r_p[k] - position[k])) - velocity[k] for k in range(3)]
        self._velocity_error = error
        command = [v_gain[k] * error[k] + integral[k] for k in range(3)]
        if self.acceleration_feedforward:
            r_a = float_list(reference.acceleration)
            command = [command[k] + r_a[k] for k in range(3)]
        return command

    def integrate(self, unallocated_acceleration, anti_windup: bool = True) -> None:
        """Advance the integrator on the unallocated acceleration (3, an array or a list of floats)."""
        if type(unallocated_acceleration) is not list:
            unallocated_acceleration = np.asarray(unallocated_acceleration, float).tolist()
        g = self._gf
        self.integral = np.array(_integrate_floats(np.asarray(self.integral, float).tolist(), self._velocity_error,
                                                   g["velocity_i"], self.dt, unallocated_acceleration,
                                                   g["integral_limit"], anti_windup))


class RotationLoop(_GainArrays):
    """Quaternion attitude error P -> body rate PI -> body moment (with the gyroscopic term)."""

    def __init__(self, gains: RotationGains, inertia, dt: float):
        self.gains, self.dt = gains, dt
        self.inertia = np.asarray(inertia, dtype=float)
        self.integral = np.zeros(3)
        self._rate_error = [0.0, 0.0, 0.0]

    @property
    def rate_error(self) -> np.ndarray:
        """The last body-rate error [rad/s] (the integrator's input)."""
        return np.array(self._rate_error)

    def reset(self) -> None:
        self.integral = np.zeros(3)
        self._rate_error = [0.0, 0.0, 0.0]

    def set_integral(self, value) -> None:
        """Load an integrator state (a handover), clamped to ``integral_limit``."""
        limit = np.asarray(self.gains.integral_limit)
        self.integral = np.clip(np.asarray(value, dtype=float), -limit, limit)

    def moment(self, q, omega, q_ref, omega_ref) -> np.ndarray:
        as_floats = lambda v, n: np.asarray(v, dtype=float).reshape(n).tolist()
        return np.array(self.moment_floats(as_floats(q, 4), as_floats(omega, 3), as_floats(q_ref, 4),
                                           as_floats(omega_ref, 3)))

    def moment_floats(self, q, omega, q_ref, omega_ref) -> list:
        """:meth:`moment` of sequences of Python floats, as a list (the same operations, the gyroscopic term
        w x (J w) included)."""
        g = self._gf
        a_gain, r_gain = g["attitude_p"], g["rate_p"]
        J, integral = float_list(self.inertia), np.asarray(self.integral, float).tolist()
        error = attitude_error_floats(q, q_ref)
        rate_error = [(a_gain[k] * error[k] + omega_ref[k]) - omega[k] for k in range(3)]
        self._rate_error = rate_error
        ax, ay, az = omega
        bx, by, bz = J[0] * ax, J[1] * ay, J[2] * az
        gyroscopic = (ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)
        return [J[k] * (r_gain[k] * rate_error[k] + integral[k]) + gyroscopic[k] for k in range(3)]

    def integrate(self, unallocated_moment, anti_windup: bool = True) -> None:
        """Advance the integrator on the unallocated moment (3, an array or a list of floats)."""
        if type(unallocated_moment) is not list:
            unallocated_moment = np.asarray(unallocated_moment, float).tolist()
        g, J = self._gf, float_list(self.inertia)
        self.integral = np.array(_integrate_floats(np.asarray(self.integral, float).tolist(), self._rate_error,
                                                   g["rate_i"], self.dt, [unallocated_moment[k] / J[k] for k in range(3)],
                                                   g["integral_limit"], anti_windup))


def feasible_horizontal_ratio(allocator: Allocator, params: FlexbeeParams, directions: int = 8,
                              margin: float = 0.05) -> float:
    """Largest |F_xy| / F_z at hover (zero moment) whose allocation stays within the nozzle limits."""
    hover = params.mass * params.gravity
    upper = np.tan(params.alpha_max)
    worst = upper
    for angle in np.linspace(0.0, np.pi / 2, directions // 4 + 1):  # the layout repeats every 90 deg
        low, high = 0.0, upper
        for _ in range(20):
            mid = 0.5 * (low + high)
            wrench = [mid * hover * np.cos(angle), mid * hover * np.sin(angle), hover, 0.0, 0.0, 0.0]
            if allocator.allocate(wrench).limit_violation <= 1e-9:
                low = mid
            else:
                high = mid
        worst = min(worst, low)
    return (1.0 - margin) * worst


@functools.lru_cache(maxsize=64)  # a property of the vehicle: 40 ms of bisection, not once per controller
def moment_floor(params: FlexbeeParams, moment: float = MOMENT_RESERVE) -> float:
    """Lowest body-vertical force [N] at which a pure roll or pitch moment of ``moment`` [N m] (either sign, no
    lateral force) is attainable by thrust differences: the paper's pseudo-inverse allocation of it keeps every
    nozzle inside its limits (to 1e-4 N); 4 T_min for ``moment`` 0.

    A property of the vehicle, not of an allocator, so every allocator flies under the same floor. At 4 T_min
    every fan idles and moments about x, y exist only through the lateral forces; above it each newton gives
    l cos 45 deg = 7.07 cm of moment (the paper's X layout): 0.1 N m at 4 T_min + 1.41 N.
    """
    # searched in the band's lower half: there the room for thrust differences grows with F_z
    low, high = 4 * params.thrust_min, 2 * (params.thrust_min + params.thrust_max)
    if moment <= 0:
        return low
    pinv = make_allocator("pinv", params)

    def attainable(fz: float) -> bool:
        for axis in (3, 4):
            for sign in (1.0, -1.0):
                wrench = np.zeros(6)
                wrench[2], wrench[axis] = fz, sign * moment
                if pinv.allocate(wrench).limit_violation > 1e-9:
                    return False
        return True

    if not attainable(high):
        raise ValueError(f"moment_reserve = {moment!r} N m is not attainable by thrust differences at any F_z")
    while high - low > 1e-4:
        mid = 0.5 * (low + high)
        low, high = (low, mid) if attainable(mid) else (mid, high)
    return high


class CascadedPid(Controller):
    """The paper's fully-actuated cascaded PID with an allocator chosen by name (default: the paper's ``pinv``).

    ``allocator`` is a registered name or an :class:`Allocator`; ``allocator_options`` go to
    :func:`make_allocator`. ``acceleration_feedforward`` (default on) adds the reference acceleration:
    the reference part of the paper's velocity-loop derivative term K_d (a_d - a) with K_d = 1 (the
    exact inverse of m p'' = F); the measured-acceleration part is left out. Off: pure feedback.

    ``horizontal_ratio`` bounds the body-horizontal force demand to that fraction of F_z. ``"auto"``
    (default) measures it from the allocator: the largest ratio whose allocation at hover keeps every
    nozzle inside its limits, in 8 directions, less 5 %. (The paper's pinv shares horizontal force
    unevenly, so its nozzles leave the 45 deg cone at about 0.45 m g, well before tan(45 deg) m g.)

    ``vertical_floor`` [N]: the lowest body-vertical force demand; ``"auto"`` (default): :func:`moment_floor`
    with ``moment_reserve`` [N m] (default :data:`MOMENT_RESERVE`; 0 gives 4 T_min, the earlier
    floor). Module docstring: why the floor sits above 4 T_min.
    """

    name = "pid"

    def __init__(self, params: FlexbeeParams | None = None, allocator: str | Allocator = "pinv", *,
                 translation: TranslationGains | None = None, rotation: RotationGains | None = None,
                 dt: float = 0.02, anti_windup: bool = True, acceleration_feedforward: bool = True,
                 allocator_options: dict | None = None, horizontal_ratio: float | str = "auto",
                 vertical_floor: float | str = "auto", moment_reserve: float = MOMENT_RESERVE):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive finite period, got {dt!r}")
        self.params = params if params is not None else FlexbeeParams()
        if isinstance(allocator, Allocator):
            self.allocator = allocator
        else:
            self.allocator = make_allocator(allocator, self.params, **(allocator_options or {}))
        self.dt, self.anti_windup = dt, anti_windup
        self.translation = TranslationLoop(translation or TranslationGains(), dt, acceleration_feedforward)
        self.rotation = RotationLoop(rotation or RotationGains(), self.params.inertia, dt)
        self._previous: AllocationResult | None = None
        if horizontal_ratio == "auto":
            horizontal_ratio = feasible_horizontal_ratio(self.allocator, self.params)
        elif isinstance(horizontal_ratio, str) or not (np.isfinite(horizontal_ratio) and horizontal_ratio > 0):
            raise ValueError(f"horizontal_ratio must be 'auto' or a positive number, got {horizontal_ratio!r}")
        self.horizontal_ratio = float(horizontal_ratio)
        if not (isinstance(moment_reserve, (int, float)) and not isinstance(moment_reserve, bool)
                and np.isfinite(moment_reserve) and moment_reserve >= 0):
            raise ValueError(f"moment_reserve must be a finite number >= 0 [N m], got {moment_reserve!r}")
        if vertical_floor == "auto":
            vertical_floor = moment_floor(self.params, float(moment_reserve))
        elif (isinstance(vertical_floor, (str, bool)) or not np.isfinite(vertical_floor)
              or not 4 * self.params.thrust_min <= vertical_floor < 4 * self.params.thrust_max):
            raise ValueError(f"vertical_floor must be 'auto' or a force in [4 T_min, 4 T_max) [N], got {vertical_floor!r}")
        self.vertical_floor = float(vertical_floor)

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        self.translation.reset()
        self.rotation.reset()
        self._previous = None

    def _limited_attitude(self, attitude) -> np.ndarray:
        """:func:`limit_tilt` of the reference attitude, kept while the attitude is the same (it usually is: a
        scenario holds one), as its Euler round trip cost more than the rest of the attitude loop."""
        return self._limited_attitude_entry(attitude)[1].copy()

    def _limited_attitude_entry(self, attitude) -> tuple:
        """(key, limited attitude, its floats) of :meth:`_limited_attitude`."""
        key = tuple(np.asarray(attitude, dtype=float).tolist())
        cached = getattr(self, "_limited", None)
        if cached is None or cached[0] != key:
            limited = limit_tilt(attitude, self.params)
            cached = self._limited = (key, limited, limited.tolist())
        return cached

    def integrators(self) -> IntegratorState:
        return IntegratorState(self.translation.integral.copy(), self.rotation.integral.copy())

    def load_integrators(self, state: IntegratorState) -> None:
        self.translation.set_integral(state.translation)
        self.rotation.set_integral(state.rotation)

    def body_wrench(self, x: np.ndarray, reference: Reference) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(wrench sent to the allocator, the part the controller's own limits cut off, R)."""
        wrench, cut, R = self._body_wrench_floats(np.asarray(x, dtype=float), reference)
        return np.array(wrench), np.array(cut), R

    def _body_wrench_floats(self, x: np.ndarray, reference: Reference) -> tuple[list, list, np.ndarray]:
        """:meth:`body_wrench` on Python floats (wrench and cut as lists): the same operations, NumPy only where it
        computes differently from Python (BLAS's products, hypot, arctan2)."""
        prm = self.params
        state = x[0:13].tolist()
        R = np.array(rotation_rows_floats(state[6:10]))
        acceleration = self.translation.acceleration_floats(state[0:3], state[3:6], reference)
        force_world = np.array([prm.mass * (acceleration[0] + 0.0), prm.mass * (acceleration[1] + 0.0),
                                prm.mass * (acceleration[2] + prm.gravity)])
        wanted = (R.T @ force_world).tolist()
        f_x, f_y, f_z = wanted
        floor, ceiling = self.vertical_floor, 4 * prm.thrust_max
        f_z = floor if floor > f_z else f_z  # min(max(f_z, floor), ceiling), without the builtins' cost
        f_z = ceiling if ceiling < f_z else f_z
        horizontal = float(np.hypot(f_x, f_y))
        horizontal_max = self.horizontal_ratio * f_z
        if horizontal > horizontal_max:  # keep the demand inside the nozzles' tilt cone
            scale = horizontal_max / horizontal
            f_x, f_y = f_x * scale, f_y * scale
        q_ref = self._limited_attitude_entry(reference.attitude)[2]
        moment = self.rotation.moment_floats(state[6:10], state[10:13], q_ref, float_list(reference.angular_velocity))
        wrench = [f_x, f_y, f_z, *moment]
        cut = [wanted[0] - f_x, wanted[1] - f_y, wanted[2] - f_z, 0.0, 0.0, 0.0]
        return wrench, cut, R

    def compute(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        wrench_floats, cut, R = self._body_wrench_floats(np.asarray(x, dtype=float), reference)
        wrench = np.array(wrench_floats)
        result = self.allocator.allocate(wrench, previous=self._previous)
        demand, achieved = result.wrench_demand.tolist(), result.wrench_achieved.tolist()
        unallocated = [(demand[k] - achieved[k]) + cut[k] for k in range(6)]  # wrench_unallocated + cut
        force = (R @ np.array(unallocated[0:3])).tolist()
        self.translation.integrate([f / self.params.mass for f in force], self.anti_windup)
        self.rotation.integrate(unallocated[3:6], self.anti_windup)
        self._previous = result
        commands = np.concatenate([result.alpha, result.beta, result.thrust])
        status = "ok" if result.status == "ok" else str(result.status)
        return ControlOutput(commands=commands, wrench=wrench, mode=Mode.FULLY_ACTUATED, allocation=result,
                             status=status, message=result.message, solve_time=result.solve_time,
                             iterations=result.iterations)
