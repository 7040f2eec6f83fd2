"""Seeded sets of wrench demands for every benchmark, each attainability verdict from the one SOCP checker.

- ``box``: uniform in the box around hover of docs/conventions.md section 4: |Fx|, |Fy| <= 12 N,
  0 <= Fz <= 32 N, |Mx|, |My|, |Mz| <= 0.6 N m (each component independently).
- ``boundary``: just inside the attainable set: hover + k * lambda_inner * d for random directions d,
  k uniform in [0.98, 0.999], lambda_inner the inner set's extent along d (attainable by convexity).
- ``unattainable``: beyond it: hover + k * lambda_outer * d with k uniform in [1.02, 1.5], plus a
  share of gross demands with k in [3, 10] (unattainable by convexity of the outer set).

Directions are uniform on the unit sphere after scaling each axis by the box's half-width
(12, 12, 16 N, 0.6, 0.6, 0.6 N m), so forces and moments are explored alike. The same seed gives
the same demands; every demand carries the SOCP's verdict (the boundary and unattainable sets are
checked too, not trusted to their construction), and its depth: ||w - hover|| over the distance from
hover to the inner set's boundary in the same direction (< 1 inside, 1 on the rim, > 1 outside).

:func:`attainable_box_demands` is the box set's attainable demands alone (the same draws as ``box`` for
the same seed): the coverage of the polytope-cost and codegen benchmarks, so their "attainable met" is
the allocation benchmark's box figure in the same model (paper: ``met_paper_model``).

:func:`wrench_slice` is a grid in a plane of two wrench axes through a centre (e.g. Mx-My at hover),
spanning the attainable set's extent in that plane with a margin, for figures of what allocators reach.

Timing orders (no verdicts; what a solver is timed on): :func:`codegen_orders` (independent draws and a
random walk around hover, the codegen benchmarks) and :func:`allocation_timing_orders` (a
mean-reverting walk and a box beyond the limits, the allocation timing benchmark).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import FlexbeeParams
from .attainable import AttainabilityProblem, AttainabilitySolver, Verdict, hover_wrench

#: Half-widths of the box around hover [N, N, N, N m, N m, N m]; Fz spans 0..32 N.
BOX_HALF_WIDTH = np.array([12.0, 12.0, 16.0, 0.6, 0.6, 0.6])
BOX_FZ_RANGE = (0.0, 32.0)
BOUNDARY_FRACTION = (0.98, 0.999)
BEYOND_FACTOR = (1.02, 1.5)
GROSS_FACTOR = (3.0, 10.0)
GROSS_SHARE = 0.1


@dataclass(frozen=True)
class DemandSetSizes:
    box: int = 2000
    boundary: int = 500
    unattainable: int = 500

    def __post_init__(self) -> None:
        for name in ("box", "boundary", "unattainable"):
            value = getattr(self, name)
            if not (isinstance(value, (int, np.integer)) and value >= 1):
                raise ValueError(f"DemandSetSizes.{name} must be an integer >= 1, got {value!r}")


@dataclass(frozen=True)
class DemandSet:
    """Demands (n x 6, body wrench [Fx, Fy, Fz, Mx, My, Mz]) and the SOCP's verdict on each."""

    name: str
    description: str
    wrenches: np.ndarray
    verdicts: tuple[Verdict, ...]
    depths: np.ndarray  # (n) 1 / (inner extent along w - hover); 0 at hover itself

    def __len__(self) -> int:
        return len(self.wrenches)

    def mask(self, verdict: Verdict) -> np.ndarray:
        return np.array([v is verdict for v in self.verdicts], dtype=bool)

    def count(self, verdict: Verdict) -> int:
        return int(self.mask(verdict).sum())


def random_directions(rng: np.random.Generator, n: int) -> np.ndarray:
    """n directions (n x 6), uniform on the sphere in box-scaled coordinates."""
    unit = rng.standard_normal((n, 6))
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    return unit * BOX_HALF_WIDTH


