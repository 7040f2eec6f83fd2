"""Scenarios: the flights of ``problems/*.toml``, loaded by name or path into a typed :class:`Scenario`.

A scenario file says what to fly (a path and an attitude), which mode switches happen when (with
the named nozzle shapes they lock), how the plant is built and how it differs from the model the
controller knows (wind, mass and inertia mismatch). ``extends = "other"`` starts from another
scenario and overrides tables key by key. Unknown keys and bad values raise ``ValueError`` naming
the table, the key and what is allowed; an unknown name lists the available scenarios.

Angles are degrees in the files (``*_deg`` keys) and radians in the dataclasses.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .control.base import Mode, Reference
from .control.modes import ModeRequest, ModeSchedule
from .dynamics import FlexbeeModel
from .fast_dataclass import fast_frozen_init
from .params import FlexbeeParams
from .problem_files import problems_dir
from .rotations import quat_from_euler
from .shapes import NozzleShape, grasp_shape

if TYPE_CHECKING:
    from .contact import PipeContact

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: Where the scenario files live (the repository's ``problems/``, installed with the package).
PROBLEMS_DIR = problems_dir()

_DEG = math.pi / 180.0

# Allowed keys per table: (required, optional).
_SCHEMA = {
    "": ({"name", "duration"}, {"description", "control_period", "extends", "path", "attitude", "plant",
                                "disturbance", "shapes", "modes",
                                "sensors", "estimator", "wind", "latency", "uncertainty"}),  # flexbee_opt.conditions
    "path.circle": ({"kind", "centre", "radius", "speed"}, {"ramp_time", "start_angle_deg"}),
    "path.hover": ({"kind", "position"}, set()),
    "path.line": ({"kind", "start", "direction", "speed"}, {"ramp_time"}),
    "path.steps": ({"kind", "positions", "times"}, set()),
    "attitude": (set(), {"roll_deg", "pitch_deg", "yaw_deg"}),
    "plant": (set(), {"method", "thrust_lag", "servo_dynamics"}),
    "disturbance": (set(), {"wind_force", "mass_scale", "inertia_scale"}),
    "shape": ({"alpha_deg"}, {"exits", "skew_deg", "skew_pattern"}),
    "modes": ({"t", "mode", "transition_time"}, {"shape"}),
}


def available_scenarios() -> list[str]:
    """Names of the flight scenarios in ``problems/`` (the folder also holds other problems, e.g. perching)."""
    return sorted(p.stem for p in PROBLEMS_DIR.glob("*.toml") if is_flight_scenario(p))


def is_flight_scenario(path: Path) -> bool:
    """A flight scenario has a top-level ``duration`` or ``extends`` key; other problem files do not."""
    try:
        table = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return False
    return "duration" in table or "extends" in table


# ---------------------------------------------------------------------------------------------------
@fast_frozen_init  # built every control period (fast_dataclass.py)
@dataclass(frozen=True)
class PathPoint:
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


def ramped_travel(t: float, rate: float, ramp_time: float) -> tuple[float, float, float]:
    """Distance, rate and its derivative at ``t`` of a motion whose rate ramps from rest to ``rate`` over
    ``ramp_time`` with a minimum-jerk profile, then stays (the circle's angle, the line's distance)."""
    if ramp_time > 0 and t < ramp_time:
        s = max(t, 0.0) / ramp_time
        # rate (10 s^3 - 15 s^4 + 6 s^5); its integral over [0, s] is 2.5 s^4 - 3 s^5 + s^6
        travel = rate * ramp_time * (2.5 * s ** 4 - 3 * s ** 5 + s ** 6)
        now = rate * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
        return travel, now, rate * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / ramp_time
    return rate * (0.5 * ramp_time + t - ramp_time), rate, 0.0


@dataclass(frozen=True)
class HoverPath:
    position: np.ndarray

    def point(self, t: float) -> PathPoint:
        return PathPoint(self.position.copy(), np.zeros(3), np.zeros(3))

    @property
    def start(self) -> np.ndarray:
        return self.position.copy()


@dataclass(frozen=True)
class CirclePath:
    """Horizontal circle; the speed ramps up from rest over ``ramp_time`` (minimum-jerk speed profile)."""

    centre: np.ndarray
    radius: float
    speed: float
    ramp_time: float = 2.0
    start_angle: float = 0.0

    def _angle(self, t: float) -> tuple[float, float, float]:
        angle, angle_rate, angle_acceleration = ramped_travel(t, self.speed / self.radius, self.ramp_time)
        return angle + self.start_angle, angle_rate, angle_acceleration

    def point(self, t: float) -> PathPoint:
        theta, rate, acc = self._angle(t)
        # NumPy's cos and sin (each once), the vectors' element-wise arithmetic on Python floats in its order
        cos, sin = float(np.cos(theta)), float(np.sin(theta))
        radial, tangent = (cos, sin, 0.0), (-sin, cos, 0.0)
        r = self.radius
        centre = np.asarray(self.centre, dtype=float).tolist()
        speed, along, inward = r * rate, r * acc, r * rate ** 2
        return PathPoint(np.array([centre[k] + r * radial[k] for k in range(3)]),
                         np.array([speed * tangent[k] for k in range(3)]),
                         np.array([along * tangent[k] - inward * radial[k] for k in range(3)]))

    @property
    def start(self) -> np.ndarray:
        return self.point(0.0).position


@dataclass(frozen=True)
class LinePath:
    """A straight line from ``start`` along the unit ``direction``; the speed ramps up from rest over ``ramp_time``
    with the circle's minimum-jerk profile, then stays at ``speed``."""

    start_position: np.ndarray
    direction: np.ndarray
    speed: float
    ramp_time: float = 2.0

    def point(self, t: float) -> PathPoint:
        distance, speed, acceleration = ramped_travel(t, self.speed, self.ramp_time)
        d = self.direction
        return PathPoint(self.start_position + distance * d, speed * d, acceleration * d)

    @property
    def start(self) -> np.ndarray:
        return self.start_position.copy()


