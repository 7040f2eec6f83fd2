"""``flexbee allocate``: the CSV contract (columns, order, invalid rows, exit codes)."""

import csv

import numpy as np
import pytest

from flexbee_opt import FlexbeeParams
from flexbee_opt.allocation import make_allocator
from flexbee_opt.cli import main
from flexbee_opt.cli.allocate import COMMAND_COLUMNS

MG = FlexbeeParams().mass * FlexbeeParams().gravity
CONTRACT = (
    [f"f{i}{a}" for i in range(1, 5) for a in "xyz"] + [f"alpha{i}" for i in range(1, 5)]
    + [f"beta{i}" for i in range(1, 5)] + [f"thrust{i}" for i in range(1, 5)] + [f"omega{i}" for i in range(1, 5)]
    + [f"rope{i}{k}" for i in range(1, 5) for k in range(1, 4)] + ["status"]
)
GOOD = [[0, 0, MG, 0, 0, 0], [8, 0, MG, 0, 0, 0.3], [30, 0, 20, 0, 0, 0], [1, -1, 12, 0.05, 0, -0.02]]


def write_demands(path, rows):
    path.write_text("fx,fy,fz,mx,my,mz\n" + "\n".join(",".join(str(v) for v in row) for row in rows) + "\n")


def read(path):
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle)), path.read_text().splitlines()[0].split(",")


@pytest.mark.parametrize("method", ["pinv", "qp", "exact"])
def test_rows_in_order_with_the_contract_columns_and_invalid_rows(tmp_path, method):
    demands, output = tmp_path / "demands.csv", tmp_path / "result.csv"
    rows = [GOOD[0], GOOD[1], ["abc", 0, 1, 0, 0, 0], GOOD[2], [0, 0, "inf", 0, 0, 0], GOOD[3], [0, 0, 1, 0, 0]]
    write_demands(demands, rows)
    assert main(["allocate", "--method", method, "--input", str(demands), "--output", str(output)]) == 0
    records, header = read(output)
    assert header[:len(CONTRACT)] == CONTRACT
    assert len(records) == len(rows)
    assert [r["status"] for r in records][2::2] == ["invalid", "invalid", "invalid"]
    for bad in (records[2], records[4], records[6]):
        assert all(bad[c] == "" for c in COMMAND_COLUMNS)
    assert "fx is not a number" in records[2]["message"] and "fz is not finite" in records[4]["message"]
    assert "mz missing" in records[6]["message"]
    # the valid rows are what the allocator gives, warm-started from the previous valid row
    allocator = make_allocator(method, FlexbeeParams())
    previous = None
    for record, demand in zip([records[i] for i in (0, 1, 3, 5)], GOOD):
        expected = allocator.allocate(demand, previous=previous)
        previous = expected
        forces = np.array([float(record[f"f{i}{a}"]) for i in range(1, 5) for a in "xyz"])
        ropes = np.array([float(record[f"rope{i}{k}"]) for i in range(1, 5) for k in range(1, 4)])
        assert np.allclose(forces, expected.forces_flat, atol=1e-9)
        assert np.allclose(ropes, expected.ropes.reshape(-1), atol=1e-12)
        assert record["status"] == expected.status.value
        assert float(record["thrust1"]) == pytest.approx(expected.thrust[0])
    # 30 N sideways: the paper's pinv forces "meet" it by breaking the tilt cone (reported in
    # limit_violation); its commands, like the constrained allocators', stay within the cone and miss it
    assert records[3]["status"] == "degraded"
    assert (float(records[3]["limit_violation"]) > 1.0) == (method == "pinv")
    assert max(float(records[3][f"alpha{i}"]) for i in range(1, 5)) <= FlexbeeParams().alpha_max


def test_unreadable_input_exits_non_zero(tmp_path, capsys):
    output = tmp_path / "out.csv"
    assert main(["allocate", "--method", "qp", "--input", str(tmp_path / "missing.csv"), "--output", str(output)]) != 0
    assert "cannot read" in capsys.readouterr().err
    wrong = tmp_path / "wrong.csv"
    wrong.write_text("a,b,c\n1,2,3\n")
    assert main(["allocate", "--method", "qp", "--input", str(wrong), "--output", str(output)]) != 0
    assert "fx,fy,fz,mx,my,mz" in capsys.readouterr().err


def test_unknown_backend_is_a_clear_error(tmp_path, capsys):
    demands = tmp_path / "d.csv"
    write_demands(demands, GOOD)
    code = main(["allocate", "--method", "qp", "--backend", "nope", "--input", str(demands),
                 "--output", str(tmp_path / "o.csv")])
    assert code != 0 and "available" in capsys.readouterr().err


def test_empty_file_body_gives_a_header_only(tmp_path):
    demands, output = tmp_path / "d.csv", tmp_path / "o.csv"
    demands.write_text("fx,fy,fz,mx,my,mz\n")
    assert main(["allocate", "--method", "pinv", "--input", str(demands), "--output", str(output)]) == 0
    records, header = read(output)
    assert records == [] and header[:len(CONTRACT)] == CONTRACT
