"""Objects Flexbee grasps or perches on, posed in the body frame (FLU, metres).

Each object gives a signed distance (negative inside) for points (n x 3) and the horizontal
direction in which a nozzle mounted at a duct centre must bend to close on it. The shapes are the
paper's grasping and perching targets: a sphere, a pipe (horizontal cylinder), a pole (vertical
cylinder whose top is at ``centre`` and which runs down without end) and a vertical plate (a slab
whose top edge passes through ``top_centre`` and which runs down and sideways without end).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: A direction whose horizontal part is shorter than this [m or -] has no defined azimuth.
_DEGENERATE = 1e-9


def _vector(name: str, value, size: int = 3) -> np.ndarray:
    array = np.asarray(value, dtype=float).reshape(-1)
    if array.size != size or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be {size} finite numbers, got {value!r}")
    return array


def _positive(name: str, value) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a positive finite number [m], got {value!r}")
    return value


def _unit_horizontal(vector: np.ndarray) -> np.ndarray | None:
    horizontal = np.array([vector[0], vector[1]])
    norm = np.linalg.norm(horizontal)
    return None if norm < _DEGENERATE else horizontal / norm


def _quadrant_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact signed distance to the region {a <= 0, b <= 0} of two orthogonal coordinates."""
    outside = np.hypot(np.maximum(a, 0.0), np.maximum(b, 0.0))
    return outside + np.minimum(np.maximum(a, b), 0.0)


@dataclass(frozen=True)
class Sphere:
    centre: np.ndarray
    radius: float
    kind: str = field(default="sphere", init=False)

    def __post_init__(self):
        object.__setattr__(self, "centre", _vector("centre", self.centre))
        object.__setattr__(self, "radius", _positive("radius", self.radius))

    def signed_distance(self, points) -> np.ndarray:
        return np.linalg.norm(np.atleast_2d(points) - self.centre, axis=1) - self.radius

    def closing_direction(self, duct_centre) -> np.ndarray | None:
        return _unit_horizontal(self.centre - np.asarray(duct_centre))


@dataclass(frozen=True)
class Cylinder:
    """Cylinder of ``radius`` about ``axis`` through ``centre``.

    A horizontal axis is a pipe, endless both ways. A vertical axis is a pole: its flat top is at
    ``centre`` and it runs down without end (the body cannot sit over an endless vertical cylinder).
    Other axes are refused: the paper's objects are level pipes and upright poles.
    """

    centre: np.ndarray
    radius: float
    axis: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    kind: str = field(default="cylinder", init=False)

    def __post_init__(self):
        object.__setattr__(self, "centre", _vector("centre", self.centre))
        object.__setattr__(self, "radius", _positive("radius", self.radius))
        axis = _vector("axis", self.axis)
        norm = np.linalg.norm(axis)
        if norm < _DEGENERATE:
            raise ValueError("axis must be a non-zero vector")
        axis = axis / norm
        if not (abs(axis[2]) < 1e-9 or abs(abs(axis[2]) - 1.0) < 1e-9):
            raise ValueError(f"axis must be horizontal (pipe) or vertical (pole), got {self.axis!r}")
        object.__setattr__(self, "axis", axis)

    @property
    def vertical(self) -> bool:
        return abs(self.axis[2]) > 0.5

    def signed_distance(self, points) -> np.ndarray:
        offset = np.atleast_2d(points) - self.centre
        if self.vertical:
            radial = np.hypot(offset[:, 0], offset[:, 1]) - self.radius
            return _quadrant_distance(radial, offset[:, 2])
        across = offset - np.outer(offset @ self.axis, self.axis)
        return np.linalg.norm(across, axis=1) - self.radius

    def closing_direction(self, duct_centre) -> np.ndarray | None:
        towards = self.centre - np.asarray(duct_centre)
        if not self.vertical:
            towards = towards - (towards @ self.axis) * self.axis
        return _unit_horizontal(towards)


@dataclass(frozen=True)
class Plate:
    """Vertical plate of ``thickness``, top edge through ``top_centre``, horizontal ``normal``."""

    top_centre: np.ndarray
    normal: np.ndarray
    thickness: float
    kind: str = field(default="plate", init=False)

    def __post_init__(self):
        object.__setattr__(self, "top_centre", _vector("top_centre", self.top_centre))
        object.__setattr__(self, "thickness", _positive("thickness", self.thickness))
        normal = _vector("normal", self.normal)
        unit = _unit_horizontal(normal)
        if unit is None or abs(normal[2]) > 1e-9 * np.linalg.norm(normal):
            raise ValueError(f"normal must be a non-zero horizontal vector (a vertical plate), got {self.normal!r}")
        object.__setattr__(self, "normal", np.array([unit[0], unit[1], 0.0]))

    def signed_distance(self, points) -> np.ndarray:
        offset = np.atleast_2d(points) - self.top_centre
        across = np.abs(offset @ self.normal) - self.thickness / 2
        return _quadrant_distance(across, offset[:, 2])

    def closing_direction(self, duct_centre) -> np.ndarray | None:
        side = float((np.asarray(duct_centre) - self.top_centre) @ self.normal)
        if abs(side) < _DEGENERATE:
            return None  # the duct is over the plate's mid-plane: no side to close from
        return -math.copysign(1.0, side) * self.normal[:2]


GraspObject = Sphere | Cylinder | Plate
