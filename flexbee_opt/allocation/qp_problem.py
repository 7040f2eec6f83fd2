"""The allocation QP as data, apart from any solver (as qpsolvers keeps Problem apart from solve_problem).

Decision variables: the twelve nozzle forces f (nozzle-major). The wrench error e = w - A f is the
slack of the demand; it is eliminated into the objective, so the problem is always feasible::

    minimize    1/2 f' P f + q(w)' f          P = A' W A + rho N,   q(w) = -A' W w
    subject to  G f <= h                      inner polytope of every nozzle's limits
                lower <= f <= upper           f_z >= T_min (the other bounds are implied by G f <= h, finite
                                              for solvers that want them); a box around a previous command
                                              for rate limits

which is 1/2 |A f - w|_W^2 + rho/2 |N f|^2 up to a constant. W = diag(weights) sets the priorities.
N = I - A+ A is the projector onto the null space of A (A+ = A'(A A')^-1, the paper's pseudo-inverse).
Regularising only the null-space part of f makes the unconstrained minimiser exactly f = A+ w (the
gradient A' W (A A+ w - w) + rho N A+ w vanishes because A A+ = I and N A+ = 0), so when no limit
is active the QP returns the paper's allocation itself, not an approximation of it. P is positive
definite: A' W A on the row space of A, rho N on its null space.

Per nozzle (docs/allocation.md has the figures of what the approximations cost):

- tilt cone |f_xy| <= tan(alpha_max) f_z: the cone over a regular ``facets``-gon inscribed in the
  circle, one vertex on body x (so pure Fx, Fy lose nothing; the worst direction loses 1 - cos(pi/facets)).
- thrust band: T_min <= f_z (inside the cone |f| >= f_z, so T_min <= |f| holds), and |f| <= T_max by
  the inner polytope whose vertices are points of the sphere |f| = T_max on ``cap_rings`` + 1 rings of
  tilt j alpha_max / cap_rings at the polygon's vertex azimuths. Each facet is the plane through four
  such points (an isosceles trapezoid, hence planar).

The C code generator reuses exactly P, G, h, lower, upper and the maps q(w) = -(A' W) w and
:meth:`AllocationQP.rate_box`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..effectiveness import effectiveness_matrix_paper
from ..params import FlexbeeParams
from .limits import RateLimits

N_NOZZLES = 4
N_FORCES = 3 * N_NOZZLES

#: Wrench-error weights [Fx, Fy, Fz, Mx, My, Mz]: moments first, then Fz, then Fx, Fy
#: (attitude before position, as QCAT's weighted least squares and PX4's desaturation rank them).
#: Moments are in N m at arms of about 0.1 m, so 1e6 on them is 1e4 per newton at the nozzle: a
#: 19 N shortfall in Fx costs 2e-4 N m of moment (1e4 gave 2e-2 N m; docs/allocation.md).
DEFAULT_WEIGHTS = (1.0, 1.0, 1e3, 1e6, 1e6, 1e6)
#: Weight of the null-space regulariser |N f|^2 (toward the minimum-norm forces); see the module docstring.
#: It trades against the wrench error only when a limit is active (an error of about rho |N f| / weight:
#: 1e-3 lost 1.5 % of the attainable demands to ATTAINED_TOLERANCE, 1e-4 and 1e-5 none); P's condition
#: number is about 4e4 / rho (4e8: DAQP works with its Cholesky factor, condition 2e4; agreement
#: between back-ends falls from 1e-7 at 1e-4 to 1e-6 at 1e-5).
DEFAULT_REGULARISATION = 1e-4
#: 16 facets and 5 rings: 99.1 % of the attainable demands of the issue's box met (docs/allocation.md).
DEFAULT_FACETS = 16
DEFAULT_CAP_RINGS = 5


@dataclass(frozen=True)
class AllocationQP:
    """The constant data of the allocation QP and the two wrench/previous-dependent maps.

    Arrays: ``P`` (12x12), ``G`` (m x 12), ``h`` (m), ``lower``/``upper`` (12), ``A`` (6x12, paper
    model), ``weights`` (6). Rows of ``G`` are grouped by nozzle: ``rows_per_nozzle`` rows for nozzle 1,
    then nozzle 2, ...; within a nozzle the ``facets`` cone rows come first, then the cap rows.
    """

    P: np.ndarray
    G: np.ndarray
    h: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    A: np.ndarray
    weights: np.ndarray
    regularisation: float
    facets: int
    cap_rings: int
    alpha_max: float
    thrust_max: float

    @classmethod
    def from_params(cls, params: FlexbeeParams, *, weights=DEFAULT_WEIGHTS, regularisation: float = DEFAULT_REGULARISATION,
                    facets: int = DEFAULT_FACETS, cap_rings: int = DEFAULT_CAP_RINGS) -> AllocationQP:
        weights = np.asarray(weights, dtype=float)
        if weights.shape != (6,) or not np.all(np.isfinite(weights)) or np.any(weights <= 0):
            raise ValueError(f"weights must be 6 positive finite numbers [Fx, Fy, Fz, Mx, My, Mz], got {weights!r}")
        if not (math.isfinite(regularisation) and regularisation > 0):
            raise ValueError(f"regularisation must be positive and finite, got {regularisation!r}")
        if isinstance(facets, bool) or not isinstance(facets, int) or facets < 4 or facets % 4:
            raise ValueError(f"facets must be an integer multiple of 4 (>= 4), got {facets!r}")
        if isinstance(cap_rings, bool) or not isinstance(cap_rings, int) or cap_rings < 1:
            raise ValueError(f"cap_rings must be a positive integer, got {cap_rings!r}")
        A = effectiveness_matrix_paper(params)
        null_projector = np.eye(N_FORCES) - A.T @ np.linalg.solve(A @ A.T, A)
        P = A.T @ (weights[:, None] * A) + regularisation * null_projector
        P = 0.5 * (P + P.T)
        nozzle_rows, nozzle_h = nozzle_polytope(params.alpha_max, params.thrust_max, facets, cap_rings)
        G = np.zeros((N_NOZZLES * len(nozzle_h), N_FORCES))
        for i in range(N_NOZZLES):
            G[i * len(nozzle_h):(i + 1) * len(nozzle_h), 3 * i:3 * i + 3] = nozzle_rows
        horizontal_max = params.thrust_max * math.sin(params.alpha_max)
        lower = np.tile([-horizontal_max, -horizontal_max, params.thrust_min], N_NOZZLES)
        upper = np.tile([horizontal_max, horizontal_max, params.thrust_max], N_NOZZLES)
        return cls(P=P, G=G, h=np.tile(nozzle_h, N_NOZZLES), lower=lower, upper=upper, A=A, weights=weights,
                   regularisation=float(regularisation), facets=facets, cap_rings=cap_rings,
                   alpha_max=params.alpha_max, thrust_max=params.thrust_max)

    @property
    def rows_per_nozzle(self) -> int:
        return self.G.shape[0] // N_NOZZLES

    @property
    def linear_cost_map(self) -> np.ndarray:
        """The constant (12x6) matrix -A' W with q(w) = linear_cost_map @ w."""
        return -(self.A.T * self.weights)

    def q(self, wrench) -> np.ndarray:
        return self.linear_cost_map @ np.asarray(wrench, dtype=float)

    def objective(self, forces, wrench) -> float:
        """1/2 |A f - w|_W^2 + rho/2 |N f|^2 (the QP objective plus its constant 1/2 w' W w)."""
        f = np.asarray(forces, dtype=float)
        w = np.asarray(wrench, dtype=float)
        return float(0.5 * f @ self.P @ f + self.q(w) @ f + 0.5 * w @ (self.weights * w))

    def rate_box(self, previous_forces, rate: RateLimits) -> tuple[np.ndarray, np.ndarray]:
        """Bounds (lower, upper) that keep each nozzle within one control period of ``previous_forces``.

        Per nozzle a box |f_k - p_k| <= delta_k around the previous force p (thrust T, direction d)
        that keeps the fan lag and the servo slew apart (:func:`nozzle_rate_half_widths`): it is long
        along d (the thrust may change by up to ``rate.thrust_step`` in one period, what the fans
        allow) and narrow across it (the direction turns by at most the servo's step). The tilt vector
        moves by at most alpha_max / sin(alpha_max) times that angle on the cone (the largest stretch of
        the map from directions to tilt vectors). Valid while ``previous_forces`` lies inside the
        polytope (check with :meth:`violation`); otherwise use :attr:`lower`/:attr:`upper`.
        """
        prev = np.asarray(previous_forces, dtype=float).reshape(N_NOZZLES, 3)
        stretch = self.alpha_max / math.sin(self.alpha_max)
        turn = min(rate.tilt_step / stretch, MAX_TURN)
        delta = nozzle_rate_half_widths(prev, rate.thrust_step, turn).reshape(N_FORCES)
        flat = prev.reshape(N_FORCES)
        return np.maximum(self.lower, flat - delta), np.minimum(self.upper, flat + delta)

    def violation(self, forces, lower=None, upper=None) -> float:
        """Largest breach of G f <= h and of the bounds (0 when inside)."""
        f = np.asarray(forces, dtype=float).reshape(N_FORCES)
        lo = self.lower if lower is None else lower
        hi = self.upper if upper is None else upper
        rows = self.rows_per_nozzle  # G is block diagonal: one (rows x 3) block, the same for every nozzle
        polytope = (f.reshape(N_NOZZLES, 3) @ self.G[:rows, :3].T - self.h[:rows]).max()
        return float(max(0.0, polytope, (lo - f).max(), (f - hi).max()))


