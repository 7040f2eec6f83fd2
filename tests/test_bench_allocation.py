"""The allocation benchmark on tiny sets: every allocator scored, documented keys, physical verdicts.

No timing asserts: times are reported, never tested.
"""

import json
import math
from dataclasses import fields

import numpy as np
import pytest

from flexbee_opt.allocation import available_allocators
from flexbee_opt.analysis.demand_sets import DemandSetSizes
from flexbee_opt.bench.allocation import (
    AXES,
    VIOLATION_TOLERANCE,
    BenchConfig,
    Score,
    default_specs,
    run_benchmark,
)
from flexbee_opt.cli import main

JSON_KEYS = {"config", "allocators", "sets", "results", "timing", "slices", "claims", "environment", "seconds"}


@pytest.fixture(scope="module")
def report(tmp_path_factory, params):
    out = tmp_path_factory.mktemp("bench")
    config = BenchConfig(sizes=DemandSetSizes(box=40, boundary=6, unattainable=8), seed=0, slice_points=5)
    return run_benchmark(config, params=params, specs=default_specs(all_qp_backends=False), out=out), out


def test_qp_and_exact_are_benchmarked():
    labels = [s.label for s in default_specs()]
    assert {"pinv", "pinv-clip"} <= set(labels)
    assert "qp" in available_allocators() and "exact" in available_allocators()
    assert any(label.startswith("qp[") for label in labels) and "exact" in labels


def test_table_has_every_allocator_on_every_set(report):
    report, out = report
    markdown = (out / "allocation.md").read_text()
    for spec in report.specs:
        for demands in report.sets:
            assert f"| {spec.label} | {demands.name} |" in markdown
    assert len(report.scores) == len(report.specs) * len(report.sets)


def test_json_has_the_documented_keys(report):
    report, out = report
    data = json.loads((out / "allocation.json").read_text())
    assert set(data) == JSON_KEYS
    assert {f.name for f in fields(Score)} == set(data["results"][0])
    assert [s["name"] for s in data["sets"]] == ["box", "boundary", "unattainable"]
    for entry in data["slices"]:
        assert (out / entry["figure"]).stat().st_size > 10_000
    errors = [r["unattainable_error"] for r in data["results"] if r["unattainable_error"] is not None]
    assert errors and all(set(e) == set(AXES) for e in errors)


def test_paper_allocator_meets_every_wrench_but_breaks_limits_on_the_box(report):
    """A A+ = I: pinv's forces always meet the wrench; docs/conventions.md section 4: they break limits on much of the box.

    The mixer commands the closest feasible force where they break a limit (mixer.py), so pinv's
    commands meet the wrench at least where its forces are within the limits, and limit_violation
    still reports how far the paper's forces broke them."""
    report, _ = report
    box = report.score("pinv", "box")
    assert box.within_limits <= box.wrench_met_paper_model < 1.0
    assert box.max_violation > 0.1 and box.within_limits < 1.0
    assert report.score("pinv", "boundary").within_limits < 1.0
    clip = report.score("pinv-clip", "box")
    assert clip.max_violation <= VIOLATION_TOLERANCE and clip.met_paper_model <= box.wrench_met_paper_model


def test_constrained_allocators_never_break_a_limit(report):
    report, _ = report
    for spec in report.specs:
        if spec.name in ("qp", "exact"):
            for demands in report.sets:
                score = report.score(spec.label, demands.name)
                assert score.max_violation <= VIOLATION_TOLERANCE, (spec.label, demands.name)
                assert score.fallbacks == 0, (spec.label, demands.name)


def test_qp_meets_attainable_demands_where_pinv_breaks_limits(report):
    """In the paper model both solve, qp keeps the limits where pinv breaks them; in the exact model the
    plant flies, ``exact`` (which solves that model) meets more than qp: the fixed arm is 0.06-7 % off in moment."""
    report, _ = report
    qp = next(s.label for s in report.specs if s.name == "qp")
    assert report.score(qp, "box").met_paper_model > report.score("pinv", "box").met_paper_model
    for name in ("box", "boundary"):
        assert report.score("exact", name).met > report.score(qp, name).met
        assert report.score(qp, name).met < report.score(qp, name).met_paper_model
        assert report.score(qp, name).met <= report.score(qp, name).met_exact_model_coarse


def test_qp_keeps_moments_before_forces_on_unattainable_demands(report):
    """Priorities (moments first): qp gives up less moment than clipping after the pseudo-inverse."""
    report, _ = report
    qp = next(s.label for s in report.specs if s.name == "qp")
    error = report.score(qp, "unattainable").unattainable_error
    clip = report.score("pinv-clip", "unattainable").unattainable_error
    assert sum(error[a] for a in ("Mx", "My", "Mz")) < sum(clip[a] for a in ("Mx", "My", "Mz"))


