"""Strict priorities as a hierarchy: moments, then Fz, then Fx/Fy, then the smallest forces.

The weighted QP (qp_problem.py) ranks the wrench errors by weights, and its Hessian's condition
number (~4e8) is beyond single precision. Here the priorities are levels instead (lexicographic
least squares, as QCAT's sequential least squares and DAQP's hierarchical QPs), each an LDP with
the identity Hessian, i.e. perfectly conditioned::

    level k:  minimize  1/2 |f|^2 + 1/(2 rho) |s_k|^2
              subject to  G f <= h, f_z >= T_min              (the QP's polytope, hard)
                          |a_j f - c_j| <= SLAB  for the rows j of earlier levels (c_j: what they achieved)
                          a_k f - s_k = w_k / |a_k|           (this level's wrench rows, soft)

with the wrench rows a = A / |A| (unit rows: Mx, My, Mz; Fz; Fx, Fy). A level meets its rows if it
can (s_k = 0 up to rho |lambda|); otherwise it misses them by the least squares it must, and the
levels below cannot trade it back. When the demand is attainable the answer is min |f|^2 subject to
A f = w in the polytope: the weighted ``qp``'s answer (its regulariser |N f|^2 is |f|^2 - |A+ w|^2 on
A f = w) up to its rho / weight trade-off; when it is not, the levels decide instead of the weights
(docs/codegen.md, "Strict priorities", says where the two differ).

``SOFT_RHO`` is the soft penalty's reciprocal weight in the normalised rows: large enough that a
single-precision factorisation resolves the soft pivot (rho against round-off of 1e-7 on unit rows),
small enough that a level that can be met is met to ~rho |lambda| (well below the 1e-3 relative
tolerance of ``ok``). ``SLAB``: how far an earlier level's rows may move from what it achieved
(hard equalities at a degenerate vertex made the next level's LDP infeasible in round-off).
The generated C (``flexbee codegen allocator --priorities hierarchy``) runs the same levels.

``exact=True`` (``priorities="levels"``, what the single-precision C core solves): each level's rows are
first hard equalities (met exactly: an LDP with unit rows and the identity Hessian); only when that LDP
is infeasible (the level cannot be met given the earlier ones) are they soft, with the larger
``EXACT_SOFT_RHO`` (``level_rho``, ``near_miss_rho``), and held within ``EXACT_SLAB`` for the levels
below (a met level within ``MET_SLAB``); re-solved with a smaller rho while the miss shrinks, and on the
last level with a smaller gain still where it is within reach of an ``ok`` (``within_reach``). A demand that every level
meets is then answered by min |f|^2 subject to A f = w in the polytope exactly (the weighted ``qp``'s
answer up to its rho / weight trade-off), with no soft pivot of 1e-4 in the factorisation: measured,
a float DAQP solves these hard LDPs and soft rows at rho >= 1e-3 to the 5 mN of its double twin,
while soft rows at 1e-4 (the multipliers ~ residual / rho reach 1e4) miss it on 16-30 % of the demands
(docs/codegen.md, "Exact levels").
"""

from __future__ import annotations

from dataclasses import dataclass

import daqp
import numpy as np

from .base import ATTAINED_TOLERANCE
from .qp_backends import DAQP_INF, QPSolution
from .qp_problem import N_FORCES, N_NOZZLES, AllocationQP

