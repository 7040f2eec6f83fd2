"""A campaign spec (TOML) as a typed, validated :class:`CampaignSpec`, and the :class:`FlightKey` of each flight.

Top-level keys (a contract of issue 14; more may be added)::

    scenarios = ["circle", "transition"]   # names in problems/ or paths (relative to the spec file)
    controllers = ["pid", "nmpc"]
    allocators = ["qp"]                    # the PID's and the NMPC fallback's allocator
    conditions = ["lab", "outdoor"]        # default: simulate()'s own default conditions
    seeds = 100                            # seeds 0..99; or {start = 1000, count = 100}
    duration = 6.0                         # optional: overrides each scenario's duration [s]
    [sweep]                                # optional grid of overrides: every combination is a cell
    w20_kt = [0, 15, 30]
    mass_error = [-0.1, 0.0, 0.1]
    [parameters]                           # optional: one draw per seed (same vehicle whichever controller)
    inertia_error = {distribution = "normal", mean = 0.0, std = 0.05}
    [nmpc]                                 # optional: compiled = true (default), solver = "rti"
    [outcome]                              # optional: success / crash thresholds of the report
    [outcome.saturation_steps]             # optional: one scenario's own thresholds (the others inherited)

Sweep and parameter names are the overrides of :mod:`flexbee_opt.campaign.overrides`. Errors name the
file and the bad key.
"""

from __future__ import annotations

import itertools
import math
import sys
import zlib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from .overrides import get_override

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: The presets of the realistic conditions (issue 12); ``ideal`` is the true-state, noise-free flight.
CONDITION_NAMES = ("ideal", "lab", "outdoor")

TOP_LEVEL_KEYS = ("scenarios", "controllers", "allocators", "conditions", "seeds", "duration", "sweep",
                  "parameters", "nmpc", "outcome")
REQUIRED_KEYS = ("scenarios", "controllers", "seeds")


class SpecError(ValueError):
    """A campaign spec that cannot be run; the message names the file and the key."""


Overrides = tuple[tuple[str, float], ...]  # (override name, value) pairs, in the spec's order


@dataclass(frozen=True)
class SeedRange:
    start: int
    count: int

    @property
    def seeds(self) -> range:
        return range(self.start, self.start + self.count)


@dataclass(frozen=True)
class SweepAxis:
    name: str
    values: tuple[float, ...]


@dataclass(frozen=True)
class NormalDistribution:
    mean: float
    std: float  # >= 0, in the override's unit

    def sample(self, rng: np.random.Generator) -> float:
        return float(rng.normal(self.mean, self.std))


@dataclass(frozen=True)
class UniformDistribution:
    low: float
    high: float  # > low, in the override's unit

    def sample(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.low, self.high))


@dataclass(frozen=True)
class ParameterDistribution:
    name: str
    distribution: NormalDistribution | UniformDistribution

    def draw(self, seed: int) -> float:
        """This parameter's value for ``seed``: its own stream, so adding a parameter changes no other draw."""
        stream = np.random.SeedSequence([seed, zlib.crc32(self.name.encode())])
        return self.distribution.sample(np.random.default_rng(stream))


@dataclass(frozen=True)
class NmpcOptions:
    compiled: bool = True  # run the NMPC's functions as cached C (built once per machine, see runner)
    solver: str | None = None  # None: the NMPC's default


@dataclass(frozen=True)
class OutcomeCriteria:
    """What the report counts as a success and as a crash (a flight that raised counts as a crash too)."""

    success_position_error_m: float = 0.25  # max |p - p_ref| [m] of a successful flight
    success_attitude_error_deg: float = 30.0  # max attitude error [deg] of a successful flight
    crash_position_error_m: float = 2.0  # beyond this max |p - p_ref| [m] the vehicle is lost
    crash_attitude_error_deg: float = 90.0  # beyond this attitude error [deg] the vehicle tumbled


THRESHOLD_KEYS = tuple(f.name for f in fields(OutcomeCriteria))


def scenario_name(scenario: str) -> str:
    """A scenario as tables name it: its name, or a file's stem."""
    return Path(scenario).stem if scenario.endswith(".toml") else scenario


@dataclass(frozen=True)
class FlightKey:
    """What identifies a flight: everything else of its row follows from it and the spec."""

    scenario: str
    controller: str
    allocator: str
    conditions: str
    seed: int
    sweep: Overrides = ()

    def label(self) -> str:
        swept = "".join(f" {name}={value:g}" for name, value in self.sweep)
        return f"{self.scenario} {self.controller}/{self.allocator} {self.conditions} seed={self.seed}{swept}"


