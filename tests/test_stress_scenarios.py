"""The stress scenarios of problems/ (issue 12, item 8): each loads, and a short flight does what it claims.

Flights run under ``ideal`` (deterministic, the effect alone) unless the claim is about the conditions.
"""

import csv
import json
import math

import numpy as np
import pytest

from flexbee_opt.allocation import make_allocator
from flexbee_opt.analysis.attainable import AttainabilityProblem, AttainabilitySolver, hover_wrench
from flexbee_opt.cli import main
from flexbee_opt.conditions.latency import FanFault
from flexbee_opt.control.fault_aware import DegradedQPAllocator, fault_informed_pid, scheduled_fan_faults
from flexbee_opt.effectiveness import effectiveness_matrix_paper
from flexbee_opt.rotations import quat_error_angle
from flexbee_opt.scenarios import LinePath, StepsPath, available_scenarios, load_scenario
from flexbee_opt.simulation import PlantFailure, read_csv, simulate

STRESS = ("transition_aggressive", "circle_limit", "gust_locked", "saturation_steps", "fan_degraded")


def test_every_stress_scenario_is_there_and_loads():
    assert set(STRESS) <= set(available_scenarios())
    for name in STRESS:
        assert load_scenario(name).name == name


def test_line_path_velocity_is_the_derivative_of_its_position():
    path = load_scenario("transition_aggressive").path
    assert isinstance(path, LinePath)
    h = 1e-6
    for t in (0.3, 1.0, 1.49, 2.0, 6.0):
        numeric = (path.point(t + h).position - path.point(t - h).position) / (2 * h)
        assert np.allclose(numeric, path.point(t).velocity, atol=1e-6)
        numeric_acc = (path.point(t + h).velocity - path.point(t - h).velocity) / (2 * h)
        assert np.allclose(numeric_acc, path.point(t).acceleration, atol=1e-5)
    assert np.allclose(path.point(3.0).velocity, [1.0, 0.0, 0.0])  # cruise at 1 m/s along x
    assert np.allclose(path.point(0.0).position, path.start) and np.allclose(path.point(0.0).velocity, 0.0)


def test_steps_path_jumps_and_bad_steps_are_named(tmp_path):
    path = load_scenario("saturation_steps").path
    assert isinstance(path, StepsPath)
    assert np.allclose(path.point(0.99).position, [0, 0, 1]) and np.allclose(path.point(1.0).position, [1, 0, 2])
    bad = tmp_path / "steps.toml"
    bad.write_text('name = "s"\nduration = 1.0\n[path]\nkind = "steps"\npositions = [[0, 0, 1], [1, 0, 1]]\n'
                   'times = [0.0]\n')
    with pytest.raises(ValueError, match=r"\[path\] times must be a list of 2"):
        load_scenario(bad)
    bad.write_text('name = "s"\nduration = 1.0\n[path]\nkind = "steps"\npositions = [[0, 0, 1], [1, 0, 1]]\n'
                   'times = [0.0, 0.0]\n')
    with pytest.raises(ValueError, match="must start at 0 and increase"):
        load_scenario(bad)


@pytest.fixture(scope="module")
def attainable(params):
    return AttainabilitySolver(AttainabilityProblem.from_params(params))


def lateral_extent(attainable, params, azimuth: float) -> float:
    """Largest horizontal force [N] along ``azimuth`` (body) at level hover with zero moment (inner set)."""
    return attainable.ray_extent(hover_wrench(params), [math.cos(azimuth), math.sin(azimuth), 0, 0, 0, 0]).inner


def test_circle_limit_speed_comes_from_the_attainable_set(attainable, params):
    scenario = load_scenario("circle_limit")
    extents = [lateral_extent(attainable, params, a) for a in np.radians(np.arange(0.0, 91.0, 7.5))]
    largest = max(extents)
    # the largest is along a body axis: all four nozzles at the cone, m g tan(alpha_max)
    assert largest == pytest.approx(params.mass * params.gravity * math.tan(params.alpha_max), rel=1e-6)
    speed = math.sqrt(0.8 * largest * scenario.path.radius / params.mass)
    assert scenario.path.speed == pytest.approx(speed, abs=0.005)  # the file's 2.80 m/s, rounded
    centripetal = params.mass * scenario.path.speed ** 2 / scenario.path.radius
    assert 0.8 * largest - 0.01 <= centripetal <= min(extents)  # >= 80 % everywhere, attainable everywhere


