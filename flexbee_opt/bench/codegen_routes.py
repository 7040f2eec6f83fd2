"""The three code-generation routes for the allocation QP, measured side by side on this machine.

The issue asked to choose the embedded route "by measured speed and code size": CasADi's ``qrqp``
conic code generation, OSQP's embedded code generation, or another embedded QP solver (the chosen
one: the generated DAQP project, flexbee_opt/codegen). All three get the same QP (the Python ``qp``
allocator's, :class:`~flexbee_opt.allocation.qp_problem.AllocationQP`, default 16 facets / 5 cap rings)
and the same demands (:func:`flexbee_opt.analysis.demand_sets.codegen_orders`: ``box`` independent draws,
``walk`` a controller-like random walk). Per route and setting:

- host time per solve inside C (clock_gettime around the call, -O2): each demand's shortest of
  REPEATS shots, every shot from the same solver state (OSQP: its iterates x, z, y and rho restored,
  untimed, before each shot; qrqp: stateless, the warm start is an input; DAQP project: its own
  bench harness, which replays the previous demand first);
- iterations, the fraction of solves the solver reports converged, accuracy max |f - f_ref| [N]
  against the QP solution of the Python reference (daqp back-end, primal_tol 1e-9, called directly,
  i.e. without the allocator's presolve and clipping: the route solves the QP, so it is compared
  with the QP's optimum) and the largest constraint violation of f;
- code size: text/data/bss of the solver's objects, host -O2 and Cortex-M4F -Os (objects only; the
  DAQP project also by its own size probe, float32 build, what it adds to a linked firmware).

OSQP: ``OSQP.setup(P, q, A, l, u)`` with A = [G; I], l = [-inf; lower], u = [h; upper], then
``.codegen(folder, parameters=...)``; per demand ``osqp_update_data_vec(q)`` then ``osqp_solve`` (both
timed), warm-started from the last iterates (OSQP's default). Embedded code has no polishing (compiled
out under OSQP_EMBEDDED_MODE), and mode 1 ("vectors") no rho adaptation: mode 2 ("matrices") has it.
qrqp: ``casadi.conic("qrqp", {"h": sparsity of P, "a": sparsity of G})``, lbx/ubx = lower/upper,
uba = h; ``.generate()`` writes one dependency-free C file; H, A, bounds and q are call inputs; the
warm start passes the previous x, lam_x, lam_a. The generated qrqp C keeps its iteration count in a
local: one line is added to store it in a global for this benchmark (nothing else is changed).

Run: ``python benchmarks/bench_codegen_routes.py [--quick]`` (~5 min full).
"""

from __future__ import annotations

import math
import subprocess
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..allocation import make_allocator
from ..allocation.qp_problem import AllocationQP
from ..analysis.demand_sets import codegen_orders
from . import write_report
from ..codegen import generate_allocator
from ..codegen import toolchain as tc
from .codegen import TimeStats

#: Timings per demand (the shortest is kept), each from the same solver state.
REPEATS = 5
HOST_CFLAGS = ("-std=c99", "-O2")
M4_CFLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-Os", "-ffunction-sections",
             "-fdata-sections")
#: Demands per order by route kind (full run, --quick); the slow settings get a prefix of the same demands.
N_FULL, N_QUICK = 10000, 1000
N_SLOW_FULL, N_SLOW_QUICK = 1000, 200
#: Statuses as the generated OSQP code reports them (osqp_api_constants.h).
OSQP_SOLVED = 1
DAQP_PRIMAL_TOL = 1e-9


@dataclass(frozen=True)
class OsqpSetting:
    """One OSQP code generation: the embedded mode and the settings given to setup()."""

    name: str
    parameters: str  # "vectors" (mode 1: q, l, u updatable, fixed rho) or "matrices" (mode 2: rho adaptation)
    eps_abs: float
    eps_rel: float
    max_iter: int
    slow: bool  # timed on the prefix only
    why: str

    def setup_settings(self) -> dict:
        return {"eps_abs": self.eps_abs, "eps_rel": self.eps_rel, "max_iter": self.max_iter, "verbose": False,
                "polishing": False}  # the embedded code cannot polish (OSQP_EMBEDDED_MODE compiles polish out)


