"""Compliant contact between points along the four nozzles and a horizontal pipe in the world.

For each contact point (fractions of each nozzle's arc, from the duct at 0 to the tip at 1) with
body position r, world position p = x + R r and velocity v_p = v + R (w x r), with outward normal n
from the pipe's axis and penetration delta = R_pipe + point_radius - dist(p, axis):

    F_n = g softplus_F( k softplus_d(delta) + c g (-v_p . n) ),  g = sigmoid(delta / eps_d)   (normal)
    F_t = -mu F_n v_t / sqrt(|v_t|^2 + v_eps^2),  v_t = v_p - (v_p . n) n               (friction)

softplus_d (width eps_d) is a smooth positive part of the penetration, the gate g makes the damper
act only in contact (no pull across the surface), softplus_F (width eps_F) keeps the normal force
from going negative while the surfaces separate, and g multiplying the whole takes softplus_F's leak
away, so a point out of contact feels nothing. The friction is Coulomb's law regularised by the
slip velocity v_eps: direction-preserving and smooth, so cvodes sees a differentiable right-hand side. The point moves with the nozzle shapes: the commanded tilt vectors
with the nominal arc length, or the shapes of the rope states when the model has servo dynamics.
The body itself (centre, arms) is not a contact geometry: perch poses keep it clear of the pipe.

The pipe is fixed; its reaction on the vehicle enters the body wrench (see FlexbeeModel(contact=)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import svpn
from .effectiveness import N_NOZZLES, duct_centres
from .rotations import rotation_from_quat


@dataclass(frozen=True)
class ContactParams:
    """Contact law parameters, per contact point.

    - ``stiffness`` [N/m]: k, penalty spring of the soft TPU nozzle tip.
    - ``damping`` [N s/m]: c, normal damper while in contact.
    - ``friction`` [-]: mu, Coulomb coefficient.
    - ``slip_velocity`` [m/s]: v_eps, friction regularisation (below it friction grows linearly).
    - ``penetration_smoothing`` [m]: eps_d, width of the smooth positive part of the penetration.
    - ``force_smoothing`` [N]: eps_F, width of the smooth positive part of the normal force.
    - ``point_radius`` [m]: radius of the nozzle around its centreline at the contact points.
    - ``arc_fractions`` [-]: where along each nozzle's arc the contact points sit (1 = tip).

    Defaults are assumptions (no contact data in the paper): a 2 kN/m tip spring sinks 1.5 mm
    under a quarter of the vehicle's weight; 20 N s/m damps the perched bounce (period ~0.1 s).
    """

    stiffness: float = 2000.0
    damping: float = 20.0
    friction: float = 0.6
    slip_velocity: float = 2e-3
    penetration_smoothing: float = 2e-4
    force_smoothing: float = 1e-2
    point_radius: float = 0.0
    arc_fractions: tuple[float, ...] = (0.5, 0.75, 1.0)

    def __post_init__(self):
        for name in ("stiffness", "slip_velocity", "penetration_smoothing", "force_smoothing"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        for name in ("damping", "friction", "point_radius"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        fractions = tuple(float(f) for f in self.arc_fractions)
        if not fractions or any(not 0.0 <= f <= 1.0 for f in fractions):
            raise ValueError(f"arc_fractions must be numbers in [0, 1], got {self.arc_fractions!r}")
        object.__setattr__(self, "arc_fractions", fractions)


@dataclass(frozen=True)
class Pipe:
    """Horizontal cylinder in the world (ENU): a point on its axis, the axis direction, its radius."""

    centre: np.ndarray
    radius: float
    axis: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))

    def __post_init__(self):
        centre = np.asarray(self.centre, dtype=float).reshape(-1)
        axis = np.asarray(self.axis, dtype=float).reshape(-1)
        if centre.size != 3 or not np.all(np.isfinite(centre)):
            raise ValueError(f"centre must be 3 finite numbers, got {self.centre!r}")
        if axis.size != 3 or not np.all(np.isfinite(axis)) or np.linalg.norm(axis[:2]) < 1e-9 or abs(axis[2]) > 1e-9:
            raise ValueError(f"axis must be a non-zero horizontal vector, got {self.axis!r}")
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"radius must be a positive finite number [m], got {self.radius!r}")
        object.__setattr__(self, "centre", centre)
        object.__setattr__(self, "axis", axis / np.linalg.norm(axis))
        object.__setattr__(self, "radius", float(self.radius))

    def distance_to_axis(self, points) -> np.ndarray:
        offset = np.atleast_2d(points) - self.centre
        return np.linalg.norm(offset - np.outer(offset @ self.axis, self.axis), axis=1)


def _softplus(value, width):
    """width log(1 + exp(value / width)), written so exp never overflows."""
    scaled = value / width
    return width * (ca.fmax(scaled, 0) + ca.log1p(ca.exp(-ca.fabs(scaled))))


def nozzle_shapes(model, x, u):
    """Tilt vectors and arc lengths of the four nozzles: rope states if modelled, else the commands."""
    prm = model.params
    tilts, lengths = [], []
    for i in range(N_NOZZLES):
        if model.state.ropes is not None:
            tilt, s = svpn.tilt_from_ropes(x[model.state.ropes][3 * i:3 * i + 3], prm.mount_offsets[i], prm.rope_radius)
        else:
            tilt, s = svpn.tilt_vector(u[i], u[4 + i] + math.pi), prm.nozzle_length
        tilts.append(tilt)
        lengths.append(s)
    return tilts, lengths


class PipeContact:
    """Contact of the nozzles with one fixed :class:`Pipe`; plug into ``FlexbeeModel(contact=...)``."""

    def __init__(self, pipe: Pipe, params: ContactParams | None = None):
        self.pipe = pipe
        self.params = params or ContactParams()

    def contact_points(self, model, x, u) -> list:
        """Body-frame contact points (CasADi 3-vectors), nozzle-major, arc fractions in order."""
        centres = duct_centres(model.params)
        tilts, lengths = nozzle_shapes(model, x, u)
        return [svpn.tip_position(tilts[i] * f, lengths[i] * f, ca.DM(centres[i]))
                for i in range(N_NOZZLES) for f in self.params.arc_fractions]

    def point_forces(self, model, x, u) -> tuple[list, list]:
        """(body points, world forces on the vehicle) for every contact point."""
        points, forces, _ = self._contact(model, x, u)
        return points, forces

    def _contact(self, model, x, u):
        c = self.params
        layout = model.state
        position, velocity = x[layout.position], x[layout.velocity]
        rotation = rotation_from_quat(x[layout.quaternion])
        omega = x[layout.angular_velocity]
        centre, axis = ca.DM(self.pipe.centre), ca.DM(self.pipe.axis)
        points, forces, pressing = self.contact_points(model, x, u), [], []
        for r in points:
            p = position + ca.mtimes(rotation, r)
            v = velocity + ca.mtimes(rotation, ca.cross(omega, r))
            offset = p - centre
            across = offset - ca.dot(offset, axis) * axis
            # The tiny offset keeps the normal finite for a point on the axis itself (deep inside).
            distance = ca.sqrt(ca.sumsqr(across) + 1e-12)
            normal = across / distance
            penetration = self.pipe.radius + c.point_radius - distance
            approach = -ca.dot(v, normal)
            gate = 0.5 * (1 + ca.tanh(penetration / (2 * c.penetration_smoothing)))
            raw = c.stiffness * _softplus(penetration, c.penetration_smoothing) + c.damping * gate * approach
            # The gate also takes the outer softplus' leak (eps_F ln 2 at raw = 0) away out of contact.
            normal_force = gate * _softplus(raw, c.force_smoothing)
            slip = v - ca.dot(v, normal) * normal
            friction = -c.friction * normal_force * slip / ca.sqrt(ca.sumsqr(slip) + c.slip_velocity ** 2)
            forces.append(normal_force * normal + friction)
            pressing.append(normal_force)
        return points, forces, pressing

    def body_wrench(self, model, x, u):
        """The pipe's wrench on the vehicle [Fx, Fy, Fz, Mx, My, Mz], body axes, about the centre of mass."""
        rotation = rotation_from_quat(x[model.state.quaternion])
        points, forces = self.point_forces(model, x, u)
        force, moment = ca.SX.zeros(3), ca.SX.zeros(3)
        for r, f_world in zip(points, forces):
            f_body = ca.mtimes(rotation.T, f_world)
            force = force + f_body
            moment = moment + ca.cross(r, f_body)
        return ca.vertcat(force, moment)

    def world_force_function(self, model) -> ca.Function:
        """(x, u) -> total world force of the pipe on the vehicle (3): for checks and logs."""
        x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
        _, forces = self.point_forces(model, x, u)
        return ca.Function("pipe_contact_force", [x, u], [sum(forces[1:], forces[0])], ["x", "u"], ["force"])

    def normal_force_function(self, model) -> ca.Function:
        """(x, u) -> normal force [N] at each contact point (nozzle-major): for checks and logs."""
        x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
        _, _, pressing = self._contact(model, x, u)
        return ca.Function("pipe_contact_normal", [x, u], [ca.vertcat(*pressing)], ["x", "u"], ["normal"])
