"""Per-nozzle limits the allocators respect, and how far a set of forces breaks them.

Per nozzle (docs/conventions.md section 4): the tilt cone |f_xy| <= tan(alpha_max) f_z, and the thrust band
T_min <= |f| <= T_max. With a control period, rate limits relative to the previous command: the
fan lag bounds the thrust change, the servo slew bounds the change of the tilt vector.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np

from ..params import FlexbeeParams

#: limit_violation of forces whose breach overflows a float [N].
BREACH_OVERFLOW = sys.float_info.max


@dataclass(frozen=True)
class NozzleLimits:
    """Limits of one nozzle, the same for all four: ``alpha_max`` [rad], ``thrust_min``/``thrust_max`` [N]."""

    alpha_max: float
    thrust_min: float
    thrust_max: float

    @classmethod
    def from_params(cls, params: FlexbeeParams) -> NozzleLimits:
        return cls(params.alpha_max, params.thrust_min, params.thrust_max)

    @property
    def tan_alpha_max(self) -> float:
        return math.tan(self.alpha_max)


@dataclass(frozen=True)
class RateLimits:
    """Largest change per control period ``dt`` [s]: thrust [N] and tilt-vector [rad] steps.

    Thrust: the fan's first-order lag closes the fraction 1 - exp(-dt / tau) of a step per period,
    so a full-range step moves at most (T_max - T_min)(1 - exp(-dt / tau)). Tilt: the servo slew
    moves each rope by at most reel_radius * servo_rate * dt, and a tilt-vector step da changes a
    rope by h |da| at most, so |da| <= reel_radius * servo_rate * dt / h keeps every rope within.
    """

    dt: float
    thrust_step: float
    tilt_step: float

    @classmethod
    def from_params(cls, params: FlexbeeParams, dt: float) -> RateLimits:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt (control period) must be positive and finite, got {dt!r}")
        thrust_step = (params.thrust_max - params.thrust_min) * (1.0 - math.exp(-dt / params.motor_time_constant))
        tilt_step = params.servo_rope_rate_max * dt / params.rope_radius
        return cls(dt=dt, thrust_step=thrust_step, tilt_step=tilt_step)


def limit_violation(forces, limits: NozzleLimits) -> float:
    """Largest breach [N] of the tilt cone or the thrust band over the nozzles (0 when all hold).

    The cone breach is measured as |f_xy| - tan(alpha_max) f_z, i.e. in newtons of horizontal force.
    """
    # On the hot path of every allocate(): NumPy for the two hypots, the rest on Python floats (each NumPy call costs
    # more than the arithmetic on these 4-element arrays). max(T_min - norm) = T_min - min(norm) exactly, as rounded
    # subtraction is monotone.
    f = np.asarray(forces, dtype=float).reshape(4, 3)
    horizontal = np.hypot(f[:, 0], f[:, 1])  # hypot: the squares of 1e200 N do not overflow
    norm = np.hypot(horizontal, f[:, 2]).tolist()
    tan_alpha_max = limits.tan_alpha_max
    cones = [h - tan_alpha_max * z for h, z in zip(horizontal.tolist(), f[:, 2].tolist())]
    if any(map(math.isnan, cones)) or any(map(math.isnan, norm)):
        return BREACH_OVERFLOW  # NaN forces: a NumPy max would be NaN, hence the overflow value below
    cone, norm_min, norm_max = cones[0], norm[0], norm[0]  # max() and min() written out: the builtins cost more
    for k in (1, 2, 3):
        if cones[k] > cone:
            cone = cones[k]
        if norm[k] < norm_min:
            norm_min = norm[k]
        if norm[k] > norm_max:
            norm_max = norm[k]
    breach = 0.0
    for candidate in (cone, limits.thrust_min - norm_min, norm_max - limits.thrust_max):
        if candidate > breach:
            breach = candidate
    if not math.isfinite(breach) or not (math.isfinite(cone) and math.isfinite(norm_max)):
        return BREACH_OVERFLOW  # forces near the float range (a 1e308 demand): a finite "beyond anything"
    return breach
