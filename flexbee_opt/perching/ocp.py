"""The perching approach as a CasADi Opti problem (multiple shooting, RK4) and its solve.

Decision variables: states x_0..x_N (13 each), per interval the four tilt vectors and four thrusts
held constant (as the plant holds its commands), and the duration when the objective is time. The
dynamics are the shared model's (svpn thrust direction and exact arm from the tilt vector,
effectiveness.nozzle_wrench, dynamics.rigid_body_rates), written in the tilt vector so the straight
shape is smooth. Path constraints (attitude, body rates, speed, clearance of body points and tips
from the pipe) hold at every node and every RK4 sub-step, tightened by the limits' back-off so they
also hold between them. Inputs: tilt <= alpha_max, T_min <= T <= T_max, rope and thrust rates from
the servo slew and the fan lag (starting from the hover input). End: the target at rest, level, at
the target yaw, with the pre-grasp tilts and an input that holds it there (x' = 0).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import casadi as ca
import numpy as np

from .. import svpn
from ..dynamics import PARAMETERS, STATE, rigid_body_rates
from ..effectiveness import N_NOZZLES, duct_centres, nozzle_wrench
from ..rk4 import rk4_states
from ..rotations import quat_from_euler, rotation_from_quat
from .problem import PerchProblem
from .result import PerchPlan

#: Solver back-ends by name: Opti solver plugin and its options.
SOLVERS = {
    "ipopt": ("ipopt", {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.max_iter": 1000,
                        "ipopt.tol": 1e-6, "ipopt.constr_viol_tol": 1e-8,
                        "ipopt.acceptable_tol": 1e-4, "ipopt.acceptable_iter": 5}),
}
#: Weight of the input-change regulariser (keeps the schedule smooth, makes the optimum unique).
SMOOTHING_WEIGHT = 1e-3
#: Weight [1 / (N^1.5)] of the energy in the minimum-time cost (a few per cent of the duration).
TIME_ENERGY_WEIGHT = 1e-3
#: A returned point with a larger constraint violation is not a plan.
VIOLATION_TOLERANCE = 1e-6


def tilt_dynamics(problem: PerchProblem) -> ca.Function:
    """(x[13], tilts[8], thrust[4]) -> x' with the vehicle's own mass and inertia, no wind."""
    prm = problem.params
    x, tilt, thrust = ca.SX.sym("x", STATE.size), ca.SX.sym("tilt", 8), ca.SX.sym("thrust", 4)
    wrench = nozzle_wrench(prm, arm="exact", reaction_torque=True, tilts=tilt, thrusts=thrust)
    p = np.zeros(PARAMETERS.size)
    p[PARAMETERS.mass], p[PARAMETERS.inertia] = prm.mass, prm.inertia
    return ca.Function("perch_dynamics", [x, tilt, thrust], [rigid_body_rates(x, wrench, ca.DM(p), prm.gravity)])


def rk4_interval(problem: PerchProblem) -> ca.Function:
    """(x, tilt, thrust, dt) -> (x after dt, the 13 x substeps states at the sub-step ends), in SX."""
    f = tilt_dynamics(problem)
    x, tilt, thrust, dt = ca.SX.sym("x", STATE.size), ca.SX.sym("tilt", 8), ca.SX.sym("thrust", 4), ca.SX.sym("dt")
    states = rk4_states(f, x, (tilt, thrust), dt / problem.substeps, problem.substeps)
    return ca.Function("perch_interval", [x, tilt, thrust, dt], [states[-1], ca.horzcat(*states)])


def clearance_points(problem: PerchProblem, x, tilt) -> list:
    """World positions of the body centre, the four duct centres and the four nozzle tips."""
    rotation = rotation_from_quat(x[STATE.quaternion])
    position = x[STATE.position]
    centres = duct_centres(problem.params)
    body = [ca.DM.zeros(3)] + [ca.DM(c) for c in centres]
    tips = [svpn.tip_position(tilt[2 * i:2 * i + 2], problem.nozzle_length, ca.DM(centres[i])) for i in range(N_NOZZLES)]
    return [position + ca.mtimes(rotation, r) for r in body + tips]


def path_constraints(problem: PerchProblem) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """(x[13], tilt[8]) -> g with bounds lb <= g <= ub: attitude, rates, speed, clearance (tightened)."""
    prm, lim = problem.params, problem.limits
    shrink = 1.0 - lim.backoff
    x, tilt = ca.SX.sym("x", STATE.size), ca.SX.sym("tilt", 8)
    rotation = rotation_from_quat(x[STATE.quaternion])
    r31, r32, r33 = rotation[2, 0], rotation[2, 1], rotation[2, 2]  # world z of the body axes
    tan_roll = math.tan(shrink * prm.roll_max)
    g = [r31, r33, r32 - tan_roll * r33, r32 + tan_roll * r33, x[STATE.angular_velocity], ca.sumsqr(x[STATE.velocity])]
    lb = [-math.sin(shrink * prm.pitch_max), math.cos(shrink * max(prm.roll_max, prm.pitch_max)), -np.inf, 0.0,
          *[-shrink * lim.rate_max] * 3, -np.inf]
    ub = [math.sin(shrink * prm.pitch_max), np.inf, 0.0, np.inf, *[shrink * lim.rate_max] * 3,
          (shrink * lim.speed_max) ** 2]
    centre, axis = ca.DM(problem.pipe.centre), ca.DM(problem.pipe.axis)
    keep_out = problem.pipe.radius + lim.clearance + lim.clearance_backoff
    for point in clearance_points(problem, x, tilt):
        offset = point - centre
        g.append(ca.sumsqr(offset - ca.dot(offset, axis) * axis))
        lb.append(keep_out ** 2)
        ub.append(np.inf)
    return ca.Function("perch_path", [x, tilt], [ca.vertcat(*g)]), np.array(lb), np.array(ub)


def _initial_guess(problem: PerchProblem, duration: float):
    n = problem.nodes
    fractions = np.linspace(0.0, 1.0, n + 1)
    positions = np.outer(1 - fractions, problem.start_position) + np.outer(fractions, problem.target_position)
    velocity = (problem.target_position - problem.start_position) / duration
    yaws = (1 - fractions) * problem.start_yaw + fractions * problem.target_yaw
    states = np.zeros((STATE.size, n + 1))
    states[STATE.position] = positions.T
    states[STATE.velocity] = velocity[:, None]
    states[STATE.quaternion] = np.array([quat_from_euler(0.0, 0.0, yaw) for yaw in yaws]).T
    tilts = np.outer(problem.target_tilts.reshape(-1), fractions[1:])
    thrusts = np.tile(problem.params.mass * problem.params.gravity / 4, (4, n))
    return states, tilts, thrusts


def _check_request(problem: PerchProblem) -> None:
    """Refuse, with the field named, a request whose ends already break the clearance."""
    keep_out = problem.pipe.radius + problem.limits.clearance
    straight = np.zeros(8)
    for name, position, yaw, tilt in (("start_position", problem.start_position, problem.start_yaw, straight),
                                      ("target_position", problem.target_position, problem.target_yaw,
                                       problem.target_tilts.reshape(-1))):
        x = np.zeros(STATE.size)
        x[STATE.position], x[STATE.quaternion] = position, quat_from_euler(0.0, 0.0, yaw)
        points = np.array([np.array(ca.DM(ca.evalf(p))).ravel()
                           for p in clearance_points(problem, ca.DM(x), ca.DM(tilt))])
        nearest = float(np.min(problem.pipe.distance_to_axis(points)))
        if nearest < keep_out:
            raise ValueError(f"{name}: the vehicle comes within {nearest - problem.pipe.radius:.3f} m of the pipe "
                             f"there, closer than the clearance {problem.limits.clearance} m")


def solve_perch(problem: PerchProblem) -> PerchPlan:
    """Plan the approach. A failed or infeasible solve comes back with success False and the reason.

    Minimum time is solved from the minimum-energy plan at a guessed duration: started cold, IPOPT
    wanders into long, slow local optima of this non-convex problem (measured: 1000 iterations
    without convergence at 30 nodes, against about 30 + 100 this way).
    """
    if problem.solver not in SOLVERS:
        raise ValueError(f"unknown solver {problem.solver!r}; available: {', '.join(SOLVERS)}")
    _check_request(problem)
    if problem.objective == "energy":
        return _solve(problem, float(problem.duration), None)
    distance = np.linalg.norm(problem.target_position - problem.start_position)
    guess = float(np.clip(2.0 * distance / problem.limits.speed_max + 0.5, problem.duration_min, problem.duration_max))
    first = _solve(problem.with_(objective="energy", duration=guess), guess, None)
    if not first.success:
        return replace(first, problem=problem, message=f"minimum-energy start at {guess:.2f} s failed: {first.message}")
    plan = _solve(problem, guess, first)
    return replace(plan, solve_time=plan.solve_time + first.solve_time, iterations=plan.iterations + first.iterations)


def _solve(problem: PerchProblem, guess_duration: float, start: PerchPlan | None) -> PerchPlan:
    prm, lim, n = problem.params, problem.limits, problem.nodes
    opti = ca.Opti()
    X, TILT, THRUST = opti.variable(STATE.size, n + 1), opti.variable(8, n), opti.variable(4, n)
    if problem.objective == "time":
        duration = opti.variable()
        opti.subject_to(opti.bounded(problem.duration_min, duration, problem.duration_max))
        opti.set_initial(duration, guess_duration if start is None else start.duration)
    else:
        duration = float(problem.duration)
    dt = duration / n
    interval = rk4_interval(problem)
    path, path_lb, path_ub = path_constraints(problem)

    x0 = np.zeros(STATE.size)
    x0[STATE.position], x0[STATE.quaternion] = problem.start_position, quat_from_euler(0.0, 0.0, problem.start_yaw)
    opti.subject_to(X[:, 0] == x0)
    thrust_rate = lim.thrust_rate_max or (prm.thrust_max - prm.thrust_min) / prm.motor_time_constant
    rope_rate = prm.servo_rope_rate_max / prm.rope_radius  # |rope direction . tilt'| bound [rad/s]
    # Every interval through one mapped SX function: CasADi differentiates it once, not n times.
    x_next, substates = interval.map(n)(X[:, :n], TILT, THRUST, ca.repmat(dt, 1, n))
    opti.subject_to(ca.vec(X[:, 1:] - x_next) == 0)
    m = problem.substeps
    checked = ca.horzcat(X[:, :n], substates)  # every node, then every RK4 sub-step end
    tilt_of_checked = ca.horzcat(TILT, ca.repmat(TILT, m, 1).reshape((8, n * m)))
    g = path.map(n * (m + 1))(checked, tilt_of_checked)
    opti.subject_to(opti.bounded(np.tile(path_lb, n * (m + 1)), ca.vec(g), np.tile(path_ub, n * (m + 1))))
    for i in range(N_NOZZLES):
        # The last interval's tilts are fixed to the pre-grasp shape (checked <= alpha_max already):
        # bounding them too would make the constraints linearly dependent when that shape is at alpha_max.
        tilt_i = TILT[2 * i:2 * i + 2, :n - 1]
        opti.subject_to(ca.vec(ca.sum1(tilt_i ** 2)) <= prm.alpha_max ** 2)
    opti.subject_to(opti.bounded(prm.thrust_min, ca.vec(THRUST), prm.thrust_max))
    tilt_change = ca.diff(ca.horzcat(ca.DM.zeros(8), TILT), 1, 1)
    thrust_change = ca.diff(ca.horzcat(ca.DM(np.full(4, prm.hover_thrust)), THRUST), 1, 1)
    ropes = ca.diagcat(*[svpn.rope_directions(prm.mount_offsets[i]) for i in range(N_NOZZLES)])  # 12 x 8
    opti.subject_to(opti.bounded(-rope_rate * dt, ca.vec(ca.mtimes(ropes, tilt_change)), rope_rate * dt))
    opti.subject_to(opti.bounded(-thrust_rate * dt, ca.vec(thrust_change), thrust_rate * dt))
    smoothing = ca.sumsqr(tilt_change) + ca.sumsqr(thrust_change) / 100

    target = np.zeros(STATE.size)
    target[STATE.position] = problem.target_position
    target[STATE.quaternion] = quat_from_euler(0.0, 0.0, problem.target_yaw)
    opti.subject_to(X[:, n] == target)
    opti.subject_to(TILT[:, n - 1] == problem.target_tilts.reshape(-1))
    opti.subject_to(tilt_dynamics(problem)(X[:, n], TILT[:, n - 1], THRUST[:, n - 1]) == 0)

    energy = dt * ca.sum2(ca.sum1(THRUST ** 1.5))
    if problem.objective == "time":
        # A little energy makes the redundant inputs (12 for 6 degrees of freedom) unique: without it
        # IPOPT wanders along their null space and stalls at the iteration limit.
        cost = duration + TIME_ENERGY_WEIGHT * energy + SMOOTHING_WEIGHT * smoothing
    else:
        cost = energy + SMOOTHING_WEIGHT * smoothing
    opti.minimize(cost)
    if start is None:
        states, tilts, thrusts = _initial_guess(problem, guess_duration)
    else:
        states, tilts, thrusts = start.states.T, start.tilts.reshape(n, 8).T, start.thrusts.T
    opti.set_initial(X, states)
    opti.set_initial(TILT, tilts)
    opti.set_initial(THRUST, thrusts)
    plugin, options = SOLVERS[problem.solver]
    opti.solver(plugin, options)

    started = time.perf_counter()
    try:
        opti.solve()
        values, message = opti.value, ""
    except RuntimeError as error:
        values = opti.debug.value
        message = f"the solver stopped without a plan ({str(error).splitlines()[-1].strip()[:120]})"
    solve_time = time.perf_counter() - started
    stats = opti.stats()
    status = str(stats.get("return_status", "unknown"))
    g, lbg, ubg = (np.array(values(e)).ravel() for e in (opti.g, opti.lbg, opti.ubg))
    violation = float(np.max(np.concatenate([[0.0], lbg - g, g - ubg])))
    success = bool(stats.get("success", False)) and violation <= VIOLATION_TOLERANCE
    if not success and not message:
        message = f"returned point violates the constraints by {violation:.2e}"
    duration_value = float(values(duration)) if problem.objective == "time" else float(duration)
    return PerchPlan(problem=problem, success=success, status=status, message=message,
                     times=np.linspace(0.0, duration_value, n + 1), states=np.array(values(X)).T,
                     tilts=np.array(values(TILT)).T.reshape(n, 4, 2), thrusts=np.array(values(THRUST)).T,
                     objective_value=float(values(cost)), solve_time=solve_time,
                     iterations=int(stats.get("iter_count", 0)), max_violation=violation)
