"""The NMPC's optimal control problem, described apart from any solver (as acados' AcadosOcp).

Multiple shooting over N stages of length dt on the shared model ``FlexbeeModel(inputs="forces")``
with the actuators in front of it. State (25): the rigid body (13) and the twelve nozzle forces the
actuators apply now (body axes); input (13): the twelve commanded nozzle forces u and one slack s
of the attitude limit. The applied forces follow the command with the actuators' lag,
a' = (u - a) / tau (tau: the slower of fan lag and servo loop), a body moment disturbance M_d
(a parameter, estimated by the controller) adds J^-1 M_d to the angular acceleration, and the vehicle's
body-axis drag of its velocity, -(|v_b| c_q + c_l) v_b (the plant's form, coefficients a parameter: the
flight's), its acceleration. Each nozzle's applied force acts times (1 + g_i) (a thrust-gain error, a parameter)
and the nozzle moments, taken about the geometric centre, get -r x F about a centre of mass at r (a parameter;
the plant's form); the controller estimates both (:mod:`.adaptation`), zero is the nominal vehicle. RK4 over each
interval:

    min  1/2 sum_k |r_k(x_k, u_k)|^2 + 1/2 |r_N(x_N)|^2 + rho sum_k s_k
    s.t. x_{k+1} = RK4(x_k, u_k),                      k = 0 .. N-1
         x_0 = the state predicted at the time the first command acts
         per nozzle i: tan^2(alpha_max) u_z^2 - u_x^2 - u_y^2 >= 0    (tilt cone, smooth at u = 0)
                       T_min <= u_z,  |u|^2 <= T_max^2                 (thrust band)
                       e1_ik . u_i = 0, e2_ik . u_i = 0 where stage k has a scheduled (locked) shape
                       |d_ij . (u_xy - a_xy)| <= lead_max u_z, j = 1..3     (servo slew per rope, linear)
         R33(q_k) + s_k >= cos(attitude_max), 0 <= s_k                 k = 1 .. N-1 (soft body z tilt)

The slew rows bound how far the commanded thrust direction may lead the applied one along each
of the nozzle's three ropes (d_ij: rope j's azimuth; a rope's length moves with h d_ij . tilt): within
``lead_max`` = actuator_time_constant x rope speed limit / rope radius the rope servos stay in their
linear (first-order) range, so the lag model holds and the direction turns at most at the slew
rate. The rows bound the horizontal force change by lead_max times the commanded vertical force:
the change of the tilt's tangent while the thrust holds (the tangent overstates the tilt angle by up
to 27 % at 45 deg: the bound errs on the slow side); linear, so a Gauss-Newton step meets them exactly.
The attitude limit is an exact (l1) penalty: with rho above its multiplier the solution is
the hard-constrained one whenever that exists, and a state beyond the limit still gives a
feasible QP: every QP is feasible (u = a meets every row of a free stage, whose applied forces obey the
input limits; scheduled stages drop the lead rows, whose direction is the schedule's).

The residuals are weighted tracking errors of position, velocity, attitude (twice the vector part of
q_ref^* (x) q), angular rate and the forces around a reference force (hover or the scheduled
shape's), plus, in stage 0, the change from the previously applied forces. All of it is a
Gauss-Newton least squares cost, so a structure-exploiting solver can use J^T J as Hessian.

The locked-direction rows are always present: free stages get the bounds [-T_max, T_max] (never
active, since |f| <= T_max), locked stages [0, 0]. So the problem's structure is the same in every
mode and only numbers change when the schedule does (the solver is built once).

Variables are in stage order [x0, u0, x1, u1, ..., xN] and the constraints stage by stage
(dynamics gap F(x_k, u_k) - x_{k+1}, then that stage's path constraints), the layout that fatrop's
and HPIPM's structure detection needs (SOLVER-NOTES.md).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from dataclasses import asdict, dataclass, field

import casadi as ca
import numpy as np

from ..dynamics import PARAMETERS, STATE, FlexbeeModel, body_drag
from ..effectiveness import N_NOZZLES
from ..params import FlexbeeParams
from ..rk4 import rk4_states
from ..rotations import quat_multiply, rotation_from_quat

NX_BODY, N_FORCES = STATE.size, 12  #: the rigid-body state, the twelve nozzle forces
NX = NX_BODY + N_FORCES  #: rigid body, then the applied nozzle forces (actuator states)
NU = N_FORCES + 1  #: commanded nozzle forces, then the attitude slack
ACTUATOR = slice(NX_BODY, NX)  #: the applied forces inside the OCP state
SLACK = N_FORCES  #: the slack's index inside the OCP input
#: per nozzle: cone, |f|^2, two locked-direction rows, servo slew along each of the three ropes (both signs)
PATH_ROWS_PER_NOZZLE = 10
#: the same in a stage without actuator states: no slew rows (its command is its applied force, so they read
#: lead_max f_z >= 0 and never bind; dropping them cuts HPIPM's work on those stages, docs/nmpc.md)
BODY_PATH_ROWS_PER_NOZZLE = 4
ROPE_AZIMUTHS = np.radians([90.0, 210.0, 330.0])  #: rope j of nozzle i at gamma_i + this (docs/conventions.md)


@dataclass(frozen=True)
class NmpcWeights:
    """Diagonal weights of the least squares cost (squared residual units in brackets)."""

    position: float = 400.0  #: [1/m^2]
    velocity: float = 20.0  #: [s^2/m^2]
    attitude: float = 200.0  #: on 2 vec(q_ref^* q), about the rotation angle [1/rad^2]
    angular_velocity: float = 2.0  #: [s^2/rad^2]
    force: float = 0.2  #: force minus the reference (hover) force [1/N^2]
    #: the same in stages with a scheduled nozzle shape, where only the thrusts are free and they alone
    #: turn the body through the fans' lag (0.2 there: a 5 Hz thrust limit cycle under `lab`) [1/N^2]
    locked_force: float = 1.0
    force_change: float = 0.5  #: stage-0 forces minus the last commanded ones [1/N^2]
    attitude_slack: float = 1e3  #: exact (l1) penalty per unit of attitude-limit slack (R33) [1]
    attitude_slack_quadratic: float = 10.0  #: and a small quadratic one, so the QP Hessian is regular [1]
    terminal_scale: float = 10.0  #: terminal weights = stage weights (states) times this

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"NmpcWeights.{name} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class NmpcSettings:
    """What the OCP is: horizon, interval, integrator, moment arm model, limits and weights."""

    horizon: int = 20
    dt: float = 0.02
    rk4_steps: int = 1  #: RK4 steps per shooting interval
    arm: str = "exact"  #: moment arm of the prediction model ("exact" or "paper")
    attitude_max: float | None = None  #: body z tilt limit [rad]; default min(roll_max, pitch_max)
    #: the applied forces' first-order lag [s]; default the slower of the fan lag and the servo loop
    actuator_time_constant: float | None = None
    #: largest lead of a commanded over the applied thrust direction (tangent-vector units) [1];
    #: default actuator_time_constant x servo_rope_rate_max / rope_radius (docs/nmpc.md)
    lead_max: float | None = None
    #: stages 0 .. K-1 carry the applied forces (and the slew rows); from stage K on the prediction takes
    #: the command as applied (13 states: HPIPM's cost per stage is about a third). None: every stage.
    #: 6 (0.12 s, four fan time constants): docs/nmpc.md (2 was too few: 18 fallbacks on lab circle_fast)
    actuator_stages: int | None = 6
    weights: NmpcWeights = field(default_factory=NmpcWeights)

    def __post_init__(self):
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"NmpcSettings.horizon must be an integer >= 1, got {self.horizon!r}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"NmpcSettings.dt must be a positive number, got {self.dt!r}")
        if int(self.rk4_steps) != self.rk4_steps or self.rk4_steps < 1:
            raise ValueError(f"NmpcSettings.rk4_steps must be an integer >= 1, got {self.rk4_steps!r}")
        if self.arm not in ("exact", "paper"):
            raise ValueError(f"NmpcSettings.arm must be 'exact' or 'paper', got {self.arm!r}")
        if self.attitude_max is not None and not 0.0 < self.attitude_max < math.pi / 2:
            raise ValueError(f"NmpcSettings.attitude_max must be in (0, pi/2) rad, got {self.attitude_max!r}")
        for name in ("actuator_time_constant", "lead_max"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"NmpcSettings.{name} must be a positive number, got {value!r}")
        if self.actuator_stages is not None and (int(self.actuator_stages) != self.actuator_stages
                                                 or self.actuator_stages < 1):
            raise ValueError(f"NmpcSettings.actuator_stages must be an integer >= 1 (beyond the horizon: every "
                             f"stage), got {self.actuator_stages!r}")
        if not isinstance(self.weights, NmpcWeights):
            raise ValueError(f"NmpcSettings.weights must be NmpcWeights, got {type(self.weights).__name__}")


class StageReference:
    """Where stage parameters live inside one stage's block of the parameter vector."""

    position = slice(0, 3)
    velocity = slice(3, 6)
    attitude = slice(6, 10)
    angular_velocity = slice(10, 13)
    force = slice(13, 25)  #: reference nozzle forces (12)
    lock_e1 = slice(25, 37)  #: per nozzle a unit vector normal to the scheduled thrust direction
    lock_e2 = slice(37, 49)  #: and a second one, normal to both
    force_weight = 49  #: the force residual's weight in this stage [1/N^2] (force or locked_force)
    size = 50


