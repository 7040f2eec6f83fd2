"""Analyses of the vehicle's capabilities: which wrench demands are attainable, and seeded demand sets."""

from .attainable import (
    RESIDUAL_TOLERANCE,
    AttainabilityProblem,
    AttainabilityResult,
    AttainabilitySolver,
    RayExtent,
    SetDistance,
    SolverFailed,
    ThrustFloor,
    Verdict,
    hover_wrench,
)
from .wrench_tolerance import COARSE_WRENCH_TOLERANCE, DEFAULT_WRENCH_TOLERANCE, WrenchTolerance, wrench_met

__all__ = [
    "COARSE_WRENCH_TOLERANCE",
    "DEFAULT_WRENCH_TOLERANCE",
    "RESIDUAL_TOLERANCE",
    "AttainabilityProblem",
    "AttainabilityResult",
    "AttainabilitySolver",
    "RayExtent",
    "SetDistance",
    "SolverFailed",
    "ThrustFloor",
    "Verdict",
    "WrenchTolerance",
    "hover_wrench",
    "wrench_met",
]