OSQP_SETTINGS = (
    OsqpSetting("defaults, mode 1", "vectors", 1e-3, 1e-3, 4000, False,
                "OSQP's defaults; mode 1 = only vectors updatable, rho fixed at its setup value"),
    OsqpSetting("defaults, mode 2", "matrices", 1e-3, 1e-3, 4000, False,
                "OSQP's defaults with rho adaptation (mode 2 refactors the KKT matrix when rho changes)"),
    OsqpSetting("tight 1e-6, mode 2", "matrices", 1e-6, 1e-6, 4000, True,
                "the accuracy the allocator needs (C = Python to 1e-6 N); no polishing in embedded code"),
)


@dataclass(frozen=True)
class CodeSize:
    """Bytes of the solver's objects (text/data/bss summed over the objects); m4_* None if it did not build."""

    host_text: int
    host_data: int
    host_bss: int
    m4_text: int | None
    m4_data: int | None
    m4_bss: int | None
    m4_error: str = ""
    caller_ram: int = 0  # work arrays the caller must provide (qrqp's w and iw), not in bss
    note: str = ""


@dataclass(frozen=True)
class Iterations:
    median: float
    p99: float
    max: int

    @classmethod
    def of(cls, iterations) -> Iterations:
        it = np.asarray(iterations)
        return cls(float(np.median(it)), float(np.percentile(it, 99)), int(it.max()))


@dataclass(frozen=True)
class RouteRun:
    """One route and setting on one demand order."""

    route: str
    setting: str
    order: str
    demands: int
    time: TimeStats
    iterations: Iterations
    converged: float  # fraction of solves the solver reports converged
    max_error_n: float  # max over demands of max |f - f_ref| [N]
    p99_error_n: float
    max_violation_n: float  # largest breach of G f <= h and the bounds [N]
    max_error_converged_n: float  # max error over the converged solves only (nan if none)
    note: str = ""


@dataclass(frozen=True)
class HarnessOutput:
    """What the C harnesses print, one line a demand: ns status iterations x(12)."""

    seconds: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    forces: np.ndarray

    @classmethod
    def parse(cls, text: str) -> HarnessOutput:
        rows = [line.split() for line in text.splitlines() if line.strip()]
        if not rows or any(len(row) != 15 for row in rows):
            raise ValueError(f"harness output is not 'ns status iterations x(12)' a line: {text[:300]!r}")
        table = np.array([[float(v) for v in row] for row in rows])
        return cls(seconds=table[:, 0] * 1e-9, status=table[:, 1].astype(int), iterations=table[:, 2].astype(int),
                   forces=table[:, 3:])


