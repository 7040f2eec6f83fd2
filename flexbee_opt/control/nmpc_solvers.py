"""Solver back-ends for the NMPC's OCP, registered by name (the OCP itself is in :mod:`.ocp`).

- ``rti``: real-time iteration, one Gauss-Newton SQP step per control period, the QP solved by
  HPIPM (Riccati-based interior point exploiting the stage structure).
- ``gn-sqp``: the same Gauss-Newton SQP, iterated to convergence (up to ``max_iterations``).
- ``ipopt``: interior point on the full NLP with its exact Hessian; warm started primal and dual.
- ``fatrop``: structure-exploiting interior point (stage-ordered variables and constraints).

Every back-end's ``solve(instance, guess) -> SolveResult``; ``compiled=True`` runs the problem's
functions as C compiled once and cached (:mod:`.compiled`). ``make_solver(name, ocp, options)``
raises ``ValueError`` naming the available back-ends or the bad option.
"""

from __future__ import annotations

import logging
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, fields
from pathlib import Path
from typing import ClassVar

import casadi as ca
import numpy as np

from . import hpipm_rti
from .compiled import cached_library, compiled_nlpsol
from .ocp import NmpcOcp

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OcpInstance:
    """The numbers of one solve: parameters and bounds."""

    p: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray


@dataclass(frozen=True)
class Guess:
    """Initial primal (and, where known, dual) values."""

    w: np.ndarray
    lam_g: np.ndarray | None = None
    lam_x: np.ndarray | None = None


@dataclass(frozen=True)
class SolveResult:
    w: np.ndarray
    lam_g: np.ndarray | None
    lam_x: np.ndarray | None
    success: bool
    status: str  #: the solver's own return status
    iterations: int
    solve_time: float  #: wall time of the solve [s]


# --- options -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GaussNewtonOptions:
    max_iterations: int = 1  #: SQP steps per solve (1 = real-time iteration)
    tolerance: float = 1e-4  #: stop when the step's infinity norm is below this [N, m, rad]
    qp_max_iterations: int = 50
    hpipm_mode: str = "balance"  #: HPIPM's speed_abs | speed | balance | robust
    hpipm_inf: float = 1e3  #: conic path: HPIPM does not converge with its default 1e8 for free variables
    line_search: bool = True  #: backtracking on an l1 merit function (off for real-time iteration)
    #: HPIPM's stationarity/equality/inequality/complementarity residual limit; None: HPIPM's own (1e-8).
    #: RTI takes 1e-6: 11 instead of 15 interior point iterations, the step within 6e-4 (docs/nmpc.md)
    hpipm_tolerance: float | None = None
    #: compiled: the QP data and HPIPM in one C call, HPIPM's structures kept, only finite bounds boxed
    #: (:mod:`.hpipm_rti`); False: CasADi's conic("hpipm") (always so uncompiled)
    direct_hpipm: bool = True
    #: HPIPM's initial barrier parameter mu0; None: its mode's default (balance: 1e1). RTI takes 1e2: 7 instead of
    #: 10 interior point iterations on recorded lab QPs, the same steps (docs/nmpc.md)
    hpipm_mu0: float | None = None
    #: HPIPM's warm_start (direct path only): 0 cold, 1 the last QP's primal solution, 2 primal and dual
    hpipm_warm_start: int = 0
    #: direct path: x0 (fixed by its bounds) taken out of the QP by HPIPM's reduce_eq_dof, as acados does
    hpipm_eliminate_x0: bool = False
    #: direct path: a second HPIPM mode (same limits) that solves again a QP ``hpipm_mode`` did not; None: none
    hpipm_fallback_mode: str | None = None
    #: direct path: further fields of HPIPM's ipm arg by name (hpipm_rti.INTEGER_OPTIONS, REAL_OPTIONS), e.g.
    #: {"ric_alg": 0}, set on ``hpipm_mode`` only (the fallback mode keeps its defaults; an iter_max here is at most
    #: qp_max_iterations)
    hpipm_arg: dict | None = None
    #: direct path: when both modes fail, the QP is solved again by plain balance with each of these mu0 in turn,
    #: x0 kept in the QP (not reduce_eq_dof), before the step is reported failed; () none. A QP they solve is
    #: the one the main mode would have answered (same QP, same tolerance): only the failed steps change
    #: (docs/nmpc.md, "QP retries")
    hpipm_retry_mu0: tuple = ()


