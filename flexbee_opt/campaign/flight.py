"""One flight of a campaign, on a worker: rebuilt from its :class:`FlightKey` and the spec, never unpickled.

CasADi and DAQP objects do not pickle, so a worker receives names and numbers only and builds the
scenario, the controller and the allocator itself, exactly as ``flexbee simulate`` does. A flight
that raises becomes a result with ``status = "error"`` and the exception's text: one bad flight
never stops a campaign. The same :func:`fly` feeds ``flexbee campaign replay``.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import logging
import os
import platform
import subprocess
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path

from .. import simulation
from ..metrics import FlightMetrics, compute_metrics
from ..params import FlexbeeParams
from ..scenarios import Scenario, load_scenario
from .overrides import apply_conditions_overrides, apply_overrides, conditions_overrides
from .spec import CampaignSpec, FlightKey, Overrides

STATUS_OK = "ok"
STATUS_ERROR = "error"


class ConditionsUnavailable(ValueError):
    """Conditions other than ``ideal`` asked of a simulate() that has no realistic conditions."""


@dataclass(frozen=True)
class Provenance:
    """Where a row was computed: the worker's package and solver versions, host and load."""

    package_version: str
    git_commit: str | None
    casadi_version: str
    daqp_version: str
    host: str
    load_1min: float  # the machine's 1-minute load average when the flight started


@dataclass(frozen=True)
class FlightResult:
    key: FlightKey
    parameters: Overrides  # the sampled parameter values of this seed
    metrics: FlightMetrics | None  # None when the flight raised
    flight_wall_time_s: float  # building the controller and flying it [s]
    status: str  # STATUS_OK or STATUS_ERROR
    error: str | None
    provenance: Provenance


@functools.cache
def simulate_takes_conditions() -> bool:
    """Whether this installation's simulate() takes ``conditions`` and ``seed`` (the realistic conditions)."""
    parameters = inspect.signature(simulation.simulate).parameters
    return "conditions" in parameters and "seed" in parameters


def check_conditions(conditions: str) -> None:
    if conditions != "ideal" and not simulate_takes_conditions():
        raise ConditionsUnavailable(
            f"conditions = {conditions!r}: this installation's simulate() has no realistic conditions "
            f"(no 'conditions'/'seed' arguments); only 'ideal' can be flown")


def nmpc_options(spec: CampaignSpec) -> dict:
    options: dict = {"compiled": spec.nmpc.compiled}
    if spec.nmpc.solver is not None:
        options["solver"] = spec.nmpc.solver
    return options


def flight_scenario(spec: CampaignSpec, key: FlightKey) -> tuple[Scenario, Overrides]:
    """The scenario this flight flies (sweep values, then the seed's parameter draws applied) and the draws."""
    parameters = spec.sampled_parameters(key.seed)
    return apply_overrides(load_scenario(key.scenario), key.sweep + parameters), parameters


def fly_log(spec: CampaignSpec, key: FlightKey) -> simulation.FlightLog:
    """The flight's log (raises what the flight raises)."""
    check_conditions(key.conditions)
    scenario, parameters = flight_scenario(spec, key)
    params = FlexbeeParams()
    controller = simulation.build_controller(key.controller, scenario, params, key.allocator,
                                             nmpc_options=nmpc_options(spec) if key.controller == "nmpc" else None)
    extra = {"conditions": key.conditions, "seed": key.seed} if simulate_takes_conditions() else {}
    if conditions_overrides(key.sweep + parameters):
        # the preset with the scenario's own tables on top, then the campaign's values: ready settings, so the
        # scenario's tables are already in them
        from ..conditions import load_conditions

        settings = load_conditions(key.conditions, getattr(scenario, "conditions_tables", None))
        extra["conditions"] = apply_conditions_overrides(settings, key.sweep + parameters)
        scenario = replace(scenario, conditions_tables={})
    log = simulation.simulate(scenario, controller, allocator=key.allocator, duration=spec.duration, params=params,
                              **extra)
    log.controller = key.controller
    return log


def fly(spec: CampaignSpec, key: FlightKey) -> FlightResult:
    """Fly one flight and return its result; an exception becomes an ``error`` result with its text."""
    provenance = worker_provenance(os.getloadavg()[0])
    parameters = spec.sampled_parameters(key.seed)
    started = time.perf_counter()
    try:
        with _quiet_fallbacks():
            metrics = compute_metrics(fly_log(spec, key))
    except Exception as error:  # noqa: BLE001 -- any failure of one flight is recorded, not propagated
        text = "".join(traceback.format_exception_only(type(error), error)).strip()
        where = traceback.extract_tb(error.__traceback__)[-1]
        return FlightResult(key, parameters, None, time.perf_counter() - started,
                            STATUS_ERROR, f"{text} (at {Path(where.filename).name}:{where.lineno})", provenance)
    return FlightResult(key, parameters, metrics, time.perf_counter() - started, STATUS_OK, None, provenance)


@contextlib.contextmanager
def _quiet_fallbacks():
    """The NMPC's warning at each step it hands to the PID, silenced: the table counts them (steps_fallback),
    and a campaign's thousands of flights would bury the workers' output in them."""
    logger = logging.getLogger("flexbee_opt.control.nmpc")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def worker_provenance(load_1min: float) -> Provenance:
    versions = _versions()
    return Provenance(package_version=versions[0], git_commit=versions[1], casadi_version=versions[2],
                      daqp_version=versions[3], host=platform.node(), load_1min=float(load_1min))


@functools.cache
def _versions() -> tuple[str, str | None, str, str]:
    from importlib.metadata import PackageNotFoundError, version

    import casadi

    import flexbee_opt

    try:
        daqp_version = version("daqp")
    except PackageNotFoundError:
        daqp_version = "not installed"
    return flexbee_opt.__version__, git_commit(), casadi.__version__, daqp_version


def git_commit() -> str | None:
    """The commit of the source tree this package runs from (with ``+dirty`` when modified), else None."""
    root = Path(__file__).resolve().parents[2]
    if not (root / "pyproject.toml").is_file():  # an installed copy, not a checkout: no commit to name
        return None
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "") if commit else None
