"""NMPC: equilibrium, prediction = plant, step response, scheduled nozzle directions, fallback, back-ends."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pytest

from flexbee_opt.allocation import forces_from_commands
from flexbee_opt.control.base import Mode, Reference
from flexbee_opt.shapes import NozzleShape
from flexbee_opt.control.nmpc import NmpcController, direction_basis, shift, shift_constraints
from flexbee_opt.control.nmpc_solvers import Guess, SolveResult, available_solvers, make_solver
from flexbee_opt.control.ocp import NmpcOcp, NmpcSettings, NmpcWeights
from flexbee_opt.control.pid import CascadedPid
from flexbee_opt.dynamics import FlexbeeModel
from flexbee_opt.plant import Plant
from flexbee_opt.rotations import euler_from_quat, quat_from_euler

HOVER_POSITION = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class GraspTransition:
    """Hover, then bend all nozzles to alpha (exits inward, alternate skew) over ``duration``, then hold."""

    start: float
    duration: float
    alpha: float
    skew: float

    def shape(self, t: float) -> NozzleShape | None:
        if t < self.start:
            return None
        progress = min((t - self.start) / self.duration, 1.0)
        azimuths = np.radians([45.0, 135.0, 225.0, 315.0])
        return NozzleShape(alpha=np.full(4, self.alpha * progress),
                           beta=azimuths + self.skew * np.array([1.0, -1.0, 1.0, -1.0]))

    def reference(self, t: float) -> Reference:
        shape = self.shape(t)
        if shape is None:
            return Reference(position=HOVER_POSITION)
        mode = Mode.LOCKED if t >= self.start + self.duration else Mode.TRANSITION
        return Reference(position=HOVER_POSITION, mode=mode, nozzle_shape=shape)


def run_closed_loop(controller, plant, reference_at, steps):
    outputs = []
    for k in range(steps):
        t = k * controller.dt
        out = controller.compute(t, plant.x, reference_at(t))
        outputs.append(out)
        plant.step(out.commands, controller.dt)
    return outputs


@pytest.fixture(scope="module")
def rti(params):
    return NmpcController(params, solver="rti")


def test_hover_is_an_equilibrium(rti, params):
    x0 = rti.ocp.model.hover_state(HOVER_POSITION)
    rti.reset(x0)
    out = rti.compute(0.0, x0, Reference(position=HOVER_POSITION))
    assert out.status == "ok"
    np.testing.assert_allclose(out.commands[0:4], 0.0, atol=1e-6)  # straight nozzles
    np.testing.assert_allclose(out.commands[8:12], params.mass * params.gravity / 4, atol=1e-6)
    np.testing.assert_allclose(out.wrench, [0, 0, params.mass * params.gravity, 0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(rti.prediction.x, np.tile(x0, (rti.ocp.N + 1, 1)), atol=1e-6)


def _ocp_state(controller, body):
    """The OCP's state: the rigid body and the applied forces, here at rest at their hover values."""
    return np.concatenate([body, controller.ocp.model.hover_input()])