@dataclass(frozen=True)
class InteriorPointOptions:
    max_iterations: int = 100
    tolerance: float = 1e-4  #: the solver's (scaled) NLP error; 1e-4 halves the iterations of 1e-6
    mu_init: float = 1e-4  #: small barrier start: the shifted warm start is already close
    verbose: bool = False


def _options(cls, name: str, given: dict | None):
    given = dict(given or {})
    allowed = [f.name for f in fields(cls)]
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise ValueError(f"unknown option(s) {unknown} for NMPC solver {name!r}; allowed: {allowed}")
    options = cls(**given)
    if options.max_iterations < (0 if cls is InteriorPointOptions else 1):
        raise ValueError(f"max_iterations must be >= {0 if cls is InteriorPointOptions else 1} for {name!r}, "
                         f"got {options.max_iterations!r}")
    return options


# --- registry ------------------------------------------------------------------------------------
_REGISTRY: dict[str, type[NmpcSolver]] = {}


def register_solver(cls):
    _REGISTRY[cls.name] = cls
    return cls


def available_solvers() -> list[str]:
    return sorted(name for name, cls in _REGISTRY.items() if cls.is_available())


def make_solver(name: str, ocp: NmpcOcp, options: dict | None = None, *, compiled: bool = False,
                cache_dir: Path | None = None) -> NmpcSolver:
    if name not in _REGISTRY or not _REGISTRY[name].is_available():
        raise ValueError(f"unknown NMPC solver {name!r}; available: {available_solvers()}")
    return _REGISTRY[name](ocp, options, compiled=compiled, cache_dir=cache_dir)


class NmpcSolver(ABC):
    name: ClassVar[str]

    def __init__(self, ocp: NmpcOcp, options: dict | None, *, compiled: bool, cache_dir: Path | None):
        self.ocp, self.compiled, self.cache_dir = ocp, compiled, cache_dir

    @classmethod
    def is_available(cls) -> bool:
        return True

    @abstractmethod
    def solve(self, instance: OcpInstance, guess: Guess) -> SolveResult:
        """Solve (or, for RTI, improve) the OCP from ``guess``."""