@dataclass(frozen=True)
class Reference:
    """The QP optimum of each demand (Python daqp, primal_tol 1e-9) and the q vectors the routes get."""

    problem: AllocationQP
    q: np.ndarray  # (n, 12)
    forces: np.ndarray  # (n, 12)
    presolve_gap_n: float = 0.0  # max |QP optimum - make_allocator("qp") forces| (presolve + clipping)

    @classmethod
    def of(cls, wrenches: np.ndarray) -> Reference:
        allocator = make_allocator("qp", backend="daqp", backend_settings={"primal_tol": DAQP_PRIMAL_TOL})
        problem = allocator.problem
        capped = np.clip(wrenches, -allocator.demand_cap, allocator.demand_cap)  # what qp.py solves
        q = capped @ problem.linear_cost_map.T
        forces, gap = [], 0.0
        for w, qi in zip(wrenches, q):
            solution = allocator.backend.solve(qi, problem.lower, problem.upper, None)
            if not solution.solved:
                raise RuntimeError(f"the reference daqp solve failed for demand {w}: {solution.message}")
            forces.append(solution.x)
            gap = max(gap, float(np.abs(allocator.solve_forces(w).forces - solution.x).max()))
        return cls(problem=problem, q=q, forces=np.array(forces), presolve_gap_n=gap)

    def score(self, route: str, setting: str, order: str, out: HarnessOutput, converged, note: str = "") -> RouteRun:
        n = len(out.status)
        errors = np.abs(out.forces - self.forces[:n]).max(axis=1)
        violation = max(self.problem.violation(f) for f in out.forces)
        converged = np.asarray(converged, dtype=bool)
        error_converged = float(errors[converged].max()) if converged.any() else math.nan
        return RouteRun(route=route, setting=setting, order=order, demands=n,
                        time=TimeStats.of(f"{route}, {setting}, {order}", out.seconds),
                        iterations=Iterations.of(out.iterations), converged=float(np.mean(converged)),
                        max_error_n=float(errors.max()), p99_error_n=float(np.percentile(errors, 99)),
                        max_violation_n=float(violation), max_error_converged_n=error_converged, note=note)


def run(command, *, cwd=None, stdin: str | None = None, timeout: float = 600.0, stderr: list | None = None) -> str:
    """Run a build or harness command; raise tc.BuildError with its output when it fails. Its stdout;
    its stderr lines are appended to ``stderr`` when given."""
    result = subprocess.run([str(c) for c in command], cwd=cwd, input=stdin, capture_output=True, text=True,
                            timeout=timeout)
    if result.returncode != 0:
        raise tc.BuildError(f"{' '.join(str(c) for c in command)[:300]} failed ({result.returncode}):\n"
                            f"{result.stdout[-2000:]}\n{result.stderr[-3000:]}")
    if stderr is not None:
        stderr.extend(line for line in result.stderr.splitlines() if line.strip())
    return result.stdout


def object_sizes(objects, size_tool: str) -> tuple[int, int, int]:
    """(text, data, bss) summed over the objects, by the binutils ``size`` given."""
    lines = run([size_tool, *objects]).splitlines()[1:]
    totals = np.array([[int(v) for v in line.split()[:3]] for line in lines]).sum(axis=0)
    return int(totals[0]), int(totals[1]), int(totals[2])


def compile_objects(sources, build: Path, compiler: str, flags, includes) -> list[Path]:
    build.mkdir(parents=True, exist_ok=True)
    objects = []
    for source in sources:
        obj = build / (Path(source).stem + ".o")
        run([compiler, *flags, *(f"-I{i}" for i in includes), "-c", source, "-o", obj])
        objects.append(obj)
    return objects


def code_size(sources, build: Path, includes, *, defines=(), caller_ram: int = 0, note: str = "") -> CodeSize:
    host = object_sizes(compile_objects(sources, build / "host", "cc", (*HOST_CFLAGS, *defines), includes), "size")
    if not tc.have_m4_tools():
        return CodeSize(*host, None, None, None, "arm-none-eabi-gcc not found", caller_ram, note)
    try:
        m4 = object_sizes(compile_objects(sources, build / "m4", "arm-none-eabi-gcc", (*M4_CFLAGS, *defines),
                                          includes), "arm-none-eabi-size")
    except tc.BuildError as error:
        return CodeSize(*host, None, None, None, str(error)[:500], caller_ram, note)
    return CodeSize(*host, *m4, "", caller_ram, note)


def number_lines(rows) -> str:
    return "\n".join(" ".join(repr(float(v)) for v in row) for row in np.atleast_2d(rows)) + "\n"


#: C shared by the harnesses: the demands' q vectors (NX numbers each, whitespace-separated) from stdin.
READ_DEMANDS_C = r"""
#define MAXD 100000
static double q_all[MAXD][NX];

static int read_demands(void) {
    int n = 0, i;
    while (n < MAXD) {
        for (i = 0; i < NX; i++) if (scanf("%lf", &q_all[n][i]) != 1) break;
        if (i < NX) break;
        n++;
    }
    return n;
}
"""