@dataclass(frozen=True)
class StepsPath:
    """Position steps: the reference jumps to ``positions[k]`` at ``times[k]`` (``times[0]`` = 0) and holds it;
    velocity and acceleration references stay zero (a step, not a trajectory)."""

    positions: np.ndarray  # (n, 3)
    times: np.ndarray  # (n,), increasing, from 0

    def point(self, t: float) -> PathPoint:
        k = int(np.searchsorted(self.times, t, side="right")) - 1
        return PathPoint(self.positions[max(k, 0)].copy(), np.zeros(3), np.zeros(3))

    @property
    def start(self) -> np.ndarray:
        return self.positions[0].copy()


FlightPath = HoverPath | CirclePath | LinePath | StepsPath


@dataclass(frozen=True)
class ScenarioTrajectory:
    """The :class:`~flexbee_opt.control.base.Trajectory` of a scenario: path, attitude and mode schedule."""

    path: FlightPath
    attitude: np.ndarray  # quaternion
    schedule: ModeSchedule

    def reference(self, t: float) -> Reference:
        point = self.path.point(t)
        phase = self.schedule.phase_at(t)  # mode_at and shape_at, looked up once
        return Reference(position=point.position, velocity=point.velocity, acceleration=point.acceleration,
                         attitude=self.attitude.copy(), mode=phase.mode, nozzle_shape=phase.shape_at(t))


#: A scenario file's plant integrator when it names none: fixed-step RK4 (4 steps a control period, CasADi
#: ``rk``), about 12x cheaper a step than cvodes at 1e-10 and within 1e-4 m of it over every scenario of
#: problems/ under ideal and lab (tests/test_plant.py; docs/flight-cost.md). ``method = "cvodes"`` keeps
#: the variable-step reference; a plant with a stiff contact (the perch) keeps cvodes (PlantOptions' default).
SCENARIO_PLANT_METHOD = "rk4"


