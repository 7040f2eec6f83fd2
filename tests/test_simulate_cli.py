"""`flexbee simulate`: the CLI contract (log columns, metrics keys, figures) on short runs of every scenario."""

import csv
import json

import numpy as np
import pytest

from flexbee_opt import FlexbeeParams
from flexbee_opt.cli import main
from flexbee_opt.metrics import compute_metrics
from flexbee_opt.simulation import nmpc_available, read_csv

CONTRACT_COLUMNS = (["t", "x", "y", "z", "qw", "qx", "qy", "qz", "vx", "vy", "vz", "wx", "wy", "wz",
                     "x_ref", "y_ref", "z_ref", "roll_ref", "pitch_ref", "yaw_ref", "mode"]
                    + [f"{n}{i}" for n in ("alpha", "beta", "thrust") for i in range(1, 5)])
METRIC_KEYS = {"rmse_position_m", "max_attitude_error_deg", "max_altitude_error_m", "solve_time_ms"}
FIGURES = {"path_3d.png", "position_error.png", "attitude.png", "nozzles.png"}
# Transition scenarios switch at 2 s: 2.5 s shows the switch and the bending.
DURATIONS = {"circle": 1.0, "circle_fast": 1.0, "circle_disturbed": 1.0, "transition": 2.5,
             "transition_disturbed": 2.5}


def read_header(path):
    with open(path, newline="") as handle:
        return next(csv.reader(handle))


@pytest.mark.parametrize("scenario", sorted(DURATIONS))
def test_short_pid_run_writes_the_contract(tmp_path, scenario, capsys):
    out = tmp_path / scenario
    code = main(["simulate", scenario, "--controller", "pid", "--duration", str(DURATIONS[scenario]),
                 "--out", str(out), "--no-progress"])
    assert code == 0
    header = read_header(out / "log.csv")
    assert header[:len(CONTRACT_COLUMNS)] == CONTRACT_COLUMNS
    metrics = json.loads((out / "metrics.json").read_text())
    assert METRIC_KEYS <= set(metrics) and set(metrics["solve_time_ms"]) == {"median", "p99", "max"}
    assert FIGURES <= {p.name for p in out.glob("*.png")}
    assert all((out / f).stat().st_size > 10_000 for f in FIGURES)
    # the metrics are the log's: recomputed from log.csv they agree
    log = read_csv(out / "log.csv")
    again = compute_metrics(log)
    assert again.rmse_position_m == pytest.approx(metrics["rmse_position_m"], rel=1e-6)
    assert again.max_attitude_error_deg == pytest.approx(metrics["max_attitude_error_deg"], abs=1e-3)
    assert again.max_altitude_error_m == pytest.approx(metrics["max_altitude_error_m"], rel=1e-6)
    assert len(log.t) == round(DURATIONS[scenario] / 0.02)
    # a controller holding its scenario: short runs stay within centimetres and degrees
    assert metrics["rmse_position_m"] < 0.03 and metrics["max_attitude_error_deg"] < 5.0
    if scenario.startswith("transition"):
        assert set(log.mode) == {"fully_actuated", "transition"}
        assert [s["to"] for s in metrics["mode_switches"]] == ["transition"]
        bent = np.array(log.mode) == "transition"
        assert log.commands[bent, 0:4].max() > 0.1  # the nozzles follow the bending schedule
    assert "position RMSE" in capsys.readouterr().out


def test_short_nmpc_run_reports_solve_times(tmp_path):
    assert nmpc_available() == (True, "")
    out = tmp_path / "nmpc"
    assert main(["simulate", "circle", "--controller", "nmpc", "--duration", "0.4", "--out", str(out),
                 "--no-progress", "--no-figures"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["controller"] == "nmpc" and metrics["solve_time_ms"]["max"] > 0
    assert header_has_contract(out / "log.csv")


def header_has_contract(path):
    return read_header(path)[:len(CONTRACT_COLUMNS)] == CONTRACT_COLUMNS


def test_bad_scenario_name_lists_the_available_ones(tmp_path, capsys):
    code = main(["simulate", "circel", "--controller", "pid", "--out", str(tmp_path / "x")])
    assert code == 2
    err = capsys.readouterr().err
    assert "unknown scenario 'circel'" in err and "circle_fast" in err and "transition" in err
    assert not (tmp_path / "x").exists()


def test_bad_allocator_is_named(tmp_path, capsys):
    assert main(["simulate", "circle", "--allocator", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "unknown allocator 'nope'; available:" in capsys.readouterr().err


def test_unknown_controller_lists_the_available_ones():
    from flexbee_opt.scenarios import load_scenario
    from flexbee_opt.simulation import ControllerUnavailable, build_controller

    with pytest.raises(ControllerUnavailable, match="unknown controller 'lqr'; available: pid, nmpc"):
        build_controller("lqr", load_scenario("circle"), FlexbeeParams())