# --- Gauss-Newton SQP with HPIPM ---------------------------------------------------------------
@register_solver
class GaussNewtonSqp(NmpcSolver):
    """min 1/2 dw' J'J dw + (J'r)' dw subject to the linearised constraints, by HPIPM.

    With ``line_search`` the step is backtracked on the l1 merit 1/2 |r|^2 + mu |violation|_1:
    needed from a cold start, because a smooth tilt cone linearised at a vertical force does not
    bound the horizontal force and full steps can oscillate. Real-time iteration takes full steps.
    Not converged within ``max_iterations`` (when more than one) is reported as a failure.
    """

    name = "gn-sqp"
    default_options: ClassVar[dict] = {"max_iterations": 20, "line_search": True}

    @classmethod
    def is_available(cls) -> bool:
        return ca.has_conic("hpipm")

    def __init__(self, ocp, options, *, compiled, cache_dir):
        super().__init__(ocp, options, compiled=compiled, cache_dir=cache_dir)
        self.options = _options(GaussNewtonOptions, self.name, {**self.default_options, **(options or {})})
        o = self.options
        if o.hpipm_warm_start not in (0, 1, 2):
            raise ValueError(f"hpipm_warm_start must be 0, 1 or 2, got {o.hpipm_warm_start!r}")
        if o.hpipm_arg is not None and not (isinstance(o.hpipm_arg, dict) and all(
                isinstance(value, (int, float)) and np.isfinite(value) for value in o.hpipm_arg.values())):
            raise ValueError(f"hpipm_arg must be a dict of HPIPM option names to finite numbers, got {o.hpipm_arg!r}")
        hpipm_options = self._tolerances(o.hpipm_tolerance)
        if o.hpipm_mu0 is not None:
            if not (np.isfinite(o.hpipm_mu0) and o.hpipm_mu0 > 0):
                raise ValueError(f"hpipm_mu0 must be a positive number, got {o.hpipm_mu0!r}")
            hpipm_options["mu0"] = float(o.hpipm_mu0)
        self._direct = None
        # the direct path needs CasADi's HPIPM headers and library; without them the conic path (logged)
        direct = compiled and o.direct_hpipm and hpipm_rti.environment_ok()
        if compiled and o.direct_hpipm and not direct:
            log.warning("this CasADi ships no HPIPM headers/library to link: the compiled %s uses conic('hpipm')",
                        self.name)
        self._qp_data = None
        if direct:  # per-stage QP data functions, called from C beside HPIPM (hpipm_rti); the merit for gn-sqp
            library = cached_library(f"nmpc_gn_stages_{ocp.fingerprint()}_hpipm", ocp.fingerprint(),
                                     self._direct_names(ocp), lambda: self._direct_functions(ocp), cache_dir,
                                     hpipm_rti.c_source(ocp), hpipm_rti.library_flags())
            self._merit = ca.external("nmpc_gn_merit", str(library))
            lbx, ubx = ocp.variable_bounds(np.zeros(ocp.nx_stage[0]))
            self._direct = hpipm_rti.DirectHpipm(library, ocp, lbx, ubx, mode=o.hpipm_mode,
                                                 iter_max=o.qp_max_iterations, tolerance=o.hpipm_tolerance,
                                                 warm_start=o.hpipm_warm_start, eliminate_x0=o.hpipm_eliminate_x0,
                                                 fallback_mode=o.hpipm_fallback_mode)
            if o.hpipm_mu0 is not None:
                self._direct.set_option("mu0", o.hpipm_mu0)
            for name, value in (o.hpipm_arg or {}).items():  # qp_max_iterations bounds both modes
                self._direct.set_option(name, min(value, o.qp_max_iterations) if name == "iter_max" else value,
                                        main_only=True)
            retry = o.hpipm_retry_mu0
            if not (isinstance(retry, (tuple, list)) and all(
                    isinstance(mu0, (int, float)) and np.isfinite(mu0) and mu0 > 0 for mu0 in retry)):
                raise ValueError(f"hpipm_retry_mu0 must be a tuple of positive numbers, got {retry!r}")
            self._retry_mu0 = tuple(float(mu0) for mu0 in retry)
            self._retry_solvers: list[hpipm_rti.DirectHpipm] = []  # one per mu0, built on the first failed QP
            self._library = library
            self.qp_fallbacks = 0  #: QPs the fallback mode solved again
            self.qp_retries = 0  #: QPs both modes failed and a retry (hpipm_retry_mu0) solved
            self.last_split: tuple[float, float] | None = None  #: the last QP's (data, HPIPM) seconds
            self.last_qp_iterations = 0
            return
        names = ["nmpc_gn_qp", "nmpc_gn_merit"]
        if compiled:  # a cache hit loads the library without deriving anything (docs/nmpc.md, speed)
            library = cached_library(f"nmpc_gn_qp_{ocp.fingerprint()}", ocp.fingerprint(), names,
                                     lambda: self._functions(ocp), cache_dir)
            qp_data, merit = [ca.external(name, str(library)) for name in names]
        else:
            qp_data, merit = self._functions(ocp)
        self._qp_data, self._merit = qp_data, merit
        H_sp, A_sp = qp_data.sparsity_out(0), qp_data.sparsity_out(2)
        s = ocp.structure
        self._qp = ca.conic("nmpc_qp", "hpipm", {"h": H_sp, "a": A_sp}, {
            "N": ocp.N, "nx": s.nx, "nu": s.nu, "ng": s.ng, "inf": o.hpipm_inf,
            "error_on_fail": False, "hpipm": {"mode": o.hpipm_mode, "iter_max": o.qp_max_iterations,
                                              **hpipm_options}})

    @staticmethod
    def _functions(ocp: NmpcOcp) -> list[ca.Function]:
        """The QP data (Gauss-Newton Hessian, gradient, constraint Jacobian and values, cost) and the merit's
        cost and constraints, as functions of the iterate w, the parameters p and |multipliers|."""
        w, p = ocp.w, ocp.p
        jac_r = ca.jacobian(ocp.r, w)
        hessian = ca.mtimes(jac_r.T, jac_r) + ca.hessian(ocp.constraint_curvature, w)[0]
        qp_data = ca.Function("nmpc_gn_qp", [w, p, ocp.abs_multipliers],
                              [hessian, ca.mtimes(jac_r.T, ocp.r) + ca.DM(ocp.linear_cost), ca.jacobian(ocp.g, w),
                               ocp.g, ocp.nlp["f"]],
                              ["w", "p", "abs_lam"], ["H", "g", "A", "con", "f"])
        return [qp_data, GaussNewtonSqp._merit_function(ocp)]

    @staticmethod
    def _merit_function(ocp: NmpcOcp) -> ca.Function:
        """The line search's cost and constraint values over the whole horizon."""
        return ca.Function("nmpc_gn_merit", [ocp.w, ocp.p], [ocp.nlp["f"], ocp.g], ["w", "p"], ["f", "con"])

    @staticmethod
    def _direct_names(ocp: NmpcOcp) -> list[str]:
        """The direct path's library: the QP data functions of every kind of stage, then the merit."""
        return [*dict.fromkeys(name for k in range(ocp.N + 1) for name in ocp.stage_qp_names(k)), "nmpc_gn_merit"]

    @staticmethod
    def _direct_functions(ocp: NmpcOcp) -> list[ca.Function]:
        return [*ocp.stage_qp_functions(), GaussNewtonSqp._merit_function(ocp)]

    @staticmethod
    def _tolerances(tolerance: float | None) -> dict:
        if tolerance is None:
            return {}
        if not (np.isfinite(tolerance) and tolerance > 0):
            raise ValueError(f"hpipm_tolerance must be a positive number, got {tolerance!r}")
        return {key: float(tolerance) for key in ("res_g_max", "res_b_max", "res_d_max", "res_m_max")}

    @staticmethod
    def _violation(con, instance) -> float:
        return float(np.sum(np.maximum(instance.lbg - con, 0.0) + np.maximum(con - instance.ubg, 0.0)))

    def _step_length(self, w, step, grad, f, con, lam_g, instance) -> float:
        self._mu = max(self._mu, 2.0 * float(np.max(np.abs(lam_g))))
        violation = self._violation(con, instance)
        merit, slope = f + self._mu * violation, float(np.dot(grad, step)) - self._mu * violation
        tau = 1.0
        while tau > 1e-3:
            trial = self._merit(w + tau * step, instance.p)
            trial_merit = float(trial[0]) + self._mu * self._violation(np.asarray(trial[1]).ravel(), instance)
            if trial_merit <= merit + 1e-4 * tau * min(slope, 0.0):
                break
            tau *= 0.5
        return tau

    def _retry(self, failed, w, instance, abs_lam):
        """The QP both HPIPM modes failed, solved again by the retry solvers in turn; the first that solves it,
        else ``failed`` (its status is what is reported)."""
        if not self._retry_solvers:
            o = self.options
            lbx, ubx = self.ocp.variable_bounds(np.zeros(self.ocp.nx_stage[0]))  # the main solver's box pattern
            for mu0 in self._retry_mu0:
                solver = hpipm_rti.DirectHpipm(self._library, self.ocp, lbx, ubx, mode="balance",
                                               iter_max=o.qp_max_iterations, tolerance=o.hpipm_tolerance,
                                               warm_start=0, eliminate_x0=False)
                solver.set_option("mu0", mu0)
                self._retry_solvers.append(solver)
        for solver in self._retry_solvers:
            qp = solver.solve(w, instance.p, abs_lam, instance.lbx, instance.ubx, instance.lbg, instance.ubg)
            if qp.status == 0 and np.all(np.isfinite(qp.step)):
                self.qp_retries += 1
                return qp
        return failed

    def solve(self, instance, guess):
        started = time.perf_counter()
        o = self.options
        w = np.array(guess.w, dtype=float)
        lam_g = lam_x = None
        success, status, iterations, self._mu = True, "ok", 0, 1.0
        # constraint curvature from the (shifted) multipliers of the last solve, zero on a cold start
        abs_lam = np.zeros(self.ocp.n_g) if guess.lam_g is None else np.abs(guess.lam_g)
        for iterations in range(1, o.max_iterations + 1):
            if self._direct is not None:
                qp = self._direct.solve(w, instance.p, abs_lam, instance.lbx, instance.ubx, instance.lbg, instance.ubg)
                if qp.status != 0 and self._retry_mu0:
                    qp = self._retry(qp, w, instance, abs_lam)
                self.last_split, self.last_qp_iterations = (qp.data_seconds, qp.hpipm_seconds), qp.iterations
                self.qp_fallbacks += qp.fallback
                step, grad, con, f = qp.step, qp.grad, qp.con, qp.f
                if qp.status != 0 or not np.all(np.isfinite(step)):
                    success, status = False, f"QP: {hpipm_rti.status_name(qp.status)}"
                    break
                lam_g, lam_x = qp.lam_g, qp.lam_x
            else:
                H, grad, A, con, f = self._qp_data(w, instance.p, abs_lam)
                con, grad = np.asarray(con).ravel(), np.asarray(grad).ravel()
                qp = self._qp(h=H, g=grad, a=A, lbx=instance.lbx - w, ubx=instance.ubx - w,
                              lba=instance.lbg - con, uba=instance.ubg - con)
                stats = self._qp.stats()
                step = np.asarray(qp["x"]).ravel()
                if not stats.get("success", False) or not np.all(np.isfinite(step)):
                    success, status = False, f"QP: {stats.get('return_status', 'failed')}"
                    break
                lam_g, lam_x = np.asarray(qp["lam_a"]).ravel(), np.asarray(qp["lam_x"]).ravel()
            abs_lam = np.abs(lam_g)
            tau = self._step_length(w, step, grad, float(f), con, lam_g, instance) if o.line_search else 1.0
            w = w + tau * step
            if np.max(np.abs(step)) < o.tolerance:
                break
        else:
            if o.max_iterations > 1:
                success, status = False, f"not converged in {o.max_iterations} iterations"
        return SolveResult(w=w, lam_g=lam_g, lam_x=lam_x, success=success, status=status, iterations=iterations,
                           solve_time=time.perf_counter() - started)


