"""Realistic flight conditions: sensors, an error-state EKF, latency, Dryden wind and gusts, parameter uncertainty.

Presets ``ideal``, ``lab``, ``outdoor`` live in ``problems/conditions/``; :class:`FlightConditions` is what the
closed loop (:func:`flexbee_opt.simulation.simulate`) calls each step. Numbers and sources: docs/conditions.md.
"""

from .presets import DEFAULT_CONDITIONS, available_conditions, load_conditions
from .runtime import ConditionsLog, FlightConditions
from .settings import ConditionsSettings

__all__ = ["DEFAULT_CONDITIONS", "ConditionsLog", "ConditionsSettings", "FlightConditions", "available_conditions",
           "load_conditions"]
