"""Campaigns: spec validation, a small Dask campaign (2 workers) and what its table, report, resume and replay say,
and the fault tests (a flight that raises, a worker killed mid-campaign, the client killed and resumed).

The campaign flies 1 s of ``circle`` with the PID under ``ideal`` conditions: 4 seeds x 2 allocators x 2 wind
forces. Its seeds are chosen so that the sampled ``mass_error`` of seed 32 is below -1 (an impossible
vehicle: that flight raises) while the others are within 9 % of nominal; the test checks that draw first.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import psutil
import pyarrow.dataset as ds
import pytest

import flexbee_opt
from flexbee_opt.campaign import RunOptions, SpecError, load_spec, parse_spec, run_campaign
from flexbee_opt.campaign.flight import STATUS_ERROR, STATUS_OK, check_conditions, simulate_takes_conditions
from flexbee_opt.campaign.overrides import turbulence_available
from flexbee_opt.campaign.replay import replay_row
from flexbee_opt.campaign.report import write_report
from flexbee_opt.campaign.runner import DASK_LOG_LENGTH, check_runnable, missing_flights
from flexbee_opt.campaign.spec import FlightKey, tomllib
from flexbee_opt.campaign.stats import ratio_ci, wilson
from flexbee_opt.campaign.store import KEY_COLUMNS, TIMING_COLUMNS, FolderLock, StoreError, read_results
from flexbee_opt.cli import main
from flexbee_opt.metrics import FlightMetrics, compute_metrics
from flexbee_opt.simulation import read_csv, simulate

ROOT = Path(flexbee_opt.__file__).resolve().parents[1]
SPEC = textwrap.dedent("""\
    scenarios = ["circle"]
    controllers = ["pid"]
    allocators = ["pinv", "qp"]
    conditions = ["ideal"]
    seeds = {start = 31, count = 4}
    duration = 1.0
    [sweep]
    wind_force_x = [0.0, 1.0]
    wind_force_y = [0.0]
    [parameters]
    mass_error = {distribution = "uniform", low = -1.6, high = 0.1}
    """)
FAILING_SEED = 32
WORKERS = 2


def write_spec(folder: Path, text: str = SPEC) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "spec.toml"
    path.write_text(text)
    return path


def cli(*args: str, **popen) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "flexbee_opt", "campaign", *args], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def comparable(table) -> list[dict]:
    """Rows without the columns that differ between two runs of the same flights."""
    return table.drop_columns([c for c in TIMING_COLUMNS if c in table.column_names]).to_pylist()


def assert_same_flights(rows: list[dict], reference: list[dict]) -> None:
    """The same flights in the same order with the same results: every key and text equal, every number equal to
    round-off (1e-9 relative: a flight whose compiled plant or EKF kernel could not be built, e.g. by a race on
    an empty cache, runs the reference method, equal to 1e-11 m, not bit for bit; docs/flight-cost.md)."""
    assert len(rows) == len(reference)
    for row, expected in zip(rows, reference):
        assert row.keys() == expected.keys()
        for name, value in expected.items():
            if isinstance(value, float) and isinstance(row[name], float):
                assert row[name] == pytest.approx(value, rel=1e-9, abs=1e-12), (name, row, expected)
            else:
                assert row[name] == value, (name, row, expected)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    folder = tmp_path_factory.mktemp("campaign")
    spec_path = write_spec(folder)
    spec = load_spec(spec_path)
    draws = {seed: dict(spec.sampled_parameters(seed))["mass_error"] for seed in spec.seeds.seeds}
    assert draws[FAILING_SEED] < -1 and all(abs(v) < 0.09 for s, v in draws.items() if s != FAILING_SEED)
    out = folder / "out"
    # a window of 5 flights in flight: results come back while most flights are still to submit
    summary = run_campaign(spec, out, RunOptions(workers=WORKERS, flush_rows=3, progress=False, window=5))
    return spec, out, summary


# --------------------------------------------------------------------------------------------------- spec
@pytest.mark.parametrize("line, named", [
    ('colour = "red"', "colour"),
    ('controllers = ["pid", "lqr"]', "controllers"),
    ('allocators = ["pinv", "magic"]', "allocators"),
    ('conditions = ["mars"]', "conditions"),
    ("seeds = 0", "seeds"),
    ('seeds = {start = -1, count = 3}', "seeds.start"),
    ("duration = -2.0", "duration"),
    ("[sweep]\ngust = [1.0]", "gust"),
    ("[sweep]\nmass_error = [-1.5]", "mass_error"),
    ("[sweep]\nmass_error = []", "sweep.mass_error"),
    ('[parameters]\nmass_error = {distribution = "cauchy", loc = 0.0}', "parameters.mass_error"),
    ('[parameters]\nmass_error = {distribution = "uniform", low = 0.1, high = 0.0}', "parameters.mass_error"),
    ("[nmpc]\ncompiled = 1", "nmpc.compiled"),
])
def test_spec_errors_name_the_bad_key(tmp_path, line, named):
    base = {key: value for key, value in (row.split(" = ", 1) for row in SPEC.splitlines()[:6])}
    key = line.split(" ", 1)[0]
    lines = [f"{k} = {v}" for k, v in base.items() if k != key] + [line]
    with pytest.raises(SpecError, match=named.replace(".", r"\.")):
        load_spec(write_spec(tmp_path, "\n".join(lines) + "\n"))


def test_spec_flights_keys_and_draws(tmp_path):
    spec = load_spec(write_spec(tmp_path, SPEC + "[outcome]\nsuccess_position_error_m = 0.1\n"))
    flights = spec.flights()
    assert len(flights) == 1 * 1 * 2 * 1 * 4 * 2 and len(set(flights)) == len(flights)
    assert flights[0] == FlightKey("circle", "pid", "pinv", "ideal", 31, (("wind_force_x", 0.0), ("wind_force_y", 0.0)))
    order = spec.submission_order()
    assert sorted(order, key=flights.index) == flights and [k.seed for k in order] == sorted(k.seed for k in order)
    assert spec.outcome.success_position_error_m == 0.1
    # the spec survives its own TOML copy (what --resume compares)
    assert parse_spec(tomllib.loads(spec.to_toml()), base_dir=tmp_path) == spec
    # a draw depends on the seed alone: the same vehicle whichever controller or allocator flies it
    values = np.array([dict(spec.sampled_parameters(seed))["mass_error"] for seed in range(4000)])
    assert values.min() >= -1.6 and values.max() < 0.1
    assert abs(values.mean() - (-0.75)) < 0.03 and abs(values.std() - 1.7 / 12 ** 0.5) < 0.02


def test_scenario_paths_resolve_against_the_spec_file(tmp_path):
    (tmp_path / "flights").mkdir()
    shutil.copy(ROOT / "problems" / "circle.toml", tmp_path / "flights" / "my_circle.toml")
    spec = load_spec(write_spec(tmp_path, SPEC.replace('["circle"]', '["flights/my_circle.toml"]')))
    assert spec.scenarios == (str(tmp_path / "flights" / "my_circle.toml"),)
    with pytest.raises(SpecError, match="'scenarios'.*nowhere.toml"):
        load_spec(write_spec(tmp_path, SPEC.replace('["circle"]', '["nowhere.toml"]')))


def test_conditions_and_turbulence_refused_only_where_unavailable(tmp_path):
    lab = load_spec(write_spec(tmp_path, SPEC.replace('conditions = ["ideal"]', 'conditions = ["ideal", "lab"]')))
    if simulate_takes_conditions():
        check_runnable(lab)
    else:
        with pytest.raises(SpecError, match="'conditions'.*'lab'"):
            check_runnable(lab)
        check_conditions("ideal")
    windy = SPEC.replace("wind_force_x = [0.0, 1.0]", "w20_kt = [0.0, 15.0]")
    if turbulence_available():
        with pytest.raises(SpecError, match="w20_kt.*'ideal'"):  # ideal has no wind and no drag to feel it
            check_runnable(load_spec(write_spec(tmp_path, windy)))
        with pytest.raises(SpecError, match="w20_kt = 15 under conditions 'lab'.*mean wind"):  # Dryden needs one
            check_runnable(load_spec(write_spec(tmp_path, windy.replace('["ideal"]', '["lab"]'))))
        check_runnable(load_spec(write_spec(tmp_path, windy.replace('["ideal"]', '["outdoor"]'))))
    else:
        with pytest.raises(SpecError, match="w20_kt"):
            load_spec(write_spec(tmp_path, windy))
        load_spec(write_spec(tmp_path, windy.replace("[0.0, 15.0]", "[0.0]")))


@pytest.mark.skipif(not turbulence_available(), reason="needs the realistic conditions' Dryden model")
def test_turbulence_sweep_reaches_the_flight(tmp_path):
    """w20_kt sets the Dryden intensity of the flight conditions: the same outdoor flight (same seed: same sensor
    noise, vehicle and mean wind) with 30 kt turbulence feels a varying wind and flies another path than with
    the turbulence off (the preset's gust comes at 5 s, after these 2 s)."""
    from flexbee_opt.campaign.flight import fly_log

    text = SPEC.replace('["ideal"]', '["outdoor"]').replace("wind_force_x = [0.0, 1.0]", "w20_kt = [0.0, 30.0]")
    spec = load_spec(write_spec(tmp_path, text.replace("duration = 1.0", "duration = 2.0").split("[parameters]")[0]))
    check_runnable(spec)
    calm, gusty = (fly_log(spec, FlightKey("circle", "pid", "pinv", "outdoor", 3, (("w20_kt", w),
                                                                                  ("wind_force_y", 0.0))))
                   for w in (0.0, 30.0))
    assert np.ptp(calm.conditions_log.wind, axis=0).max() < 1e-12  # the mean wind alone: constant
    assert np.std(gusty.conditions_log.wind[:, 0]) > 0.1
    # the turbulence reaches the plant (through the drag): the same seed flies another path
    assert np.abs(gusty.position - calm.position).max() > 1e-3


# --------------------------------------------------------------------------------------------------- run
def test_table_one_row_per_flight_with_every_metric(campaign):
    spec, out, summary = campaign
    assert (summary.flights, summary.flown, summary.already_stored, summary.raised) == (16, 16, 0, 4)
    table = ds.dataset(out).to_table()  # what a user reads: results only
    assert table.num_rows == 16
    assert table.column_names[:5] == list(KEY_COLUMNS)
    assert table.column_names[5:8] == ["wind_force_x", "wind_force_y", "mass_error"]
    metrics = set(FlightMetrics.__dataclass_fields__) - set(KEY_COLUMNS)
    assert metrics <= set(table.column_names)
    assert {"flight_wall_time_s", "status", "error", "package_version", "git_commit", "casadi_version",
            "daqp_version"} <= set(table.column_names)
    assert all(p.name.startswith(("part-", "_", ".")) for p in out.iterdir())
    keys = {(r["allocator"], r["seed"], r["wind_force_x"]) for r in table.to_pylist()}
    assert len(keys) == 16


def test_flight_that_raises_is_recorded_with_its_error(campaign):
    spec, out, _ = campaign
    rows = read_results(out, spec).to_pylist()
    failed = [r for r in rows if r["status"] == STATUS_ERROR]
    assert {r["seed"] for r in failed} == {FAILING_SEED} and len(failed) == 4
    assert all("mass_error" in r["error"] and "> -1" in r["error"] and r["rmse_position_m"] is None for r in failed)
    assert all(r["error"] is None for r in rows if r["status"] == STATUS_OK)


def test_stored_metrics_are_those_of_the_same_flight_flown_here(campaign):
    spec, out, _ = campaign
    row = read_results(out, spec).to_pylist()[3]  # pinv, wind 0, seed 34
    assert (row["allocator"], row["seed"], row["wind_force_x"]) == ("pinv", 34, 0.0)
    from flexbee_opt.campaign.flight import flight_scenario

    calm = (("wind_force_x", 0.0), ("wind_force_y", 0.0))
    scenario, _ = flight_scenario(spec, FlightKey("circle", "pid", "pinv", "ideal", 34, calm))
    assert scenario.disturbance.mass_scale == pytest.approx(1 + row["mass_error"], rel=1e-15)
    direct = compute_metrics(simulate(scenario, "pid", allocator="pinv", duration=1.0, conditions="ideal", seed=34))
    assert row["rmse_position_m"] == direct.rmse_position_m
    assert row["max_attitude_error_deg"] == direct.max_attitude_error_deg


def test_physics_in_the_table(campaign):
    spec, out, _ = campaign
    rows = [r for r in read_results(out, spec).to_pylist() if r["status"] == STATUS_OK]
    by = {(r["allocator"], r["seed"], r["wind_force_x"]): r for r in rows}
    for (allocator, seed, wind), row in by.items():
        if wind == 0.0:
            windy = by[(allocator, seed, 1.0)]
            # a 1 N east wind the model does not know pushes the vehicle off the circle, not up or down
            assert windy["rmse_position_m"] > row["rmse_position_m"] + 0.005
            assert windy["max_altitude_error_m"] == pytest.approx(row["max_altitude_error_m"], rel=0.05)
            # within its limits the qp allocator gives the pinv's answer: the same flight
            assert by[("qp", seed, wind)]["rmse_position_m"] == pytest.approx(row["rmse_position_m"], rel=1e-9)
    # the altitude loop is linear in a small mass error: the same altitude error per unit of mass error
    calm = [by[("pinv", seed, 0.0)] for seed in (33, 34)]
    per_unit = [row["max_altitude_error_m"] / abs(row["mass_error"]) for row in calm]
    assert per_unit[0] == pytest.approx(per_unit[1], rel=0.05)


def test_report_cells_comparisons_and_figures(campaign, tmp_path):
    spec, out, _ = campaign
    written = write_report(out, resamples=500)
    names = {p.name for p in written}
    assert {"report.md", "report.json", "cells.csv", "comparisons.csv", "cdf_rmse_position_m.png",
            "heatmap_rmse_position_m.png"} <= names
    report = (out / "_report" / "report.md").read_text()
    assert "16 of 16 flights stored; 4 raised." in report
    assert "25 % [" in report  # 1 of 4 seeds raised in every cell: its crash rate
    # pinv vs qp: the same flights, ratio 1 -> "no difference shown"
    lines = [line for line in report.splitlines() if "pinv vs qp | rmse_position_m" in line]
    assert len(lines) == 2 and all("| 3 | 1 | [1, 1] | no difference shown" in line for line in lines)
    assert "mass_error" in report and "Flights that raised" in report
    assert ds.dataset(out).to_table().num_rows == 16  # the report folder is not read as results
    # the README's tables of the same flights: qp against the reference pinv, which it equals away from the limits
    tables = (out / "_report" / "tables.md").read_text()
    same = "`qp`'s median position RMSE equals `pinv`'s (the same value on every seed: identical flights, no difference"
    assert tables.count(same) == 2 and "over 3 paired seeds, 1 seed left out where a flight raised" in tables


def test_resume_of_a_finished_campaign_flies_nothing(campaign):
    spec, out, _ = campaign
    before = read_results(out, spec)
    files = sorted(p.name for p in out.glob("part-*"))
    summary = run_campaign(spec, out, RunOptions(workers=WORKERS, resume=True, progress=False))
    assert (summary.flown, summary.already_stored, summary.workers) == (0, 16, 0)
    assert sorted(p.name for p in out.glob("part-*")) == files
    assert read_results(out, spec).equals(before)
    with pytest.raises(StoreError, match="--resume"):
        run_campaign(spec, out, RunOptions(workers=WORKERS, progress=False))
    changed = load_spec(write_spec(out.parent / "other", SPEC.replace("count = 4", "count = 5")))
    with pytest.raises(StoreError, match="seeds"):
        run_campaign(changed, out, RunOptions(workers=WORKERS, resume=True, progress=False))


def test_replay_gives_the_same_log(campaign, tmp_path):
    spec, out, _ = campaign
    row = 12  # qp, wind 1 N, seed 31
    outcome = replay_row(out, row, tmp_path / "a", figures=False)
    assert outcome.key == FlightKey("circle", "pid", "qp", "ideal", 31, (("wind_force_x", 1.0), ("wind_force_y", 0.0)))
    assert outcome.differences == ()
    replay_row(out, row, tmp_path / "b", figures=False)
    first, second = read_csv(tmp_path / "a" / "log.csv"), read_csv(tmp_path / "b" / "log.csv")
    assert np.array_equal(first.state, second.state) and np.array_equal(first.commands, second.commands)
    assert first.status == second.status
    with pytest.raises(ValueError, match="already holds"):
        replay_row(out, row, tmp_path / "a", figures=False)


# --------------------------------------------------------------------------------------------------- faults
def wait_for_rows(out: Path, process: subprocess.Popen, timeout: float = 60.0) -> int:
    """Wait until the running campaign has written a part file; return the rows stored then."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if list(out.glob("part-*.parquet")):
            return ds.dataset(out).count_rows()
        if process.poll() is not None:
            raise AssertionError(f"campaign ended before writing a row: {process.communicate()}")
        time.sleep(0.05)
    raise AssertionError("no row written in time")


def worker_processes(client_pid: int) -> list[psutil.Process]:
    return [p for p in psutil.Process(client_pid).children(recursive=True)
            if "spawn_main" in " ".join(p.cmdline()) and "resource_tracker" not in " ".join(p.cmdline())]


def test_killed_worker_has_its_flights_rerun(tmp_path):
    spec_path = write_spec(tmp_path)
    out = tmp_path / "out"
    process = cli("run", str(spec_path), "--out", str(out), "--workers", "2", "--flush-rows", "2", "--no-progress")
    try:
        stored = wait_for_rows(out, process)
        workers = worker_processes(process.pid)
        assert len(workers) == 2 and stored < 16
        workers[0].send_signal(signal.SIGKILL)
        stdout, stderr = process.communicate(timeout=120)
    finally:
        process.kill()
    assert process.returncode == 0, stderr
    table = read_results(out, load_spec(out / "_spec.toml"))
    keys = [(r["allocator"], r["seed"], r["wind_force_x"]) for r in table.to_pylist()]
    assert len(keys) == len(set(keys)) == 16
    assert sorted(set(table.column("status").to_pylist())) == [STATUS_ERROR, STATUS_OK]
    assert {r["seed"] for r in table.to_pylist() if r["status"] == STATUS_ERROR} == {FAILING_SEED}


def test_killed_client_then_resume_gives_the_same_table(campaign, tmp_path):
    spec, reference, _ = campaign
    spec_path = write_spec(tmp_path)
    out = tmp_path / "out"
    process = cli("run", str(spec_path), "--out", str(out), "--workers", "2", "--flush-rows", "2", "--no-progress",
                  start_new_session=True)
    try:
        stored = wait_for_rows(out, process)
        os.killpg(process.pid, signal.SIGKILL)  # the client and its workers, at once
        process.wait(timeout=30)
    finally:
        process.kill()
    assert 0 < stored < 16
    summary = run_campaign(spec, out, RunOptions(workers=WORKERS, resume=True, progress=False))
    assert summary.already_stored >= stored and summary.already_stored + summary.flown == 16
    assert_same_flights(comparable(read_results(out, spec)), comparable(read_results(reference, spec)))


def test_retry_failed_removes_only_the_error_rows(campaign, tmp_path):
    spec, out, _ = campaign
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    missing, stored, retried = missing_flights(copy, spec, RunOptions(resume=True, retry_failed=True))
    assert retried == 4 and stored == 12 and {k.seed for k in missing} == {FAILING_SEED} and len(missing) == 4
    assert ds.dataset(copy).count_rows() == 12
    assert missing_flights(out, spec, RunOptions(resume=True))[0] == []  # without the flag nothing is missing


def test_cli_report_replay_and_a_bad_spec(campaign, tmp_path, capsys):
    spec, out, _ = campaign
    assert main(["campaign", "report", str(out), "--resamples", "200"]) == 0
    assert main(["campaign", "replay", str(out), "--row", "0", "--out", str(tmp_path / "run"), "--no-figures"]) == 0
    assert "metrics match the stored row" in capsys.readouterr().out
    assert main(["campaign", "replay", str(out), "--row", "16", "--out", str(tmp_path / "x")]) == 2
    bad = write_spec(tmp_path, SPEC.replace('["pid"]', '["pid", "lqr"]'))
    assert main(["campaign", "run", str(bad), "--out", str(tmp_path / "never")]) == 2
    assert "'controllers'" in capsys.readouterr().err and not (tmp_path / "never").exists()


def test_a_second_run_on_the_same_folder_is_refused(campaign):
    spec, out, _ = campaign
    with FolderLock(out):
        with pytest.raises(StoreError, match="another run"):
            run_campaign(spec, out, RunOptions(resume=True, progress=False))
    assert run_campaign(spec, out, RunOptions(resume=True, progress=False)).flown == 0  # released


def test_scheduler_address_sends_the_flights_to_that_cluster(tmp_path):
    """An NMPC and a PID flight under two allocators on a cluster given by its address: the NMPC's cache is
    warmed there, and the report counts the NMPC flight once (its fallback never ran: one flight, not two)."""
    from distributed import LocalCluster

    text = SPEC.replace("count = 4", "count = 1").replace("[0.0, 1.0]", "[0.0]").replace('["pid"]', '["pid", "nmpc"]')
    spec = load_spec(write_spec(tmp_path, text))
    assert len(spec.flights()) == 4
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        summary = run_campaign(spec, tmp_path / "out", RunOptions(scheduler=cluster.scheduler_address,
                                                                  progress=False))
        assert summary.workers == 1 and summary.flown == 4
        assert "flexbee-flight" in cluster.scheduler.task_prefixes  # the flights went through that scheduler
    rows = read_results(tmp_path / "out", spec).to_pylist()
    assert [r["status"] for r in rows] == [STATUS_OK] * 4
    nmpc = [r for r in rows if r["controller"] == "nmpc"]
    assert [r["steps_fallback"] for r in nmpc] == [0, 0] and nmpc[0]["rmse_position_m"] == nmpc[1]["rmse_position_m"]
    write_report(tmp_path / "out", resamples=200)
    report = (tmp_path / "out" / "_report" / "report.md").read_text()
    assert "so they are 1 flight, not 2" in report and "agree exactly" in report


def test_own_cluster_keeps_dask_logs_bounded_and_reports_each_flight(tmp_path):
    """The local scheduler lives in the client process: the logs of its comms (each batch of tasks sent) must be
    bounded by DASK_LOG_LENGTH, not Dask's 1000, for the client's memory to be flat (flexbee bench campaign).
    Checked from inside the run (on_flight_done), where the run's own client and cluster exist."""
    from distributed import default_client

    text = SPEC.replace("count = 4", "count = 3").replace('["pinv", "qp"]', '["pinv"]').replace("[0.0, 1.0]", "[0.0]")
    spec = load_spec(write_spec(tmp_path, text))
    seen: list[tuple[int, list[int | None]]] = []

    def look(done: int) -> None:
        client = default_client()
        scheduler = client.cluster.scheduler
        logs = [comm.recent_message_log for comm in scheduler.stream_comms.values()]
        logs += [scheduler.transition_log, client.scheduler_comm.recent_message_log]
        seen.append((done, [log.maxlen for log in logs]))

    summary = run_campaign(spec, tmp_path / "out", RunOptions(workers=1, progress=False, on_flight_done=look))
    assert summary.flown == 3
    assert [done for done, _ in seen] == [1, 2, 3]
    assert all(maxlens == [DASK_LOG_LENGTH] * 3 for _, maxlens in seen), seen


# --------------------------------------------------------------------------------------------------- statistics
def test_wilson_interval_closed_form():
    rate = wilson(0, 3)  # no success in 3: the Wilson upper bound is z^2 / (n + z^2)
    z2 = 1.959963984540054 ** 2
    assert rate.ci.low == pytest.approx(0.0, abs=1e-12) and rate.ci.high == pytest.approx(z2 / (3 + z2), rel=1e-9)


def test_paired_ratio_ci_finds_a_real_ratio_and_shows_none_where_there_is_none():
    rng = np.random.default_rng(7)
    a = rng.lognormal(0.0, 0.5, 400)
    b = 1.5 * a * rng.lognormal(0.0, 0.05, 400)  # the same seeds flown 1.5x worse
    ratio, ci = ratio_ci(a, b, np.random.default_rng(0), 1000)
    assert ci.contains(1 / 1.5) and not ci.contains(1.0) and ratio == pytest.approx(1 / 1.5, rel=0.03)
    independent = rng.lognormal(0.0, 0.5, 400)  # same distribution, unrelated draws
    _, ci_same = ratio_ci(a, independent, np.random.default_rng(0), 1000)
    assert ci_same.contains(1.0)


@pytest.mark.parametrize("path", sorted((ROOT / "benchmarks").glob("campaign*.toml")), ids=lambda p: p.name)
def test_shipped_campaign_specs_are_valid(path):
    spec = load_spec(path)
    assert len(spec.flights()) == len(set(spec.flights())) > 0


def test_a_lab_flight_replays_as_flexbee_simulate_flies_it(tmp_path):
    """Conditions plug in by name: a ``lab`` row (sensors, EKF, delays, vehicle draw from the seed) replays to
    the log ``simulate(..., conditions="lab", seed=5)`` gives, and its estimator figures are in the table."""
    from distributed import Client, LocalCluster

    from flexbee_opt.simulation import write_csv

    text = SPEC.replace('["ideal"]', '["lab"]').replace("start = 31, count = 4", "start = 5, count = 1")
    text = text.replace('["pinv", "qp"]', '["pinv"]').replace("[0.0, 1.0]", "[0.0]").split("[parameters]")[0]
    spec = load_spec(write_spec(tmp_path, text))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        run_campaign(spec, tmp_path / "out", RunOptions(progress=False), client=client)
    row = read_results(tmp_path / "out", spec).to_pylist()[0]
    assert row["status"] == STATUS_OK and row["conditions"] == "lab" and row["seed"] == 5
    assert 0 < json.loads(row["estimator"])["estimate_rms_position_m"] < 0.01  # mocap-aided EKF: millimetres
    replay_row(tmp_path / "out", 0, tmp_path / "replay", figures=False)
    write_csv(simulate("circle", "pid", duration=1.0, conditions="lab", seed=5), tmp_path / "direct.csv")
    with open(tmp_path / "replay" / "log.csv") as a, open(tmp_path / "direct.csv") as b:
        replayed, direct = list(csv.DictReader(a)), list(csv.DictReader(b))
    assert len(replayed) == len(direct) == 50
    assert {k for r, d in zip(replayed, direct) for k in r if r[k] != d[k]} <= {"solve_time_ms"}
