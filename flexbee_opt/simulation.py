"""The closed loop every CLI, benchmark and notebook runs: scenario -> controller + shared plant -> log.

Per control period dt: read the state, ask the trajectory for the reference, let the controller
compute, clip the command to what the actuators can do (thrust in [T_min, T_max], tilt in
[0, alpha_max]: the hardware saturates whatever the allocator asked; the row says so in
``saturated``), hold it over dt in the :class:`~flexbee_opt.plant.Plant`. The plant is
``FlexbeeModel(params, inputs="commands", thrust_lag=True, servo_dynamics=True)`` with the
scenario's disturbed parameters; the controller knows only the nominal ``params``.

Controllers by name: ``pid`` (the paper's cascaded PID in fully-actuated flight and the
locked-nozzle controller through transitions, under a :class:`ModeManager`) and ``nmpc`` (when
``flexbee_opt.control.nmpc`` provides ``NmpcController``; its fallback is the ``pid`` stack).
"""

from __future__ import annotations

import csv
import importlib
import math
import threading
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .control.base import Controller, Mode
from .control.locked import LockedNozzleController
from .control.modes import ModeEvent, ModeManager
from .control.perched import IdleFans
from .control.pid import CascadedPid
from .conditions.runtime import ConditionsLog, build_conditions
from .dynamics import STATE
from .params import FlexbeeParams
from .plant import Plant
from .rotations import euler_from_quat, quat_from_euler
from .scenarios import Scenario, check_timing, load_scenario

CONTROLLER_NAMES = ("pid", "nmpc")
DEFAULT_ALLOCATOR = "pinv"  # the paper's
RK4_STEPS_PER_PERIOD = 4  # the fixed-step plant's step is at most a quarter period (5 ms at 50 Hz)


class ControllerUnavailable(ValueError):
    """A controller name that is not one of :data:`CONTROLLER_NAMES` (the message lists them)."""


def nmpc_available() -> tuple[bool, str]:
    """(True, "") when the NMPC controller can be imported, else (False, why)."""
    try:
        module = importlib.import_module("flexbee_opt.control.nmpc")
    except ImportError as error:
        return False, f"flexbee_opt.control.nmpc cannot be imported ({error})"
    if not hasattr(module, "NmpcController"):
        return False, "flexbee_opt.control.nmpc has no NmpcController"
    return True, ""


def build_pid(scenario: Scenario, params: FlexbeeParams, allocator: str = DEFAULT_ALLOCATOR, *,
              acceleration_feedforward: bool = True) -> ModeManager:
    """The paper's stack: cascaded PID when fully actuated, the locked-nozzle controller otherwise, and
    the idle fans while perched."""
    dt = scenario.control_period
    feedforward = acceleration_feedforward
    controllers: dict[Mode, Controller] = {
        Mode.FULLY_ACTUATED: CascadedPid(params, allocator, dt=dt, acceleration_feedforward=feedforward)}
    shape = scenario.locked_shape(params)
    if shape is not None:
        locked = LockedNozzleController(params, shape, dt=dt, acceleration_feedforward=feedforward)
        controllers[Mode.TRANSITION] = locked
        controllers[Mode.LOCKED] = locked
        controllers[Mode.PERCHED] = IdleFans(params, dt=dt)
    manager = ModeManager(controllers, dt=dt)
    manager.name = "pid"
    return manager


def build_controller(name: str, scenario: Scenario, params: FlexbeeParams, allocator: str = DEFAULT_ALLOCATOR,
                     nmpc_options: dict | None = None, acceleration_feedforward: bool = True) -> Controller:
    """``pid`` or ``nmpc`` for ``scenario``; ``nmpc_options`` go to ``NmpcController`` (solver, compiled, ...);
    ``acceleration_feedforward`` to the PID stack (and the NMPC's PID fallback)."""
    if name == "pid":
        return build_pid(scenario, params, allocator, acceleration_feedforward=acceleration_feedforward)
    if name == "nmpc":
        from .control.nmpc import NmpcController
        from .control.ocp import NmpcSettings

        controller = NmpcController(params, trajectory=scenario.trajectory(params),
                                    settings=NmpcSettings(dt=scenario.control_period),
                                    fallback=build_pid(scenario, params, allocator), **(nmpc_options or {}))
        controller.name = "nmpc"
        return controller
    raise ControllerUnavailable(f"unknown controller {name!r}; available: {', '.join(CONTROLLER_NAMES)}")