def test_prediction_is_the_shared_model_behind_the_actuator_lag(params):
    # actuator states over the whole horizon here (by default only the first stages carry them)
    controller = NmpcController(params, solver="gn-sqp", solver_options={"tolerance": 1e-6, "max_iterations": 60},
                                settings=NmpcSettings(actuator_stages=None), compiled=False)
    x0 = controller.ocp.model.hover_state((0.15, -0.1, 0.9))
    x0[3:6] = [0.3, -0.2, 0.1]
    x0[6:10] = quat_from_euler(0.05, -0.08, 0.1)
    x0[10:13] = [0.4, -0.3, 0.2]
    controller.reset(x0)
    assert controller.compute(0.0, x0, Reference(position=HOVER_POSITION)).status == "ok"
    plan, ocp = controller.prediction, controller.ocp
    # the OCP's rate (the forces-input model driven by the applied forces, which lag the command),
    # integrated by cvodes at tight tolerances, against the plan's RK4 (one step per 20 ms interval)
    import casadi as ca

    z, u = ca.MX.sym("z", ocp.rate.size1_in(0)), ca.MX.sym("u", ocp.rate.size1_in(1))
    p = ca.DM(controller._prediction_parameters())
    exact = ca.integrator("exact", "cvodes", {"x": z, "p": u, "ode": ocp.rate(z, u, p)}, 0.0, controller.dt,
                          {"abstol": 1e-12, "reltol": 1e-12})
    z_k = np.concatenate([x0, controller.ocp.model.hover_input()])
    tau = ocp.actuator_time_constant
    for k in range(ocp.N):
        command = plan.u[k]
        z_next = np.asarray(exact(x0=z_k, p=np.append(command, 0.0))["xf"]).ravel()
        # one RK4 step on the lag (dt / tau = 2/3) is off by about 1e-3 of the command's lead per step;
        # through the moment arm that is 1-2e-3 rad/s of rate and ~1e-4 m/s of velocity, a few um of position
        gap = np.max(np.abs(command - z_k[13:25]))
        for block, atol in ((slice(0, 3), 1e-5), (slice(3, 6), 1e-4 * gap), (slice(6, 10), 2e-5 * gap),
                            (slice(10, 13), 2e-3 * gap)):
            np.testing.assert_allclose(plan.x[k + 1][block], z_next[block], atol=atol + 1e-9)
        # the applied forces follow the first-order lag exactly (cvodes = closed form)
        np.testing.assert_allclose(z_next[13:25], command + (z_k[13:25] - command) * np.exp(-controller.dt / tau),
                                   atol=1e-9)
        np.testing.assert_allclose(plan.applied[k + 1], z_next[13:25], atol=2e-3 * gap + 1e-9)
        z_k = np.concatenate([plan.x[k + 1], plan.applied[k + 1]])
    # the body part is the shared forces-input model: with the applied forces held, cvodes of it agrees
    forces_plant = Plant(FlexbeeModel(params, inputs="forces", arm="exact"))
    forces_plant.reset(x0)
    held = np.concatenate([x0, plan.applied[0]])
    z_held = np.asarray(exact(x0=held, p=np.append(plan.applied[0], 0.0))["xf"]).ravel()
    np.testing.assert_allclose(forces_plant.step(plan.applied[0], controller.dt), z_held[0:13], atol=1e-9)
    assert np.max(np.abs(plan.x[1:, 0:3] - plan.x[:-1, 0:3])) > 1e-3  # the plan moves: not a trivial match
    # along each rope, the commanded horizontal force never leads the applied one by more than the servos'
    # linear range (lead_max times the vertical force); the plan uses that range (the rows are active)
    from flexbee_opt.control.ocp import ROPE_AZIMUTHS

    worst = 0.0
    for k in range(ocp.N):
        commanded, applied = plan.u[k].reshape(4, 3), plan.applied[k].reshape(4, 3)
        for i in range(4):
            angles = params.mount_offsets[i] + ROPE_AZIMUTHS
            along = np.stack([np.cos(angles), np.sin(angles)], axis=1) @ (commanded[i, 0:2] - applied[i, 0:2])
            worst = max(worst, float(np.max(np.abs(along)) / (ocp.lead_max * commanded[i, 2])))
    assert 0.5 < worst <= 1.0 + 1e-6


