"""The exact nonlinear allocator: the true limits and the alpha-dependent moment arm, as a CasADi NLP.

Per call it solves, warm-started from the ``qp`` allocator's answer::

    minimize    1/2 |w_exact(f) - w|_W^2 + rho/2 |N f|^2        (same weights and regulariser as qp)
    subject to  f_x^2 + f_y^2 <= tan(alpha_max)^2 f_z^2          tilt cone, smooth everywhere
                T_min^2 <= |f|^2 <= T_max^2                       thrust band, exact
                f_z >= T_min cos(alpha_max)                       (implied by the two; keeps f_z > 0,
                                                                   which makes the squared cone the cone)

w_exact is :func:`flexbee_opt.effectiveness.nozzle_wrench` of the forces: each nozzle's arm a(alpha(f_i))
from its own tilt and the fan reaction torque k_q sigma_i |f_i| when k_q > 0, the model the plant and the
NMPC's prediction evaluate. The NLP is built once at construction,
parametric in the demand w; rate limits (``dt``) enter as bounds on f (AllocationQP.rate_box).

Options: ``solver`` (``"ipopt"`` default, or ``"sqpmethod"``), ``solver_options`` (CasADi/plugin
options merged over the defaults), ``dt``, ``qp_options`` for the warm-starting qp allocator
(its weights/regularisation are also the NLP's), and ``refine`` (default on, below).

Refinement (``refine``): the weighted objective puts the whole shortfall of a barely unattainable
demand on the cheapest axes (Fx, Fy). Just past the exact model's rim that can leave a relative
error of a few 1e-3 where an allocation with an error below ATTAINED_TOLERANCE exists, with the
error spread over all axes instead (the paper-model SOCP calls such demands attainable: the exact
arm moves the rim slightly). So when the first answer misses the tolerance by less than
REFINE_LIMIT, a second NLP, warm-started from it, minimises the same objective subject to
|w_exact(f) - w| <= REFINE_TARGET max(|w|, 1): the priorities still decide where the (now
tolerable) error goes. Its answer is taken only if it succeeds and meets the tolerance
(``extras["refined"]``); else the first answer stands. Demands further out skip it.

Failure: when the NLP solver does not report success, the result is status ``fallback`` with the
solver's return status in ``message``, and the command is the qp allocator's answer when that one
succeeded (it is within the limits), else the safe command of base.py.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..effectiveness import N_NOZZLES, nozzle_wrench
from ..params import FlexbeeParams
from .base import ATTAINED_TOLERANCE, Allocator, Previous, Solution, register_allocator
from .limits import RateLimits, limit_violation
from .pinv import clip_to_limits
from .qp import QPAllocator
from .result import relative_error

SOLVERS = ("ipopt", "sqpmethod")
#: Merged over the options for the retry after a failed first solve (ipopt only).
RETRY_OPTIONS = {"ipopt.mu_strategy": "adaptive"}
#: Refine (module docstring) first answers whose relative wrench error lies in (ATTAINED_TOLERANCE, REFINE_LIMIT].
REFINE_LIMIT = 1e-2
#: The refinement's bound on the relative wrench error: below ATTAINED_TOLERANCE, with a margin.
REFINE_TARGET = 0.9 * ATTAINED_TOLERANCE
#: Iteration cap of the refinement (ipopt): the benchmark's accepted refinements take <= 28; an
#: infeasible one (the demand is unattainable to the tolerance) would otherwise run on for 10-40 ms.
REFINE_MAX_ITER = 40
DEFAULT_SOLVER_OPTIONS = {
    "ipopt": {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
              "ipopt.constr_viol_tol": 1e-10, "ipopt.mu_init": 1e-4, "ipopt.max_iter": 200},
    "sqpmethod": {"print_time": False, "print_header": False, "print_iteration": False, "print_status": False,
                  "qpsol": "qrqp", "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False,
                                                     "error_on_fail": False},
                  "tol_pr": 1e-10, "tol_du": 1e-10, "max_iter": 50, "error_on_fail": False},
}


@register_allocator
class ExactAllocator(Allocator):
    name = "exact"
    model = "exact"

    def __init__(self, params: FlexbeeParams | None = None, *, solver: str = "ipopt",
                 solver_options: dict | None = None, dt: float | None = None, qp_options: dict | None = None,
                 refine: bool = True):
        super().__init__(params)
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        if not isinstance(refine, bool):
            raise ValueError(f"refine must be True or False, got {refine!r}")
        self.refine = refine
        qp_options = dict(qp_options or {})
        if "dt" in qp_options:
            raise ValueError("qp_options must not set dt: pass dt to the exact allocator itself")
        self.warm_start = QPAllocator(self.params, dt=dt, **qp_options)
        self.rate_limits = None if dt is None else RateLimits.from_params(self.params, dt)
        problem = self.warm_start.problem
        forces = ca.SX.sym("f", 3 * N_NOZZLES)
        demand = ca.SX.sym("w", 6)
        wrench = self._wrench_expression(forces)
        self._wrench = ca.Function("wrench_exact", [forces], [wrench], ["f"], ["w"])
        error = wrench - demand
        regulariser = ca.DM(problem.P - problem.A.T @ (problem.weights[:, None] * problem.A))  # rho N, as in qp
        objective = (0.5 * ca.dot(error, ca.DM(problem.weights) * error)
                     + 0.5 * ca.dot(forces, ca.mtimes(regulariser, forces)))
        tan_sq = math.tan(self.params.alpha_max) ** 2
        constraints = []
        for i in range(N_NOZZLES):
            fx, fy, fz = forces[3 * i], forces[3 * i + 1], forces[3 * i + 2]
            constraints += [fx**2 + fy**2 - tan_sq * fz**2, fx**2 + fy**2 + fz**2]
        self._lbg = np.tile([-np.inf, self.params.thrust_min**2], N_NOZZLES)
        self._ubg = np.tile([0.0, self.params.thrust_max**2], N_NOZZLES)
        self._lbx = np.tile([-np.inf, -np.inf, self.params.thrust_min * math.cos(self.params.alpha_max)], N_NOZZLES)
        self._ubx = np.full(3 * N_NOZZLES, np.inf)
        options = {**DEFAULT_SOLVER_OPTIONS[solver], **(solver_options or {})}
        self.solver_name = solver
        self._nlp = ca.nlpsol("exact_allocation", solver,
                              {"x": forces, "p": demand, "f": objective, "g": ca.vertcat(*constraints)}, options)
        # A second attempt when the first fails: IPOPT's adaptive barrier update, which solves the rare
        # demands where the monotone one stalls at max_iter (1 of the benchmark's 3000).
        self._retry_nlp = None
        if solver == "ipopt":
            self._retry_nlp = ca.nlpsol("exact_allocation_retry", solver,
                                        {"x": forces, "p": demand, "f": objective, "g": ca.vertcat(*constraints)},
                                        {**options, **RETRY_OPTIONS})
        # The refinement: the same NLP plus |w_exact(f) - w|^2 <= radius^2, the radius a parameter.
        radius_sq = ca.SX.sym("radius_sq")
        self._refine_nlp = ca.nlpsol(
            "exact_allocation_refine", solver,
            {"x": forces, "p": ca.vertcat(demand, radius_sq), "f": objective,
             "g": ca.vertcat(*constraints, ca.dot(error, error) - radius_sq)},
            {**options, "ipopt.max_iter": REFINE_MAX_ITER} if solver == "ipopt" else options)
        self._refine_lbg = np.append(self._lbg, -np.inf)
        self._refine_ubg = np.append(self._ubg, 0.0)

    def _wrench_expression(self, forces):
        return nozzle_wrench(self.params, arm="exact", reaction_torque=True, forces=forces)

    def achieved_wrench(self, forces: np.ndarray) -> np.ndarray:
        return np.asarray(self._wrench(forces), dtype=float).reshape(6)

    def _bounds(self, previous: Previous | None) -> tuple[np.ndarray, np.ndarray]:
        if self.rate_limits is None or previous is None or limit_violation(previous.forces, self.limits) > 1e-9:
            return self._lbx, self._ubx
        lower, upper = self.warm_start.problem.rate_box(previous.forces, self.rate_limits)
        return np.maximum(lower, self._lbx), np.minimum(upper, self._ubx)

    def _solve(self, wrench: np.ndarray, previous: Previous | None) -> Solution:
        wrench = np.clip(wrench, -self.warm_start.demand_cap, self.warm_start.demand_cap)  # as qp does
        qp = self.warm_start.solve_forces(wrench, previous)
        start = qp.forces if qp.solved else self.safe_forces(wrench, previous)
        lbx, ubx = self._bounds(previous)
        start = np.clip(start, lbx, ubx)
        forces, iterations, failure = self._attempt(self._nlp, start, wrench, lbx, ubx)
        retried = forces is None and self._retry_nlp is not None
        if retried:
            forces, more, retry_failure = self._attempt(self._retry_nlp, start, wrench, lbx, ubx)
            iterations += more
            failure = f"{failure}; retry: {retry_failure}"
        if forces is None:
            return self._failed(qp, failure, iterations)
        breach = limit_violation(forces, self.limits)
        if breach > 0.0:  # the solver's feasibility tolerance (1e-10): clip into the true limits
            forces = clip_to_limits(forces, self.limits)
        refined = False
        if self.refine:
            error = relative_error(wrench, self.achieved_wrench(forces))
            if ATTAINED_TOLERANCE < error <= REFINE_LIMIT:
                better = self._refined(forces, wrench, lbx, ubx)
                if better is not None:
                    forces, breach, extra_iterations = better
                    iterations += extra_iterations
                    refined = True
        return Solution(forces=forces, iterations=iterations, message=qp.message,
                        extras={"solver": self.solver_name, "clipped": breach, "qp_iterations": qp.iterations,
                                "retried": retried, "refined": refined})

    def _attempt(self, nlp, start, wrench, lbx, ubx) -> tuple[np.ndarray | None, int, str]:
        """One NLP solve: (forces or None when it failed, iterations, the failure in words)."""
        try:
            out = nlp(x0=start, p=wrench, lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
        except RuntimeError as error:  # CasADi raises on evaluation errors when error_on_fail is set
            return None, 0, f"{self.solver_name}: {error}"
        stats = nlp.stats()
        iterations = int(stats.get("iter_count", 0))
        forces = np.asarray(out["x"], dtype=float).reshape(-1)
        if not stats.get("success", False) or not np.isfinite(forces).all():
            return None, iterations, f"{self.solver_name}: {stats.get('return_status', 'failed')}"
        return forces, iterations, ""

    def _refined(self, forces, wrench, lbx, ubx) -> tuple[np.ndarray, float, int] | None:
        """The refinement (module docstring): (forces, breach before clipping, iterations), or None."""
        radius = REFINE_TARGET * max(float(np.sqrt(wrench @ wrench)), 1.0)
        try:
            out = self._refine_nlp(x0=forces, p=np.append(wrench, radius * radius), lbx=lbx, ubx=ubx,
                                   lbg=self._refine_lbg, ubg=self._refine_ubg)
        except RuntimeError:  # an evaluation error: keep the first answer
            return None
        stats = self._refine_nlp.stats()
        candidate = np.asarray(out["x"], dtype=float).reshape(-1)
        if not stats.get("success", False) or not np.isfinite(candidate).all():
            return None
        breach = limit_violation(candidate, self.limits)
        if breach > 0.0:
            candidate = clip_to_limits(candidate, self.limits)
        if relative_error(wrench, self.achieved_wrench(candidate)) > ATTAINED_TOLERANCE:
            return None
        return candidate, breach, int(stats.get("iter_count", 0))

    def _failed(self, qp: Solution, message: str, iterations: int = 0) -> Solution:
        usable = qp.solved and limit_violation(qp.forces, self.limits) <= 1e-9
        return Solution(forces=np.full(3 * N_NOZZLES, np.nan), iterations=iterations, solved=False,
                        message=message + ("; using the qp command" if usable else "; using the safe command"),
                        fallback_forces=qp.forces if usable else None)
