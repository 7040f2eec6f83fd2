"""Nonlinear MPC for Flexbee: the OCP of :mod:`.ocp`, solved by a back-end of :mod:`.nmpc_solvers`.

Usage::

    from flexbee_opt.control.nmpc import NmpcController
    from flexbee_opt.control.pid import CascadedPid

    nmpc = NmpcController(params, trajectory=scenario_trajectory, fallback=CascadedPid(params),
                          solver="rti", compiled=True)       # solver: rti | gn-sqp | ipopt | fatrop
    nmpc.reset(x0, t0=0.0)
    out = nmpc.compute(t, x, trajectory.reference(t))      # out.commands = [alpha(4), beta(4), thrust(4)]

Each period the controller evaluates the trajectory over its horizon (t, t + dt, ..., t + N dt);
without a trajectory it holds the ``reference`` passed to :meth:`compute` over the whole horizon.
Stages whose reference is TRANSITION or LOCKED with a ``nozzle_shape`` constrain each nozzle force
to the scheduled thrust direction (only the thrusts stay free there), so the prediction sees the
loss of actuation before it happens.

Warm start: the previous solution shifted by one stage (states, forces and multipliers; the
Gauss-Newton back-ends use the multipliers for the constraint curvature). The first-stage forces go
through the soft mixer (beta held where a nozzle is straight); tilt and thrust are then saturated
to the limits (a real-time iteration meets nonlinear limits to first order only; the message says
when). A constant world force and a constant body moment disturbance are estimated from the one-step
prediction error and fed to the model (``disturbance_gain``, ``moment_gain``; 0 turns them off).

Actuators and delay: the OCP's state carries the nozzle forces the actuators apply (there are no
actuator sensors: the controller runs the prediction's lag model on the commands it has sent, the
fallback's included), and a command computed at t acts at t + ``delay``: the OCP starts from the
state predicted at that time under the commands still in flight, with the references of then.

A failed solve (solver status, or a non-finite result) returns the ``fallback`` controller's
command (or, without one, the last good command), with status ``fallback``; it is logged and
counted in ``failure_count``, and the warm start is dropped. A fallback that takes over afresh (not
used the step before) is reset at the current state, its integrators seeded with the NMPC's
disturbance estimate, so it does not resume from integrators that went stale while it was idle.
See docs/nmpc.md.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import native
from ..allocation import SoftMixer, forces_from_commands
from ..dynamics import DRAG_SMOOTHING, STATE
from ..effectiveness import N_NOZZLES
from ..params import FlexbeeParams
from ..rotations import balancing_attitude, euler_from_quat, rotation_from_quat_np
from .adaptation import ActuationEstimator, AdaptationSettings
from .base import ControlOutput, Controller, Mode, Reference, Trajectory
from .compiled import compiler_available
from .nmpc_native import PredictionKernels
from .nmpc_solvers import Guess, OcpInstance, SolveResult, make_solver
from .ocp import ACTUATOR, N_FORCES, NX, NX_BODY, SLACK, NmpcOcp, NmpcSettings
from .ocp import StageReference as StageBlock
from .pid import IntegratorState

log = logging.getLogger(__name__)

#: Back-ends compiled by default when a C compiler is present (their build takes ~20 s once, then cached).
AUTO_COMPILED_SOLVERS = ("rti", "gn-sqp")

#: Modes in which a reference's nozzle shape is a hard schedule for the prediction.
SCHEDULED_MODES = (Mode.TRANSITION, Mode.LOCKED, Mode.PERCHED)


#: Largest change of a nozzle's thrust direction between two periods [rad] for which the one-step
#: prediction (which has no servo dynamics) is trusted to update the disturbance estimate. Beyond it the
#: rope servos (first-order 0.02 s, slew-limited) are still moving and their lag would be learnt as wind:
#: after the return to full actuation in ``transition_disturbed`` that drove the estimate to +-6 N.
SERVO_SETTLED_TURN = np.radians(3.0)


def _largest_turn(forces_a: np.ndarray, forces_b: np.ndarray) -> float:
    """Largest angle between the nozzles' force directions in two (12,) force vectors [rad]."""
    a, b = forces_a.reshape(4, 3), forces_b.reshape(4, 3)
    cos = np.sum(a * b, axis=1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-12)
    return float(np.max(np.arccos(np.clip(cos, -1.0, 1.0))))


