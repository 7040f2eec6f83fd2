"""The condition presets ``ideal``, ``lab`` and ``outdoor`` (``problems/conditions/NAME.toml``; numbers and
sources in docs/conditions.md), and a scenario's own tables layered on top."""

from __future__ import annotations

import sys

from ..scenarios import PROBLEMS_DIR
from .settings import TABLES, ConditionsSettings, merge_tables, parse_conditions

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10 only
    import tomli as tomllib

PRESETS_DIR = PROBLEMS_DIR / "conditions"
DEFAULT_CONDITIONS = "lab"


def available_conditions() -> list[str]:
    return sorted(p.stem for p in PRESETS_DIR.glob("*.toml"))


def preset_table(name: str) -> dict:
    path = PRESETS_DIR / f"{name}.toml"
    if not path.is_file():
        raise ValueError(f"unknown conditions {name!r}; available: {', '.join(available_conditions())}")
    return tomllib.loads(path.read_text())


def load_conditions(conditions: str | ConditionsSettings = DEFAULT_CONDITIONS,
                    scenario_tables: dict | None = None) -> ConditionsSettings:
    """The preset ``conditions`` (a name, or ready settings, returned as they are when nothing is layered) with a
    scenario's ``[sensors]``/``[estimator]``/``[wind]``/``[latency]``/``[uncertainty]`` tables on top."""
    scenario_tables = {k: v for k, v in (scenario_tables or {}).items() if k in TABLES}
    if isinstance(conditions, ConditionsSettings):
        if scenario_tables:
            raise ValueError("scenario condition tables layer on a preset name, not on ready settings")
        return conditions
    preset = preset_table(conditions)
    # a scheduled dropout of a sensor this preset does not fly (mocap outdoors) has nothing to drop
    sensors = scenario_tables.get("sensors")
    if isinstance(sensors, dict):
        flown = preset.get("sensors", {})
        scenario_tables = dict(scenario_tables, sensors={
            name: spec for name, spec in sensors.items()
            if name in flown or not (isinstance(spec, dict) and set(spec) <= {"dropouts"})})
    table = merge_tables(preset, scenario_tables)
    return parse_conditions(conditions, {k: v for k, v in table.items() if k != "name"},
                            where=f"conditions {conditions!r}")
