"""Every file `flexbee demo`, `flexbee plan` and `flexbee bench` write is checked before the work and
written atomically (issue 11 item 2, docs/reliability.md): a missing parent folder or a file where the
output folder should be exits 2 before anything is computed, leaving the file as it was; a run leaves no
temporary file behind; a failure while a file is written leaves nothing under its final name.
"""

import csv
import json
import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.figure import Figure

from flexbee_opt import io_safety, perching
from flexbee_opt.bench import polytope_cost
from flexbee_opt.cli import demo as demo_cmd
from flexbee_opt.cli import main
from flexbee_opt.io_safety import AtomicFile
from flexbee_opt.plotting import save_figure

USER_TEXT = "the user's own file\n"


def refused_before_computing(capsys, argv, *words):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for word in words:
        assert word in err, err


def temporaries(folder):
    return sorted(p.name for p in folder.rglob("*") if p.name.endswith(".part") or p.name.startswith("."))


def never(*args, **kwargs):
    raise AssertionError("computed before the output location was checked")


def disk_full(*args, **kwargs):
    raise OSError(28, "No space left on device")


def failing_savefig(self, handle, **kwargs):
    handle.write(b"\x89PNG half a figure")  # part of the file is out, then the write fails
    raise OSError(28, "No space left on device")


def bad_locations(tmp_path):
    """(out whose parent is missing, out that is the user's file)"""
    a_file = tmp_path / "results.txt"
    a_file.write_text(USER_TEXT)
    return tmp_path / "missing" / "out", a_file


# ---- the shared writers ---------------------------------------------------------------------------
def test_a_figure_is_renamed_into_place_whole_or_not_at_all(tmp_path, monkeypatch):
    fig = plt.figure()
    fig.add_subplot().plot([0, 1], [0, 1])
    path = save_figure(fig, tmp_path / "line.png")
    assert path.read_bytes().startswith(b"\x89PNG\r\n\x1a\n") and temporaries(tmp_path) == []
    good = path.read_bytes()
    monkeypatch.setattr(Figure, "savefig", failing_savefig)
    fig = plt.figure()
    with pytest.raises(OSError, match="No space"):
        save_figure(fig, path)
    assert path.read_bytes() == good and temporaries(tmp_path) == []  # the old figure kept, no half one
    assert not plt.fignum_exists(fig.number)  # closed even on failure


def test_a_failed_rename_leaves_no_temporary_file(tmp_path, monkeypatch):
    monkeypatch.setattr(io_safety.os, "replace", disk_full)
    with pytest.raises(OSError), AtomicFile(tmp_path / "x.csv") as handle:
        handle.write("a,b\n")
    assert list(tmp_path.iterdir()) == []


# ---- flexbee demo ---------------------------------------------------------------------------------
@pytest.mark.parametrize("case", ["missing parent", "a file"])
def test_demo_refuses_a_bad_out_before_computing(tmp_path, capsys, monkeypatch, case):
    monkeypatch.setattr(demo_cmd, "hover_section", never)
    missing, a_file = bad_locations(tmp_path)
    out = missing if case == "missing parent" else a_file
    refused_before_computing(capsys, ["demo", "--skip-flights", "--out", str(out)], str(out.parent if
                             case == "missing parent" else out), "not")
    assert a_file.read_text() == USER_TEXT and sorted(p.name for p in tmp_path.iterdir()) == ["results.txt"]


