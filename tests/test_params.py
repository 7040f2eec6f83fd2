import math

import pytest

from flexbee_opt import FlexbeeParams


def test_defaults_are_the_papers_and_the_documented_assumptions(params):
    assert params.mass == 1.2 and params.gravity == 9.8
    assert params.inertia == (0.00913, 0.00918, 0.01245)
    assert (params.rope_radius, params.nozzle_length, params.arm_length) == (0.025, 0.12, 0.10)
    assert params.alpha_max == pytest.approx(math.radians(45))
    assert params.thrust_min == 0.2 and params.thrust_max == 8.0
    assert params.arm_paper == pytest.approx(0.5135 * 0.12)
    assert params.nozzle_azimuths == pytest.approx(tuple(math.radians(a) for a in (45, 135, 225, 315)))


def test_every_field_has_unit_and_source():
    rows = FlexbeeParams.describe()
    assert len(rows) == len(FlexbeeParams().as_dict())
    for name, unit, source, doc in rows:
        assert unit and doc, name
        assert source in {"paper", "assumed", "convention"}, name


def test_toml_round_trip(tmp_path):
    original = FlexbeeParams().with_(mass=1.5, thrust_max=9.0, spin_directions=(-1, 1, -1, 1))
    path = tmp_path / "vehicle.toml"
    original.to_toml(path)
    assert FlexbeeParams.from_toml(path) == original


def test_toml_partial_file_keeps_defaults(tmp_path):
    path = tmp_path / "heavy.toml"
    path.write_text("mass = 1.4\n")
    loaded = FlexbeeParams.from_toml(path)
    assert loaded.mass == 1.4 and loaded.inertia == FlexbeeParams().inertia


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"mass": -1.0}, "mass"),
        ({"thrust_min": 8.0}, "thrust_min"),
        ({"thrust_min": 9.0, "thrust_max": 8.0}, "thrust_min"),
        ({"alpha_max": 0.0}, "alpha_max"),
        ({"alpha_max": math.radians(95)}, "alpha_max"),
        ({"inertia": (0.01, 0.01)}, "inertia"),
        ({"inertia": (0.01, 0.01, 0.05)}, "inertia"),
        ({"mass": float("nan")}, "mass"),
        ({"mass": "heavy"}, "mass"),
        ({"nozzle_length": 0.2}, "nozzle_length"),
        ({"spin_directions": (1, 1, 2, 1)}, "spin_directions"),
    ],
)
def test_bad_values_name_the_field(changes, field):
    with pytest.raises(ValueError, match=field):
        FlexbeeParams(**changes)


def test_unknown_toml_key_is_named(tmp_path):
    path = tmp_path / "typo.toml"
    path.write_text("mass = 1.2\nmas = 1.3\n")
    with pytest.raises(ValueError, match="mas"):
        FlexbeeParams.from_toml(path)


def test_params_are_frozen(params):
    with pytest.raises(AttributeError):
        params.mass = 2.0
