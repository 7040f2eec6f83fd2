"""The soft mixer: nozzle forces -> (alpha, beta, thrust, omega) -> rope lengths -> servo angles.

alpha = atan2(|f_xy|, f_z), beta = atan2(f_y, f_x), omega = sqrt(|f| / c_t) (the paper writes c_tau
inside a fourth root; docs/conventions.md section 8). The ropes follow from the tilt vector of the bend,
alpha (cos beta_bend, sin beta_bend) with beta_bend = beta + pi, through the linear map of
:func:`flexbee_opt.svpn.ropes_from_tilt`, evaluated once at construction.

At alpha = 0 the azimuth is undefined: the mixer holds the previous beta there instead of letting
it jump to atan2(0, 0) = 0, so the servos do not swing the (straight) nozzle for nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .. import svpn
from ..params import FlexbeeParams

#: A nozzle is straight for the mixer when |f_xy| <= STRAIGHT_TOLERANCE * |f|.
STRAIGHT_TOLERANCE = 1e-9


@dataclass(frozen=True)
class MixerOutput:
    alpha: np.ndarray
    beta: np.ndarray
    thrust: np.ndarray
    omega: np.ndarray
    ropes: np.ndarray
    servo_angles: np.ndarray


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

    def mix(self, forces, previous_beta=None, lengths=None) -> MixerOutput:
        # Called on every allocate(): the same arithmetic as written out in the module docstring, in
        # as few NumPy calls as it takes (each costs about a microsecond on these 4-element arrays).
        f = np.asarray(forces, dtype=float).reshape(4, 3)
        base = self._default_ropes if lengths is None else np.repeat(np.asarray(lengths, dtype=float), 3)
        fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
        squares = f * f
        horizontal = np.sqrt(squares[:, 0] + squares[:, 1])
        thrust = np.sqrt(horizontal * horizontal + squares[:, 2])
        alpha = np.arctan2(horizontal, fz)
        beta = np.arctan2(fy, fx)
        straight = horizontal <= STRAIGHT_TOLERANCE * thrust
        if straight.any():
            held = 0.0 if previous_beta is None else np.asarray(previous_beta, dtype=float)
            beta = np.where(straight, held, beta)
            alpha = np.where(straight, 0.0, alpha)
        omega = np.sqrt(thrust) / self._sqrt_ct
        # bend tilt vector: alpha (cos(beta + pi), sin(beta + pi)) = -alpha (cos beta, sin beta)
        tilt = np.empty((4, 2))
        minus_alpha = -alpha
        np.multiply(minus_alpha, np.cos(beta), out=tilt[:, 0])
        np.multiply(minus_alpha, np.sin(beta), out=tilt[:, 1])
        ropes = (base + self._rope_map @ tilt.reshape(8)).reshape(4, 3)
        servo = svpn.servo_angles_from_ropes(ropes, self.params.nozzle_length, self.params.reel_radius)
        return MixerOutput(alpha=alpha, beta=beta, thrust=thrust, omega=omega, ropes=ropes, servo_angles=servo)


def forces_from_commands(alpha, beta, thrust) -> np.ndarray:
    """Nozzle forces (4x3) of commands: f_i = T_i u(alpha_i, beta_i)."""
    alpha, beta, thrust = (np.asarray(v, dtype=float) for v in (alpha, beta, thrust))
    return thrust[:, None] * np.column_stack([np.sin(alpha) * np.cos(beta), np.sin(alpha) * np.sin(beta), np.cos(alpha)])