@dataclass(frozen=True)
class PlantOptions:
    """How the plant is built: integrator (and cvodes' abs/rel ``tolerance``), actuator dynamics, and a
    contact with the world (e.g. a :class:`~flexbee_opt.contact.PipeContact` for a perch; None: free flight)."""

    method: str = "cvodes"
    thrust_lag: bool = True
    servo_dynamics: bool = True
    contact: PipeContact | None = None
    tolerance: float = 1e-10

    def __post_init__(self):
        if not (math.isfinite(self.tolerance) and self.tolerance > 0):
            raise ValueError(f"plant tolerance must be a positive number, got {self.tolerance!r}")

    def model(self, params: FlexbeeParams) -> FlexbeeModel:
        return FlexbeeModel(params, inputs="commands", thrust_lag=self.thrust_lag,
                            servo_dynamics=self.servo_dynamics, contact=self.contact)


@dataclass(frozen=True)
class Disturbance:
    """What the plant has that the controller's model does not: a constant world wind force [N] and scales."""

    wind_force: np.ndarray
    mass_scale: float = 1.0
    inertia_scale: float = 1.0

    @property
    def any(self) -> bool:
        return bool(np.any(self.wind_force != 0) or self.mass_scale != 1.0 or self.inertia_scale != 1.0)

    def plant_parameters(self, model: FlexbeeModel) -> np.ndarray:
        """The plant's p: the vehicle's mass and inertia times the scales, and the wind."""
        prm = model.params
        return model.default_parameters(mass=prm.mass * self.mass_scale,
                                        inertia=np.asarray(prm.inertia) * self.inertia_scale, wind=self.wind_force)


@dataclass(frozen=True)
class ShapeSpec:
    """A named grasp shape: all nozzles bent by ``alpha``, exits inward or outward, optionally skewed."""

    name: str
    alpha: float
    inward: bool = True
    skew: float = 0.0
    skew_pattern: str = "alternate"

    def shape(self, params: FlexbeeParams) -> NozzleShape:
        return grasp_shape(params, self.alpha, inward=self.inward, skew=self.skew, pattern=self.skew_pattern)


@dataclass(frozen=True)
class ModeEventSpec:
    t: float
    mode: Mode
    transition_time: float
    shape: str | None = None


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    source: Path
    duration: float
    control_period: float
    path: FlightPath
    attitude: tuple[float, float, float]  # roll, pitch, yaw [rad]
    plant: PlantOptions
    disturbance: Disturbance
    shapes: tuple[ShapeSpec, ...] = ()
    modes: tuple[ModeEventSpec, ...] = ()
    #: the scenario's own [sensors] [estimator] [wind] [latency] [uncertainty] tables, layered on the preset
    conditions_tables: dict = field(default_factory=dict)

    def shape(self, name: str, params: FlexbeeParams) -> NozzleShape:
        for spec in self.shapes:
            if spec.name == name:
                return spec.shape(params)
        raise ValueError(f"scenario {self.name!r}: no shape {name!r}; shapes: {', '.join(s.name for s in self.shapes)}")

    def locked_shape(self, params: FlexbeeParams) -> NozzleShape | None:
        """The shape of the first locked phase, if the scenario locks the nozzles."""
        for event in self.modes:
            if event.mode is Mode.LOCKED:
                return self.shape(event.shape, params)
        return None

    def schedule(self, params: FlexbeeParams) -> ModeSchedule:
        if not self.modes:
            return ModeSchedule.fully_actuated()
        requests = [ModeRequest(e.t, e.mode, e.transition_time, self.shape(e.shape, params) if e.shape else None)
                    for e in self.modes]
        return ModeSchedule.from_requests(requests)

    def trajectory(self, params: FlexbeeParams) -> ScenarioTrajectory:
        return ScenarioTrajectory(self.path, quat_from_euler(*self.attitude), self.schedule(params))

    def plant_model(self, params: FlexbeeParams) -> FlexbeeModel:
        return self.plant.model(params)

    def plant_parameters(self, model: FlexbeeModel) -> np.ndarray:
        """The plant's p: the vehicle's mass and inertia times the mismatch scales, and the wind."""
        return self.disturbance.plant_parameters(model)

    def initial_state(self, model: FlexbeeModel) -> np.ndarray:
        """At rest at the path's start, level at the reference yaw, actuators at hover."""
        return model.hover_state(position=tuple(self.path.start), yaw=self.attitude[2])


