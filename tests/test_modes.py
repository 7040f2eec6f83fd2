"""Mode state machine: the schedule as data, allowed switches, the manager's swaps and handover."""

import math

import numpy as np
import pytest

from flexbee_opt.control.base import Mode, Reference
from flexbee_opt.control.locked import LockedNozzleController
from flexbee_opt.shapes import NozzleShape, blend_shapes, grasp_shape, minimum_jerk
from flexbee_opt.control.modes import (
    ModeManager,
    ModePhase,
    ModeRequest,
    ModeSchedule,
    ModeSwitchError,
    check_switch,
)
from flexbee_opt.control.perched import IdleFans
from flexbee_opt.control.pid import CascadedPid
from flexbee_opt.dynamics import FlexbeeModel
from flexbee_opt.scenarios import load_scenario
from flexbee_opt.simulation import build_pid, simulate

ALPHA = math.radians(30)


@pytest.fixture(scope="module")
def grasp(params):
    return grasp_shape(params, ALPHA, skew=math.radians(10))


def test_schedule_of_the_transition_scenario(params, grasp):
    schedule = load_scenario("transition").schedule(params)
    assert schedule.switch_times() == (2.0, 3.0, 6.0, 7.0)
    expected = [(1.9, Mode.FULLY_ACTUATED), (2.5, Mode.TRANSITION), (4.0, Mode.LOCKED), (6.5, Mode.TRANSITION),
                (8.0, Mode.FULLY_ACTUATED)]
    for t, mode in expected:
        assert schedule.mode_at(t) is mode
    assert schedule.shape_at(1.0) is None
    # minimum jerk: half way in time is half way in tilt; the azimuths are the grasp's throughout
    middle = schedule.shape_at(2.5)
    np.testing.assert_allclose(middle.alpha, ALPHA / 2, rtol=1e-12)
    np.testing.assert_allclose(middle.beta, grasp.beta, atol=1e-12)
    np.testing.assert_allclose(schedule.shape_at(4.0).alpha, ALPHA)
    np.testing.assert_allclose(schedule.shape_at(6.999999).alpha, 0.0, atol=1e-9)


def test_minimum_jerk_blend_starts_and_ends_at_rest():
    assert minimum_jerk(0.0) == 0.0 and minimum_jerk(1.0) == 1.0 and minimum_jerk(0.5) == pytest.approx(0.5)
    h = 1e-6
    assert (minimum_jerk(h) - minimum_jerk(0)) / h == pytest.approx(0.0, abs=1e-9)
    assert (minimum_jerk(1) - minimum_jerk(1 - h)) / h == pytest.approx(0.0, abs=1e-9)


def test_blend_through_straight_holds_the_azimuth(grasp):
    straight = NozzleShape(np.zeros(4), np.zeros(4))
    np.testing.assert_allclose(blend_shapes(straight, grasp, 0.0).beta, grasp.beta)  # not atan2(0, 0) = 0


def test_switches_outside_the_state_machine_are_refused():
    with pytest.raises(ModeSwitchError, match="fully_actuated -> locked is not allowed"):
        check_switch(Mode.FULLY_ACTUATED, Mode.LOCKED)
    check_switch(Mode.TRANSITION, Mode.LOCKED)


def test_bad_requests_are_named(grasp):
    with pytest.raises(ValueError, match="needs a shape"):
        ModeSchedule.from_requests([ModeRequest(1.0, Mode.LOCKED, 1.0)])
    with pytest.raises(ValueError, match="already fully_actuated"):
        ModeSchedule.from_requests([ModeRequest(1.0, Mode.FULLY_ACTUATED, 1.0)])
    with pytest.raises(ValueError, match="before the previous transition ends"):
        ModeSchedule.from_requests([ModeRequest(1.0, Mode.LOCKED, 1.0, grasp),
                                    ModeRequest(1.5, Mode.FULLY_ACTUATED, 1.0)])


