"""One test per row of issue 11's table (the CLI and loader rows; threads: test_concurrency.py,
pinv and the mixer: test_limits_reliability.py, the compile cache: test_compile_cache.py).

Every refusal exits 2 with one line on stderr naming the problem, and no traceback.
"""

import csv
import json
import math

import numpy as np
import pytest

from flexbee_opt import FlexbeeParams
from flexbee_opt.cli import main
from flexbee_opt.scenarios import load_scenario

PARAMS = FlexbeeParams()
HEADER = "fx,fy,fz,mx,my,mz\n"


def refused(capsys, argv, *words):
    """Run ``flexbee argv``: exit 2 and one stderr line holding ``words``."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for word in words:
        assert word in err, err
    return err


def rows(path):
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def allocate(tmp_path, text, method="qp", *extra):
    demands, output = tmp_path / "d.csv", tmp_path / "out.csv"
    demands.write_bytes(text.encode("utf-8") if isinstance(text, str) else text)
    return main(["allocate", "--method", method, "--input", str(demands), "--output", str(output), *extra]), output


# ---- allocate -------------------------------------------------------------------------------------
def test_output_equal_to_the_input_is_refused_and_the_input_kept(tmp_path, capsys):
    demands = tmp_path / "d.csv"
    demands.write_text(HEADER + "0,0,12,0,0,0\n")
    before = demands.read_bytes()
    refused(capsys, ["allocate", "--method", "qp", "--input", str(demands), "--output", str(demands)], "is the input")
    alias = tmp_path / "sub" / ".." / "d.csv"
    (tmp_path / "sub").mkdir()
    refused(capsys, ["allocate", "--method", "qp", "--input", str(demands), "--output", str(alias)], "is the input")
    assert demands.read_bytes() == before


def test_missing_output_folder_is_an_error_not_created(tmp_path, capsys):
    demands = tmp_path / "d.csv"
    demands.write_text(HEADER + "0,0,12,0,0,0\n")
    refused(capsys, ["allocate", "--method", "pinv", "--input", str(demands), "--output",
                     str(tmp_path / "nodir" / "out.csv")], "does not exist")
    assert not (tmp_path / "nodir").exists()


def test_zero_thrust_min_downward_demand_commands_stay_within_their_limits(tmp_path):
    params = tmp_path / "p.toml"
    PARAMS.with_(thrust_min=0.0).to_toml(params)
    code, output = allocate(tmp_path, HEADER + "0,0,-5,0,0,0\n", "qp", "--params", str(params))
    assert code == 0
    (row,) = rows(output)
    alpha = [float(row[f"alpha{i}"]) for i in range(1, 5)]
    servo = [float(row[f"servo{i}{k}"]) for i in range(1, 5) for k in range(1, 4)]
    assert max(alpha) <= PARAMS.alpha_max and max(map(abs, servo)) <= PARAMS.servo_travel
    assert row["status"] == "degraded"  # nothing can push down


def test_pinv_overflow_and_downward_force_rows_are_finite_and_not_ok(tmp_path):
    code, output = allocate(tmp_path, HEADER + "1e308,0,0,0,0,0\n0,0,-12,0,0,0\n", "pinv")
    assert code == 0
    overflow, downward = rows(output)
    for row in (overflow, downward):
        assert row["status"] != "ok"
        assert all(math.isfinite(float(row[f"{n}{i}"])) for n in ("thrust", "omega", "alpha") for i in range(1, 5))
    # downward: a broken limit, and commands that do not contradict it (no upward thrust beyond idle)
    assert float(downward["limit_violation"]) == pytest.approx(3.0 * math.tan(PARAMS.alpha_max))
    assert all(float(downward[f"thrust{i}"]) == pytest.approx(PARAMS.thrust_min) for i in range(1, 5))


def test_byte_order_mark_header_is_read(tmp_path):
    code, output = allocate(tmp_path, b"\xef\xbb\xbf" + (HEADER + "0,0,12,0,0,0\n").encode(), "pinv")
    assert code == 0 and rows(output)[0]["status"] == "ok"


def test_duplicated_column_is_an_error(tmp_path, capsys):
    demands = tmp_path / "d.csv"
    demands.write_text("fx,fy,fz,mx,my,mz,fx\n0,0,12,0,0,0,5\n")
    refused(capsys, ["allocate", "--method", "pinv", "--input", str(demands), "--output", str(tmp_path / "o.csv")],
            "duplicated column fx")
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.parametrize("text", ["1_000", "0x10", "1e5_0", " 12 0"])
def test_non_plain_numbers_make_the_row_invalid(tmp_path, text):
    code, output = allocate(tmp_path, HEADER + f"0,0,{text},0,0,0\n0,0,12,0,0,0\n", "pinv")
    assert code == 0
    bad, good = rows(output)
    assert bad["status"] == "invalid" and "fz is not a number" in bad["message"]
    assert good["status"] == "ok"


def test_ctrl_c_during_allocate_keeps_the_rows_so_far_marked_incomplete(tmp_path, monkeypatch, capsys):
    from flexbee_opt.allocation.base import Allocator

    calls = {"n": 0}
    original = Allocator.allocate

    def interrupted(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Allocator, "allocate", interrupted)
    code, output = allocate(tmp_path, HEADER + "0,0,12,0,0,0\n" * 5, "pinv")
    assert code == 130
    assert len(rows(output)) == 2  # the two rows computed, renamed into place
    sidecar = output.with_name("out.csv.incomplete")
    assert "2 of 5 rows" in sidecar.read_text()
    assert "Traceback" not in capsys.readouterr().err
    assert not list(tmp_path.glob(".out.csv.*.part"))  # no temporary left behind
    monkeypatch.setattr(Allocator, "allocate", original)
    code, _ = allocate(tmp_path, HEADER + "0,0,12,0,0,0\n", "pinv")
    assert code == 0 and not sidecar.exists()  # a complete run clears the mark


# ---- simulate -------------------------------------------------------------------------------------
def test_simulate_into_an_existing_file_is_refused_before_flying(tmp_path, capsys):
    existing = tmp_path / "results"
    existing.write_text("the user's file\n")
    refused(capsys, ["simulate", "circle", "--duration", "5", "--out", str(existing), "--no-figures"],
            "not a folder")
    assert existing.read_text() == "the user's file\n"
    refused(capsys, ["simulate", "circle", "--duration", "0.1", "--out", str(tmp_path / "a" / "b")], "does not exist")


@pytest.mark.parametrize("duration", ["1e9", "inf", "nan", "0.001", "-1", "0"])
def test_durations_outside_the_range_are_refused_up_front(tmp_path, capsys, duration):
    refused(capsys, ["simulate", "circle", "--duration", duration, "--out", str(tmp_path / "run")], "duration")
    assert not (tmp_path / "run").exists()  # nothing written, not even a stray log.csv


def scenario_file(tmp_path, **plant_or_top):
    text = (load_scenario("circle").source.read_text())
    for key, value in plant_or_top.items():
        text = "\n".join(f"{key} = {value}" if line.split("=")[0].strip() == key else line
                         for line in text.splitlines())
    path = tmp_path / "s.toml"
    path.write_text(text + "\n")
    return path


@pytest.mark.parametrize("period", ["100", "1e-9", "0.5"])
def test_control_periods_outside_the_range_are_refused(tmp_path, capsys, period):
    path = scenario_file(tmp_path, control_period=period)
    with pytest.raises(ValueError, match="control_period must lie in"):
        load_scenario(path)
    refused(capsys, ["simulate", str(path), "--out", str(tmp_path / "run")], "control_period")


def test_toml_booleans_must_be_booleans(tmp_path, capsys):
    path = scenario_file(tmp_path, thrust_lag='"false"')
    with pytest.raises(ValueError, match="thrust_lag must be true or false"):
        load_scenario(path)
    refused(capsys, ["simulate", str(path), "--out", str(tmp_path / "run")], "thrust_lag")


def test_ctrl_c_during_simulate_writes_the_steps_so_far_marked_incomplete(tmp_path, monkeypatch, capsys):
    from flexbee_opt import simulation

    calls = {"n": 0}
    saturate = simulation.saturate_commands

    def interrupted(*args):
        calls["n"] += 1
        if calls["n"] == 11:
            raise KeyboardInterrupt
        return saturate(*args)

    monkeypatch.setattr(simulation, "saturate_commands", interrupted)
    out = tmp_path / "run"
    assert main(["simulate", "circle", "--duration", "1", "--out", str(out), "--no-progress"]) == 130
    assert "Traceback" not in capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] is False
    t = np.array([float(r["t"]) for r in rows(out / "log.csv")])
    np.testing.assert_allclose(t, 0.02 * np.arange(10))  # the ten steps computed before the interrupt


def test_a_complete_simulate_says_so(tmp_path):
    out = tmp_path / "run"
    assert main(["simulate", "circle", "--duration", "0.2", "--out", str(out), "--no-progress"]) == 0
    assert json.loads((out / "metrics.json").read_text())["complete"] is True
    assert len(rows(out / "log.csv")) == 10
    assert len(list(out.glob("*.png"))) >= 4
    assert not list(out.glob(".*"))  # no temporary file or scratch folder left behind


# ---- params ---------------------------------------------------------------------------------------
def test_params_command_refuses_bad_files_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("mass = [\n")
    refused(capsys, ["params", "--params", str(bad)], "not valid TOML")
    bad.write_text("mass = -1\n")
    refused(capsys, ["params", "--params", str(bad)], "mass must be > 0")
    refused(capsys, ["params", "--params", str(tmp_path / "missing.toml")], "missing.toml")
    refused(capsys, ["params", "--write", str(tmp_path / "nodir" / "x.toml")], "does not exist")
    good = tmp_path / "p.toml"
    assert main(["params", "--write", str(good)]) == 0
    assert FlexbeeParams.from_toml(good) == PARAMS
    refused(capsys, ["params", "--params", str(good), "--write", str(good)], "is the input")


def test_ctrl_c_before_any_output_exits_130_in_one_line(tmp_path, monkeypatch, capsys):
    from flexbee_opt import allocation
    from flexbee_opt.cli import allocate as allocate_cmd

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(allocate_cmd, "make_allocator", interrupted)  # Ctrl-C while the solver is built
    demands = tmp_path / "d.csv"
    demands.write_text(HEADER + "0,0,12,0,0,0\n")
    assert main(["allocate", "--method", "exact", "--input", str(demands), "--output", str(tmp_path / "o.csv")]) == 130
    err = capsys.readouterr().err.strip()
    assert err == "flexbee allocate: interrupted"
    assert not list(tmp_path.glob("*o.csv*"))
    assert allocation.make_allocator is not interrupted
