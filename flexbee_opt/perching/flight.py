"""The whole perch flown in closed loop: approach (the plan), open, descend, grip, idle, release, climb.

The paper's grasping-perching-flight experiment, in the shared plant with fan lag, rope servos and
the pipe contact (:class:`~flexbee_opt.contact.PipeContact`). Phases and who flies them:

=========  ==============  =========================================================================
phase      logged mode     controller and reference
=========  ==============  =========================================================================
approach   fully_actuated  cascaded PID tracking the planned trajectory (attitude included)
open       transition      locked-nozzle controller, nozzles blend straight -> pre-grasp, holding
descend    locked          locked-nozzle controller, pre-grasp shape, minimum-jerk descent to the perch
align      locked          the same, holding the perch pose so the lateral error settles before the grip
grip       transition      locked-nozzle controller, nozzles blend pre-grasp -> grip (tips on the pipe)
perched    perched         none: the grip shape is held and the fans idle at T_min
release    transition      locked-nozzle controller, nozzles blend grip -> pre-grasp, throttle up
climb      locked          locked-nozzle controller, pre-grasp shape, minimum-jerk climb to the target
restore    transition      locked-nozzle controller, nozzles blend pre-grasp -> straight
hover      fully_actuated  cascaded PID holding the target
=========  ==============  =========================================================================

At each change of controller the incoming one is reset and takes the outgoing one's integrators
(bumpless transfer, as :class:`~flexbee_opt.control.modes.ModeManager` does); the release takes those
from before the perch (the idle fans keep none). The locked controller's disturbance observer is
frozen while gripped (:data:`GRIPPED_PHASES`): the pipe's force is not wind.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..contact import ContactParams, PipeContact
from ..control.base import ControlOutput, Controller, Mode, NozzleShape, Reference
from ..control.locked import LockedNozzleController
from ..control.modes import blend_shapes, minimum_jerk, phase_containing
from ..control.pid import CascadedPid
from ..dynamics import FlexbeeModel
from ..plant import Plant
from ..rotations import quat_error_angle, quat_from_euler
from ..scenarios import Disturbance
from ..simulation import FlightLog, saturate_commands
from .problem import PerchScenario
from .result import PerchPlan


#: Phases in which the pipe's contact force may hold the vehicle (the locked controller's disturbance
#: observer is frozen in them, else it would learn the pipe's support as wind and wind up against it).
GRIPPED_PHASES = ("grip", "perched", "release")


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
    """The reference of the whole perch: the plan, then the shape and position schedule of the phases."""

    def __init__(self, plan: PerchPlan, scenario: PerchScenario, timings: PerchTimings):
        self.plan, self.timings = plan, timings
        self.target = plan.problem.target_position
        self.perch = np.asarray(scenario.perch_position, dtype=float)
        self.attitude = quat_from_euler(0.0, 0.0, plan.problem.target_yaw)
        self.straight = NozzleShape(alpha=np.zeros(4), beta=scenario.grasp.pre_grasp.beta)
        self.open_shape = scenario.grasp.pre_grasp.nozzle_shape()
        self.grip_shape = scenario.grasp.grip.nozzle_shape()
        names = [("approach", Mode.FULLY_ACTUATED, plan.duration), ("open", Mode.TRANSITION, timings.open),
                 ("descend", Mode.LOCKED, timings.descend), ("align", Mode.LOCKED, timings.align),
                 ("grip", Mode.TRANSITION, timings.grip),
                 ("perched", Mode.PERCHED, timings.hold), ("release", Mode.TRANSITION, timings.release),
                 ("climb", Mode.LOCKED, timings.climb), ("restore", Mode.TRANSITION, timings.restore),
                 ("hover", Mode.FULLY_ACTUATED, timings.hover)]
        self.phases, start = [], 0.0
        for name, mode, length in names:
            self.phases.append(Phase(name, mode, start, start + length))
            start += length
        self.duration = start

    def phase(self, t: float) -> Phase:
        return phase_containing(self.phases, t)

    def reference(self, t: float) -> Reference:
        phase = self.phase(t)
        fraction = (t - phase.start) / (phase.end - phase.start)
        if phase.name == "approach":
            return self.plan.reference(t)
        position, shape = self.target, None
        if phase.name == "open":
            shape = blend_shapes(self.straight, self.open_shape, fraction)
        elif phase.name in ("descend", "climb"):
            s = minimum_jerk(fraction)
            ends = (self.target, self.perch) if phase.name == "descend" else (self.perch, self.target)
            position, shape = (1 - s) * ends[0] + s * ends[1], self.open_shape
        elif phase.name == "align":
            position, shape = self.perch, self.open_shape
        elif phase.name == "grip":
            position, shape = self.perch, blend_shapes(self.open_shape, self.grip_shape, fraction)
        elif phase.name == "perched":
            position, shape = self.perch, self.grip_shape
        elif phase.name == "release":
            position, shape = self.perch, blend_shapes(self.grip_shape, self.open_shape, fraction)
        elif phase.name == "restore":
            shape = blend_shapes(self.open_shape, self.straight, fraction)
        return Reference(position=np.array(position, dtype=float), attitude=self.attitude, mode=phase.mode,
                         nozzle_shape=shape)


class IdleFans(Controller):
    """Perched: hold the reference's nozzle shape, fans at idle."""

    name = "idle"

    def __init__(self, thrust_min: float, dt: float):
        self.thrust_min, self.dt = thrust_min, dt

    def reset(self, x0, t0: float = 0.0) -> None:
        pass

    def compute(self, t, x, reference: Reference) -> ControlOutput:
        shape = reference.nozzle_shape
        commands = np.concatenate([shape.alpha, shape.beta, np.full(4, self.thrust_min)])
        return ControlOutput(commands=commands, wrench=np.zeros(6), mode=Mode.PERCHED)