@dataclass(frozen=True)
class CampaignSpec:
    scenarios: tuple[str, ...]
    controllers: tuple[str, ...]
    allocators: tuple[str, ...]
    conditions: tuple[str, ...]
    seeds: SeedRange
    duration: float | None = None  # [s]
    sweep: tuple[SweepAxis, ...] = ()
    parameters: tuple[ParameterDistribution, ...] = ()
    nmpc: NmpcOptions = field(default_factory=NmpcOptions)
    outcome: OutcomeCriteria = field(default_factory=OutcomeCriteria)
    # [outcome.NAME]: a scenario's own thresholds, e.g. a step reference whose max error includes the step itself
    scenario_outcomes: tuple[tuple[str, OutcomeCriteria], ...] = ()

    def outcome_for(self, scenario: str) -> OutcomeCriteria:
        """The thresholds the report applies to ``scenario`` (as listed in ``scenarios``)."""
        return dict(self.scenario_outcomes).get(scenario, self.outcome)

    def sweep_points(self) -> list[Overrides]:
        names = [axis.name for axis in self.sweep]
        return [tuple(zip(names, values)) for values in itertools.product(*(a.values for a in self.sweep))]

    def flights(self) -> list[FlightKey]:
        """Every flight in the table's order: cell by cell (the key columns' order), seeds innermost."""
        return [FlightKey(s, c, a, k, seed, point)
                for s in self.scenarios for c in self.controllers for a in self.allocators for k in self.conditions
                for point in self.sweep_points() for seed in self.seeds.seeds]

    def submission_order(self) -> list[FlightKey]:
        """Seeds outermost: a campaign stopped half way has every cell at about half its seeds."""
        return sorted(self.flights(), key=lambda key: key.seed)  # stable: cells keep their order per seed

    def sampled_parameters(self, seed: int) -> Overrides:
        return tuple((p.name, p.draw(seed)) for p in self.parameters)

    def to_toml(self) -> str:
        import tomli_w

        table: dict = {"scenarios": list(self.scenarios), "controllers": list(self.controllers),
                       "allocators": list(self.allocators), "conditions": list(self.conditions),
                       "seeds": {"start": self.seeds.start, "count": self.seeds.count}}
        if self.duration is not None:
            table["duration"] = self.duration
        if self.sweep:
            table["sweep"] = {a.name: list(a.values) for a in self.sweep}
        if self.parameters:
            table["parameters"] = {p.name: {"distribution": _DISTRIBUTION_NAMES[type(p.distribution)],
                                            **{f.name: getattr(p.distribution, f.name)
                                               for f in fields(p.distribution)}} for p in self.parameters}
        table["nmpc"] = {k: v for k, v in (("compiled", self.nmpc.compiled), ("solver", self.nmpc.solver))
                         if v is not None}
        table["outcome"] = {name: getattr(self.outcome, name) for name in THRESHOLD_KEYS}
        for scenario, criteria in self.scenario_outcomes:  # every threshold written: nothing left to inherit
            table["outcome"][scenario] = {name: getattr(criteria, name) for name in THRESHOLD_KEYS}
        return tomli_w.dumps(table)


_DISTRIBUTIONS = {"normal": NormalDistribution, "uniform": UniformDistribution}
_DISTRIBUTION_NAMES = {cls: name for name, cls in _DISTRIBUTIONS.items()}


# ---------------------------------------------------------------------------------------------------
def load_spec(path: str | Path) -> CampaignSpec:
    path = Path(path)
    try:
        table = tomllib.loads(path.read_text())
    except OSError as error:
        raise SpecError(f"campaign spec {path}: cannot be read ({error.strerror})") from None
    except tomllib.TOMLDecodeError as error:
        raise SpecError(f"campaign spec {path}: not valid TOML: {error}") from None
    return parse_spec(table, base_dir=path.resolve().parent, where=str(path))


