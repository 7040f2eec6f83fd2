"""Write the self-contained C99 allocator project: ``generate_allocator(out_dir, params, ...)``.

The project (see its README.md) is the fixed C of ``templates/`` (logic, harnesses, Makefile,
Cortex-M4F start-up), the vendored DAQP core of ``vendor/daqp`` (with its MIT license), and two
generated files: ``flexbee_alloc.h`` (the contract; ``flexbee_real`` is ``double`` or ``float``)
and ``flexbee_alloc_data.{h,c}`` (the numbers of :class:`~flexbee_opt.codegen.tables.AllocatorTables`).
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..analysis.attainable import hover_wrench
from ..analysis.demand_sets import BOX_HALF_WIDTH, box_demands
from ..allocation.qp import INSIDE_TOLERANCE as QP_INSIDE_TOLERANCE
from ..allocation.qp_hierarchy import (NEAR_MISS_FINE_GAIN, NEAR_MISS_FINE_PASSES, NEAR_MISS_GAIN, NEAR_MISS_PASSES,
                                       NEAR_MISS_REACH, NEAR_MISS_STEP, SOFT_RHO)
from ..allocation.qp_problem import ALONG_SHARE_OF_THRUST, BISECTION_STEPS, RADIAL_SHARE
from ..params import FlexbeeParams
from .output import MANIFEST_NAME, OutputLocationError, check_output_folder, read_manifest, write_files
from .tables import DEFAULT_ITERATION_LIMIT, AllocatorTables

PACKAGE_DIR = Path(__file__).resolve().parent
TEMPLATES = PACKAGE_DIR / "templates"
VENDOR_DAQP = PACKAGE_DIR / "vendor" / "daqp"
#: ``qp``: the constrained QP allocator (qp.py); ``pinv``: the paper's pseudo-inverse (pinv.py) behind the
#: same header contract, so both can be compared on the target.
METHODS = ("qp", "pinv")
#: Rows per nozzle of the pinv start (the most violated ones).
PINV_START_ROWS = 1
#: The warm start keeps the last working set when no nozzle's unconstrained force A+ w moved more than
#: this [N] since the last solve (about the polytope's shortest edge at the default 16 facets / 5 rings;
#: the iterations are the same from 0.25 to 5 N on both demand orders, docs/codegen.md).
DEFAULT_WARM_RADIUS = 0.5


@dataclass(frozen=True)
class PolytopeProfile:
    """A named (facets, cap_rings) of the QP's inner polytope; the Python qp takes the same options."""

    name: str
    facets: int
    cap_rings: int
    why: str

    def options(self) -> dict:
        """Keyword options for ``make_allocator("qp", ...)`` and :func:`generate_allocator`."""
        return {"facets": self.facets, "cap_rings": self.cap_rings}


#: ``default``: the Python qp's defaults. ``embedded``: the largest sweep configuration whose float32
#: Cortex-M4F build fits 64 KB flash and 8 KB RAM (benchmarks/results/codegen.md, docs/codegen.md).
PROFILES = {
    "default": PolytopeProfile("default", 16, 5, "the Python qp's defaults (99.1 percent of the attainable demands met)"),
    "embedded": PolytopeProfile("embedded", 16, 4, "fits a 64 KB flash / 8 KB RAM Cortex-M4F budget"),
}
EMBEDDED_PROFILE = PROFILES["embedded"].options()
#: Files copied from templates/ as they are, or with @NAME@ placeholders filled in.
TEMPLATE_FILES = ("flexbee_alloc.h", "flexbee_alloc.c", "structured_m.h", "generated_m.h", "Makefile", "README.md",
                  "harness/main_host.c", "harness/bench_host.c", "harness/print_result.h", "m4/startup.c",
                  "m4/mps2_an386.ld", "m4/main_m4.c", "m4/count_m4.c", "m4/size_probe.c", "m4/empty_probe.c")
