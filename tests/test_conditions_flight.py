"""Closed-loop flights under the condition presets: ideal is the truth, lab is seeded and consistent."""

import dataclasses
import math

import numpy as np
import pytest

from flexbee_opt.metrics import compute_metrics
from flexbee_opt.rotations import euler_from_quat
from flexbee_opt.scenarios import load_scenario
from flexbee_opt.simulation import CSV_COLUMNS, read_csv, simulate, write_csv


def test_ideal_controller_reads_the_truth_and_no_wind_blows():
    log = simulate("circle", "pid", duration=1.0, conditions="ideal")
    assert np.array_equal(log.conditions_log.estimate, log.state)
    assert np.all(log.conditions_log.wind == 0)
    assert compute_metrics(log).estimator == {}


def test_same_seed_same_flight_bit_for_bit_other_seed_another():
    a = simulate("circle", "pid", duration=1.0, conditions="lab", seed=3)
    b = simulate("circle", "pid", duration=1.0, conditions="lab", seed=3)
    c = simulate("circle", "pid", duration=1.0, conditions="lab", seed=4)
    assert np.array_equal(a.state, b.state) and np.array_equal(a.commands, b.commands)
    assert np.array_equal(a.conditions_log.estimate, b.conditions_log.estimate)
    assert not np.array_equal(a.state, c.state)


def test_lab_estimator_is_consistent_in_closed_loop_and_the_log_carries_it(tmp_path):
    log = simulate("circle", "pid", duration=6.0, conditions="lab", seed=0)
    summary = compute_metrics(log).estimator
    assert summary["nees_fraction_in_95_bounds"] >= 0.90
    assert summary["estimate_rms_position_m"] < 2e-3  # mocap is sub-millimetre; the start is off by P0 (1 cm)
    # the controller flew on the estimate: the error it saw is the estimate's, not zero
    assert not np.array_equal(log.conditions_log.estimate[:, 0:3], log.position)
    write_csv(log, tmp_path / "log.csv")
    header = (tmp_path / "log.csv").read_text().splitlines()[0].split(",")
    assert header == list(CSV_COLUMNS) and header[-9:] == ["x_est", "y_est", "z_est", "roll_est", "pitch_est",
                                                            "yaw_est", "wind_x", "wind_y", "wind_z"]
    rows = np.genfromtxt(tmp_path / "log.csv", delimiter=",", names=True, dtype=None, encoding=None)
    assert np.allclose(rows["yaw_est"], euler_from_quat(log.conditions_log.estimate[:, 6:10])[:, 2], atol=1e-9)
    assert len(read_csv(tmp_path / "log.csv").t) == len(log.t)  # the reader still reads it


def test_outdoor_wind_at_the_vehicle_is_the_mean_plus_turbulence():
    log = simulate("circle", "pid", duration=3.0, conditions="outdoor", seed=0)
    wind = log.conditions_log.wind
    assert np.all(np.abs(wind.mean(axis=0) - [5.96, 0.0, 0.0]) < 3 * np.array([1.52, 1.52, 0.77]))
    assert np.std(wind[:, 2]) > 0.05  # Dryden vertical turbulence is there
    assert compute_metrics(log).estimator["nees_fraction_in_95_bounds"] >= 0.80  # GNSS 110 ms: short run


def test_a_scenario_gust_is_layered_on_any_preset_and_pushes_the_vehicle(tmp_path):
    base = load_scenario("circle")
    gust = {"wind": {"gusts": [{"start": 0.5, "amplitude": [0.0, 3.0, 0.0], "rise_time": 0.3, "hold": 0.5}]}}
    gusty = dataclasses.replace(base, conditions_tables=gust)
    calm = simulate(base, "pid", duration=1.5, conditions="ideal")
    windy = simulate(gusty, "pid", duration=1.5, conditions="ideal")
    assert np.max(windy.conditions_log.wind[:, 1]) == pytest.approx(3.0)
    # with drag off under ideal, the wind has nothing to push: drag comes with lab and outdoor
    assert np.allclose(windy.state, calm.state, atol=1e-9)
    lab_gusty = simulate(gusty, "pid", duration=1.5, conditions="lab")
    lab_calm = simulate(base, "pid", duration=1.5, conditions="lab")
    pushed = lab_gusty.position[:, 1] - lab_calm.position[:, 1]
    assert pushed.max() > 1e-3  # the gust blows towards +y and the vehicle gives way before the PID catches up


def test_a_scheduled_mocap_dropout_grows_the_estimate_uncertainty():
    scenario = dataclasses.replace(load_scenario("circle"),
                                   conditions_tables={"sensors": {"mocap": {"dropouts": [[0.5, 1.0]]}}})
    log = simulate(scenario, "pid", duration=1.5, conditions="lab", seed=0)
    error = np.linalg.norm(log.conditions_log.error[:, 0:3], axis=1)
    t = log.t
    assert error[(t > 0.9) & (t < 1.0)].mean() > 3 * error[(t > 0.3) & (t < 0.5)].mean()


