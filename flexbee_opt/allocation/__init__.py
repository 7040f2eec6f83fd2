"""Control allocation: a wrench demand -> nozzle forces -> (alpha, beta, thrust, omega) -> ropes -> servos.

``make_allocator(name, params, **options)`` builds one of :func:`available_allocators`; every
allocator's ``allocate(wrench, previous=None)`` returns an :class:`AllocationResult`.
"""

from . import exact, pinv, qp  # noqa: F401  (register "exact", "pinv", "qp")
from .base import (
    ATTAINED_TOLERANCE,
    Allocator,
    AllocatorNotFound,
    available_allocators,
    make_allocator,
    register_allocator,
)
from .limits import NozzleLimits, RateLimits, limit_violation
from .mixer import MixerOutput, SoftMixer, forces_from_commands
from .qp_backends import BackendNotFound, available_backends
from .qp_problem import AllocationQP
from .result import AllocationResult, Status

__all__ = [
    "ATTAINED_TOLERANCE",
    "AllocationQP",
    "AllocationResult",
    "Allocator",
    "AllocatorNotFound",
    "BackendNotFound",
    "MixerOutput",
    "NozzleLimits",
    "RateLimits",
    "SoftMixer",
    "Status",
    "available_allocators",
    "available_backends",
    "forces_from_commands",
    "limit_violation",
    "make_allocator",
    "register_allocator",
]
