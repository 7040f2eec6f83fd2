"""Control allocation: a wrench demand -> nozzle forces -> (alpha, beta, thrust, omega) -> ropes -> servos.

``make_allocator(name, params, **options)`` builds one of :func:`available_allocators`; every
allocator's ``allocate(wrench, previous=None)`` returns an :class:`AllocationResult`.
"""

from . import pinv  # noqa: F401  (registers "pinv")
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
from .result import AllocationResult, Status

__all__ = [
    "ATTAINED_TOLERANCE",
    "AllocationResult",
    "Allocator",
    "AllocatorNotFound",
    "MixerOutput",
    "NozzleLimits",
    "RateLimits",
    "SoftMixer",
    "Status",
    "available_allocators",
    "forces_from_commands",
    "limit_violation",
    "make_allocator",
    "register_allocator",
]
