"""What a campaign may vary per flight: named overrides of a scenario, each with a unit and a valid range.

A ``[sweep]`` axis or a ``[parameters]`` distribution of a campaign spec names one of
:func:`available_overrides`; the worker applies its value to the scenario it loaded (the plant's
truth: the controller keeps the nominal model, as with a scenario's own ``[disturbance]``).

- ``mass_error`` [-]: plant mass = scenario mass x (1 + value); value > -1.
- ``inertia_error`` [-]: plant inertia = scenario inertia x (1 + value); value > -1.
- ``wind_force_x``, ``wind_force_y``, ``wind_force_z`` [N]: added to the scenario's constant world wind force.
- ``w20_kt`` [kt]: Dryden turbulence intensity (wind speed at 20 ft), >= 0, of the flight conditions
  (``WindSettings.w20``; 0 turns the turbulence off, the preset's mean wind and gusts stay). It acts
  through the conditions' drag, so ``ideal`` (no wind, no drag) cannot fly it: refused before the run.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ..scenarios import Scenario


class OverrideUnavailable(ValueError):
    """An override this installation cannot apply (the message says which and why)."""


@dataclass(frozen=True)
class Override:
    name: str
    unit: str
    description: str
    check: Callable[[float], str | None]  # None when the value is valid, else why not
    apply: Callable[[Scenario, float], Scenario]
    #: for an override of the flight conditions (not the scenario): settings -> settings with the value
    apply_conditions: Callable | None = None

    @property
    def of_conditions(self) -> bool:
        return self.apply_conditions is not None

    def validate(self, value: float, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{where}: {self.name} must be a finite number [{self.unit}], got {value!r}")
        why = self.check(float(value))
        if why is not None:
            raise ValueError(f"{where}: {self.name} = {value!r} [{self.unit}] {why}")
        return float(value)


def _above_minus_one(value: float) -> str | None:
    return None if value > -1.0 else "must be > -1 (the scaled quantity stays positive)"


def _any(value: float) -> str | None:
    return None


def _non_negative(value: float) -> str | None:
    return None if value >= 0.0 else "must be >= 0"


def _scale_mass(scenario: Scenario, value: float) -> Scenario:
    d = scenario.disturbance
    return replace(scenario, disturbance=replace(d, mass_scale=d.mass_scale * (1.0 + value)))


def _scale_inertia(scenario: Scenario, value: float) -> Scenario:
    d = scenario.disturbance
    return replace(scenario, disturbance=replace(d, inertia_scale=d.inertia_scale * (1.0 + value)))


def _add_wind(axis: int) -> Callable[[Scenario, float], Scenario]:
    def apply(scenario: Scenario, value: float) -> Scenario:
        d = scenario.disturbance
        wind = np.array(d.wind_force, dtype=float)
        wind[axis] += value
        return replace(scenario, disturbance=replace(d, wind_force=wind))
    return apply


def _turbulence_check(value: float) -> str | None:
    if value < 0.0:
        return "must be >= 0"
    if value != 0.0 and not turbulence_available():
        return ("needs the Dryden turbulence model of the realistic conditions (flexbee_opt.conditions, "
                "WindSettings.w20), which this installation lacks; only w20_kt = 0 can be flown")
    return None


def turbulence_available() -> bool:
    """True when the realistic conditions' wind settings carry a Dryden intensity (``WindSettings.w20``)."""
    try:
        from ..conditions.wind import WindSettings
    except ImportError:
        return False
    return "w20" in WindSettings.__dataclass_fields__


def _keep_scenario(scenario: Scenario, value: float) -> Scenario:
    return scenario  # a conditions override: the scenario is left as it is


def _set_w20(settings, value: float):
    """The conditions with Dryden turbulence of intensity ``value`` kt (0: no turbulence; mean wind, gusts stay)."""
    from ..conditions.wind import KNOT

    return replace(settings, wind=replace(settings.wind, w20=value * KNOT, turbulence=value > 0.0))


_REGISTRY: dict[str, Override] = {o.name: o for o in (
    Override("mass_error", "-", "relative error of the plant's mass", _above_minus_one, _scale_mass),
    Override("inertia_error", "-", "relative error of the plant's inertia", _above_minus_one, _scale_inertia),
    Override("wind_force_x", "N", "constant world wind force, east", _any, _add_wind(0)),
    Override("wind_force_y", "N", "constant world wind force, north", _any, _add_wind(1)),
    Override("wind_force_z", "N", "constant world wind force, up", _any, _add_wind(2)),
    Override("w20_kt", "kt", "Dryden turbulence intensity (wind at 20 ft)", _turbulence_check, _keep_scenario,
             apply_conditions=_set_w20),
)}


def available_overrides() -> list[str]:
    return sorted(_REGISTRY)


def get_override(name: str, where: str) -> Override:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"{where}: unknown key {name!r}; available: {', '.join(available_overrides())}") from None


def apply_overrides(scenario: Scenario, values: tuple[tuple[str, float], ...]) -> Scenario:
    """The scenario with each (name, value) of a scenario override applied in turn (validated first)."""
    for name, value in values:
        override = get_override(name, "override")
        scenario = override.apply(scenario, override.validate(value, f"override {name}"))
    return scenario


def conditions_overrides(values: tuple[tuple[str, float], ...]) -> tuple[tuple[str, float], ...]:
    """The (name, value) pairs that change the flight conditions rather than the scenario."""
    return tuple((name, value) for name, value in values if get_override(name, "override").of_conditions)


def apply_conditions_overrides(settings, values: tuple[tuple[str, float], ...]):
    """Conditions settings with each conditions override of ``values`` applied in turn."""
    for name, value in conditions_overrides(values):
        override = get_override(name, "override")
        settings = override.apply_conditions(settings, override.validate(value, f"override {name}"))
    return settings