def test_small_step_settles_within_limits(rti, params):
    plant = Plant(FlexbeeModel(params))
    x0 = plant.model.hover_state(HOVER_POSITION)
    plant.reset(x0)
    rti.reset(x0)
    target = HOVER_POSITION + [0.2, 0.0, 0.0]
    outputs = run_closed_loop(rti, plant, lambda t: Reference(position=target), steps=100)
    history = plant.history
    assert all(out.status == "ok" for out in outputs)
    np.testing.assert_allclose(history.x[-1, 0:3], target, atol=3e-3)
    np.testing.assert_allclose(history.x[-1, 3:6], 0.0, atol=1e-2)
    assert np.max(history.x[:, 0]) < target[0] + 0.01  # no significant overshoot
    tilt = np.degrees(np.abs(euler_from_quat(history.x[:, 6:10])[:, :2]))
    assert tilt.max() < 2.0  # full actuation: the vehicle translates without tilting
    commands = np.array([out.commands for out in outputs])
    # what the plan asked for before saturation: within the limits up to RTI's first-order error
    assert max(float(out.message.split("exceeded by ")[1].split()[0]) if "exceeded" in out.message else 0.0
               for out in outputs) < np.radians(2.0)
    assert np.all(commands[:, 0:4] <= params.alpha_max + 1e-6)
    assert np.all((commands[:, 8:12] >= params.thrust_min - 1e-6) & (commands[:, 8:12] <= params.thrust_max + 1e-6))


def test_transition_forces_follow_the_schedule_and_altitude_holds(params):
    transition = GraspTransition(start=0.1, duration=0.5, alpha=np.radians(30.0), skew=np.radians(10.0))
    controller = NmpcController(params, trajectory=transition, solver="rti")
    plant = Plant(FlexbeeModel(params))
    x0 = plant.model.hover_state(HOVER_POSITION)
    plant.reset(x0)
    controller.reset(x0)
    locked_stages_seen = 0
    for k in range(45):
        t = k * controller.dt
        out = controller.compute(t, plant.x, transition.reference(t))
        assert out.status == "ok"
        plan = controller.prediction
        for stage in np.flatnonzero(plan.locked):
            shape = transition.shape(plan.t[stage])
            directions, _, _ = direction_basis(shape.alpha, shape.beta)
            forces = plan.u[stage].reshape(4, 3)
            along = np.sum(forces * directions, axis=1)
            np.testing.assert_allclose(forces, along[:, None] * directions, atol=1e-6)
            assert np.all(along >= params.thrust_min - 1e-6)
            locked_stages_seen += 1
        if transition.shape(t) is not None:  # the command itself has the scheduled shape
            shape = transition.shape(t)
            np.testing.assert_allclose(out.commands[0:4], shape.alpha, atol=1e-5)
            if shape.alpha[0] > 1e-3:
                np.testing.assert_allclose(np.cos(out.commands[4:8] - shape.beta), 1.0, atol=1e-8)
        plant.step(out.commands, controller.dt)
    assert locked_stages_seen > 200
    x = plant.history.x
    assert np.max(np.abs(x[:, 2] - HOVER_POSITION[2])) < 0.01  # the target: altitude within 1 cm
    assert np.degrees(np.max(np.abs(euler_from_quat(x[:, 6:10])))) < 0.5
    # locked at 30 deg: each fan carries m g / (4 cos 30 deg)
    np.testing.assert_allclose(out.commands[8:12], params.mass * params.gravity / (4 * np.cos(np.radians(30))),
                               rtol=2e-2)


@pytest.mark.parametrize("solver", ["rti", "ipopt"])
def test_solver_failure_falls_back_to_the_pid_and_is_logged(params, solver, caplog):
    # iteration caps neither back-end can meet from this state (the soft attitude limit keeps it feasible)
    controller = NmpcController(params, solver=solver, solver_options={"max_iterations": 30} if solver == "ipopt"
                                else {"qp_max_iterations": 1}, fallback=CascadedPid(params))
    # rolled 60 deg and spinning at 20 rad/s: the 30 deg attitude limit cannot hold one stage later
    x = controller.ocp.model.hover_state(HOVER_POSITION)
    x[6:10] = quat_from_euler(np.radians(60.0), 0.0, 0.0)
    x[10] = 20.0
    controller.reset(x)
    reference = Reference(position=HOVER_POSITION)
    with caplog.at_level(logging.WARNING, logger="flexbee_opt.control.nmpc"):
        out = controller.compute(0.0, x, reference)
    pid = CascadedPid(params)
    pid.reset(x)
    expected = pid.compute(0.0, x, reference)
    assert out.status == "fallback"
    assert solver in out.message and "CascadedPid" in out.message
    np.testing.assert_allclose(out.commands, expected.commands)
    assert np.all(np.isfinite(out.commands))
    assert controller.failure_count == 1
    assert any("failed" in record.getMessage() for record in caplog.records)


