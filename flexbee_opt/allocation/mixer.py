"""The soft mixer: nozzle forces -> (alpha, beta, thrust, omega) -> rope lengths -> servo angles.

alpha = atan2(|f_xy|, f_z), beta = atan2(f_y, f_x), omega = sqrt(|f| / c_t) (the paper writes c_tau
inside a fourth root; docs/conventions.md section 8). The ropes follow from the tilt vector of the bend,
alpha (cos beta_bend, sin beta_bend) with beta_bend = beta + pi, through the linear map of
:func:`flexbee_opt.svpn.ropes_from_tilt`, evaluated once at construction.

At alpha = 0 the azimuth is undefined: the mixer holds the previous beta there instead of letting
it jump to atan2(0, 0) = 0, so the servos do not swing the (straight) nozzle for nothing. A nozzle
with (next to) no thrust (|f| <= NO_THRUST x T_max, possible with thrust_min = 0) has no direction
either: it is commanded straight, beta held, instead of the tilt of round-off residue.

Saturation: the mixer is the hardware boundary and never commands what the nozzle cannot do. A
force outside the tilt cone (a downward one included) becomes the closest force the cone holds,
|f| cos(alpha - alpha_max) along the cone's edge at the same azimuth (none past a right angle:
straight at idle), and the thrust is clipped into [T_min, T_max]. The servo angles then lie within
+-servo_travel by construction (a tilt alpha moves a rope by at most h alpha, and validation keeps
h alpha_max <= reel_radius servo_travel), clipped for round-off. ``MixerOutput.saturated`` says
whether the commands differ from the forces asked for; ``MixerOutput.forces`` are the commands' own
forces (allocators report those, and the breach of what they asked for, in their result).
Servo angles are measured from the straight nozzle of nominal length; other ``lengths`` add
(s - s_i) / reel_radius to all three servos of a nozzle and are not within the travel guarantee.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .. import svpn
from ..fast_dataclass import fast_frozen_init
from ..params import FlexbeeParams

#: A nozzle is straight for the mixer when |f_xy| <= STRAIGHT_TOLERANCE * |f|.
STRAIGHT_TOLERANCE = 1e-9
#: A nozzle has no thrust (and so no direction) when |f| <= NO_THRUST * T_max.
NO_THRUST = 1e-9


@fast_frozen_init  # built every control period (fast_dataclass.py)
@dataclass(frozen=True)
class MixerOutput:
    alpha: np.ndarray
    beta: np.ndarray
    thrust: np.ndarray
    omega: np.ndarray
    ropes: np.ndarray
    servo_angles: np.ndarray
    forces: np.ndarray | None = None  #: (4x3) forces of the commands (alpha, beta, thrust)
    saturated: bool = False  #: the commands differ from the forces asked for (see the module docstring)


class SoftMixer:
    """Per-nozzle inverse of f = T u(alpha, beta), down to ropes and servo angles."""

    def __init__(self, params: FlexbeeParams):
        self.params = params
        tilt = ca.SX.sym("tilt", 2)
        # ropes = s - h D tilt per nozzle; D derived from the symbolic rope formula.
        blocks = [np.array(ca.DM(ca.evalf(ca.jacobian(svpn.ropes_from_tilt(tilt, 0.0, gamma, params.rope_radius), tilt))))
                  for gamma in params.mount_offsets]
        self._rope_map = np.zeros((12, 8))  # block diagonal: ropes (12) = s + map @ tilts (8)
        for i, block in enumerate(blocks):
            self._rope_map[3 * i:3 * i + 3, 2 * i:2 * i + 2] = block
        self._default_ropes = np.full(12, params.nozzle_length)  # s per rope, all nozzles at the default length
        self._sqrt_ct = math.sqrt(params.thrust_coefficient)
        self._no_thrust = NO_THRUST * params.thrust_max

    def mix(self, forces, previous_beta=None, lengths=None) -> MixerOutput:
        """The commands of ``forces`` (4 x 3 or 12) [N], holding ``previous_beta`` where a nozzle is straight.

        Finite forces of the default lengths take :meth:`_mix_floats` (the same operations on Python floats,
        NumPy only for the trigonometry and the rope map's product: bit-identical, tests/test_allocation_mixer.py);
        anything else :meth:`_mix_arrays`."""
        f = np.asarray(forces, dtype=float).reshape(4, 3)
        if lengths is None:
            rows = f.tolist()
            if all(map(math.isfinite, rows[0] + rows[1] + rows[2] + rows[3])):
                held = None if previous_beta is None else np.asarray(previous_beta, dtype=float)
                if held is None or held.shape in ((), (4,)):
                    return self._mix_floats(f, rows, held)
        return self._mix_arrays(f, previous_beta, lengths)

    def _mix_floats(self, f: np.ndarray, rows: list, previous_beta: np.ndarray | None) -> MixerOutput:
        prm, no_thrust = self.params, self._no_thrust
        alpha_max, thrust_min, thrust_max = prm.alpha_max, prm.thrust_min, prm.thrust_max
        fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
        horizontal = np.hypot(fx, fy)
        thrust = np.hypot(horizontal, fz)
        alpha = np.arctan2(horizontal, fz)
        beta = np.arctan2(fy, fx)
        h, T, a = horizontal.tolist(), thrust.tolist(), alpha.tolist()
        b = None  # beta as floats, once it changes
        for i in range(4):  # straight: no horizontal part (alpha 0 upward, pi downward) or no thrust at all
            if h[i] <= STRAIGHT_TOLERANCE * T[i] or T[i] <= no_thrust:
                if b is None:
                    b = beta.tolist()
                    held = [0.0] * 4 if previous_beta is None else np.broadcast_to(previous_beta, (4,)).tolist()
                b[i] = held[i]
                a[i] = 0.0 if (rows[i][2] >= 0.0 or T[i] <= no_thrust) else math.pi
        if b is not None:
            beta = np.array(b)
        saturated = False
        over = [a_i > alpha_max for a_i in a]
        if any(over):  # outside the cone: its closest point, |f| cos(alpha - alpha_max) on the edge
            saturated = True
            cosines = np.cos(np.array([a_i - alpha_max for a_i in a])).tolist()
            T = [T[i] * max(cosines[i], 0.0) if over[i] else T[i] for i in range(4)]
            # projected onto the apex (a downward force): no direction left, straight
            a = [(0.0 if T[i] <= no_thrust else alpha_max) if over[i] else a[i] for i in range(4)]
        if any(T_i < thrust_min or T_i > thrust_max for T_i in T):  # thrust.min() < T_min or thrust.max() > T_max
            saturated = True
            for i in range(4):  # np.minimum(np.maximum(thrust, T_min), T_max), element by element
                low = thrust_min if thrust_min > T[i] else T[i]
                T[i] = thrust_max if thrust_max < low else low
        if saturated or b is not None:  # a changed (or is equal: a fresh array of the same values)
            alpha = np.array(a)
        if saturated:
            thrust = np.array(T)
        forces_out = forces_from_commands(alpha, beta, thrust) if saturated else f
        omega = np.array([math.sqrt(T_i) / self._sqrt_ct for T_i in T])
        # bend tilt vector: alpha (cos(beta + pi), sin(beta + pi)) = -alpha (cos beta, sin beta)
        cosines, sines = np.cos(beta).tolist(), np.sin(beta).tolist()
        tilt = np.array([v for i in range(4) for v in (-a[i] * cosines[i], -a[i] * sines[i])])
        ropes = (self._default_ropes + self._rope_map @ tilt).reshape(4, 3)
        servo = svpn.servo_angles_from_ropes(ropes, prm.nozzle_length, prm.reel_radius)
        if max(map(abs, servo.reshape(12).tolist())) > prm.servo_travel:  # round-off only (module docstring)
            servo = np.minimum(np.maximum(servo, -prm.servo_travel), prm.servo_travel)
        return MixerOutput(alpha=alpha, beta=beta, thrust=thrust, omega=omega, ropes=ropes, servo_angles=servo,
                           forces=forces_out, saturated=saturated)

    def _mix_arrays(self, f: np.ndarray, previous_beta=None, lengths=None) -> MixerOutput:
        """:meth:`mix` on arrays (the general form: other lengths, non-finite forces)."""
        # the same arithmetic as written out in the module docstring, in as few NumPy calls as it takes
        base = self._default_ropes if lengths is None else np.repeat(np.asarray(lengths, dtype=float), 3)
        fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
        horizontal = np.hypot(fx, fy)  # hypot: the squares of 1e200 N do not overflow (base.py handles the rest)
        thrust = np.hypot(horizontal, fz)
        alpha = np.arctan2(horizontal, fz)
        beta = np.arctan2(fy, fx)
        prm = self.params
        # Straight: no horizontal part (alpha = 0 upward, pi downward) or no thrust at all.
        straight = (horizontal <= STRAIGHT_TOLERANCE * thrust) | (thrust <= self._no_thrust)
        if straight.any():
            held = 0.0 if previous_beta is None else np.asarray(previous_beta, dtype=float)
            beta = np.where(straight, held, beta)
            alpha = np.where(straight & ((fz >= 0.0) | (thrust <= self._no_thrust)), 0.0,
                             np.where(straight, math.pi, alpha))
        saturated = False
        over = alpha > prm.alpha_max
        if over.any():  # outside the cone: its closest point, |f| cos(alpha - alpha_max) on the edge
            saturated = True
            thrust = np.where(over, thrust * np.maximum(np.cos(alpha - prm.alpha_max), 0.0), thrust)
            # projected onto the apex (a downward force): no direction left, straight
            alpha = np.where(over, np.where(thrust <= self._no_thrust, 0.0, prm.alpha_max), alpha)
        if thrust.min() < prm.thrust_min or thrust.max() > prm.thrust_max:
            saturated = True
            thrust = np.minimum(np.maximum(thrust, prm.thrust_min), prm.thrust_max)
        if saturated:
            forces_out = forces_from_commands(alpha, beta, thrust)
        else:
            forces_out = f
        omega = np.sqrt(thrust) / self._sqrt_ct
        # bend tilt vector: alpha (cos(beta + pi), sin(beta + pi)) = -alpha (cos beta, sin beta)
        tilt = np.empty((4, 2))
        minus_alpha = -alpha
        np.multiply(minus_alpha, np.cos(beta), out=tilt[:, 0])
        np.multiply(minus_alpha, np.sin(beta), out=tilt[:, 1])
        ropes = (base + self._rope_map @ tilt.reshape(8)).reshape(4, 3)
        servo = svpn.servo_angles_from_ropes(ropes, prm.nozzle_length, prm.reel_radius)
        if lengths is None and np.abs(servo).max() > prm.servo_travel:  # round-off only (module docstring)
            servo = np.minimum(np.maximum(servo, -prm.servo_travel), prm.servo_travel)
        return MixerOutput(alpha=alpha, beta=beta, thrust=thrust, omega=omega, ropes=ropes, servo_angles=servo,
                           forces=forces_out, saturated=saturated)


def forces_from_commands(alpha, beta, thrust) -> np.ndarray:
    """Nozzle forces (4x3) of commands: f_i = T_i u(alpha_i, beta_i)."""
    alpha, beta, thrust = (np.asarray(v, dtype=float) for v in (alpha, beta, thrust))
    return thrust[:, None] * np.column_stack([np.sin(alpha) * np.cos(beta), np.sin(alpha) * np.sin(beta), np.cos(alpha)])