class ParameterLayout:
    """The OCP's parameter vector: model parameters, body moment disturbance, drag coefficients, thrust-gain
    errors and CoM offset, last commanded forces, then N + 1 stage blocks."""

    model = slice(0, PARAMETERS.size)
    moment = slice(PARAMETERS.size, PARAMETERS.size + 3)  #: body moment disturbance [N m]
    #: body-axis drag of the velocity, as the plant's: quadratic (3) [N/(m/s)^2] and linear (3) [N/(m/s)]
    drag = slice(PARAMETERS.size + 3, PARAMETERS.size + 9)
    #: per nozzle, its force over the one the model's forces say, minus 1 (0: the nominal fan) [1]
    thrust_gain = slice(PARAMETERS.size + 9, PARAMETERS.size + 13)
    #: the centre of mass from the geometric centre the nozzle moments are taken about [m, body]
    com_offset = slice(PARAMETERS.size + 13, PARAMETERS.size + 16)
    previous_force = slice(PARAMETERS.size + 16, PARAMETERS.size + 28)
    stage = StageReference()

    def __init__(self, horizon: int):
        self.horizon = int(horizon)

    @property
    def size(self) -> int:
        return self.previous_force.stop + (self.horizon + 1) * self.stage.size

    def stage_block(self, k: int) -> slice:
        start = self.previous_force.stop + k * self.stage.size
        return slice(start, start + self.stage.size)


