"""The one result of an allocation: commands down to servo angles, the wrench met and the rest."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from ..fast_dataclass import fast_frozen_init


class Status(str, Enum):
    """How an allocation ended. ``str`` values are what CSV files and logs carry."""

    OK = "ok"  #: the demand was met to ATTAINED_TOLERANCE (the paper's pinv may still break limits: see limit_violation)
    DEGRADED = "degraded"  #: the demand was unattainable; the command meets it as well as the priorities allow
    FALLBACK = "fallback"  #: the solver failed; the documented safe command was used (see ``message``)
    INVALID = "invalid"  #: the demand itself was unusable (used by batch tools for bad input rows)

    def __str__(self) -> str:
        return self.value


@fast_frozen_init  # built every control period (fast_dataclass.py)
@dataclass(frozen=True)
class AllocationResult:
    """One allocation. Arrays are per nozzle (rows 0..3 are nozzles 1..4); SI units, radians.

    - ``forces`` (4x3) [N], body axes; ``alpha``, ``beta`` (4) [rad]; ``thrust`` (4) [N];
      ``omega`` (4) [rad/s]; ``ropes`` (4x3) [m]; ``servo_angles`` (4x3) [rad].
    - ``wrench_demand``, ``wrench_achieved`` (6): demand and what the allocator's own effectiveness
      model gives for ``forces``; ``wrench_unallocated = demand - achieved`` (for anti-windup).
    - ``limit_violation`` [N]: largest breach of any nozzle limit (0 when all hold), see
      :func:`~flexbee_opt.allocation.limits.limit_violation`.
    - ``solve_time`` [s]: wall time of the solver proper; ``iterations``: the solver's count (0 for closed forms).
    """

    method: str
    status: Status
    forces: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    thrust: np.ndarray
    omega: np.ndarray
    ropes: np.ndarray
    servo_angles: np.ndarray
    wrench_demand: np.ndarray
    wrench_achieved: np.ndarray
    limit_violation: float
    solve_time: float
    iterations: int
    message: str = ""
    extras: dict = field(default_factory=dict)

    @property
    def wrench_unallocated(self) -> np.ndarray:
        return self.wrench_demand - self.wrench_achieved

    @property
    def found(self) -> bool:
        """True unless the safe fallback was used."""
        return self.status in (Status.OK, Status.DEGRADED)

    @property
    def forces_flat(self) -> np.ndarray:
        """Nozzle-major forces (12): f1x, f1y, f1z, f2x, ..."""
        return self.forces.reshape(-1)

    def relative_wrench_error(self) -> float:
        """|demand - achieved| / max(|demand|, 1)."""
        return relative_error(self.wrench_demand, self.wrench_achieved)


def relative_error(demand: np.ndarray, achieved: np.ndarray) -> float:
    """|demand - achieved| / max(|demand|, 1), scaled first so that a 1e300 demand does not overflow."""
    # sqrt(x . x) is what np.linalg.norm computes for a vector, without its overhead (hot path).
    values = np.asarray(demand, dtype=float).reshape(-1).tolist()
    if any(map(math.isnan, values)):  # np.max propagates a NaN, Python's max need not
        scale = max(float(np.abs(demand).max()), 1.0)
    else:
        scale = max(max(map(abs, values)), 1.0)  # np.abs(demand).max() on Python floats
    error = demand - achieved
    scaled = demand
    if scale != 1.0:  # x / 1.0 is x: the division only where it changes something
        error, scaled = error / scale, demand / scale
    return math.sqrt(float(error @ error)) / max(math.sqrt(float(scaled @ scaled)), 1.0 / scale)