def test_demo_refuses_a_file_where_a_flight_folder_goes(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(demo_cmd, "hover_section", never)
    (tmp_path / "flights").mkdir()
    blocker = tmp_path / "flights" / "circle_pid"
    blocker.write_text(USER_TEXT)
    refused_before_computing(capsys, ["demo", "--out", str(tmp_path)], str(blocker), "not a folder")
    assert blocker.read_text() == USER_TEXT


def test_demo_leaves_no_temporary_file_and_its_hover_holds(tmp_path, capsys):
    """The quickest path (no flights), in a new folder of an existing one; the hover section's
    1 s in the plant at the hover input drifts by less than a micrometre."""
    out = tmp_path / "flexbee-demo"
    assert main(["demo", "--skip-flights", "--out", str(out)]) == 0
    assert temporaries(out) == []
    assert (out / "nozzle_shapes.png").read_bytes().startswith(b"\x89PNG")
    summary = (out / "summary.md").read_text()
    drift = float(summary.split("position drift after 1 s in the plant: ")[1].split(" m")[0])
    assert drift < 1e-6
    report = json.loads((out / "allocation" / "allocation.json").read_text())
    assert report and list((out / "allocation").glob("allocation_slice_*.png"))


def test_demo_failing_mid_write_leaves_no_partial_file(tmp_path, monkeypatch):
    monkeypatch.setattr(demo_cmd, "allocation_section", lambda params, out: "## Allocation (skipped)\n")
    monkeypatch.setattr(Figure, "savefig", failing_savefig)
    with pytest.raises(OSError, match="No space"):
        main(["demo", "--skip-flights", "--out", str(tmp_path)])
    assert not (tmp_path / "nozzle_shapes.png").exists() and not (tmp_path / "summary.md").exists()
    assert temporaries(tmp_path) == []


# ---- flexbee plan ---------------------------------------------------------------------------------
PLAN = ["plan", "perch_pipe", "--no-fly", "--nodes", "15"]


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """One real `flexbee plan --no-fly` (figures included), and the plan it solved (reused below)."""
    out = tmp_path_factory.mktemp("plan") / "perch"  # a new folder in an existing one: created
    solved = []
    with pytest.MonkeyPatch.context() as patch:
        solve = perching.solve_perch
        patch.setattr(perching, "solve_perch", lambda problem: solved.append(solve(problem)) or solved[-1])
        code = main([*PLAN, "--out", str(out)])
    return code, out, solved[0]


def test_plan_leaves_no_temporary_file_and_its_outputs_agree(planned):
    code, out, plan = planned
    assert code == 0 and temporaries(out) == []
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "perch_3d.png", "perch_timeseries.png",
                                                      "plan.csv"]
    with open(out / "plan.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    metrics = json.loads((out / "metrics.json").read_text())
    assert len(rows) == plan.problem.nodes + 1 == metrics["plan"]["nodes"] + 1
    end = np.array([float(rows[-1][k]) for k in ("x", "y", "z")])  # the csv's last node, 9 digits
    assert np.linalg.norm(end - plan.problem.target_position) == pytest.approx(
        metrics["plan"]["final_position_error_m"], abs=1e-8)
    assert math.isclose(float(rows[-1]["t"]), metrics["plan"]["duration_s"], abs_tol=1e-6)


@pytest.mark.parametrize("case", ["missing parent", "a file"])
def test_plan_refuses_a_bad_out_before_solving(tmp_path, capsys, monkeypatch, case):
    monkeypatch.setattr(perching, "solve_perch", never)
    missing, a_file = bad_locations(tmp_path)
    out = missing if case == "missing parent" else a_file
    refused_before_computing(capsys, [*PLAN, "--out", str(out)], "not")
    assert a_file.read_text() == USER_TEXT and sorted(p.name for p in tmp_path.iterdir()) == ["results.txt"]


@pytest.mark.parametrize("writer", ["plan.csv", "a figure"])
def test_plan_failing_mid_write_leaves_no_partial_file(tmp_path, monkeypatch, planned, writer):
    monkeypatch.setattr(perching, "solve_perch", lambda problem: planned[2])
    if writer == "plan.csv":  # the rows are out, the flush to disk fails
        monkeypatch.setattr(io_safety.os, "fsync", disk_full)
    else:
        monkeypatch.setattr(Figure, "savefig", failing_savefig)
    with pytest.raises(OSError, match="No space"):
        main([*PLAN, "--out", str(tmp_path)])
    written = sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("."))
    assert written == ([] if writer == "plan.csv" else ["metrics.json", "plan.csv"])  # whole files only
    assert temporaries(tmp_path) == []


# ---- flexbee bench --------------------------------------------------------------------------------
@pytest.mark.parametrize("case", ["missing parent", "a file"])
def test_bench_refuses_a_bad_out_before_running(tmp_path, capsys, monkeypatch, case):
    monkeypatch.setattr(polytope_cost, "main", never)
    missing, a_file = bad_locations(tmp_path)
    out = missing if case == "missing parent" else a_file
    refused_before_computing(capsys, ["bench", "polytope-cost", "--quick", "--out", str(out)], "not")
    assert a_file.read_text() == USER_TEXT and sorted(p.name for p in tmp_path.iterdir()) == ["results.txt"]


def test_bench_leaves_no_temporary_file_and_reports_the_polytope_closed_form(tmp_path, capsys):
    out = tmp_path / "results"  # like benchmarks/results: created because its parent exists
    assert main(["bench", "polytope-cost", "--quick", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["polytope_cost.json", "polytope_cost.md"]
    report = json.loads((out / "polytope_cost.json").read_text())
    for row in report["rows"]:  # an inscribed N-gon loses 1 - cos(pi / N) of the lateral force
        assert row["lateral_loss"] == pytest.approx(1 - math.cos(math.pi / row["facets"]))
    assert (out / "polytope_cost.md").read_text() == polytope_cost.markdown(report)


def test_bench_failing_mid_write_leaves_no_partial_file(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(io_safety.os, "fsync", disk_full)
    with pytest.raises(OSError, match="No space"):
        main(["bench", "polytope-cost", "--quick", "--out", str(tmp_path)])
    assert list(tmp_path.iterdir()) == []


# ---- flexbee campaign run -------------------------------------------------------------------------
def test_campaign_folder_with_a_missing_parent_is_refused_not_created(tmp_path):
    from flexbee_opt.campaign import RunOptions
    from flexbee_opt.campaign.runner import prepare_directory
    from flexbee_opt.campaign.spec import load_spec
    from flexbee_opt.campaign.store import StoreError

    spec = load_spec(Path(__file__).resolve().parents[1] / "benchmarks" / "campaign_ideal.toml")
    with pytest.raises(StoreError, match="does not exist"):
        prepare_directory(tmp_path / "missing" / "campaign", spec, RunOptions())
    assert list(tmp_path.iterdir()) == []
    prepare_directory(tmp_path / "campaign", spec, RunOptions())  # a new name in an existing folder
    assert [p.name for p in (tmp_path / "campaign").iterdir()] == ["_spec.toml"]


@pytest.mark.parametrize("command", [["demo", "--skip-flights"], PLAN])
def test_a_missing_parameter_file_is_one_line_not_a_traceback(tmp_path, capsys, monkeypatch, command):
    monkeypatch.setattr(demo_cmd, "hover_section", never)
    monkeypatch.setattr(perching, "solve_perch", never)
    missing = tmp_path / "vehicle.toml"
    refused_before_computing(capsys, [*command, "--params", str(missing), "--out", str(tmp_path / "out")],
                             "cannot use parameters", str(missing))
    assert list(tmp_path.iterdir()) == []