def test_manager_swaps_controllers_at_the_scheduled_times(params):
    scenario = load_scenario("transition")
    manager = build_pid(scenario, params)
    log = simulate(scenario, manager, duration=7.5, params=params, conditions="ideal")
    switches = [(e.t, e.previous, e.mode, e.controller) for e in manager.events[1:]]
    assert [(t, m) for t, _, m, _ in switches] == [(2.0, Mode.TRANSITION), (3.0, Mode.LOCKED),
                                                    (6.0, Mode.TRANSITION), (7.0, Mode.FULLY_ACTUATED)]
    assert [c for *_, c in switches] == ["locked", "locked", "locked", "pid"]
    modes = np.array(log.mode)
    assert set(modes[(log.t >= 3.0) & (log.t < 6.0)]) == {"locked"}
    # locked: the commanded shape is the grasp shape and only the thrusts move
    locked = (log.t >= 3.0) & (log.t < 6.0)
    np.testing.assert_allclose(log.commands[locked, 0:4], ALPHA)
    assert np.ptp(log.commands[locked, 4:8], axis=0).max() == 0.0
    # and the altitude is held through all of it (the paper's under-actuated flight experiment)
    assert np.abs(log.position[:, 2] - 1.0).max() < 0.01


def test_manager_walks_through_transition_when_asked_late(params, grasp):
    pid, locked = CascadedPid(params), LockedNozzleController(params, grasp)
    manager = ModeManager({Mode.FULLY_ACTUATED: pid, Mode.TRANSITION: locked, Mode.LOCKED: locked}, dt=0.02)
    x = FlexbeeModel(params).hover_state(position=(0, 0, 1))
    manager.reset(x)
    pid.translation.integral = np.array([0.1, -0.2, 0.3])
    manager.compute(0.0, x, Reference(position=np.array([0, 0, 1.0]), mode=Mode.LOCKED, nozzle_shape=grasp))
    assert [e.mode for e in manager.events] == [Mode.FULLY_ACTUATED, Mode.TRANSITION, Mode.LOCKED]
    assert manager.active is locked
    # bumpless transfer: the locked controller starts from the PID's integrator (then integrates one step)
    assert np.allclose(locked.translation.integral, [0.1, -0.2, 0.3], atol=0.02)


@pytest.fixture(scope="module")
def grip(params):
    return grasp_shape(params, math.radians(60))


def test_perched_is_entered_and_left_through_a_transition_only(grasp, grip):
    check_switch(Mode.TRANSITION, Mode.PERCHED)
    check_switch(Mode.PERCHED, Mode.TRANSITION)
    for previous, mode in ((Mode.LOCKED, Mode.PERCHED), (Mode.PERCHED, Mode.LOCKED),
                           (Mode.FULLY_ACTUATED, Mode.PERCHED), (Mode.PERCHED, Mode.FULLY_ACTUATED)):
        with pytest.raises(ModeSwitchError, match=f"{previous.value} -> {mode.value} is not allowed"):
            check_switch(previous, mode)
    with pytest.raises(ValueError, match="going to perched needs a shape"):
        ModeSchedule.from_requests([ModeRequest(1.0, Mode.PERCHED, 1.0)])
    # a perch as events: lock the open shape, grip (to perched), release (back to locked), straighten
    schedule = ModeSchedule.from_requests([ModeRequest(1.0, Mode.LOCKED, 1.0, grasp),
                                           ModeRequest(3.0, Mode.PERCHED, 0.5, grip),
                                           ModeRequest(5.0, Mode.LOCKED, 0.5, grasp),
                                           ModeRequest(7.0, Mode.FULLY_ACTUATED, 1.0)])
    assert [p.mode for p in schedule.phases] == [Mode.FULLY_ACTUATED, Mode.TRANSITION, Mode.LOCKED,
                                                 Mode.TRANSITION, Mode.PERCHED, Mode.TRANSITION, Mode.LOCKED,
                                                 Mode.TRANSITION, Mode.FULLY_ACTUATED]
    assert schedule.switch_times() == (1.0, 2.0, 3.0, 3.5, 5.0, 5.5, 7.0, 8.0)
    np.testing.assert_allclose(schedule.shape_at(4.0).alpha, grip.alpha)  # the grip held while perched
    # the release blends the grip's tilt vectors back into the open shape's, half way at half time
    middle, tilt = schedule.shape_at(5.25), lambda s: s.alpha[:, None] * np.column_stack([np.cos(s.beta), np.sin(s.beta)])
    np.testing.assert_allclose(tilt(middle), 0.5 * (tilt(grip) + tilt(grasp)), atol=1e-12)
    assert ModePhase(3.5, 5.0, Mode.PERCHED, grip, grip).shape_at(4.0) is grip