def test_cli_runs_the_quick_allocation_target(tmp_path, capsys, monkeypatch):
    """`flexbee bench allocation --quick --out DIR` writes the results (quick sets, pinv only here)."""
    monkeypatch.setattr("flexbee_opt.bench.allocation.BenchConfig.quick",
                        classmethod(lambda cls, seed=0: cls(sizes=DemandSetSizes(8, 2, 2), seed=seed, slice_points=0)))
    monkeypatch.setattr("flexbee_opt.bench.allocation.default_specs", lambda all_qp_backends=True: default_specs()[:2])
    assert main(["bench", "allocation", "--quick", "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "allocation.json").read_text())["config"]["sizes"]["box"] == 8
    assert "| pinv | box |" in capsys.readouterr().out


def test_one_checker_one_box_one_coverage_figure(params):
    """The allocation benchmark's "met" on the box set and the coverage of the polytope-cost and codegen
    benchmarks are one figure: same demands, same verdicts, same rule. A coarse polytope (8 facets, 1 cap
    ring) misses some attainable demands, so the agreement is on a share below 1, not on a trivial 100 %."""
    from flexbee_opt.analysis.attainable import AttainabilityProblem, AttainabilitySolver
    from flexbee_opt.analysis.demand_sets import attainable_box_demands
    from flexbee_opt.bench import codegen as codegen_bench
    from flexbee_opt.bench.allocation import AllocatorSpec
    from flexbee_opt.bench.polytope_cost import coverage

    config = BenchConfig(sizes=DemandSetSizes(box=160, boundary=1, unattainable=1), seed=2, slice_points=0)
    specs = [AllocatorSpec("qp 8/1", "qp", (("facets", 8), ("cap_rings", 1))), AllocatorSpec("qp", "qp")]
    report = run_benchmark(config, params=params, specs=specs)
    attainable = attainable_box_demands(AttainabilitySolver(AttainabilityProblem.from_params(params)), 160, seed=2)
    coarse = report.score("qp 8/1", "box")
    assert coarse.attainable == len(attainable)
    assert coarse.met_paper_model == coverage(attainable, 8, 1, params) < 1.0
    assert report.score("qp", "box").met_paper_model == coverage(attainable, 16, 5, params) > coarse.met_paper_model
    assert report.score("qp", "box").met == coverage(attainable, 16, 5, params, model="exact")
    assert codegen_bench.coverage is coverage  # the codegen sweep's column is the same function


def test_polytope_cost_target_writes_its_table(tmp_path, monkeypatch):
    """`flexbee bench polytope-cost --quick`: one row per setting; the losses are the closed forms."""
    monkeypatch.setattr("flexbee_opt.bench.polytope_cost.QUICK_DEMANDS", 40)
    monkeypatch.setattr("flexbee_opt.bench.polytope_cost.SETTINGS", ((8, 1), (16, 5)))
    assert main(["bench", "polytope-cost", "--quick", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "polytope_cost.json").read_text())
    assert data["demands"] == 40 and 0 < data["attainable"] < 40
    coarse, default = data["rows"]
    assert coarse["lateral_loss"] == pytest.approx(1 - math.cos(math.pi / 8))
    assert default["rows"] == 384  # docs/allocation.md: 16 facets, 5 rings, 4 nozzles
    assert coarse["attainable_met"] <= default["attainable_met"]
    assert "| 16 | 5 | 384 |" in (tmp_path / "polytope_cost.md").read_text()


def exact_model_wrench(params, forces) -> np.ndarray:
    """Closed form of the plant's wrench (docs/conventions.md), independent of the CasADi one: each
    nozzle's arm a = s tan(alpha/2) / alpha of its force's own tilt (s/2 when straight), moment d x f
    with d = (duct centre, -a); no reaction torque (k_q = 0 in the default parameters)."""
    assert params.reaction_torque_coefficient == 0.0
    wrench = np.zeros(6)
    for i, f in enumerate(np.asarray(forces, float).reshape(4, 3)):
        psi = np.deg2rad(45.0 + 90.0 * i)
        alpha = math.atan2(math.hypot(f[0], f[1]), f[2])
        arm = params.nozzle_length * (math.tan(alpha / 2) / alpha if alpha > 1e-9 else 0.5)
        d = np.array([params.arm_length * math.cos(psi), params.arm_length * math.sin(psi), -arm])
        wrench += np.concatenate([f, np.cross(d, f)])
    return wrench


def test_benchmark_met_is_wrench_met_on_its_demands(report, params):
    """The table's "met" (exact model) and "met (paper model)" are wrench_met of each attainable demand
    against the commanded forces' wrench in that model, and within the limits: recomputed here from fresh
    allocations, with the exact model's closed form."""
    from flexbee_opt.analysis import wrench_met
    from flexbee_opt.analysis.attainable import Verdict
    from flexbee_opt.effectiveness import effectiveness_matrix_paper

    report, _ = report
    matrix = effectiveness_matrix_paper(params)
    for spec in report.specs:
        allocator = spec.build(params)
        for demands in report.sets:
            attainable = demands.wrenches[demands.mask(Verdict.ATTAINABLE)]
            if not len(attainable):
                continue
            results = [allocator.allocate(w) for w in attainable]
            within = np.array([r.limit_violation <= VIOLATION_TOLERANCE for r in results])
            exact = np.array([exact_model_wrench(params, r.forces_flat) for r in results])
            paper = np.array([matrix @ r.forces_flat for r in results])
            score = report.score(spec.label, demands.name)
            assert score.met == pytest.approx(np.mean(wrench_met(attainable, exact) & within)), spec.label
            assert score.met_paper_model == pytest.approx(np.mean(wrench_met(attainable, paper) & within)), spec.label
            assert score.met_exact_model == score.met