def box_demands(rng: np.random.Generator, n: int) -> np.ndarray:
    low = -BOX_HALF_WIDTH.copy()
    high = BOX_HALF_WIDTH.copy()
    low[2], high[2] = BOX_FZ_RANGE
    return rng.uniform(low, high, size=(n, 6))


def box_wrenches(n: int, seed: int = 0) -> np.ndarray:
    """The ``box`` set's demands for ``seed`` (its own stream: the first n of a larger set are the same)."""
    return box_demands(np.random.default_rng([seed, 0]), n)


def attainable_box_demands(solver: AttainabilitySolver, n: int, seed: int = 0) -> np.ndarray:
    """The demands of :func:`box_wrenches` that ``solver`` decides attainable (ambiguous ones left out)."""
    wrenches = box_wrenches(n, seed)
    return wrenches[[r.verdict is Verdict.ATTAINABLE for r in solver.check_many(wrenches)]]


def ray_demands(solver: AttainabilitySolver, centre: np.ndarray, rng: np.random.Generator, n: int,
                factor_range: tuple[float, float], bracket: str) -> np.ndarray:
    """centre + k * extent * d for n random d, k uniform in ``factor_range``; ``bracket`` 'inner' or 'outer'."""
    directions = random_directions(rng, n)
    factors = rng.uniform(*factor_range, size=n)
    demands = np.empty((n, 6))
    for j, (direction, factor) in enumerate(zip(directions, factors)):
        extent = solver.ray_extent(centre, direction)
        demands[j] = centre + factor * getattr(extent, bracket) * direction
    return demands


def depth(solver: AttainabilitySolver, centre: np.ndarray, wrench: np.ndarray) -> float:
    """1 / lambda with lambda the inner set's extent along wrench - centre (module docstring)."""
    step = wrench - centre
    if not np.linalg.norm(step) > 0:
        return 0.0
    extent = solver.ray_extent(centre, step).inner
    return float(np.inf) if extent <= 0 else 1.0 / extent


def make_demand_sets(params: FlexbeeParams | None = None, sizes: DemandSetSizes | None = None, seed: int = 0,
                     solver: AttainabilitySolver | None = None) -> list[DemandSet]:
    """The three benchmark sets (module docstring), reproducible from ``seed``."""
    params = params if params is not None else FlexbeeParams()
    sizes = sizes if sizes is not None else DemandSetSizes()
    solver = solver if solver is not None else AttainabilitySolver(AttainabilityProblem.from_params(params))
    # One stream per set, so changing one size leaves the other sets as they were.
    boundary_rng, beyond_rng = (np.random.default_rng([seed, k]) for k in (1, 2))
    hover = hover_wrench(params)
    n_gross = int(round(GROSS_SHARE * sizes.unattainable))
    beyond = np.vstack([
        ray_demands(solver, hover, beyond_rng, sizes.unattainable - n_gross, BEYOND_FACTOR, "outer"),
        ray_demands(solver, hover, beyond_rng, n_gross, GROSS_FACTOR, "outer"),
    ])
    raw = [
        ("box", "uniform in |Fx|,|Fy| <= 12 N, 0 <= Fz <= 32 N, |M| <= 0.6 N m", box_wrenches(sizes.box, seed)),
        ("boundary", "hover + (0.98..0.999) x inner extent along random directions",
         ray_demands(solver, hover, boundary_rng, sizes.boundary, BOUNDARY_FRACTION, "inner")),
        ("unattainable", f"hover + (1.02..1.5) x outer extent, {GROSS_SHARE:.0%} gross (3..10 x)", beyond),
    ]
    return [DemandSet(name=name, description=text, wrenches=wrenches,
                      verdicts=tuple(r.verdict for r in solver.check_many(wrenches)),
                      depths=np.array([depth(solver, hover, w) for w in wrenches]))
            for name, text, wrenches in raw]


@dataclass(frozen=True)
class WrenchSlice:
    """A grid of demands in the plane of wrench axes ``axes`` through ``centre``; the rest as in ``centre``."""

    name: str
    centre: np.ndarray  # (6)
    axes: tuple[int, int]  # indices into [Fx, Fy, Fz, Mx, My, Mz]
    first: np.ndarray  # (points) values along axes[0]
    second: np.ndarray  # (points) values along axes[1]
    wrenches: np.ndarray  # (points * points, 6), row-major with axes[1] the slow index
    verdicts: np.ndarray  # (points, points) Verdict values as str, [second index, first index]