#: Largest direction change per period the rate box allows [rad] (keeps the tangent bound finite).
MAX_TURN = 1.2
#: Share of the thrust step given to the change along the previous direction; the rest covers the
#: thrust change that a sideways move adds (|e_perp|^2 / (2 T)).
RADIAL_SHARE = 0.8
#: The change along the previous direction is at most this share of the previous thrust (the turn bound
#: uses T - R: what is left keeps room for the servos' share).
ALONG_SHARE_OF_THRUST = 0.5
BISECTION_STEPS = 24
#: The 8 sign patterns of a box's corners.
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def nozzle_rate_half_widths(previous: np.ndarray, thrust_step: float, turn: float) -> np.ndarray:
    """Half-widths (n x 3) of per-nozzle boxes p + e, |e_k| <= delta_k, in which every force keeps
    | |f| - |p| | <= thrust_step and angle(f, p) <= turn (issue 15: fan lag and servo slew apart).

    delta_k = r |d_k| + t sqrt(1 - d_k^2) for the previous direction d: r along it, t across it. With
    R = max e.d = sum delta_k |d_k| and Q = max |e_perp| over the box's corners, the conditions
    R <= thrust_step - Q^2 / (2 (T - R))  (|f| - T lies in [e.d, e.d + |e_perp|^2 / (2 (T + e.d))]) and
    Q <= (T - R) tan(turn)  (tan angle = |e_perp| / (T + e.d)) are sufficient; r = min(RADIAL_SHARE x
    thrust_step, ALONG_SHARE_OF_THRUST x T) (halved until t = 0 passes), t the largest passing by bisection. A straight nozzle
    (d = z) gets delta_z = r, i.e. a pure thrust step of ~thrust_step in one period.
    """
    p = np.asarray(previous, dtype=float).reshape(-1, 3)
    thrust = np.linalg.norm(p, axis=1)
    direction = np.divide(p, thrust[:, None], out=np.zeros_like(p), where=thrust[:, None] > 0)
    across = np.sqrt(np.maximum(0.0, 1.0 - direction ** 2))
    along = np.abs(direction)
    tan_turn = math.tan(turn)

    def passes(r, t):
        delta = r[:, None] * along + t[:, None] * across
        radial = (delta * along).sum(axis=1)
        corners = _CORNERS[None, :, :] * delta[:, None, :]  # (n, 8, 3)
        e_dot_d = (corners * direction[:, None, :]).sum(axis=2)
        perp = np.sqrt(np.maximum(0.0, (corners ** 2).sum(axis=2) - e_dot_d ** 2)).max(axis=1)
        room = thrust - radial
        return ((room > 0) & (perp <= room * tan_turn)
                & (radial + perp ** 2 / (2 * np.maximum(room, 1e-300)) <= thrust_step))

    r = np.minimum(RADIAL_SHARE * thrust_step, ALONG_SHARE_OF_THRUST * thrust)
    zero = np.zeros_like(thrust)
    for _ in range(60):  # halve r until the box with t = 0 passes (a few halvings at most)
        ok = passes(r, zero)
        if ok.all():
            break
        r = np.where(ok, r, 0.5 * r)
    low, high = zero.copy(), thrust * tan_turn
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (low + high)
        ok = passes(r, mid)
        low, high = np.where(ok, mid, low), np.where(ok, high, mid)
    delta = r[:, None] * along + low[:, None] * across
    return np.where(thrust[:, None] > 0, delta, 0.0)


