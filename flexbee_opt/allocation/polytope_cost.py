"""What the QP's inner polytope costs: attainable demands it cannot meet, per facet count.

Run ``python -m flexbee_opt.allocation.polytope_cost [--n 3000]``. On the issue's demand box around
hover (|F_xy| <= 12 N, 0 <= F_z <= 32 N, |M| <= 0.6 N m; seeded), each demand is decided attainable
or not by the exact convex model of the same limits (an SOCP in Clarabel: the true tilt cone,
|f_i| <= T_max, f_z >= T_min, the paper's A), then allocated by ``qp`` with each (facets, cap_rings).
Prints, per setting, the fraction of attainable demands qp meets (relative error <= 1e-3), the
largest shortfall, and the polytope's worst-case radial losses: 1 - cos(pi / facets) of the lateral
force and 1 - (distance of the nearest cap facet) / T_max of the thrust. All limits hold throughout.
"""

from __future__ import annotations

import argparse
import math

import clarabel
import numpy as np
import scipy.sparse as sparse

from ..effectiveness import effectiveness_matrix_paper
from ..params import FlexbeeParams
from . import ATTAINED_TOLERANCE, make_allocator
from .qp_problem import nozzle_polytope


class AttainabilitySOCP:
    """Feasibility of A f = w under the exact convex limits, set up once per call of :meth:`attainable`."""

    def __init__(self, params: FlexbeeParams):
        self.A = effectiveness_matrix_paper(params)
        tan = math.tan(params.alpha_max)
        blocks, b, cones = [self.A], [None], [clarabel.ZeroConeT(6)]
        for i in range(4):
            cone = np.zeros((3, 12))
            cone[0, 3 * i + 2], cone[1, 3 * i], cone[2, 3 * i + 1] = -tan, -1.0, -1.0
            ball = np.zeros((4, 12))
            ball[1:, 3 * i:3 * i + 3] = -np.eye(3)
            floor = np.zeros((1, 12))
            floor[0, 3 * i + 2] = -1.0
            blocks += [cone, ball, floor]
            b += [np.zeros(3), np.array([params.thrust_max, 0, 0, 0]), np.array([-params.thrust_min])]
            cones += [clarabel.SecondOrderConeT(3), clarabel.SecondOrderConeT(4), clarabel.NonnegativeConeT(1)]
        self._matrix = sparse.csc_matrix(np.vstack(blocks))
        self._b_tail = np.concatenate(b[1:])
        self._cones = cones
        self._settings = clarabel.DefaultSettings()
        self._settings.verbose = False

    def attainable(self, wrench) -> bool:
        b = np.concatenate([np.asarray(wrench, dtype=float), self._b_tail])
        solver = clarabel.DefaultSolver(sparse.csc_matrix((12, 12)), np.zeros(12), self._matrix, b, self._cones,
                                        self._settings)
        return solver.solve().status == clarabel.SolverStatus.Solved


def demand_box(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    low, high = np.array([-12, -12, 0, -0.6, -0.6, -0.6]), np.array([12, 12, 32, 0.6, 0.6, 0.6])
    return rng.uniform(low, high, (n, 6))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=3000)
    args = parser.parse_args(argv)
    params = FlexbeeParams()
    socp = AttainabilitySOCP(params)
    demands = demand_box(args.n)
    attainable = demands[[socp.attainable(w) for w in demands]]
    print(f"{len(attainable)} of {len(demands)} demands attainable (exact SOCP)")
    print("| facets | cap rings | rows | attainable met | largest relative error | lateral loss | thrust loss |")
    print("|---|---|---|---|---|---|---|")
    for facets, cap_rings in [(8, 1), (8, 2), (16, 2), (16, 3), (16, 5), (24, 6), (32, 4)]:
        allocator = make_allocator("qp", params, facets=facets, cap_rings=cap_rings)
        errors = np.array([allocator.allocate(w).relative_wrench_error() for w in attainable])
        G, h = nozzle_polytope(params.alpha_max, params.thrust_max, facets, cap_rings)
        thrust_loss = 1 - h[facets:].min() / params.thrust_max
        print(f"| {facets} | {cap_rings} | {4 * len(h)} | {np.mean(errors <= ATTAINED_TOLERANCE):.4f} | {errors.max():.3g} "
              f"| {1 - math.cos(math.pi / facets):.4f} | {thrust_loss:.4f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
