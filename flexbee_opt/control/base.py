"""What every controller shares: the reference it tracks, the command it returns, the interface.

A controller runs at a fixed period ``dt`` against the shared plant with ``inputs="commands"``:
``compute(t, x, reference)`` returns a :class:`ControlOutput` whose ``commands`` are the plant input
u = [alpha(4), beta(4), thrust(4)] (rad, rad, N). Every controller reports what it did (status,
solve time, the allocation it used) rather than hiding a failure.

Threads: a controller carries state from step to step, so it refuses shared use: a second thread
entering ``compute``/``reset`` while another is inside raises
:class:`~flexbee_opt.concurrency.ConcurrentUseError` (one controller per thread). Processes: a
controller pickles *by construction* (rebuilt from its class and constructor arguments; state set
later, e.g. by ``reset``, is not carried). docs/reliability.md.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import numpy as np

from ..allocation.result import AllocationResult
from ..fast_dataclass import fast_frozen_init
from ..concurrency import ConcurrentUseError, exclusive, init_guard  # noqa: F401  (ConcurrentUseError: re-exported)
from ..shapes import NozzleShape  # also imported from here by control.modes and perching.flight


class Mode(str, Enum):
    """Flight modes (docs/conventions.md section 6). ``str`` values are what logs carry in the ``mode`` column."""

    FULLY_ACTUATED = "fully_actuated"
    TRANSITION = "transition"  #: nozzles moving between free and locked shapes
    LOCKED = "locked"  #: nozzle shapes fixed, only the fan thrusts move (grasping, under-actuated flight)
    PERCHED = "perched"  #: gripping an object, fans at idle (the grip shape held)

    def __str__(self) -> str:
        return self.value


@fast_frozen_init  # built every control period (fast_dataclass.py)
@dataclass(frozen=True)
class Reference:
    """Desired state at one time: world ENU position/velocity/acceleration, body-to-world attitude."""

    position: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    attitude: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    mode: Mode = Mode.FULLY_ACTUATED
    nozzle_shape: NozzleShape | None = None  #: the locked or scheduled shape, where the mode has one
    contact: bool = False  #: an object may be holding the vehicle (gripping, perched, releasing)


class Trajectory(Protocol):
    """A reference over time: what scenarios provide and what predictive controllers look ahead in."""

    def reference(self, t: float) -> Reference:
        """The reference at time ``t`` [s] (mode and scheduled nozzle shape included)."""
        ...


@fast_frozen_init  # built every control period (fast_dataclass.py)
@dataclass(frozen=True)
class ControlOutput:
    """One control step's result.

    ``commands``: plant input (12). ``wrench``: the body wrench the controller demanded (6), or the
    wrench of its commands where it optimises forces directly (NMPC). ``status``: ``ok``, or what
    went wrong and which documented fallback was used (``fallback``); ``message`` says why.
    """

    commands: np.ndarray
    wrench: np.ndarray
    mode: Mode = Mode.FULLY_ACTUATED
    allocation: AllocationResult | None = None
    status: str = "ok"
    message: str = ""
    solve_time: float = 0.0
    iterations: int = 0


class Controller(ABC):
    """A discrete-time controller at period ``dt`` [s]."""

    dt: float

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        for name in ("compute", "reset"):  # every subclass's own compute/reset refuses shared use
            method = cls.__dict__.get(name)
            if method is not None and not getattr(method, "_exclusive", False) \
                    and not getattr(method, "__isabstractmethod__", False):
                setattr(cls, name, exclusive(method))

    def __new__(cls, *args, **options):
        # Constructor arguments for __reduce__ (pickling by construction), and the thread guard.
        self = super().__new__(cls)
        self._constructor_args = (args, dict(options))
        init_guard(self, "controller")
        return self

    def __reduce__(self):
        args, options = self._constructor_args
        return (_rebuild, (type(self), args, options))

    @abstractmethod
    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        """Clear integrators, warm starts and held commands before a run from state ``x0``."""

    @abstractmethod
    def compute(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        """The command to hold over [t, t + dt)."""

    def adopt_drag(self, quadratic, linear) -> None:
        """The flight's body-axis drag coefficients (quadratic [N/(m/s)^2], linear [N/(m/s)], 3 each), which
        :func:`~flexbee_opt.simulation.simulate` passes on; a controller with a drag model uses them, unless given
        its own. The others ignore them."""

    def adopt_command_delay(self, delay: float) -> None:
        """The flight's command delay [s] (its commands act this long after the state they read), which
        :func:`~flexbee_opt.simulation.simulate` passes on; controllers that predict across it use it, unless
        given their own. The others ignore it."""


def _rebuild(cls, args, options):
    """Unpickling: a fresh controller from the recorded constructor arguments."""
    return cls(*args, **options)