@register_solver
class RealTimeIteration(GaussNewtonSqp):
    name = "rti"
    #: HPIPM: balance without its iterative refinement and LQ factorisation, x0 taken out (as acados does), at
    #: most 15 iterations (speed mode's limit; these QPs take 5-8), and plain balance (qp_max_iterations) solving
    #: again the few QPs that fails (3 of 150 on lab transition): 14-16 % less per QP on recorded lab QPs, the
    #: same steps to the QP tolerance (docs/nmpc.md, "Per-stage QP data, ..., HPIPM's settings")
    default_options: ClassVar[dict] = {"max_iterations": 1, "line_search": False, "hpipm_tolerance": 1e-6,
                                       "hpipm_mu0": 1e2, "hpipm_eliminate_x0": True, "hpipm_fallback_mode": "balance",
                                       "hpipm_arg": {"itref_corr_max": 0, "lq_fact": 0, "iter_max": 15},
                                       "hpipm_retry_mu0": (1e1, 1e0)}


# --- interior point NLP solvers ------------------------------------------------------------------
class _NlpsolSolver(NmpcSolver):
    plugin: ClassVar[str]

    @classmethod
    def is_available(cls) -> bool:
        return ca.has_nlpsol(cls.plugin)

    def __init__(self, ocp, options, *, compiled, cache_dir):
        super().__init__(ocp, options, compiled=compiled, cache_dir=cache_dir)
        self.options = _options(InteriorPointOptions, self.name, options)
        plugin_options = self._plugin_options()
        if compiled:
            self._solver = compiled_nlpsol(f"nmpc_{self.name}_{ocp.fingerprint()}", self.plugin, ocp.nlp,
                                           plugin_options, self._compiled_options(), cache_dir)
        else:
            self._solver = ca.nlpsol(f"nmpc_{self.name}", self.plugin, ocp.nlp, plugin_options)

    def _compiled_options(self) -> dict:
        return {}

    @abstractmethod
    def _plugin_options(self) -> dict: ...

    def solve(self, instance, guess):
        args = {"x0": guess.w, "p": instance.p, "lbx": instance.lbx, "ubx": instance.ubx, "lbg": instance.lbg,
                "ubg": instance.ubg}
        if guess.lam_g is not None:
            args["lam_g0"] = guess.lam_g
        if guess.lam_x is not None:
            args["lam_x0"] = guess.lam_x
        started = time.perf_counter()
        sol = self._solver(**args)
        elapsed = time.perf_counter() - started
        stats = self._solver.stats()
        return SolveResult(w=np.asarray(sol["x"]).ravel(), lam_g=np.asarray(sol["lam_g"]).ravel(),
                           lam_x=np.asarray(sol["lam_x"]).ravel(), success=bool(stats.get("success", False)),
                           status=str(stats.get("return_status", "")), iterations=int(stats.get("iter_count", 0)),
                           solve_time=elapsed)