# ---------------------------------------------------------------------------------------------------
def load_scenario(name_or_path: str | Path) -> Scenario:
    """A scenario by name (``problems/NAME.toml``) or by path to a TOML file."""
    return _build(_resolve_table(name_or_path, seen=()), _locate(name_or_path))


def _locate(name_or_path: str | Path) -> Path:
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.parent != Path("."):
        if not candidate.is_file():
            raise ValueError(f"scenario file {str(candidate)!r} does not exist")
        return candidate
    path = PROBLEMS_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        raise ValueError(f"unknown scenario {str(name_or_path)!r}; available: {', '.join(available_scenarios())}")
    if not is_flight_scenario(path):
        raise ValueError(f"problems/{path.name} is not a flight scenario (no 'duration' or 'extends' key); "
                         f"flight scenarios: {', '.join(available_scenarios())}")
    return path


def _resolve_table(name_or_path, seen: tuple) -> dict:
    path = _locate(name_or_path)
    if path.resolve() in seen:
        raise ValueError(f"scenario {path}: 'extends' loops back to itself")
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"scenario {path}: not valid TOML: {error}") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"scenario {path}: cannot read: {error}") from None
    base = table.pop("extends", None)
    if base is None:
        return table
    if not isinstance(base, str):
        raise ValueError(f"scenario {path}: 'extends' must be a scenario name, got {base!r}")
    return _merge(_resolve_table(base, seen + (path.resolve(),)), table)


def _merge(base: dict, override: dict) -> dict:
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def _check_keys(where: str, table, schema: str) -> dict:
    if not isinstance(table, dict):
        raise ValueError(f"{where} must be a table, got {table!r}")
    required, optional = _SCHEMA[schema]
    unknown = sorted(set(table) - required - optional)
    if unknown:
        allowed = ", ".join(sorted(required | optional))
        raise ValueError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {allowed}")
    missing = sorted(required - set(table))
    if missing:
        raise ValueError(f"{where}: missing key(s) {', '.join(missing)}")
    return table


def _conditions_tables(where: str, table: dict) -> dict:
    """The scenario's condition tables, checked now by layering them on every preset (errors name the field)."""
    from .conditions.presets import available_conditions, load_conditions
    from .conditions.settings import TABLES

    tables = {k: table[k] for k in TABLES if k in table}
    if tables:
        for preset in available_conditions():
            try:
                load_conditions(preset, tables)
            except ValueError as error:
                raise ValueError(f"{where}: {error}") from None
    return tables


#: Accepted durations [s]: longer runs belong to a campaign of shorter ones (the log is kept in memory).
DURATION_RANGE = (0.0, 3600.0)
#: Accepted control periods [s]: the fans' lag is 30 ms and the servos' 20 ms; beyond 0.1 s no loop
#: holds the vehicle, below 0.1 ms the plant integration dominates for nothing.
CONTROL_PERIOD_RANGE = (1e-4, 0.1)
#: Most control steps of one run (duration / control_period): 3600 s at 20 ms is 180 000.
MAX_STEPS = 200_000


def check_timing(where: str, duration: float, control_period: float) -> None:
    """Refuse a duration or control period outside the documented ranges, or shorter than one period."""
    low, high = CONTROL_PERIOD_RANGE
    if not (isinstance(control_period, (int, float)) and low <= control_period <= high):
        raise ValueError(f"{where}control_period must lie in [{low:g}, {high:g}] s, got {control_period!r}")
    if not (isinstance(duration, (int, float)) and DURATION_RANGE[0] < duration <= DURATION_RANGE[1]):
        raise ValueError(f"{where}duration must lie in ({DURATION_RANGE[0]:g}, {DURATION_RANGE[1]:g}] s, "
                         f"got {duration!r}")
    if duration < control_period:
        raise ValueError(f"{where}duration ({duration:g} s) is shorter than one control period ({control_period:g} s)")
    if duration / control_period > MAX_STEPS:
        raise ValueError(f"{where}duration / control_period = {duration / control_period:.0f} steps, more than "
                         f"{MAX_STEPS}: shorten the run or lengthen the period")


