"""The package as a user gets it: built into a wheel, installed elsewhere, run from another folder.

The wheel is installed without its dependencies into a temporary target (they are the ones this
interpreter already has: no download), and that target goes first on PYTHONPATH, so the run imports
the installed copy and must find the scenarios and perch problems inside it, not in this checkout.
"""

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from flexbee_opt import FlexbeeParams

REPO = Path(__file__).resolve().parents[1]


def _run(command, cwd: Path, env: dict) -> subprocess.CompletedProcess:
    result = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, f"{' '.join(map(str, command))} failed:\n{result.stdout}\n{result.stderr}"
    return result


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, dict]:
    """(target folder, environment that imports flexbee_opt from it)."""
    root = tmp_path_factory.mktemp("wheel")
    source = root / "source"  # a copy, so the build leaves no build/ or egg-info in the checkout
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, source / name)
    for name in ("flexbee_opt", "problems"):  # flexbee_opt/problems is a link to problems/: keep it one
        shutil.copytree(REPO / name, source / name, symlinks=True,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    _run([sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "-q", "-w", str(root / "dist")], source, env)
    wheels = list((root / "dist").glob("flexbee_opt-*.whl"))
    assert len(wheels) == 1, wheels
    target = root / "site"
    _run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q", "--target", str(target),
          str(wheels[0])], root, env)
    env["PYTHONPATH"] = str(target)
    return target, env


def test_the_installed_copy_finds_its_problems_inside_itself(installed, tmp_path):
    target, env = installed
    probe = ("import flexbee_opt, flexbee_opt.scenarios as s, flexbee_opt.perching.problem as p; "
             "print(flexbee_opt.__file__); print(p.perch_scenario_path('perch_pipe').resolve()); "
             "print(','.join(s.available_scenarios())); "
             "print(p.load_perch_scenario('perch_pipe').problem.pipe.radius)")  # what `flexbee plan` reads
    package, perch, scenarios, pipe_radius = _run([sys.executable, "-c", probe], tmp_path, env).stdout.split()
    assert Path(package).is_relative_to(target)
    assert Path(perch).is_relative_to(target) and Path(perch).is_file()
    assert {"circle", "circle_fast", "transition"} <= set(scenarios.split(","))
    assert float(pipe_radius) == 0.05  # m, problems/perch_pipe.toml


def test_installed_wheel_flies_the_circle_from_another_folder(installed, tmp_path):
    _, env = installed
    out = tmp_path / "run"
    _run([sys.executable, "-m", "flexbee_opt", "simulate", "circle", "--controller", "pid", "--duration", "1",
          "--conditions", "ideal", "--no-figures", "--out", str(out)], tmp_path, env)
    metrics = json.loads((out / "metrics.json").read_text())
    rows = list(csv.DictReader((out / "log.csv").open()))
    assert metrics["scenario"] == "circle" and metrics["steps"] == len(rows) == 50  # 1 s at 50 Hz
    # The first second is the speed ramp from a hover on the circle: the PID keeps within a centimetre
    # (the ramp's acceleration is below 0.1 m/s^2) and the attitude within a tenth of a degree.
    assert metrics["max_position_error_m"] < 0.01
    assert metrics["max_attitude_error_deg"] < 0.1
    assert metrics["steps_not_ok"] == 0
    # Level flight at constant height: the body z force carries the weight m g (11.76 N) to 1 %.
    params = FlexbeeParams()
    weight = params.mass * params.gravity
    for row in rows:
        assert abs(float(row["Fz"]) - weight) < 0.01 * weight, row["t"]


def test_installed_wheel_reads_a_users_toml_that_extends_a_shipped_scenario(installed, tmp_path):
    _, env = installed
    mine = tmp_path / "mine.toml"
    mine.write_text('extends = "circle"\nname = "mine"\nduration = 0.4\n')
    out = tmp_path / "run"
    _run([sys.executable, "-m", "flexbee_opt", "simulate", str(mine), "--no-figures", "--out", str(out)],
         tmp_path, env)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scenario"] == "mine" and metrics["steps"] == 20  # 0.4 s at the circle's 50 Hz
    # The default conditions preset (lab) is read from the installed copy's problems/conditions/.
    assert metrics["conditions"] == "lab"
