"""Every benchmark is a ``flexbee bench`` target, and each ``benchmarks/*.py`` is a thin wrapper of one.

No timing asserts: the benchmarks themselves are not run here (tests/test_bench_allocation.py runs one).
"""

import ast
import importlib
import importlib.util
import inspect
import subprocess
import sys
from pathlib import Path

import pytest

from flexbee_opt.cli.bench import available_targets

ROOT = Path(__file__).resolve().parents[1]
WRAPPERS = sorted((ROOT / "benchmarks").glob("*.py"))
#: Names the issues fix as contracts (issue 10: the NMPC solver comparison and the perching benchmark).
CONTRACT_TARGETS = ("allocation", "controllers", "codegen", "codegen-routes", "nmpc-solvers", "perch")
PENDING: dict[str, str] = {}  # targets expected to land later (strict xfail); none now


def _pending(value: str):
    marks = [pytest.mark.xfail(reason=PENDING[value], strict=True)] if value in PENDING else []
    return pytest.param(value, marks=marks, id=value)


@pytest.mark.parametrize("name", [_pending(n) for n in CONTRACT_TARGETS])
def test_contract_targets_are_registered(name):
    assert name in available_targets()


@pytest.mark.parametrize("name", available_targets())
def test_each_target_lives_in_the_bench_package(name):
    """``flexbee bench NAME`` runs ``flexbee_opt.bench.<NAME with _>.main(quick, out, seed)``."""
    module = importlib.import_module(f"flexbee_opt.bench.{name.replace('-', '_')}")
    assert {"quick", "out", "seed"} <= set(inspect.signature(module.main).parameters)


def test_bench_only_scripts_left_the_allocation_package():
    for gone in ("flexbee_opt.allocation.timing", "flexbee_opt.allocation.polytope_cost"):
        assert importlib.util.find_spec(gone) is None, gone


def _wrapper_target(path: Path) -> str:
    """The NAME of ``sys.exit(main(["bench", NAME, *sys.argv[1:]]))`` under ``if __name__ == "__main__"``,
    after checking that the file holds nothing else: a docstring, imports of sys and flexbee_opt.cli.main."""
    tree = ast.parse(path.read_text())
    body = tree.body
    assert isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant), "no docstring"
    *imports, guard = body[1:]
    allowed = {("__future__", "annotations"), (None, "sys"), ("flexbee_opt.cli", "main")}
    for node in imports:
        assert isinstance(node, (ast.Import, ast.ImportFrom)), f"line {node.lineno}: logic outside the package"
        names = {(getattr(node, "module", None), alias.name) for alias in node.names}
        assert names <= allowed, f"line {node.lineno}: imports {names - allowed}"
    assert isinstance(guard, ast.If) and ast.unparse(guard.test) == "__name__ == '__main__'"
    assert len(guard.body) == 1 and not guard.orelse
    call = ast.unparse(guard.body[0])
    prefix = "sys.exit(main(['bench', '"
    assert call.startswith(prefix) and call.endswith("', *sys.argv[1:]]))"), call
    return call[len(prefix):-len("', *sys.argv[1:]]))")]


@pytest.mark.parametrize("path", [_pending(p.name) for p in WRAPPERS])
def test_each_wrapper_is_thin_and_names_a_registered_target(path):
    path = ROOT / "benchmarks" / path
    assert _wrapper_target(path) in available_targets()
    spec = importlib.util.spec_from_file_location(f"wrapper_{path.stem}", path)
    spec.loader.exec_module(importlib.util.module_from_spec(spec))  # importable, runs nothing


def test_a_wrapper_runs_its_target(tmp_path):
    """The wrapper's arguments reach ``flexbee bench NAME`` (its help names the target and its options)."""
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_nmpc_solvers.py"), "--help"],
                          capture_output=True, text=True, cwd=tmp_path, check=True)
    assert "flexbee bench nmpc-solvers" in done.stdout and "--solvers" in done.stdout


def test_bad_options_are_refused_before_anything_runs(tmp_path, capsys):
    from flexbee_opt.cli import main

    assert main(["bench", "nmpc-solvers", "--solvers", "rti", "nope", "--out", str(tmp_path)]) == 2
    error = capsys.readouterr().err
    assert "unknown solver(s) ['nope']" in error and "rti-no-lookahead" in error
    assert main(["bench", "nmpc-solvers", "--speed", "-1", "--out", str(tmp_path)]) == 2
    assert "speed must be positive" in capsys.readouterr().err
    a_file = tmp_path / "results.txt"
    a_file.write_text("the user's file\n")
    assert main(["bench", "polytope-cost", "--quick", "--out", str(a_file)]) == 2
    assert "is a file" in capsys.readouterr().err and a_file.read_text() == "the user's file\n"
    assert list(tmp_path.iterdir()) == [a_file]  # nothing written


def test_the_nmpc_benchmark_flies_problems_circle_at_the_requested_speed():
    """The circle is problems/circle.toml's (loaded, not redefined): after the ramp the reference runs
    at the requested speed on the file's radius about its centre, with centripetal acceleration v^2 / R."""
    import numpy as np

    from flexbee_opt.bench.nmpc_solvers import circle_at
    from flexbee_opt.params import FlexbeeParams
    from flexbee_opt.scenarios import load_scenario

    circle = load_scenario("circle")
    fast = circle_at(2.0)
    assert fast.source == circle.source and fast.duration == circle.duration
    trajectory = fast.trajectory(FlexbeeParams())
    for t in (circle.path.ramp_time + 0.1, 7.3):
        reference = trajectory.reference(t)
        offset = reference.position - circle.path.centre
        assert np.linalg.norm(offset) == pytest.approx(circle.path.radius)
        assert np.linalg.norm(reference.velocity) == pytest.approx(2.0)
        assert np.linalg.norm(reference.acceleration) == pytest.approx(2.0 ** 2 / circle.path.radius)
    with pytest.raises(ValueError, match="speed"):
        circle_at(0.0)