def _boolean(where: str, value) -> bool:
    """TOML booleans only: ``thrust_lag = "false"`` is a string, not False."""
    if not isinstance(value, bool):
        raise ValueError(f"{where} must be true or false (a TOML boolean), got {value!r}")
    return value


def _number(where: str, value, *, positive=False, non_negative=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ValueError(f"{where} must be > 0, got {value!r}")
    if non_negative and value < 0:
        raise ValueError(f"{where} must be >= 0, got {value!r}")
    return float(value)


def _vector3(where: str, value) -> np.ndarray:
    if not isinstance(value, list) or len(value) != 3:
        raise ValueError(f"{where} must be a list of 3 numbers, got {value!r}")
    return np.array([_number(f"{where}[{i}]", v) for i, v in enumerate(value)])


def _choice(where: str, value, choices) -> str:
    if value not in choices:
        raise ValueError(f"{where} must be one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def _steps_path(where: str, positions, times) -> StepsPath:
    if not isinstance(positions, list) or not positions:
        raise ValueError(f"{where} positions must be a non-empty list of [x, y, z], got {positions!r}")
    if not isinstance(times, list) or len(times) != len(positions):
        raise ValueError(f"{where} times must be a list of {len(positions)} numbers (one per position), got {times!r}")
    points = np.array([_vector3(f"{where} positions[{k}]", p) for k, p in enumerate(positions)])
    instants = np.array([_number(f"{where} times[{k}]", t, non_negative=True) for k, t in enumerate(times)])
    if instants[0] != 0.0 or np.any(np.diff(instants) <= 0):
        raise ValueError(f"{where} times must start at 0 and increase, got {times!r}")
    return StepsPath(positions=points, times=instants)


def _build(table: dict, source: Path) -> Scenario:
    where = f"scenario {source.stem}"
    _check_keys(where, table, "")
    path_table = table.get("path", {"kind": "hover", "position": [0.0, 0.0, 1.0]})
    kind = _choice(f"{where} [path] kind", path_table.get("kind") if isinstance(path_table, dict) else None,
                   ("circle", "hover", "line", "steps"))
    _check_keys(f"{where} [path]", path_table, f"path.{kind}")
    if kind == "circle":
        path = CirclePath(centre=_vector3(f"{where} [path] centre", path_table["centre"]),
                          radius=_number(f"{where} [path] radius", path_table["radius"], positive=True),
                          speed=_number(f"{where} [path] speed", path_table["speed"], non_negative=True),
                          ramp_time=_number(f"{where} [path] ramp_time", path_table.get("ramp_time", 2.0),
                                            non_negative=True),
                          start_angle=_number(f"{where} [path] start_angle_deg",
                                              path_table.get("start_angle_deg", 0.0)) * _DEG)
    elif kind == "line":
        direction = _vector3(f"{where} [path] direction", path_table["direction"])
        if not np.linalg.norm(direction) > 0:
            raise ValueError(f"{where} [path] direction must be non-zero, got {path_table['direction']!r}")
        path = LinePath(start_position=_vector3(f"{where} [path] start", path_table["start"]),
                        direction=direction / np.linalg.norm(direction),
                        speed=_number(f"{where} [path] speed", path_table["speed"], non_negative=True),
                        ramp_time=_number(f"{where} [path] ramp_time", path_table.get("ramp_time", 2.0),
                                          non_negative=True))
    elif kind == "steps":
        path = _steps_path(f"{where} [path]", path_table["positions"], path_table["times"])
    else:
        path = HoverPath(position=_vector3(f"{where} [path] position", path_table["position"]))
    attitude_table = _check_keys(f"{where} [attitude]", table.get("attitude", {}), "attitude")
    attitude = tuple(_number(f"{where} [attitude] {k}", attitude_table.get(k, 0.0)) * _DEG
                     for k in ("roll_deg", "pitch_deg", "yaw_deg"))
    plant_table = _check_keys(f"{where} [plant]", table.get("plant", {}), "plant")
    method = _choice(f"{where} [plant] method", plant_table.get("method", SCENARIO_PLANT_METHOD), ("cvodes", "rk4"))
    plant = PlantOptions(method=method,
                         thrust_lag=_boolean(f"{where} [plant] thrust_lag", plant_table.get("thrust_lag", True)),
                         servo_dynamics=_boolean(f"{where} [plant] servo_dynamics",
                                                 plant_table.get("servo_dynamics", True)))
    dist_table = _check_keys(f"{where} [disturbance]", table.get("disturbance", {}), "disturbance")
    disturbance = Disturbance(
        wind_force=_vector3(f"{where} [disturbance] wind_force", dist_table.get("wind_force", [0.0, 0.0, 0.0])),
        mass_scale=_number(f"{where} [disturbance] mass_scale", dist_table.get("mass_scale", 1.0), positive=True),
        inertia_scale=_number(f"{where} [disturbance] inertia_scale", dist_table.get("inertia_scale", 1.0),
                              positive=True))
    shapes_table = table.get("shapes", {})
    if not isinstance(shapes_table, dict):
        raise ValueError(f"{where} [shapes] must be a table of named shapes")
    shapes = []
    for shape_name, spec in shapes_table.items():
        at = f"{where} [shapes.{shape_name}]"
        _check_keys(at, spec, "shape")
        alpha = _number(f"{at} alpha_deg", spec["alpha_deg"], non_negative=True) * _DEG
        shapes.append(ShapeSpec(name=shape_name, alpha=alpha,
                                inward=_choice(f"{at} exits", spec.get("exits", "inward"),
                                               ("inward", "outward")) == "inward",
                                skew=_number(f"{at} skew_deg", spec.get("skew_deg", 0.0)) * _DEG,
                                skew_pattern=_choice(f"{at} skew_pattern", spec.get("skew_pattern", "alternate"),
                                                     ("alternate", "uniform"))))
    modes_list = table.get("modes", [])
    if not isinstance(modes_list, list):
        raise ValueError(f"{where} [[modes]] must be an array of tables")
    modes = []
    for number, event in enumerate(modes_list, start=1):
        at = f"{where} [[modes]] entry {number}"
        _check_keys(at, event, "modes")
        mode = Mode(_choice(f"{at} mode", event["mode"], ("locked", "fully_actuated")))
        shape = event.get("shape")
        if mode is Mode.LOCKED and shape not in {s.name for s in shapes}:
            raise ValueError(f"{at}: shape must name one of [shapes] ({', '.join(s.name for s in shapes) or 'none'}), "
                             f"got {shape!r}")
        modes.append(ModeEventSpec(t=_number(f"{at} t", event["t"], non_negative=True), mode=mode,
                                   transition_time=_number(f"{at} transition_time", event["transition_time"],
                                                           positive=True), shape=shape))
    check_timing(f"{where} ", _number(f"{where} duration", table["duration"], positive=True),
                 _number(f"{where} control_period", table.get("control_period", 0.02), positive=True))
    name = table["name"]
    if not isinstance(name, str) or not name:
        raise ValueError(f"{where} name must be a non-empty string, got {name!r}")
    scenario = Scenario(
        name=name, description=str(table.get("description", "")), source=source,
        duration=_number(f"{where} duration", table["duration"], positive=True),
        control_period=_number(f"{where} control_period", table.get("control_period", 0.02), positive=True),
        path=path, attitude=attitude, plant=plant, disturbance=disturbance, shapes=tuple(shapes), modes=tuple(modes),
        conditions_tables=_conditions_tables(where, table))
    scenario.schedule(FlexbeeParams())  # validates the event order against the mode state machine
    return scenario
