"""The README's campaign tables (``flexbee campaign report DIR --tables PATH``) on synthetic results with known answers.

No flight is flown: results are written through the campaign's own store (``ResultWriter``) from metrics built
so that each statement of the tables has a known truth: a paired ratio whose bootstrap CI is a known
order-statistic interval, a ratio that is exact on every resample, identical flights, NMPC flights that never
ran their fallback (one flight twice: left out of the allocator comparison), a flight that raised, too few pairs.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from flexbee_opt.campaign.flight import STATUS_ERROR, STATUS_OK, FlightResult, worker_provenance
from flexbee_opt.campaign.report import write_report
from flexbee_opt.campaign.spec import FlightKey, SpecError, load_spec, parse_spec
from flexbee_opt.campaign.stats import FlightTable, outcomes
from flexbee_opt.campaign.store import SPEC_FILE, ResultWriter, read_results
from flexbee_opt.cli import main
from flexbee_opt.metrics import FlightMetrics, SolveTimes

SEEDS = 200
#: NMPC fallback ran (under both allocators) on every 4th seed; qp then flies 10 % better than pinv
FALLBACK_EVERY = 4
PID_RMSE = 0.01  # m, every PID flight: the reference's median is fixed, so the ratio's CI is the NMPC median's
RAISED_SEED = 7  # the PID raises on this seed of circle under lab (both allocators)
SPEC = textwrap.dedent(f"""\
    scenarios = ["circle"]
    controllers = ["pid", "nmpc"]
    allocators = ["pinv", "qp"]
    conditions = ["lab", "outdoor"]
    seeds = {SEEDS}
    """)


def nmpc_factor(conditions: str, seed: int) -> float:
    """NMPC RMSE / PID RMSE: a grid of SEEDS distinct values (shuffled over the seeds), centred on 1 under lab
    (no difference) and on 0.8 outdoors (NMPC lower)."""
    rank = np.random.default_rng(3).permutation(SEEDS)[seed]
    return (0.5 if conditions == "lab" else 0.3) + (rank + 0.5) / SEEDS


def synthetic_metrics(key: FlightKey) -> FlightMetrics | None:
    if key.controller == "pid" and key.conditions == "lab" and key.seed == RAISED_SEED:
        return None
    fallback = key.controller == "nmpc" and key.seed % FALLBACK_EVERY == 0
    rmse = PID_RMSE if key.controller == "pid" else PID_RMSE * nmpc_factor(key.conditions, key.seed)
    if fallback and key.allocator == "qp":
        rmse *= 0.9
    attitude = 2.0 if key.controller == "pid" else 4.0  # the NMPC tilts exactly twice as far
    cost = 0.05 if key.controller == "pid" else 0.5
    return FlightMetrics(
        scenario=key.scenario, controller=key.controller, allocator=key.allocator, duration_s=10.0, steps=500,
        rmse_position_m=rmse, max_position_error_m=3 * rmse, max_attitude_error_deg=attitude,
        max_altitude_error_m=rmse, max_altitude_error_after_switch_m=None,
        solve_time_ms=SolveTimes(0.1, 0.2, 0.3), steps_not_ok=3 if fallback else 0,
        steps_fallback=3 if fallback else 0, steps_saturated=0, mode_switches=[], wall_time_s=10.0 * cost,
        wall_time_per_simulated_s=cost, conditions=key.conditions, seed=key.seed)


def write_campaign(folder: Path, text: str, metrics) -> Path:
    """A results folder as `flexbee campaign run` leaves it, with ``metrics(key)`` as each flight's result."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "spec.toml").write_text(text)
    spec = load_spec(folder / "spec.toml")
    out = folder / "out"
    out.mkdir()
    (out / SPEC_FILE).write_text(spec.to_toml())
    writer = ResultWriter(out, spec, flush_rows=500)
    provenance = worker_provenance(1.5)
    for key in spec.flights():
        m = metrics(key)
        wall = 6.0 if key.controller == "pid" else 60.0  # s per flight: known worker-minutes
        writer.add(FlightResult(key, spec.sampled_parameters(key.seed), m, wall, STATUS_OK if m else STATUS_ERROR,
                                None if m else "PlantFailure: synthetic", provenance))
    writer.flush()
    return out


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tables")
    out = write_campaign(folder, SPEC, synthetic_metrics)
    write_report(out, resamples=2000, tables=folder / "campaign.md")
    data = json.loads((folder / "campaign.json").read_text())
    return folder, data, (folder / "campaign.md").read_text()


def comparison(data: dict, factor: str, a: str, context: str) -> dict:
    found = [c for c in data["comparisons"] if c["factor"] == factor and c["a"] == a and c["context"] == context]
    assert len(found) == 1, [c["context"] for c in data["comparisons"]]
    return found[0]


