"""The perching approach as a problem description: where, from where, under which limits, what cost.

:class:`PerchProblem` says what to plan and nothing about how: the pipe, the hover start, the
pre-grasp pose and shape at the end, the limits and the objective. :func:`load_perch_scenario`
builds one from a TOML scenario (``problems/perch_pipe.toml``), planning the grasp with
:mod:`flexbee_opt.grasp` so the final nozzle shape is the pre-grasp shape of a real grasp.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..contact import Pipe
from ..grasp import Cylinder, GraspOptions, GraspResult, plan_grasp
from ..params import FlexbeeParams
from ..problem_files import problems_dir

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

OBJECTIVES = ("time", "energy")
#: The repository's ``problems/`` folder (installed with the package), where ``perch_pipe.toml`` lives.
PROBLEMS_DIR = problems_dir()


def _finite_vector(name: str, value, size: int) -> np.ndarray:
    array = np.asarray(value, dtype=float).reshape(-1)
    if array.size != size or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be {size} finite numbers, got {value!r}")
    return array


@dataclass(frozen=True)
class PerchLimits:
    """Limits on the approach (SI, radians). Tilt, thrust and roll/pitch limits come from the params.

    ``rate_max`` [rad/s]: each body rate. ``speed_max`` [m/s]. ``clearance`` [m]: every body point
    (centre, ducts) and nozzle tip stays this far outside the pipe's radius. ``thrust_rate_max``
    [N/s]: None = (T_max - T_min) / tau_motor. Tilt rates follow from the rope servo speed.
    ``backoff``: the planner tightens attitude, rate and speed limits by this fraction and the
    clearance by ``clearance_backoff`` [m], so the limits also hold between its grid points.
    """

    rate_max: float = 2.0
    speed_max: float = 1.5
    clearance: float = 0.03
    thrust_rate_max: float | None = None
    backoff: float = 0.03
    clearance_backoff: float = 0.003

    def __post_init__(self):
        for name in ("rate_max", "speed_max", "clearance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        if self.thrust_rate_max is not None and not (math.isfinite(self.thrust_rate_max) and self.thrust_rate_max > 0):
            raise ValueError(f"thrust_rate_max must be positive, got {self.thrust_rate_max!r}")
        if not 0.0 <= self.backoff < 0.5:
            raise ValueError(f"backoff must be in [0, 0.5), got {self.backoff!r}")
        if not (math.isfinite(self.clearance_backoff) and self.clearance_backoff >= 0):
            raise ValueError(f"clearance_backoff must be >= 0, got {self.clearance_backoff!r}")


@dataclass(frozen=True)
class PerchProblem:
    """From hover at ``start_position`` (yaw ``start_yaw``) to rest at ``target_position`` (yaw
    ``target_yaw``) with the nozzle tilt vectors ``target_tilts`` (4 x 2), all nozzles of arc length
    ``nozzle_length``. ``objective``: ``time`` (duration free in [duration_min, duration_max]) or
    ``energy`` (duration fixed at ``duration``; cost = integral of the sum of T_i^1.5, the
    induced-power law of a rotor up to a constant). ``nodes`` shooting intervals, each integrated
    by ``substeps`` RK4 steps.
    """

    params: FlexbeeParams
    pipe: Pipe
    start_position: np.ndarray
    target_position: np.ndarray
    target_tilts: np.ndarray
    start_yaw: float = 0.0
    target_yaw: float = 0.0
    objective: str = "time"
    duration: float | None = None
    duration_min: float = 0.3
    duration_max: float = 20.0
    nodes: int = 40
    substeps: int = 4
    limits: PerchLimits = field(default_factory=PerchLimits)
    solver: str = "ipopt"

    def __post_init__(self):
        object.__setattr__(self, "start_position", _finite_vector("start_position", self.start_position, 3))
        object.__setattr__(self, "target_position", _finite_vector("target_position", self.target_position, 3))
        tilts = np.asarray(self.target_tilts, dtype=float)
        if tilts.shape != (4, 2) or not np.all(np.isfinite(tilts)):
            raise ValueError(f"target_tilts must be 4 x 2 finite tilt vectors, got shape {tilts.shape}")
        if np.max(np.linalg.norm(tilts, axis=1)) > self.params.alpha_max + 1e-12:
            raise ValueError("target_tilts bend a nozzle beyond alpha_max")
        object.__setattr__(self, "target_tilts", tilts)
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if self.objective == "energy" and (self.duration is None or not self.duration > 0):
            raise ValueError("duration must be a positive number [s] for the energy objective")
        if not 0 < self.duration_min < self.duration_max:
            raise ValueError(f"need 0 < duration_min < duration_max, got {self.duration_min}, {self.duration_max}")
        if int(self.nodes) < 5 or int(self.substeps) < 1:
            raise ValueError(f"nodes must be >= 5 and substeps >= 1, got {self.nodes}, {self.substeps}")
        for name in ("start_yaw", "target_yaw"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite [rad]")
        if self.hover_thrust_at_target > self.params.thrust_max:
            raise ValueError(f"the pre-grasp shape needs {self.hover_thrust_at_target:.2f} N per nozzle to hover, "
                             f"more than thrust_max {self.params.thrust_max} N")

    @property
    def nozzle_length(self) -> float:
        return self.params.nozzle_length

    @property
    def hover_thrust_at_target(self) -> float:
        """Thrust per nozzle that holds the target shape at rest, if the tilts are symmetric."""
        return self.params.mass * self.params.gravity / np.sum(np.cos(np.linalg.norm(self.target_tilts, axis=1)))

    def with_(self, **changes) -> PerchProblem:
        return replace(self, **changes)


@dataclass(frozen=True)
class PerchScenario:
    """A perch: the problem of the approach plus the grasp it ends in and the perch pose below."""

    problem: PerchProblem
    grasp: GraspResult
    perch_position: np.ndarray  #: body centre when perched (the grasp's pose), world [m]
    hold_time: float = 2.0  #: seconds to stay perched with the fans at idle before taking off


#: The keys each table of a perch scenario may hold.
_KEYS = {
    "pipe": {"centre", "radius", "axis"},
    "start": {"position", "yaw_deg"},
    "perch": {"height", "approach_height", "pre_grasp_alpha_deg", "squeeze_deg", "hold_time"},
    "plan": {"objective", "duration", "nodes", "substeps"},
    "limits": {"rate_max", "speed_max", "clearance", "thrust_rate_max", "backoff", "clearance_backoff"},
}


def _table(data: dict, name: str) -> dict:
    value = data.get(name, {})
    if not isinstance(value, dict):
        raise ValueError(f"[{name}] must be a table")
    unknown = sorted(set(value) - _KEYS[name])
    if unknown:
        raise ValueError(f"[{name}] has unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(_KEYS[name]))}")
    return value


def perch_scenario_path(name_or_path: str | Path) -> Path:
    """A TOML path as given, or ``problems/NAME.toml`` for a bare name such as ``perch_pipe``."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return path
    candidate = PROBLEMS_DIR / f"{name_or_path}.toml"
    if not candidate.exists():
        known = sorted(p.stem for p in PROBLEMS_DIR.glob("perch*.toml"))
        raise ValueError(f"unknown perch scenario {str(name_or_path)!r}; known: {', '.join(known) or 'none'}")
    return candidate