# --- OSQP ------------------------------------------------------------------------------------------

OSQP_HARNESS = r"""
/* Per demand (12 q values a line on stdin): osqp_update_data_vec(q) + osqp_solve timed together, the
 * shortest of REPEATS shots, each from the state the demand started from (x, z, y, rho restored untimed). */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "osqp.h"
#include "types.h"
#include "algebra_impl.h"
#include "workspace.h"

#define NX 12
""" + READ_DEMANDS_C + r"""
int main(int argc, char **argv) {
    const int repeats = argc > 1 ? atoi(argv[1]) : 1;
    OSQPWorkspace *work = solver.work;
    const OSQPInt m = work->data->m;
    OSQPFloat *x0 = malloc(sizeof(OSQPFloat) * NX), *z0 = malloc(sizeof(OSQPFloat) * m), *y0 = malloc(sizeof(OSQPFloat) * m);
    const int n = read_demands();
    int d, r, i, k;
    for (d = 0; d < n; d++) {
        long best = -1;
        int status = 0, iterations = 0, replay_ok = 1;
        OSQPFloat rho0 = solver.settings->rho;
        memcpy(x0, work->x->values, sizeof(OSQPFloat) * NX);
        memcpy(z0, work->z->values, sizeof(OSQPFloat) * m);
        memcpy(y0, work->y->values, sizeof(OSQPFloat) * m);
        for (r = 0; r < repeats; r++) {
            struct timespec t0, t1;
            long ns;
            if (r > 0) {
#if OSQP_EMBEDDED_MODE != 1
                if (solver.settings->rho != rho0) osqp_update_rho(&solver, rho0);
#endif
                memcpy(work->x->values, x0, sizeof(OSQPFloat) * NX);
                memcpy(work->z->values, z0, sizeof(OSQPFloat) * m);
                memcpy(work->y->values, y0, sizeof(OSQPFloat) * m);
            }
            clock_gettime(CLOCK_MONOTONIC, &t0);
            osqp_update_data_vec(&solver, q_all[d], OSQP_NULL, OSQP_NULL);
            osqp_solve(&solver);
            clock_gettime(CLOCK_MONOTONIC, &t1);
            ns = (long)(t1.tv_sec - t0.tv_sec) * 1000000000L + (long)(t1.tv_nsec - t0.tv_nsec);
            if (best < 0 || ns < best) best = ns;
            if (r > 0 && (solver.info->iter != iterations || solver.info->status_val != status)) replay_ok = 0;
            status = (int)solver.info->status_val;
            iterations = (int)solver.info->iter;
        }
        if (!replay_ok) fprintf(stderr, "replay differs at demand %d\n", d);
        printf("%ld %d %d", best, status, iterations);
        for (k = 0; k < NX; k++) printf(" %.17g", solver.solution->x[k]);
        printf("\n");
    }
    return 0;
}
"""


#: Settings OSQP's setup() filled in (written into the generated workspace), reported per setting.
OSQP_REPORTED_SETTINGS = ("rho", "sigma", "alpha", "scaling", "adaptive_rho", "adaptive_rho_interval",
                          "check_termination", "warm_starting", "max_iter", "eps_abs", "eps_rel")


