"""The constrained QP allocator: the paper's wrench map, the limits as an inner polytope, priorities.

The problem is :class:`~flexbee_opt.allocation.qp_problem.AllocationQP` (built once); the solver is
a back-end from :mod:`~flexbee_opt.allocation.qp_backends` (set up once, warm-started per call).
When no limit is active the answer is the paper's pseudo-inverse allocation itself; when the demand
is unattainable the wrench error goes where the weights put it (moments are kept first).

Options: ``backend`` (default ``"daqp"``; docs/allocation.md says why not OSQP), ``backend_settings`` (passed to the solver), ``weights``,
``regularisation``, ``facets``, ``cap_rings`` (see qp_problem), ``priorities`` (``"weighted"``, the default,
or ``"hierarchy"``: strict levels, see qp_hierarchy, or ``"levels"``: the same levels, each met exactly
when it can be, what the single-precision C solves), ``dt``: control period [s] for rate
limits relative to ``previous`` (``None``: off), ``presolve`` (default on): when the unconstrained
minimiser A+ w satisfies every constraint it is the QP's optimum, so it is returned without calling
the solver (``extras["backend"] == "presolve"``). Rate limits apply when ``previous`` lies inside the
QP's polytope (any earlier ``qp`` result does); otherwise that call runs without them and says so in
``message``.

Demands beyond DEMAND_CAP_FACTOR times anything attainable are clipped to that before solving.
The solver's answer is finally clipped into the true limits (pinv.clip_to_limits) if it breaks them
by more than round-off (ROUND_OFF): that moves it by at most the solver's feasibility tolerance
(the polytope is inside the true limits, touching them only at its vertices), and makes "never
breaks a limit" hold to round-off.
"""

from __future__ import annotations

import numpy as np

from ..params import FlexbeeParams
from .base import Allocator, Previous, Solution, register_allocator
from .limits import RateLimits, limit_violation
from .pinv import clip_to_limits
from .qp_backends import DEFAULT_BACKEND, make_backend
from .qp_hierarchy import PriorityHierarchy
from .qp_problem import DEFAULT_CAP_RINGS, DEFAULT_FACETS, DEFAULT_REGULARISATION, DEFAULT_WEIGHTS, AllocationQP

#: Demands are clipped to this many times the largest attainable force / moment before solving.
DEMAND_CAP_FACTOR = 100.0
#: Breaches up to this [N] are round-off (vertices of the polytope lie on the true limits): not clipped.
ROUND_OFF = 1e-12
#: A previous command counts as inside the polytope (so rate limits can be applied) within this [N].
INSIDE_TOLERANCE = 1e-7
#: ``weighted``: one QP, the wrench errors weighted (``weights``); ``hierarchy``: strict levels, moments,
#: then Fz, then Fx/Fy (qp_hierarchy.py: well conditioned); ``levels``: those levels met exactly (hard rows)
#: when they can be, soft only when not (qp_hierarchy.py, exact=True: what the single-precision C core solves).
PRIORITIES = ("weighted", "hierarchy", "levels")
#: The priorities solved as levels (qp_hierarchy.PriorityHierarchy), and whether each level is met exactly.
LEVEL_PRIORITIES = {"hierarchy": False, "levels": True}