@dataclass
class FlightLog:
    """One run, a row per control step (the state at t and the command held over [t, t + dt)).

    SI units, world ENU positions, body-to-world quaternions; ``euler``/``euler_ref`` (roll, pitch,
    yaw) [rad] are for reports. ``wrench``: what the controller demanded (body, 6). ``contact_force``:
    |force| of the plant's contact (e.g. the perch's pipe) on the vehicle [N], None when it has none.
    """

    scenario: str
    controller: str
    allocator: str
    dt: float
    t: np.ndarray
    state: np.ndarray  # (n, 13): position, velocity, quaternion, angular velocity
    position_ref: np.ndarray  # (n, 3)
    attitude_ref: np.ndarray  # (n, 4)
    mode: list[str]
    commands: np.ndarray  # (n, 12): alpha(4), beta(4), thrust(4) as applied
    saturated: np.ndarray  # (n,) bool: the actuators clipped the controller's command
    status: list[str]
    solve_time: np.ndarray  # (n,) [s]
    wrench: np.ndarray  # (n, 6)
    events: list[ModeEvent] = field(default_factory=list)
    wall_time: float = 0.0
    conditions: str = "ideal"  # the preset's name
    seed: int = 0
    conditions_log: ConditionsLog | None = None  # estimate and wind per row (flexbee_opt.conditions)
    contact_force: np.ndarray | None = None  # (n,) [N]

    @property
    def position(self) -> np.ndarray:
        return self.state[:, STATE.position]

    @property
    def quaternion(self) -> np.ndarray:
        return self.state[:, STATE.quaternion]

    @property
    def euler(self) -> np.ndarray:
        return euler_from_quat(self.quaternion)

    @property
    def euler_ref(self) -> np.ndarray:
        return euler_from_quat(self.attitude_ref)

    @property
    def simulated_time(self) -> float:
        return float(len(self.t) * self.dt)


#: log.csv columns: the CLI contract first, then extras.
CSV_COLUMNS = (["t", "x", "y", "z", "qw", "qx", "qy", "qz", "vx", "vy", "vz", "wx", "wy", "wz",
                "x_ref", "y_ref", "z_ref", "roll_ref", "pitch_ref", "yaw_ref", "mode"]
               + [f"alpha{i}" for i in range(1, 5)] + [f"beta{i}" for i in range(1, 5)]
               + [f"thrust{i}" for i in range(1, 5)]
               + ["roll", "pitch", "yaw", "status", "saturated", "solve_time_ms",
                  "Fx", "Fy", "Fz", "Mx", "My", "Mz"]
               + ["x_est", "y_est", "z_est", "roll_est", "pitch_est", "yaw_est", "wind_x", "wind_y", "wind_z"])


def write_csv(log: FlightLog, path: Path) -> None:
    """log.csv: angles in radians, SI units (see :data:`CSV_COLUMNS`); written atomically (io_safety)."""
    from .io_safety import AtomicFile

    euler, euler_ref = log.euler, log.euler_ref
    s = log.state
    estimate, wind = _estimate_columns(log)
    with AtomicFile(path, newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_COLUMNS)
        for k in range(len(log.t)):
            row = ([log.t[k]] + list(s[k, STATE.position]) + list(s[k, STATE.quaternion]) + list(s[k, STATE.velocity])
                   + list(s[k, STATE.angular_velocity])
                   + list(log.position_ref[k]) + list(euler_ref[k]) + [log.mode[k]] + list(log.commands[k])
                   + list(euler[k]) + [log.status[k], int(log.saturated[k]), log.solve_time[k] * 1e3]
                   + list(log.wrench[k]) + list(estimate[k]) + list(wind[k]))
            writer.writerow([f"{v:.12g}" if isinstance(v, (float, np.floating)) else v for v in row])


def _estimate_columns(log: FlightLog) -> tuple[np.ndarray, np.ndarray]:
    """(n, 6) estimated position and roll/pitch/yaw (the truth when the controller read the truth), (n, 3) wind."""
    c = log.conditions_log
    if c is None or len(c.estimate) != len(log.t):
        return np.hstack([log.state[:, STATE.position], log.euler]), np.zeros((len(log.t), 3))
    return np.hstack([c.estimate[:, STATE.position], euler_from_quat(c.estimate[:, STATE.quaternion])]), c.wind


