"""What every allocator shares: input checks, the mixer, the result, the registry by name.

An allocator is built once from the parameters and its options, then called per demand::

    allocator = make_allocator("qp", params, backend="osqp")
    result = allocator.allocate(wrench, previous=last_result)

Subclasses implement :meth:`Allocator._solve` (wrench -> 12 forces) and say which effectiveness
model their achieved wrench is measured in (``model = "paper"`` or ``"exact"``).

Safe fallback (status ``fallback``): when a solver fails, the command is the previous forces if
they were given and within limits, otherwise all nozzles straight with the demanded F_z shared
equally and clipped into the thrust band: level, bounded and never NaN. An allocator may offer a
better command that it knows is within the limits (``Solution.fallback_forces``; ``exact`` offers
its warm-start QP answer); it is used only if it is finite and within the limits.

Threads: :meth:`Allocator.allocate` holds a per-object lock, so one allocator shared by threads gives
the answers of sequential calls (the solvers' warm starts and workspaces are not re-entrant: DAQP and
CasADi crash when entered twice). Processes: an allocator pickles *by construction*
(:meth:`Allocator.__reduce__` rebuilds it from its class and constructor arguments; solver objects
do not pickle), which is what process-pool workers need. docs/reliability.md.
"""

from __future__ import annotations

import math
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..effectiveness import Effectiveness
from ..fast_dataclass import fast_frozen_init
from ..params import FlexbeeParams
from .limits import NozzleLimits, limit_violation
from .mixer import SoftMixer
from .result import AllocationResult, Status, relative_error

#: Demands met to this relative wrench error count as attained (``ok``).
ATTAINED_TOLERANCE = 1e-3
#: Demands with every component below this [N, N m] cannot overflow a float on the way (np.errstate,
#: a few microseconds a call, is entered only above it).
QUIET_BELOW = 1e100


class AllocatorNotFound(ValueError):
    """An allocator name that is not registered; the message lists the available ones."""


@fast_frozen_init  # built every control period (fast_dataclass.py)
@dataclass(frozen=True)
class Solution:
    """What :meth:`Allocator._solve` returns."""

    forces: np.ndarray  # (12,) nozzle-major
    iterations: int = 0
    solved: bool = True  # False: the solver failed, use the fallback
    message: str = ""
    extras: dict | None = None
    fallback_forces: np.ndarray | None = None  # with solved=False: a better safe command than safe_forces()
    limit_violation: float | None = None  # of ``forces``, when the allocator computed it already


@fast_frozen_init  # built every control period (fast_dataclass.py)
@dataclass(frozen=True)
class Previous:
    """The previous command an allocation may start from or be rate-limited against."""

    forces: np.ndarray  # (12,)
    beta: np.ndarray | None  # (4,), the previous azimuths (held where a nozzle is straight)

    @classmethod
    def coerce(cls, previous) -> Previous | None:
        if previous is None:
            return None
        if isinstance(previous, AllocationResult):
            return cls(forces=previous.forces_flat.copy(), beta=previous.beta.copy())
        forces = check_vector("previous", previous, 12)
        f = forces.reshape(4, 3)
        return cls(forces=forces, beta=np.arctan2(f[:, 1], f[:, 0]))


def check_vector(name: str, value, size: int) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be {size} numbers, got {value!r}") from error
    if array.shape not in ((size,), (size, 1), (1, size)):
        raise ValueError(f"{name} must have shape ({size},), got {array.shape}")
    array = array.reshape(size)
    if not all(map(math.isfinite, array.tolist())):  # on Python floats: a tenth of np.isfinite(...).all()'s cost
        raise ValueError(f"{name} has non-finite entries at indices {np.flatnonzero(~np.isfinite(array)).tolist()}")
    return array