#: Wrench rows [Fx, Fy, Fz, Mx, My, Mz] of each level, highest priority first.
PRIORITY_LEVELS = ((3, 4, 5), (2,), (0, 1))
SOFT_RHO = 1e-4
SLAB = 1e-5
#: rho of a level that cannot be met (``exact=True``): large enough that its multipliers (~ residual / rho)
#: stay within single precision's reach, at the price of least squares kept only to ~rho |lambda| of their
#: optimum (a level that can be met is met exactly, by hard rows; one missed by little is re-solved with a
#: smaller rho: near_miss_rho). Float core against its double twin, 900 box demands, soft slab 1e-3:
#: forces within max(1e-3 rel, 5 mN) on 91-94 % at 1e-2, 97-99 % at 3e-2, 99-99.7 % at 1e-1; with
#: EXACT_SLAB all (docs/codegen.md). An unattainable Fz falls short of the strict hierarchy's by 0.004 N
#: on average.
EXACT_SOFT_RHO = 1e-1
#: The slab of a level that was met (exact levels): narrow, since the levels below would use it all to
#: shorten |f| (a 1e-3 slab lost 7 % of the attainable demands to the benchmark's moment tolerance).
MET_SLAB = 1e-5
#: rho = NEAR_MISS_GAIN x the last soft solve's miss for the next one (PriorityHierarchy.near_miss_rho).
#: 0.005 with 8 passes met one more attainable demand of 527 (0.9905) at +19 % instructions in the float
#: C and its forces off the twin's tolerance on 0.3-0.4 % of the box (docs/codegen.md): hence that gain
#: only within reach (NEAR_MISS_REACH).
NEAR_MISS_GAIN = 0.02
#: At most this many such solves after the first, each while rho shrinks below NEAR_MISS_STEP x the last
#: (the miss shrinks by about NEAR_MISS_GAIN |lambda| a solve).
NEAR_MISS_PASSES = 4
NEAR_MISS_STEP = 0.5
#: The last level, if its miss after those passes is within NEAR_MISS_REACH x ATTAINED_TOLERANCE x
#: max(|w|, 1) of being met (the relative wrench error of an ``ok``; |w| the demand solved for), gets up
#: to NEAR_MISS_FINE_PASSES more at the smaller gain NEAR_MISS_FINE_GAIN (the fine passes; multipliers
#: ~|miss| / rho up to 1 / NEAR_MISS_FINE_GAIN, where the miss is small): such a demand is met to its
#: least squares, where the soft level's rho |lambda| alone kept it off. Measured (docs/codegen.md,
#: coverage): the allocation benchmark's attainable box demand 138 (Fx/Fy 84 mN off, 3.3 tolerances) is met
#: (19.6 mN), coverage 0.989 -> 0.9905 (the weighted qp's); reach 4 the same; on every level instead of
#: the last one no demand more, and the float C's max +5 %. 0: none.
NEAR_MISS_REACH = 5.0
NEAR_MISS_FINE_GAIN = 0.005
NEAR_MISS_FINE_PASSES = 4
#: The slab of a level that could not be met (exact levels): wider than SLAB, so that a float
#: factorisation does not meet a held level's two sides and a vertex's facets in one degenerate working
#: set. Float core against its double twin, 300 box demands: 23 fallbacks at 1e-5, 18 at 1e-4, 2 at 1e-3
#: (soft rho 1e-2); with rho 0.1, forces within max(1e-3 rel, 5 mN) on 98.0 % at 1e-3, 100 % at 3e-3 and
#: 1e-2 (and 99.8 / 100 % of 600 others). It lets such a held Fz move by 0.02 N, a moment by 2e-3 N m.
EXACT_SLAB = 1e-2
#: DAQP's exit flag of an infeasible LDP.
DAQP_INFEASIBLE = -1
#: DAQP's soft-constraint flag (sense bit 3).
DAQP_SOFT = 8