def parse_spec(table: dict, *, base_dir: Path, where: str = "campaign spec") -> CampaignSpec:
    """Validate a spec's table; scenario paths are resolved against ``base_dir``."""
    unknown = sorted(set(table) - set(TOP_LEVEL_KEYS))
    if unknown:
        raise SpecError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(TOP_LEVEL_KEYS)}")
    missing = [key for key in REQUIRED_KEYS if key not in table]
    if missing:
        raise SpecError(f"{where}: missing key(s) {', '.join(missing)}")
    from ..simulation import DEFAULT_ALLOCATOR

    sweep = _sweep(where, table.get("sweep", {}))
    parameters = _parameters(where, table.get("parameters", {}))
    both = sorted({a.name for a in sweep} & {p.name for p in parameters})
    if both:
        raise SpecError(f"{where}: key(s) {', '.join(both)} both in [sweep] and in [parameters]; choose one")
    duration = table.get("duration")
    if duration is not None:
        duration = _positive(f"{where}: key 'duration'", duration)
    scenarios = tuple(_scenario(where, s, base_dir) for s in _names(where, "scenarios", table["scenarios"]))
    outcome, scenario_outcomes = _outcome(where, table.get("outcome", {}), scenarios)
    return CampaignSpec(
        scenarios=scenarios, controllers=_controllers(where, table["controllers"]),
        allocators=_allocators(where, table.get("allocators", [DEFAULT_ALLOCATOR])),
        conditions=_conditions(where, table.get("conditions", [default_conditions()])),
        seeds=_seeds(where, table["seeds"]), duration=duration, sweep=sweep, parameters=parameters,
        nmpc=_nmpc(where, table.get("nmpc", {})), outcome=outcome, scenario_outcomes=scenario_outcomes)


def default_conditions() -> str:
    """What ``flexbee simulate`` flies without ``--conditions``: simulate()'s default, else ``ideal``."""
    import inspect

    from .. import simulation

    parameter = inspect.signature(simulation.simulate).parameters.get("conditions")
    return parameter.default if parameter is not None and isinstance(parameter.default, str) else "ideal"


def _names(where: str, key: str, value) -> list[str]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        raise SpecError(f"{where}: key {key!r} must be a non-empty list of names, got {value!r}")
    repeated = sorted({v for v in value if value.count(v) > 1})
    if repeated:
        raise SpecError(f"{where}: key {key!r} lists {', '.join(repeated)} more than once")
    return value


def _scenario(where: str, name: str, base_dir: Path) -> str:
    from ..scenarios import load_scenario

    if name.endswith(".toml") or "/" in name:
        candidate = Path(name)
        name = str(candidate if candidate.is_absolute() else (base_dir / candidate).resolve())
    try:
        load_scenario(name)
    except ValueError as error:
        raise SpecError(f"{where}: key 'scenarios': {error}") from None
    return name


def _controllers(where: str, value) -> tuple[str, ...]:
    from ..simulation import CONTROLLER_NAMES, nmpc_available

    names = _choices(where, "controllers", value, "controller", CONTROLLER_NAMES)
    if "nmpc" in names:
        ok, why = nmpc_available()
        if not ok:
            raise SpecError(f"{where}: key 'controllers': 'nmpc' is not available here: {why}")
    return tuple(names)


def _allocators(where: str, value) -> tuple[str, ...]:
    from ..allocation import available_allocators

    return tuple(_choices(where, "allocators", value, "allocator", available_allocators()))


def _conditions(where: str, value) -> tuple[str, ...]:
    return tuple(_choices(where, "conditions", value, "conditions", CONDITION_NAMES))


def _choices(where: str, key: str, value, kind: str, allowed) -> list[str]:
    """The names of ``key``, each one of ``allowed`` (else SpecError naming it and listing the allowed)."""
    names = _names(where, key, value)
    for name in names:
        if name not in allowed:
            raise SpecError(f"{where}: key '{key}': unknown {kind} {name!r}; available: {', '.join(allowed)}")
    return names