@dataclass(frozen=True)
class OcpStructure:
    """Stage dimensions, as HPIPM's and fatrop's manual structure options want them."""

    nx: list[int]
    nu: list[int]  #: length N + 1 (last 0)
    ng: list[int]


class NmpcOcp:
    """The symbolic OCP: variables, parameters, cost, constraints and their constant bounds.

    ``nlp`` is a dict {x, p, f, g} of MX expressions for ``nlpsol``; ``r`` the stacked least
    squares residual (f = 1/2 |r|^2); ``constraint_curvature`` = sum_j |lam_j| c_j(w) in the
    symbol ``abs_multipliers``, whose Hessian is the convex part of the path rows' curvature that a
    Gauss-Newton QP adds; the bound helpers give the numbers for one solve.
    """

    def __init__(self, params: FlexbeeParams | None = None, settings: NmpcSettings | None = None):
        self.params = params if params is not None else FlexbeeParams()
        self.settings = settings if settings is not None else NmpcSettings()
        s = self.settings
        self.N, self.dt = int(s.horizon), float(s.dt)
        self.model = FlexbeeModel(self.params, inputs="forces", arm=s.arm)
        self.layout = ParameterLayout(horizon=self.N)
        attitude_max = s.attitude_max if s.attitude_max is not None else min(self.params.roll_max,
                                                                           self.params.pitch_max)
        self.attitude_max = float(attitude_max)
        prm = self.params
        self.actuator_time_constant = float(s.actuator_time_constant if s.actuator_time_constant is not None
                                            else max(prm.motor_time_constant, prm.servo_time_constant))
        # the applied direction turns at lead / tau: with the lag model's tau the slew rate is reached at the
        # bound (the servo loop's 0.02 s instead made it 2/3 of it: 10.6 cm on lab circle_limit, 2.1 with this)
        self.lead_max = float(s.lead_max if s.lead_max is not None
                              else self.actuator_time_constant * prm.servo_rope_rate_max / prm.rope_radius)
        #: model p, the moment disturbance, the drag, the thrust-gain errors and the CoM offset
        self.n_model_parameters = self.layout.com_offset.stop
        self.rate = self._rate()
        self.adaptation_sensitivity = self._adaptation_sensitivity()
        self.step = self._rk4_step()
        self.advance = self._advance()
        self._build()

    # ------------------------------------------------------------------------------------------
    def _rate(self) -> ca.Function:
        """z' of the prediction: the shared model driven by the applied forces, the moment disturbance, the
        drag, and the actuators' response to the command (the slack does not enter)."""
        z, u, p = ca.SX.sym("z", NX), ca.SX.sym("u", NU), ca.SX.sym("p", self.n_model_parameters)
        body, applied, p_model = z[0:NX_BODY], z[ACTUATOR], p[self.layout.model]
        # each nozzle's force (and with it its moment: the wrench is homogeneous in it) times its gain
        gains = 1.0 + p[self.layout.thrust_gain]
        acting = ca.vertcat(*[gains[i] * applied[3 * i:3 * i + 3] for i in range(N_NOZZLES)])
        body_rate = self.model.f(body, acting, p_model)
        inertia, mass = p_model[self.model.parameters.inertia], p_model[self.model.parameters.mass]
        # the nozzle moments are about the geometric centre: about the CoM add -r x F (the plant's form)
        force = sum(acting[3 * i:3 * i + 3] for i in range(N_NOZZLES))
        com_moment = -ca.cross(p[self.layout.com_offset], force)
        # drag of the ground velocity in body axes, the plant's form (it knows no wind: the force estimate
        # takes the rest): -(|v_b| c_q + c_l) v_b, smooth at rest
        rotation = rotation_from_quat(body[STATE.quaternion])
        v_body = ca.mtimes(rotation.T, body[STATE.velocity])
        drag = p[self.layout.drag]
        drag_body = body_drag(v_body, drag[0:3], drag[3:6])
        disturbance = ca.vertcat(ca.SX.zeros(3), ca.mtimes(rotation, drag_body) / mass, ca.SX.zeros(4),
                                 (p[self.layout.moment] + com_moment) / inertia)
        zdot = ca.vertcat(body_rate + disturbance, (u[0:N_FORCES] - applied) / self.actuator_time_constant)
        return ca.Function("nmpc_rate", [z, u, p], [zdot], ["z", "u", "p"], ["zdot"])

    def _adaptation_sensitivity(self) -> ca.Function:
        """d(m v', J w') / d(g, r) (6 x 4) at z: g one thrust-gain error of all four fans, r the CoM offset; the
        regressor of :class:`~flexbee_opt.control.adaptation.ActuationEstimator` (the prediction's own)."""
        z, p = ca.SX.sym("z", NX), ca.SX.sym("p", self.n_model_parameters)
        gain, offset = ca.SX.sym("g"), ca.SX.sym("r", 3)
        lay, parameters = self.layout, self.model.parameters
        p_theta = ca.vertcat(p[0:lay.thrust_gain.start], p[lay.thrust_gain] + gain, offset,
                             p[lay.com_offset.stop:self.n_model_parameters])
        zdot = self.rate(z, ca.SX.zeros(NU), p_theta)
        scaled = ca.vertcat(p[parameters.mass] * zdot[STATE.velocity],
                            p[parameters.inertia] * zdot[STATE.angular_velocity])
        theta = ca.vertcat(gain, offset)
        # at the estimate p carries (gain 0 on top of p's gains, the offset p's)
        jacobian = ca.substitute(ca.jacobian(scaled, theta), theta, ca.vertcat(0, p[lay.com_offset]))
        return ca.Function("nmpc_adaptation_sensitivity", [z, p], [jacobian], ["z", "p"], ["sensitivity"])

    def _rk4_step(self) -> ca.Function:
        x, u, p = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("p", self.n_model_parameters)
        steps = self.settings.rk4_steps
        xk = rk4_states(self.rate, x, (u, p), self.dt / steps, steps)[-1]
        return ca.Function("nmpc_rk4_step", [x, u, p], [xk], ["x", "u", "p"], ["x_next"])

    def _advance(self) -> ca.Function:
        """The same prediction over a given time h [s] (the delay, the last period): RK4 steps of at most dt / 2."""
        x, u, p, h = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("p", self.n_model_parameters), ca.SX.sym("h")
        xk = rk4_states(self.rate, x, (u, p), h / 2, 2)[-1]
        return ca.Function("nmpc_advance", [x, u, p, h], [xk], ["x", "u", "p", "h"], ["x_next"])

    def _stage_functions(self):
        w, st = self.settings.weights, self.layout.stage
        x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
        ref, u_prev = ca.SX.sym("ref", st.size), ca.SX.sym("u_prev", N_FORCES)
        q, q_ref = x[STATE.quaternion], ref[st.attitude]
        q_ref_conj = ca.vertcat(q_ref[0], -q_ref[1:4])
        attitude_error = 2 * quat_multiply(q_ref_conj, q)[1:4]
        state_residual = ca.vertcat(
            math.sqrt(w.position) * (x[STATE.position] - ref[st.position]),
            math.sqrt(w.velocity) * (x[STATE.velocity] - ref[st.velocity]),
            math.sqrt(w.attitude) * attitude_error,
            math.sqrt(w.angular_velocity) * (x[STATE.angular_velocity] - ref[st.angular_velocity]),
        )
        command = u[0:N_FORCES]
        force_residual = ca.vertcat(ca.sqrt(ref[st.force_weight]) * (command - ref[st.force]),
                                    math.sqrt(w.attitude_slack_quadratic) * u[SLACK])
        stage = ca.Function("nmpc_stage_residual", [x, u, ref], [ca.vertcat(state_residual, force_residual)])
        first = ca.Function("nmpc_first_residual", [x, u, ref, u_prev],
                            [ca.vertcat(state_residual, force_residual,
                                        math.sqrt(w.force_change) * (command - u_prev))])
        terminal = ca.Function("nmpc_terminal_residual", [x, ref], [math.sqrt(w.terminal_scale) * state_residual])

        body_z_up = rotation_from_quat(q)[2, 2]  # R33 = 1 - 2 (q_x^2 + q_y^2)
        tan_sq = math.tan(self.params.alpha_max) ** 2

        def path_rows(with_slew: bool) -> ca.Function:
            rows = []
            for i in range(N_NOZZLES):
                f, a = u[3 * i:3 * i + 3], x[ACTUATOR][3 * i:3 * i + 3]
                rows += [tan_sq * f[2] ** 2 - f[0] ** 2 - f[1] ** 2, ca.sumsqr(f),
                         ca.dot(ref[st.lock_e1][3 * i:3 * i + 3], f), ca.dot(ref[st.lock_e2][3 * i:3 * i + 3], f)]
                if with_slew:
                    lead = f[0:2] - a[0:2]
                    ropes = self.params.mount_offsets[i] + ROPE_AZIMUTHS
                    along = [math.cos(angle) * lead[0] + math.sin(angle) * lead[1] for angle in ropes]
                    rows += [self.lead_max * f[2] - sign * row for row in along for sign in (1.0, -1.0)]  # >= 0
            return ca.Function("nmpc_path" if with_slew else "nmpc_body_path", [x, u, ref],
                               [ca.vertcat(*rows, body_z_up + u[SLACK])])

        # The convex part of each path row's curvature, weighted by |multiplier|: for an active cone
        # (lower bound) -lam d2(cone) = |lam| diag(2, 2, -2 tan^2): keep the horizontal 2 |lam|;
        # thrust cap: 2 |lam| I; attitude: 4 |lam| on q_x, q_y. The lock rows are linear; the slew row's
        # curvature is indefinite and left out.
        def curvature_of(rows_per_nozzle: int) -> ca.Function:
            weights = ca.SX.sym("abs_lam", rows_per_nozzle * N_NOZZLES + 1)
            curvature = weights[-1] * 2 * (q[1] ** 2 + q[2] ** 2)
            for i in range(N_NOZZLES):
                f, row = u[3 * i:3 * i + 3], rows_per_nozzle * i
                curvature += weights[row] * (f[0] ** 2 + f[1] ** 2) + weights[row + 1] * ca.sumsqr(f)
            return ca.Function(f"nmpc_path_curvature_{rows_per_nozzle}", [x, u, weights], [curvature])

        path = {True: path_rows(True), False: path_rows(False)}
        path_curvature = {True: curvature_of(PATH_ROWS_PER_NOZZLE), False: curvature_of(BODY_PATH_ROWS_PER_NOZZLE)}
        return stage, first, terminal, path, path_curvature

    def _build(self):
        N, lay = self.N, self.layout
        self.stage_functions = self._stage_functions()  # also what a peer solver is given (bench nmpc-peers)
        p = ca.MX.sym("p", lay.size)
        K = N + 1 if self.settings.actuator_stages is None else min(int(self.settings.actuator_stages), N + 1)
        self.actuator_stages = K
        self.nx_stage = [NX if k < K else NX_BODY for k in range(N + 1)]
        self.ng_stage = [self.path_rows(k) for k in range(N)]
        xs = [ca.MX.sym(f"x{k}", self.nx_stage[k]) for k in range(N + 1)]
        us = [ca.MX.sym(f"u{k}", NU) for k in range(N)]
        p_model, u_prev = p[0:self.n_model_parameters], p[lay.previous_force]
        # sum_j |lam_j| c_j(w): the convex constraint curvature a Gauss-Newton Hessian may add
        self.abs_multipliers = ca.MX.sym("abs_lam_g", sum(self.nx_stage[1:]) + sum(self.ng_stage))
        variables, gaps_and_paths, residuals, curvature, start = [], [], [], 0, 0
        for k in range(N):
            start += self.nx_stage[k + 1]
            lam = self.abs_multipliers[start:start + self.ng_stage[k]]
            residual, x_next, path, stage_curvature = self.stage_terms(k, xs[k], us[k], p_model,
                                                                       p[lay.stage_block(k)], u_prev, lam)
            start += self.ng_stage[k]
            variables += [xs[k], us[k]]
            gaps_and_paths += [xs[k + 1] - x_next, path]
            residuals.append(residual)
            curvature += stage_curvature
        variables.append(xs[N])  # x_N has no input, so no slack: its attitude is left to the cost
        self.constraint_curvature = curvature
        residuals.append(self.terminal_terms(xs[N], p[lay.stage_block(N)]))
        self.w = ca.vertcat(*variables)
        self.p = p
        self.r = ca.vertcat(*residuals)
        self.g = ca.vertcat(*gaps_and_paths)
        self.n_w, self.n_g = self.w.numel(), self.g.numel()
        # the exact penalty: a linear cost on the slacks (f = 1/2 |r|^2 + linear_cost . w)
        linear = np.zeros(self.n_w)
        for k in range(N):
            linear[self.input_index(k).start + SLACK] = self.settings.weights.attitude_slack
        self.linear_cost = linear
        self.nlp = {"x": self.w, "p": p, "f": 0.5 * ca.sumsqr(self.r) + ca.dot(ca.DM(linear), self.w), "g": self.g}
        self.structure = OcpStructure(nx=list(self.nx_stage), nu=[NU] * N + [0], ng=list(self.ng_stage) + [0])

    def stage_terms(self, k: int, x, u, p_model, ref, u_prev, abs_lam):
        """Stage k < N's least squares residual, next state F(x_k, u_k) (its gap row is x_{k+1} - F), path rows
        and |multiplier|-weighted path curvature, for MX symbols (the whole NLP) or SX ones (one stage's QP data,
        :meth:`stage_qp_functions`): one definition for both."""
        stage_res, first_res, _, path, path_curvature = self.stage_functions
        z = x if self.nx_stage[k] == NX else ca.vertcat(x, u[0:N_FORCES])  # a body-only stage applies its command
        z_next = self.step(z, u, p_model)
        x_next = z_next if self.nx_stage[k + 1] == NX else z_next[0:NX_BODY]
        residual = first_res(z, u, ref, u_prev) if k == 0 else stage_res(z, u, ref)
        actuated = self.has_actuator(k)
        return residual, x_next, path[actuated](z, u, ref), path_curvature[actuated](z, u, abs_lam)

    def terminal_terms(self, x, ref):
        """The terminal residual of x_N (a body-only x_N is padded with zero forces, which it does not weigh)."""
        terminal = self.stage_functions[2]
        return terminal(x if self.nx_stage[self.N] == NX else ca.vertcat(x, type(x).zeros(N_FORCES)), ref)

    def stage_qp_names(self, k: int) -> tuple[str, ...]:
        """The QP data functions of stage k < N: (dynamics, cost, path rows), of stage N: (terminal cost,). Stages
        of one kind share a function: the dynamics by their state sizes, the cost by (first stage or not, state
        size), the path rows by whether the stage carries the actuator states."""
        nx = self.nx_stage[k]
        if k == self.N:
            return (f"nmpc_qp_terminal_{nx}",)
        return (f"nmpc_qp_dynamics_{nx}_{self.nx_stage[k + 1]}", f"nmpc_qp_cost{'0' if k == 0 else ''}_{nx}",
                f"nmpc_qp_path_{nx}")

    def stage_qp_functions(self) -> list[ca.Function]:
        """The Gauss-Newton QP's data as small SX Functions per kind of stage, as acados lays it out (together, what
        the whole horizon's MX Function gives, block by block: tests/test_nmpc_hpipm.py), in the order of
        :meth:`stage_qp_names` over the stages, each once. Matrices dense and column-major, over (x_k, u_k):

        - dynamics (x_k, u_k, p_model) -> (F(x_k, u_k), [dF/dx dF/du]);
        - cost (x_k, u_k, ref_k, u_prev, |lam| of its path rows) -> (Q, S, R: the blocks of J'J plus the path rows'
          |lam|-weighted convex curvature, grad = J'r + the slack's exact penalty, the stage cost);
        - path (x_k, u_k, ref_k) -> (the path rows, their Jacobian [C D]);
        - terminal (x_N, ref_N) -> (Q, grad, cost).

        One function per part keeps each small: the dynamics Jacobian (16-20 k instructions) is compiled once per
        pair of state sizes, and gcc's time grows faster than a function's length (docs/nmpc.md)."""
        functions = {}
        for k in range(self.N + 1):
            for name in self.stage_qp_names(k):
                if name not in functions:
                    functions[name] = self._stage_qp_function(k, name)
        return list(functions.values())

    @functools.cached_property
    def _full_dynamics(self) -> ca.Function:
        """(z, u, p_model) -> (RK4 step, its dense Jacobian [d/dz d/du]) of the 25-state: the one large QP data
        function (16 k instructions), which every kind of stage evaluates."""
        z, u, p_model = ca.SX.sym("z", NX), ca.SX.sym("u", NU), ca.SX.sym("p_model", self.n_model_parameters)
        z_next = self.step(z, u, p_model)
        return ca.Function(
            f"nmpc_qp_dynamics_{NX}_{NX}", [z, u, p_model],
            [z_next, ca.densify(ca.jacobian(z_next, ca.vertcat(z, u)))], ["x", "u", "p_model"], ["x_next", "AB"])

    def _stage_dynamics(self, k: int, name: str) -> ca.Function:
        """Stage k's (F, [dF/dx dF/du]) from the 25-state's: a body-only stage k is the 25-state step from its
        applied forces equal to its command (their lag then keeps them there: the same F), so its Jacobian in
        the command is the sum of the columns of applied force and command (chain rule); a stage followed by a
        body-only one keeps the rigid-body rows. One compiled Jacobian serves every kind (an MX call of it)."""
        full = self._full_dynamics
        nx, nx_next = self.nx_stage[k], self.nx_stage[k + 1]
        if (nx, nx_next) == (NX, NX):
            return full
        x, u, p_model = ca.MX.sym("x", nx), ca.MX.sym("u", NU), ca.MX.sym("p_model", self.n_model_parameters)
        z = x if nx == NX else ca.vertcat(x, u[0:N_FORCES])
        z_next, jac = full(z, u, p_model)
        jac = jac[0:nx_next, :]
        if nx != NX:  # columns: body (13), applied forces (12), command (12), slack (1)
            jac = ca.horzcat(jac[:, 0:NX_BODY], jac[:, NX_BODY:NX] + jac[:, NX:NX + N_FORCES], jac[:, NX + N_FORCES:])
        return ca.Function(name, [x, u, p_model], [z_next[0:nx_next], jac], ["x", "u", "p_model"], ["x_next", "AB"])

    def _stage_qp_function(self, k: int, name: str) -> ca.Function:
        st, nx = self.layout.stage, self.nx_stage[k]
        x, ref = ca.SX.sym("x", nx), ca.SX.sym("ref", st.size)
        if k == self.N:
            residual = self.terminal_terms(x, ref)
            jac = ca.jacobian(residual, x)
            return ca.Function(name, [x, ref], [ca.densify(ca.mtimes(jac.T, jac)), ca.densify(ca.mtimes(jac.T, residual)),
                                                0.5 * ca.sumsqr(residual)], ["x", "ref"], ["Q", "grad", "f"])
        dynamics, cost, _ = self.stage_qp_names(k)
        if name == dynamics:  # from the one compiled 25-state Jacobian, without this stage's own graph
            return self._stage_dynamics(k, name)
        u, p_model = ca.SX.sym("u", NU), ca.SX.sym("p_model", self.n_model_parameters)
        u_prev, abs_lam = ca.SX.sym("u_prev", N_FORCES), ca.SX.sym("abs_lam", self.ng_stage[k])
        residual, x_next, path, curvature = self.stage_terms(k, x, u, p_model, ref, u_prev, abs_lam)
        v = ca.vertcat(x, u)
        if name == cost:
            jac = ca.jacobian(residual, v)
            hessian = ca.mtimes(jac.T, jac) + ca.hessian(curvature, v)[0]
            rho = self.settings.weights.attitude_slack
            penalty = ca.DM.zeros(nx + NU)
            penalty[nx + SLACK] = rho
            outputs = [hessian[0:nx, 0:nx], hessian[nx:, 0:nx], hessian[nx:, nx:], ca.mtimes(jac.T, residual) + penalty]
            return ca.Function(name, [x, u, ref, u_prev, abs_lam],
                               [ca.densify(out) for out in outputs] + [0.5 * ca.sumsqr(residual) + rho * u[SLACK]],
                               ["x", "u", "ref", "u_prev", "abs_lam"], ["Q", "S", "R", "grad", "f"])
        return ca.Function(name, [x, u, ref], [path, ca.densify(ca.jacobian(path, v))], ["x", "u", "ref"],
                           ["path", "CD"])

    # ------------------------------------------------------------------------------------------
    def has_actuator(self, k: int) -> bool:
        """Stage k carries the applied forces (and so the servo slew rows)."""
        return self.nx_stage[k] == NX

    def rows_per_nozzle(self, k: int) -> int:
        return PATH_ROWS_PER_NOZZLE if self.has_actuator(k) else BODY_PATH_ROWS_PER_NOZZLE

    def path_rows(self, k: int) -> int:
        """Stage k's path constraints: its nozzles' rows, then the attitude limit."""
        return N_NOZZLES * self.rows_per_nozzle(k) + 1

    def state_index(self, k: int) -> slice:
        start = sum(self.nx_stage[:k]) + k * NU
        return slice(start, start + self.nx_stage[k])

    def input_index(self, k: int) -> slice:
        start = sum(self.nx_stage[:k + 1]) + k * NU
        return slice(start, start + NU)

    def variable_bounds(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """lbx, ubx: x_0 fixed, forces in the thrust box, slacks in [0, 2] (R33 >= -1: 2 always suffices;
        stage 0's is 0, its row is not imposed), other states free."""
        prm = self.params
        lbx, ubx = np.full(self.n_w, -np.inf), np.full(self.n_w, np.inf)
        lbx[self.state_index(0)] = ubx[self.state_index(0)] = x0
        force_lb = np.append(np.tile([-prm.thrust_max, -prm.thrust_max, prm.thrust_min], N_NOZZLES), 0.0)
        force_ub = np.append(np.full(N_FORCES, prm.thrust_max), 2.0)
        for k in range(self.N):
            lbx[self.input_index(k)], ubx[self.input_index(k)] = force_lb, force_ub
        ubx[self.input_index(0).start + SLACK] = 0.0
        return lbx, ubx

    def constraint_bounds(self, locked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """lbg, ubg given which stages (N bools) have their nozzle directions scheduled."""
        prm, N = self.params, self.N
        t_max_sq = prm.thrust_max ** 2
        cone_ub = math.tan(prm.alpha_max) ** 2 * t_max_sq
        lbg, ubg = [], []
        for k in range(N):
            lbg.append(np.zeros(self.nx_stage[k + 1]))
            ubg.append(np.zeros(self.nx_stage[k + 1]))
            lock_bound = 0.0 if locked[k] else prm.thrust_max
            lead_ub = 3.0 * self.lead_max * prm.thrust_max + 4.0 * prm.thrust_max  # never active
            # a scheduled stage's direction is the schedule's (the servos follow the shape, not the command),
            # and a lead bound there could contradict the lock rows: inactive
            lead_lb = -lead_ub if locked[k] else 0.0
            slew = self.rows_per_nozzle(k) - BODY_PATH_ROWS_PER_NOZZLE
            stage_lb = np.tile([0.0, 0.0, -lock_bound, -lock_bound] + [lead_lb] * slew, N_NOZZLES)
            stage_ub = np.tile([cone_ub, t_max_sq, lock_bound, lock_bound] + [lead_ub] * slew, N_NOZZLES)
            # x_0 is the measurement: the attitude limit starts at stage 1 (R33 >= -1 always holds).
            attitude_lb = -1.0 if k == 0 else math.cos(self.attitude_max)
            lbg.append(np.append(stage_lb, attitude_lb))
            ubg.append(np.append(stage_ub, 3.0))  # R33 + slack <= 1 + 2
        return np.concatenate(lbg), np.concatenate(ubg)

    def fingerprint(self) -> str:
        """A hash of everything that defines the problem's functions (for the compile cache)."""
        text = json.dumps({"params": self.params.as_dict(), "settings": repr(self.settings),
                           "casadi": ca.__version__, "layout": self.layout.size}, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]