def _equality_flags(ocp: NmpcOcp) -> list[bool]:
    flags = []
    for k in range(ocp.N):
        flags += [True] * ocp.structure.nx[k + 1] + [False] * ocp.structure.ng[k]
    return flags + [False] * ocp.structure.ng[ocp.N]


@register_solver
class IpoptSolver(_NlpsolSolver):
    name = "ipopt"
    plugin = "ipopt"

    def _plugin_options(self):
        o = self.options
        return {"print_time": o.verbose, "error_on_fail": False, "ipopt": {
            "print_level": 5 if o.verbose else 0, "sb": "yes", "max_iter": o.max_iterations, "tol": o.tolerance,
            "mu_init": o.mu_init, "warm_start_init_point": "yes", "warm_start_bound_push": 1e-6,
            "warm_start_mult_bound_push": 1e-6, "mu_strategy": "adaptive"}}


@register_solver
class FatropSolver(_NlpsolSolver):
    name = "fatrop"
    plugin = "fatrop"

    def _plugin_options(self):
        o = self.options
        return {"print_time": o.verbose, "error_on_fail": False, "structure_detection": "auto",
                "equality": _equality_flags(self.ocp),
                "fatrop": {"print_level": 5 if o.verbose else 0, "max_iter": o.max_iterations, "tol": o.tolerance,
                           "mu_init": o.mu_init}}

    def _compiled_options(self):
        s = self.ocp.structure
        return {"structure_detection": "manual", "N": self.ocp.N, "nx": s.nx, "nu": s.nu, "ng": s.ng}
