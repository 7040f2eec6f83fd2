"""Parameter uncertainty: the vehicle the plant flies, drawn from TOML distributions with the seed.

The controller keeps the nominal :class:`~flexbee_opt.params.FlexbeeParams`; the plant gets the draw. Each
quantity is a normal (``relative_sigma`` or ``sigma``) truncated at 3 sigma (a physical part, not a tail), or a
uniform (``relative_half_width`` or ``half_width``). Relative spreads multiply the nominal value.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..params import FlexbeeParams

#: quantity -> (its shape, the nominal-value lookup or None for an absolute quantity centred at zero)
QUANTITIES = {
    "mass": (1, lambda p: np.array([p.mass])),
    "inertia": (3, lambda p: np.asarray(p.inertia, float)),
    "com_offset": (3, None),
    "thrust_coefficient": (1, lambda p: np.ones(1)),  # vehicle-wide thrust gain (c_t error)
    "arm": (1, lambda p: np.array([p.arm_length])),
    "nozzle_thrust": (4, lambda p: np.ones(4)),  # per-fan dispersion of the thrust gain
    "fan_time_constant": (4, lambda p: np.full(4, p.motor_time_constant)),
}
SPREAD_KEYS = ("relative_sigma", "sigma", "relative_half_width", "half_width")
TRUNCATION = 3.0


@dataclass(frozen=True)
class Spread:
    """One quantity's distribution: ``kind`` normal or uniform, ``width`` (sigma or half width, per entry),
    ``relative`` (a fraction of the nominal value)."""

    kind: str
    width: tuple[float, ...]
    relative: bool

    @classmethod
    def from_table(cls, name: str, table: dict) -> "Spread":
        if name not in QUANTITIES:
            raise ValueError(f"[uncertainty] unknown quantity {name!r}; known: {', '.join(QUANTITIES)}")
        if not isinstance(table, dict) or len(table) != 1 or next(iter(table)) not in SPREAD_KEYS:
            raise ValueError(f"[uncertainty] {name} must be a table with one of {SPREAD_KEYS}, got {table!r}")
        key, value = next(iter(table.items()))
        size, nominal = QUANTITIES[name]
        relative = key.startswith("relative")
        if nominal is None and relative:
            raise ValueError(f"[uncertainty] {name} is absolute (nominal zero): use sigma or half_width [m]")
        width = np.broadcast_to(np.asarray(value, dtype=float), (size,)) if np.ndim(value) == 0 else np.asarray(value, float)
        if width.shape != (size,) or np.any(~np.isfinite(width)) or np.any(width < 0):
            raise ValueError(f"[uncertainty] {name}.{key} must be 1 or {size} non-negative numbers, got {value!r}")
        if relative and np.any(width * (TRUNCATION if "sigma" in key else 1.0) >= 1.0):
            raise ValueError(f"[uncertainty] {name}.{key} = {value!r} would allow a non-positive {name}")
        return cls("normal" if "sigma" in key else "uniform", tuple(float(w) for w in width), relative)

    def draw(self, nominal: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        width = np.asarray(self.width)
        if self.kind == "normal":
            z = np.clip(rng.standard_normal(width.size), -TRUNCATION, TRUNCATION)
        else:
            z = rng.uniform(-1.0, 1.0, width.size)
        return nominal * (1.0 + width * z) if self.relative else nominal + width * z


@dataclass(frozen=True)
class VehicleDraw:
    """The plant's vehicle: ``params`` (arm changed), mass [kg], inertia [kg m^2], CoM offset [m, body],
    thrust gains (4, vehicle-wide times per fan) and fan time constants [s] (4)."""

    params: FlexbeeParams
    mass: float
    inertia: np.ndarray
    com_offset: np.ndarray
    thrust_gains: np.ndarray
    fan_time_constants: np.ndarray


def draw_vehicle(spreads: dict[str, Spread], params: FlexbeeParams, rng: np.random.Generator) -> VehicleDraw:
    """One vehicle; every quantity is drawn (nominal when it has no spread) in a fixed order, so adding a spread
    for one quantity changes no other's draw."""
    values = {}
    for name, (size, nominal) in QUANTITIES.items():
        centre = np.zeros(size) if nominal is None else nominal(params)
        z_rng = np.random.Generator(np.random.PCG64(rng.integers(2 ** 63)))  # one sub-stream per quantity
        values[name] = spreads[name].draw(centre, z_rng) if name in spreads else centre
    return VehicleDraw(params=dataclasses.replace(params, arm_length=float(values["arm"][0])),
                       mass=float(values["mass"][0]), inertia=values["inertia"], com_offset=values["com_offset"],
                       thrust_gains=values["thrust_coefficient"][0] * values["nozzle_thrust"],
                       fan_time_constants=values["fan_time_constant"])
