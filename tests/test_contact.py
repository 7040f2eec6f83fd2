"""Pipe contact: a gripping Flexbee at fan idle stays perched; with straight nozzles it falls past the pipe."""

import math

import casadi as ca
import numpy as np
import pytest

from flexbee_opt import FlexbeeModel, Plant
from flexbee_opt.contact import ContactParams, Pipe, PipeContact
from flexbee_opt.grasp import Cylinder, GraspOptions, plan_grasp
from flexbee_opt.rotations import euler_from_quat, quat_from_euler

PIPE = Pipe(centre=[0.0, 0.0, 1.0], radius=0.05)
HEIGHT = 0.14  # perched body centre above the pipe axis


@pytest.fixture(scope="module")
def grip(params):
    result = plan_grasp(params, Cylinder([0.0, 0.0, -HEIGHT], PIPE.radius, [1.0, 0.0, 0.0]),
                        GraspOptions(lengths=(params.nozzle_length,), squeeze=math.radians(2)))
    assert result.feasible, result.reason
    return result.grip


@pytest.fixture(scope="module")
def model(params):
    return FlexbeeModel(params, contact=PipeContact(PIPE))


def _perch(model, alpha, beta, seconds, roll=math.radians(3)):
    params = model.params
    plant = Plant(model, abstol=1e-8, reltol=1e-8)
    x0 = model.hover_state(position=(0.0, 0.0, PIPE.centre[2] + HEIGHT))
    x0[6:10] = quat_from_euler(roll, 0.0, 0.0)  # a small upset, so holding is not just symmetry
    plant.reset(x0)
    u = np.concatenate([alpha, beta, np.full(4, params.thrust_min)])  # fans at idle
    for _ in range(int(round(seconds / 0.01))):
        plant.step(u, 0.01)
    return plant, u


def test_gripping_vehicle_stays_on_the_pipe_at_fan_idle(params, model, grip):
    plant, u = _perch(model, grip.alpha, grip.beta, 3.0)
    history = plant.history
    start = history.x[0, 0:3]
    drift = np.linalg.norm(history.x[:, 0:3] - start, axis=1)
    assert np.max(drift) < 0.01  # it sinks a few mm into the soft tips and stays
    tilt = np.degrees(np.abs(euler_from_quat(history.x[:, 6:10])[:, 0:2]))
    assert np.max(tilt[-50:]) < 3.0  # the upset has died out, not grown
    assert np.linalg.norm(history.x[-1, 3:6]) < 2e-3
    # At rest the pipe carries the weight less the idle thrust (the thrust is tilted by the bend).
    force = PipeContact(PIPE).world_force_function(model)
    carried = np.mean([float(force(x, u)[2]) for x in history.x[-50:]])
    idle_lift = params.thrust_min * np.sum(np.cos(grip.alpha))
    assert carried == pytest.approx(params.mass * params.gravity - idle_lift, rel=0.01)


def test_straight_nozzles_do_not_hold_the_vehicle(params, model):
    """The pipe passes between the straight nozzles: nothing holds the vehicle and it falls past."""
    plant, _ = _perch(model, np.zeros(4), np.zeros(4), 0.6, roll=0.0)
    x = plant.history.x
    free_fall = (4 * params.thrust_min / params.mass - params.gravity) * 0.5 * 0.6 ** 2
    assert x[-1, 2] - x[0, 2] == pytest.approx(free_fall, abs=1e-4)  # a fall at g less the idle thrust
    no_pipe, _ = _perch(FlexbeeModel(params), np.zeros(4), np.zeros(4), 0.6, roll=0.0)
    np.testing.assert_allclose(x, no_pipe.history.x, atol=1e-12)  # the pipe never pushed
    assert x[-1, 2] < PIPE.centre[2] - PIPE.radius  # below the pipe: off it


def test_opened_nozzles_release_a_perched_vehicle(params, model, grip):
    """Perched, then the nozzles open (the pre-grasp shape): the tips leave the pipe and it drops."""
    plant, _ = _perch(model, grip.alpha, grip.beta, 0.5, roll=0.0)
    open_alpha, open_beta = np.full(4, params.alpha_max), grip.beta + np.pi
    u = np.concatenate([open_alpha, open_beta, np.full(4, params.thrust_min)])
    for _ in range(50):
        x = plant.step(u, 0.01)
    assert x[2] < PIPE.centre[2] + HEIGHT - 0.3 * 9.8 * 0.5 ** 2


def test_no_contact_force_out_of_contact_and_the_default_model_unchanged(params, model):
    far = model.hover_state(position=(0.0, 0.0, 3.0))
    force = PipeContact(PIPE).world_force_function(model)
    assert np.max(np.abs(np.array(force(far, model.hover_input())))) < 1e-12
    plain = FlexbeeModel(params)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = far + rng.normal(scale=0.1, size=13)
        u = model.hover_input() + rng.normal(scale=0.1, size=12)
        p = plain.default_parameters()
        np.testing.assert_allclose(np.array(model.f(x, u, p)), np.array(plain.f(x, u, p)), atol=1e-12)


def test_contact_follows_the_rope_states_with_servo_dynamics(params, grip):
    """With servo dynamics the contact points come from the ropes: a fresh (straight-rope) state feels
    no grip even while the grip is commanded."""
    model = FlexbeeModel(params, servo_dynamics=True, contact=PipeContact(PIPE))
    x = model.hover_state(position=(0.0, 0.0, PIPE.centre[2] + HEIGHT))
    u = np.concatenate([grip.alpha, grip.beta, np.full(4, params.thrust_min)])
    force = PipeContact(PIPE).world_force_function(model)
    assert np.max(np.abs(np.array(force(x, u)))) < 1e-9
    commands_model = FlexbeeModel(params, contact=PipeContact(PIPE))
    assert float(PipeContact(PIPE).world_force_function(commands_model)(x[:13], u)[2]) > 0.0


def test_friction_opposes_sliding_along_the_pipe(params, model, grip):
    plant, u = _perch(model, grip.alpha, grip.beta, 0.3, roll=0.0)
    x = plant.x.copy()
    x[3] = 0.2  # slide along the pipe's axis
    contact = PipeContact(PIPE)
    along = float(contact.world_force_function(model)(x, u)[0])
    pressing = float(np.sum(np.array(contact.normal_force_function(model)(x, u))))
    # Sliding 100 times the regularising slip speed: Coulomb's mu N, against the motion.
    assert along < 0 and abs(along) == pytest.approx(ContactParams().friction * pressing, rel=1e-3)


def test_bad_contact_input_raises(params):
    with pytest.raises(ValueError, match="stiffness"):
        ContactParams(stiffness=-1.0)
    with pytest.raises(ValueError, match="axis"):
        Pipe(centre=[0, 0, 1], radius=0.05, axis=[0, 0, 1])
    with pytest.raises(ValueError, match="commands"):
        FlexbeeModel(params, inputs="forces", contact=PipeContact(PIPE))
    with pytest.raises(ValueError, match="arc_fractions"):
        ContactParams(arc_fractions=(1.5,))
    assert isinstance(PipeContact(PIPE).body_wrench(FlexbeeModel(params), ca.SX.sym("x", 13), ca.SX.sym("u", 12)),
                      ca.SX)