@dataclass(frozen=True)
class PriorityHierarchy:
    """The level LDPs of an :class:`AllocationQP` (module docstring), apart from any solver.

    ``hard_rows`` (k x 12) / ``hard_upper``: the polytope rows and the thrust floors -f_z <= -T_min;
    ``wrench_rows`` (6 x 12): the unit rows A_r / |A_r| in level order (``level_sizes``), and
    ``wrench_scale`` (6): 1 / |A_r|, so a row's target is ``wrench_scale * w[order]``.
    """

    hard_rows: np.ndarray
    hard_upper: np.ndarray
    wrench_rows: np.ndarray
    wrench_scale: np.ndarray
    order: tuple[int, ...]
    level_sizes: tuple[int, ...]
    soft_rho: float = SOFT_RHO
    slab: float = SLAB
    exact: bool = False  # levels met exactly when they can be (module docstring; priorities="levels")
    demand_scale: float = 1.0  # [N] exact levels: rho grows with a level's targets beyond this (level_rho)
    met_slab: float = SLAB  # the slab of a level that was met (exact levels: hard rows)

    @classmethod
    def of(cls, problem: AllocationQP, thrust_min: float, exact: bool = False) -> PriorityHierarchy:
        floors = np.zeros((N_NOZZLES, N_FORCES))
        floors[np.arange(N_NOZZLES), 3 * np.arange(N_NOZZLES) + 2] = -1.0
        order = tuple(r for level in PRIORITY_LEVELS for r in level)
        rows = problem.A[list(order)]
        norms = np.linalg.norm(rows, axis=1)
        return cls(hard_rows=np.vstack([problem.G, floors]),
                   hard_upper=np.concatenate([problem.h, np.full(N_NOZZLES, -thrust_min)]),
                   wrench_rows=rows / norms[:, None], wrench_scale=1.0 / norms, order=order,
                   level_sizes=tuple(len(level) for level in PRIORITY_LEVELS), exact=exact,
                   soft_rho=EXACT_SOFT_RHO if exact else SOFT_RHO, slab=EXACT_SLAB if exact else SLAB,
                   met_slab=MET_SLAB if exact else SLAB, demand_scale=N_NOZZLES * problem.thrust_max)

    def level_rho(self, level_targets) -> float:
        """rho of the first soft solve of a level: soft_rho, times |targets| / demand_scale (4 T_max) when
        the level's targets are beyond what four nozzles give (exact levels): a demand of 100 x anything
        attainable (qp.demand_cap) would otherwise have multipliers ~|miss| / rho of 1e4, beyond single
        precision (the float core fell back on both such demands of the checks). The box's demands are
        all below it."""
        if not self.exact:
            return self.soft_rho
        return float(self.soft_rho * max(1.0, float(np.linalg.norm(level_targets)) / self.demand_scale))

    def within_reach(self, miss, start: int, end: int, wrench_norm: float) -> bool:
        """Whether a level's miss (its rows' residuals, rows start..end of the level order) is within
        NEAR_MISS_REACH of the tolerance of an ``ok`` (exact levels): its error in the wrench's own units
        (residual / wrench_scale) against NEAR_MISS_REACH x ATTAINED_TOLERANCE x max(|w|, 1)."""
        wrench_miss = np.asarray(miss, dtype=float) / self.wrench_scale[start:end]
        return bool(self.exact and np.linalg.norm(wrench_miss)
                    <= NEAR_MISS_REACH * ATTAINED_TOLERANCE * max(1.0, float(wrench_norm)))

    def near_miss_rho(self, miss, rho_first: float | None = None, gain: float = NEAR_MISS_GAIN) -> float:
        """rho of the next soft solve of a level that cannot be met (exact levels), from the last one's
        miss (its rows' residuals): NEAR_MISS_GAIN |miss|, within [SOFT_RHO, soft_rho]. A demand just
        outside the polytope is then met to its least squares (as the weighted qp and the hierarchy meet
        it), while the multipliers, about |miss| / rho <= 1 / NEAR_MISS_GAIN, stay within single
        precision's reach. Continuous in the miss, so the float C's slightly different miss gives a
        slightly different rho, not another branch."""
        top = self.soft_rho if rho_first is None else rho_first
        return float(min(top, max(SOFT_RHO, gain * float(np.linalg.norm(miss)))))

    def targets(self, wrench) -> np.ndarray:
        """The wrench rows' right-hand sides (6) for the demand, in level order."""
        return self.wrench_scale * np.asarray(wrench, dtype=float)[list(self.order)]

    def solve(self, wrench, primal_tol: float = 1e-9) -> QPSolution:
        """The levels one after the other with DAQP (double), each from scratch."""
        targets = self.targets(wrench)
        wrench_norm = float(np.linalg.norm(np.asarray(wrench, dtype=float)))
        n_hard = len(self.hard_upper)
        rows = np.vstack([self.hard_rows, self.wrench_rows])
        upper = np.concatenate([self.hard_upper, targets])
        lower = np.concatenate([np.full(n_hard, -DAQP_INF), targets])
        sense = np.zeros(len(upper), dtype=np.int32)
        identity, zeros = np.eye(N_FORCES), np.zeros(N_FORCES)
        x, iterations, end = zeros, 0, n_hard
        for level, size in enumerate(self.level_sizes):
            start, end = end, end + size
            exitflag = DAQP_INFEASIBLE
            if self.exact:  # met exactly if it can be: hard equality rows
                x, _, exitflag, info = daqp.solve(identity, zeros, rows[:end], upper[:end], lower[:end], sense[:end],
                                                  primal_tol=primal_tol)
                iterations += int(info["iterations"])
            if exitflag not in (1, 2):  # it cannot be met (or exact=False): soft rows
                sense[start:end] = DAQP_SOFT
                rho = first = self.level_rho(upper[start:end])
                passes, gain, fine = (NEAR_MISS_PASSES if self.exact else 0), NEAR_MISS_GAIN, False
                while True:
                    x, _, exitflag, info = daqp.solve(identity, zeros, rows[:end], upper[:end], lower[:end],
                                                      sense[:end], rho_soft=rho, primal_tol=primal_tol)
                    iterations += int(info["iterations"])
                    if exitflag not in (1, 2) or not self.exact:
                        break
                    # a level missed by little: again with rho shrunk with that miss (near_miss_rho)
                    miss = rows[start:end] @ np.asarray(x, dtype=float) - upper[start:end]
                    shrunk = self.near_miss_rho(miss, first, gain)
                    if passes == 0 or shrunk >= NEAR_MISS_STEP * rho:
                        # within reach of being met: a few more at the smaller gain (within_reach)
                        if fine or level < len(self.level_sizes) - 1 or not self.within_reach(
                                miss, start - n_hard, end - n_hard, wrench_norm):
                            break
                        passes, gain, fine = NEAR_MISS_FINE_PASSES, NEAR_MISS_FINE_GAIN, True
                        shrunk = self.near_miss_rho(miss, first, gain)
                        if shrunk >= NEAR_MISS_STEP * rho:
                            break
                    passes -= 1
                    rho = shrunk
            x = np.asarray(x, dtype=float)
            if exitflag not in (1, 2) or not np.isfinite(x).all():
                return QPSolution(x=x, solved=False, iterations=iterations,
                                  message=f"daqp (priority level {level + 1}): exit flag {exitflag}")
            achieved = rows[start:end] @ x  # this level is held where it got to, within the slab
            slab = self.slab if sense[start] & DAQP_SOFT else self.met_slab
            upper[start:end], lower[start:end] = achieved + slab, achieved - slab
            sense[start:end] = 0
        return QPSolution(x=x, solved=True, iterations=iterations)
