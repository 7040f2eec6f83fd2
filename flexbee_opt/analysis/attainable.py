"""Which wrench demands can the four nozzles meet at all? Decided by an exact SOCP (Clarabel).

The model is the paper's: w = A f with the constant A of :func:`~flexbee_opt.effectiveness.effectiveness_matrix_paper`.
Per nozzle the limits are the exact tilt cone ||f_xy|| <= tan(alpha_max) f_z and the thrust cap
||f|| <= T_max, both second-order cones, so no polyhedral approximation enters the verdict.

The lower thrust bound ||f|| >= T_min is not convex. It is bracketed by two convex sets:

- inner: f_z >= T_min. Sufficient, since ||f|| >= f_z; a demand met here is attainable.
- outer: f_z >= T_min cos(alpha_max). Necessary, since inside the cone f_z = ||f|| cos(alpha) >=
  T_min cos(alpha_max); a demand not met here is unattainable.

A demand met by the outer set but not by the inner one is ``ambiguous``; one where Clarabel fails is
``undecided`` (with its status). The benchmark leaves both out and reports how many there were. For each set the SOCP minimises the residual ||A f - w||_2,
so the verdict comes with a distance to the set (in the mixed N, N m units of the wrench). The verdict
itself does not mix units: a set meets a demand when its closest forces meet force and moment each
within :func:`~flexbee_opt.analysis.wrench_tolerance.wrench_met`'s tolerance scaled by
``tolerance / 1e-3`` (default 1e-6 relative, floors 1 uN and 0.1 uN m: three orders tighter than the
benchmarks' "met"); a set misses it when even the residual's 2-norm exceeds the largest error that
tolerance allows, sqrt(force bound^2 + moment bound^2).

Two problems share the limits (:class:`AttainabilityProblem` describes them, :class:`AttainabilitySolver`
solves them): the residual problem above, and the ray problem "largest lambda with
centre + lambda direction attainable", an SOCP too (linear objective), used to put demands at a known
fraction of the boundary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import clarabel
import numpy as np
from scipy import sparse

from ..allocation.limits import NozzleLimits, limit_violation
from ..effectiveness import effectiveness_matrix_paper
from .wrench_tolerance import DEFAULT_WRENCH_TOLERANCE, wrench_met
from ..params import FlexbeeParams

N_NOZZLES = 4

#: Relative part of the verdict's per-part tolerance (module docstring), three orders tighter than the
#: benchmarks' 1e-3 (DEFAULT_WRENCH_TOLERANCE scaled by RESIDUAL_TOLERANCE / 1e-3).
RESIDUAL_TOLERANCE = 1e-6
#: The inner set's forces behind an ``attainable`` verdict keep every limit to this [N] (else ``undecided``).
WITNESS_TOLERANCE = 1e-7


class Verdict(str, Enum):
    ATTAINABLE = "attainable"  #: met with f_z >= T_min (hence ||f|| >= T_min): some allocation meets it
    UNATTAINABLE = "unattainable"  #: not met even with f_z >= T_min cos(alpha_max): no allocation meets it
    AMBIGUOUS = "ambiguous"  #: between the two: T_min decides, the convex brackets do not
    UNDECIDED = "undecided"  #: Clarabel did not solve a bracket (see ``AttainabilityResult.message``)

    def __str__(self) -> str:
        return self.value


class ThrustFloor(str, Enum):
    """Which convex stand-in for ||f|| >= T_min a problem uses (module docstring)."""

    INNER = "inner"
    OUTER = "outer"


@dataclass(frozen=True)
class AttainabilityProblem:
    """The paper-model map and the per-nozzle limits; nothing solver-specific."""

    matrix: np.ndarray  # A (6x12), nozzle-major forces
    limits: NozzleLimits

    @classmethod
    def from_params(cls, params: FlexbeeParams | None = None) -> AttainabilityProblem:
        params = params if params is not None else FlexbeeParams()
        return cls(matrix=effectiveness_matrix_paper(params), limits=NozzleLimits.from_params(params))

    def floor(self, which: ThrustFloor) -> float:
        """Lower bound on each f_z [N] of the inner or outer set."""
        if which is ThrustFloor.INNER:
            return self.limits.thrust_min
        return self.limits.thrust_min * math.cos(self.limits.alpha_max)


@dataclass(frozen=True)
class SetDistance:
    """One residual SOCP: the closest wrench the set reaches and the forces that reach it."""

    residual: float  # min ||A f - w||_2 over the set
    forces: np.ndarray  # (4, 3) minimiser
    status: str  # Clarabel's status
    iterations: int


@dataclass(frozen=True)
class AttainabilityResult:
    """Verdict for one demand, with both brackets' residuals and the inner set's forces."""

    wrench: np.ndarray  # (6)
    verdict: Verdict
    inner: SetDistance | None  # None when Clarabel failed on it
    outer: SetDistance | None
    message: str = ""

    @property
    def forces(self) -> np.ndarray | None:
        """Forces (4x3) of the inner set closest to the demand (they meet it when attainable)."""
        return None if self.inner is None else self.inner.forces


@dataclass(frozen=True)
class RayExtent:
    """Largest lambda with centre + lambda direction met, for the inner and the outer set."""

    centre: np.ndarray
    direction: np.ndarray
    inner: float
    outer: float


class SolverFailed(RuntimeError):
    """Clarabel ended without an answer it vouches for; the message carries its status."""


class AttainabilitySolver:
    """Solves :class:`AttainabilityProblem`'s SOCPs with Clarabel.

    Decision vector x = [f (12), t] for both problems (t is the residual or lambda). Clarabel's form:
    minimise q^T x subject to G x + s = h, s in a product of cones.
    """

    _ACCEPTED = ("Solved", "AlmostSolved")

    def __init__(self, problem: AttainabilityProblem, tolerance: float = RESIDUAL_TOLERANCE):
        if not (math.isfinite(tolerance) and tolerance > 0):
            raise ValueError(f"tolerance must be positive and finite, got {tolerance!r}")
        self.problem = problem
        self.tolerance = tolerance
        self.wrench_tolerance = DEFAULT_WRENCH_TOLERANCE.scaled(tolerance / DEFAULT_WRENCH_TOLERANCE.force_relative)
        self.settings = clarabel.DefaultSettings()
        self.settings.verbose = False
        self._limit_rows = {floor: self._limit_block(floor) for floor in ThrustFloor}

    def _limit_block(self, floor: ThrustFloor):
        """Rows of G, h and the cones for the per-nozzle limits (columns for x = [f, t])."""
        lim = self.problem.limits
        rows, h, cones = [], [], []

        def add(block, rhs, cone):
            rows.append(block)
            h.append(rhs)
            cones.append(cone)

        for i in range(N_NOZZLES):
            fx, fy, fz = 3 * i, 3 * i + 1, 3 * i + 2
            # tilt cone: s = (tan(alpha_max) f_z, f_x, f_y) in SOC(3)
            block = np.zeros((3, 13))
            block[0, fz], block[1, fx], block[2, fy] = -lim.tan_alpha_max, -1.0, -1.0
            add(block, np.zeros(3), clarabel.SecondOrderConeT(3))
            # thrust cap: s = (T_max, f) in SOC(4)
            block = np.zeros((4, 13))
            block[1:, fx:fz + 1] = -np.eye(3)
            add(block, np.array([lim.thrust_max, 0.0, 0.0, 0.0]), clarabel.SecondOrderConeT(4))
        # thrust floor: s = f_z - floor >= 0 for the four nozzles
        block = np.zeros((N_NOZZLES, 13))
        block[np.arange(N_NOZZLES), 3 * np.arange(N_NOZZLES) + 2] = -1.0
        add(block, np.full(N_NOZZLES, -self.problem.floor(floor)), clarabel.NonnegativeConeT(N_NOZZLES))
        return np.vstack(rows), np.concatenate(h), cones

    def _solve(self, q, head_rows, head_h, head_cones, floor: ThrustFloor):
        limit_rows, limit_h, limit_cones = self._limit_rows[floor]
        G = sparse.csc_matrix(np.vstack([head_rows, limit_rows]))
        h = np.concatenate([head_h, limit_h])
        P = sparse.csc_matrix((13, 13))
        solver = clarabel.DefaultSolver(P, q, G, h, head_cones + limit_cones, self.settings)
        solution = solver.solve()
        status = str(solution.status)
        if status not in self._ACCEPTED:
            raise SolverFailed(f"Clarabel status {status} ({floor.value} set)")
        return np.asarray(solution.x), status, int(solution.iterations)

    def distance(self, wrench, floor: ThrustFloor) -> SetDistance:
        """min ||A f - w|| over the inner or outer set of forces."""
        w = _check_vector("wrench", wrench, 6)
        # residual cone: s = (t, A f - w) in SOC(7)
        head = np.zeros((7, 13))
        head[0, 12] = -1.0
        head[1:, :12] = -self.problem.matrix
        q = np.zeros(13)
        q[12] = 1.0
        x, status, iterations = self._solve(q, head, np.concatenate([[0.0], -w]), [clarabel.SecondOrderConeT(7)], floor)
        forces = x[:12]
        # The exact residual of the returned forces, not the solver's t (they agree to its tolerance).
        residual = float(np.linalg.norm(self.problem.matrix @ forces - w))
        return SetDistance(residual=residual, forces=forces.reshape(N_NOZZLES, 3), status=status, iterations=iterations)

    def check(self, wrench) -> AttainabilityResult:
        """Verdict for one demand (module docstring); both brackets are always solved.

        A bracket Clarabel does not solve makes the verdict ``undecided`` (never a guess), with its status.
        """
        w = _check_vector("wrench", wrench, 6)
        # the largest 2-norm of an error within the per-part tolerance: beyond it no forces of the set meet w
        largest_met_error = math.hypot(float(self.wrench_tolerance.force_bound(w)),
                                       float(self.wrench_tolerance.moment_bound(w)))
        distances, failures = {}, []
        for floor in ThrustFloor:
            try:
                distances[floor] = self.distance(w, floor)
            except SolverFailed as failure:
                distances[floor] = None
                failures.append(str(failure))
        inner, outer = distances[ThrustFloor.INNER], distances[ThrustFloor.OUTER]
        if failures:
            return AttainabilityResult(wrench=w, verdict=Verdict.UNDECIDED, inner=inner, outer=outer,
                                       message="; ".join(failures))
        if wrench_met(w, self.problem.matrix @ inner.forces.reshape(-1), self.wrench_tolerance):
            # Self-check of the witness: its forces must keep every true limit, the floor included.
            breach = max(limit_violation(inner.forces, self.problem.limits),
                         self.problem.limits.thrust_min - float(inner.forces[:, 2].min()))
            if breach > WITNESS_TOLERANCE:
                return AttainabilityResult(wrench=w, verdict=Verdict.UNDECIDED, inner=inner, outer=outer,
                                           message=f"inner forces break a limit by {breach:.3g} N ({inner.status})")
            verdict = Verdict.ATTAINABLE
        elif outer.residual > largest_met_error:
            verdict = Verdict.UNATTAINABLE
        else:
            verdict = Verdict.AMBIGUOUS
        return AttainabilityResult(wrench=w, verdict=verdict, inner=inner, outer=outer)

    def check_many(self, wrenches) -> list[AttainabilityResult]:
        wrenches = np.asarray(wrenches, dtype=float)
        if wrenches.ndim != 2 or wrenches.shape[1] != 6:
            raise ValueError(f"wrenches must have shape (n, 6), got {wrenches.shape}")
        return [self.check(w) for w in wrenches]

    def ray_extent(self, centre, direction) -> RayExtent:
        """Largest lambda with A f = centre + lambda direction, f in the inner and in the outer set.

        ``centre`` must be met by the inner set (e.g. hover), so both extents are >= 0; the inner
        set is convex and contains the centre, so every fraction of the inner extent is attainable,
        and every multiple > 1 of the outer extent is unattainable.
        """
        c = _check_vector("centre", centre, 6)
        d = _check_vector("direction", direction, 6)
        if not np.linalg.norm(d) > 0:
            raise ValueError("direction must be non-zero")
        # equality: A f - lambda d = c (zero cone)
        head = np.hstack([self.problem.matrix, -d[:, None]])
        q = np.zeros(13)
        q[12] = -1.0
        extents = {}
        for floor in ThrustFloor:
            x, _, _ = self._solve(q, head, c, [clarabel.ZeroConeT(6)], floor)
            extents[floor] = float(x[12])
        if extents[ThrustFloor.INNER] < 0:
            raise ValueError(f"centre {c.tolist()} is not attainable (inner extent {extents[ThrustFloor.INNER]:.3g})")
        return RayExtent(centre=c, direction=d, inner=extents[ThrustFloor.INNER], outer=extents[ThrustFloor.OUTER])


def hover_wrench(params: FlexbeeParams) -> np.ndarray:
    """[0, 0, m g, 0, 0, 0]: the demand of level hover."""
    return np.array([0.0, 0.0, params.mass * params.gravity, 0.0, 0.0, 0.0])


def _check_vector(name: str, value, size: int) -> np.ndarray:
    array = np.asarray(value, dtype=float).reshape(-1)
    if array.shape != (size,):
        raise ValueError(f"{name} must have {size} entries, got shape {np.shape(value)}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} has non-finite entries: {array.tolist()}")
    return array
