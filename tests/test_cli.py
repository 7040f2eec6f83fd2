"""The CLI entry points run as a user runs them."""

from flexbee_opt import FlexbeeParams
from flexbee_opt.cli import main


def test_demo_writes_its_figure(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "nozzle_shapes.png").stat().st_size > 10_000
    assert "hover" in capsys.readouterr().out


def test_params_writes_toml_that_loads(tmp_path):
    path = tmp_path / "vehicle.toml"
    assert main(["params", "--write", str(path)]) == 0
    assert FlexbeeParams.from_toml(path) == FlexbeeParams()
