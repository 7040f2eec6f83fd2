"""NMPC: equilibrium, prediction = plant, step response, scheduled nozzle directions, fallback, back-ends."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pytest

from flexbee_opt.allocation import forces_from_commands
from flexbee_opt.control.base import Mode, Reference
from flexbee_opt.shapes import NozzleShape
from flexbee_opt.control.nmpc import NmpcController, direction_basis
from flexbee_opt.control.nmpc_solvers import Guess, available_solvers, make_solver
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


def test_prediction_matches_the_plant_without_mismatch(params):
    controller = NmpcController(params, solver="gn-sqp", solver_options={"tolerance": 1e-6, "max_iterations": 60})
    x0 = controller.ocp.model.hover_state((0.15, -0.1, 0.9))
    x0[3:6] = [0.3, -0.2, 0.1]
    x0[6:10] = quat_from_euler(0.05, -0.08, 0.1)
    x0[10:13] = [0.4, -0.3, 0.2]
    controller.reset(x0)
    assert controller.compute(0.0, x0, Reference(position=HOVER_POSITION)).status == "ok"
    plan = controller.prediction
    # the same model the OCP predicts with, integrated by cvodes (variable step, tight tolerances)
    forces_plant = Plant(FlexbeeModel(params, inputs="forces", arm="exact"))
    # and the closed loop's plant: commands through the soft mixer, the exact arm
    commands_plant = Plant(FlexbeeModel(params))
    forces_plant.reset(x0)
    commands_plant.reset(x0)
    for k in range(controller.ocp.N):
        mixed = controller.mixer.mix(plan.u[k])
        x_forces = forces_plant.step(plan.u[k], controller.dt)
        x_commands = commands_plant.step(np.concatenate([mixed.alpha, mixed.beta, mixed.thrust]), controller.dt)
        # RK4 with one step per 20 ms interval: local error O(dt^5), a few 1e-7 over the horizon
        np.testing.assert_allclose(plan.x[k + 1], x_forces, atol=2e-6)
        np.testing.assert_allclose(x_commands, x_forces, atol=1e-9)
    assert np.max(np.abs(plan.x[1:, 0:3] - plan.x[:-1, 0:3])) > 1e-3  # the plan moves: not a trivial match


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
    controller = NmpcController(params, solver=solver, solver_options={"max_iterations": 30} if solver == "ipopt"
                                else None, fallback=CascadedPid(params))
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
    """One problem with active tilt cones, solved to convergence by every back-end."""
    controller = NmpcController(params, solver="gn-sqp", solver_options={"tolerance": 1e-6, "max_iterations": 60})
    x0 = controller.ocp.model.hover_state(HOVER_POSITION)
    controller.reset(x0)
    instance, _ = controller._instance(0.0, x0, Reference(position=HOVER_POSITION + [1.0, -0.5, 0.3]))
    guess = controller._guess(x0, instance)
    reference = controller.solver.solve(instance, guess)
    assert reference.success
    first = reference.w[controller.ocp.input_index(0)].reshape(4, 3)
    tilt = np.arctan2(np.linalg.norm(first[:, :2], axis=1), first[:, 2])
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
        np.testing.assert_allclose(result.w[controller.ocp.input_index(0)], first.reshape(-1), atol=2e-4,
                                   err_msg=name)


def test_compiled_functions_match_and_are_cached(params, tmp_path):
    ocp = NmpcOcp(params)
    controller = NmpcController(params, solver="rti")
    x0 = ocp.model.hover_state(HOVER_POSITION)
    instance, _ = controller._instance(0.0, x0, Reference(position=HOVER_POSITION + [0.3, 0.1, -0.1]))
    guess = controller._guess(x0, instance)
    compiled = make_solver("rti", ocp, compiled=True, cache_dir=tmp_path)
    libraries = list(tmp_path.glob("*.so"))
    assert len(libraries) == 1
    again = make_solver("rti", ocp, compiled=True, cache_dir=tmp_path)  # loads, does not rebuild
    assert list(tmp_path.glob("*.so")) == libraries
    plain = controller.solver.solve(instance, guess).w
    np.testing.assert_allclose(compiled.solve(instance, guess).w, plain, atol=1e-9)
    np.testing.assert_allclose(again.solve(instance, guess).w, plain, atol=1e-9)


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