class Allocator(ABC):
    """Base of all allocators; see the module docstring."""

    name: ClassVar[str]
    model: ClassVar[str] = "paper"

    def __new__(cls, *args, **options):
        # Record the constructor arguments for __reduce__ (pickling by construction) and the lock,
        # before any subclass __init__ runs.
        self = super().__new__(cls)
        self._constructor_args = (args, dict(options))
        self._lock = threading.Lock()
        return self

    def __reduce__(self):
        args, options = self._constructor_args
        return (_rebuild, (type(self), args, options))

    def __init__(self, params: FlexbeeParams | None = None):
        self.params = params if params is not None else FlexbeeParams()
        self.limits = NozzleLimits.from_params(self.params)
        self.effectiveness = Effectiveness.from_params(self.params)
        self.mixer = SoftMixer(self.params)
        self._A = self.effectiveness.matrix_paper

    @abstractmethod
    def _solve(self, wrench: np.ndarray, previous: Previous | None) -> Solution:
        """Forces (12) for the demand; raise nothing for solver trouble, return ``solved=False``."""

    def achieved_wrench(self, forces: np.ndarray) -> np.ndarray:
        """The wrench of ``forces`` in this allocator's effectiveness model."""
        if self.model == "paper":
            return self._A @ forces
        return np.asarray(self.effectiveness.wrench_from_forces_exact(forces, self.effectiveness.default_lengths())
                          ).reshape(6)

    def allocate(self, wrench, previous=None) -> AllocationResult:
        """The allocation of ``wrench`` (6) [N, N m], optionally from the ``previous`` command; thread-safe."""
        demand = check_vector("wrench", wrench, 6)
        prev = Previous.coerce(previous)
        with self._lock:
            if max(map(abs, demand.tolist())) < QUIET_BELOW:  # finite (checked): np.abs(demand).max()'s value
                return self._allocate(demand, prev)
            # a huge demand may overflow: detected and reported (status invalid), not warned about
            with np.errstate(over="ignore", invalid="ignore"):
                return self._allocate(demand, prev)

    def _allocate(self, demand: np.ndarray, prev: Previous | None) -> AllocationResult:
        start = time.perf_counter()
        solution = self._solve(demand, prev)
        solve_time = time.perf_counter() - start
        forces = np.asarray(solution.forces, dtype=float).reshape(12)
        status, message = None, solution.message
        violation = solution.limit_violation
        if not solution.solved or not all(map(math.isfinite, forces.tolist())):
            # A solver that failed: fallback. A closed form that overflowed (pinv of a 1e308 demand): the
            # demand is unusable, invalid. Either way the documented safe command, never inf/NaN.
            overflow = solution.solved
            violation = None
            usable = (solution.fallback_forces is not None and np.all(np.isfinite(solution.fallback_forces))
                      and limit_violation(solution.fallback_forces, self.limits) <= 1e-9)
            forces = (np.asarray(solution.fallback_forces, dtype=float).reshape(12) if usable
                      else self.safe_forces(demand, prev))
            status = Status.INVALID if overflow else Status.FALLBACK
            message = message or ("non-finite intermediate values (the demand overflows): safe command" if overflow
                                  else "solver returned non-finite forces")
        if violation is None:  # computed once: the solver's own figure when it has one
            violation = limit_violation(forces, self.limits)
        mixed = self.mixer.mix(forces, previous_beta=None if prev is None else prev.beta)
        if not (all(map(math.isfinite, mixed.forces.reshape(-1).tolist()))
                and all(map(math.isfinite, mixed.thrust.tolist()))):
            # forces so large their norm overflows (|f| > 1.8e308 N): unusable, the safe command
            forces = self.safe_forces(demand, prev)
            violation, status = limit_violation(forces, self.limits), Status.INVALID
            message = "non-finite intermediate values (the demand overflows): safe command"
            mixed = self.mixer.mix(forces, previous_beta=None if prev is None else prev.beta)
        extras = dict(solution.extras) if solution.extras else {}
        if mixed.saturated:  # the mixer commanded the closest feasible forces: report those (mixer.py)
            extras["requested_forces"] = forces.reshape(4, 3)
            forces = mixed.forces.reshape(12)
            violation = max(violation, limit_violation(forces, self.limits))
        achieved = self.achieved_wrench(forces)
        if status is None:
            status = Status.OK if relative_error(demand, achieved) <= ATTAINED_TOLERANCE else Status.DEGRADED
        return AllocationResult(
            method=self.name, status=status, forces=forces.reshape(4, 3), alpha=mixed.alpha, beta=mixed.beta,
            thrust=mixed.thrust, omega=mixed.omega, ropes=mixed.ropes, servo_angles=mixed.servo_angles,
            wrench_demand=demand, wrench_achieved=achieved, limit_violation=violation,
            solve_time=solve_time, iterations=int(solution.iterations), message=message,
            extras=extras,
        )

    def safe_forces(self, wrench: np.ndarray, previous: Previous | None) -> np.ndarray:
        """The documented fallback command (module docstring)."""
        if previous is not None and limit_violation(previous.forces, self.limits) <= 1e-9:
            return previous.forces.copy()
        thrust = float(np.clip(wrench[2] / 4.0, self.limits.thrust_min, self.limits.thrust_max))
        return np.tile([0.0, 0.0, thrust], 4)


def _rebuild(cls, args, options):
    """Unpickling: a fresh object from the recorded constructor arguments."""
    return cls(*args, **options)


_REGISTRY: dict[str, type[Allocator]] = {}


def register_allocator(cls: type[Allocator]) -> type[Allocator]:
    """Class decorator: make ``cls`` available to :func:`make_allocator` under ``cls.name``."""
    _REGISTRY[cls.name] = cls
    return cls


def available_allocators() -> list[str]:
    return sorted(_REGISTRY)


def make_allocator(name: str, params: FlexbeeParams | None = None, **options) -> Allocator:
    """Build the allocator registered as ``name`` with its options (see each class)."""
    try:
        cls = _REGISTRY[name]
    except KeyError:
        raise AllocatorNotFound(
            f"unknown allocator {name!r}; available: {', '.join(available_allocators())}") from None
    return cls(params, **options)