#: A previous command counts as inside the QP's polytope (so the rate box applies) within this [N]:
#: the Python qp's in double, the float round-off of |f| in float32.
INSIDE_TOLERANCE = {False: QP_INSIDE_TOLERANCE, True: 1e-5}
#: Calls per seeded set of the instruction counters (make run-m4-count / run-m7-count, issue 15 contract).
COUNT_CALLS = 300
#: Length of the controller-like walk whose last COUNT_CALLS demands are counted (its start, near hover,
#: is answered by the presolve; the last stretch has wandered to where limits are active).
COUNT_WALK_LENGTH = 10_000
#: Step of that walk per call, relative to the demand box's half-widths (as flexbee bench codegen's walk).
COUNT_WALK_STEP = 0.01
#: Demands of the M4F harness unless the caller writes others (write_demo_demands).
DEFAULT_DEMO_WRENCHES = (
    (0.0, 0.0, 11.76, 0.0, 0.0, 0.0),  # hover
    (2.0, -1.0, 12.0, 0.05, -0.03, 0.02),  # inside the attainable set
    (0.0, 0.0, 12.0, 0.0, 0.0, 0.5),  # large yaw moment: limits active
    (12.0, 0.0, 12.0, 0.3, 0.0, 0.0),  # unattainable: degraded along the priorities
    (0.0, 0.0, 40.0, 0.0, 0.0, 0.0),  # more thrust than four fans give
    (math.nan, 0.0, 12.0, 0.0, 0.0, 0.0),  # invalid input
)


@dataclass(frozen=True)
class GeneratedProject:
    """A generated project: where it is, what it was generated from, its files."""

    path: Path
    tables: AllocatorTables
    method: str
    priorities: str
    warm_start: bool
    pinv_start: bool
    warm_radius: float
    files: tuple[str, ...]

    @property
    def float32(self) -> bool:
        return self.tables.float32


