"""`flexbee bench conditions`: its rows are the flights simulate() gives (no benchmark run here)."""

import pytest

from flexbee_opt.bench.conditions import ConditionsRun, fly, markdown
from flexbee_opt.metrics import compute_metrics
from flexbee_opt.simulation import simulate


def test_a_row_is_the_metrics_of_the_same_seeded_flight():
    row = fly("circle", "lab", "pid", 3, duration=0.6)
    log = simulate("circle", "pid", conditions="lab", seed=3, duration=0.6)
    metrics = compute_metrics(log)
    assert row.rmse_position_m == metrics.rmse_position_m  # same seed, same flight, bit for bit
    assert row.estimate_rms_position_m == metrics.estimator["estimate_rms_position_m"] > 0
    assert (row.conditions, row.seed, row.failure) == ("lab", 3, "")


def test_told_rows_are_labelled_and_the_table_says_what_was_not_flown():
    told = fly("fan_degraded", "lab", "pid", 0, allocator="qp", told=True, duration=0.2)
    assert told.allocator == "qp (told)"
    skipped = ConditionsRun("perch_pipe", "lab", "nmpc", "-", 0, note="not flown: the perch has no NMPC")
    table = markdown([told, skipped], seed=0, quick=False)
    assert "| fan_degraded | lab | pid | qp (told) | 0.20 |" in table
    assert "not flown: the perch has no NMPC |" in table and table.startswith("Seed 0.")
    with pytest.raises(ValueError, match="schedules no fan fault"):
        fly("circle", "lab", "pid", 0, allocator="qp", told=True, duration=0.2)
