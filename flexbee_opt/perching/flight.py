"""The whole perch as a scenario: approach (the plan), open, descend, grip, idle, release, climb.

The paper's grasping-perching-flight experiment, flown by :func:`~flexbee_opt.simulation.simulate` like
every other scenario: the plant has fan lag, rope servos and the pipe contact
(:class:`~flexbee_opt.contact.PipeContact`, a plant option); the controller is the ``pid`` stack's mode
manager. What is perch-specific is the trajectory (:class:`PerchTrajectory`): the plan, then the phases
below, whose mode switches are mode-manager events (a :class:`~flexbee_opt.control.modes.ModeSchedule`).

=========  ==============  =========================================================================
phase      logged mode     controller and reference
=========  ==============  =========================================================================
approach   fully_actuated  cascaded PID tracking the planned trajectory (attitude included)
open       transition      locked-nozzle controller, nozzles blend straight -> pre-grasp, holding
descend    locked          locked-nozzle controller, pre-grasp shape, minimum-jerk descent to the perch
align      locked          the same, holding the perch pose so the lateral error settles before the grip
grip       transition      locked-nozzle controller, nozzles blend pre-grasp -> grip (tips on the pipe)
perched    perched         idle fans (:class:`~flexbee_opt.control.perched.IdleFans`): grip held, T_min
release    transition      locked-nozzle controller, nozzles blend grip -> pre-grasp, throttle up
climb      locked          locked-nozzle controller, pre-grasp shape, minimum-jerk climb to the target
restore    transition      locked-nozzle controller, nozzles blend pre-grasp -> straight
hover      fully_actuated  cascaded PID holding the target
=========  ==============  =========================================================================

At each change of controller the mode manager resets the incoming one and hands it the outgoing one's
integrators (bumpless transfer); the release takes those from before the perch (the idle fans keep
none). The references of :data:`GRIPPED_PHASES` are flagged ``contact``, which freezes the locked
controller's disturbance observer: the pipe's force is not wind.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..contact import ContactParams, PipeContact
from ..control.base import Mode, NozzleShape, Reference
from ..control.modes import ModeRequest, ModeSchedule, phase_containing
from ..shapes import minimum_jerk
from ..dynamics import FlexbeeModel
from ..params import FlexbeeParams
from ..rotations import quat_from_euler
from ..scenarios import Disturbance, PlantOptions
from ..simulation import FlightLog, PlantFailure, simulate
from .flight_metrics import PerchFlightMetrics, perch_metrics
from .problem import PerchScenario
from .result import PerchPlan

#: Phases in which the pipe's contact force may hold the vehicle (the locked controller's disturbance
#: observer is frozen in them, else it would learn the pipe's support as wind and wind up against it).
GRIPPED_PHASES = ("grip", "perched", "release")
#: The plant's cvodes tolerance (abs and rel) in a perch: the stiff contact does not need 1e-10.
PERCH_PLANT_TOLERANCE = 1e-8


@dataclass(frozen=True)
class PerchTimings:
    """Seconds spent in each phase after the approach (whose length is the plan's)."""

    open: float = 0.6
    descend: float = 2.0
    align: float = 1.0
    grip: float = 0.8
    hold: float = 2.0
    release: float = 0.8
    climb: float = 2.0
    restore: float = 0.6
    hover: float = 1.5

    def __post_init__(self):
        for name, value in self.__dict__.items():
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")


@dataclass(frozen=True)
class Phase:
    name: str
    mode: Mode
    start: float
    end: float


class PerchTrajectory:
    """The reference of the whole perch: the plan, then the phases' positions, and the mode schedule
    (open: to locked in the pre-grasp shape; grip: to perched in the grip shape; release: back to locked;
    restore: back to fully actuated) that sets each reference's mode and nozzle shape."""

    def __init__(self, plan: PerchPlan, scenario: PerchScenario, timings: PerchTimings):
        self.plan, self.timings = plan, timings
        self.target = plan.problem.target_position
        self.perch = np.asarray(scenario.perch_position, dtype=float)
        self.attitude = quat_from_euler(0.0, 0.0, plan.problem.target_yaw)
        self.open_shape = scenario.grasp.pre_grasp.nozzle_shape()
        self.grip_shape = scenario.grasp.grip.nozzle_shape()
        lengths = [("approach", plan.duration), ("open", timings.open), ("descend", timings.descend),
                   ("align", timings.align), ("grip", timings.grip), ("perched", timings.hold),
                   ("release", timings.release), ("climb", timings.climb), ("restore", timings.restore),
                   ("hover", timings.hover)]
        starts, start = {}, 0.0
        for name, length in lengths:
            starts[name] = start
            start += length
        self.duration = start
        self.schedule = ModeSchedule.from_requests([
            ModeRequest(starts["open"], Mode.LOCKED, timings.open, self.open_shape),
            ModeRequest(starts["grip"], Mode.PERCHED, timings.grip, self.grip_shape),
            ModeRequest(starts["release"], Mode.LOCKED, timings.release, self.open_shape),
            ModeRequest(starts["restore"], Mode.FULLY_ACTUATED, timings.restore)])
        ends = list(starts.values())[1:] + [self.duration]
        self.phases = [Phase(name, self.schedule.mode_at(begin), begin, end)
                       for (name, begin), end in zip(starts.items(), ends)]

    @property
    def straight(self) -> NozzleShape:
        """The shape before the open and after the restore: no bend, the pre-grasp's azimuths."""
        return self.schedule.phases[1].shape_from

    def phase(self, t: float) -> Phase:
        return phase_containing(self.phases, t)

    def reference(self, t: float) -> Reference:
        phase = self.phase(t)
        if phase.name == "approach":
            return self.plan.reference(t)
        position = self.target
        if phase.name in ("descend", "climb"):
            s = minimum_jerk((t - phase.start) / (phase.end - phase.start))
            ends = (self.target, self.perch) if phase.name == "descend" else (self.perch, self.target)
            position = (1 - s) * ends[0] + s * ends[1]
        elif phase.name in ("align", *GRIPPED_PHASES):
            position = self.perch
        return Reference(position=np.array(position, dtype=float), attitude=self.attitude,
                         mode=self.schedule.mode_at(t), nozzle_shape=self.schedule.shape_at(t),
                         contact=phase.name in GRIPPED_PHASES)


@dataclass(frozen=True)
class PerchFlightScenario:
    """The perch in :func:`~flexbee_opt.simulation.simulate`'s scenario interface: the perch trajectory,
    a plant with the pipe contact (``plant.contact``) and the mismatch the controllers do not know."""

    name: str
    perch_trajectory: PerchTrajectory
    plant: PlantOptions
    disturbance: Disturbance = field(default_factory=lambda: Disturbance(wind_force=np.zeros(3)))
    control_period: float = 0.01  #: [s]

    @property
    def duration(self) -> float:
        return self.perch_trajectory.duration

    def trajectory(self, params: FlexbeeParams) -> PerchTrajectory:
        return self.perch_trajectory  # planned with the plan's params already

    def locked_shape(self, params: FlexbeeParams) -> NozzleShape:
        return self.perch_trajectory.open_shape

    def plant_model(self, params: FlexbeeParams) -> FlexbeeModel:
        return self.plant.model(params)

    def plant_parameters(self, model: FlexbeeModel) -> np.ndarray:
        return self.disturbance.plant_parameters(model)

    def initial_state(self, model: FlexbeeModel) -> np.ndarray:
        """At hover at the plan's start."""
        problem = self.perch_trajectory.plan.problem
        return model.hover_state(position=problem.start_position, yaw=problem.start_yaw)


def perch_flight_scenario(plan: PerchPlan, scenario: PerchScenario, *, timings: PerchTimings | None = None,
                          dt: float = 0.01, contact: ContactParams | None = None,
                          disturbance: Disturbance | None = None, name: str = "perch_pipe") -> PerchFlightScenario:
    """The perch of ``plan`` (its approach) and ``scenario`` (grasp, perch pose, hold time) as a scenario."""
    if not plan.success:
        raise ValueError(f"the plan is not a plan ({plan.status}: {plan.message}); refusing to fly it")
    trajectory = PerchTrajectory(plan, scenario, timings or PerchTimings(hold=scenario.hold_time))
    plant = PlantOptions(contact=PipeContact(plan.problem.pipe, contact), tolerance=PERCH_PLANT_TOLERANCE)
    return PerchFlightScenario(name=name, perch_trajectory=trajectory, plant=plant, control_period=dt,
                               **({} if disturbance is None else {"disturbance": disturbance}))


@dataclass(frozen=True)
class PerchFlight:
    """One closed-loop perch: the log (``flexbee simulate`` columns), metrics, the reference, the phase
    at each row and the magnitude of the pipe's force on the vehicle at each row [N]."""

    log: FlightLog
    metrics: PerchFlightMetrics
    trajectory: PerchTrajectory
    phases: tuple[str, ...]

    @property
    def contact_force(self) -> np.ndarray:
        return self.log.contact_force


def fly_perch(plan: PerchPlan, scenario: PerchScenario, *, timings: PerchTimings | None = None, dt: float = 0.01,
              allocator: str = "pinv", contact: ContactParams | None = None, disturbance: Disturbance | None = None,
              perch_tolerance: float = 0.02, hover_tolerance: float = 0.05, name: str = "perch_pipe",
              conditions: str = "ideal", seed: int = 0) -> PerchFlight:
    """Fly ``plan`` and the rest of the perch with :func:`simulate` (``pid`` stack); one result per run.

    ``disturbance``: the controller issue's plant mismatch (wind force, mass and inertia scales) that
    the plant has and the controllers do not know. A plant failure (a crash the integrator gives up
    on) ends the run: the metrics count it failed and say when. ``conditions``, ``seed``: as for
    :func:`simulate` (docs/conditions.md); ``ideal`` by default, the conditions the perch benchmark reports.
    """
    flight = perch_flight_scenario(plan, scenario, timings=timings, dt=dt, contact=contact,
                                   disturbance=disturbance, name=name)
    try:
        log, failure = simulate(flight, "pid", allocator=allocator, params=plan.problem.params,
                               conditions=conditions, seed=seed), ""
    except PlantFailure as error:
        log, failure = error.log, str(error)
    trajectory = flight.perch_trajectory
    phases = np.array([trajectory.phase(t).name for t in log.t])
    metrics = perch_metrics(log, trajectory, phases, log.contact_force, perch_tolerance, hover_tolerance, failure)
    return PerchFlight(log=log, metrics=metrics, trajectory=trajectory, phases=tuple(phases))


__all__ = ["GRIPPED_PHASES", "PerchFlight", "PerchFlightMetrics", "PerchFlightScenario", "PerchTimings",
           "PerchTrajectory", "fly_perch", "perch_flight_scenario"]
