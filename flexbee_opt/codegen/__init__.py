"""Embedded C code generation for the allocation chain (wrench -> forces -> commands -> ropes -> servos).

- :mod:`.tables`: the numbers of the generated C, derived from the Python ``qp`` allocator's problem
  description (:class:`~flexbee_opt.allocation.qp_problem.AllocationQP`) and the same ``FlexbeeParams``.
- :mod:`.generator`: writes the self-contained C99 project (header contract ``flexbee_alloc.h``,
  sources, the vendored DAQP solver core, Makefile, README).
- :mod:`.output`: where a project may be written (manifest, refusals) and atomic writes.
- :mod:`.toolchain`: builds it (host, sanitizers, Cortex-M4F) and runs its harnesses and the
  Cortex-M4F/M7 instruction counters.

See docs/codegen.md for the route choice, the contract and the numbers.
"""

from .generator import (
    EMBEDDED_PROFILE,
    PROFILES,
    GeneratedProject,
    PolytopeProfile,
    generate_allocator,
    write_demo_demands,
)
from .tables import AllocatorTables

__all__ = ["EMBEDDED_PROFILE", "PROFILES", "AllocatorTables", "GeneratedProject", "PolytopeProfile", "generate_allocator",
           "write_demo_demands"]