def test_bad_condition_tables_in_a_scenario_are_named(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('name = "bad"\nduration = 1.0\n[path]\nkind = "hover"\nposition = [0, 0, 1]\n'
                    '[sensors.mocap]\nrate = -1.0\n')
    with pytest.raises(ValueError, match="mocap"):
        load_scenario(path)


def test_the_noise_is_the_same_whichever_trajectory_is_flown():
    from flexbee_opt.conditions.runtime import FlightConditions
    from flexbee_opt.dynamics import FlexbeeModel
    from flexbee_opt.params import FlexbeeParams

    params, scenario = FlexbeeParams(), load_scenario("circle")
    model = FlexbeeModel(params)
    seen = []
    for speed in (0.0, 0.7):  # two "controllers": one hovers, one flies off at 0.7 m/s
        conditions = FlightConditions.for_scenario("lab", scenario, params, seed=11)
        conditions.plant_parameters(scenario, conditions.plant_model(scenario))
        x = model.hover_state(position=(0.0, 0.0, 1.0))
        conditions.reset(x, model.hover_input())
        gyro_biases = []
        for k in range(1, 50):
            x = x.copy()
            x[3], x[0] = speed, speed * k * 0.02
            conditions.observe(k * 0.02, x)
            gyro_biases.append(conditions._imu.gyro_bias.copy())
        seen.append((np.array(gyro_biases), conditions.vehicle.mass, conditions._aiding[0].sample(1.0, x[0:3], x[6:10], 0.0)))
    assert np.array_equal(seen[0][0], seen[1][0]) and seen[0][1] == seen[1][1]
    noise = [s[2].value[0:3] - [s_x, 0.0, 1.0] for s, s_x in zip(seen, (0.0, 0.7 * 49 * 0.02))]
    assert np.allclose(noise[0], noise[1], atol=1e-15)  # the same mocap noise on different positions


def test_a_scheduled_fan_fault_changes_nothing_before_its_time_and_pushes_the_vehicle_after():
    fault = {"uncertainty": {"fan_faults": [{"t": 0.5, "nozzle": 1, "gain": 0.6}]}}
    scenario = dataclasses.replace(load_scenario("circle"), conditions_tables=fault)
    faulty = simulate(scenario, "pid", duration=1.5, conditions="ideal")
    healthy = simulate("circle", "pid", duration=1.5, conditions="ideal")
    after = faulty.t > 0.5
    assert np.allclose(faulty.state[~after][:, 0:3], healthy.state[~after][:, 0:3], atol=1e-9)
    assert np.max(np.abs(faulty.position[after] - healthy.position[after])) > 1e-3


def test_a_dropout_of_a_sensor_the_preset_does_not_fly_is_ignored():
    from flexbee_opt.conditions.presets import load_conditions

    tables = {"sensors": {"mocap": {"dropouts": [[1.0, 2.0]]}, "gnss": {"dropouts": [[3.0, 4.0]]}}}
    outdoor, lab = load_conditions("outdoor", tables), load_conditions("lab", tables)
    assert "mocap" not in outdoor.aiding and outdoor.aiding["gnss"].dropouts[0].start == 3.0
    assert "gnss" not in lab.aiding and lab.aiding["mocap"].dropouts[0].start == 1.0


def test_cli_conditions_and_seed_reach_the_log_and_the_metrics(tmp_path, capsys):
    import json

    from flexbee_opt.cli import main

    out = tmp_path / "run"
    assert main(["simulate", "circle", "--conditions", "outdoor", "--seed", "7", "--duration", "0.4",
                 "--no-figures", "--no-progress", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["conditions"] == "outdoor" and metrics["seed"] == 7
    assert set(metrics["estimator"]) >= {"estimate_rms_position_m", "nees_fraction_in_95_bounds"}
    rows = np.genfromtxt(out / "log.csv", delimiter=",", names=True, dtype=None, encoding=None)
    assert np.all(rows["wind_x"] > 0)  # the outdoor mean wind blows towards +x
    with pytest.raises(SystemExit):
        main(["simulate", "circle", "--conditions", "windy", "--out", str(tmp_path / "x")])
    assert main(["simulate", "circle", "--seed", "-1", "--out", str(tmp_path / "y")]) == 2
    assert "--seed must be >= 0" in capsys.readouterr().err


def test_ideal_is_bit_for_bit_the_loop_without_conditions():
    from flexbee_opt.params import FlexbeeParams
    from flexbee_opt.plant import Plant
    from flexbee_opt.simulation import build_controller, saturate_commands

    params, scenario = FlexbeeParams(), load_scenario("circle")
    controller, trajectory = build_controller("pid", scenario, params), scenario.trajectory(params)
    model = scenario.plant_model(params)
    plant = Plant(model, scenario.plant_parameters(model), method=scenario.plant.method)
    x = plant.reset(scenario.initial_state(model))
    controller.reset(x, 0.0)
    states = []
    for k in range(50):  # the loop as it was before flexbee_opt.conditions
        t = k * scenario.control_period
        states.append(x[0:13])
        u, _ = saturate_commands(controller.compute(t, x, trajectory.reference(t)).commands, params)
        x = plant.step(u, scenario.control_period)
    log = simulate(scenario, "pid", duration=50 * scenario.control_period, conditions="ideal")
    assert np.array_equal(log.state, np.array(states))


def test_a_latency_longer_than_the_estimator_buffer_is_refused():
    from flexbee_opt.conditions.presets import load_conditions

    with pytest.raises(ValueError, match=r"sensors.gnss\] latency = 0.8 s must be shorter"):
        load_conditions("outdoor", {"sensors": {"gnss": {"latency": 0.8}}})
    assert load_conditions("outdoor", {"sensors": {"gnss": {"latency": 0.8}}, "estimator": {"buffer_time": 1.0}})
