"""Grasp planning from the SVPN forward kinematics: pre-grasp and grasp shapes around an object.

Each nozzle bends in one vertical plane, the one through its duct that faces the object (the
object's closing direction n_i, optionally skewed by +d / -d on nozzles 1, 3 / 2, 4 to restore
yaw authority, docs/conventions.md section 6). Its tilt vector is theta n_i: theta < 0 bends the exit away
from the object (pre-grasp, open), theta > 0 toward it. For one arc length s shared by the four
nozzles:

1. pre-grasp: theta = -alpha_pre; every point of every arc must clear the object by ``clearance``;
2. grasp: theta grows from the pre-grasp value; the first theta at which the tip's signed distance
   reaches zero is bracketed on a grid and refined by bisection (the tip lands on the surface);
   the arc must not pass through the object on the way (that nozzle would hit it before its tip);
3. grip: the grasp bent further by ``squeeze`` (what presses the tips on the surface).

The arc lengths tried run from s_max down to s_min; the longest that works for all four nozzles
wins (the paper extends the nozzles to envelop the object). When none works the result says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import casadi as ca
import numpy as np

from .. import svpn
from ..effectiveness import duct_centres
from ..params import FlexbeeParams
from ..shapes import LockedMapReport, NozzleShape, check_locked_shape
from .objects import GraspObject

#: Arc fractions at which nozzle points are checked against the object (0 = duct, 1 = tip).
ARC_FRACTIONS = np.linspace(0.0, 1.0, 25)
#: Bisection stops when the bracket on theta is this narrow [rad]: the tip then moves < s * 1e-10 m.
THETA_TOLERANCE = 1e-10
#: An arc point may sit this far inside the object [m] (the tip's neighbours at first touch).
PENETRATION_TOLERANCE = 2e-4


@dataclass(frozen=True)
class GraspOptions:
    """How the grasp is searched. Angles in radians, lengths in metres.

    ``pre_grasp_alpha``: outward bend of the open shape (None: alpha_max). ``clearance``: margin of
    every arc point from the object in the open shape. ``squeeze``: extra inward bend of the grip
    beyond touching. ``yaw_skew``: +d on nozzles 1, 3 and -d on 2, 4 added to the bend azimuth.
    ``lengths``: arc lengths to try, longest first (None: 7 from s_max down to s_min).
    ``scan_steps``: grid points on theta before bisection.
    """

    pre_grasp_alpha: float | None = None
    clearance: float = 0.005
    squeeze: float = 0.0
    yaw_skew: float = 0.0
    lengths: tuple[float, ...] | None = None
    scan_steps: int = 400

    def __post_init__(self):
        for name in ("clearance", "squeeze", "yaw_skew"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.pre_grasp_alpha is not None and not (math.isfinite(self.pre_grasp_alpha) and self.pre_grasp_alpha >= 0):
            raise ValueError(f"pre_grasp_alpha must be >= 0 [rad], got {self.pre_grasp_alpha!r}")
        if int(self.scan_steps) < 10:
            raise ValueError(f"scan_steps must be >= 10, got {self.scan_steps!r}")


@dataclass(frozen=True)
class GraspShape:
    """Four nozzle shapes: bend angle alpha >= 0, bend azimuth beta_bend (body), arc length s."""

    alpha: np.ndarray
    beta_bend: np.ndarray
    s: np.ndarray

    @property
    def beta(self) -> np.ndarray:
        """Thrust azimuth (the plant's command): opposite the bend."""
        return np.arctan2(np.sin(self.beta_bend + math.pi), np.cos(self.beta_bend + math.pi))

    @property
    def tilt(self) -> np.ndarray:
        """Tilt vectors (4 x 2)."""
        return self.alpha[:, None] * np.column_stack([np.cos(self.beta_bend), np.sin(self.beta_bend)])

    def nozzle_shape(self) -> NozzleShape:
        return NozzleShape(alpha=self.alpha.copy(), beta=self.beta)


@dataclass(frozen=True)
class GraspResult:
    """One grasp plan. When ``feasible`` is False the shapes are None and ``reason`` says why.

    ``tips``: grasp tip positions (4 x 3, body); ``tip_distances``: their signed distances to the
    object [m]; ``controllability``: rank of the locked (Fz, Mx, My, Mz) map at the grip shape.
    """

    feasible: bool
    reason: str
    pre_grasp: GraspShape | None = None
    grasp: GraspShape | None = None
    grip: GraspShape | None = None
    tips: np.ndarray | None = None
    tip_distances: np.ndarray | None = None
    controllability: LockedMapReport | None = None


@lru_cache(maxsize=8)
def _arc_function(steps: int) -> ca.Function:
    """Points (3 x (25 steps)) along one nozzle for ``steps`` tilt vectors (2 x steps), from svpn.tip_position."""
    tilt, s, centre = ca.SX.sym("tilt", 2), ca.SX.sym("s"), ca.SX.sym("p", 3)
    points = [svpn.tip_position(tilt * sigma, s * sigma, centre) for sigma in ARC_FRACTIONS]
    one = ca.Function("nozzle_arc", [tilt, s, centre], [ca.horzcat(*points)])
    return one.map(steps)


def nozzle_arc_points(tilts: np.ndarray, s: float, centre: np.ndarray) -> np.ndarray:
    """Arc points (steps x 25 x 3) of one nozzle for tilt vectors (steps x 2)."""
    tilts = np.atleast_2d(tilts)
    steps = tilts.shape[0]
    flat = np.array(_arc_function(steps)(tilts.T, np.full((1, steps), s), np.tile(centre[:, None], (1, steps))))
    return flat.T.reshape(steps, len(ARC_FRACTIONS), 3)


def _closing_directions(obj: GraspObject, centres: np.ndarray, skew: float) -> tuple[list, str]:
    directions = []
    for i, centre in enumerate(centres):
        direction = obj.closing_direction(centre)
        if direction is None:
            return [], f"nozzle {i + 1}: no side to close on the {obj.kind} from (its duct is over the object's axis)"
        angle = math.atan2(direction[1], direction[0]) + (skew if i % 2 == 0 else -skew)
        directions.append(np.array([math.cos(angle), math.sin(angle)]))
    return directions, ""


def _close_one_nozzle(obj: GraspObject, centre, direction, s, theta_open, alpha_max, steps
                      ) -> tuple[float | None, str]:
    """theta at which the tip first touches the object closing from theta_open, or (None, why)."""
    thetas = np.linspace(theta_open, alpha_max, steps)
    arcs = nozzle_arc_points(np.outer(thetas, direction), s, centre)
    distance = obj.signed_distance(arcs.reshape(-1, 3)).reshape(steps, -1)
    tip = distance[:, -1]
    touching = np.flatnonzero(tip <= 0.0)
    if touching.size == 0:
        return None, f"tip does not reach the {obj.kind} within alpha_max at s = {s:.3f} m"
    k = int(touching[0])
    if k == 0:
        return None, f"tip already inside the {obj.kind} in the open shape"
    if np.min(distance[:k + 1, :-1]) < -PENETRATION_TOLERANCE:
        return None, f"its arc runs into the {obj.kind} before its tip touches (s = {s:.3f} m)"
    low, high = thetas[k - 1], thetas[k]

    def tip_distance(theta):
        return obj.signed_distance(nozzle_arc_points(theta * direction, s, centre)[0, -1])[0]

    while high - low > THETA_TOLERANCE:
        middle = 0.5 * (low + high)
        if tip_distance(middle) > 0.0:
            low = middle
        else:
            high = middle
    return 0.5 * (low + high), ""


def _shape(thetas, directions, s) -> GraspShape:
    tilts = np.array([theta * d for theta, d in zip(thetas, directions)])
    return GraspShape(alpha=np.linalg.norm(tilts, axis=1), beta_bend=np.arctan2(tilts[:, 1], tilts[:, 0]),
                      s=np.full(4, float(s)))


def plan_grasp(params: FlexbeeParams, obj: GraspObject, options: GraspOptions | None = None) -> GraspResult:
    """Pre-grasp, grasp and grip shapes for ``obj`` (posed in the body frame), or why there are none."""
    options = options or GraspOptions()
    alpha_max = params.alpha_max
    alpha_open = alpha_max if options.pre_grasp_alpha is None else options.pre_grasp_alpha
    if alpha_open > alpha_max:
        return GraspResult(False, f"pre_grasp_alpha {math.degrees(alpha_open):.1f} deg exceeds alpha_max "
                                  f"{math.degrees(alpha_max):.1f} deg")
    centres = duct_centres(params)
    body = np.vstack([np.zeros(3), centres])
    if np.min(obj.signed_distance(body)) <= 0.0:
        return GraspResult(False, f"the {obj.kind} intersects the body (its centre or a duct)")
    directions, why = _closing_directions(obj, centres, options.yaw_skew)
    if not directions:
        return GraspResult(False, why)
    lengths = options.lengths or tuple(np.linspace(params.nozzle_length_max, params.nozzle_length_min, 7))
    reasons = []
    for s in lengths:
        if not params.nozzle_length_min - 1e-12 <= s <= params.nozzle_length_max + 1e-12:
            raise ValueError(f"lengths must lie in [s_min, s_max], got {s!r}")
        thetas, why = [], ""
        for i in range(4):
            open_arc = nozzle_arc_points(-alpha_open * directions[i], s, centres[i])[0]
            if np.min(obj.signed_distance(open_arc)) < options.clearance:
                why = f"nozzle {i + 1}: the open (pre-grasp) shape comes within {options.clearance * 1e3:.0f} mm " \
                      f"of the {obj.kind} at s = {s:.3f} m"
                break
            theta, why = _close_one_nozzle(obj, centres[i], directions[i], s, -alpha_open, alpha_max,
                                           int(options.scan_steps))
            if theta is None:
                why = f"nozzle {i + 1}: {why}"
                break
            thetas.append(theta)
        if len(thetas) < 4:
            reasons.append(why)
            continue
        grasp = _shape(thetas, directions, s)
        grip = _shape([min(theta + options.squeeze, alpha_max) for theta in thetas], directions, s)
        tips = np.array([nozzle_arc_points(grasp.tilt[i], s, centres[i])[0, -1] for i in range(4)])
        report = check_locked_shape(params.with_(nozzle_length=float(s)), grip.nozzle_shape())
        return GraspResult(True, "ok", pre_grasp=_shape([-alpha_open] * 4, directions, s), grasp=grasp, grip=grip,
                           tips=tips, tip_distances=obj.signed_distance(tips), controllability=report)
    # The longest and the shortest nozzle's reasons bracket the story; the ones between repeat them.
    summary = reasons[0] if len(reasons) == 1 else f"{reasons[0]}; {reasons[-1]}"
    return GraspResult(False, f"no grasp within alpha_max and [s_min, s_max]: {summary}")


def plan_grasp_with_yaw(params: FlexbeeParams, obj: GraspObject, options: GraspOptions | None = None,
                        skews=(math.radians(5), math.radians(10), math.radians(15), math.radians(20))) -> GraspResult:
    """The plain grasp if its locked map has rank 4, else the first alternate skew that restores it."""
    options = options or GraspOptions()
    plain = plan_grasp(params, obj, options)
    if not plain.feasible or plain.controllability.full_rank:
        return plain
    for skew in skews:
        skewed = plan_grasp(params, obj, replace(options, yaw_skew=float(skew)))
        if skewed.feasible and skewed.controllability.full_rank:
            return skewed
    return plain
