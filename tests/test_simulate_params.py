"""`flexbee simulate --params`: the vehicle file reaches the plant and the controller."""

import csv

import numpy as np
import pytest

from flexbee_opt import FlexbeeParams
from flexbee_opt.cli import main


def hover_thrusts(folder) -> np.ndarray:
    """Total fan thrust [N] per control step of log.csv."""
    with open(folder / "log.csv", newline="") as handle:
        return np.array([sum(float(row[f"thrust{i}"]) for i in range(1, 5)) for row in csv.DictReader(handle)])


def test_a_heavier_vehicle_hovers_on_more_thrust(tmp_path):
    heavy = tmp_path / "heavy.toml"
    heavy.write_text("mass = 1.5  # kg, the paper's vehicle is 1.2 kg\n")
    runs = {}
    for name, extra in (("nominal", []), ("heavy", ["--params", str(heavy)])):
        out = tmp_path / name
        assert main(["simulate", "transition", "--duration", "1", "--no-figures", "--no-progress",
                     "--conditions", "ideal", "--out", str(out), *extra]) == 0
        runs[name] = hover_thrusts(out)
    # Hovering with the nozzles straight (the transition scenario holds a point for its first 2 s), the
    # fans carry the weight: sum T = m g, 11.76 N nominal and 14.70 N with 1.5 kg, at every step to 0.5 %
    # (the controller knows the heavier mass, so the flight starts trimmed).
    gravity = FlexbeeParams().gravity
    np.testing.assert_allclose(runs["nominal"], 1.2 * gravity, rtol=5e-3)
    np.testing.assert_allclose(runs["heavy"], 1.5 * gravity, rtol=5e-3)


@pytest.mark.parametrize("content, named", [("mass = -1.0\n", "mass"), ("mas = 1.5\n", "mas")])
def test_a_bad_params_file_is_refused_naming_the_field(tmp_path, capsys, content, named):
    bad = tmp_path / "bad.toml"
    bad.write_text(content)
    assert main(["simulate", "circle", "--params", str(bad), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "cannot use parameters" in err and named in err
    assert not (tmp_path / "x").exists()
