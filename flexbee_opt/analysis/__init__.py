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

__all__ = [
    "RESIDUAL_TOLERANCE",
    "AttainabilityProblem",
    "AttainabilityResult",
    "AttainabilitySolver",
    "RayExtent",
    "SetDistance",
    "SolverFailed",
    "ThrustFloor",
    "Verdict",
    "hover_wrench",
]