def osqp_project(problem: AllocationQP, setting: OsqpSetting, folder: Path) -> tuple[Path, dict]:
    """OSQP's embedded code for the allocation QP with ``setting``, plus the timing harness, built -O2."""
    import osqp
    import scipy.sparse as sparse

    m = problem.G.shape[0]
    constraints = sparse.vstack([sparse.csc_matrix(problem.G), sparse.eye(problem.P.shape[0])]).tocsc()
    lower = np.concatenate([np.full(m, -np.inf), problem.lower])
    upper = np.concatenate([problem.h, problem.upper])
    solver = osqp.OSQP()
    solver.setup(sparse.triu(sparse.csc_matrix(problem.P)).tocsc(), np.zeros(problem.P.shape[0]), constraints,
                 lower, upper, **setting.setup_settings())
    solver.codegen(str(folder), parameters=setting.parameters, extension_name=None, force_rewrite=True)
    used = {name: getattr(solver.settings, name) for name in OSQP_REPORTED_SETTINGS}
    (folder / "bench_routes.c").write_text(OSQP_HARNESS)
    includes = (folder / "inc" / "public", folder / "inc" / "private", folder)
    sources = sorted((folder / "src").glob("*.c")) + [folder / "workspace.c"]
    run(["cc", *HOST_CFLAGS, *(f"-I{i}" for i in includes), folder / "bench_routes.c", *sources, "-lm",
         "-o", folder / "bench_routes"])
    return folder, used


def osqp_runs(problem, setting: OsqpSetting, folder: Path, references: dict,
              lengths: dict) -> tuple[list, CodeSize, dict]:
    project, used = osqp_project(problem, setting, folder)
    runs = []
    for order, reference in references.items():
        n = lengths[order]
        replay_errors: list[str] = []
        out = HarnessOutput.parse(run([project / "bench_routes", REPEATS], stdin=number_lines(reference.q[:n]),
                                      stderr=replay_errors))
        runs.append(reference.score("OSQP codegen", setting.name, order, out, out.status == OSQP_SOLVED,
                                    note=f"eps_abs = eps_rel = {setting.eps_abs:g}, max_iter {setting.max_iter}, "
                                         f"{setting.parameters}; repeats that did not replay the first shot's "
                                         f"iterations: {len(replay_errors)} demands"))
    includes = (folder / "inc" / "public", folder / "inc" / "private", folder)
    sources = sorted((folder / "src").glob("*.c")) + [folder / "workspace.c"]
    size = code_size(sources, folder / "size", includes,
                     note="src/*.c + workspace.c (the problem's data and the static workspace, double)")
    return runs, size, used


# --- CasADi qrqp -----------------------------------------------------------------------------------

QRQP_HARNESS = r"""
/* Per demand (12 q values a line on stdin): one call of the generated qrqp function, the shortest of
 * REPEATS shots with the same inputs (the function keeps no state: the warm start is an input). */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "qrqp_alloc.h"
#include "qrqp_data.h"

extern long long qrqp_last_iterations;
""" + READ_DEMANDS_C + r"""static casadi_real w[qrqp_alloc_SZ_W];
static casadi_int iw[qrqp_alloc_SZ_IW];

int main(int argc, char **argv) {
    const int repeats = argc > 1 ? atoi(argv[1]) : 1;
    const int warm = argc > 2 ? atoi(argv[2]) : 1;
    static casadi_real x[NX], lam_x[NX], lam_a[NA], cost;
    const int n = read_demands();
    int d, r, i, flag = 0;
    for (d = 0; d < n; d++) {
        long best = -1;
        for (r = 0; r < repeats; r++) {
            static casadi_real x_out[NX], lam_x_out[NX], lam_a_out[NA];
            const casadi_real *arg[qrqp_alloc_SZ_ARG] = {H_NZ, q_all[d], A_NZ, LBA, UBA, LBX, UBX,
                                                         (warm && d > 0) ? x : 0, (warm && d > 0) ? lam_x : 0,
                                                         (warm && d > 0) ? lam_a : 0, 0, 0};
            casadi_real *res[qrqp_alloc_SZ_RES] = {x_out, &cost, lam_a_out, lam_x_out};
            struct timespec t0, t1;
            long ns;
            clock_gettime(CLOCK_MONOTONIC, &t0);
            flag = qrqp_alloc(arg, res, iw, w, 0);
            clock_gettime(CLOCK_MONOTONIC, &t1);
            ns = (long)(t1.tv_sec - t0.tv_sec) * 1000000000L + (long)(t1.tv_nsec - t0.tv_nsec);
            if (best < 0 || ns < best) best = ns;
            if (r == repeats - 1) {
                for (i = 0; i < NX; i++) { x[i] = x_out[i]; lam_x[i] = lam_x_out[i]; }
                for (i = 0; i < NA; i++) lam_a[i] = lam_a_out[i];
            }
        }
        printf("%ld %d %lld", best, flag, qrqp_last_iterations);
        for (i = 0; i < NX; i++) printf(" %.17g", x[i]);
        printf("\n");
    }
    return 0;
}
"""
#: The one line added to the generated C: its iteration count, otherwise kept in a local, into a global.
QRQP_ITERATION_HOOK = ("  d_qp.iter_count = d.iter;\n", "  d_qp.iter_count = d.iter;\n  qrqp_last_iterations = d.iter;\n")