def nozzle_polytope(alpha_max: float, thrust_max: float, facets: int, cap_rings: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows (k x 3) and right-hand side (k) of one nozzle's inner polytope (module docstring), unit normals."""
    half_sector = math.pi / facets
    shrink = math.cos(half_sector)  # the polygon's facet is this far out, relative to its vertices
    mid_azimuths = 2 * math.pi * np.arange(facets) / facets + half_sector
    radial = np.column_stack([np.cos(mid_azimuths), np.sin(mid_azimuths), np.zeros(facets)])
    rows, rhs = [], []
    # cone facets: radial . f <= tan(alpha_max) cos(pi/facets) f_z
    cone = radial + np.array([0.0, 0.0, -math.tan(alpha_max) * shrink])
    rows.append(cone)
    rhs.append(np.zeros(facets))
    # cap facets: in the (radial, z) half-plane of a sector the band between rings j and j+1 is the
    # line through (T sin a_j cos(pi/facets), T cos a_j) and the same at a_{j+1}.
    tilts = alpha_max * np.arange(cap_rings + 1) / cap_rings
    for a0, a1 in zip(tilts[:-1], tilts[1:]):
        normal_radial = math.cos(a0) - math.cos(a1)
        normal_z = shrink * (math.sin(a1) - math.sin(a0))
        offset = thrust_max * (normal_radial * shrink * math.sin(a0) + normal_z * math.cos(a0))
        rows.append(normal_radial * radial + np.array([0.0, 0.0, normal_z]))
        rhs.append(np.full(facets, offset))
    G = np.vstack(rows)
    h = np.concatenate(rhs)
    scale = np.linalg.norm(G, axis=1)
    return G / scale[:, None], h / scale


def polytope_vertices(alpha_max: float, thrust_max: float, facets: int, cap_rings: int) -> np.ndarray:
    """The vertices of :func:`nozzle_polytope` other than the apex at 0 (all on |f| = thrust_max)."""
    azimuths = 2 * math.pi * np.arange(facets) / facets
    points = [[0.0, 0.0, thrust_max]]
    for j in range(1, cap_rings + 1):
        a = alpha_max * j / cap_rings
        points.extend(thrust_max * np.array([math.sin(a) * math.cos(b), math.sin(a) * math.sin(b), math.cos(a)])
                      for b in azimuths)
    return np.array(points)
