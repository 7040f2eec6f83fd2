"""Solvers for an :class:`~flexbee_opt.allocation.qp_problem.AllocationQP`, registered by name.

Each back-end is set up once from the problem's constant data, then solved per demand with the
new linear cost q and bounds, warm-started from the previous solution where the solver can:

- ``daqp`` (default): DAQP's reusable ``daqp.Model`` (dual active set; exact up to round-off; the
  working set of the previous solve is its warm start).
- ``osqp``: OSQP's own API; ``setup`` once, ``update(q, l, u)`` + ``warm_start`` per call, polishing
  on and tolerances 1e-9. ADMM converges slowly on this QP (weights spanning 1e6 against a 1e-4
  regulariser): where it stops at its iteration limit the allocation falls back (docs/allocation.md).
- ``qrqp``: CasADi's ``conic('qrqp')`` (active set), or any CasADi conic plugin as ``casadi:<plugin>``.
- ``qpsolvers:<name>``: any QP solver installed for qpsolvers, through ``qpsolvers.solve_problem``.

``make_backend(name, problem, **settings)`` passes ``settings`` to the solver; an unknown name
raises :class:`BackendNotFound` listing :func:`available_backends`.
"""

from __future__ import annotations

import contextlib
import io
from abc import ABC, abstractmethod
from dataclasses import dataclass

import casadi as ca
import daqp
import numpy as np
import osqp
import qpsolvers
import scipy.sparse as sparse

from .qp_problem import AllocationQP

DEFAULT_BACKEND = "daqp"
QPSOLVERS_PREFIX = "qpsolvers:"
CASADI_PREFIX = "casadi:"
#: DAQP treats bounds at or beyond this magnitude as absent.
DAQP_INF = 1e30


class BackendNotFound(ValueError):
    """A QP back-end name that is not available; the message lists the available ones."""


@dataclass(frozen=True)
class QPSolution:
    """One QP solve: the forces (12), whether the solver reports success, its iterations and words."""

    x: np.ndarray
    solved: bool
    iterations: int
    message: str = ""


class QPBackend(ABC):
    """A solver set up for one :class:`AllocationQP`; :meth:`solve` per demand."""

    name: str

    def __init__(self, problem: AllocationQP, **settings):
        self.problem = problem

    @abstractmethod
    def solve(self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, x0: np.ndarray | None) -> QPSolution:
        """Minimise 1/2 x'Px + q'x s.t. G x <= h, lower <= x <= upper; never raise for solver trouble."""


class OsqpBackend(QPBackend):
    name = "osqp"
    DEFAULTS = dict(eps_abs=1e-9, eps_rel=1e-9, polishing=True, polish_refine_iter=5, max_iter=20000,
                    warm_starting=True, verbose=False)

    def __init__(self, problem: AllocationQP, **settings):
        super().__init__(problem)
        n = problem.P.shape[0]
        self._m = problem.G.shape[0]
        constraints = sparse.vstack([sparse.csc_matrix(problem.G), sparse.identity(n, format="csc")], format="csc")
        self._l_fixed = np.full(self._m, -np.inf)
        self._solver = osqp.OSQP()
        self._solver.setup(P=sparse.triu(sparse.csc_matrix(problem.P), format="csc"), q=np.zeros(n), A=constraints,
                           l=np.concatenate([self._l_fixed, problem.lower]), u=np.concatenate([problem.h, problem.upper]),
                           **{**self.DEFAULTS, **settings})

    def solve(self, q, lower, upper, x0):
        self._solver.update(q=q, l=np.concatenate([self._l_fixed, lower]), u=np.concatenate([self.problem.h, upper]))
        if x0 is not None:
            self._solver.warm_start(x=x0)
        with osqp_quiet():  # OSQP prints "Polishing not needed" even with verbose off
            result = self._solver.solve(raise_error=False)
        info = result.info
        solved = info.status_val == osqp.SolverStatus.OSQP_SOLVED
        x = np.asarray(result.x, dtype=float)
        return QPSolution(x=x, solved=bool(solved and np.all(np.isfinite(x))), iterations=int(info.iter),
                          message="" if solved else f"osqp: {info.status}")


class _Discard(io.TextIOBase):
    """A text stream that drops what is written to it."""

    def write(self, text: str) -> int:
        return len(text)


def osqp_quiet():
    """Context manager: OSQP's prints dropped for the duration.

    OSQP 1.x prints "Polishing not needed - no active set detected at optimal point" on every
    polished solve without an active set, whatever ``verbose`` says (osqp/osqp issue #785); its
    Python module prints through ``sys.stdout``, and that line corrupted the JSON the benchmark
    prints. ``sys.stdout`` is swapped for the solve only (another thread's prints in that window
    are dropped too); it costs about a microsecond against milliseconds for an OSQP solve here.
    """
    return contextlib.redirect_stdout(_DISCARD)


_DISCARD = _Discard()


