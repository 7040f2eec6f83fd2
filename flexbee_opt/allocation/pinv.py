"""The paper's allocator: f = A+ w with A+ = A^T (A A^T)^-1, then the soft mixer.

``saturate="off"`` is the paper: the forces may break the tilt cone and thrust band.
``saturate="clip"`` clips each nozzle into its limits afterwards (tilt to alpha_max keeping the
azimuth, then thrust into [T_min, T_max]), as PX4 and Voliro do after their pseudo-inverse: the
limits then hold, but the wrench is no longer met and the error lands on whatever axis it lands on.

With ``"off"`` the forces may ask for what no nozzle can do (a downward force, a tilt past alpha_max):
the mixer then commands the closest feasible force (mixer.py), the result's ``forces`` and
``wrench_achieved`` are those of the commands, ``limit_violation`` reports how far the paper's
forces broke the limits (``extras["requested_forces"]`` holds them) and the status is ``degraded``
when the commands miss the demand. A demand so large that A+ w overflows gives status ``invalid``
with the documented safe command (base.py), never ``ok`` with inf.
"""

from __future__ import annotations

import numpy as np

from ..params import FlexbeeParams
from .base import Allocator, Previous, Solution, register_allocator

SATURATE_MODES = ("off", "clip")


@register_allocator
class PseudoInverseAllocator(Allocator):
    name = "pinv"
    model = "paper"

    def __init__(self, params: FlexbeeParams | None = None, *, saturate: str = "off"):
        super().__init__(params)
        if saturate not in SATURATE_MODES:
            raise ValueError(f"saturate must be one of {SATURATE_MODES}, got {saturate!r}")
        self.saturate = saturate
        A = self._A
        self.pseudo_inverse = A.T @ np.linalg.inv(A @ A.T)

    def _solve(self, wrench: np.ndarray, previous: Previous | None) -> Solution:
        forces = self.pseudo_inverse @ wrench  # an overflow is reported (status invalid, base.py)
        if self.saturate == "clip":
            forces = clip_to_limits(forces, self.limits)
        return Solution(forces=forces)


def clip_to_limits(forces: np.ndarray, limits) -> np.ndarray:
    """Each nozzle's force with its tilt clipped to alpha_max and its norm into [T_min, T_max]."""
    f = np.asarray(forces, dtype=float).reshape(4, 3)
    norm = np.linalg.norm(f, axis=1)
    horizontal = np.hypot(f[:, 0], f[:, 1])
    alpha = np.minimum(np.arctan2(horizontal, f[:, 2]), limits.alpha_max)
    beta = np.arctan2(f[:, 1], f[:, 0])
    thrust = np.clip(norm, limits.thrust_min, limits.thrust_max)
    clipped = thrust[:, None] * np.column_stack([np.sin(alpha) * np.cos(beta), np.sin(alpha) * np.sin(beta),
                                                 np.cos(alpha)])
    return clipped.reshape(12)


@register_allocator
class ClippedPseudoInverseAllocator(PseudoInverseAllocator):
    """``pinv-clip``: the pseudo-inverse with ``saturate="clip"`` (each nozzle clipped into its limits)."""

    name = "pinv-clip"

    def __init__(self, params: FlexbeeParams | None = None, *, saturate: str = "clip"):
        super().__init__(params, saturate=saturate)