@dataclass(frozen=True)
class PerchFlightMetrics:
    """``success``: perched within ``perch_tolerance`` of the perch pose through the whole hold (measured
    across the pipe: the offset along its axis is free), and back
    within ``hover_tolerance`` of the target at the end, never touching the pipe outside the perch."""

    success: bool
    reason: str
    time_to_perch_s: float | None
    perched_position_error_m: float
    perched_drift_m: float
    final_hover_error_m: float
    max_attitude_error_deg: float
    max_attitude_error_in_flight_deg: float
    max_contact_force_in_flight_N: float
    wall_time_s: float

    def as_dict(self) -> dict:
        return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class PerchFlight:
    """One closed-loop perch: the log (``flexbee simulate`` columns), metrics, the reference, the phase
    at each row and the magnitude of the pipe's force on the vehicle at each row [N]."""

    log: FlightLog
    metrics: PerchFlightMetrics
    trajectory: PerchTrajectory
    phases: tuple[str, ...]
    contact_force: np.ndarray


def fly_perch(plan: PerchPlan, scenario: PerchScenario, *, timings: PerchTimings | None = None, dt: float = 0.01,
              allocator: str = "pinv", contact: ContactParams | None = None, disturbance: Disturbance | None = None,
              perch_tolerance: float = 0.02,
              hover_tolerance: float = 0.05) -> PerchFlight:
    """Fly ``plan`` and the rest of the perch in the plant with the pipe contact; one result per run.

    ``disturbance``: the controller issue's plant mismatch (wind force, mass and inertia scales) that
    the plant has and the controllers do not know.
    """
    if not plan.success:
        raise ValueError(f"the plan is not a plan ({plan.status}: {plan.message}); refusing to fly it")
    timings = timings or PerchTimings(hold=scenario.hold_time)
    params = plan.problem.params
    trajectory = PerchTrajectory(plan, scenario, timings)
    pipe_contact = PipeContact(plan.problem.pipe, contact)
    model = FlexbeeModel(params, thrust_lag=True, servo_dynamics=True, contact=pipe_contact)
    p = model.default_parameters()
    if disturbance is not None:
        p = model.default_parameters(mass=params.mass * disturbance.mass_scale,
                                     inertia=np.asarray(params.inertia) * disturbance.inertia_scale,
                                     wind=disturbance.wind_force)
    plant = Plant(model, p, abstol=1e-8, reltol=1e-8)
    x = model.hover_state(position=plan.problem.start_position, yaw=plan.problem.start_yaw)
    plant.reset(x)
    fully = CascadedPid(params, allocator, dt=dt)
    locked = LockedNozzleController(params, trajectory.open_shape, dt=dt)
    controllers = {Mode.FULLY_ACTUATED: fully, Mode.TRANSITION: locked, Mode.LOCKED: locked,
                   Mode.PERCHED: IdleFans(params.thrust_min, dt)}
    force = pipe_contact.world_force_function(model)
    steps = int(round(trajectory.duration / dt))
    n_state = 13
    log = dict(t=np.zeros(steps), state=np.zeros((steps, n_state)), position_ref=np.zeros((steps, 3)),
               attitude_ref=np.zeros((steps, 4)), commands=np.zeros((steps, 12)), saturated=np.zeros(steps, bool),
               solve_time=np.zeros(steps), wrench=np.zeros((steps, 6)), contact=np.zeros(steps))
    modes, statuses, phases = [], [], []
    active, held = None, None
    started = time.perf_counter()
    for k in range(steps):
        t = k * dt
        reference = trajectory.reference(t)
        controller = controllers[reference.mode]
        if controller is not active:
            controller.reset(x, t)
            if active is not None and hasattr(active, "integrators"):
                held = active.integrators()
            # the idle fans keep no integrators: the release takes those from before the perch (same wind)
            if held is not None and hasattr(controller, "load_integrators"):
                controller.load_integrators(held)
            active = controller
        # while the tips touch the pipe its force is no disturbance to learn: freeze the locked observer
        locked.hold_disturbance_estimate(trajectory.phase(t).name in GRIPPED_PHASES)
        output = controller.compute(t, x, reference)
        u, saturated = saturate_commands(output.commands, params)
        log["t"][k], log["state"][k] = t, x[0:13]
        log["position_ref"][k], log["attitude_ref"][k] = reference.position, reference.attitude
        log["commands"][k], log["saturated"][k] = u, saturated
        log["solve_time"][k], log["wrench"][k] = output.solve_time, output.wrench
        log["contact"][k] = float(np.linalg.norm(np.array(force(x, u))))
        modes.append(str(reference.mode))
        statuses.append(output.status)
        phases.append(trajectory.phase(t).name)
        try:
            x = plant.step(u, dt)
        except (RuntimeError, FloatingPointError) as error:
            # cvodes gives up on a tumbling, crashing vehicle: the run ends here, reported, not hidden.
            failure = f"plant integration failed at t = {t + dt:.2f} s ({type(error).__name__})"
            log = {name: values[:k + 1] for name, values in log.items()}
            break
    else:
        failure = ""
    wall = time.perf_counter() - started
    contact_force = log.pop("contact")
    flight_log = FlightLog(scenario="perch_pipe", controller="pid+locked", allocator=allocator, dt=dt,
                           mode=modes, status=statuses, wall_time=wall, **log)
    metrics = _metrics(flight_log, trajectory, np.array(phases), contact_force, perch_tolerance, hover_tolerance,
                       failure)
    return PerchFlight(log=flight_log, metrics=metrics, trajectory=trajectory, phases=tuple(phases),
                       contact_force=contact_force)