class DaqpBackend(QPBackend):
    name = "daqp"

    def __init__(self, problem: AllocationQP, **settings):
        super().__init__(problem)
        self._m = problem.G.shape[0]
        self._model = daqp.Model()
        self._lower_fixed = np.full(self._m, -DAQP_INF)
        self._model.setup(np.ascontiguousarray(problem.P), np.zeros(problem.P.shape[0]), np.ascontiguousarray(problem.G),
                          *self._bounds(problem.lower, problem.upper))
        self._last_lower, self._last_upper = problem.lower, problem.upper
        if settings:
            self._model.settings = settings

    def _bounds(self, lower, upper) -> tuple[np.ndarray, np.ndarray]:
        """DAQP's (bupper, blower): simple bounds first, then G f <= h; infinities as DAQP's 1e30."""
        return (np.concatenate([np.minimum(upper, DAQP_INF), self.problem.h]),
                np.concatenate([np.maximum(lower, -DAQP_INF), self._lower_fixed]))

    def solve(self, q, lower, upper, x0):
        if lower is self._last_lower and upper is self._last_upper:  # same bounds: only the cost changes
            self._model.update(f=np.ascontiguousarray(q))
        else:
            bupper, blower = self._bounds(lower, upper)
            self._model.update(f=np.ascontiguousarray(q), bupper=bupper, blower=blower)
            self._last_lower, self._last_upper = lower, upper
        x, _, exitflag, info = self._model.solve()
        x = np.asarray(x, dtype=float)
        solved = exitflag == 1 and np.isfinite(x).all()
        return QPSolution(x=x, solved=bool(solved), iterations=int(info["iterations"]),
                          message="" if solved else f"daqp: exit flag {exitflag}")


class CasadiConicBackend(QPBackend):
    """CasADi ``conic(plugin)``; ``qrqp`` by default. Settings are the plugin's CasADi options."""

    name = "qrqp"
    DEFAULTS = {"qrqp": {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False}}

    def __init__(self, problem: AllocationQP, plugin: str = "qrqp", **settings):
        super().__init__(problem)
        self.name = plugin if plugin == "qrqp" else CASADI_PREFIX + plugin
        # through scipy.sparse so that structural zeros stay out of the sparsity (qrqp's QR is sparse)
        self._P = ca.DM(sparse.csc_matrix(problem.P))
        self._G = ca.DM(sparse.csc_matrix(problem.G))
        shapes = {"h": self._P.sparsity(), "a": self._G.sparsity()}
        options = {**self.DEFAULTS.get(plugin, {"error_on_fail": False}), **settings}
        self._solver = ca.conic("allocation_qp", plugin, shapes, options)
        self._lba = -np.inf * np.ones(problem.G.shape[0])

    def solve(self, q, lower, upper, x0):
        kwargs = dict(h=self._P, g=q, a=self._G, lba=self._lba, uba=self.problem.h, lbx=lower, ubx=upper)
        if x0 is not None:
            kwargs["x0"] = x0
        try:
            out = self._solver(**kwargs)
        except RuntimeError as error:  # plugins with error_on_fail raise this on a failed solve
            return QPSolution(x=np.full(len(q), np.nan), solved=False, iterations=0, message=f"{self.name}: {error}")
        stats = self._solver.stats()
        x = np.asarray(out["x"], dtype=float).reshape(-1)
        solved = bool(stats.get("success", False)) and np.all(np.isfinite(x))
        return QPSolution(x=x, solved=solved, iterations=int(stats.get("iter_count", 0)),
                          message="" if solved else f"{self.name}: {stats.get('return_status', 'failed')}")


class QpsolversBackend(QPBackend):
    """Any solver qpsolvers knows, through ``qpsolvers.solve_problem``; settings go to that solver."""

    def __init__(self, problem: AllocationQP, solver: str, **settings):
        super().__init__(problem)
        self.name = QPSOLVERS_PREFIX + solver
        self._solver = solver
        self._settings = settings
        as_sparse = solver in qpsolvers.sparse_solvers and solver not in qpsolvers.dense_solvers
        self._P = sparse.csc_matrix(problem.P) if as_sparse else problem.P
        self._G = sparse.csc_matrix(problem.G) if as_sparse else problem.G

    def solve(self, q, lower, upper, x0):
        p = self.problem
        qp = qpsolvers.Problem(self._P, q, self._G, p.h, lb=lower, ub=upper)
        try:
            solution = qpsolvers.solve_problem(qp, solver=self._solver, initvals=x0, **self._settings)
        except (qpsolvers.SolverError, ValueError) as error:
            return QPSolution(x=np.full(len(q), np.nan), solved=False, iterations=0, message=f"{self.name}: {error}")
        x = np.full(len(q), np.nan) if solution.x is None else np.asarray(solution.x, dtype=float)
        solved = bool(solution.found) and np.all(np.isfinite(x))
        return QPSolution(x=x, solved=solved, iterations=0, message="" if solved else f"{self.name}: not found")


_BACKENDS = {"osqp": OsqpBackend, "daqp": DaqpBackend, "qrqp": CasadiConicBackend}


def available_backends() -> list[str]:
    """Fixed names, then the routes ``casadi:<plugin>`` and ``qpsolvers:<name>`` for installed solvers."""
    routed = [QPSOLVERS_PREFIX + name for name in sorted(qpsolvers.available_solvers)]
    return sorted(_BACKENDS) + [CASADI_PREFIX + "<conic plugin>"] + routed


def make_backend(name: str, problem: AllocationQP, **settings) -> QPBackend:
    if name in _BACKENDS:
        return _BACKENDS[name](problem, **settings)
    if isinstance(name, str) and name.startswith(QPSOLVERS_PREFIX):
        solver = name[len(QPSOLVERS_PREFIX):]
        if solver in qpsolvers.available_solvers:
            return QpsolversBackend(problem, solver, **settings)
    if isinstance(name, str) and name.startswith(CASADI_PREFIX):
        plugin = name[len(CASADI_PREFIX):]
        if ca.has_conic(plugin):
            return CasadiConicBackend(problem, plugin=plugin, **settings)
    raise BackendNotFound(f"unknown QP backend {name!r}; available: {', '.join(available_backends())}")