def test_back_ends_agree_on_the_first_control(params):
    """One problem with active tilt cones, solved to convergence by every back-end (actuator states on every
    stage: with the default 6, gn-sqp needs more than 60 iterations from this cold start). The lead bound is the
    servo loop's 0.02 s one: with the default (the lag model's 0.03 s) fatrop does not converge from this cold
    start (301 iterations, mu_init 1e-2..1; gn-sqp converges in 23; docs/nmpc.md)."""
    lead = params.servo_time_constant * params.servo_rope_rate_max / params.rope_radius
    controller = NmpcController(params, solver="gn-sqp", solver_options={"tolerance": 1e-6, "max_iterations": 60},
                                settings=NmpcSettings(actuator_stages=None, lead_max=lead), compiled=False)
    x0 = _ocp_state(controller, controller.ocp.model.hover_state(HOVER_POSITION))
    controller.reset(x0[0:13])
    instance, _ = controller._instance(0.0, x0, Reference(position=HOVER_POSITION + [1.0, -0.5, 0.3]))
    guess = controller._guess(x0, instance)
    reference = controller.solver.solve(instance, guess)
    assert reference.success
    first = reference.w[controller.ocp.input_index(0)][0:12].reshape(4, 3)
    plan = np.array([reference.w[controller.ocp.input_index(k)][0:12] for k in range(controller.ocp.N)])
    forces = plan.reshape(-1, 4, 3)
    tilt = np.arctan2(np.linalg.norm(forces[..., :2], axis=2), forces[..., 2])
    assert np.max(tilt) > params.alpha_max - 1e-4  # the cone is active: a real test of the constraints
    assert set(available_solvers()) >= {"rti", "gn-sqp", "ipopt", "fatrop"}
    for name in available_solvers():
        if name == "gn-sqp":
            continue
        options = {"tolerance": 1e-5 if name == "fatrop" else 1e-8, "mu_init": 0.1, "max_iterations": 300} \
            if name in ("ipopt", "fatrop") else None
        solver = make_solver(name, controller.ocp, options)
        if name == "rti":
            # one full Gauss-Newton step from far away overshoots (no globalisation in RTI), but the
            # optimum is its fixed point: a step from there stays there
            result = solver.solve(instance, Guess(w=reference.w, lam_g=reference.lam_g))
        else:
            result = solver.solve(instance, guess)
        assert result.success, name
        # agreement to the solvers' own tolerances (fatrop 1e-5, gn-sqp 1e-6): 1e-4 of the force, 0.2 mN floor
        np.testing.assert_allclose(result.w[controller.ocp.input_index(0)][0:12], first.reshape(-1), rtol=1e-4,
                                   atol=2e-4, err_msg=name)
        others = np.array([result.w[controller.ocp.input_index(k)][0:12] for k in range(controller.ocp.N)])
        np.testing.assert_allclose(others, plan, atol=2e-3, err_msg=name)


def test_compiled_functions_match_and_are_cached(params, tmp_path):
    """The compiled QP data gives the uncompiled step (same conic); the library is built once and then loaded.
    (The compiled default, HPIPM called directly, is checked against the conic in tests/test_nmpc_hpipm.py.)"""
    ocp = NmpcOcp(params)
    controller = NmpcController(params, solver="rti")
    x0 = _ocp_state(controller, ocp.model.hover_state(HOVER_POSITION))
    instance, _ = controller._instance(0.0, x0, Reference(position=HOVER_POSITION + [0.3, 0.1, -0.1]))
    guess = controller._guess(x0, instance)
    conic = {"direct_hpipm": False}
    compiled = make_solver("rti", ocp, conic, compiled=True, cache_dir=tmp_path)
    libraries = list(tmp_path.glob("*.so"))
    assert len(libraries) == 1
    again = make_solver("rti", ocp, conic, compiled=True, cache_dir=tmp_path)  # loads, does not rebuild
    assert list(tmp_path.glob("*.so")) == libraries
    plain = make_solver("rti", ocp, conic).solve(instance, guess).w
    np.testing.assert_allclose(compiled.solve(instance, guess).w, plain, atol=1e-9)
    np.testing.assert_allclose(again.solve(instance, guess).w, plain, atol=1e-9)