def c_array(name: str, values, c_type: str = "casadi_real") -> str:
    flat = [("-INFINITY" if v < 0 else "INFINITY") if math.isinf(v) else repr(float(v)) for v in np.ravel(values)]
    return f"static const {c_type} {name}[{len(flat)}] = {{{', '.join(flat)}}};\n"


def qrqp_project(problem: AllocationQP, folder: Path) -> tuple[Path, int]:
    """qrqp's generated C for the QP (sparsity of P and G), the timing harness; returns the folder and
    the bytes of work arrays (w, iw) a caller has to provide."""
    import casadi
    import scipy.sparse as sparse

    folder.mkdir(parents=True, exist_ok=True)
    hessian = casadi.DM(sparse.csc_matrix(problem.P))
    constraints = casadi.DM(sparse.csc_matrix(problem.G))
    solver = casadi.conic("qrqp_alloc", "qrqp", {"h": hessian.sparsity(), "a": constraints.sparsity()},
                          {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False})
    generator = casadi.CodeGenerator("qrqp_alloc.c", {"with_header": True})
    generator.add(solver)
    generator.generate(f"{folder}/")  # the prefix of the written files' paths
    source = (folder / "qrqp_alloc.c").read_text()
    if source.count(QRQP_ITERATION_HOOK[0]) != 1:
        raise RuntimeError("the generated qrqp C has no single 'd_qp.iter_count = d.iter;': CasADi changed, "
                           "update QRQP_ITERATION_HOOK")
    source = source.replace(QRQP_ITERATION_HOOK[0], QRQP_ITERATION_HOOK[1])
    (folder / "qrqp_alloc.c").write_text("long long qrqp_last_iterations;\n" + source)
    m = problem.G.shape[0]
    data = ["#include <math.h>\n", f"#define NX {problem.P.shape[0]}\n#define NA {m}\n",
            c_array("H_NZ", hessian.nonzeros()), c_array("A_NZ", constraints.nonzeros()),
            c_array("LBA", np.full(m, -np.inf)), c_array("UBA", problem.h),
            c_array("LBX", problem.lower), c_array("UBX", problem.upper)]
    (folder / "qrqp_data.h").write_text("".join(data))
    (folder / "bench_routes.c").write_text(QRQP_HARNESS)
    run(["cc", *HOST_CFLAGS, f"-I{folder}", folder / "bench_routes.c", folder / "qrqp_alloc.c", "-lm",
         "-o", folder / "bench_routes"], timeout=900)
    caller_ram = solver.sz_w() * 8 + solver.sz_iw() * 8  # casadi_real double, casadi_int long long
    return folder, caller_ram


