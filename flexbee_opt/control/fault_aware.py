"""An allocator told of scheduled fan faults, and the controller wrapper that tells it the time.

A fan fault (``[[uncertainty.fan_faults]]``, flexbee_opt.conditions) makes nozzle i deliver g_i times the thrust
it is commanded. An allocator not told keeps believing in four equal fans: the wrench it plans is not the wrench
the vehicle gets, and the loops' integrators have to find the difference. The told allocator
(:class:`FaultAwareAllocator`) switches at the fault's time to :class:`DegradedQPAllocator`: the QP of
:mod:`~flexbee_opt.allocation.qp_problem` on the delivered wrench map A diag(g) (g repeated per force
component). Its variables stay the commanded forces, whose limits are the nominal ones, so the delivered force
of nozzle i is held in g_i times the limits: its thrust band lowered to [g_i T_min, g_i T_max], the tilt cone
unchanged (a cone is scale-invariant). The command then asks the degraded fan for 1/g_i of what it must deliver.

Detection is assumed instantaneous and exact (the fault's time and gain are given): the best case a fault
detector can reach, against which the untold allocator is the worst case.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..allocation import Allocator, make_allocator
from ..allocation.base import Previous, Solution
from ..allocation.limits import limit_violation
from ..allocation.pinv import clip_to_limits
from ..allocation.qp_backends import DEFAULT_BACKEND, make_backend
from ..allocation.qp_problem import AllocationQP
from ..params import FlexbeeParams
from .base import Controller, ControlOutput, Reference

#: Breaches of the nominal limits up to this [N] are the solver's round-off, not clipped.
ROUND_OFF = 1e-12


class DegradedQPAllocator(Allocator):
    """The QP allocator for fans delivering ``gains`` (4) times their commanded thrust (module docstring).

    ``allocate`` returns commanded forces (within the nominal limits); ``wrench_achieved`` is the delivered wrench
    A diag(g) f, what the plant gets.
    """

    name = "qp-told"
    model = "paper"

    def __init__(self, params: FlexbeeParams | None = None, *, gains=(1.0, 1.0, 1.0, 1.0)):
        super().__init__(params)
        gains = np.asarray(gains, dtype=float)
        if gains.shape != (4,) or not np.all(np.isfinite(gains)) or np.any(gains <= 0):
            raise ValueError(f"gains must be 4 positive numbers (each fan's delivered / commanded thrust), got {gains!r}")
        self.gains = gains
        nominal = AllocationQP.from_params(self.params)
        A = nominal.A * np.repeat(gains, 3)
        null_projector = np.eye(12) - A.T @ np.linalg.solve(A @ A.T, A)
        P = A.T @ (nominal.weights[:, None] * A) + nominal.regularisation * null_projector
        self.problem = replace(nominal, A=A, P=0.5 * (P + P.T))
        self.delivered_map = A
        self.backend = make_backend(DEFAULT_BACKEND, self.problem)

    def achieved_wrench(self, forces: np.ndarray) -> np.ndarray:
        return self.delivered_map @ np.asarray(forces, dtype=float).reshape(12)

    def _solve(self, wrench: np.ndarray, previous: Previous | None) -> Solution:
        x0 = None if previous is None else previous.forces
        qp = self.backend.solve(self.problem.q(wrench), self.problem.lower, self.problem.upper, x0)
        if not qp.solved:
            return Solution(forces=qp.x, iterations=qp.iterations, solved=False, message=qp.message)
        forces = qp.x
        if limit_violation(forces, self.limits) > ROUND_OFF:
            forces = clip_to_limits(forces, self.limits)
        return Solution(forces=forces, iterations=qp.iterations)


class FaultAwareAllocator(Allocator):
    """``base`` (a registered name) until the first fault, then :class:`DegradedQPAllocator` with the gains of the
    faults that have happened; :meth:`inform` gives it the time. ``faults``: objects with ``t`` [s], ``nozzle``
    (1..4) and ``gain`` (:class:`~flexbee_opt.conditions.latency.FanFault`)."""

    name = "fault-aware"

    def __init__(self, params: FlexbeeParams | None = None, faults=(), *, base: str = "qp"):
        super().__init__(params)
        self.base = make_allocator(base, self.params)
        self.name = f"{base} (told of fan faults)"
        self.faults = tuple(sorted(faults, key=lambda f: f.t))
        self._gains = np.ones(4)
        self._degraded: DegradedQPAllocator | None = None

    def gains_at(self, t: float) -> np.ndarray:
        gains = np.ones(4)
        for fault in self.faults:
            if fault.t <= t + 1e-9:
                gains[fault.nozzle - 1] = fault.gain
        return gains

    def inform(self, t: float) -> None:
        """The time [s]: from a fault's time on, allocate for the degraded fans."""
        gains = self.gains_at(t)
        if not np.array_equal(gains, self._gains):
            self._gains = gains
            self._degraded = None if np.all(gains == 1.0) else DegradedQPAllocator(self.params, gains=gains)

    @property
    def active(self) -> Allocator:
        """The allocator in charge now: ``base`` before the first fault, the degraded QP after it."""
        return self.base if self._degraded is None else self._degraded

    def _solve(self, wrench: np.ndarray, previous: Previous | None) -> Solution:
        return self.active._solve(wrench, previous)

    def achieved_wrench(self, forces: np.ndarray) -> np.ndarray:
        """The wrench the active allocator's model says ``forces`` give (delivered, after a fault)."""
        return self.active.achieved_wrench(forces)


class FaultInformed(Controller):
    """``controller`` with ``allocator`` (a :class:`FaultAwareAllocator` it allocates with) told the time first."""

    def __init__(self, controller: Controller, allocator: FaultAwareAllocator):
        self.controller, self.allocator = controller, allocator
        self.name = getattr(controller, "name", type(controller).__name__)
        self.dt = controller.dt

    @property
    def events(self):
        return getattr(self.controller, "events", [])

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        self.allocator.inform(t0)
        self.controller.reset(x0, t0)

    def compute(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        self.allocator.inform(t)
        return self.controller.compute(t, x, reference)

    def adopt_command_delay(self, delay: float) -> None:
        self.controller.adopt_command_delay(delay)

    def adopt_drag(self, quadratic, linear) -> None:
        self.controller.adopt_drag(quadratic, linear)


def fault_informed_pid(scenario, params: FlexbeeParams, faults, *, base: str = "qp") -> FaultInformed:
    """The ``pid`` stack of ``scenario`` whose allocator is told of ``faults`` (see the module docstring)."""
    from ..simulation import build_pid

    if not faults:
        raise ValueError(f"scenario {scenario.name!r} schedules no fan fault ([[uncertainty.fan_faults]]): "
                         "there is nothing to tell the allocator")
    allocator = FaultAwareAllocator(params, faults, base=base)
    return FaultInformed(build_pid(scenario, params, allocator), allocator)


def scheduled_fan_faults(scenario, conditions: str) -> tuple:
    """The fan faults a flight of ``scenario`` under the preset ``conditions`` has (the preset's and its own)."""
    from ..conditions.presets import load_conditions

    return load_conditions(conditions, getattr(scenario, "conditions_tables", None) or {}).fan_faults