def read_csv(path: Path, *, scenario: str = "", controller: str = "", allocator: str = "") -> FlightLog:
    """A :class:`FlightLog` back from log.csv (events and wall time are not in the CSV)."""
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        raise ValueError(f"{path}: no rows")

    def cols(names):
        return np.array([[float(r[n]) for n in names] for r in rows])

    t = cols(["t"])[:, 0]
    state = np.hstack([cols(["x", "y", "z"]), cols(["vx", "vy", "vz"]), cols(["qw", "qx", "qy", "qz"]),
                       cols(["wx", "wy", "wz"])])
    euler_ref = cols(["roll_ref", "pitch_ref", "yaw_ref"])
    commands = cols([f"{n}{i}" for n in ("alpha", "beta", "thrust") for i in range(1, 5)])
    return FlightLog(scenario=scenario, controller=controller, allocator=allocator,
                     dt=float(t[1] - t[0]) if len(t) > 1 else 0.0, t=t, state=state,
                     position_ref=cols(["x_ref", "y_ref", "z_ref"]),
                     attitude_ref=np.array([quat_from_euler(*e) for e in euler_ref]),
                     mode=[r["mode"] for r in rows], commands=commands,
                     saturated=cols(["saturated"])[:, 0].astype(bool), status=[r["status"] for r in rows],
                     solve_time=cols(["solve_time_ms"])[:, 0] / 1e3,
                     wrench=cols(["Fx", "Fy", "Fz", "Mx", "My", "Mz"]))


class PlantFailure(RuntimeError):
    """The plant's integrator gave up (a tumbling, crashing vehicle); ``log`` holds the run up to there."""

    def __init__(self, message: str, log: FlightLog | None = None):
        super().__init__(message)
        self.log = log


def saturate_commands(commands: np.ndarray, params: FlexbeeParams) -> tuple[np.ndarray, bool]:
    """The command the actuators can follow: tilt in [0, alpha_max], thrust in [T_min, T_max]."""
    u = np.array(commands, dtype=float)
    values = u.tolist() if u.shape == (12,) else None
    if values is None or not all(map(math.isfinite, values)):  # the array form (NaN, other shapes)
        # minimum(maximum()): np.clip's values (NaN included) without its wrapper's cost on the hot path
        u[0:4] = np.minimum(np.maximum(u[0:4], 0.0), params.alpha_max)
        u[8:12] = np.minimum(np.maximum(u[8:12], params.thrust_min), params.thrust_max)
        return u, bool((np.abs(u - commands) > 1e-9).any())
    # finite: np.minimum(np.maximum()) on Python floats (np.maximum(a, b) is a unless b > a; written as conditionals,
    # as the min and max builtins cost more than the comparisons)
    clipped, changed, saturated = values.copy(), False, False
    for first, low, high in ((0, 0.0, params.alpha_max), (8, params.thrust_min, params.thrust_max)):
        for k in range(first, first + 4):
            v = values[k]
            c = low if low > v else v
            c = high if high < c else c
            if c != v:
                clipped[k], changed = c, True
                saturated = saturated or abs(c - v) > 1e-9
    return (np.array(clipped) if changed else u), saturated