def generate_allocator(out_dir, params: FlexbeeParams | None = None, *, method: str = "qp", float32: bool = False,
                       iter_limit: int = DEFAULT_ITERATION_LIMIT, warm_start: bool = True,
                       pinv_start: bool = False, warm_radius: float = DEFAULT_WARM_RADIUS, force: bool = False,
                       count_seed: int = 0, priorities: str = "weighted", dt: float | None = None,
                       **qp_options) -> GeneratedProject:
    """Write the project into ``out_dir`` (created if its parent exists; see :mod:`.output`).

    The folder must be empty, new, or generated before (it holds our manifest): the generated files
    are then overwritten and nothing else is touched. ``force``: also write into a non-empty folder
    we did not generate (overwriting files of the same names). ``/`` and home folders are refused.

    ``qp_options`` are the problem options of the Python ``qp`` allocator (``weights``,
    ``regularisation``, ``facets``, ``cap_rings``): pass the same ones to compare with it.
    ``warm_start``: start each solve from the last one's working set (a controller's consecutive
    demands are close) when no nozzle's unconstrained force A+ w moved more than ``warm_radius`` [N]
    since the last solve (``math.inf``: always); False gives a history-free cold start. ``pinv_start``: instead start each
    solve from the rows the unconstrained answer A+ w violates most (one per nozzle, plus breached
    thrust floors; history-free; overrides ``warm_start``; measured in docs/codegen.md).
    """
    if not isinstance(warm_start, bool):
        raise ValueError(f"warm_start must be True or False, got {warm_start!r}")
    if not isinstance(pinv_start, bool):
        raise ValueError(f"pinv_start must be True or False, got {pinv_start!r}")
    if isinstance(warm_radius, bool) or not isinstance(warm_radius, (int, float)) or not warm_radius > 0:
        raise ValueError(f"warm_radius must be a positive number of newtons (math.inf: always warm), got {warm_radius!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    names = project_file_names()
    out = check_output_folder(out_dir, names, force=force)  # before anything is computed
    params = params if params is not None else FlexbeeParams()
    tables = AllocatorTables.from_params(params, float32=float32, iter_limit=iter_limit, priorities=priorities,
                                         dt=dt, **qp_options)
    replacements = {
        "@REAL@": "float" if float32 else "double",
        "@FLOAT32_DEFINE@": "#define FLEXBEE_ALLOC_FLOAT32 1" if float32 else "/* double precision build */",
        "@PRINT_DIGITS@": "9" if float32 else "17",
        "@PRECISION@": "float32" if float32 else "double",
        # the solver core is single precision for the float32 build of the exact levels, else double: the
        # weighted QP (cond P ~4e8) and the hierarchy's soft rows at rho 1e-4 fail in float (docs/codegen.md)
        "@PRECISION_FLAGS@": "-DDAQP_SINGLE_PRECISION" if tables.single_precision_core else "",
        # the single-precision core at -O2 on the Cortex-M: 17 % fewer instructions a call for 5 KB of
        # flash (docs/codegen.md); the double cores stay -Os (the weighted embedded profile's 64 KB)
        "@M4_SOLVER_OPT@": "-O2" if tables.single_precision_core else "",
        "@METHOD@": method,
        "@ITER_LIMIT@": str(tables.settings.iter_limit),
        "@PARAMS_SUMMARY@": params_summary(params),
        "@N_CONSTRAINTS@": str(tables.n_constraints),
        "@POLYTOPE@": (f"facets={tables.problem.facets}, cap_rings={tables.problem.cap_rings}, "
                       + (f"weights={tuple(float(w) for w in tables.problem.weights)}, "
                          f"regularisation={tables.problem.regularisation:g}" if tables.hierarchy is None
                          else f"priorities={priorities} (moments, Fz, Fx/Fy)")),
    }
    contents: dict[str, bytes] = {}
    for name in TEMPLATE_FILES:
        text = (TEMPLATES / name).read_text()
        for key, value in replacements.items():
            text = text.replace(key, value)
        contents[name] = text.encode()
    for source in sorted(VENDOR_DAQP.iterdir()):
        if source.is_file():
            contents[f"daqp/{source.name}"] = source.read_bytes()
    contents["flexbee_alloc_data.h"] = data_header(tables, warm_start and not pinv_start, pinv_start,
                                                   float(warm_radius), method).encode()
    contents["flexbee_alloc_data.c"] = data_source(tables).encode()
    contents.update(demo_demand_files(DEFAULT_DEMO_WRENCHES))
    contents.update(count_set_files(params, count_seed))
    if set(contents) != set(names):  # a template added without project_file_names(): a bug here, not bad input
        raise RuntimeError(f"project_file_names() is out of date: {sorted(set(contents) ^ set(names))}")
    write_files(out, contents, {"method": method, "precision": "float32" if float32 else "double",
                                "priorities": priorities,
                                "solver_core": "float" if tables.single_precision_core else "double", "dt": dt,
                                "parameters": params_summary(params), "polytope": replacements["@POLYTOPE@"]})
    files = list(contents)
    return GeneratedProject(path=out, tables=tables, method=method, priorities=priorities, warm_start=warm_start and not pinv_start,
                            pinv_start=pinv_start, warm_radius=float(warm_radius), files=tuple(files))


def project_file_names() -> tuple[str, ...]:
    """Relative paths of every file of a generated project (checked against the folder before generating)."""
    daqp = tuple(f"daqp/{p.name}" for p in sorted(VENDOR_DAQP.iterdir()) if p.is_file())
    return TEMPLATE_FILES + daqp + ("flexbee_alloc_data.h", "flexbee_alloc_data.c", "m4/demands.h", "m4/demands.c",
                                    "m4/count_sets.h", "m4/count_sets.c")


def params_summary(params: FlexbeeParams) -> str:
    keys = ("mass", "arm_length", "alpha_max", "thrust_min", "thrust_max", "thrust_coefficient", "nozzle_length")
    return ", ".join(f"{key}={getattr(params, key):.6g}" for key in keys)


def c_number(value: float) -> str:
    """A C literal that converts back to exactly ``value`` (NAN and INFINITY from math.h)."""
    if math.isnan(value):
        return "NAN"
    if math.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    text = repr(float(value))
    return text if ("e" in text or "." in text) else text + ".0"


def c_array(name: str, values, c_type: str = "flexbee_real", per_line: int = 6) -> str:
    flat = np.asarray(values, dtype=float).reshape(-1)
    lines = []
    for start in range(0, len(flat), per_line):
        lines.append("    " + ", ".join(c_number(v) for v in flat[start:start + per_line]) + ",")
    return f"const {c_type} {name}[{len(flat)}] = {{\n" + "\n".join(lines) + "\n};\n"


#: (C name, AllocatorTables attribute, C type) of the arrays in flexbee_alloc_data.c. The solver's
#: tables are DAQP's c_float (double), the rest flexbee_real (double, or float with --float32).
ARRAYS = (
    ("fb_M", "M", "c_float"), ("fb_scaling", "scaling", "c_float"),
    ("fb_Rinv", "Rinv_packed", "c_float"), ("fb_V", "V", "c_float"),
    ("fb_facet_directions", "sector.directions", "c_float"), ("fb_group_radial", "sector.radial", "c_float"),
    ("fb_group_vertical", "sector.vertical", "c_float"), ("fb_group_rhs", "sector.rhs", "c_float"),
    ("fb_pinv", "pseudo_inverse", "flexbee_real"), ("fb_A", "A", "flexbee_real"),
    ("fb_nozzle_rows", "nozzle_rows", "flexbee_real"), ("fb_nozzle_rhs", "nozzle_rhs", "flexbee_real"),
    ("fb_lower", "lower", "flexbee_real"), ("fb_upper", "upper", "flexbee_real"),
    ("fb_rope_blocks", "rope_blocks", "flexbee_real"), ("fb_demand_cap", "demand_cap", "flexbee_real"),
)


def generated_rows(tables: AllocatorTables) -> bool:
    """Whether the core generates M's rows (generated_m.h) instead of reading a stored M: for the priority
    levels (identity Hessian: M is the scaled constraint rows) in the float32 builds, the ones for a
    single-precision FPU, where flash is short (M4F allocator flash of the float levels build 43 696 ->
    26 228 B); the double builds keep the stored rows (the generated ones cost ~15 % more instructions)."""
    return tables.hierarchy is not None and tables.float32


def stored_arrays(tables: AllocatorTables) -> tuple:
    """ARRAYS without M where the core generates its rows."""
    return tuple(a for a in ARRAYS if not (a[0] == "fb_M" and generated_rows(tables)))


def data_header(tables: AllocatorTables, warm_start: bool, pinv_start: bool = False,
                warm_radius: float = DEFAULT_WARM_RADIUS, method: str = "qp") -> str:
    s = tables.settings
    scalars = {
        "FB_METHOD_PINV": str(int(method == "pinv")),
        "FB_HIERARCHY": str(int(tables.hierarchy is not None)),
        "FB_EXACT_LEVELS": str(int(tables.hierarchy is not None and tables.hierarchy.exact)),
        # M's rows generated by the core (generated_m.h) instead of stored: the levels' identity Hessian
        "FB_GENERATED_M": str(int(generated_rows(tables))),
        # a start that begins with the wrench rows copies their LDL', formed here (flexbee_alloc.c)
        "FB_WRENCH_BLOCK_START": str(int(generated_rows(tables) and wrench_factor(tables) is not None)),
        # DAQP's working-set capacity: n + 1, one more per soft row (the hierarchy's 6 wrench rows)
        "FB_WS_MAX": str(tables.M.shape[1] + 1 + (6 if tables.hierarchy is not None else 0)),
        "FB_RATE_LIMITS": str(int(tables.rate_limits is not None)),
        "FB_BISECTION_STEPS": str(BISECTION_STEPS),
        "FB_NC_HARD": str(4 * tables.nozzle_rows.shape[0] + 4),
        "FB_WARM_START": str(int(warm_start)), "FB_PINV_START": str(int(pinv_start)),
        "FB_PINV_START_ROWS": str(PINV_START_ROWS),
        "FB_N": str(tables.M.shape[1]), "FB_NC": str(tables.n_constraints),
        "FB_ROWS_PER_NOZZLE": str(tables.nozzle_rows.shape[0]),
        "FB_FACETS": str(tables.problem.facets), "FB_ROW_GROUPS": str(tables.problem.cap_rings + 1),
        "FB_PRIMAL_TOL": c_number(s.primal_tol), "FB_DUAL_TOL": c_number(s.dual_tol),
        "FB_ZERO_TOL": c_number(s.zero_tol), "FB_PIVOT_TOL": c_number(s.pivot_tol),
        "FB_PROGRESS_TOL": c_number(s.progress_tol), "FB_CYCLE_TOL": str(s.cycle_tol),
        "FB_SING_TOL": c_number(s.sing_tol), "FB_REFACTOR_TOL": c_number(s.refactor_tol),
    }
    reals = {
        "FB_NOZZLE_LENGTH": tables.nozzle_length, "FB_REEL_RADIUS": tables.reel_radius,
        "FB_SQRT_THRUST_COEFFICIENT": tables.sqrt_thrust_coefficient, "FB_ALPHA_MAX": tables.alpha_max,
        "FB_TAN_ALPHA_MAX": tables.tan_alpha_max, "FB_THRUST_MIN": tables.thrust_min,
        "FB_THRUST_MAX": tables.thrust_max, "FB_HOVER_THRUST": tables.hover_thrust_per_nozzle,
        "FB_STRAIGHT_TOLERANCE": tables.straight_tolerance, "FB_ATTAINED_TOLERANCE": tables.attained_tolerance,
        "FB_PREVIOUS_TOLERANCE": tables.previous_tolerance, "FB_WARM_RADIUS": warm_radius,
        "FB_NO_THRUST": tables.no_thrust, "FB_SERVO_TRAVEL": tables.servo_travel,
        "FB_SIN_ALPHA_MAX": math.sin(tables.alpha_max), "FB_COS_ALPHA_MAX": math.cos(tables.alpha_max),
        # rate box (qp_problem.nozzle_rate_half_widths), when generated with dt
        "FB_THRUST_STEP": 0.0 if tables.rate_limits is None else tables.rate_limits.thrust_step,
        "FB_TAN_TURN": math.tan(tables.rate_turn), "FB_RADIAL_SHARE": RADIAL_SHARE,
        "FB_ALONG_SHARE": ALONG_SHARE_OF_THRUST, "FB_INSIDE_TOLERANCE": INSIDE_TOLERANCE[tables.float32],
    }
    lines = ["/* flexbee_alloc_data.h: generated numbers (do not edit; regenerate with flexbee codegen). */",
             "#ifndef FLEXBEE_ALLOC_DATA_H", "#define FLEXBEE_ALLOC_DATA_H", "", '#include "flexbee_alloc.h"',
             '#include "types.h"', '#include "constants.h"', ""]
    lines += [f"#define {key} {value}" for key, value in scalars.items()]
    lines += [f"#define {key} ((flexbee_real){c_number(value)})" for key, value in reals.items()]
    # the thrust floors' right-hand side -T_min of -f_z <= -T_min, in the solver's type
    lines.append(f"#define FB_FLOOR_RHS ((c_float){c_number(float(tables.ldp_rhs[-1]))})")
    if tables.hierarchy is not None:
        h = tables.hierarchy
        lines += [f"#define FB_LEVELS {len(h.level_sizes)}", f"#define FB_SOFT_RHO ((c_float){c_number(h.soft_rho)})",
                  f"#define FB_SLAB ((c_float){c_number(h.slab)})",
                  f"#define FB_MET_SLAB ((c_float){c_number(h.met_slab)})",
                  f"#define FB_NEAR_MISS_GAIN ((c_float){c_number(NEAR_MISS_GAIN)})",
                  f"#define FB_RHO_MIN ((c_float){c_number(SOFT_RHO)})",
                  f"#define FB_NEAR_MISS_PASSES {NEAR_MISS_PASSES}",
                  f"#define FB_FORCE_NORM_MAX_SQ ((c_float){c_number(4 * tables.thrust_max ** 2)})",
                  f"#define FB_DEMAND_SCALE ((c_float){c_number(h.demand_scale)})",
                  f"#define FB_NEAR_MISS_STEP ((c_float){c_number(NEAR_MISS_STEP)})",
                  f"#define FB_NEAR_MISS_REACH ((c_float){c_number(NEAR_MISS_REACH)})",
                  f"#define FB_NEAR_MISS_FINE_GAIN ((c_float){c_number(NEAR_MISS_FINE_GAIN)})",
                  f"#define FB_NEAR_MISS_FINE_PASSES {NEAR_MISS_FINE_PASSES}",
                  "extern const c_float fb_wrench_scale[6]; /* 1 / |A_r|, rows in level order */",
                  "extern const int fb_level_order[6]; /* wrench component of each level row */",
                  "extern const int fb_level_sizes[FB_LEVELS];",
                  "extern const c_float fb_hard_upper[FB_NC_HARD]; /* polytope rhs, then -T_min x 4 */",
                  "#if FB_GENERATED_M",
                  "extern const c_float fb_wrench_rows[6 * FB_N]; /* M's wrench rows (generated_m.h) */",
                  "#if FB_WRENCH_BLOCK_START",
                  "extern const c_float fb_wrench_L[21], fb_wrench_D[6]; /* their LDL', DAQP's packed L (flexbee_alloc.c) */",
                  "#endif",
                  "#else", "#define fb_wrench_rows (fb_M + FB_N * FB_NC_HARD) /* the stored M's wrench rows */",
                  "#endif"]
    lines.append("")
    for name, attribute, c_type in stored_arrays(tables):
        lines.append(f"extern const {c_type} {name}[{np.asarray(operator.attrgetter(attribute)(tables)).size}];")
    lines.append("extern const c_float fb_no_lower[FB_NC]; /* DAQP's lower bounds: none (-DAQP_INF) */")
    lines.append("/* x = Rinv u, Rinv's numbers written into the code (78 products, no loop or index arithmetic) */")
    lines.append("void fb_rinv_times(const c_float u[FB_N], c_float x[FB_N]);")
    lines += ["", "#endif /* FLEXBEE_ALLOC_DATA_H */", ""]
    return "\n".join(lines)


def data_source(tables: AllocatorTables) -> str:
    parts = ["/* flexbee_alloc_data.c: generated numbers (see flexbee_opt/codegen/tables.py for their meaning). */",
             '#include "flexbee_alloc_data.h"', ""]
    for name, attribute, c_type in stored_arrays(tables):
        parts.append(c_array(name, operator.attrgetter(attribute)(tables), c_type))
    parts.append(f"const c_float fb_no_lower[FB_NC] = {{\n" + "\n".join(
        "    " + "-DAQP_INF, " * min(8, tables.n_constraints - start) for start in range(0, tables.n_constraints, 8))
        + "\n};\n")
    if tables.hierarchy is not None:
        h = tables.hierarchy
        parts.append(c_array("fb_wrench_scale", h.wrench_scale, "c_float"))
        parts.append("const int fb_level_order[6] = {" + ", ".join(str(r) for r in h.order) + "};\n")
        parts.append("const int fb_level_sizes[FB_LEVELS] = {" + ", ".join(str(k) for k in h.level_sizes) + "};\n")
        parts.append(c_array("fb_hard_upper", h.hard_upper, "c_float"))
        if generated_rows(tables):
            parts.append(c_array("fb_wrench_rows", tables.M[-6:], "c_float"))
            parts.append(c_array("fb_wrench_gram", wrench_gram(tables), "c_float"))
            factor = wrench_factor(tables)
            if factor is not None:
                parts.append(c_array("fb_wrench_L", factor[0], "c_float"))
                parts.append(c_array("fb_wrench_D", factor[1], "c_float"))
    parts.append(rinv_function(tables.Rinv))
    return "\n".join(parts)


def core_dot_row(a: np.ndarray, b: np.ndarray) -> np.generic:
    """The vendored core's dot_row (factorization.c) in the arrays' precision and its order of sums:
    four partial sums over the entries i = 0, 1, 2, 3 mod 4, then (s0 + s1) + (s2 + s3)."""
    zero = a.dtype.type(0)
    sums = [zero, zero, zero, zero]
    full = len(a) - len(a) % 4
    for i in range(0, full, 4):
        for k in range(4):
            sums[k] = sums[k] + a[i + k] * b[i + k]
    for i in range(full, len(a)):
        sums[0] = sums[0] + a[i] * b[i]
    return (sums[0] + sums[1]) + (sums[2] + sums[3])


def wrench_gram(tables: AllocatorTables) -> np.ndarray:
    """fb_wrench_gram (generated_m.h, the generated rows' products): the 6 x 6 products of M's wrench rows as
    the core would form them (its precision, dot_row's order), so that the factorisation's numbers are the
    ones it formed from the rows before."""
    dtype = np.float32 if tables.single_precision_core else np.float64
    rows = np.asarray(tables.M[-6:], dtype=float).astype(dtype)
    return np.array([[core_dot_row(rows[i], rows[k]) for k in range(6)] for i in range(6)], dtype=float)


def wrench_factor(tables: AllocatorTables) -> tuple[np.ndarray, np.ndarray] | None:
    """The LDL' of the wrench rows' M M' (fb_wrench_L in DAQP's packed rows with their unit diagonal,
    fb_wrench_D) as the core forms it when it adds the six rows one by one, all hard (its precision and
    order of operations: daqp_update_LDL_add's products from fb_wrench_gram, forward substitution, scaling),
    so a start that begins with the first c of them copies the leading rows (an LDL' of a leading block is
    the leading part of the LDL'). None where the core would not take those rows as they are: a pivot below
    its pivot tolerance (DAQP would reorder them) or one it would refine (DAQP_PIVOT_REFINE_GAIN)."""
    dtype = np.float32 if tables.single_precision_core else np.float64
    gram = wrench_gram(tables).astype(dtype)
    eps = np.finfo(dtype).eps
    packed = np.zeros(21, dtype=dtype)
    pivots = np.zeros(6, dtype=dtype)
    for k in range(6):
        row = DAQP_ARSUM(k)
        new = [gram[i, k] for i in range(k)]
        for i in range(k):
            total = new[i]
            for j in range(i):
                total = total - packed[DAQP_ARSUM(i) + j] * new[j]
            new[i] = total
        pivot = gram[k, k]
        for i in range(k):
            scaled = new[i] / pivots[i]
            pivot = pivot - new[i] * scaled
            new[i] = scaled
        if pivot < tables.settings.pivot_tol or float(pivot) * float(pivots[:k].min(initial=1)) < 1e2 * eps:
            return None
        packed[row:row + k] = new
        packed[row + k] = 1
        pivots[k] = pivot
    return packed.astype(float), pivots.astype(float)


def DAQP_ARSUM(row: int) -> int:  # noqa: N802 (DAQP's macro: where packed row `row` of L starts)
    return row * (row + 1) // 2


def rinv_function(rinv: np.ndarray) -> str:
    """C of fb_rinv_times: x = Rinv u for the upper-triangular Rinv.

    One statement a row with the numbers in the code (no loop or index arithmetic: ~6 % fewer host
    instructions a call), or, in a size-optimised build (-Os defines __OPTIMIZE_SIZE__), the loop over
    the packed fb_Rinv DAQP keeps anyway (on the Cortex-M4F every double product is a soft-float call,
    so the unrolled form costs ~3 KB of flash). Both sum in the same order: the same numbers.
    """
    n = rinv.shape[0]
    if np.array_equal(rinv, np.eye(n)):  # the hierarchy's identity Hessian: x = u
        return ("void fb_rinv_times(const c_float u[FB_N], c_float x[FB_N]) {\n    int i;\n"
                "    for (i = 0; i < FB_N; i++) x[i] = u[i];\n}\n")
    lines = ["void fb_rinv_times(const c_float u[FB_N], c_float x[FB_N]) {", "#ifdef __OPTIMIZE_SIZE__",
             "    int i, j, k;", "    for (i = 0, k = 0; i < FB_N; i++) {", "        c_float sum = 0;",
             "        for (j = i; j < FB_N; j++) sum += fb_Rinv[k++] * u[j];", "        x[i] = sum;", "    }",
             "#else"]
    for i in range(n):
        terms = [f"{c_number(rinv[i, j])} * u[{j}]" for j in range(i, n)]
        body = " +\n           ".join(" + ".join(terms[k:k + 3]) for k in range(0, len(terms), 3))
        lines.append(f"    x[{i}] = {body};")
    lines += ["#endif", "}"]
    return "\n".join(lines) + "\n"


def write_demo_demands(project_dir, wrenches, previous=None) -> None:
    """Write the demands (n x 6) and optional previous forces (n x 12, NaN rows for none) of the M4F harness
    into a generated project (atomically; the manifest records them)."""
    folder = Path(project_dir).resolve()
    manifest = read_manifest(folder)
    if manifest is None:
        raise OutputLocationError(f"{folder} is not a project generated by flexbee codegen (no {MANIFEST_NAME})")
    write_files(folder, demo_demand_files(wrenches, previous),
                {key: value for key, value in manifest.items() if key not in ("generator", "format", "files")})


def count_sets(params: FlexbeeParams, seed: int = 0) -> dict[str, np.ndarray]:
    """The seeded demand sets (COUNT_CALLS x 6) of the instruction counters: ``box``, independent demands
    uniform in the benchmark box (analysis.demand_sets.box_demands), and ``walk``, the last COUNT_CALLS
    demands of a random walk from hover with steps of COUNT_WALK_STEP box half-widths (a controller's
    consecutive demands)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"count_seed must be a non-negative integer, got {seed!r}")
    box_rng, walk_rng = (np.random.default_rng([seed, k]) for k in range(2))
    hover = hover_wrench(params)
    steps = walk_rng.normal(0.0, COUNT_WALK_STEP, (COUNT_WALK_LENGTH, 6)) * BOX_HALF_WIDTH
    walk = hover + np.cumsum(steps, axis=0)
    return {"box": box_demands(box_rng, COUNT_CALLS), "walk": walk[-COUNT_CALLS:]}


def count_set_files(params: FlexbeeParams, seed: int = 0) -> dict[str, bytes]:
    """m4/count_sets.{h,c}: the demands of :func:`count_sets` for m4/count_m4.c."""
    sets = count_sets(params, seed)
    header = ("/* count_sets.h: seeded demand sets of the instruction counters (generated). */\n"
              "#ifndef FLEXBEE_COUNT_SETS_H\n#define FLEXBEE_COUNT_SETS_H\n#include \"flexbee_alloc.h\"\n"
              f"#define FLEXBEE_COUNT_CALLS {COUNT_CALLS}\n#define FLEXBEE_COUNT_SETS {len(sets)}\n"
              "extern const char *const flexbee_count_set_names[FLEXBEE_COUNT_SETS];\n"
              "extern const flexbee_real flexbee_count_wrenches[FLEXBEE_COUNT_SETS][FLEXBEE_COUNT_CALLS][6];\n#endif\n")
    blocks = []
    for wrenches in sets.values():
        blocks.append("  {\n" + ",\n".join("    {" + ", ".join(c_number(v) for v in row) + "}" for row in wrenches)
                      + "\n  }")
    source = (f"/* count_sets.c: seed {seed}; see flexbee_opt/codegen/generator.py count_sets(). */\n"
              '#include "count_sets.h"\n'
              "const char *const flexbee_count_set_names[FLEXBEE_COUNT_SETS] = {"
              + ", ".join(f'"{name}"' for name in sets) + "};\n"
              "const flexbee_real flexbee_count_wrenches[FLEXBEE_COUNT_SETS][FLEXBEE_COUNT_CALLS][6] = {\n"
              + ",\n".join(blocks) + "\n};\n")
    return {"m4/count_sets.h": header.encode(), "m4/count_sets.c": source.encode()}


def demo_demand_files(wrenches, previous=None) -> dict[str, bytes]:
    """m4/demands.h and m4/demands.c of the M4F harness (see write_demo_demands)."""
    w = np.atleast_2d(np.asarray(wrenches, dtype=float))
    if w.ndim != 2 or w.shape[1] != 6 or len(w) == 0:
        raise ValueError(f"wrenches must have shape (n, 6) with n >= 1, got {w.shape}")
    has_previous = np.zeros(len(w), dtype=bool)
    prev = np.zeros((len(w), 12))
    if previous is not None:
        for i, row in enumerate(previous):
            if row is not None:
                prev[i] = np.asarray(row, dtype=float).reshape(12)
                has_previous[i] = True
    header = ("/* demands.h: demands of the M4F harness (generated). */\n#ifndef FLEXBEE_DEMANDS_H\n"
              "#define FLEXBEE_DEMANDS_H\n#include \"flexbee_alloc.h\"\n"
              f"#define FLEXBEE_DEMO_COUNT {len(w)}\n"
              "extern const flexbee_real flexbee_demo_wrenches[FLEXBEE_DEMO_COUNT][6];\n"
              "extern const flexbee_real flexbee_demo_previous[FLEXBEE_DEMO_COUNT][12];\n"
              "extern const int flexbee_demo_has_previous[FLEXBEE_DEMO_COUNT];\n#endif\n")
    rows_w = ",\n".join("    {" + ", ".join(c_number(v) for v in row) + "}" for row in w)
    rows_p = ",\n".join("    {" + ", ".join(c_number(v) for v in row) + "}" for row in prev)
    flags = ", ".join(str(int(flag)) for flag in has_previous)
    source = ("/* demands.c: demands of the M4F harness (generated). */\n#include <math.h>\n#include \"demands.h\"\n"
              f"const flexbee_real flexbee_demo_wrenches[FLEXBEE_DEMO_COUNT][6] = {{\n{rows_w}\n}};\n"
              f"const flexbee_real flexbee_demo_previous[FLEXBEE_DEMO_COUNT][12] = {{\n{rows_p}\n}};\n"
              f"const int flexbee_demo_has_previous[FLEXBEE_DEMO_COUNT] = {{{flags}}};\n")
    return {"m4/demands.h": header.encode(), "m4/demands.c": source.encode()}