def test_stages_beyond_the_actuator_stages_take_the_command_as_applied(params):
    """With K actuator stages the plan's applied forces lag the command up to stage K and equal it after; the
    warm start carries the plan across the change of state size (a closed loop of steps stays on the plan)."""
    controller = NmpcController(params, settings=NmpcSettings(actuator_stages=4), compiled=False)
    plant = Plant(FlexbeeModel(params))
    x0 = plant.model.hover_state(HOVER_POSITION)
    plant.reset(x0)
    controller.reset(x0)
    outputs = run_closed_loop(controller, plant, lambda t: Reference(position=HOVER_POSITION + [0.2, 0.0, 0.0]), 30)
    assert all(out.status == "ok" for out in outputs)
    plan = controller.prediction
    assert controller.ocp.structure.nx == [25] * 4 + [13] * (controller.ocp.N - 3)
    np.testing.assert_allclose(plan.applied[4:-1], plan.u[4:], atol=1e-12)
    assert np.max(np.abs(plan.applied[1:4] - plan.u[1:4])) > 1e-4  # the lag is there before stage K
    assert np.linalg.norm(plant.x[0:3] - HOVER_POSITION - [0.2, 0.0, 0.0]) < 0.1  # on its way to the target


def test_bad_names_and_options_are_reported(params):
    with pytest.raises(ValueError, match="available: .*ipopt.*rti"):
        NmpcController(params, solver="acados")
    with pytest.raises(ValueError, match="max_iter.*allowed"):
        NmpcController(params, solver="rti", solver_options={"max_iter": 3})
    with pytest.raises(ValueError, match="max_iterations"):
        NmpcController(params, solver="rti", solver_options={"max_iterations": 0})
    with pytest.raises(ValueError, match="horizon"):
        NmpcSettings(horizon=0)
    with pytest.raises(ValueError, match="arm"):
        NmpcSettings(arm="linear")
    with pytest.raises(ValueError, match="NmpcWeights.position"):
        NmpcWeights(position=-1.0)
    with pytest.raises(ValueError, match="model_parameters"):
        NmpcController(params, model_parameters=[1.2, 0.0, 0.01, 0.01, 0, 0, 0])
    controller = NmpcController(params, solver="rti")
    with pytest.raises(ValueError, match="x must hold"):
        controller.compute(0.0, np.full(13, np.nan), Reference(position=HOVER_POSITION))


def test_scheduled_direction_basis_is_orthonormal():
    alpha, beta = np.array([0.0, 0.3, 0.6, 0.785]), np.array([0.0, 2.0, -1.0, 3.1])
    u, e1, e2 = direction_basis(alpha, beta)
    np.testing.assert_allclose(u, forces_from_commands(alpha, beta, np.ones(4)))
    for a, b in [(u, e1), (u, e2), (e1, e2)]:
        np.testing.assert_allclose(np.sum(a * b, axis=1), 0.0, atol=1e-15)
    for v in (u, e1, e2):
        np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0)