def qrqp_runs(problem, folder: Path, references: dict, lengths: dict) -> tuple[list, CodeSize]:
    project, caller_ram = qrqp_project(problem, folder)
    runs = []
    for warm in (True, False):
        for order, reference in references.items():
            n = lengths[order]
            out = HarnessOutput.parse(run([project / "bench_routes", REPEATS, int(warm)],
                                          stdin=number_lines(reference.q[:n])))
            runs.append(reference.score("CasADi qrqp codegen", "warm" if warm else "cold", order, out, out.status == 0,
                                        note="defaults (constr_viol_tol = dual_inf_tol = 1e-8, max_iter 1000); "
                                             + ("previous x, lam_x, lam_a as the start" if warm else "no start")))
    size = code_size([project / "qrqp_alloc.c"], folder / "size", (project,), caller_ram=caller_ram,
                     note="qrqp_alloc.c (the QP's sparsity patterns in it; casadi_int = long long)")
    return runs, size


# --- the chosen route: the generated DAQP project ---------------------------------------------------

def daqp_runs(folder: Path, wrenches_by_order: dict, references: dict) -> tuple[list, CodeSize, dict]:
    folder.mkdir(exist_ok=True)  # the generator creates its own folder, never a missing parent
    project = generate_allocator(folder / "double")
    tc.make(project.path, "bench", "host")
    runs = []
    for order, wrenches in wrenches_by_order.items():
        seconds, _, statuses = tc.time_host(project.path, wrenches, repeats=REPEATS)
        harness = tc.run_harness(project.path, wrenches)
        out = HarnessOutput(seconds=seconds, status=statuses, iterations=harness.iterations, forces=harness.forces)
        presolved = float(np.mean(harness.iterations == 0))
        runs.append(references[order].score(
            "generated DAQP project (chosen)", "default build", order, out, statuses != 2,
            note=f"whole flexbee_alloc timed (presolve + QP + clipping + mixer); {presolved:.0%} of the demands "
                 "answered by the presolve (0 iterations); converged = status ok or degraded (not fallback)"))
    host_objects = sorted((project.path / "build" / "host").rglob("*.o"))
    host = object_sizes(host_objects, "size")
    extra = {}
    if tc.have_m4_tools():
        m4_project = generate_allocator(folder / "float32", float32=True)
        tc.make(m4_project.path, "m4")
        harness_dir = m4_project.path / "build" / "m4" / "m4"  # start-up, harness, probes: not the allocator
        m4_objects = [p for p in sorted((m4_project.path / "build" / "m4").rglob("*.o")) if p.parent != harness_dir]
        m4 = object_sizes(m4_objects, "arm-none-eabi-size")
        probe = tc.m4_size(m4_project.path)
        extra = {"m4_allocator_flash": probe.allocator_flash, "m4_allocator_ram": probe.allocator_ram}
        size = CodeSize(*host, *m4, note=("all library objects (flexbee_alloc + tables + DAQP core), host double, "
                                          "M4F float32 interface / double solver, -Os as the project's Makefile "
                                          "(-ffp-contract=off -fstack-usage too); linked size probe: "
                                          f"{probe.allocator_flash} B flash, {probe.allocator_ram} B RAM"))
    else:
        size = CodeSize(*host, None, None, None, "arm-none-eabi-gcc not found")
    return runs, size, extra


