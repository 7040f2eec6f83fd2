"""The CLI entry points run as a user runs them."""

import csv
import json

from flexbee_opt import FlexbeeParams
from flexbee_opt.cli import main


def test_demo_writes_its_figures_and_tables(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "nozzle_shapes.png").stat().st_size > 10_000
    summary = (tmp_path / "summary.md").read_text()
    for heading in ("## Hover", "## Allocation", "## Flights"):
        assert heading in summary
    allocation = json.loads((tmp_path / "allocation" / "allocation.json").read_text())
    assert allocation  # the quick benchmark's report
    assert list((tmp_path / "allocation").glob("allocation_slice_*.png"))
    for folder in ("circle_pid", "circle_nmpc", "transition_pid", "transition_nmpc"):
        metrics = json.loads((tmp_path / "flights" / folder / "metrics.json").read_text())
        # the paper's circle and the transition are flown with attitude held near zero
        assert metrics["max_attitude_error_deg"] < 1.0, folder
        with open(tmp_path / "flights" / folder / "log.csv") as stream:
            assert "mode" in next(csv.reader(stream))
    assert "hover" in capsys.readouterr().out


def test_params_writes_toml_that_loads(tmp_path):
    path = tmp_path / "vehicle.toml"
    assert main(["params", "--write", str(path)]) == 0
    assert FlexbeeParams.from_toml(path) == FlexbeeParams()
