"""Flight conditions as data: the ``[sensors]``, ``[estimator]``, ``[wind]``, ``[latency]``, ``[uncertainty]``
tables of a preset (``problems/conditions/*.toml``) or a scenario, parsed into typed settings.

A scenario's tables are layered on a preset by :func:`merge_tables`: its keys override the preset's, and its
events (``[[wind.gusts]]``, a sensor's ``dropouts``) are added to the preset's.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np

from .estimator import EstimatorSettings
from .latency import FanFault, LatencySettings
from .sensors import AidingSpec, Dropout, ImuSpec
from .uncertainty import Spread
from .wind import KNOT, W20_BY_INTENSITY, Gust, WindSettings

TABLES = ("sensors", "estimator", "wind", "latency", "uncertainty")
EVENT_LISTS = ("gusts", "dropouts", "fan_faults")  # lists that layer by concatenation instead of replacement


@dataclass(frozen=True)
class DragSettings:
    """Body-axis drag of the airspeed: ``quadratic`` [N/(m/s)^2] and ``linear`` [N/(m/s)] coefficients."""

    quadratic: tuple[float, float, float] = (0.0, 0.0, 0.0)
    linear: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def active(self) -> bool:
        return bool(np.any(np.asarray(self.quadratic) != 0) or np.any(np.asarray(self.linear) != 0))


@dataclass(frozen=True)
class ConditionsSettings:
    """Everything a preset sets. ``imu`` None and no ``aiding``: the controller reads the true state."""

    name: str
    description: str = ""
    imu: ImuSpec | None = None
    aiding: dict[str, AidingSpec] = field(default_factory=dict)
    estimator: dict[str, float] = field(default_factory=dict)  # EstimatorSettings overrides
    wind: WindSettings = field(default_factory=WindSettings)
    drag: DragSettings = field(default_factory=DragSettings)
    latency: LatencySettings = field(default_factory=LatencySettings)
    uncertainty: dict[str, Spread] = field(default_factory=dict)
    fan_faults: tuple[FanFault, ...] = ()

    @property
    def estimated(self) -> bool:
        return self.imu is not None

    @property
    def ideal(self) -> bool:
        return (not self.estimated and not self.wind.active and not self.drag.active and self.latency.ideal
                and not self.uncertainty and not self.fan_faults)

    def estimator_settings(self, gravity: float) -> EstimatorSettings:
        """The EKF's settings: process noise from the IMU's own parameters unless ``[estimator]`` sets it."""
        imu = self.imu
        values = dict(gyro_noise=imu.gyro_noise_density, accel_noise=imu.accel_noise_density,
                      gyro_bias_noise=imu.gyro_bias_random_walk, accel_bias_noise=imu.accel_bias_random_walk,
                      initial_gyro_bias=imu.gyro_bias_initial, initial_accel_bias=imu.accel_bias_initial,
                      gravity=gravity)
        values.update(self.estimator)
        return EstimatorSettings(**values)


def merge_tables(base: dict, top: dict) -> dict:
    """``top`` over ``base`` (deep): tables merge key by key, event lists concatenate, anything else replaces."""
    merged = copy.deepcopy(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = merge_tables(merged[key], value)
        elif key in EVENT_LISTS and isinstance(value, list) and isinstance(merged.get(key), list):
            merged[key] = merged[key] + copy.deepcopy(value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _check_keys(where: str, table: dict, allowed: set[str]) -> None:
    if not isinstance(table, dict):
        raise ValueError(f"{where} must be a table, got {table!r}")
    unknown = set(table) - allowed
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}")


def _vector3(where: str, value) -> tuple[float, float, float]:
    array = np.asarray(value, dtype=float)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{where} must be 3 finite numbers, got {value!r}")
    return tuple(float(v) for v in array)


def _number(where: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where} must be a finite number, got {value!r}")
    return float(value)


_IMU_KEYS = {"part", "gyro_noise_density", "gyro_bias_random_walk", "gyro_bias_initial", "accel_noise_density",
             "accel_bias_random_walk", "accel_bias_initial", "rate"}
_AIDING_KEYS = {"part", "kind", "rate", "latency", "position_sigma", "angle_sigma", "dropouts"}
_WIND_KEYS = {"mean", "turbulence", "intensity", "w20", "altitude", "gusts", "drag_quadratic", "drag_linear"}
_GUST_KEYS = {"start", "amplitude", "rise_time", "hold"}
_ESTIMATOR_KEYS = {"gyro_noise", "accel_noise", "gyro_bias_noise", "accel_bias_noise", "initial_position",
                   "initial_velocity", "initial_angle", "initial_gyro_bias", "initial_accel_bias", "buffer_time",
                   "delay_compensation"}
_LATENCY_KEYS = {"compute_delay", "measured_solve_time", "servo_pwm_rate", "servo_resolution", "servo_deadband"}


def parse_conditions(name: str, table: dict, where: str = "conditions") -> ConditionsSettings:
    """Typed settings from a merged table; every bad field is named in the error."""
    _check_keys(where, table, {"name", "description", *TABLES})
    sensors = table.get("sensors", {})
    if not isinstance(sensors, dict):
        raise ValueError(f"{where} [sensors] must be a table of sensor tables, got {sensors!r}")
    imu = None
    aiding: dict[str, AidingSpec] = {}
    for sensor_name, spec in sensors.items():
        here = f"{where} [sensors.{sensor_name}]"
        if sensor_name == "imu":
            _check_keys(here, spec, _IMU_KEYS)
            try:
                imu = ImuSpec(**{k: _number(f"{here} {k}", v) for k, v in spec.items() if k != "part"})
            except TypeError as error:
                raise ValueError(f"{here}: {error}") from None
            continue
        _check_keys(here, spec, _AIDING_KEYS)
        if "kind" not in spec:
            raise ValueError(f"{here}: missing 'kind' (pose, position, height or yaw)")
        dropouts = []
        for k, pair in enumerate(spec.get("dropouts", [])):
            if not (isinstance(pair, list) and len(pair) == 2):
                raise ValueError(f"{here} dropouts[{k}] must be [start, end] in s, got {pair!r}")
            dropouts.append(Dropout(_number(f"{here} dropouts[{k}]", pair[0]), _number(f"{here} dropouts[{k}]", pair[1])))
        aiding[sensor_name] = AidingSpec(
            kind=spec["kind"], rate=_number(f"{here} rate", spec.get("rate", float("nan"))),
            latency=_number(f"{here} latency", spec.get("latency", 0.0)),
            position_sigma=_vector3(f"{here} position_sigma", spec.get("position_sigma", [0.0, 0.0, 0.0])),
            angle_sigma=_vector3(f"{here} angle_sigma", spec.get("angle_sigma", [0.0, 0.0, 0.0])),
            dropouts=tuple(dropouts))
    if aiding and imu is None:
        raise ValueError(f"{where} [sensors]: pose sources need an [sensors.imu] for the estimator to fuse them with")

    estimator = table.get("estimator", {})
    _check_keys(f"{where} [estimator]", estimator, _ESTIMATOR_KEYS)
    estimator = {k: (bool(v) if k == "delay_compensation" else _number(f"{where} [estimator] {k}", v))
                 for k, v in estimator.items()}

    wind_table = table.get("wind", {})
    _check_keys(f"{where} [wind]", wind_table, _WIND_KEYS)
    w20 = wind_table.get("w20")
    if "intensity" in wind_table:
        intensity = wind_table["intensity"]
        if intensity not in W20_BY_INTENSITY:
            raise ValueError(f"{where} [wind] intensity must be one of {sorted(W20_BY_INTENSITY)}, got {intensity!r}")
        if w20 is not None:
            raise ValueError(f"{where} [wind]: give intensity or w20 [kt], not both")
        w20_ms = W20_BY_INTENSITY[intensity]
    else:
        w20_ms = _number(f"{where} [wind] w20", w20) * KNOT if w20 is not None else 0.0
    gusts = []
    for k, gust in enumerate(wind_table.get("gusts", [])):
        here = f"{where} [[wind.gusts]] {k}"
        _check_keys(here, gust, _GUST_KEYS)
        gusts.append(Gust(start=_number(f"{here} start", gust.get("start", float("nan"))),
                          amplitude=_vector3(f"{here} amplitude", gust.get("amplitude")),
                          rise_time=_number(f"{here} rise_time", gust.get("rise_time", float("nan"))),
                          hold=float(gust.get("hold", 0.0))))
    wind = WindSettings(mean=_vector3(f"{where} [wind] mean", wind_table.get("mean", [0.0, 0.0, 0.0])),
                        turbulence=bool(wind_table.get("turbulence", False)), w20=w20_ms,
                        altitude=_number(f"{where} [wind] altitude", wind_table.get("altitude", 2.0)),
                        gusts=tuple(gusts))
    drag = DragSettings(quadratic=_vector3(f"{where} [wind] drag_quadratic", wind_table.get("drag_quadratic", [0, 0, 0])),
                        linear=_vector3(f"{where} [wind] drag_linear", wind_table.get("drag_linear", [0, 0, 0])))
    if min(drag.quadratic + drag.linear) < 0:
        raise ValueError(f"{where} [wind] drag coefficients must be >= 0")

    latency_table = table.get("latency", {})
    _check_keys(f"{where} [latency]", latency_table, _LATENCY_KEYS)
    latency = LatencySettings(**{k: (bool(v) if k == "measured_solve_time" else _number(f"{where} [latency] {k}", v))
                                 for k, v in latency_table.items()})

    spreads_table = table.get("uncertainty", {})
    if not isinstance(spreads_table, dict):
        raise ValueError(f"{where} [uncertainty] must be a table")
    faults = []
    for k, fault in enumerate(spreads_table.get("fan_faults", [])):
        here = f"{where} [[uncertainty.fan_faults]] {k}"
        _check_keys(here, fault, {"t", "nozzle", "gain"})
        if set(fault) != {"t", "nozzle", "gain"}:
            raise ValueError(f"{here}: needs t [s], nozzle (1..4) and gain, got {sorted(fault)}")
        faults.append(FanFault(_number(f"{here} t", fault["t"]), fault["nozzle"], _number(f"{here} gain", fault["gain"])))
    uncertainty = {k: Spread.from_table(k, v) for k, v in spreads_table.items() if k != "fan_faults"}
    buffer_time = estimator.get("buffer_time", EstimatorSettings.__dataclass_fields__["buffer_time"].default)
    for sensor_name, spec in aiding.items():
        if spec.latency >= buffer_time:
            raise ValueError(f"{where} [sensors.{sensor_name}] latency = {spec.latency} s must be shorter than the "
                             f"estimator's buffer_time = {buffer_time} s (raise [estimator] buffer_time)")
    return ConditionsSettings(name=name, description=str(table.get("description", "")), imu=imu, aiding=aiding,
                              estimator=estimator, wind=wind, drag=drag, latency=latency, uncertainty=uncertainty,
                              fan_faults=tuple(faults))
