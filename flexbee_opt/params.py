"""Vehicle parameters of Flexbee: one frozen, validated dataclass, SI units and radians.

Every field carries its unit and its source in the field metadata: ``paper`` for numbers printed
in the paper, ``assumed`` for the project's documented assumptions (docs/conventions.md section 1).
``FlexbeeParams()`` gives the defaults; :meth:`FlexbeeParams.from_toml` and
:meth:`FlexbeeParams.to_toml` read and write a flat TOML table whose keys are the field names.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import tomli_w

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

_DEG = math.pi / 180.0
#: Relative round-off allowed in alpha_max <= reel_radius servo_travel / h (the defaults meet it with equality).
TRAVEL_ROUND_OFF = 1e-12


def _param(default: Any, unit: str, source: str, doc: str):
    return field(default=default, metadata={"unit": unit, "source": source, "doc": doc})


@dataclass(frozen=True)
class FlexbeeParams:
    """Flexbee's physical parameters.

    Paper values (section "Experiments" of the paper):

    - ``mass`` [kg]: 1.2.
    - ``gravity`` [m/s^2]: 9.8.
    - ``inertia`` [kg m^2]: principal moments (Ixx, Iyy, Izz) = (0.00913, 0.00918, 0.01245).
    - ``rope_radius`` [m]: h, radius at which the three ropes run around the nozzle axis, 0.025.
    - ``nozzle_length`` [m]: s, nominal arc length of a nozzle, 0.12.
    - ``nozzle_length_max`` [m]: s_max, fully extended, 0.15.
    - ``arm_length`` [m]: l, body centre to each duct centre, 0.10.
    - ``alpha_max`` [rad]: largest nozzle tilt, 45 deg.
    - ``roll_max``, ``pitch_max`` [rad]: largest body roll and pitch, 30 deg.
    - ``arm_ratio_paper`` [-]: the paper's fixed moment arm a = 0.5135 s.

    Assumed (not in the paper; docs/conventions.md section 1):

    - ``thrust_min``, ``thrust_max`` [N]: one nozzle's thrust at fan idle and full throttle, 0.2 and 8.0.
    - ``thrust_coefficient`` [N/(rad/s)^2]: c_t in T = c_t omega^2, 6.2e-7.
    - ``motor_time_constant`` [s]: first-order lag of fan thrust, 0.03.
    - ``servo_rate_max`` [rad/s]: rope servo speed limit, 60 deg per 0.12 s.
    - ``reel_radius`` [m]: rope length change per servo angle, 0.0125 (was 0.008: with it, 45 deg of
      tilt needs h alpha_max / r = +-140 deg of servo, beyond a standard servo's travel).
    - ``servo_travel`` [rad]: servo angle reachable either side of the straight-nozzle position,
      90 deg (a standard 180 deg servo). Validation: alpha_max <= reel_radius servo_travel / h, the
      largest tilt the ropes can reach at every azimuth (a tilt alpha shortens a rope by up to h alpha).
    - ``reaction_torque_coefficient`` [m]: k_q, fan reaction torque per newton of thrust, 0 (off).
    - ``nozzle_length_min`` [m]: s_min, shortest nozzle when retracted, 0.10.
    - ``servo_time_constant`` [s]: servo position loop below its slew limit, 0.02.

    Conventions (docs/conventions.md section 2):

    - ``nozzle_azimuths`` [rad]: psi_i of the duct centres in the body x-y plane, 45/135/225/315 deg.
    - ``mount_offsets`` [rad]: gamma_i, rope layout offset of each nozzle, 90 (i - 1) deg.
    - ``spin_directions`` [-]: fan spin sign per nozzle for the reaction torque, +1, -1, +1, -1.
    """

    mass: float = _param(1.2, "kg", "paper", "vehicle mass")
    gravity: float = _param(9.8, "m/s^2", "paper", "gravitational acceleration")
    inertia: tuple[float, float, float] = _param(
        (0.00913, 0.00918, 0.01245), "kg m^2", "paper", "principal inertia Ixx, Iyy, Izz"
    )
    rope_radius: float = _param(0.025, "m", "paper", "h: radius of the rope circle")
    nozzle_length: float = _param(0.12, "m", "paper", "s: nominal nozzle arc length")
    nozzle_length_max: float = _param(0.15, "m", "paper", "s_max: extended nozzle arc length")
    arm_length: float = _param(0.10, "m", "paper", "l: body centre to duct centre")
    alpha_max: float = _param(45 * _DEG, "rad", "paper", "largest nozzle tilt")
    roll_max: float = _param(30 * _DEG, "rad", "paper", "largest body roll")
    pitch_max: float = _param(30 * _DEG, "rad", "paper", "largest body pitch")
    arm_ratio_paper: float = _param(0.5135, "-", "paper", "fixed moment arm a / s of the paper")

    thrust_min: float = _param(0.2, "N", "assumed", "T_min: thrust at fan idle")
    thrust_max: float = _param(8.0, "N", "assumed", "T_max: thrust at full throttle")
    thrust_coefficient: float = _param(6.2e-7, "N/(rad/s)^2", "assumed", "c_t in T = c_t omega^2")
    motor_time_constant: float = _param(0.03, "s", "assumed", "first-order lag of fan thrust")
    servo_rate_max: float = _param((60 * _DEG) / 0.12, "rad/s", "assumed", "rope servo speed limit")
    reel_radius: float = _param(0.0125, "m", "assumed", "rope length change per servo radian")
    servo_travel: float = _param(90 * _DEG, "rad", "assumed", "servo angle either side of the straight nozzle")
    reaction_torque_coefficient: float = _param(0.0, "m", "assumed", "k_q: reaction torque per newton")
    nozzle_length_min: float = _param(0.10, "m", "assumed", "s_min: retracted nozzle arc length")
    servo_time_constant: float = _param(0.02, "s", "assumed", "servo position loop time constant")

    nozzle_azimuths: tuple[float, float, float, float] = _param(
        (45 * _DEG, 135 * _DEG, 225 * _DEG, 315 * _DEG), "rad", "convention", "psi_i of the duct centres"
    )
    mount_offsets: tuple[float, float, float, float] = _param(
        (0.0, 90 * _DEG, 180 * _DEG, 270 * _DEG), "rad", "convention", "gamma_i rope layout offsets"
    )
    spin_directions: tuple[int, int, int, int] = _param(
        (1, -1, 1, -1), "-", "convention", "fan spin signs for the reaction torque"
    )

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(f.default, tuple):
                value = _as_tuple(f.name, value, len(f.default), int if f.name == "spin_directions" else float)
                object.__setattr__(self, f.name, value)
            else:
                object.__setattr__(self, f.name, _as_float(f.name, value))
        self._validate()

    def _validate(self) -> None:
        positive = ("mass", "gravity", "rope_radius", "nozzle_length", "nozzle_length_max", "arm_length",
                    "thrust_max", "thrust_coefficient", "motor_time_constant", "servo_rate_max", "servo_time_constant",
                    "reel_radius", "servo_travel", "nozzle_length_min", "arm_ratio_paper")
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if any(j <= 0.0 for j in self.inertia):
            raise ValueError(f"inertia must be positive, got {self.inertia!r}")
        jx, jy, jz = self.inertia
        if jx + jy < jz or jy + jz < jx or jx + jz < jy:
            raise ValueError(f"inertia violates the triangle inequality of a rigid body: {self.inertia!r}")
        if self.thrust_min < 0.0:
            raise ValueError(f"thrust_min must be >= 0, got {self.thrust_min!r}")
        if self.thrust_min >= self.thrust_max:
            raise ValueError(f"thrust_min ({self.thrust_min}) must be < thrust_max ({self.thrust_max})")
        for name in ("alpha_max", "roll_max", "pitch_max"):
            if not 0.0 < getattr(self, name) < math.pi / 2:
                raise ValueError(f"{name} must be in (0, 90 deg) as radians, got {getattr(self, name)!r}")
        if self.servo_travel > math.pi:
            raise ValueError(f"servo_travel must be <= pi (180 deg either side), got {self.servo_travel!r}")
        if self.alpha_max > self.alpha_reachable * (1.0 + TRAVEL_ROUND_OFF):
            raise ValueError(
                f"alpha_max ({self.alpha_max:.6g} rad) is beyond what the ropes can reach: reel_radius x servo_travel "
                f"/ rope_radius = {self.reel_radius:g} x {self.servo_travel:.6g} / {self.rope_radius:g} = "
                f"{self.alpha_reachable:.6g} rad; lower alpha_max or raise reel_radius or servo_travel")
        if not self.nozzle_length_min <= self.nozzle_length <= self.nozzle_length_max:
            raise ValueError(
                "nozzle_length must lie in [nozzle_length_min, nozzle_length_max], got "
                f"{self.nozzle_length_min} <= {self.nozzle_length} <= {self.nozzle_length_max}"
            )
        if self.reaction_torque_coefficient < 0.0:
            raise ValueError(f"reaction_torque_coefficient must be >= 0, got {self.reaction_torque_coefficient!r}")
        if any(abs(sign) != 1 for sign in self.spin_directions):
            raise ValueError(f"spin_directions must hold +1 or -1, got {self.spin_directions!r}")

    # ----------------------------------------------------------------------------------------
    @property
    def hover_thrust(self) -> float:
        """Thrust of one nozzle at hover [N]: m g / 4."""
        return self.mass * self.gravity / 4.0

    @property
    def arm_paper(self) -> float:
        """The paper's fixed moment arm a = 0.5135 s [m]."""
        return self.arm_ratio_paper * self.nozzle_length

    @property
    def alpha_reachable(self) -> float:
        """Largest tilt [rad] the servo travel reaches at every bend azimuth: reel_radius servo_travel / h."""
        return self.reel_radius * self.servo_travel / self.rope_radius

    @property
    def servo_rope_rate_max(self) -> float:
        """Largest rope speed [m/s]: reel radius times servo speed."""
        return self.reel_radius * self.servo_rate_max

    def with_(self, **changes: Any) -> FlexbeeParams:
        """A copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"unknown parameter field(s): {', '.join(sorted(unknown))}")
        return replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        return {f.name: list(getattr(self, f.name)) if isinstance(getattr(self, f.name), tuple)
                else getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FlexbeeParams:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown parameter key(s): {', '.join(unknown)}; known keys: {', '.join(sorted(known))}")
        return cls(**data)

    @classmethod
    def from_toml(cls, path: str | Path) -> FlexbeeParams:
        """Read a flat TOML table of field names to values (SI units, radians)."""
        with open(path, "rb") as stream:
            try:
                data = tomllib.load(stream)
            except tomllib.TOMLDecodeError as error:
                raise ValueError(f"{path}: not valid TOML: {error}") from error
        return cls.from_dict(data)

    def to_toml(self, path: str | Path) -> None:
        """Write the TOML table atomically (a temporary name, then renamed into place)."""
        from .io_safety import write_bytes_atomic

        write_bytes_atomic(Path(path), tomli_w.dumps(self.as_dict()).encode())

    @classmethod
    def describe(cls) -> list[tuple[str, str, str, str]]:
        """Rows (name, unit, source, meaning) for docs and ``flexbee params``."""
        return [(f.name, f.metadata["unit"], f.metadata["source"], f.metadata["doc"]) for f in fields(cls)]


def _as_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def _as_tuple(name: str, value: Any, length: int, kind: type) -> tuple:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != length:
        raise ValueError(f"{name} must be a sequence of {length} numbers, got {value!r}")
    items = tuple(_as_float(f"{name}[{i}]", v) for i, v in enumerate(value))
    if kind is int:
        if any(v != round(v) for v in items):
            raise ValueError(f"{name} must hold integers, got {value!r}")
        return tuple(int(v) for v in items)
    return items