def test_disturbance_estimate_removes_the_offset_of_wind_and_mass_mismatch(params):
    """Plant 10 % heavier than the model and pushed by a constant wind: the estimate converges to
    wind - delta_m g e_z (what makes the model's force balance hold) and the vehicle holds position."""
    model = FlexbeeModel(params)
    wind = np.array([0.3, -0.2, 0.1])
    plant = Plant(model, model.default_parameters(mass=1.1 * params.mass, wind=wind))
    controller = NmpcController(params, solver="rti")
    x0 = model.hover_state(HOVER_POSITION)
    plant.reset(x0)
    controller.reset(x0)
    run_closed_loop(controller, plant, lambda t: Reference(position=HOVER_POSITION), steps=200)
    expected = wind - [0.0, 0.0, 0.1 * params.mass * params.gravity]
    np.testing.assert_allclose(controller.disturbance_estimate, expected, atol=5e-3)
    np.testing.assert_allclose(plant.x[0:3], HOVER_POSITION, atol=2e-3)
    without = NmpcController(params, solver="rti", disturbance_gain=0.0)
    plant.reset(x0)
    without.reset(x0)
    run_closed_loop(without, plant, lambda t: Reference(position=HOVER_POSITION), steps=200)
    assert np.linalg.norm(plant.x[0:3] - HOVER_POSITION) > 5e-3  # the offset the estimate removes


def test_the_warm_start_gathers_equal_the_reference_shift(params):
    """The precomputed index gathers of the warm start give shift() / shift_constraints() exactly, across the
    change of state size and of path rows at the last actuator stage."""
    controller = NmpcController(params, compiled=False)
    ocp, rng = controller.ocp, np.random.default_rng(0)
    w, lam_g, lam_x = rng.normal(size=ocp.n_w), rng.normal(size=ocp.n_g), rng.normal(size=ocp.n_w)
    controller._last = SolveResult(w=w, lam_g=lam_g, lam_x=lam_x, success=True, status="", iterations=1,
                                   solve_time=0.0)
    x0 = rng.normal(size=ocp.nx_stage[0])
    guess = controller._guess(x0, None)
    np.testing.assert_array_equal(guess.w, shift(w, x0, ocp))
    np.testing.assert_array_equal(guess.lam_g, shift_constraints(lam_g, ocp))
    np.testing.assert_array_equal(guess.lam_x, shift(lam_x, None, ocp))
    assert ocp.ng_stage[ocp.actuator_stages - 1] == 41 and ocp.ng_stage[ocp.actuator_stages] == 17


def test_compiled_prediction_kernels_are_the_casadi_functions(rti, params):
    """The compiled controller's native prediction (advance through a delay, away from hover, drag and a moment
    disturbance on), wrench and the thrust-gain / CoM estimate's regressor give what the OCP's CasADi Functions
    give, to round-off."""
    kernels = rti._kernels
    if kernels is None:
        pytest.skip("no C compiler: the controller runs the CasADi Functions themselves")
    rng = np.random.default_rng(1)
    ocp = rti.ocp
    lay, p = ocp.layout, np.zeros(ocp.n_model_parameters)
    p[lay.model], p[lay.moment], p[lay.drag] = ocp.model.default_parameters(), [0.02, -0.01, 0.005], [
        0.1, 0.1, 0.2, 0.05, 0.05, 0.1]
    p[lay.drag.stop:] = 0.01 * rng.normal(size=ocp.n_model_parameters - lay.drag.stop)  # any further model terms
    for _ in range(3):
        z = np.concatenate([ocp.model.hover_state(HOVER_POSITION), ocp.model.hover_input()]) + 0.1 * rng.normal(size=25)
        command, duration = ocp.model.hover_input() + rng.normal(size=12), float(rng.uniform(0.001, 0.02))
        expected = np.asarray(ocp.advance(z, np.append(command, 0.0), p, duration)).ravel()
        np.testing.assert_allclose(kernels.advance(z, command, p, duration), expected, rtol=0, atol=1e-12)
        assert np.max(np.abs(expected - z)) > 1e-4  # it did move
        expected = np.asarray(ocp.model.wrench(z[0:13], command)).ravel()
        np.testing.assert_allclose(kernels.wrench(z[0:13], command), expected, rtol=0, atol=1e-12)
        expected = np.asarray(ocp.adaptation_sensitivity(z, p))
        assert expected.shape == (6, 4) and np.abs(expected).max() > 1e-3  # a real regressor, not zeros
        np.testing.assert_allclose(kernels.sensitivity(z, p), expected, rtol=0, atol=1e-12)
