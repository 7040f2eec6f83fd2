"""Nozzle shapes: the four nozzles' thrust tilt and azimuth, grasp shapes, and what a locked shape can control.

A shape is data every layer speaks: scenarios schedule shapes, the grasp planner chooses them, the
controllers lock to them. It lives here, below ``control/``, so none of them imports upward.

With the shapes locked the vehicle is a quadrotor (docs/conventions.md section 6): the four thrusts reach
(Fz, Mx, My, Mz) through a 4x4 map B (columns = thrusts), built from the effectiveness model at
the locked shape (:class:`ThrustMap`). :func:`check_locked_shape` reports the rank of B and which
axes it cannot move: all-radial bends lose yaw unless k_q > 0; skewing the bends alternately by +d,
-d restores it; a uniform skew does not.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .effectiveness import command_tilts, nozzle_wrench
from .params import FlexbeeParams

SKEW_PATTERNS = ("alternate", "uniform")


@dataclass(frozen=True)
class NozzleShape:
    """Thrust tilt ``alpha`` (4) and thrust azimuth ``beta`` (4) of the four nozzles [rad]."""

    alpha: np.ndarray
    beta: np.ndarray


def shape_arrays(shape: NozzleShape) -> tuple[np.ndarray, np.ndarray]:
    """(alpha, beta) as float arrays of 4, or a ValueError naming the shape if they are not 4 finite values."""
    alpha = np.asarray(shape.alpha, dtype=float).reshape(-1)
    beta = np.asarray(shape.beta, dtype=float).reshape(-1)
    if alpha.size != 4 or beta.size != 4 or not (np.all(np.isfinite(alpha)) and np.all(np.isfinite(beta))):
        raise ValueError(f"a nozzle shape needs 4 finite alpha and 4 finite beta, got {shape!r}")
    return alpha, beta


def grasp_shape(params: FlexbeeParams, alpha: float, *, inward: bool = True, skew: float = 0.0,
                pattern: str = "alternate") -> NozzleShape:
    """All four nozzles bent by ``alpha``, exits toward (``inward``) or away from the centre, skewed by ``skew``.

    ``pattern``: ``alternate`` (+skew on nozzles 1, 3; -skew on 2, 4) or ``uniform`` (+skew on all).
    Exits inward means bend azimuth psi_i + pi, so the thrust azimuth beta = psi_i (pointing outward).
    """
    if pattern not in SKEW_PATTERNS:
        raise ValueError(f"skew pattern must be 'alternate' or 'uniform', got {pattern!r}")
    psi = np.asarray(params.nozzle_azimuths)
    signs = np.array([1.0, -1.0, 1.0, -1.0]) if pattern == "alternate" else np.ones(4)
    beta = psi + (0.0 if inward else np.pi) + signs * skew
    return NozzleShape(alpha=np.full(4, float(alpha)), beta=np.arctan2(np.sin(beta), np.cos(beta)))


#: Names of the rows of the locked map, in order.
LOCKED_AXES = ("Fz", "Mx", "My", "Mz")

#: Singular values below this fraction of the largest (of the map with moments divided by l) count as zero.
RANK_TOLERANCE = 1e-6


class ThrustMap:
    """The wrench per newton of each nozzle's thrust at a shape: 6x4, from the exact effectiveness model."""

    def __init__(self, params: FlexbeeParams):
        self.params = params
        alpha, beta, thrust = (ca.SX.sym(n, 4) for n in ("alpha", "beta", "thrust"))
        wrench = nozzle_wrench(params, arm="exact", reaction_torque=True, tilts=command_tilts(alpha, beta),
                               thrusts=thrust)
        self._jacobian = ca.Function("locked_thrust_map", [alpha, beta], [ca.jacobian(wrench, thrust)])

    def __call__(self, shape: NozzleShape) -> np.ndarray:
        alpha, beta = shape_arrays(shape)
        return np.array(self._jacobian(alpha, beta))


@dataclass(frozen=True)
class LockedMapReport:
    """Controllability of a locked shape.

    ``matrix``: B (4x4), rows (Fz, Mx, My, Mz) [N/N, N m/N], columns = thrusts 1..4.
    ``singular_values``: of B with the moment rows divided by the arm length l (so rows compare).
    ``uncontrollable_axes``: axes whose unit vector lies mostly (> 50 % of its norm squared) in the
    left null space of B: no thrust change moves them independently of the others.
    """

    shape: NozzleShape
    matrix: np.ndarray
    rank: int
    singular_values: np.ndarray
    uncontrollable_axes: tuple[str, ...]

    @property
    def full_rank(self) -> bool:
        return self.rank == len(LOCKED_AXES)

    def describe(self) -> str:
        if self.full_rank:
            return "locked shape: rank 4, Fz, Mx, My, Mz all controllable"
        return (f"locked shape: rank {self.rank} of 4; uncontrollable: {', '.join(self.uncontrollable_axes) or 'none'}"
                f" (singular values {np.array2string(self.singular_values, precision=3)})")


def check_locked_shape(params: FlexbeeParams, shape: NozzleShape, thrust_map: ThrustMap | None = None
                       ) -> LockedMapReport:
    """Rank and uncontrollable axes of the (Fz, Mx, My, Mz) map at ``shape``."""
    full = (thrust_map or ThrustMap(params))(shape)
    matrix = full[2:6, :]
    scaled = matrix / np.array([1.0, params.arm_length, params.arm_length, params.arm_length])[:, None]
    left, singular, _ = np.linalg.svd(scaled)
    rank = int(np.sum(singular > RANK_TOLERANCE * singular[0]))
    null_space = left[:, rank:]
    weight = np.sum(null_space ** 2, axis=1)  # |projection of each axis' unit vector on the null space|^2
    uncontrollable = tuple(axis for axis, w in zip(LOCKED_AXES, weight) if w > 0.5)
    return LockedMapReport(shape=shape, matrix=matrix, rank=rank, singular_values=singular,
                           uncontrollable_axes=uncontrollable)


def minimum_jerk(fraction: float) -> float:
    """10 s^3 - 15 s^4 + 6 s^5: 0 -> 1 with zero rate and acceleration at both ends."""
    s = min(max(fraction, 0.0), 1.0)
    return s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)


def blend_shapes(start: NozzleShape, end: NozzleShape, fraction: float) -> NozzleShape:
    """Shape a fraction of the way from ``start`` to ``end``, blending the tilt vectors alpha (cos beta, sin beta).

    Where a nozzle passes through the straight shape its azimuth is undefined; it keeps the azimuth of
    whichever end is bent, so the servos do not swing a straight nozzle.
    """
    s = minimum_jerk(fraction)
    a0, b0 = np.asarray(start.alpha, float), np.asarray(start.beta, float)
    a1, b1 = np.asarray(end.alpha, float), np.asarray(end.beta, float)
    tilt = (1 - s) * a0[:, None] * np.column_stack([np.cos(b0), np.sin(b0)]) \
        + s * a1[:, None] * np.column_stack([np.cos(b1), np.sin(b1)])
    alpha = np.hypot(tilt[:, 0], tilt[:, 1])
    held = np.where(a1 > 0, b1, b0)
    beta = np.where(alpha > 1e-12, np.arctan2(tilt[:, 1], tilt[:, 0]), held)
    return NozzleShape(alpha=alpha, beta=beta)