def test_circle_limit_asks_at_least_80_percent_of_the_lateral_force(attainable, params):
    log = simulate("circle_limit", "pid", allocator="qp", conditions="ideal", duration=3.5)
    rows = np.flatnonzero(log.t >= 2.5)[::8]  # after the speed ramp
    ratios = []
    for k in rows:
        force = log.wrench[k, 0:2]
        ratios.append(np.hypot(*force) / lateral_extent(attainable, params, math.atan2(force[1], force[0])))
    assert min(ratios) >= 0.8 and max(ratios) < 1.0
    error = np.linalg.norm(log.position - log.position_ref, axis=1)
    assert error.max() < 0.05  # qp meets the demand: the circle is flown within 5 cm
    # the paper's pinv breaks the cone beyond 0.43 m g, so the PID cuts its demand and the vehicle leaves the circle
    cut = simulate("circle_limit", "pid", allocator="pinv", conditions="ideal", duration=3.5)
    assert np.linalg.norm(cut.position - cut.position_ref, axis=1).max() > 0.5


@pytest.fixture(scope="module")
def steps_flights():
    flights = {}
    for allocator in ("pinv", "pinv-clip", "qp", "exact"):
        try:
            flights[allocator] = simulate("saturation_steps", "pid", allocator=allocator, conditions="ideal")
        except PlantFailure as failure:
            flights[allocator] = failure.log
    return flights


def test_saturation_steps_make_pinv_break_limits_that_qp_and_exact_keep(steps_flights):
    # The mixer is the hardware boundary (docs/reliability.md): no allocator's commands leave the limits, so
    # the plant never clips them. What differs is what each allocator asked for: the wrench demands of the
    # flight, allocated again, make pinv's forces A+ w break a limit on many steps and the others' on none.
    for allocator, log in steps_flights.items():
        assert not log.saturated.any(), allocator
    violations = {name: np.array([a.allocate(w).limit_violation for w in steps_flights[name].wrench])
                  for name, a in ((n, make_allocator(n)) for n in steps_flights)}
    assert (violations["pinv"] > 1e-6).sum() > 20
    for allocator in ("pinv-clip", "qp", "exact"):
        assert violations[allocator].max() <= 1e-6, allocator
    # qp and exact put the shortfall on the position and keep the moments: back level at each hold's end
    for allocator in ("qp", "exact"):
        log = steps_flights[allocator]
        final = np.linalg.norm(log.position[-1] - log.position_ref[-1])
        assert final < 0.05, allocator


def test_pinv_clip_keeps_the_limits_but_loses_the_attitude(steps_flights):
    """Clipping each nozzle after the pseudo-inverse leaves the error on whatever axis it lands on."""
    def worst_attitude(log):
        return math.degrees(max(quat_error_angle(q, r) for q, r in zip(log.quaternion, log.attitude_ref)))
    assert worst_attitude(steps_flights["pinv-clip"]) > 2 * worst_attitude(steps_flights["qp"])


def test_gust_locked_is_pushed_downwind_and_recovers():
    log = simulate("gust_locked", "pid", conditions="ideal")
    wind = log.conditions_log.wind
    assert wind[:, 1].max() == pytest.approx(3.0, abs=1e-9) and np.allclose(wind[:, [0, 2]], 0.0)
    assert all(m == "locked" for m, t in zip(log.mode, log.t) if t >= 1.5)
    error = log.position - log.position_ref
    during = (log.t > 4.0) & (log.t < 7.0)
    first = np.flatnonzero(during & (np.abs(error[:, 1]) > 0.01))[0]
    assert error[first, 1] > 0 and log.t[first] < 5.0  # the gust blows towards +y and first pushes the vehicle so
    assert np.abs(error[during, 1]).max() < 0.2  # and the locked controller holds it within decimetres
    assert np.linalg.norm(error[-1]) < 0.01  # back over the point by the end