@dataclass(frozen=True)
class Prediction:
    """The last solve's plan: times (N+1), rigid-body states (N+1 x 13), commanded nozzle forces (N x 12),
    locked stages (N), the applied forces (N+1 x 12) and the attitude-limit slacks (N)."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    locked: np.ndarray
    applied: np.ndarray
    slack: np.ndarray


def direction_basis(alpha: np.ndarray, beta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit thrust directions u(alpha, beta) and two unit normals, du/dbeta / sin(alpha) and du/dalpha.

    ``alpha``, ``beta`` of shape (..., 4) give arrays (..., 4, 3); the normals exist at alpha = 0 too.
    """
    cos_a, sin_a, cos_b, sin_b = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    u = np.stack([sin_a * cos_b, sin_a * sin_b, cos_a], axis=-1)
    e1 = np.stack([-sin_b, cos_b, np.zeros_like(sin_b)], axis=-1)
    e2 = np.stack([cos_a * cos_b, cos_a * sin_b, -sin_a], axis=-1)
    return u, e1, e2


class _StageReference:
    """What a stage's block takes from its Reference and keeps while the reference is in the horizon (a stage
    time stays there N + 1 periods): its numbers in one row, whether its nozzle shape is scheduled, and then the
    shape's directions, the yaw and the least squares thrust fit of the scheduled directions."""

    #: the row: the stage block's position, velocity, attitude (raw), angular velocity, then the acceleration, then
    #: the lock rows and the force weight as the block has them
    attitude, velocity, acceleration = StageBlock.attitude, StageBlock.velocity, slice(13, 16)
    schedule = slice(16, 16 + StageBlock.size - StageBlock.lock_e1.start)

    def __init__(self, reference: Reference, weights):
        self.locked = reference.mode in SCHEDULED_MODES and reference.nozzle_shape is not None
        lock_e1, lock_e2 = np.tile([1.0, 0.0, 0.0], 4), np.tile([0.0, 1.0, 0.0], 4)
        if self.locked:
            shape = reference.nozzle_shape
            u, e1, e2 = direction_basis(np.asarray(shape.alpha, dtype=float)[None], np.asarray(shape.beta, dtype=float)[None])
            self.directions = u[0]
            self.thrust_fit = np.linalg.pinv(np.swapaxes(u, 1, 2))[0]  # (4 x 3): thrusts of a body force
            lock_e1, lock_e2 = e1.reshape(-1), e2.reshape(-1)
            q = np.asarray(reference.attitude, dtype=float)[None]
            self.yaw = float(euler_from_quat(q / np.linalg.norm(q, axis=1, keepdims=True))[0, 2])
        self.row = np.concatenate([reference.position, reference.velocity, reference.attitude,
                                   reference.angular_velocity, reference.acceleration, lock_e1, lock_e2,
                                   [weights.locked_force if self.locked else weights.force]]).astype(float)