def simulate(scenario: Scenario | str, controller: str | Controller = "pid", *, allocator: str = DEFAULT_ALLOCATOR,
             duration: float | None = None, params: FlexbeeParams | None = None, progress: bool = False,
             initial_state: np.ndarray | None = None, conditions="lab", seed: int = 0,
             compiled: bool | None = None) -> FlightLog:
    """Fly ``scenario`` with ``controller`` (a name or a ready :class:`Controller`) and return the log.

    ``scenario``: a name or :class:`Scenario`, or anything with its flight interface (e.g. the perch's
    :class:`~flexbee_opt.perching.flight.PerchFlightScenario`). A plant failure raises :class:`PlantFailure`
    carrying the log up to it.

    ``conditions``: a preset name (``ideal``, ``lab`` (the default), ``outdoor``) or ready
    :class:`~flexbee_opt.conditions.settings.ConditionsSettings`; ``seed`` draws every random source
    (docs/conditions.md). The controller reads the estimate, the log keeps the true state.

    ``initial_state``: the plant's x0 instead of the scenario's (a hover at the path's start), e.g. for a step.

    ``progress``: show a tqdm bar (the CLI turns it on for runs of more than a few seconds).

    ``compiled``: the fixed-step plant and the EKF as compiled C kernels (:mod:`flexbee_opt.plant_compiled`,
    :mod:`flexbee_opt.conditions.estimator_native`; equal to the reference methods to round-off, about 1e-11 m over
    a flight; docs/flight-cost.md). None (default): when a C compiler is on PATH; False: CasADi's ``rk`` and the
    NumPy filter (the reference). cvodes plants are never compiled.
    """
    scenario = load_scenario(scenario) if isinstance(scenario, str) else scenario
    params = params if params is not None else FlexbeeParams()
    duration = scenario.duration if duration is None else float(duration)
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    dt = scenario.control_period
    check_timing("", duration, dt)  # documented ranges, before anything is built
    if isinstance(controller, str):
        controller_name = controller
        controller = build_controller(controller, scenario, params, allocator)
    else:
        controller_name = getattr(controller, "name", type(controller).__name__)
    controller_dt = getattr(controller, "dt", dt)
    if abs(controller_dt - dt) > 1e-12:
        raise ValueError(f"controller period dt = {controller_dt} s differs from the scenario's control_period = {dt} s")
    trajectory = scenario.trajectory(params)
    flight = build_conditions(conditions, scenario, params, seed, compiled=compiled)
    adopt_delay = getattr(controller, "adopt_command_delay", None)  # Controller has it; a duck-typed one may not
    if adopt_delay is not None:
        adopt_delay(flight.command_delay)  # the NMPC predicts to when its command acts
    adopt_drag = getattr(controller, "adopt_drag", None)
    if adopt_drag is not None:  # the NMPC's prediction model carries the vehicle's drag
        adopt_drag(flight.settings.drag.quadratic, flight.settings.drag.linear)
    model = flight.plant_model(scenario)
    plant = Plant(model, flight.plant_parameters(scenario, model), method=scenario.plant.method,
                  abstol=scenario.plant.tolerance, reltol=scenario.plant.tolerance,
                  rk4_max_step=dt / RK4_STEPS_PER_PERIOD,  # lab's pieces of a period: a step or two each
                  compiled=compiled)
    contact = model.contact.world_force_function(model) if model.contact is not None else None
    x = plant.reset(scenario.initial_state(model) if initial_state is None else initial_state)
    controller.reset(flight.reset(x, model.hover_input()), 0.0)
    steps = int(round(duration / dt))
    rows, failure = _Rows(steps, contact=contact is not None), None
    bar = None
    if progress:
        from tqdm import tqdm

        # disable=None: the bar shows on a terminal only, so redirected logs and CI output stay clean
        bar = tqdm(total=steps, desc=f"{scenario.name} ({controller_name})", unit="step", leave=False, disable=None)
    start = time.perf_counter()
    for k in range(steps):
        t = k * dt
        reference = trajectory.reference(t)
        output = controller.compute(t, flight.observe(t, x), reference)
        u, saturated = saturate_commands(output.commands, params)
        rows.add(k, t, x[STATE.rigid_body], reference, output, u, saturated)
        if contact is not None:
            rows.add_contact(float(np.linalg.norm(np.array(contact(x, u)))))
        try:
            x = flight.advance(plant, t, dt, u, output.solve_time)
        except (RuntimeError, FloatingPointError) as error:
            failure = PlantFailure(f"plant integration failed at t = {t + dt:.2f} s ({type(error).__name__})")
            failure.__cause__ = error
            rows.truncate(k + 1)
            break
        if bar is not None:
            bar.update(1)
    wall = time.perf_counter() - start
    if bar is not None:
        bar.close()
    events = list(getattr(controller, "events", [])) or mode_events_from_log(rows.t, rows.mode, controller_name)
    log = FlightLog(scenario=scenario.name, controller=controller_name, allocator=allocator, dt=dt, t=rows.t,
                    state=rows.state, position_ref=rows.position_ref, attitude_ref=rows.attitude_ref,
                    mode=rows.mode, commands=rows.commands, saturated=rows.saturated, status=rows.status,
                    solve_time=rows.solve_time, wrench=rows.wrench, events=events, wall_time=wall,
                    contact_force=rows.contact_force, conditions=flight.name, seed=int(seed),
                    conditions_log=flight.log())
    if failure is not None:
        failure.log = log  # the run up to the failure, for the caller to report (a perch counts it failed)
        raise failure
    return log


