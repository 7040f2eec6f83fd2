"""The numbers of the generated C allocator, derived once in double precision from the Python problem.

The QP is exactly the Python ``qp`` allocator's :class:`~flexbee_opt.allocation.qp_problem.AllocationQP`::

    minimize 1/2 f' P f + q(w)' f   s.t.   G f <= h,   lower <= f <= upper,   q(w) = Q w

solved by DAQP's dual active-set core as the least-distance problem (LDP) DAQP itself forms in its
``setup`` (here done in NumPy, so the C needs no heap and no factorisation):

- P = R' R (R upper triangular), Rinv = R^-1;
- the constraints, all one-sided: C = [G; -E_z] f <= b = [h; -T_min], the polytope rows of the four
  nozzles and the four thrust floors f_z >= T_min. The Python problem's other bounds (|f_x|, |f_y| <=
  T_max sin(alpha_max), f_z <= T_max) are implied by G f <= h (the polytope lies inside the true
  limits), so leaving them out changes neither the feasible set nor the optimum, and saves their rows
  (``ms = 0``: all rows general, DAQP's simple-bound path is not needed);
- M = diag(scaling) C Rinv with unit rows (the only large table: m x 12 doubles);
- per call v = Rinv' q(w) = V w (V = Rinv' Q, 12 x 6) and the upper bounds
  d = scaling * b + M v = scaling * (b + C Rinv v), formed in the C from the sector form below (one
  right-hand side a group; h repeats per nozzle) and -T_min, instead of a stored m-vector or a
  precomputed m x 6 map M V; there are no lower bounds (DAQP reads a constant -DAQP_INF vector);
- the LDP solution u gives f = Rinv (u - v).

G is block diagonal with four identical k x 3 blocks, but M = diag(s) C Rinv is dense (Rinv couples the
nozzles) and DAQP's core reads the rows of its working set from M, so M is stored whole; the presolve
and the limits use the one k x 3 block.

The search for the most violated row (DAQP's constraint scan, replaced by templates/structured_m.h)
uses the sector form of that block, :class:`SectorForm`: groups (the cone, then one per cap band) of
``facets`` rows, row j of group g being radial_g (cos mu_j, sin mu_j, 0) + (0, 0, vertical_g) with
right-hand side rhs_g. :meth:`SectorForm.of` derives it from the rows and refuses rows of any other form.

Also here: the paper's pseudo-inverse (the presolve of the Python allocator and the C baseline),
the per-nozzle polytope rows (the presolve's feasibility test), the rope map of the soft mixer and
the scalars of the limits and of the safe command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .. import svpn
from ..allocation.base import ATTAINED_TOLERANCE
from ..allocation.mixer import NO_THRUST, STRAIGHT_TOLERANCE
from ..allocation.qp import LEVEL_PRIORITIES, PRIORITIES, demand_cap
from ..allocation.limits import RateLimits
from ..allocation.qp_hierarchy import PriorityHierarchy
from ..allocation.qp_problem import (
    MAX_TURN,
    DEFAULT_CAP_RINGS,
    DEFAULT_FACETS,
    DEFAULT_REGULARISATION,
    DEFAULT_WEIGHTS,
    N_FORCES,
    N_NOZZLES,
    AllocationQP,
)
from ..params import FlexbeeParams

#: DAQP's infinite bound (DAQP_INF in its constants.h).
DAQP_INF = 1e30
#: DAQP's primal feasibility tolerance [N, the polytope rows are unit normals] in the C. At the polytope's
#: degenerate vertices (four facets meet at each, sixteen at the apex) round-off amplified by cond(P) ~ 4e8
#: shows as violations of ~1e-9 that send DAQP round the facets: 1e-9 took 107 iterations for a straight-up
#: demand beyond the thrust limit and 56 on the walk's worst demand, 1e-8 takes 59 and 16 (box unchanged;
#: docs/codegen.md). Answers move by far less than the 1e-6 N the C is checked to.
PRIMAL_TOLERANCE = 1e-8
#: primal_tol of the single-precision core [N] (priorities="levels" with float32): the round-off of a unit
#: row times forces of ~20 N is ~1e-6 in float.
SINGLE_PRIMAL_TOLERANCE = 1e-5
#: Default worst-case number of DAQP iterations (each adds or drops one constraint); see docs/codegen.md.
DEFAULT_ITERATION_LIMIT = 400
#: The previous command is reused by the safe command when it breaks no limit by more than this [N]
#: (double: as the Python allocators' fallback; float32: the round-off of |f| in single precision).
PREVIOUS_TOLERANCE = {False: 1e-9, True: 1e-5}
#: A nozzle is straight for the mixer when |f_xy| <= this * |f| (float32: single-precision round-off).
STRAIGHT_TOLERANCE_BY_PRECISION = {False: STRAIGHT_TOLERANCE, True: 1e-6}


def single_precision_core(float32: bool, priorities: str) -> bool:
    """Whether the solver core is built in single precision (DAQP_SINGLE_PRECISION, tables in float): for
    the float32 build of the exact levels only; the weighted QP (cond P ~4e8) and the hierarchy's soft rows
    at rho 1e-4 keep the double core (docs/codegen.md, float32)."""
    return float32 and priorities == "levels"


@dataclass(frozen=True)
class SolverSettings:
    """DAQP settings written into the generated workspace.

    The solver core is double (see flexbee_alloc.c) except for ``priorities="levels"`` with float32:
    DAQP's defaults except primal_tol (PRIMAL_TOLERANCE, default 1e-6), so the result is the optimum
    to well below the 1e-6 the C is checked to (against ``qp`` on the ``daqp`` back-end at primal_tol
    1e-9). The single-precision core (``single_precision_core``) takes tolerances at float's round-off
    of unit rows times forces of ~20 N (~1e-6): primal_tol SINGLE_PRIMAL_TOLERANCE, pivots and
    singularity at 1e-5..1e-4.
    """

    primal_tol: float
    dual_tol: float
    zero_tol: float
    pivot_tol: float
    progress_tol: float
    cycle_tol: int
    iter_limit: int
    sing_tol: float
    refactor_tol: float

    @classmethod
    def for_precision(cls, float32: bool, iter_limit: int = DEFAULT_ITERATION_LIMIT,
                      single_precision_core: bool = False) -> SolverSettings:
        if isinstance(iter_limit, bool) or not isinstance(iter_limit, int) or iter_limit < 2:
            raise ValueError(f"iter_limit must be an integer >= 2, got {iter_limit!r}")
        if single_precision_core:  # DAQP_SINGLE_PRECISION on the exact levels' LDPs (unit rows, identity Hessian)
            return cls(primal_tol=SINGLE_PRIMAL_TOLERANCE, dual_tol=1e-6, zero_tol=1e-6, pivot_tol=1e-4,
                       progress_tol=1e-6, cycle_tol=10, iter_limit=iter_limit, sing_tol=1e-5, refactor_tol=1e-4)
        return cls(primal_tol=PRIMAL_TOLERANCE, dual_tol=1e-12, zero_tol=1e-11, pivot_tol=1e-8, progress_tol=1e-14,
                   cycle_tol=10, iter_limit=iter_limit, sing_tol=3.7e-11, refactor_tol=1e-9)


#: Relative tolerance of the sector-form check (the rows are built from cos/sin of the same azimuths).
SECTOR_FORM_TOLERANCE = 1e-12


@dataclass(frozen=True)
class SectorForm:
    """One nozzle's polytope rows as groups of rotated copies (see the module docstring).

    ``directions`` (facets x 2): unit horizontal direction of each facet, facet j in quadrant
    floor(j / (facets / 4)); ``radial``, ``vertical``, ``rhs`` (groups): the row of group g at facet j is
    radial[g] * directions[j] . f_xy + vertical[g] * f_z <= rhs[g], radial[g] > 0. Then the row of a
    group that f violates most is the one at the facet of largest directions[j] . f_xy, the same for
    every group, and that facet lies in f_xy's quadrant: what the generated constraint search uses.
    """

    directions: np.ndarray
    radial: np.ndarray
    vertical: np.ndarray
    rhs: np.ndarray

    @classmethod
    def of(cls, rows: np.ndarray, rhs: np.ndarray, facets: int) -> SectorForm:
        rows = np.asarray(rows, dtype=float)
        rhs = np.asarray(rhs, dtype=float)
        if facets % 4 or rows.shape[0] % facets or rows.shape[1] != 3 or rhs.shape != (rows.shape[0],):
            raise ValueError(f"polytope rows {rows.shape} are not groups of {facets} facets (a multiple of 4)")
        groups = rows.shape[0] // facets
        by_group = rows.reshape(groups, facets, 3)
        radial = np.linalg.norm(by_group[:, 0, :2], axis=1)
        directions = by_group[0, :, :2] / np.linalg.norm(by_group[0, :, :2], axis=1)[:, None]
        rebuilt = np.concatenate([radial[:, None, None] * directions[None, :, :],
                                  np.broadcast_to(by_group[:, :1, 2:], (groups, facets, 1))], axis=2)
        scale = max(1.0, float(np.abs(rows).max()), float(np.abs(rhs).max()))
        azimuths = np.mod(np.arctan2(directions[:, 1], directions[:, 0]), 2 * np.pi)
        quadrants = np.floor(azimuths / (np.pi / 2)).astype(int)
        rhs_by_group = rhs.reshape(groups, facets)
        if (np.abs(rebuilt - by_group).max() > SECTOR_FORM_TOLERANCE * scale
                or np.abs(rhs_by_group - rhs_by_group[:, :1]).max() > SECTOR_FORM_TOLERANCE * scale
                or np.any(radial <= 0)
                or not np.array_equal(quadrants, np.arange(facets) // (facets // 4))):
            raise ValueError("the polytope rows are not in the sector form the generated constraint search "
                             "assumes (rotated copies per group, positive radial part, facets ordered by quadrant)")
        return cls(directions=directions, radial=radial, vertical=by_group[:, 0, 2].copy(),
                   rhs=rhs_by_group[:, 0].copy())

    @property
    def groups(self) -> int:
        return len(self.radial)

    def most_violated(self, nozzle_forces) -> tuple[int, float]:
        """(row index within the nozzle's block, raw violation) of the row the search picks for one nozzle."""
        fx, fy, fz = np.asarray(nozzle_forces, dtype=float)
        facet = int(np.argmax(self.directions @ np.array([fx, fy])))
        projection = float(self.directions[facet] @ np.array([fx, fy]))
        raw = self.radial * projection + self.vertical * fz - self.rhs
        group = int(np.argmax(raw))
        return group * len(self.directions) + facet, float(raw[group])


@dataclass(frozen=True)
class AllocatorTables:
    """Everything numeric the generated C needs; arrays row-major, forces nozzle-major."""

    float32: bool
    problem: AllocationQP
    settings: SolverSettings
    hierarchy: PriorityHierarchy | None  # priorities "hierarchy" / "levels": the level LDPs (qp_hierarchy.py), else None
    rate_limits: RateLimits | None  # dt given: the rate box of AllocationQP.rate_box, else None
    rate_turn: float  # its largest direction change a period [rad] (AllocationQP.rate_box)
    # LDP of DAQP (m = rows of G + 4 thrust floors, all upper bounds)
    M: np.ndarray  # (m, 12) unit rows
    scaling: np.ndarray  # (m,)
    ldp_rhs: np.ndarray  # (k + 1,) one nozzle's h, then -T_min: b = [tile(h, 4); -T_min x 4] (C: FB_FLOOR_RHS)
    Rinv_packed: np.ndarray  # (78,) rows of the upper-triangular Rinv, DAQP's packing
    Rinv: np.ndarray  # (12, 12)
    V: np.ndarray  # (12, 6)
    # presolve and limits
    pseudo_inverse: np.ndarray  # (12, 6)
    A: np.ndarray  # (6, 12)
    nozzle_rows: np.ndarray  # (k, 3) one nozzle's polytope rows (the same for all nozzles)
    nozzle_rhs: np.ndarray  # (k,)
    sector: SectorForm  # the same rows as rotated groups (the generated constraint search)
    lower: np.ndarray  # (12,)
    upper: np.ndarray  # (12,)
    # mixer
    rope_blocks: np.ndarray  # (4, 3, 2) d ropes / d tilt per nozzle
    nozzle_length: float
    reel_radius: float
    sqrt_thrust_coefficient: float
    # limits and safe command
    alpha_max: float
    tan_alpha_max: float
    thrust_min: float
    thrust_max: float
    hover_thrust_per_nozzle: float
    straight_tolerance: float
    attained_tolerance: float
    previous_tolerance: float
    no_thrust: float  # [N] a nozzle below this thrust has no direction (mixer.NO_THRUST x T_max)
    servo_travel: float  # [rad] servo angles are clipped to +- this (mixer.py)
    demand_cap: np.ndarray  # (6,) the demand is clipped to +- this before solving (qp.demand_cap)

    @property
    def n_constraints(self) -> int:
        return self.M.shape[0]

    @property
    def single_precision_core(self) -> bool:
        """The solver core is single precision (the float32 build of priorities="levels")."""
        return self.float32 and self.hierarchy is not None and self.hierarchy.exact

    @classmethod
    def from_params(cls, params: FlexbeeParams | None = None, *, float32: bool = False, weights=DEFAULT_WEIGHTS,
                    regularisation: float = DEFAULT_REGULARISATION, facets: int = DEFAULT_FACETS,
                    cap_rings: int = DEFAULT_CAP_RINGS, iter_limit: int = DEFAULT_ITERATION_LIMIT,
                    priorities: str = "weighted", dt: float | None = None) -> AllocatorTables:
        params = params if params is not None else FlexbeeParams()
        if not isinstance(float32, bool):
            raise ValueError(f"float32 must be True or False, got {float32!r}")
        if priorities not in PRIORITIES:
            raise ValueError(f"priorities must be one of {PRIORITIES}, got {priorities!r}")
        problem = AllocationQP.from_params(params, weights=weights, regularisation=regularisation, facets=facets,
                                           cap_rings=cap_rings)
        hierarchy = (PriorityHierarchy.of(problem, params.thrust_min, exact=LEVEL_PRIORITIES[priorities])
                     if priorities in LEVEL_PRIORITIES else None)
        if dt is not None and hierarchy is not None:
            raise ValueError(f"rate limits (dt) are not available with priorities={priorities!r} yet")
        rate = None if dt is None else RateLimits.from_params(params, dt)
        settings = SolverSettings.for_precision(float32, iter_limit,
                                                single_precision_core=single_precision_core(float32, priorities))
        floors = np.zeros((N_NOZZLES, N_FORCES))
        floors[np.arange(N_NOZZLES), 3 * np.arange(N_NOZZLES) + 2] = -1.0  # -f_z <= -T_min
        if hierarchy is None:
            R = np.linalg.cholesky(problem.P).T  # P = R' R
            Rinv = np.triu(np.linalg.solve(R, np.eye(N_FORCES)))
            # with dt: twelve rows e_k after the hard rows, two-sided, bounded per call by the rate box
            C = np.vstack([problem.G, floors] + ([np.eye(N_FORCES)] if rate is not None else []))
            V = Rinv.T @ problem.linear_cost_map
        else:  # identity Hessian (LDP = the problem itself), q = 0; the wrench rows are the levels' soft rows
            Rinv = np.eye(N_FORCES)
            C = np.vstack([hierarchy.hard_rows, hierarchy.wrench_rows])
            V = np.zeros((N_FORCES, 6))
        M_raw = C @ Rinv
        scaling = 1.0 / np.linalg.norm(M_raw, axis=1)
        M = scaling[:, None] * M_raw
        rows_per_nozzle = problem.rows_per_nozzle
        nozzle_rows = problem.G[:rows_per_nozzle, 0:3]
        tilt = ca.SX.sym("tilt", 2)
        rope_blocks = np.array([np.array(ca.DM(ca.evalf(ca.jacobian(
            svpn.ropes_from_tilt(tilt, 0.0, gamma, params.rope_radius), tilt)))) for gamma in params.mount_offsets])
        A = problem.A
        return cls(
            float32=float32, problem=problem, settings=settings, M=M, scaling=scaling, hierarchy=hierarchy,
            rate_limits=rate, rate_turn=(0.0 if rate is None else min(
                rate.tilt_step * math.sin(params.alpha_max) / params.alpha_max, MAX_TURN)),
            ldp_rhs=np.append(problem.h[:rows_per_nozzle], -params.thrust_min),
            Rinv_packed=np.concatenate([Rinv[i, i:] for i in range(N_FORCES)]), Rinv=Rinv, V=V,
            pseudo_inverse=A.T @ np.linalg.inv(A @ A.T), A=A, nozzle_rows=nozzle_rows,
            nozzle_rhs=problem.h[:rows_per_nozzle],
            sector=SectorForm.of(nozzle_rows, problem.h[:rows_per_nozzle], problem.facets), lower=problem.lower, upper=problem.upper,
            rope_blocks=rope_blocks, nozzle_length=params.nozzle_length, reel_radius=params.reel_radius,
            sqrt_thrust_coefficient=math.sqrt(params.thrust_coefficient), alpha_max=params.alpha_max,
            tan_alpha_max=math.tan(params.alpha_max), thrust_min=params.thrust_min, thrust_max=params.thrust_max,
            hover_thrust_per_nozzle=params.mass * params.gravity / N_NOZZLES,
            straight_tolerance=STRAIGHT_TOLERANCE_BY_PRECISION[float32], attained_tolerance=ATTAINED_TOLERANCE,
            previous_tolerance=PREVIOUS_TOLERANCE[float32], demand_cap=demand_cap(params),
            no_thrust=NO_THRUST * params.thrust_max, servo_travel=params.servo_travel,
        )

    @property
    def ldp_upper(self) -> np.ndarray:
        """b of C f <= b (m,), unscaled: what the C forms from the sector form's rhs and FB_FLOOR_RHS."""
        k = self.nozzle_rows.shape[0]
        return np.concatenate([np.tile(self.ldp_rhs[:k], N_NOZZLES), np.full(N_NOZZLES, self.ldp_rhs[k])])

    def solve_reference(self, wrench) -> np.ndarray:
        """f = Rinv (u - v) at the unconstrained LDP point u = 0 is A+ w: a self-check of the tables."""
        v = self.V @ np.asarray(wrench, dtype=float)
        return self.Rinv @ (-v)