def test_transition_aggressive_bends_and_straightens_at_cruise_speed():
    log = simulate("transition_aggressive", "pid", conditions="ideal")
    locked = np.array([m == "locked" for m in log.mode])
    assert locked[(log.t >= 2.85) & (log.t < 5.0)].all() and not locked[log.t >= 5.35].any()
    assert np.allclose(log.state[locked, 3], 1.0, atol=0.05)  # the locked vehicle keeps flying at 1 m/s
    error = np.linalg.norm(log.position - log.position_ref, axis=1)
    assert error.max() < 0.05


def test_told_allocator_keeps_the_degraded_nozzle_in_its_lowered_band(params):
    gains = np.array([0.6, 1.0, 1.0, 1.0])
    A = effectiveness_matrix_paper(params)
    demand = np.array([0.0, 0.0, 28.0, 0.0, 0.0, 0.0])  # 7 N a nozzle: beyond the degraded fan's 4.8 N
    told = DegradedQPAllocator(params, gains=gains).allocate(demand)
    delivered = told.forces * gains[:, None]
    assert np.linalg.norm(delivered[0]) <= 0.6 * params.thrust_max + 1e-9
    assert np.allclose(A @ delivered.reshape(12), told.wrench_achieved)
    assert np.abs(told.wrench_achieved[3:6]).max() < 1e-3  # the moments are kept (to the weights' 1e-4 N m)
    untold = make_allocator("qp", params).allocate(demand)
    untold_delivered = A @ (untold.forces * gains[:, None]).reshape(12)
    assert np.abs(untold_delivered[3:6]).max() > 0.05  # the fan it believed in tips the vehicle


def test_fan_degraded_flies_better_told_than_not(params):
    scenario = load_scenario("fan_degraded")
    faults = scheduled_fan_faults(scenario, "ideal")
    assert faults == (FanFault(7.5, 1, 0.6),)
    untold = simulate(scenario, "pid", allocator="qp", conditions="ideal", duration=10.0)
    told = simulate(scenario, fault_informed_pid(scenario, params, faults), allocator="qp", conditions="ideal",
                    duration=10.0)
    after = told.t >= 7.5
    def worst(log):
        position = np.linalg.norm(log.position - log.position_ref, axis=1)[after].max()
        attitude = max(quat_error_angle(q, r) for q, r in zip(log.quaternion[after], log.attitude_ref[after]))
        return position, math.degrees(attitude)
    (told_position, told_attitude), (untold_position, untold_attitude) = worst(told), worst(untold)
    assert untold_attitude > 2.0 and told_attitude < 0.2
    assert told_position < 0.1 * untold_position
    # the told allocator moves load off the degraded fan at once; the untold one's integrators push it harder
    assert told.commands[after, 8].mean() < untold.commands[after, 8].mean()


def test_tell_allocator_needs_qp_and_a_fan_fault(tmp_path, capsys):
    assert main(["simulate", "circle", "--allocator", "qp", "--tell-allocator", "--duration", "0.1",
                 "--out", str(tmp_path / "a"), "--no-figures"]) == 2
    assert "schedules no fan fault" in capsys.readouterr().err
    assert main(["simulate", "fan_degraded", "--tell-allocator", "--duration", "0.1",
                 "--out", str(tmp_path / "b"), "--no-figures"]) == 2
    assert "--allocator qp" in capsys.readouterr().err


def test_perch_pipe_is_flown_under_the_conditions_asked(tmp_path, capsys):
    assert main(["plan", "perch_pipe", "--seed", "-1", "--out", str(tmp_path / "bad")]) == 2
    out = tmp_path / "outdoor"
    code = main(["plan", "perch_pipe", "--conditions", "outdoor", "--seed", "1", "--no-figures", "--out", str(out)])
    assert code in (0, 1)  # 1: the plan or the flight failed, which the conditions may cause
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["conditions"] == "outdoor" and metrics["seed"] == 1
    assert metrics["log_metrics"]["conditions"] == "outdoor"
    with open(out / "log.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    wind = np.array([[float(r[f"wind_{a}"]) for a in "xyz"] for r in rows])
    assert np.mean(wind[:, 0]) > 3.0 and np.std(wind[:, 0]) > 0.1  # outdoor's turbulent 6 m/s mean wind along +x
    assert len(read_csv(out / "log.csv").t) == len(rows)