def test_ratio_ci_is_the_order_statistic_interval_of_the_median(tables):
    """With the reference's RMSE the same on every seed, the ratio of medians is the NMPC's median in units of it,
    and its paired bootstrap CI is the bootstrap CI of a median: close to the distribution-free interval of the
    median from order statistics (ranks n/2 -+ 1.96 sqrt(n)/2 of the sorted values)."""
    _, data, _ = tables
    for conditions, context in (("lab", "circle */pinv lab"), ("outdoor", "circle */pinv outdoor")):
        c = comparison(data, "controller", "nmpc", context)["metrics"]["rmse_position_m"]
        seeds = [s for s in range(SEEDS) if not (conditions == "lab" and s == RAISED_SEED)]
        factors = np.sort([nmpc_factor(conditions, s) for s in seeds])
        n = len(factors)
        assert c["pairs"] == n and c["ratio"] == pytest.approx(np.median(factors), rel=1e-12)
        low_rank = int(stats.binom.ppf(0.025, n, 0.5))  # the exact binomial interval of the median
        high_rank = int(stats.binom.ppf(0.975, n, 0.5))
        step = 1.0 / SEEDS  # the grid's spacing: one rank
        assert c["ci"]["low"] == pytest.approx(factors[low_rank], abs=3 * step)
        assert c["ci"]["high"] == pytest.approx(factors[high_rank], abs=3 * step)


def test_no_difference_shown_exactly_where_the_ci_contains_one(tables):
    _, data, text = tables
    lab = comparison(data, "controller", "nmpc", "circle */pinv lab")
    outdoor = comparison(data, "controller", "nmpc", "circle */pinv outdoor")
    lab_rmse, outdoor_rmse = lab["metrics"]["rmse_position_m"], outdoor["metrics"]["rmse_position_m"]
    assert lab_rmse["ci"]["low"] < 1.0 < lab_rmse["ci"]["high"] and lab_rmse["verdict"] == "no difference shown"
    assert outdoor_rmse["ci"]["high"] < 1.0 and outdoor_rmse["verdict"] == "NMPC lower"
    assert "NMPC's median position RMSE is" in lab["sentence"] and "no difference shown" in lab["sentence"]
    assert f"over {SEEDS - 1} paired seeds, 1 seed left out where a flight raised" in lab["sentence"]
    assert f"over {SEEDS} paired seeds:" in outdoor["sentence"]
    # the attitude is exactly twice the PID's on every seed: every resample gives 2, the CI is [2, 2]
    attitude = outdoor["metrics"]["max_attitude_error_deg"]
    assert attitude["ratio"] == attitude["ci"]["low"] == attitude["ci"]["high"] == pytest.approx(2.0, rel=1e-12)
    assert attitude["verdict"] == "PID lower" and "is 2x the PID's (95 % CI 2 to 2: PID lower)" in outdoor["sentence"]
    assert lab["sentence"] in text and outdoor["sentence"] in text


def test_allocator_comparison_leaves_out_the_nmpc_flights_that_are_one_flight(tables):
    _, data, text = tables
    pid = comparison(data, "allocator", "qp", "circle pid/* outdoor")
    assert pid["metrics"]["rmse_position_m"]["verdict"] == "no difference shown (identical flights)"
    nmpc = comparison(data, "allocator", "qp", "circle nmpc/* outdoor")
    ran = SEEDS // FALLBACK_EVERY
    assert (nmpc["same_flight"], nmpc["metrics"]["rmse_position_m"]["pairs"]) == (SEEDS - ran, ran)
    # only the seeds where the fallback ran: there qp is exactly 0.9x pinv; the identical others would pull it to 1
    rmse = nmpc["metrics"]["rmse_position_m"]
    assert rmse["ratio"] == pytest.approx(0.9, rel=1e-12) and rmse["ci"]["high"] == pytest.approx(0.9, rel=1e-12)
    assert rmse["verdict"] == "`qp` lower"
    assert (f"over the {ran} seeds where the PID fallback ran under either allocator (the other {SEEDS - ran} fly "
            f"the same NMPC flight under both and are left out)") in nmpc["sentence"]
    assert "`qp`'s median position RMSE is 0.9x `pinv`'s" in nmpc["sentence"]
    assert "qp / pinv" in text and "pinv / qp" not in text  # the reference allocator is the denominator