def _metrics(log: FlightLog, trajectory: PerchTrajectory, phases: np.ndarray, contact_force: np.ndarray,
             perch_tolerance: float, hover_tolerance: float, failure: str = "") -> PerchFlightMetrics:
    perched = phases == "perched"
    if not perched.any():
        attitude = np.degrees(quat_error_angle(log.quaternion, log.attitude_ref))
        return PerchFlightMetrics(
            success=False, reason=failure or "never perched", time_to_perch_s=None, perched_position_error_m=np.inf,
            perched_drift_m=np.inf, final_hover_error_m=float(np.linalg.norm(log.position[-1] - trajectory.target)),
            max_attitude_error_deg=float(np.max(attitude)), max_attitude_error_in_flight_deg=float(np.max(attitude)),
            max_contact_force_in_flight_N=float(np.max(contact_force)), wall_time_s=log.wall_time)
    # Relative to the pipe: where along its (endless) axis the vehicle sits does not matter.
    axis = trajectory.plan.problem.pipe.axis
    offset = log.position - trajectory.perch
    error_to_perch = np.linalg.norm(offset - np.outer(offset @ axis, axis), axis=1)
    perched_error = float(np.max(error_to_perch[perched]))
    drift = float(np.linalg.norm(log.position[perched][-1] - log.position[perched][0]))
    # Time to perch: the first moment from which the vehicle stays within tolerance of the perch until
    # the end of the hold (it settles during the grip).
    holding = np.flatnonzero((phases == "grip") | perched)
    inside = error_to_perch[holding] < perch_tolerance
    settled = None
    if inside[-1]:
        outside = np.flatnonzero(~inside)
        settled = float(log.t[holding[outside[-1] + 1]]) if outside.size else float(log.t[holding[0]])
    final_error = float(np.linalg.norm(log.position[-1] - trajectory.target))
    attitude = np.degrees(quat_error_angle(log.quaternion, log.attitude_ref))
    flying = np.isin(phases, ("approach", "open", "descend", "align", "climb", "restore", "hover"))
    free = np.isin(phases, ("approach", "open", "restore", "hover"))
    touching_in_flight = float(np.max(contact_force[free])) if free.any() else 0.0
    reasons = [failure] if failure else []
    if perched_error >= perch_tolerance:
        reasons.append(f"left the perch by {perched_error:.3f} m during the hold")
    if final_error >= hover_tolerance:
        reasons.append(f"ended {final_error:.3f} m from the target after take-off")
    if touching_in_flight > 1e-3:
        reasons.append(f"touched the pipe in free flight ({touching_in_flight:.2f} N)")
    return PerchFlightMetrics(
        success=not reasons, reason="; ".join(reasons) or "ok", time_to_perch_s=settled,
        perched_position_error_m=perched_error, perched_drift_m=drift, final_hover_error_m=final_error,
        max_attitude_error_deg=float(np.max(attitude)), max_attitude_error_in_flight_deg=float(np.max(attitude[flying])),
        max_contact_force_in_flight_N=touching_in_flight, wall_time_s=log.wall_time)


__all__ = ["IdleFans", "PerchFlight", "PerchFlightMetrics", "PerchTimings", "PerchTrajectory", "fly_perch"]
