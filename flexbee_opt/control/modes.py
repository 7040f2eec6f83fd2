"""Flight modes as an explicit state machine, and the nozzle-shape schedule that drives it.

    fully_actuated --> transition --> locked --> transition --> fully_actuated
                           transition --> perched --> transition   (grip an object, fans idle, release)

:class:`ModeSchedule` is data: phases with start/end times, each transition with the shape it
leaves and the shape it reaches (a minimum-jerk blend of the tilt vectors). It is built from
:class:`ModeRequest` events (what a scenario file lists) and validated against the allowed switches
on construction. A trajectory puts the scheduled mode and shape into every :class:`Reference`, so a
predictive controller sees the switch coming.

:class:`ModeManager` is the controller the simulation runs: it holds one controller per mode, follows
the reference's mode, and at a switch resets the incoming controller, hands over the integrators
(bumpless transfer; a controller that keeps none, such as the perched mode's idle fans, passes on
those it was handed) and logs a :class:`ModeEvent`. A reference flagged ``contact`` (an object may be
holding the vehicle) freezes the active controller's disturbance observer: the contact force is not
wind. The controllers carry their own allocator and limits (the PID: an allocator by name, the tilt
cone, the reference attitude; the locked controller: the thrust-only solve and the roll/pitch
limits), so swapping the controller swaps those too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from .base import ControlOutput, Controller, Mode, NozzleShape, Reference
from ..shapes import blend_shapes

#: The switches the state machine allows.
ALLOWED_SWITCHES: Mapping[Mode, tuple[Mode, ...]] = {
    Mode.FULLY_ACTUATED: (Mode.TRANSITION,),
    Mode.TRANSITION: (Mode.LOCKED, Mode.FULLY_ACTUATED, Mode.PERCHED),
    Mode.LOCKED: (Mode.TRANSITION,),
    Mode.PERCHED: (Mode.TRANSITION,),
}

#: Modes that hold one nozzle shape (the locked shape, the grip); the others fly free or blend.
SHAPE_HOLDING_MODES = (Mode.LOCKED, Mode.PERCHED)


class ModeSwitchError(ValueError):
    """A switch the state machine does not allow (the message names both modes and the allowed ones)."""


def check_switch(previous: Mode, mode: Mode) -> None:
    if mode not in ALLOWED_SWITCHES.get(previous, ()):
        allowed = ", ".join(m.value for m in ALLOWED_SWITCHES.get(previous, ())) or "none"
        raise ModeSwitchError(f"mode switch {previous.value} -> {mode.value} is not allowed; "
                              f"from {previous.value}: {allowed}")


def phase_containing(phases, t: float):
    """The first of consecutive phases (each with an ``end``) that ends after ``t``; the last one past them all."""
    for phase in phases:
        if t < phase.end:
            return phase
    return phases[-1]


def switch_path(start: Mode, goal: Mode) -> list[Mode]:
    """The modes after ``start`` on the shortest allowed way to ``goal`` (breadth-first); [] if equal."""
    paths = {start: []}
    frontier = [start]
    while frontier and goal not in paths:
        following = []
        for mode in frontier:
            for nxt in ALLOWED_SWITCHES.get(mode, ()):
                if nxt not in paths:
                    paths[nxt] = paths[mode] + [nxt]
                    following.append(nxt)
        frontier = following
    if goal not in paths:
        raise ModeSwitchError(f"mode {goal.value} cannot be reached from {start.value}")
    return paths[goal]


@dataclass(frozen=True)
class ModeRequest:
    """An event of a scenario: at ``t`` start going to ``mode`` (locked, perched or fully actuated) over
    ``transition_time``.

    ``shape``: the shape held there (needed for ``locked`` and ``perched``, where it is the grip; a return
    to ``fully_actuated`` straightens the nozzles).
    """

    t: float
    mode: Mode
    transition_time: float
    shape: NozzleShape | None = None


@dataclass(frozen=True)
class ModePhase:
    """One phase: ``mode`` over [start, end); a transition blends ``shape_from`` into ``shape_to``."""

    start: float
    end: float
    mode: Mode
    shape_from: NozzleShape | None = None
    shape_to: NozzleShape | None = None

    def shape_at(self, t: float) -> NozzleShape | None:
        if self.mode is Mode.TRANSITION:
            return blend_shapes(self.shape_from, self.shape_to, (t - self.start) / (self.end - self.start))
        if self.mode in SHAPE_HOLDING_MODES:
            return self.shape_to
        return None


@dataclass(frozen=True)
class ModeSchedule:
    """Phases covering [0, inf), validated against :data:`ALLOWED_SWITCHES`."""

    phases: tuple[ModePhase, ...]

    def __post_init__(self):
        if not self.phases or self.phases[0].start != 0.0 or self.phases[0].mode is not Mode.FULLY_ACTUATED:
            raise ValueError("a mode schedule starts fully actuated at t = 0")
        for before, after in zip(self.phases, self.phases[1:]):
            if after.start != before.end:
                raise ValueError(f"mode phases must be contiguous: {before.mode.value} ends at {before.end}, "
                                 f"{after.mode.value} starts at {after.start}")
            check_switch(before.mode, after.mode)
        if not math.isinf(self.phases[-1].end):
            raise ValueError("the last mode phase must run to infinity")

    @classmethod
    def fully_actuated(cls) -> ModeSchedule:
        return cls((ModePhase(0.0, math.inf, Mode.FULLY_ACTUATED),))

    @classmethod
    def from_requests(cls, requests: Sequence[ModeRequest]) -> ModeSchedule:
        phases: list[ModePhase] = []
        mode, start, shape = Mode.FULLY_ACTUATED, 0.0, None
        for number, request in enumerate(sorted(requests, key=lambda r: r.t), start=1):
            where = f"mode event {number} (t = {request.t} s)"
            if request.mode not in (*SHAPE_HOLDING_MODES, Mode.FULLY_ACTUATED):
                raise ValueError(f"{where}: mode must be 'locked', 'perched' or 'fully_actuated', "
                                 f"got {request.mode.value!r}")
            if request.mode is mode:
                raise ValueError(f"{where}: already {mode.value}")
            if not (math.isfinite(request.transition_time) and request.transition_time > 0):
                raise ValueError(f"{where}: transition_time must be > 0, got {request.transition_time!r}")
            if request.t < start:
                raise ValueError(f"{where}: starts before the previous transition ends (at {start} s)")
            holds = request.mode in SHAPE_HOLDING_MODES
            if holds and request.shape is None:
                raise ValueError(f"{where}: going to {request.mode.value} needs a shape")
            target = request.shape if holds else NozzleShape(np.zeros(4), np.asarray(shape.beta))
            phases.append(ModePhase(start, request.t, mode, shape, shape if mode in SHAPE_HOLDING_MODES else None))
            end = request.t + request.transition_time
            phases.append(ModePhase(request.t, end, Mode.TRANSITION, shape or NozzleShape(np.zeros(4), target.beta),
                                    target))
            mode, start, shape = request.mode, end, (target if holds else None)
        phases.append(ModePhase(start, math.inf, mode, shape, shape if mode in SHAPE_HOLDING_MODES else None))
        return cls(tuple(p for p in phases if p.end > p.start))

    def phase_at(self, t: float) -> ModePhase:
        return phase_containing(self.phases, t)

    def mode_at(self, t: float) -> Mode:
        return self.phase_at(t).mode

    def shape_at(self, t: float) -> NozzleShape | None:
        return self.phase_at(t).shape_at(t)

    def switch_times(self) -> tuple[float, ...]:
        return tuple(p.start for p in self.phases[1:])


@dataclass(frozen=True)
class ModeEvent:
    """A switch the manager made: at ``t`` from ``previous`` (None at the start) to ``mode``."""

    t: float
    previous: Mode | None
    mode: Mode
    controller: str


class ModeManager(Controller):
    """Runs the controller of the reference's mode; switches by :data:`ALLOWED_SWITCHES` and logs them.

    ``controllers`` maps each mode the run will meet to a controller (the same object may serve
    several modes). ``handover``: copy the integrators into the incoming controller at a switch.
    """

    name = "mode_manager"

    def __init__(self, controllers: Mapping[Mode, Controller], *, dt: float, handover: bool = True):
        if Mode.FULLY_ACTUATED not in controllers:
            raise ValueError("a mode manager needs a fully_actuated controller")
        self.controllers = dict(controllers)
        self.dt, self.handover = dt, handover
        self.mode = Mode.FULLY_ACTUATED
        self.events: list[ModeEvent] = []
        self._handed = None  # the integrators last handed over, kept across a controller that has none

    @property
    def active(self) -> Controller:
        return self.controllers[self.mode]

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        for controller in {id(c): c for c in self.controllers.values()}.values():
            controller.reset(x0, t0)
        self.mode = Mode.FULLY_ACTUATED
        self.events = [ModeEvent(t0, None, self.mode, _name(self.active))]
        self._handed = None

    def switch(self, t: float, x: np.ndarray, mode: Mode) -> None:
        """Go to ``mode``: directly if allowed, else through the shortest allowed path (each step logged).

        The path matters for a manager that is only asked now and then (an NMPC's fallback): asked
        in ``locked`` while still ``fully_actuated``, it passes through ``transition``.
        """
        for step in switch_path(self.mode, mode):
            self._switch_once(t, x, step)

    def _switch_once(self, t: float, x: np.ndarray, mode: Mode) -> None:
        check_switch(self.mode, mode)
        if mode not in self.controllers:
            have = ", ".join(m.value for m in self.controllers)
            raise ModeSwitchError(f"no controller for mode {mode.value}; have {have}")
        outgoing, incoming = self.active, self.controllers[mode]
        if incoming is not outgoing:
            incoming.reset(x, t)
            if hasattr(outgoing, "integrators"):
                self._handed = outgoing.integrators()
            # after the idle fans of a perch the release takes the integrators from before it (same wind)
            if self.handover and self._handed is not None and hasattr(incoming, "load_integrators"):
                incoming.load_integrators(self._handed)
        self.events.append(ModeEvent(t, self.mode, mode, _name(incoming)))
        self.mode = mode

    def integrators(self):
        """The active controller's integrators (if it keeps none: those it was handed, or None), for a
        handover to another stack."""
        active = self.active
        return active.integrators() if hasattr(active, "integrators") else self._handed

    def load_integrators(self, state) -> None:
        """Seed the active controller's integrators (e.g. an NMPC's fallback taking over mid-flight)."""
        if state is None:
            return
        if hasattr(self.active, "load_integrators"):
            self.active.load_integrators(state)
        else:
            self._handed = state

    def compute(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        if reference.mode is not self.mode:
            self.switch(t, x, reference.mode)
        if hasattr(self.active, "hold_disturbance_estimate"):
            # a contact that holds the vehicle (grip, perch, release) is no disturbance to learn
            self.active.hold_disturbance_estimate(reference.contact)
        output = self.active.compute(t, x, reference)
        return output if output.mode == self.mode else replace(output, mode=self.mode)  # replace costs ~10 us


def _name(controller: Controller) -> str:
    return getattr(controller, "name", type(controller).__name__)
