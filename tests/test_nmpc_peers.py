"""``flexbee bench nmpc-peers``: our side runs without acados, bad options are named, and the acados side's
problem is ours (the slack's exact penalty as a least squares target; the framing of the pipe).

acados itself is never needed here (it lives in a venv of its own); no timing is asserted.
"""

import io
import json
import sys

import casadi as ca
import numpy as np
import pytest

from flexbee_opt.bench.acados_peer import read_message, write_message
from flexbee_opt.bench.nmpc_peers import main as bench_main
from flexbee_opt.bench.nmpc_peers import peer_spec
from flexbee_opt.cli import main as cli_main
from flexbee_opt.control.ocp import NU, NX, SLACK, NmpcOcp, NmpcSettings


def test_our_side_flies_without_acados_and_says_so(tmp_path, capsys):
    assert bench_main(quick=True, out=tmp_path, duration=0.1, compiled=False) == 0
    report = json.loads((tmp_path / "nmpc_peers.json").read_text())
    assert report["acados_python"] is None and "not given" in report["acados"]
    (result,) = report["scenarios"]
    assert [row["solver"] for row in result["rows"]] == ["ours", "ours (default stages)"]
    for row in result["rows"]:
        # 0.1 s from a hover on the circle's start: five periods, no fallback, the vehicle within a cm of the path
        assert row["steps"] == 5 and row["fallbacks"] == 0 and row["rmse_position_cm"] < 1.0
    assert "acados was not given" in (tmp_path / "nmpc_peers.md").read_text()


@pytest.mark.parametrize("arguments, named", [
    (["--duration", "0"], "--duration"),
    (["--acados-python", "/no/such/python"], "--acados-python"),
    (["--scenarios", "no_such_scenario"], "--scenarios"),
    (["--conditions", "no_such_preset"], "--conditions"),
    (["--repeat", "0"], "--repeat"),
])
def test_a_bad_option_is_named_before_anything_flies(tmp_path, capsys, arguments, named):
    assert cli_main(["bench", "nmpc-peers", "--out", str(tmp_path), *arguments]) == 2
    assert named in capsys.readouterr().err
    assert not (tmp_path / "nmpc_peers.json").exists()


def test_a_python_without_acados_is_reported_not_flown(tmp_path, capsys):
    """The peer starts before any flight: a venv without acados fails in seconds, with the reason."""
    code = cli_main(["bench", "nmpc-peers", "--out", str(tmp_path / "out"), "--no-compile", "--duration", "0.1",
                     "--acados-python", sys.executable])
    assert code == 2 and "lacks acados" in capsys.readouterr().err


def test_the_peer_spec_needs_one_state_size():
    with pytest.raises(ValueError, match="actuator_stages=None"):
        peer_spec(NmpcOcp(), "balance", 50, 1e-6)  # the default: actuator states on the first 6 stages only


def test_the_slack_target_gives_our_exact_penalty():
    """acados' 1/2 |r - y_ref|^2 on our residuals equals our 1/2 |r|^2 + rho s up to a constant, so the two
    QPs have the same Hessian and gradient: checked at random points of x, u and the stage reference."""
    ocp = NmpcOcp(settings=NmpcSettings(horizon=3, actuator_stages=None))
    spec = peer_spec(ocp, "balance", 50, 1e-6)
    stage, first, _, _, _ = ocp._stage_functions()
    rho = ocp.settings.weights.attitude_slack
    rng = np.random.default_rng(0)
    for residual, target, extra in ((stage, spec["yref"], []), (first, spec["yref_0"], [12])):
        differences = []
        for _ in range(3):
            x, u = rng.normal(size=NX), rng.normal(size=NU)
            args = [x, u, rng.uniform(0.1, 1.0, size=ocp.layout.stage.size)] + [rng.normal(size=n) for n in extra]
            r = np.asarray(residual(*args)).ravel()
            ours = 0.5 * r @ r + rho * u[SLACK]
            differences.append(0.5 * np.sum((r - np.array(target)) ** 2) - ours)
        assert np.ptp(differences) < 1e-9 * abs(differences[0])
    assert ca.__version__ == spec["casadi"]


def test_messages_cross_the_pipe_unchanged():
    stream = io.BytesIO()
    p = np.linspace(-1.0, 1.0, 1072)
    write_message(stream, {"status": 0, "step_s": 1.5e-3}, {"p": p, "x0": np.arange(25.0)})
    write_message(stream, {"stop": True})
    stream.seek(0)
    header, arrays = read_message(stream)
    assert header == {"status": 0, "step_s": 1.5e-3}
    assert np.array_equal(arrays["p"], p) and np.array_equal(arrays["x0"], np.arange(25.0))
    assert read_message(stream) == ({"stop": True}, {})
    with pytest.raises(EOFError):
        read_message(stream)