def load_perch_scenario(name_or_path: str | Path, params: FlexbeeParams | None = None, **overrides) -> PerchScenario:
    """Read a perch scenario TOML ([pipe], [start], [perch], [plan], [limits]); angles in degrees there.

    ``name_or_path``: a path, or a name in ``problems/`` (``perch_pipe``). ``overrides``: PerchProblem fields.
    """
    path = perch_scenario_path(name_or_path)
    with open(path, "rb") as stream:
        try:
            data = tomllib.load(stream)
        except tomllib.TOMLDecodeError as error:
            raise ValueError(f"{path}: not valid TOML: {error}") from error
    params = params or FlexbeeParams()
    unknown = sorted(set(data) - set(_KEYS))
    if unknown:
        raise ValueError(f"{path}: unknown table(s) {', '.join(unknown)}; known: {', '.join(sorted(_KEYS))}")
    pipe_data, start, perch, plan, limits = (_table(data, n) for n in ("pipe", "start", "perch", "plan", "limits"))
    pipe = Pipe(centre=pipe_data.get("centre", [0.0, 0.0, 1.0]), radius=pipe_data.get("radius", 0.05),
                axis=pipe_data.get("axis", [1.0, 0.0, 0.0]))
    scenario = build_perch_scenario(
        params, pipe, start.get("position", [-1.5, 0.5, 1.5]), start_yaw=math.radians(start.get("yaw_deg", 0.0)),
        height=float(perch.get("height", 0.14)), approach_height=float(perch.get("approach_height", 0.10)),
        pre_grasp_alpha=math.radians(perch.get("pre_grasp_alpha_deg", 45.0)),
        squeeze=math.radians(perch.get("squeeze_deg", 2.0)), hold_time=float(perch.get("hold_time", 2.0)),
        objective=plan.get("objective", "time"), duration=plan.get("duration"), nodes=int(plan.get("nodes", 40)),
        substeps=int(plan.get("substeps", 4)), limits=PerchLimits(**limits))
    if not scenario.grasp.feasible:
        raise ValueError(f"{path}: no grasp of this pipe from the perch pose: {scenario.grasp.reason}")
    if overrides:
        scenario = replace(scenario, problem=scenario.problem.with_(**overrides))
    return scenario


def build_perch_scenario(params: FlexbeeParams, pipe: Pipe, start_position, *, start_yaw: float = 0.0,
                         height: float = 0.14, approach_height: float = 0.10, pre_grasp_alpha: float | None = None,
                         squeeze: float = math.radians(2.0), hold_time: float = 2.0, **problem_fields) -> PerchScenario:
    """A perch on ``pipe``: the grasp from ``height`` above its axis (body x along it, nominal nozzle
    length) and the approach problem ending ``approach_height`` higher in that grasp's pre-grasp shape.

    When no grasp exists the scenario's ``grasp`` says why and its problem ends in straight nozzles;
    check ``scenario.grasp.feasible`` before planning.
    """
    options = GraspOptions(pre_grasp_alpha=pre_grasp_alpha, squeeze=squeeze, lengths=(params.nozzle_length,))
    yaw = math.atan2(pipe.axis[1], pipe.axis[0])
    grasp = plan_grasp(params, Cylinder(centre=[0.0, 0.0, -height], radius=pipe.radius, axis=[1.0, 0.0, 0.0]), options)
    perch_position = pipe.centre + np.array([0.0, 0.0, height])
    # Tilt vectors are body-frame: the grasp was planned with body x along the pipe, as flown (yaw).
    tilts = grasp.pre_grasp.tilt if grasp.feasible else np.zeros((4, 2))
    problem = PerchProblem(params=params, pipe=pipe, start_position=start_position, start_yaw=start_yaw,
                           target_position=perch_position + np.array([0.0, 0.0, approach_height]), target_yaw=yaw,
                           target_tilts=tilts, **problem_fields)
    return PerchScenario(problem=problem, grasp=grasp, perch_position=perch_position, hold_time=hold_time)