def test_idle_fans_hold_the_grip_at_idle_thrust(params, grip):
    idle = IdleFans(params, dt=0.01)
    output = idle.compute(0.0, FlexbeeModel(params).hover_state(), Reference(np.zeros(3), mode=Mode.PERCHED,
                                                                               nozzle_shape=grip))
    np.testing.assert_allclose(output.commands, np.concatenate([grip.alpha, grip.beta, np.full(4, params.thrust_min)]))
    assert output.mode is Mode.PERCHED and not np.any(output.wrench)
    with pytest.raises(ValueError, match="nozzle_shape"):
        idle.compute(0.0, FlexbeeModel(params).hover_state(), Reference(np.zeros(3), mode=Mode.PERCHED))


def test_release_takes_the_integrators_from_before_the_perch(params, grasp):
    """The idle fans keep no integrators: the manager hands the release those the grip ended with."""
    pid, locked = CascadedPid(params), LockedNozzleController(params, grasp)
    manager = ModeManager({Mode.FULLY_ACTUATED: pid, Mode.TRANSITION: locked, Mode.LOCKED: locked,
                           Mode.PERCHED: IdleFans(params, dt=0.02)}, dt=0.02)
    x = FlexbeeModel(params).hover_state(position=(0, 0, 1))
    manager.reset(x)
    manager.switch(1.0, x, Mode.TRANSITION)
    wind = np.array([0.05, -0.03, 0.2])
    locked.translation.integral = wind.copy()
    manager.switch(2.0, x, Mode.PERCHED)
    np.testing.assert_allclose(manager.integrators().translation, wind)  # kept while perched
    manager.switch(4.0, x, Mode.TRANSITION)  # the release: reset, then seeded
    np.testing.assert_allclose(locked.translation.integral, wind)
    np.testing.assert_allclose(locked.disturbance_estimate, -wind)
    assert [e.mode for e in manager.events][-3:] == [Mode.TRANSITION, Mode.PERCHED, Mode.TRANSITION]


def test_a_contact_reference_freezes_the_disturbance_observer(params, grasp):
    """Held by a pipe, an unexplained acceleration is the pipe's force, not wind: the estimate must not move."""
    model = FlexbeeModel(params)
    estimates = {}
    for contact in (False, True):
        locked = LockedNozzleController(params, grasp, dt=0.02)
        manager = ModeManager({Mode.FULLY_ACTUATED: CascadedPid(params), Mode.LOCKED: locked,
                               Mode.TRANSITION: locked}, dt=0.02)
        x = model.hover_state(position=(0, 0, 1))
        manager.reset(x)
        reference = Reference(np.array([0, 0, 1.0]), mode=Mode.LOCKED, nozzle_shape=grasp, contact=contact)
        manager.compute(0.0, x, reference)
        pushed = x.copy()
        pushed[3:6] = [0.02, 0.0, 0.01]  # the body sped up over the period with no force to explain it
        manager.compute(0.02, pushed, reference)
        estimates[contact] = locked.disturbance_estimate.copy()
    assert np.linalg.norm(estimates[False]) > 1e-3
    np.testing.assert_allclose(estimates[True], 0.0, atol=1e-12)