class NmpcController(Controller):
    """Multiple-shooting NMPC on the nozzle forces; see the module docstring for the interface.

    ``model_parameters``: the prediction model's p = [mass, Ixx, Iyy, Izz, wind(3)] (default: the
    nominal vehicle, no wind). ``solver_options``: the back-end's options (e.g. ``max_iterations``).
    ``compiled``: run the OCP's functions as C compiled with gcc -O2, cached in ``cache_dir``; None (the
    default) compiles the Gauss-Newton back-ends (rti, gn-sqp: one build of ~20 s, then cached) wherever the C
    compiler is on PATH, and runs ipopt/fatrop (a minute per build) and machines without one uncompiled.
    ``disturbance_gain`` in [0, 1]: per step, that fraction of the one-step velocity prediction error
    (times mass / dt) is added to an estimated world force, which the prediction model carries in its
    wind parameter: integral action against a constant disturbance or a mass mismatch (0 = off).
    ``moment_gain`` in [0, 1]: the same for the angular rate's prediction error (times inertia / dt), a body
    moment disturbance (a CoM offset, a fan's thrust error). ``delay`` [s] >= 0: a command acts this long
    after the state it is computed from (compute and actuation delay); None (the default): the flight's,
    which :func:`~flexbee_opt.simulation.simulate` passes on (the conditions' compute delay, 5 ms under
    ``lab``), else 0. ``drag``: (quadratic (3) [N/(m/s)^2], linear (3) [N/(m/s)]) body-axis drag coefficients of
    the prediction model; None (the default): the flight's, which ``simulate()`` passes on (its conditions'
    drag: none under ``ideal``), else none. ``adaptation`` (default True): estimate a thrust-gain error and a CoM
    offset from the same prediction errors (:class:`~flexbee_opt.control.adaptation.ActuationEstimator`, tuned by
    ``adaptation_settings``) and predict with them: the force and moment errors they cause turn with the forces,
    which the constant estimates cannot follow; False: the prediction keeps the nominal fans and CoM.
    """

    def __init__(self, params: FlexbeeParams | None = None, *, trajectory: Trajectory | None = None,
                 fallback: Controller | None = None, solver: str = "rti", solver_options: dict | None = None,
                 settings: NmpcSettings | None = None, model_parameters=None, compiled: bool | None = None,
                 cache_dir: str | Path | None = None, disturbance_gain: float = 0.1, moment_gain: float = 0.1,
                 delay: float | None = None, drag=None, adaptation: bool = True,
                 adaptation_settings: AdaptationSettings | None = None):
        self.params = params if params is not None else FlexbeeParams()
        self.ocp = NmpcOcp(self.params, settings)
        self.settings = self.ocp.settings
        self.dt = self.ocp.dt
        self.solver_name = solver
        if compiled is None:
            compiled = solver in AUTO_COMPILED_SOLVERS and compiler_available()
        self.compiled = bool(compiled)
        self.solver = make_solver(solver, self.ocp, solver_options, compiled=self.compiled,
                                  cache_dir=None if cache_dir is None else Path(cache_dir))
        model = self.ocp.model
        p = model.default_parameters() if model_parameters is None else np.asarray(model_parameters, dtype=float)
        if (p.shape != (model.np,) or not np.all(np.isfinite(p)) or p[model.parameters.mass] <= 0
                or np.any(p[model.parameters.inertia] <= 0)):
            raise ValueError(f"model_parameters must be {model.np} finite values [mass>0, inertia>0 (3), wind (3)], "
                             f"got {model_parameters!r}")
        self.model_parameters = p
        if not 0.0 <= disturbance_gain <= 1.0:
            raise ValueError(f"disturbance_gain must be in [0, 1], got {disturbance_gain!r}")
        self.disturbance_gain = float(disturbance_gain)
        if not 0.0 <= moment_gain <= 1.0:
            raise ValueError(f"moment_gain must be in [0, 1], got {moment_gain!r}")
        self.moment_gain = float(moment_gain)
        if not isinstance(adaptation, bool):
            raise ValueError(f"adaptation must be True or False, got {adaptation!r}")
        if adaptation_settings is not None and not isinstance(adaptation_settings, AdaptationSettings):
            raise ValueError(f"adaptation_settings must be AdaptationSettings, got {type(adaptation_settings).__name__}")
        #: the thrust-gain and CoM estimate (None: off)
        self.adaptation = ActuationEstimator(adaptation_settings) if adaptation else None
        self._delay_given = delay is not None
        self.delay = self._checked_delay(0.0 if delay is None else delay)
        self._drag_given = drag is not None
        self.drag = self._checked_drag(((0.0,) * 3, (0.0,) * 3) if drag is None else drag)
        if fallback is not None and not isinstance(fallback, Controller):
            raise ValueError(f"fallback must be a Controller, got {type(fallback).__name__}")
        self.fallback = fallback
        self.trajectory = trajectory
        self.mixer = SoftMixer(self.params)
        self.failure_count = 0
        self.prediction: Prediction | None = None
        self._hover_forces = model.hover_input()
        self._tau = self.ocp.actuator_time_constant
        self._variable_bounds = self.ocp.variable_bounds(np.concatenate([model.hover_state(), self._hover_forces]))
        self._constraint_bounds: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        # the warm start's shift as index gathers (shift of the indices themselves; -1: a multiplier set to 0)
        self._w_shift = shift(np.arange(self.ocp.n_w, dtype=float), None, self.ocp).astype(int)
        self._lam_shift = shift_constraints(np.arange(1, self.ocp.n_g + 1, dtype=float), self.ocp).astype(int) - 1
        # the plan's inputs (N x 13) and 25-states (N+1 x 25) as gathers from w: a stage without actuator states
        # takes its command as applied (the last stage: the last command)
        ocp = self.ocp
        self._plan_inputs = np.array([np.arange(ocp.input_index(k).start, ocp.input_index(k).stop)
                                      for k in range(ocp.N)])
        self._plan_states = np.array([np.concatenate([np.arange(ocp.state_index(k).start, ocp.state_index(k).stop),
                                                      self._plan_inputs[min(k, ocp.N - 1), 0:N_FORCES]])[0:NX]
                                      for k in range(ocp.N + 1)])
        # compiled: the per-period prediction and wrench as native kernels (the same numbers, fewer microseconds)
        kernel_cache = None if cache_dir is None else Path(cache_dir)
        self._kernels = native.kernels_or_none(lambda: PredictionKernels(self.ocp, kernel_cache), True,
                                               "NMPC prediction") if self.compiled else None
        self.reset(model.hover_state())

    @staticmethod
    def _checked_delay(delay) -> float:
        if not (isinstance(delay, (int, float, np.floating)) and np.isfinite(delay) and delay >= 0.0):
            raise ValueError(f"delay must be a finite number of seconds >= 0, got {delay!r}")
        return float(delay)

    @staticmethod
    def _checked_drag(drag) -> np.ndarray:
        try:
            quadratic, linear = (np.asarray(part, dtype=float) for part in drag)
        except (TypeError, ValueError):
            raise ValueError(f"drag must be (quadratic (3), linear (3)) coefficients, got {drag!r}") from None
        if quadratic.shape != (3,) or linear.shape != (3,) or not (np.all(np.isfinite(quadratic))
                                                                  and np.all(np.isfinite(linear))):
            raise ValueError(f"drag must be (quadratic (3), linear (3)) finite coefficients, got {drag!r}")
        if np.any(quadratic < 0) or np.any(linear < 0):
            raise ValueError(f"drag coefficients must be >= 0, got {drag!r}")
        return np.concatenate([quadratic, linear])

    def adopt_drag(self, quadratic, linear) -> None:
        """The flight's body-axis drag coefficients, used unless the controller was built with its own ``drag``."""
        if not self._drag_given:
            self.drag = self._checked_drag((quadratic, linear))

    def adopt_command_delay(self, delay: float) -> None:
        """The flight's command delay, used unless the controller was built with its own ``delay``."""
        if not self._delay_given:
            self.delay = self._checked_delay(delay)

    def set_trajectory(self, trajectory: Trajectory | None) -> None:
        self.trajectory = trajectory

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        self.disturbance_estimate = np.zeros(3)  #: estimated constant world force [N]
        self.moment_estimate = np.zeros(3)  #: estimated constant body moment [N m]
        self.disturbance_holds = 0  #: steps the estimate was held because the nozzles were being re-aimed
        if self.adaptation is not None:
            self.adaptation.reset()
        self._earlier_forces: np.ndarray | None = None  # the forces commanded the period before the last
        self._previous_step: tuple[float, np.ndarray] | None = None  # (t, z) of the last compute (z: 25)
        # the commands sent, (time it acts [s], forces (12)), oldest first; the hover input before any
        self._sent: list[tuple[float, np.ndarray]] = [(-np.inf, self._hover_forces.copy())]
        self._actuator = (float(t0), self._hover_forces.copy())  # the applied-force model: (t, forces)
        self._last: SolveResult | None = None
        self._applied_forces = self._hover_forces.copy()
        self._beta = np.zeros(4)
        self._last_good_commands = np.concatenate([np.zeros(8), np.full(4, self.params.hover_thrust)])
        self.prediction = None
        self._fallback_t: float | None = None  # time of the fallback's last use (consecutive: it stays warm)
        self._reference_cache: tuple[Trajectory | None, dict] = (None, {})  # (trajectory, key -> _StageReference)
        if self.fallback is not None:
            self.fallback.reset(x0, t0)

    # ------------------------------------------------------------------------------------------
    def _references(self, t: float, reference: Reference) -> list[_StageReference]:
        """The N + 1 stage references from ``t`` (the time the first command acts) on."""
        if self.trajectory is None:
            return [_StageReference(reference, self.settings.weights)] * (self.ocp.N + 1)
        # consecutive periods share N of their N + 1 stage times: evaluate the trajectory once per time
        keys = [round((t + k * self.dt) / self.dt * 1e6) for k in range(self.ocp.N + 1)]
        known = self._reference_cache if self._reference_cache[0] is self.trajectory else (self.trajectory, {})
        cache = {key: known[1][key] if key in known[1] else
                 _StageReference(self.trajectory.reference(t + k * self.dt), self.settings.weights)
                 for k, key in enumerate(keys)}
        self._reference_cache = (self.trajectory, cache)
        return list(cache.values())

    def _stage_blocks(self, refs: list[_StageReference | Reference],
                      q_now: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The N + 1 stage parameter blocks (rows) and which stages have a scheduled nozzle shape."""
        st, prm = self.ocp.layout.stage, self.params
        refs = [r if isinstance(r, _StageReference) else _StageReference(r, self.settings.weights) for r in refs]
        rows = np.array([r.row for r in refs])
        q_ref = rows[:, _StageReference.attitude]
        q_ref /= np.linalg.norm(q_ref, axis=1, keepdims=True)
        layout = self.ocp.model.parameters
        mass = self.model_parameters[layout.mass]
        wind = self.model_parameters[layout.wind] + self.disturbance_estimate
        force_world = mass * (rows[:, _StageReference.acceleration] + [0.0, 0.0, prm.gravity]) - wind
        if np.any(self.drag):  # and the drag the prediction adds at the reference velocity (the model's form)
            rotation = rotation_from_quat_np(q_ref)
            v_body = np.einsum("kji,kj->ki", rotation, rows[:, _StageReference.velocity])
            speed = np.sqrt(np.sum(v_body ** 2, axis=1, keepdims=True) + DRAG_SMOOTHING)  # dynamics.body_drag's form
            drag_body = -(speed * self.drag[0:3] + self.drag[3:6]) * v_body
            force_world -= np.einsum("kij,kj->ki", rotation, drag_body)
        locked = np.array([r.locked for r in refs])
        stages = np.flatnonzero(locked)
        if stages.size:
            # with the shapes locked the body must tilt to hold a horizontal force: a level attitude
            # reference would make the cost fight the physics (a standing offset and a slow pitch
            # oscillation in transition_disturbed); the reference is the tilt that carries force_world
            yaws = np.array([refs[k].yaw for k in stages])
            q_ref[stages] = balancing_attitude(force_world[stages], yaws, prm.roll_max, prm.pitch_max)
        q_ref[q_ref @ q_now < 0] *= -1  # same rotation, in the hemisphere of the measured attitude
        blocks = np.empty((len(refs), st.size))
        blocks[:, 0:st.angular_velocity.stop] = rows[:, 0:st.angular_velocity.stop]  # position .. angular velocity
        blocks[:, st.attitude] = q_ref
        force_body = np.einsum("kji,kj->ki", rotation_from_quat_np(q_ref), force_world)
        # split equally over fans of the estimated gain (the prediction scales each applied force by it)
        blocks[:, st.force] = np.tile(force_body / (4.0 * (1.0 + self._thrust_gain_error())), (1, 4))
        blocks[:, st.lock_e1.start:] = rows[:, _StageReference.schedule]  # lock rows and the force weight
        if stages.size:
            # reference thrusts: least squares fit of the hover force along the scheduled directions
            directions = np.array([refs[k].directions for k in stages])  # (stages, 4, 3)
            fit = np.array([refs[k].thrust_fit for k in stages])
            thrusts = np.einsum("kij,kj->ki", fit, force_body[stages]) / (1.0 + self._thrust_gain_error())
            thrusts = np.clip(thrusts, prm.thrust_min, prm.thrust_max)
            blocks[stages, st.force] = (thrusts[:, :, None] * directions).reshape(stages.size, -1)
        return blocks, locked

    def _thrust_gain_error(self) -> float:
        return 0.0 if self.adaptation is None else self.adaptation.gain_error

    def _prediction_parameters(self) -> np.ndarray:
        """The OCP's model parameters: the vehicle with the estimated wind force, the moment estimate, the drag,
        the estimated thrust-gain error (each fan) and CoM offset."""
        p = self.model_parameters.copy()
        p[self.ocp.model.parameters.wind] += self.disturbance_estimate
        offset = np.zeros(3) if self.adaptation is None else self.adaptation.com_offset
        return np.concatenate([p, self.moment_estimate, self.drag, np.full(4, self._thrust_gain_error()), offset])

    def _segments(self, t0: float, t1: float) -> list[tuple[float, np.ndarray]]:
        """(duration, commanded forces) pieces covering [t0, t1) from the commands sent."""
        starts = [t0] + [a for a, _ in self._sent if t0 < a < t1 - 1e-12]
        pieces = []
        for j, start in enumerate(starts):
            stop = starts[j + 1] if j + 1 < len(starts) else t1
            acting = [u for a, u in self._sent if a <= start + 1e-12][-1]
            pieces.append((stop - start, acting))
        return pieces

    def _actuator_at(self, t: float) -> np.ndarray:
        """The applied forces at ``t`` from the lag model run on the commands sent (exact for first order)."""
        t_model, applied = self._actuator
        for duration, command in self._segments(t_model, t):
            applied = command + (applied - command) * np.exp(-duration / self._tau)
        self._actuator = (t, applied)
        return applied

    def _predict(self, z: np.ndarray, t0: float, t1: float, p: np.ndarray | None = None) -> np.ndarray:
        """The OCP state (25) at ``t1`` from ``z`` at ``t0`` under the commands sent (``p``: the model parameters,
        default :meth:`_prediction_parameters`)."""
        p = self._prediction_parameters() if p is None else p
        for duration, command in self._segments(t0, t1):
            if duration > 1e-12:
                z = (self._kernels.advance(z, command, p, duration) if self._kernels is not None
                     else np.asarray(self.ocp.advance(z, np.append(command, 0.0), p, duration)).ravel())
        return z

    def _wrench(self, body: np.ndarray, forces: np.ndarray) -> np.ndarray:
        if self._kernels is not None:
            return self._kernels.wrench(body, forces)
        return np.asarray(self.ocp.model.wrench(body, forces)).ravel()

    def _update_disturbance(self, t: float, z: np.ndarray) -> None:
        """Integrate the one-step velocity and rate prediction errors into the force and moment estimates."""
        previous, self._previous_step = self._previous_step, (t, z)
        if (self.disturbance_gain == 0.0 and self.moment_gain == 0.0) or previous is None \
                or abs(t - previous[0] - self.dt) > 1e-9:
            return
        earlier, self._earlier_forces = self._earlier_forces, self._applied_forces.copy()
        if earlier is not None and _largest_turn(earlier, self._applied_forces) > SERVO_SETTLED_TURN:
            # the nozzles were re-aimed fast: the servos' slew is beyond the lag model, the error is theirs
            self.disturbance_holds += 1
            return
        parameters = self._prediction_parameters()  # the one-step prediction's, and the estimate's regressor's
        predicted = self._predict(previous[1], previous[0], t, parameters)
        layout = self.ocp.model.parameters
        mass, inertia = self.model_parameters[layout.mass], self.model_parameters[layout.inertia]
        innovation = mass * (z[STATE.velocity] - predicted[STATE.velocity]) / self.dt
        moment = inertia * (z[STATE.angular_velocity] - predicted[STATE.angular_velocity]) / self.dt
        transfer = np.zeros(6)
        if self.adaptation is not None:
            # the gain and CoM estimate first; the constant estimates integrate what it leaves unexplained and
            # give back the mean part of its step (transfer), so that only the turning part of the prediction moves
            middle = 0.5 * (previous[1] + z)  # the period's mean state: one call (0.1-0.4 ms each, loaded)
            middle[STATE.quaternion] /= np.linalg.norm(middle[STATE.quaternion])
            sensitivity = (self._kernels.sensitivity(middle, parameters) if self._kernels is not None
                           else np.asarray(self.ocp.adaptation_sensitivity(middle, parameters)))
            explained, transfer = self.adaptation.step(
                sensitivity, np.concatenate([innovation, moment]),
                np.concatenate([self.disturbance_estimate, self.moment_estimate]),
                z[ACTUATOR].reshape(N_NOZZLES, 3).sum(axis=0), self.dt, mass * self.params.gravity)
            innovation, moment = innovation - explained[0:3], moment - explained[3:6]
        # bounded: a disturbance beyond half the weight is a fault, not something to integrate
        bound = 0.5 * mass * self.params.gravity
        self.disturbance_estimate = np.clip(self.disturbance_estimate + self.disturbance_gain * innovation
                                            - transfer[0:3], -bound, bound)
        moment_bound = 0.25 * self.params.thrust_max * self.params.arm_length  # a quarter of one nozzle's
        self.moment_estimate = np.clip(self.moment_estimate + self.moment_gain * moment - transfer[3:6],
                                       -moment_bound, moment_bound)

    def _send(self, t: float, forces: np.ndarray) -> None:
        """Remember a command that acts from ``t + delay`` (and forget those that no longer act)."""
        self._sent.append((t + self.delay, forces.copy()))
        t_model = self._actuator[0] if self._previous_step is None else min(self._actuator[0], self._previous_step[0])
        while len(self._sent) > 1 and self._sent[1][0] <= t_model:
            self._sent.pop(0)

    def _instance(self, t: float, x: np.ndarray, reference: Reference) -> tuple[OcpInstance, np.ndarray]:
        ocp, lay = self.ocp, self.ocp.layout
        p = np.zeros(lay.size)
        p[0:ocp.n_model_parameters], p[lay.previous_force] = self._prediction_parameters(), self._applied_forces
        blocks, locked = self._stage_blocks(self._references(t, reference), x[STATE.quaternion])
        p[lay.stage_block(0).start:] = blocks.reshape(-1)
        lbx, ubx = self._variable_bounds
        lbx, ubx = lbx.copy(), ubx.copy()
        lbx[ocp.state_index(0)] = ubx[ocp.state_index(0)] = x
        key = tuple(locked[:ocp.N])
        if key not in self._constraint_bounds:  # few distinct lock patterns per run: cache them
            if len(self._constraint_bounds) >= 4 * ocp.N:
                self._constraint_bounds.clear()
            self._constraint_bounds[key] = ocp.constraint_bounds(locked[:ocp.N])
        lbg, ubg = self._constraint_bounds[key]
        return OcpInstance(p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg), locked[:ocp.N]

    def _guess(self, x: np.ndarray, instance: OcpInstance) -> Guess:
        ocp, N = self.ocp, self.ocp.N
        if self._last is None:
            stage_forces = [instance.p[ocp.layout.stage_block(k)][ocp.layout.stage.force] for k in range(N)]
            w = np.concatenate([np.concatenate([x[0:ocp.nx_stage[k]], f, [0.0]]) for k, f in enumerate(stage_forces)]
                               + [x[0:ocp.nx_stage[N]]])
            return Guess(w=w)
        w = self._last.w[self._w_shift]  # shift() and shift_constraints() as precomputed gathers
        w[ocp.state_index(0)] = x
        lam_g = None if self._last.lam_g is None else np.where(self._lam_shift >= 0,
                                                               self._last.lam_g[self._lam_shift], 0.0)
        return Guess(w=w, lam_g=lam_g, lam_x=None if self._last.lam_x is None else self._last.lam_x[self._w_shift])

    # ------------------------------------------------------------------------------------------
    def compute(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        x_full = np.asarray(x, dtype=float).reshape(-1)
        if x_full.size < NX_BODY or not np.all(np.isfinite(x_full[STATE.rigid_body])):
            raise ValueError(f"x must hold at least {NX_BODY} finite state entries, got {x!r}")
        body = x_full[STATE.rigid_body].copy()
        body[STATE.quaternion] /= np.linalg.norm(body[STATE.quaternion])
        z_now = np.concatenate([body, self._actuator_at(t)])
        self._update_disturbance(t, z_now)
        started = time.perf_counter()
        t_acts = t + self.delay
        x = self._predict(z_now, t, t_acts) if self.delay > 0 else z_now  # where the command will act
        x[STATE.quaternion] /= np.linalg.norm(x[STATE.quaternion])
        instance, locked = self._instance(t_acts, x, reference)
        guess = self._guess(x, instance)
        try:
            result = self.solver.solve(instance, guess)
            problem = None if result.success else result.status
        except RuntimeError as error:  # CasADi raises for solver crashes (e.g. a plugin exception)
            result, problem = None, f"exception: {error}"
        ocp = self.ocp
        if result is not None and problem is None and not np.all(np.isfinite(result.w)):
            problem = "non-finite solution"
        if problem is not None:
            return self._fall_back(t, x_full, reference, problem, result, time.perf_counter() - started)
        mixed = self.mixer.mix(result.w[ocp.input_index(0)][0:N_FORCES], previous_beta=self._beta)
        # RTI meets the nonlinear limits to first order only: saturate what goes to the actuators
        alpha = np.minimum(mixed.alpha, self.params.alpha_max)
        thrust = np.clip(mixed.thrust, self.params.thrust_min, self.params.thrust_max)
        excess = max(float(np.max(mixed.alpha - alpha)), float(np.max(np.abs(mixed.thrust - thrust))))
        commands = np.concatenate([alpha, mixed.beta, thrust])
        forces = forces_from_commands(alpha, mixed.beta, thrust).reshape(-1)
        self._beta, self._applied_forces, self._last = mixed.beta, forces, result
        self._send(t, forces)
        self._last_good_commands = commands
        inputs, states = result.w[self._plan_inputs], result.w[self._plan_states]
        self.prediction = Prediction(t=t_acts + self.dt * np.arange(ocp.N + 1), x=states[:, 0:NX_BODY],
                                     u=inputs[:, 0:N_FORCES], locked=locked, applied=states[:, ACTUATOR],
                                     slack=inputs[:, SLACK])
        wrench = self._wrench(body, forces)
        message = f"{self.solver_name}: {result.status}"
        if excess > 0.0:
            message += f"; first-stage limits exceeded by {excess:.2e} (rad or N), saturated"
        return ControlOutput(commands=commands, wrench=wrench, mode=reference.mode, status="ok", message=message,
                             solve_time=result.solve_time, iterations=result.iterations)

    def _start_fallback(self, t: float, x_full: np.ndarray) -> None:
        """A fresh takeover: reset the fallback at the current state and seed its integrators with the
        disturbance the NMPC has estimated (-d/m, the acceleration they cancel in steady state), instead of
        whatever they held at its last use, maybe seconds and metres ago."""
        self.fallback.reset(x_full, t)
        if hasattr(self.fallback, "load_integrators"):
            self.fallback.load_integrators(IntegratorState(
                translation=-self.disturbance_estimate / self.model_parameters[self.ocp.model.parameters.mass],
                rotation=np.zeros(3)))

    def _fall_back(self, t, x_full, reference, problem, result, elapsed) -> ControlOutput:
        self.failure_count += 1
        self._last = None  # the failed iterate is no warm start
        self.prediction = None
        used = type(self.fallback).__name__ if self.fallback is not None else "last good command"
        message = f"NMPC solver {self.solver_name!r} failed at t={t:.3f} s ({problem}); used {used}"
        log.warning(message)
        iterations = 0 if result is None else result.iterations
        if self.fallback is not None:
            if self._fallback_t is None or abs(t - self._fallback_t - self.dt) > 1e-9:
                self._start_fallback(t, x_full)
            self._fallback_t = t
            out = self.fallback.compute(t, x_full, reference)
            commands, wrench, allocation = np.asarray(out.commands, dtype=float), out.wrench, out.allocation
        else:
            commands, allocation = self._last_good_commands.copy(), None
            wrench = None
        if not np.all(np.isfinite(commands)):
            commands = self._last_good_commands.copy()
            message += "; the fallback's command was not finite, held the last good command"
        forces = forces_from_commands(commands[0:4], commands[4:8], commands[8:12]).reshape(-1)
        if wrench is None or not np.all(np.isfinite(wrench)):
            wrench = self._wrench(x_full[STATE.rigid_body], forces)
        self._applied_forces, self._beta = forces, commands[4:8].copy()
        self._send(t, forces)
        return ControlOutput(commands=commands, wrench=np.asarray(wrench, dtype=float), mode=reference.mode,
                             allocation=allocation, status="fallback", message=message,
                             solve_time=elapsed if result is None else result.solve_time, iterations=iterations)


def _fit(values: np.ndarray, size: int, fill: np.ndarray) -> np.ndarray:
    """``values`` cut to ``size`` or completed from ``fill`` (a stage that gains or loses actuator states)."""
    return values[0:size] if values.size >= size else np.concatenate([values, fill[0:size - values.size]])


def shift(w: np.ndarray, x0: np.ndarray | None, ocp: NmpcOcp) -> np.ndarray:
    """Stage-ordered vector moved one stage ahead (last stage repeated); x_0 replaced by ``x0``. A stage that
    gains actuator states from a body-only one takes its input's forces as applied."""
    N = ocp.N
    states = [w[ocp.state_index(k)] for k in range(N + 1)]
    inputs = [w[ocp.input_index(k)] for k in range(N)]
    parts = []
    for k in range(N):
        source = min(k + 1, N - 1)
        parts += [_fit(states[k + 1], ocp.nx_stage[k], inputs[source]), inputs[source]]
    parts.append(_fit(states[N], ocp.nx_stage[N], inputs[N - 1]))
    shifted = np.concatenate(parts)
    if x0 is not None:
        shifted[ocp.state_index(0)] = x0
    return shifted


def _path_multipliers(path: np.ndarray, rows_from: int, rows_to: int) -> np.ndarray:
    """A stage's path multipliers in another stage's row layout (per nozzle: the common rows kept, slew rows
    cut or zero), then the attitude row."""
    nozzles = path[:-1].reshape(N_NOZZLES, rows_from)
    common = min(rows_from, rows_to)
    moved = np.zeros((N_NOZZLES, rows_to))
    moved[:, :common] = nozzles[:, :common]
    return np.append(moved.reshape(-1), path[-1])


def shift_constraints(lam_g: np.ndarray | None, ocp: NmpcOcp) -> np.ndarray | None:
    """Constraint multipliers (stage blocks of gap + path rows) shifted one stage; gap multipliers of a stage
    whose state size changes are cut or completed with zeros, and its path rows mapped by name."""
    if lam_g is None:
        return None
    N = ocp.N
    blocks, start = [], 0
    for k in range(N):
        size = ocp.nx_stage[k + 1] + ocp.ng_stage[k]
        blocks.append(lam_g[start:start + size])
        start += size
    parts = []
    for k in range(N):
        source = min(k + 1, N - 1)
        block = blocks[source]
        gap, path = block[:-ocp.ng_stage[source]], block[-ocp.ng_stage[source]:]
        parts += [_fit(gap, ocp.nx_stage[k + 1], np.zeros(NX)),
                  _path_multipliers(path, ocp.rows_per_nozzle(source), ocp.rows_per_nozzle(k))]
    return np.concatenate(parts + [lam_g[start:]])