def main(quick: bool = False, out: Path | str = "benchmarks/results", seed: int = 0) -> int:
    n = N_QUICK if quick else N_FULL
    n_slow = N_SLOW_QUICK if quick else N_SLOW_FULL
    orders = codegen_orders(n, seed)
    references = {order: Reference.of(wrenches) for order, wrenches in orders.items()}
    problem = references["box"].problem
    full = {order: n for order in orders}
    prefix = {order: n_slow for order in orders}
    runs: list[RouteRun] = []
    sizes: dict[str, CodeSize] = {}
    osqp_used: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        chosen, sizes["generated DAQP project (chosen)"], daqp_m4 = daqp_runs(tmp / "daqp", orders, references)
        runs += chosen
        for i, setting in enumerate(OSQP_SETTINGS):
            setting_runs, size, osqp_used[setting.name] = osqp_runs(problem, setting, tmp / f"osqp_{i}", references,
                                                                    prefix if setting.slow else full)
            runs += setting_runs
            sizes[f"OSQP codegen, {setting.parameters}"] = size
        qrqp, sizes["CasADi qrqp codegen"] = qrqp_runs(problem, tmp / "qrqp", references, prefix)
        runs += qrqp
    report = {
        "demands": n, "prefix_demands": n_slow, "seed": seed, "repeats": REPEATS,
        "problem": {"facets": problem.facets, "cap_rings": problem.cap_rings, "variables": int(problem.P.shape[0]),
                    "polytope_rows": int(problem.G.shape[0])},
        "reference": f"Python daqp back-end, primal_tol {DAQP_PRIMAL_TOL:g}, QP optimum (no presolve, no clipping)",
        "reference_presolve_gap_n": max(r.presolve_gap_n for r in references.values()),
        "osqp_settings": [asdict(s) for s in OSQP_SETTINGS],
        "osqp_settings_in_generated_code": osqp_used,
        "runs": [asdict(r) for r in runs],
        "sizes": {name: asdict(s) for name, s in sizes.items()},
        "daqp_m4_probe": daqp_m4,
    }
    write_report(out, "codegen_routes", report, markdown(report))
    return 0


def markdown(report: dict) -> str:
    p = report["problem"]
    lines = [f"Code-generation routes on the allocation QP ({p['variables']} forces, {p['polytope_rows']} polytope rows "
             f"+ bounds; {p['facets']} facets / {p['cap_rings']} cap rings). Host time inside C, -O2, each demand's "
             f"shortest of {report['repeats']} shots from the same solver state; demands: {report['demands']} per "
             f"order (seed {report['seed']}), the slow settings the first {report['prefix_demands']}. Error: max "
             f"|f - f_ref| against {report['reference']}; violation: largest breach of G f <= h and the bounds.", "",
             "| route | setting | order | demands | median us | p99 us | max us | iterations median / p99 / max "
             "| converged | max error N | p99 error N | max error N, converged only | max violation N |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in report["runs"]:
        t, it = r["time"], r["iterations"]
        lines.append(f"| {r['route']} | {r['setting']} | {r['order']} | {r['demands']} | {t['median_us']:.2f} | "
                     f"{t['p99_us']:.2f} | {t['max_us']:.1f} | {it['median']:.0f} / {it['p99']:.0f} / {it['max']} | "
                     f"{r['converged']:.4f} | {r['max_error_n']:.1e} | {r['p99_error_n']:.1e} | "
                     f"{r['max_error_converged_n']:.1e} | "
                     f"{r['max_violation_n']:.1e} |")
    lines += ["", "Code size [bytes] (text / data / bss summed over the solver's objects; objects only, not linked):",
              "", "| route | host -O2 text | data | bss | M4F -Os text | data | bss | M4F flash (text + data) "
              "| M4F RAM (data + bss + caller's work arrays) | note |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for name, s in report["sizes"].items():
        m4 = (f"{s['m4_text']} | {s['m4_data']} | {s['m4_bss']} | {s['m4_text'] + s['m4_data']} | "
              f"{s['m4_data'] + s['m4_bss'] + s['caller_ram']}" if s["m4_text"] is not None
              else f"did not build: {s['m4_error'][:80]} | - | - | - | -")
        lines.append(f"| {name} | {s['host_text']} | {s['host_data']} | {s['host_bss']} | {m4} | {s['note']} |")
    lines += ["", "Notes: " + "; ".join(sorted({f"{r['route']} ({r['setting']}): {r['note']}" for r in report['runs']})),
              "OSQP settings in the generated code: " + "; ".join(
                  f"{name}: " + ", ".join(f"{k} {v}" for k, v in used.items())
                  for name, used in report["osqp_settings_in_generated_code"].items()),
              f"Reference check: max |QP optimum - make_allocator('qp') forces| = {report['reference_presolve_gap_n']:.1e} N "
              "(the presolve's A+ w and the clipping)."]
    return "\n".join(lines) + "\n"
