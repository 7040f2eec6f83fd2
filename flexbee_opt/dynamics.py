"""Flexbee's 6-DOF rigid-body dynamics with optional actuator states, as one CasADi function.

x' = f(x, u, p) (docs/conventions.md section 5; the paper's Euler-angle form is wrong, see section 8):

    m p'' = R(q) F_b - m g e_z + F_wind      (world ENU)
    J w'  = M_b - w x J w                    (body FLU)
    q'    = 1/2 q (x) (0, w)

State: position (3), velocity (3, world), quaternion (4, body to world), angular velocity (3, body),
then, when enabled, the four fan thrusts (thrust lag) and the twelve rope lengths (servo dynamics).
Input ``commands``: alpha (4), beta (4), thrust (4) per nozzle, as the soft mixer writes them;
input ``forces``: the twelve nozzle forces (ideal actuators, as an NMPC uses them). Both inputs' wrench is
effectiveness.nozzle_wrench, fan reaction torque included.
Parameters p: mass (1), principal inertia (3), constant wind force in world axes (3): they are
symbolic so the same function serves a plant and a deliberately mismatched model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import svpn
from .effectiveness import N_NOZZLES, duct_centres, nozzle_wrench
from .params import FlexbeeParams
from .rotations import quat_from_euler, quat_multiply, rotation_from_quat

INPUT_KINDS = ("commands", "forces")
ARM_MODELS = ("exact", "paper")


@dataclass(frozen=True)
class StateLayout:
    """Where each part of the state vector lives; ``thrust`` and ``ropes`` are None when disabled.

    Every model's state begins with the rigid body (``rigid_body``: position, velocity, quaternion,
    angular velocity); states a model adds (actuators, ...) follow it. Code outside the model reads
    states through :data:`STATE` (or a model's own ``model.state``), never through literal indices.
    """

    position: slice = field(default_factory=lambda: slice(0, 3))
    velocity: slice = field(default_factory=lambda: slice(3, 6))
    quaternion: slice = field(default_factory=lambda: slice(6, 10))
    angular_velocity: slice = field(default_factory=lambda: slice(10, 13))
    thrust: slice | None = None
    ropes: slice | None = None
    size: int = 13
    rigid_body: slice = field(default_factory=lambda: slice(0, 13))


@dataclass(frozen=True)
class ParameterLayout:
    mass: int = 0
    inertia: slice = field(default_factory=lambda: slice(1, 4))
    wind: slice = field(default_factory=lambda: slice(4, 7))
    size: int = 7


@dataclass(frozen=True)
class ConditionsParameterLayout:
    """Where the flight-conditions parameters live in p (after :class:`ParameterLayout`), when enabled:
    wind velocity [m/s, world], quadratic and linear drag coefficients [N/(m/s)^2], [N/(m/s)] (body axes),
    centre-of-mass offset [m, body] and the four fans' time constants [s]."""

    wind_velocity: slice = field(default_factory=lambda: slice(7, 10))
    drag_quadratic: slice = field(default_factory=lambda: slice(10, 13))
    drag_linear: slice = field(default_factory=lambda: slice(13, 16))
    com_offset: slice = field(default_factory=lambda: slice(16, 19))
    fan_time_constants: slice = field(default_factory=lambda: slice(19, 23))
    size: int = 23


#: [(m/s)^2] added under the square root of |v|^2: the drag is smooth at zero airspeed (1 mm/s)
DRAG_SMOOTHING = 1e-6


def body_drag(airspeed, quadratic, linear):
    """Body-axis drag force [N] of the body-axis airspeed [m/s] (CasADi): -(|v| c_q + c_l) v, quadratic body drag
    and linear duct momentum drag; the plant's and the NMPC prediction's one form."""
    return -(ca.sqrt(ca.sumsqr(airspeed) + DRAG_SMOOTHING) * quadratic + linear) * airspeed


class FlexbeeModel:
    """Symbolic model: ``model.f(x, u, p) -> x'`` plus the layouts and equilibrium helpers.

    Options: ``inputs`` in ``commands`` or ``forces``; ``arm`` in ``exact`` (alpha-dependent moment
    arm) or ``paper`` (fixed 0.5135 s); ``thrust_lag`` and ``servo_dynamics`` add actuator states
    (commands input only). The servo model is a first-order rope loop with the slew limit applied
    smoothly (tanh), so the integrator sees a differentiable right-hand side. ``contact``: an
    optional contact model (e.g. :class:`flexbee_opt.contact.PipeContact`, commands input only)
    whose ``body_wrench(model, x, u)`` is added to the nozzles' wrench; None leaves the model as is.
    ``flight_conditions``: p grows by :class:`ConditionsParameterLayout` (airspeed drag, CoM offset, a time
    constant per fan; :mod:`flexbee_opt.conditions`); off, the model is exactly the ideal one.
    ``arm_parameter``: the duct arm l becomes the last entry of p (``arm_index``; default_parameters puts
    params.arm_length there) instead of a constant of the expressions, so the drawn vehicles of every seed share
    one expression and one compiled plant (:mod:`flexbee_opt.plant_compiled`); same values, same arithmetic.
    """

    def __init__(self, params: FlexbeeParams | None = None, *, inputs: str = "commands", arm: str = "exact",
                 thrust_lag: bool = False, servo_dynamics: bool = False, contact=None, flight_conditions: bool = False,
                 arm_parameter: bool = False):
        if inputs not in INPUT_KINDS:
            raise ValueError(f"inputs must be one of {INPUT_KINDS}, got {inputs!r}")
        if arm not in ARM_MODELS:
            raise ValueError(f"arm must be one of {ARM_MODELS}, got {arm!r}")
        if inputs == "forces" and (thrust_lag or servo_dynamics):
            raise ValueError("thrust_lag and servo_dynamics need inputs='commands'")
        if inputs == "forces" and contact is not None:
            raise ValueError("contact needs inputs='commands' (the nozzle shapes place the contact points)")
        self.contact = contact
        self.params = params if params is not None else FlexbeeParams()
        self.inputs, self.arm = inputs, arm
        self.thrust_lag, self.servo_dynamics = thrust_lag, servo_dynamics
        size = 13
        thrust_slice = ropes_slice = None
        if thrust_lag:
            thrust_slice, size = slice(size, size + 4), size + 4
        if servo_dynamics:
            ropes_slice, size = slice(size, size + 12), size + 12
        self.state = StateLayout(thrust=thrust_slice, ropes=ropes_slice, size=size)
        self.parameters = ParameterLayout()
        self.flight_conditions = bool(flight_conditions)
        self.conditions = ConditionsParameterLayout() if flight_conditions else None
        self.nx, self.nu = size, 12
        self.np = self.conditions.size if flight_conditions else self.parameters.size
        self.arm_index = self.np if arm_parameter else None
        self.np += 1 if arm_parameter else 0
        x, u, p = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu), ca.SX.sym("p", self.np)
        arm_length = p[self.arm_index] if arm_parameter else None
        wrench, actuator_rates = self._wrench_and_actuators(x, u, arm_length)
        if contact is not None:
            wrench = wrench + contact.body_wrench(self, x, u)
        total = wrench  # flight conditions add p-dependent terms, kept out of ``self.wrench`` (x, u only)
        if flight_conditions:
            total, actuator_rates = self._conditions_terms(x, u, p, wrench, actuator_rates)
        xdot = ca.vertcat(rigid_body_rates(x, total, p, self.params.gravity), actuator_rates)
        self.f = ca.Function("flexbee_dynamics", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])
        if arm_parameter:  # the wrench of x and u alone: this model's own arm in place of the symbol
            wrench = ca.substitute(wrench, arm_length, self.params.arm_length)
        self.wrench = ca.Function("flexbee_wrench", [x, u], [wrench], ["x", "u"], ["w"])

    # ------------------------------------------------------------------------------------------
    def _wrench_and_actuators(self, x, u, arm_length=None):
        prm = self.params
        if self.inputs == "forces":
            return nozzle_wrench(prm, arm=self.arm, reaction_torque=True, forces=u, arm_length=arm_length), ca.SX(0, 1)
        alpha_cmd, beta_cmd, thrust_cmd = u[0:4], u[4:8], u[8:12]
        rates = []
        thrust = thrust_cmd
        if self.thrust_lag:
            thrust = x[self.state.thrust]
            rates.append((thrust_cmd - thrust) / prm.motor_time_constant)
        tilts, lengths = [], []
        if self.servo_dynamics:
            ropes = x[self.state.ropes]
            v_max = prm.servo_rope_rate_max
            for i in range(N_NOZZLES):
                gamma = prm.mount_offsets[i]
                target = svpn.ropes_from_shape(alpha_cmd[i], beta_cmd[i] + math.pi, prm.nozzle_length, gamma,
                                               prm.rope_radius)
                current = ropes[3 * i:3 * i + 3]
                rates.append(v_max * ca.tanh((target - current) / (prm.servo_time_constant * v_max)))
                tilt, s = svpn.tilt_from_ropes(current, gamma, prm.rope_radius)
                tilts.append(tilt)
                lengths.append(s)
        else:
            for i in range(N_NOZZLES):
                tilts.append(svpn.tilt_vector(alpha_cmd[i], beta_cmd[i] + math.pi))
                lengths.append(prm.nozzle_length)
        wrench = nozzle_wrench(prm, arm=self.arm, reaction_torque=True, tilts=ca.vertcat(*tilts), thrusts=thrust,
                               lengths=lengths, arm_length=arm_length)
        return wrench, (ca.vertcat(*rates) if rates else ca.SX(0, 1))

    def _conditions_terms(self, x, u, p, wrench, actuator_rates):
        """Drag of the airspeed v - wind (quadratic body drag and linear duct momentum drag, acting at the CoM),
        the moment of the body force about an offset CoM, and a time constant per fan."""
        c = self.conditions
        R = rotation_from_quat(x[self.state.quaternion])
        airspeed = ca.mtimes(R.T, x[self.state.velocity] - p[c.wind_velocity])  # body axes
        drag = body_drag(airspeed, p[c.drag_quadratic], p[c.drag_linear])
        moment = -ca.cross(p[c.com_offset], wrench[0:3])  # nozzle moments are about the geometric centre
        wrench = wrench + ca.vertcat(drag, moment)
        if self.state.thrust is not None:
            thrust_rates = (u[8:12] - x[self.state.thrust]) / p[c.fan_time_constants]
            actuator_rates = ca.vertcat(thrust_rates, actuator_rates[4:])
        return wrench, actuator_rates

    # ------------------------------------------------------------------------------------------
    def default_parameters(self, mass: float | None = None, inertia=None, wind=(0.0, 0.0, 0.0)) -> np.ndarray:
        """The parameter vector p: the vehicle's mass and inertia unless overridden, and a wind force [N]."""
        prm = self.params
        p = np.zeros(self.np)
        p[self.parameters.mass] = prm.mass if mass is None else mass
        p[self.parameters.inertia] = prm.inertia if inertia is None else inertia
        p[self.parameters.wind] = wind
        if self.conditions is not None:  # still air, no drag, CoM at the centre, the nominal fans
            p[self.conditions.fan_time_constants] = prm.motor_time_constant
        if self.arm_index is not None:
            p[self.arm_index] = prm.arm_length
        return p

    def hover_input(self) -> np.ndarray:
        """Straight nozzles, each at m g / 4: an equilibrium with zero wind."""
        if self.inputs == "forces":
            return np.tile([0.0, 0.0, self.params.hover_thrust], N_NOZZLES)
        return np.concatenate([np.zeros(8), np.full(4, self.params.hover_thrust)])

    def hover_state(self, position=(0.0, 0.0, 0.0), yaw: float = 0.0) -> np.ndarray:
        """State at rest at ``position`` with the actuators at their hover values."""
        x = np.zeros(self.nx)
        x[self.state.position] = position
        x[self.state.quaternion] = quat_from_euler(0.0, 0.0, yaw)
        if self.state.thrust is not None:
            x[self.state.thrust] = self.params.hover_thrust
        if self.state.ropes is not None:
            x[self.state.ropes] = self.params.nozzle_length
        return x

    def duct_centres(self) -> np.ndarray:
        return duct_centres(self.params)


def rigid_body_rates(x, wrench, p, gravity: float):
    """Rates of (position, velocity, quaternion, angular velocity) under a body wrench."""
    layout, prm = StateLayout(), ParameterLayout()
    v, q, w = x[layout.velocity], x[layout.quaternion], x[layout.angular_velocity]
    mass, J, wind = p[prm.mass], p[prm.inertia], p[prm.wind]
    force_world = ca.mtimes(rotation_from_quat(q), wrench[0:3]) + wind
    acceleration = force_world / mass - ca.vertcat(0, 0, gravity)
    J_w = J * w
    angular_acceleration = (wrench[3:6] - ca.cross(w, J_w)) / J
    q_dot = 0.5 * quat_multiply(q, ca.vertcat(0, w))
    return ca.vertcat(v, acceleration, q_dot, angular_acceleration)


#: The rigid-body state layout (the first entries of every model's state) and the parameter layout.
STATE = StateLayout()
PARAMETERS = ParameterLayout()