def _integer(where: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise SpecError(f"{where} must be an integer >= {minimum}, got {value!r}")
    return value


def _seeds(where: str, value) -> SeedRange:
    if isinstance(value, dict):
        unknown = sorted(set(value) - {"start", "count"})
        if unknown or "count" not in value:
            raise SpecError(f"{where}: key 'seeds' as a table takes start (default 0) and count; got {value!r}")
        return SeedRange(start=_integer(f"{where}: key 'seeds.start'", value.get("start", 0), 0),
                         count=_integer(f"{where}: key 'seeds.count'", value["count"], 1))
    return SeedRange(start=0, count=_integer(f"{where}: key 'seeds' (a count, or {{start, count}})", value, 1))


def _number(where: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SpecError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _positive(where: str, value) -> float:
    number = _number(where, value)
    if number <= 0:
        raise SpecError(f"{where} must be > 0, got {value!r}")
    return number


def _table(where: str, key: str, value) -> dict:
    if not isinstance(value, dict):
        raise SpecError(f"{where}: key {key!r} must be a table, got {value!r}")
    return value


def _sweep(where: str, value) -> tuple[SweepAxis, ...]:
    axes = []
    for name, values in _table(where, "sweep", value).items():
        key = f"{where}: key 'sweep.{name}'"
        try:
            override = get_override(name, f"{where}: [sweep]")
        except ValueError as error:
            raise SpecError(str(error)) from None
        if not isinstance(values, list) or not values:
            raise SpecError(f"{key} must be a non-empty list of values [{override.unit}], got {values!r}")
        try:
            checked = tuple(override.validate(v, key) for v in values)
        except ValueError as error:
            raise SpecError(str(error)) from None
        if len(set(checked)) != len(checked):
            raise SpecError(f"{key} lists a value more than once: {values!r}")
        axes.append(SweepAxis(name, checked))
    return tuple(axes)


def _parameters(where: str, value) -> tuple[ParameterDistribution, ...]:
    parameters = []
    for name, entry in _table(where, "parameters", value).items():
        key = f"{where}: key 'parameters.{name}'"
        try:
            override = get_override(name, f"{where}: [parameters]")
        except ValueError as error:
            raise SpecError(str(error)) from None
        entry = dict(_table(where, f"parameters.{name}", entry))
        kind = entry.pop("distribution", None)
        if kind not in _DISTRIBUTIONS:
            raise SpecError(f"{key}: 'distribution' must be one of {', '.join(_DISTRIBUTIONS)}, got {kind!r}")
        cls = _DISTRIBUTIONS[kind]
        expected = [f.name for f in fields(cls)]
        if sorted(entry) != sorted(expected):
            raise SpecError(f"{key}: a {kind} distribution takes {', '.join(expected)} [{override.unit}], "
                            f"got {', '.join(sorted(entry)) or 'none'}")
        numbers = {k: _number(f"{key}.{k}", v) for k, v in entry.items()}
        if kind == "normal" and numbers["std"] < 0:
            raise SpecError(f"{key}.std must be >= 0, got {numbers['std']}")
        if kind == "uniform" and not numbers["high"] > numbers["low"]:
            raise SpecError(f"{key}: high must be > low, got low = {numbers['low']}, high = {numbers['high']}")
        parameters.append(ParameterDistribution(name, cls(**numbers)))
    return tuple(parameters)


def _nmpc(where: str, value) -> NmpcOptions:
    table = _table(where, "nmpc", value)
    unknown = sorted(set(table) - {"compiled", "solver"})
    if unknown:
        raise SpecError(f"{where}: key 'nmpc': unknown key(s) {', '.join(unknown)}; allowed: compiled, solver")
    compiled = table.get("compiled", True)
    if not isinstance(compiled, bool):
        raise SpecError(f"{where}: key 'nmpc.compiled' must be true or false, got {compiled!r}")
    solver = table.get("solver")
    if solver is not None and not (isinstance(solver, str) and solver):
        raise SpecError(f"{where}: key 'nmpc.solver' must be a solver name, got {solver!r}")
    return NmpcOptions(compiled=compiled, solver=solver)


def _outcome(where: str, value, scenarios: tuple[str, ...]
             ) -> tuple[OutcomeCriteria, tuple[tuple[str, OutcomeCriteria], ...]]:
    """[outcome]'s thresholds, and its sub-tables [outcome.NAME]: a listed scenario's own thresholds
    (NAME as listed in ``scenarios``, or a listed file's stem), the others inherited from [outcome]."""
    table = _table(where, "outcome", value)
    thresholds = {k: v for k, v in table.items() if not isinstance(v, dict)}
    common = OutcomeCriteria(**_thresholds(where, "outcome", thresholds))
    by_name = {s: s for s in scenarios} | {Path(s).stem: s for s in scenarios if s.endswith(".toml")}
    own = []
    for name, entry in table.items():
        if not isinstance(entry, dict):
            continue
        if name not in by_name:
            raise SpecError(f"{where}: key 'outcome.{name}': {name!r} is neither a threshold "
                            f"({', '.join(THRESHOLD_KEYS)}) nor a scenario of key 'scenarios' "
                            f"({', '.join(by_name)})")
        own.append((by_name[name], replace(common, **_thresholds(where, f"outcome.{name}", entry))))
    repeated = sorted({s for s, _ in own if [t for t, _ in own].count(s) > 1})
    if repeated:
        raise SpecError(f"{where}: key 'outcome': scenario(s) {', '.join(repeated)} given twice (name and stem)")
    return common, tuple(sorted(own, key=lambda item: scenarios.index(item[0])))


def _thresholds(where: str, key: str, table: dict) -> dict[str, float]:
    unknown = sorted(set(table) - set(THRESHOLD_KEYS))
    if unknown:
        raise SpecError(f"{where}: key {key!r}: unknown key(s) {', '.join(unknown)}; allowed: "
                        f"{', '.join(THRESHOLD_KEYS)}" + (" and a scenario's own table" if key == "outcome" else ""))
    return {k: _positive(f"{where}: key '{key}.{k}'", v) for k, v in table.items()}