@register_allocator
class QPAllocator(Allocator):
    name = "qp"
    model = "paper"

    def __init__(self, params: FlexbeeParams | None = None, *, backend: str = DEFAULT_BACKEND,
                 backend_settings: dict | None = None, weights=DEFAULT_WEIGHTS,
                 regularisation: float = DEFAULT_REGULARISATION, facets: int = DEFAULT_FACETS,
                 cap_rings: int = DEFAULT_CAP_RINGS, dt: float | None = None, presolve: bool = True,
                 priorities: str = "weighted"):
        super().__init__(params)
        if priorities not in PRIORITIES:
            raise ValueError(f"priorities must be one of {PRIORITIES}, got {priorities!r}")
        if priorities in LEVEL_PRIORITIES and dt is not None:
            raise ValueError(f"rate limits (dt) are not available with priorities={priorities!r} yet")
        self.problem = AllocationQP.from_params(self.params, weights=weights, regularisation=regularisation,
                                                facets=facets, cap_rings=cap_rings)
        self.rate_limits = None if dt is None else RateLimits.from_params(self.params, dt)
        self.backend = make_backend(backend, self.problem, **(backend_settings or {}))
        self.hierarchy = (PriorityHierarchy.of(self.problem, self.params.thrust_min, exact=LEVEL_PRIORITIES[priorities])
                          if priorities in LEVEL_PRIORITIES else None)
        if not isinstance(presolve, bool):
            raise ValueError(f"presolve must be True or False, got {presolve!r}")
        self.presolve = presolve
        self.pseudo_inverse = self.problem.A.T @ np.linalg.inv(self.problem.A @ self.problem.A.T)
        self.demand_cap = demand_cap(self.params)
        self._minus_demand_cap = -self.demand_cap
        self._cost_map = self.problem.linear_cost_map  # q(w) = cost_map @ w, kept: saves a product a call
        # For the presolve test: G is block diagonal with the same (rows x 3) block for every nozzle.
        rows = self.problem.rows_per_nozzle
        self._nozzle_rows_t = np.ascontiguousarray(self.problem.G[:rows, :3].T)
        self._nozzle_h = self.problem.h[:rows].copy()

    def bounds(self, previous: Previous | None) -> tuple[np.ndarray, np.ndarray, str]:
        """Variable bounds for this call, with the rate-limit box when it applies, and a note."""
        if self.rate_limits is None or previous is None:
            return self.problem.lower, self.problem.upper, ""
        if self.problem.violation(previous.forces) > INSIDE_TOLERANCE:
            note = "rate limits skipped: previous command outside the QP polytope"
            return self.problem.lower, self.problem.upper, note
        lower, upper = self.problem.rate_box(previous.forces, self.rate_limits)
        return lower, upper, ""

    def solve_forces(self, wrench: np.ndarray, previous: Previous | None = None) -> Solution:
        """The QP's forces alone (no mixer, no fallback substitution): what ``exact`` starts from."""
        with self._lock:  # the back-end is not re-entrant (base.py)
            return self._solve(np.asarray(wrench, dtype=float), previous)

    def inside(self, forces: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
        """Whether ``forces`` satisfy G f <= h and the bounds: ``problem.violation(...) == 0.0``, faster."""
        return bool((forces.reshape(4, 3) @ self._nozzle_rows_t <= self._nozzle_h).all()
                    and (forces >= lower).all() and (forces <= upper).all())

    def _solve(self, wrench: np.ndarray, previous: Previous | None) -> Solution:
        # np.minimum/np.maximum: what np.clip computes, without its Python-level overhead (hot path)
        wrench = np.minimum(np.maximum(wrench, self._minus_demand_cap), self.demand_cap)
        lower, upper, note = self.bounds(previous)
        x0 = None if previous is None else previous.forces
        unconstrained = self.pseudo_inverse @ wrench
        if self.presolve and self.inside(unconstrained, lower, upper):
            return Solution(forces=unconstrained, iterations=0, message=note,
                            extras={"backend": "presolve", "clipped": 0.0})
        qp = (self.backend.solve(self._cost_map @ wrench, lower, upper, x0) if self.hierarchy is None
              else self.hierarchy.solve(wrench))
        if not qp.solved:
            message = "; ".join(m for m in (qp.message, note) if m)
            return Solution(forces=qp.x, iterations=qp.iterations, solved=False, message=message)
        forces, clipped = qp.x, 0.0
        breach = limit_violation(forces, self.limits)
        if breach > ROUND_OFF:
            forces = clip_to_limits(forces, self.limits)
            clipped, breach = breach, limit_violation(forces, self.limits)
        return Solution(forces=forces, iterations=qp.iterations, message=note, limit_violation=breach,
                        extras={"backend": self.backend.name if self.hierarchy is None else "daqp-hierarchy",
                                "clipped": clipped})


def demand_cap(params: FlexbeeParams) -> np.ndarray:
    """Per-axis bound (6) on the demand the solver sees: DEMAND_CAP_FACTOR beyond anything attainable.

    Far beyond the attainable set the answer hardly moves, but q = -A' W w grows without bound and
    the solvers lose their accuracy (DAQP fails on a 1e300 N m demand). The error is still reported
    against the demand as given.
    """
    force = 4 * params.thrust_max
    moment = force * (params.arm_length + params.nozzle_length_max)
    return DEMAND_CAP_FACTOR * np.array([force, force, force, moment, moment, moment])