def mode_events_from_log(t: np.ndarray, modes: list[str], controller: str) -> list[ModeEvent]:
    """Mode switches read off the log's mode column (for controllers without a mode manager, e.g. NMPC)."""
    if not modes:
        return []
    events = [ModeEvent(float(t[0]), None, Mode(modes[0]), controller)]
    for k in range(1, len(modes)):
        if modes[k] != modes[k - 1]:
            events.append(ModeEvent(float(t[k]), Mode(modes[k - 1]), Mode(modes[k]), controller))
    return events


#: A weak reference to the rows of the run in progress in this thread, for :func:`interrupted_log`
#: after a Ctrl-C (the interrupted frame keeps them alive while the exception is handled).
_CURRENT = threading.local()


def interrupted_log(dt: float, scenario: str = "", controller: str = "", allocator: str = "") -> FlightLog | None:
    """The log of the steps computed so far by the last :func:`simulate` of this thread that was
    interrupted (KeyboardInterrupt), or None when it recorded no step."""
    reference = getattr(_CURRENT, "rows", None)
    rows = None if reference is None else reference()
    if rows is None or not rows.mode:
        return None
    return FlightLog(scenario=scenario, controller=controller, allocator=allocator, dt=dt, t=rows.t,
                     state=rows.state, position_ref=rows.position_ref, attitude_ref=rows.attitude_ref,
                     mode=list(rows.mode), commands=rows.commands, saturated=rows.saturated,
                     status=list(rows.status), solve_time=rows.solve_time, wrench=rows.wrench)


class _Rows:
    """Log rows appended step by step: memory grows with the steps computed, never preallocated
    from the requested duration (``n`` is only a hint). Columns come out as arrays."""

    _WIDTHS = (("t", 1), ("state", STATE.rigid_body.stop), ("position_ref", 3), ("attitude_ref", 4), ("commands", 12),
               ("saturated", 1), ("solve_time", 1), ("wrench", 6))

    def __init__(self, n: int = 0, *, contact: bool = False):
        self._data: list[np.ndarray] = []  # per row: state, position_ref, attitude_ref, commands, wrench
        self._scalars: list[tuple[float, float, float]] = []  # per row: t, saturated, solve_time
        self._mode_names: dict = {}  # output.mode -> its log string
        self._contact: list[float] | None = [] if contact else None
        self._table: np.ndarray | None = None
        self.mode: list[str] = []
        self.status: list[str] = []
        _CURRENT.rows = weakref.ref(self)

    def add(self, k, t, state, reference, output, u, saturated) -> None:
        self._table = None
        self._data.append(np.concatenate((state, reference.position, reference.attitude, u, output.wrench)))
        self._scalars.append((t, float(saturated), output.solve_time))
        name = self._mode_names.get(output.mode)
        if name is None:
            name = self._mode_names[output.mode] = str(Mode(output.mode))
        self.mode.append(name)
        self.status.append(output.status)

    def add_contact(self, force: float) -> None:
        """The contact force [N] of the row just added (runs whose plant has a contact)."""
        self._contact.append(force)

    @property
    def contact_force(self) -> np.ndarray | None:
        return None if self._contact is None else np.array(self._contact)

    def truncate(self, n: int) -> None:
        """Keep the first ``n`` rows (a run that ended early)."""
        self._data, self.mode, self.status, self._table = self._data[:n], self.mode[:n], self.status[:n], None
        self._scalars = self._scalars[:n]
        if self._contact is not None:
            self._contact = self._contact[:n]

    def _column(self, name: str) -> np.ndarray:
        start = 0
        for field_name, width in self._WIDTHS:
            if field_name == name:
                break
            start += width
        if self._table is None:  # the columns in _WIDTHS' order: t, the arrays up to commands, the scalars, wrench
            arrays = np.array(self._data).reshape(len(self._data), -1)
            scalars = np.array(self._scalars, dtype=float).reshape(len(self._scalars), 3)
            before_scalars = sum(width for name, width in self._WIDTHS[1:5])
            self._table = np.hstack([scalars[:, 0:1], arrays[:, :before_scalars], scalars[:, 1:3],
                                     arrays[:, before_scalars:]])
        block = self._table[:, start:start + width]
        return block[:, 0] if width == 1 else block

    def __getattr__(self, name):
        if name in dict(self._WIDTHS):
            column = self._column(name)
            return column.astype(bool) if name == "saturated" else column
        raise AttributeError(name)