def test_cells_rates_and_cost(tables):
    _, data, text = tables
    cells = {c["cell"]: c for c in data["cells"]}
    nmpc = cells["circle nmpc/qp outdoor"]
    ran = SEEDS // FALLBACK_EVERY
    assert (nmpc["fallback"]["count"], nmpc["fallback"]["of"]) == (ran, SEEDS)
    low, high = stats.binomtest(ran, SEEDS).proportion_ci(method="wilson")
    assert nmpc["fallback"]["ci"] == pytest.approx([low, high], rel=1e-9)
    pid_lab = cells["circle pid/pinv lab"]
    assert pid_lab["fallback"] is None and pid_lab["crash"]["count"] == 1  # the flight that raised
    assert pid_lab["cost"]["worker_minutes"] == pytest.approx(SEEDS * 6.0 / 60)
    assert nmpc["cost"]["wall_per_simulated_median"] == pytest.approx(0.5)
    assert nmpc["cost"]["load_median"] == pytest.approx(1.5)
    assert "| nmpc | outdoor | 400 | 0.5 / 0.5 |" in text  # the flight cost per controller, both allocators pooled


def test_too_few_pairs_decide_nothing_but_identical_flights_still_do(tmp_path):
    text = SPEC.replace(f"seeds = {SEEDS}", "seeds = 5").replace('["lab", "outdoor"]', '["lab"]')
    out = write_campaign(tmp_path, text, synthetic_metrics)
    write_report(out, resamples=200)
    data = json.loads((out / "_report" / "tables.json").read_text())
    attitude = comparison(data, "controller", "nmpc", "circle */pinv lab")["metrics"]["max_attitude_error_deg"]
    assert attitude["ci"]["low"] == pytest.approx(2.0) and attitude["verdict"].startswith("too few pairs")
    pid = comparison(data, "allocator", "qp", "circle pid/* lab")["metrics"]["rmse_position_m"]
    assert pid["verdict"] == "no difference shown (identical flights)"
    nmpc = comparison(data, "controller", "nmpc", "circle */pinv lab")["metrics"]["rmse_position_m"]
    assert nmpc["ci"]["low"] < 1.0 < nmpc["ci"]["high"] and nmpc["verdict"] == "no difference shown (too few pairs)"


def test_scenario_outcome_thresholds(tmp_path):
    """A step reference's max error includes the step: [outcome.NAME] gives that scenario its own thresholds."""
    text = textwrap.dedent("""\
        scenarios = ["saturation_steps", "circle"]
        controllers = ["pid"]
        allocators = ["pinv"]
        conditions = ["lab"]
        seeds = 3
        [outcome.saturation_steps]
        success_position_error_m = 1.66
        crash_position_error_m = 3.41
        """)

    def metrics(key):
        m = synthetic_metrics(key)
        return FlightMetrics(**{**m.to_dict(), "solve_time_ms": m.solve_time_ms, "max_position_error_m": 1.5})

    out = write_campaign(tmp_path, text, metrics)
    spec = load_spec(out / SPEC_FILE)  # the stored copy keeps the scenario's thresholds
    assert spec.outcome_for(spec.scenarios[0]).success_position_error_m == 1.66
    assert spec.outcome_for(spec.scenarios[0]).success_attitude_error_deg == 30.0  # inherited
    flights = FlightTable(read_results(out, spec), spec)
    success, crash, _ = outcomes(flights)
    steps = np.array([k.scenario == "saturation_steps" for k in flights.keys])
    assert success[steps].all() and not success[~steps].any() and not crash.any()
    with pytest.raises(SpecError, match="outcome.perch_pipe"):
        parse_spec({"scenarios": ["circle"], "controllers": ["pid"], "seeds": 1,
                    "outcome": {"perch_pipe": {"success_position_error_m": 1.0}}}, base_dir=tmp_path)
    with pytest.raises(SpecError, match="outcome.circle.success_position_error_m"):
        parse_spec({"scenarios": ["circle"], "controllers": ["pid"], "seeds": 1,
                    "outcome": {"circle": {"success_position_error_m": -1.0}}}, base_dir=tmp_path)


def test_cli_tables_option_checks_its_output_first(tables, tmp_path, capsys):
    folder, _, _ = tables
    out = folder / "out"
    assert main(["campaign", "report", str(out), "--tables", str(tmp_path / "missing" / "t.md")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["campaign", "report", str(out), "--tables", str(out / "t.md")]) == 2
    assert "not inside the results folder" in capsys.readouterr().err
    assert main(["campaign", "report", str(out), "--reference-allocator", "exact"]) == 2
    assert "--reference-allocator 'exact'" in capsys.readouterr().err
    assert main(["campaign", "report", str(out), "--resamples", "200", "--tables", str(tmp_path / "t.md"),
                 "--reference-allocator", "qp"]) == 0
    assert "pinv / qp" in (tmp_path / "t.md").read_text()
