"""Scenario files: the paper's numbers, the circle's kinematics, the disturbances, and clear errors."""

import math

import numpy as np
import pytest

from flexbee_opt.scenarios import available_scenarios, load_scenario

ALL = ("circle", "circle_fast", "circle_disturbed", "transition", "transition_disturbed")


def test_every_scenario_of_the_issue_is_there_and_loads():
    assert set(ALL) <= set(available_scenarios())
    for name in ALL:
        scenario = load_scenario(name)
        assert scenario.name == name and scenario.control_period == 0.02
        assert scenario.plant.thrust_lag and scenario.plant.servo_dynamics


def test_circle_is_the_papers():
    for name, speed in (("circle", 0.5), ("circle_fast", 2.0)):
        path = load_scenario(name).path
        np.testing.assert_allclose(path.centre, [2.3, 2.8, 1.0])
        assert path.radius == 1.0 and path.speed == speed
    assert load_scenario("circle").attitude == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("name", ["circle", "circle_fast"])
def test_circle_kinematics(name):
    path = load_scenario(name).path
    start = path.point(0.0)
    np.testing.assert_allclose(start.velocity, 0.0, atol=1e-12)  # starts from a hover on the circle
    for t in np.linspace(0.0, 6.0, 13):
        p = path.point(t)
        assert np.linalg.norm(p.position - path.centre) == pytest.approx(path.radius)
        assert p.position[2] == pytest.approx(1.0)
        h = 1e-5  # velocity and acceleration are the derivatives of the position
        np.testing.assert_allclose((path.point(t + h).position - path.point(t - h).position) / (2 * h), p.velocity,
                                   atol=1e-6)
        np.testing.assert_allclose((path.point(t + h).velocity - path.point(t - h).velocity) / (2 * h),
                                   p.acceleration, atol=1e-5)
    steady = path.point(path.ramp_time + 1.0)
    assert np.linalg.norm(steady.velocity) == pytest.approx(path.speed)
    radial = (steady.position - path.centre) / path.radius
    np.testing.assert_allclose(steady.acceleration, -path.speed ** 2 / path.radius * radial, atol=1e-12)


def test_disturbed_variants_perturb_only_the_plant(params):
    for name in ("circle_disturbed", "transition_disturbed"):
        scenario = load_scenario(name)
        model = scenario.plant_model(params)
        p = scenario.plant_parameters(model)
        assert p[0] == pytest.approx(1.1 * params.mass)
        np.testing.assert_allclose(p[1:4], 1.1 * np.array(params.inertia))
        assert np.linalg.norm(p[4:7]) > 0
    nominal = load_scenario("circle")
    np.testing.assert_allclose(nominal.plant_parameters(nominal.plant_model(params)), 
                               nominal.plant_model(params).default_parameters())
    # the variant keeps everything else of the scenario it extends
    assert load_scenario("transition_disturbed").modes == load_scenario("transition").modes


def test_transition_locks_the_skewed_grasp_shape(params):
    shape = load_scenario("transition").locked_shape(params)
    np.testing.assert_allclose(shape.alpha, math.radians(30))
    psi = np.array(params.nozzle_azimuths)  # exits inward: thrust azimuth beta = psi_i, skewed +-10 deg
    skew = np.angle(np.exp(1j * (shape.beta - psi)))
    np.testing.assert_allclose(np.degrees(skew), [10, -10, 10, -10], atol=1e-12)


def test_unknown_scenario_lists_the_available_ones():
    with pytest.raises(ValueError, match="unknown scenario 'circel'; available: circle, circle_disturbed"):
        load_scenario("circel")


def test_other_problem_files_are_not_listed_as_flight_scenarios(tmp_path, monkeypatch):
    import flexbee_opt.scenarios as scenarios

    (tmp_path / "hover.toml").write_text('name = "hover"\nduration = 1.0\n')
    (tmp_path / "perch.toml").write_text('[pipe]\nradius = 0.05\n')  # a perching problem shares the folder
    monkeypatch.setattr(scenarios, "PROBLEMS_DIR", tmp_path)
    assert scenarios.available_scenarios() == ["hover"]
    with pytest.raises(ValueError, match="perch.toml is not a flight scenario.*flight scenarios: hover"):
        scenarios.load_scenario("perch")


def test_scenario_by_path_and_bad_keys_are_named(tmp_path):
    good = tmp_path / "mine.toml"
    good.write_text('name = "mine"\nduration = 1.0\n[path]\nkind = "hover"\nposition = [0, 0, 2]\n')
    assert load_scenario(good).path.position[2] == 2.0
    cases = {
        'name = "x"\nduration = 1.0\nspeed = 3\n': r"unknown key\(s\) speed; allowed:",
        'name = "x"\nduration = 1.0\n[path]\nkind = "circle"\ncentre = [0, 0, 1]\nradius = 1\nspeed = 1\nradus = 2\n':
            r"\[path\]: unknown key\(s\) radus",
        'name = "x"\nduration = -1\n': "duration must be > 0",
        'name = "x"\nduration = 1\n[path]\nkind = "spiral"\n': "kind must be one of 'circle', 'hover'",
        'name = "x"\nduration = 1\n[[modes]]\nt = 1\nmode = "locked"\ntransition_time = 1\nshape = "g"\n':
            "shape must name one of",
        'name = "x"\nduration = 1\n[disturbance]\nwind_force = [1, 2]\n': r"wind_force must be a list of 3",
    }
    for text, message in cases.items():
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(ValueError, match=message):
            load_scenario(bad)


def test_a_plant_failure_ends_the_run_with_the_log_up_to_it(params, monkeypatch):
    """cvodes giving up mid-run (a crash) is raised as PlantFailure with the rows flown so far, not lost."""
    from flexbee_opt import simulation
    from flexbee_opt.simulation import PlantFailure, simulate

    real_step, calls = simulation.Plant.step, []

    def failing_step(self, u, dt):
        calls.append(dt)
        if len(calls) == 5:
            raise RuntimeError("CVODES: the corrector convergence failed repeatedly")
        return real_step(self, u, dt)

    monkeypatch.setattr(simulation.Plant, "step", failing_step)
    with pytest.raises(PlantFailure, match=r"failed at t = 0\.10 s \(RuntimeError\)") as caught:
        simulate("circle", "pid", duration=0.5, params=params, conditions="ideal")  # one plant step a period
    log = caught.value.log
    assert len(log.t) == 5 and log.t[-1] == pytest.approx(0.08)  # the failing step's row is kept
    assert isinstance(caught.value.__cause__, RuntimeError) and len(log.mode) == 5
