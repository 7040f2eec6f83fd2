"""What the QP's inner polytope costs: attainable demands it cannot meet, per facet count.

Run ``flexbee bench polytope-cost [--quick] [--out DIR] [--seed 0]``. On the allocation benchmark's box
set (:func:`~flexbee_opt.analysis.demand_sets.attainable_box_demands`: the same seeded draws, |F_xy| <=
12 N, 0 <= F_z <= 32 N, |M| <= 0.6 N m), each demand decided attainable by the one SOCP checker
(:class:`~flexbee_opt.analysis.attainable.AttainabilitySolver`: attainable = met by the inner set,
f_z >= T_min), then allocated by ``qp`` with each (facets, cap_rings). Per setting: the share of the
attainable demands qp meets (:func:`meets`, the allocation benchmark's rule: force and moment each
within :class:`~flexbee_opt.analysis.wrench_tolerance.WrenchTolerance`, no limit broken) in the paper
model qp solves (what the polytope alone costs; the codegen benchmark's ``coverage``), the same share
in the exact model the plant flies beside it (the fixed arm's error added), the largest relative error
(qp's own, paper model, mixed units), and the polytope's worst-case radial losses: 1 - cos(pi / facets)
of the lateral force and 1 - (distance of the nearest cap facet) / T_max of the thrust.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..allocation import ATTAINED_TOLERANCE, AllocationResult, make_allocator
from ..allocation.qp_problem import nozzle_polytope
from ..analysis.attainable import AttainabilityProblem, AttainabilitySolver
from ..analysis.demand_sets import DemandSetSizes, attainable_box_demands
from ..analysis.wrench_tolerance import DEFAULT_WRENCH_TOLERANCE, wrench_met
from ..effectiveness import Effectiveness
from ..params import FlexbeeParams
from . import write_report
from .allocation import VIOLATION_TOLERANCE

#: (facets, cap_rings) of the table; (16, 5) is the qp default.
SETTINGS = ((8, 1), (8, 2), (16, 2), (16, 3), (16, 5), (24, 6), (32, 4))
QUICK_DEMANDS = 200


def meets(result: AllocationResult, effectiveness: Effectiveness, model: str = "exact") -> bool:
    """The benchmarks' "met" (bench/allocation.py): the commanded forces' wrench in the ``exact`` model
    (what the plant flies; or ``paper``) meets the demand by :func:`wrench_met`, and no limit is broken by
    more than VIOLATION_TOLERANCE."""
    if model == "exact":
        achieved = np.asarray(effectiveness.wrench_from_forces_exact(result.forces_flat,
                                                                     effectiveness.default_lengths())).reshape(6)
    elif model == "paper":
        achieved = effectiveness.matrix_paper @ result.forces_flat
    else:
        raise ValueError(f"model must be 'exact' or 'paper', got {model!r}")
    return wrench_met(result.wrench_demand, achieved) and result.limit_violation <= VIOLATION_TOLERANCE


def coverage(attainable: np.ndarray, facets: int, cap_rings: int, params: FlexbeeParams | None = None,
             model: str = "paper") -> float:
    """Share of ``attainable`` that ``qp`` with these options meets (:func:`meets`). Paper model by
    default: the polytope's own cost, the figure issue 15's coverage target is stated in."""
    allocator = make_allocator("qp", params, facets=facets, cap_rings=cap_rings)
    return float(np.mean([meets(allocator.allocate(w), allocator.effectiveness, model) for w in attainable]))


@dataclass(frozen=True)
class PolytopeRow:
    facets: int
    cap_rings: int
    rows: int  # constraint rows of the four nozzles' polytopes
    attainable_met: float  # paper model (the polytope's cost)
    attainable_met_exact_model: float
    largest_relative_error: float  # own (paper) model, mixed units
    lateral_loss: float
    thrust_loss: float


def polytope_rows(attainable: np.ndarray, params: FlexbeeParams) -> list[PolytopeRow]:
    rows = []
    for facets, cap_rings in SETTINGS:
        allocator = make_allocator("qp", params, facets=facets, cap_rings=cap_rings)
        results = [allocator.allocate(w) for w in attainable]
        _, h = nozzle_polytope(params.alpha_max, params.thrust_max, facets, cap_rings)
        rows.append(PolytopeRow(facets=facets, cap_rings=cap_rings, rows=4 * len(h),
                                attainable_met=float(np.mean([meets(r, allocator.effectiveness, "paper")
                                                              for r in results])),
                                attainable_met_exact_model=float(np.mean([meets(r, allocator.effectiveness)
                                                                          for r in results])),
                                largest_relative_error=float(max(r.relative_wrench_error() for r in results)),
                                lateral_loss=1 - math.cos(math.pi / facets),
                                thrust_loss=float(1 - h[facets:].min() / params.thrust_max)))
    return rows


def markdown(report: dict) -> str:
    lines = [f"{report['attainable']} of {report['demands']} box demands (seed {report['seed']}) attainable "
             f"(the SOCP checker, inner set). Met: {DEFAULT_WRENCH_TOLERANCE.describe()}, no limit broken; "
             "exact model = the plant's (alpha-dependent arm), paper model = the constant A. Largest relative "
             "error: |w - w_a| / max(|w|, 1) in qp's own (paper) model.", "",
             "| facets | cap rings | rows | attainable met (paper model) | attainable met (exact model) "
             "| largest relative error | lateral loss | thrust loss |",
             "|---|---|---|---|---|---|---|---|"]
    for r in report["rows"]:
        lines.append(f"| {r['facets']} | {r['cap_rings']} | {r['rows']} | {r['attainable_met']:.4f} "
                     f"| {r['attainable_met_exact_model']:.4f} "
                     f"| {r['largest_relative_error']:.3g} | {r['lateral_loss']:.4f} | {r['thrust_loss']:.4f} |")
    return "\n".join(lines) + "\n"


def main(quick: bool = False, out: Path | str = "benchmarks/results", seed: int = 0) -> int:
    params = FlexbeeParams()
    n = QUICK_DEMANDS if quick else DemandSetSizes().box
    attainable = attainable_box_demands(AttainabilitySolver(AttainabilityProblem.from_params(params)), n, seed)
    report = {"demands": n, "seed": seed, "attainable": int(len(attainable)),
              "attained_tolerance": ATTAINED_TOLERANCE, "violation_tolerance_N": VIOLATION_TOLERANCE,
              "wrench_tolerance": DEFAULT_WRENCH_TOLERANCE.to_json(), "attainable_met_model": "paper",
              "rows": [asdict(r) for r in polytope_rows(attainable, params)]}
    write_report(out, "polytope_cost", report, markdown(report))
    return 0