#: Rays per slice used to find its extent, and the margin added around it on each side.
SLICE_RAYS = 32
SLICE_MARGIN = 0.15


def wrench_slice(solver: AttainabilitySolver, name: str, centre, axes: tuple[int, int], points: int) -> WrenchSlice:
    """The grid of :class:`WrenchSlice` over the outer extent in the plane plus SLICE_MARGIN, classified."""
    if points < 2:
        raise ValueError(f"points must be >= 2, got {points!r}")
    if len(set(axes)) != 2 or not all(0 <= a < 6 for a in axes):
        raise ValueError(f"axes must be two different indices in 0..5, got {axes!r}")
    centre = np.asarray(centre, dtype=float)
    corners = []
    for angle in np.linspace(0.0, 2 * np.pi, SLICE_RAYS, endpoint=False):
        direction = np.zeros(6)
        direction[axes[0]], direction[axes[1]] = np.cos(angle), np.sin(angle)
        corners.append(solver.ray_extent(centre, direction).outer * direction[list(axes)])
    corners = np.array(corners) + centre[list(axes)]
    low, high = corners.min(axis=0), corners.max(axis=0)
    pad = SLICE_MARGIN * (high - low)
    first = np.linspace(low[0] - pad[0], high[0] + pad[0], points)
    second = np.linspace(low[1] - pad[1], high[1] + pad[1], points)
    grid_second, grid_first = np.meshgrid(second, first, indexing="ij")
    wrenches = np.tile(centre, (points * points, 1))
    wrenches[:, axes[0]] = grid_first.reshape(-1)
    wrenches[:, axes[1]] = grid_second.reshape(-1)
    verdicts = np.array([r.verdict.value for r in solver.check_many(wrenches)]).reshape(points, points)
    return WrenchSlice(name=name, centre=centre, axes=tuple(axes), first=first, second=second,
                       wrenches=wrenches, verdicts=verdicts)


# ---------------------------------------------------------------------------------------------------
def codegen_orders(n: int, seed: int) -> dict[str, np.ndarray]:
    """Timing orders of the codegen benchmarks: ``box``, independent draws hover +- BOX_HALF_WIDTH (Fz
    -4.24..27.76 N, about 74 % unattainable), and ``walk``, a random walk from hover (steps of 1 % of the
    half-widths), as a controller's consecutive demands."""
    rng = np.random.default_rng(seed)
    hover = hover_wrench(FlexbeeParams())
    box = hover + rng.uniform(-1, 1, (n, 6)) * BOX_HALF_WIDTH
    walk = hover + np.cumsum(rng.normal(0, 0.01, (n, 6)) * BOX_HALF_WIDTH, axis=0)
    return {"box": box, "walk": walk}


def allocation_timing_orders(params: FlexbeeParams, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Timing orders of the allocation timing benchmark: ``walk``, an Ornstein-Uhlenbeck process around
    hover (correlated from call to call, spread 2.5, 2.5, 3 N, 0.12 N m, so that it keeps touching the
    limits: pinv leaves the QP polytope on about a quarter of it), and ``box``, independent demands
    hover + (0, 0, 4 N, 0, 0, 0) +- BOX_HALF_WIDTH (many active constraints, about 60 % unattainable)."""
    rng = np.random.default_rng(seed)
    hover = hover_wrench(params)
    spread, reversion = np.array([2.5, 2.5, 3, 0.12, 0.12, 0.12]), 0.02
    walk = np.empty((n, 6))
    state = np.zeros(6)
    for k in range(n):
        state = (1 - reversion) * state + spread * np.sqrt(2 * reversion) * rng.normal(size=6)
        walk[k] = hover + state
    box = hover + np.array([0, 0, 4, 0, 0, 0]) + rng.uniform(-1, 1, (n, 6)) * BOX_HALF_WIDTH
    return {"walk": walk, "box": box}
