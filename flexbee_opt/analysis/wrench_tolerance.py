"""When does an achieved wrench "meet" a demand? Force and moment each within their own tolerance.

The allocators' status rule (``ATTAINED_TOLERANCE``, |w - w_a| / max(|w|, 1) <= 1e-3, which the
generated C computes too) adds newtons to newton metres. At hover (|w| = 11.76 N) it lets a
moment error of 11.8 mN m pass on a demand of 0.02 N m, more than half the demand lost. The
benchmarks' "met" uses :func:`wrench_met` instead (docs/benchmarks.md):

    |F_demand - F_achieved| <= max(force_relative  |F_demand|, force_floor)   [N]
    |M_demand - M_achieved| <= max(moment_relative |M_demand|, moment_floor)  [N m]

Default numbers, against the vehicle's scale (mass 1.2 kg, hover 11.76 N, |M| <= 0.6 N m in the
benchmark box, inertia about 0.009 kg m^2):

- relative 1e-3 on each part: 11.8 mN at hover, 0.6 mN m on a 0.6 N m demand, the same relative
  accuracy the status rule asks of the whole wrench, now asked of each part separately.
- force floor 1 mN: used when |F| < 1 N (pure-moment demands). 1 mN on 1.2 kg is 0.8 mm/s^2, 0.4 mm
  of drift after 1 s, far below what position feedback notices.
- moment floor 0.1 mN m: used when |M| < 0.1 N m (hover and near-hover demands). 0.1 mN m on
  0.009 kg m^2 is 0.011 rad/s^2, 0.3 deg after 1 s uncorrected; it is the force floor times the arm l = 0.1 m (1 mN at a duct).

Both floors are far above the solvers' round-off (1e-9 N and below) so an exact answer always passes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class WrenchTolerance:
    """Per-part tolerance of a wrench error (module docstring for the numbers).

    - ``force_relative`` [-]: share of |F_demand| the force error may reach, 1e-3.
    - ``force_floor`` [N]: smallest force tolerance, 1e-3 (1 mN).
    - ``moment_relative`` [-]: share of |M_demand| the moment error may reach, 1e-3.
    - ``moment_floor`` [N m]: smallest moment tolerance, 1e-4 (0.1 mN m).
    """

    force_relative: float = 1e-3
    force_floor: float = 1e-3
    moment_relative: float = 1e-3
    moment_floor: float = 1e-4

    def __post_init__(self):
        for name in ("force_relative", "force_floor", "moment_relative", "moment_floor"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"WrenchTolerance.{name} must be a finite number >= 0, got {value!r}")
        if self.force_floor == 0 and self.force_relative == 0 or self.moment_floor == 0 and self.moment_relative == 0:
            raise ValueError("WrenchTolerance: a part with zero relative tolerance and zero floor meets nothing")

    def force_bound(self, demand) -> np.ndarray:
        """Allowed |force error| [N] per demand (..., 6)."""
        return np.maximum(self.force_relative * np.linalg.norm(_wrenches("demand", demand)[..., :3], axis=-1),
                          self.force_floor)

    def moment_bound(self, demand) -> np.ndarray:
        """Allowed |moment error| [N m] per demand (..., 6)."""
        return np.maximum(self.moment_relative * np.linalg.norm(_wrenches("demand", demand)[..., 3:], axis=-1),
                          self.moment_floor)

    def scaled(self, factor: float) -> WrenchTolerance:
        """Every part and floor times ``factor`` (e.g. 1e-3: the SOCP verdict's tolerance, analysis/attainable.py)."""
        if not (math.isfinite(factor) and factor > 0):
            raise ValueError(f"factor must be positive and finite, got {factor!r}")
        return WrenchTolerance(self.force_relative * factor, self.force_floor * factor,
                               self.moment_relative * factor, self.moment_floor * factor)

    def to_json(self) -> dict:
        return {"force_relative": self.force_relative, "force_floor_N": self.force_floor,
                "moment_relative": self.moment_relative, "moment_floor_Nm": self.moment_floor}

    def describe(self) -> str:
        return (f"|F error| <= max({self.force_relative:g} |F|, {1e3 * self.force_floor:g} mN) and "
                f"|M error| <= max({self.moment_relative:g} |M|, {1e3 * self.moment_floor:g} mN m)")


#: The benchmarks' tolerance (module docstring).
DEFAULT_WRENCH_TOLERANCE = WrenchTolerance()
#: A coarser one the allocation benchmark reports beside it: 1 % of each part, the same floors. The
#: paper-model allocators' moments in the exact model are off by 0.06-7 % of the demand (qp on the box's
#: attainable demands, median 0.75 %: the fixed arm 0.5135 s against a(alpha)), so at 1e-3 they meet
#: almost nothing off hover; 1 % says how many are close.
COARSE_WRENCH_TOLERANCE = WrenchTolerance(force_relative=1e-2, moment_relative=1e-2)


def wrench_met(demand, achieved, tolerance: WrenchTolerance = DEFAULT_WRENCH_TOLERANCE):
    """True where force and moment errors are each within ``tolerance``; (..., 6) arrays [N, N m].

    One demand (6) gives a bool, n demands (n, 6) a bool array (n).
    """
    w, a = _wrenches("demand", demand), _wrenches("achieved", achieved)
    if w.shape != a.shape:
        raise ValueError(f"demand and achieved must have the same shape, got {w.shape} and {a.shape}")
    error = w - a
    met = ((np.linalg.norm(error[..., :3], axis=-1) <= tolerance.force_bound(w))
           & (np.linalg.norm(error[..., 3:], axis=-1) <= tolerance.moment_bound(w)))
    return bool(met) if met.ndim == 0 else met


def _wrenches(name: str, value) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 0 or array.shape[-1] != 6:
        raise ValueError(f"{name} must be wrenches of 6 components (..., 6), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} has non-finite entries")
    return array
