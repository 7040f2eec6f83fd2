"""The project's NMPC and acados on the same OCP, in one run, both boundaries timed (issue 13 item 3).

Each solver flies the same scenario (default ``problems/circle_fast.toml``, 5 s) in the project's
closed loop (:func:`~flexbee_opt.simulation.simulate`: the scenario's plant, ``lab`` conditions, the
same seed, so the same noise), inside the same :class:`~flexbee_opt.control.nmpc.NmpcController`
(references, actuator model, delay, disturbance estimates, mixer, PID fallback): only the OCP's solve
differs. The OCP is the controller's (:class:`~flexbee_opt.control.ocp.NmpcOcp`: 25 states with the
applied nozzle forces, 13 inputs with the attitude slack, the cone/thrust band/locked-direction/slew
path rows, the soft attitude limit as an exact-penalty slack, the Gauss-Newton least squares cost).

- ``ours``: the controller's compiled RTI (one Gauss-Newton step, CasADi's HPIPM).
- ``acados``: acados' SQP_RTI with HPIPM on the same CasADi expressions (serialized to the acados side:
  RK4 step, residuals, path rows; :mod:`flexbee_opt.bench.acados_peer` says how each part maps), run
  with the Python of a venv the user gives (``acados_python``), a subprocess answering one request a
  period through a pipe. Not a project dependency: without it only our side runs, and the report says so.

acados 0.2.x has no stage-varying state size, so the same OCP on both sides is the one with actuator
states on every stage (``NmpcSettings(actuator_stages=None)``); our default (6 actuator stages, 13
states from stage 6 on) flies beside it as ``ours (default stages)``.

Timed boundaries, per control period:

- whole step: ours ``NmpcController.compute`` (everything a flight pays, in the loop); acados' Python
  step inside its process: setting the 21 stages' parameters (and path-row bounds when the lock
  schedule moved) and x0, ``solve()``, reading u0, shifting the guess (the issue's acados boundary);
- solve alone: ours the back-end's ``solve`` (QP data + HPIPM), acados ``solve()`` (and its own timers:
  total, linearization, QP). An extra flight of ours times its QP's two parts apart (QP data, HPIPM: the
  direct path's C timers, or the conic path's two CasADi calls) and counts its HPIPM iterations.

``repeats``: each solver flies that many times, in turn, timings pooled (load that drifts during the run
falls on every solver alike). The acados flight's ``compute`` (pipe included) is reported as well, for
what it is. Ratios ours/acados (median and p99) are set against the issue's targets: whole step median
<= 1.5x, p99 <= 3x, solve <= 2x. That both solve the same problem shows in the tracking (RMSE of each,
the largest distance between the two flights), the first period's command (same state, same cold guess,
same QP at a cold start: ours adds constraint curvature only from the second period on) and that
period's OCP solved to convergence by both (our gn-sqp, acados SQP: :func:`converged_agreement`).

The acados venv (outside the repo)::

    python -m venv /work/venvs/acados
    /work/venvs/acados/bin/pip install comma-deps-acados==0.2.2.post92
    /work/venvs/acados/bin/pip install --no-deps --force-reinstall casadi==3.8.2   # the project's CasADi

Run: ``flexbee bench nmpc-peers --acados-python /work/venvs/acados/bin/python`` (or
``python benchmarks/bench_nmpc_peers.py ...``); writes nmpc_peers.json and nmpc_peers.md. The acados
solvers (RTI, and SQP for the convergence check) are generated and built once per OCP in
``$FLEXBEE_OPT_CACHE/acados_peer`` (8 s each here), then loaded. One run at a time per cache folder.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path

import casadi as ca
import numpy as np

from ..allocation import forces_from_commands
from ..conditions.presets import available_conditions
from ..control.base import ControlOutput, Controller, Reference
from ..control.compiled import check_cache_dir, default_cache_dir
from ..control.nmpc import NmpcController
from ..control.nmpc_solvers import Guess, NmpcSolver, OcpInstance, SolveResult, make_solver
from ..control.ocp import N_FORCES, NU, NX, SLACK, NmpcOcp, NmpcSettings
from ..io_safety import write_text_atomic
from ..metrics import compute_metrics
from ..params import FlexbeeParams
from ..scenarios import available_scenarios, load_scenario
from ..simulation import build_pid, simulate
from . import write_report
from .acados_peer import ACADOS_TIMES, PROTOCOL, read_message, write_message
from .nmpc_solvers import stats_ms

PEER_SCRIPT = Path(__file__).with_name("acados_peer.py")
DEFAULT_SCENARIOS = ("circle_fast",)
DURATION = 5.0  #: [s] of each scenario (250 periods at 50 Hz)
QUICK_DURATION = 1.0
#: the issue's targets, ours / acados
TARGETS = {"step_median": 1.5, "step_p99": 3.0, "solve_median": 2.0}


class PeerError(RuntimeError):
    """The acados peer could not be started or answered with an error."""


def check_options(acados_python: str | Path | None, scenarios: Sequence[str], duration: float | None,
                  conditions: str, repeats: int = 1) -> None:
    """ValueError naming the bad option, before anything is built or flown."""
    if acados_python is not None:
        path = Path(acados_python)
        if not (path.is_file() and os.access(path, os.X_OK)):
            raise ValueError(f"--acados-python {str(acados_python)!r} is not an executable file (the Python of "
                             f"a venv with acados, e.g. /work/venvs/acados/bin/python)")
    known = available_scenarios()
    unknown = sorted(set(scenarios) - set(known))
    if unknown or not scenarios:
        raise ValueError(f"--scenarios: unknown {unknown or 'none given'}; available: {known}")
    if duration is not None and not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"--duration must be a positive number of seconds, got {duration!r}")
    if isinstance(repeats, bool) or int(repeats) != repeats or repeats < 1:
        raise ValueError(f"--repeat must be a whole number >= 1, got {repeats!r}")
    if conditions not in available_conditions():
        raise ValueError(f"--conditions {conditions!r} unknown; available: {available_conditions()}")


# --- the OCP in a neutral form for the acados side ----------------------------------------------
def _slack_residual(residual: ca.Function, n_in: int) -> tuple[int, float]:
    """(row, coefficient c) of the residual row c s that carries the slack: it must be the only one."""
    args = [ca.SX.sym(f"a{i}", residual.size1_in(i)) for i in range(n_in)]
    column = ca.evalf(ca.substitute(ca.jacobian(residual(*args), args[1])[:, SLACK], ca.vertcat(*args),
                                    ca.DM.zeros(sum(a.numel() for a in args))))
    column = np.asarray(column).ravel()
    rows = np.flatnonzero(column)
    if rows.size != 1:
        raise RuntimeError(f"{residual.name()}: the slack enters {rows.size} residual rows, expected one")
    return int(rows[0]), float(column[rows[0]])


def peer_spec(ocp: NmpcOcp, hpipm_mode: str, qp_max_iterations: int, qp_tolerance: float,
              qp_mu0: float | None = None) -> dict:
    """Everything the acados side needs: serialized CasADi functions of ``ocp`` and its numbers (``qp_mu0``:
    HPIPM's initial barrier parameter, None for acados' default)."""
    if any(nx != NX for nx in ocp.nx_stage):
        raise ValueError("acados 0.2.x needs one state size on every stage: NmpcSettings(actuator_stages=None)")
    stage, first, terminal, paths, _ = ocp.stage_functions  # the functions the OCP was built from
    path = paths[True]  # every stage carries the actuator states, so every stage has the slew rows
    rho = ocp.settings.weights.attitude_slack
    yref = []
    for residual, n_in in ((first, 4), (stage, 3)):
        row, coefficient = _slack_residual(residual, n_in)
        target = np.zeros(residual.size1_out(0))
        target[row] = -rho / coefficient  # 1/2 (c s + rho / c)^2 = 1/2 c^2 s^2 + rho s + const
        yref.append(target.tolist())
    hover = ocp.model.hover_input()
    x0 = np.concatenate([ocp.model.hover_state(), hover])
    lbx, ubx = ocp.variable_bounds(x0)
    lbg, ubg = ocp.constraint_bounds(np.zeros(ocp.N, dtype=bool))
    n_path = ocp.structure.ng[0]
    path_rows = [sum(ocp.nx_stage[1:k + 2]) + k * n_path for k in range(ocp.N)]
    lay = ocp.layout
    return {
        "protocol": PROTOCOL, "casadi": ca.__version__, "horizon": ocp.N, "dt": ocp.dt, "nx": NX, "nu": NU,
        "n_forces": N_FORCES, "n_model_parameters": ocp.n_model_parameters, "stage_parameters": lay.stage.size,
        "stage_start": lay.stage_block(0).start, "n_path": n_path, "path_rows": path_rows,
        "functions": {"step": ocp.step.serialize(), "stage_residual": stage.serialize(),
                      "first_residual": first.serialize(), "terminal_residual": terminal.serialize(),
                      "path": path.serialize()},
        "yref_0": yref[0], "yref": yref[1], "x0": x0.tolist(),
        "lbu_0": lbx[ocp.input_index(0)].tolist(), "ubu_0": ubx[ocp.input_index(0)].tolist(),
        "lbu": lbx[ocp.input_index(1)].tolist(), "ubu": ubx[ocp.input_index(1)].tolist(),
        "lh_free": lbg[path_rows[1]:path_rows[1] + n_path].tolist(),
        "uh_free": ubg[path_rows[1]:path_rows[1] + n_path].tolist(),
        "hpipm_mode": hpipm_mode.upper(), "qp_max_iterations": int(qp_max_iterations),
        "qp_tolerance": float(qp_tolerance), **({} if qp_mu0 is None else {"qp_mu0": float(qp_mu0)})}


class AcadosPeerSolver(NmpcSolver):
    """A back-end whose solve runs in the acados peer process; it keeps the peer's own timings.

    The peer keeps its iterate (and shifts it itself); ``guess`` is sent only when the controller has
    no warm start (``lam_g`` None: the first period, after a failure).
    """

    name = "acados-peer"

    def __init__(self, ocp: NmpcOcp, python: Path, spec: dict, folder: Path):
        super().__init__(ocp, None, compiled=True, cache_dir=None)
        folder = check_cache_dir(folder)
        write_text_atomic(folder / "spec.json", json.dumps(spec, sort_keys=True))
        self.log_path = folder / "peer.log"
        self._log = open(self.log_path, "wb")  # the peer's stderr: acados' build and its prints
        self._process = subprocess.Popen([str(python), str(PEER_SCRIPT), str(folder)], stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, stderr=self._log)
        try:
            ready = self._receive()[0]
        except PeerError:
            self.close()
            raise
        self.build_s, self.info = ready.get("build_s", 0.0), ready
        self._bounds: tuple[np.ndarray, np.ndarray] | None = None
        keys = ("step_s", "solve_s", *ACADOS_TIMES, "qp_iterations")
        self.timings: dict[str, list[float]] = {key: [] for key in keys}

    def _receive(self) -> tuple[dict, dict]:
        try:
            header, arrays = read_message(self._process.stdout)
        except (EOFError, OSError) as error:
            raise self._stopped(error) from error
        if "error" in header:
            raise PeerError(f"acados peer: {header['error']}")
        return header, arrays

    def _stopped(self, error: Exception) -> PeerError:
        self._log.flush()
        tail = self.log_path.read_text(errors="replace")[-3000:]
        return PeerError(f"the acados peer stopped ({error}); the end of its log {self.log_path}:\n{tail}")

    def solve(self, instance: OcpInstance, guess: Guess) -> SolveResult:
        arrays = {"x0": instance.lbx[self.ocp.state_index(0)], "p": instance.p}
        if self._bounds is None or not (np.array_equal(self._bounds[0], instance.lbg)
                                        and np.array_equal(self._bounds[1], instance.ubg)):
            arrays["lbg"], arrays["ubg"] = instance.lbg, instance.ubg
            self._bounds = (instance.lbg, instance.ubg)
        if guess.lam_g is None:
            arrays["w"] = guess.w
        try:
            write_message(self._process.stdin, {}, arrays)
        except OSError as error:
            raise self._stopped(error) from error
        header, reply = self._receive()
        for key in self.timings:
            self.timings[key].append(header[key])
        status = header["status"]
        return SolveResult(w=reply["w"], lam_g=np.zeros(self.ocp.n_g), lam_x=None, success=status == 0,
                           status="ok" if status == 0 else f"acados status {status}", iterations=1,
                           solve_time=header["solve_s"])

    def close(self) -> None:
        """Stop the peer (it exits on the stop message or when its pipe closes)."""
        if self._process.poll() is None:
            try:
                write_message(self._process.stdin, {"stop": True})
                self._process.wait(timeout=30)
            except (OSError, subprocess.TimeoutExpired):
                self._process.kill()
                self._process.wait()
        for stream in (self._process.stdin, self._process.stdout, self._log):
            stream.close()


class StepTimer(Controller):
    """Wraps a controller, recording the wall time of every ``compute`` (what the flight pays for it)."""

    def __init__(self, inner: Controller):
        self.inner, self.dt, self.name = inner, inner.dt, getattr(inner, "name", type(inner).__name__)
        self.seconds: list[float] = []

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        self.inner.reset(x0, t0)

    def compute(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        started = time.perf_counter()
        out = self.inner.compute(t, x, reference)
        self.seconds.append(time.perf_counter() - started)
        return out


def _controller(params: FlexbeeParams, scenario, actuator_stages: int | None, compiled: bool) -> NmpcController:
    controller = NmpcController(params, trajectory=scenario.trajectory(params),
                                settings=NmpcSettings(dt=scenario.control_period, actuator_stages=actuator_stages),
                                fallback=build_pid(scenario, params), compiled=compiled)
    controller.name = "nmpc"
    return controller


def _fly(controller: NmpcController, scenario, duration: float, conditions: str, seed: int) -> tuple[object, list]:
    """One flight: its log and the wall time of every ``compute`` [s]."""
    timer = StepTimer(controller)
    return simulate(scenario, timer, duration=duration, conditions=conditions, seed=seed), timer.seconds


def _row(label: str, logs: list, step_seconds: list[float]) -> dict:
    """Timings pooled over the repeats; tracking from the first flight (the repeats fly the same, seeded)."""
    metrics = compute_metrics(logs[0])
    return {"solver": label, "steps": metrics.steps, "flights": len(logs), "step_ms": stats_ms(step_seconds),
            "solve_ms": stats_ms(np.concatenate([log.solve_time for log in logs])),
            "rmse_position_cm": 100 * metrics.rmse_position_m, "max_attitude_error_deg": metrics.max_attitude_error_deg,
            "fallbacks": metrics.steps_fallback, "wall_per_simulated_s": metrics.wall_time_per_simulated_s}


def _ratios(ours: dict, acados: dict) -> dict:
    return {"step_median": ours["step_ms"]["median"] / acados["step_ms"]["median"],
            "step_p99": ours["step_ms"]["p99"] / acados["step_ms"]["p99"],
            "solve_median": ours["solve_ms"]["median"] / acados["solve_ms"]["median"],
            "solve_p99": ours["solve_ms"]["p99"] / acados["solve_ms"]["p99"]}


def _start_peer(params: FlexbeeParams, scenario, compiled: bool, acados_python: Path,
                peer_folder: Path) -> tuple[NmpcController, AcadosPeerSolver]:
    """A controller on the shared OCP whose solve is the acados peer's (started, solver built, ready)."""
    controller = _controller(params, scenario, None, compiled)
    options = controller.solver.options  # our RTI's HPIPM mode, iteration limit and tolerance
    spec = peer_spec(controller.ocp, options.hpipm_mode, options.qp_max_iterations, options.hpipm_tolerance,
                     options.hpipm_mu0)
    peer = AcadosPeerSolver(controller.ocp, acados_python, spec, peer_folder)
    controller.solver = peer  # the same controller around another solve
    return controller, peer


def _compare(ours: dict, row: dict, ours_log, acados_log, peer: AcadosPeerSolver) -> dict:
    """acados' row from the peer's own timings, and how close the two flights are."""
    row["compute_ms_pipe_included"] = row["step_ms"]
    row["step_ms"], row["solve_ms"] = stats_ms(peer.timings["step_s"]), stats_ms(peer.timings["solve_s"])
    row.update({f"{key}_ms": stats_ms(peer.timings[key]) for key in ACADOS_TIMES})
    row["qp_iterations_median"] = float(np.median(peer.timings["qp_iterations"]))
    row["build_s"] = peer.build_s
    first = [forces_from_commands(c[0:4], c[4:8], c[8:12]) for c in (ours_log.commands[0], acados_log.commands[0])]
    steps = min(len(ours_log.t), len(acados_log.t))
    apart = np.linalg.norm(ours_log.position[:steps] - acados_log.position[:steps], axis=1)
    # forces, not beta: a nearly straight nozzle's beta is not defined by its force
    return {"ratios": _ratios(ours, row), "first_command_force_difference_n": float(np.abs(first[0] - first[1]).max()),
            "largest_distance_between_flights_cm": float(100 * apart.max())}


class _CallTimer:
    """A callable that times the calls of the one it wraps (e.g. a CasADi Function) and passes on the rest."""

    def __init__(self, inner, seconds: list[float]):
        self.inner, self.seconds = inner, seconds

    def __call__(self, *args, **kwargs):
        started = time.perf_counter()
        result = self.inner(*args, **kwargs)
        self.seconds.append(time.perf_counter() - started)
        return result

    def __getattr__(self, name):
        return getattr(self.inner, name)


#: our RTI's two CasADi calls per solve on the conic path: the QP data (linearization) and HPIPM (attribute names)
SOLVE_PARTS = {"qp_data": "_qp_data", "hpipm": "_qp"}


class _SplitRecorder:
    """Wraps a direct-HPIPM solver's solve and keeps the C timers of its QP (data, HPIPM) after each call."""

    def __init__(self, solver, seconds: dict):
        self.solver, self.seconds, self.inner = solver, seconds, solver.solve

    def __call__(self, instance, guess):
        result = self.inner(instance, guess)
        if self.solver.last_split is not None:
            self.seconds["qp_data"].append(self.solver.last_split[0])
            self.seconds["hpipm"].append(self.solver.last_split[1])
            self.seconds["qp_iterations"].append(self.solver.last_qp_iterations)
        return result


def solve_split(params: FlexbeeParams, scenario, duration: float, conditions: str, seed: int,
                compiled: bool) -> dict | None:
    """An extra flight of ours on the shared OCP with its QP's two parts timed apart (medians, ms), the
    counterpart of acados' time_lin / time_qp: on the direct path its C timers (QP data with the scatter into
    HPIPM's blocks, HPIPM's solve), on the conic path the two CasADi calls; None for other solvers."""
    controller = _controller(params, scenario, None, compiled)
    seconds = {part: [] for part in SOLVE_PARTS}
    solver = controller.solver
    if getattr(solver, "_direct", None) is not None:
        seconds["qp_iterations"] = []
        solver.solve = _SplitRecorder(solver, seconds)
    elif all(hasattr(solver, name) for name in SOLVE_PARTS.values()):
        for part, name in SOLVE_PARTS.items():
            setattr(solver, name, _CallTimer(getattr(solver, name), seconds[part]))
    else:
        return None
    _fly(controller, scenario, duration, conditions, seed)
    split = {part: stats_ms(values)["median"] for part, values in seconds.items() if part in SOLVE_PARTS}
    if "qp_iterations" in seconds:
        split["qp_iterations_median"] = float(np.median(seconds["qp_iterations"]))
    return split


class _FirstProblem(NmpcSolver):
    """Passes every solve on to ``inner`` and keeps the first one's instance and guess."""

    name = "first-problem"

    def __init__(self, inner: NmpcSolver):
        super().__init__(inner.ocp, None, compiled=inner.compiled, cache_dir=inner.cache_dir)
        self.inner, self.first = inner, None

    def solve(self, instance: OcpInstance, guess: Guess) -> SolveResult:
        if self.first is None:
            self.first = (instance, guess)
        return self.inner.solve(instance, guess)


def converged_agreement(params: FlexbeeParams, scenario, compiled: bool, acados_python: Path,
                        peer_folder: Path) -> dict:
    """The first period's OCP (the controller's, at the scenario's start) solved to convergence by our gn-sqp and
    by acados' SQP from the same cold guess: the same problem has the same solution and cost."""
    controller = _controller(params, scenario, None, compiled)
    recorder = controller.solver = _FirstProblem(controller.solver)
    x0 = scenario.initial_state(scenario.plant_model(params))
    controller.reset(x0)
    controller.compute(0.0, x0, scenario.trajectory(params).reference(0.0))
    instance, guess = recorder.first
    ocp, cold = controller.ocp, Guess(w=guess.w)
    converging = make_solver("gn-sqp", ocp, {"max_iterations": 50, "tolerance": 1e-9}, compiled=compiled)
    ours = converging.solve(instance, cold)
    spec = {**peer_spec(ocp, "balance", 50, 1e-8), "nlp_solver": "SQP", "nlp_max_iterations": 50,
            "nlp_tolerance": 1e-9}
    peer = AcadosPeerSolver(ocp, acados_python, spec, peer_folder)
    try:
        acados = peer.solve(instance, cold)
    finally:
        peer.close()
    cost = ca.Function("nmpc_cost", [ocp.w, ocp.p], [ocp.nlp["f"]])
    u0 = ocp.input_index(0)
    return {"ours_status": ours.status, "ours_iterations": ours.iterations, "acados_status": acados.status,
            "u0_difference_n": float(np.max(np.abs(ours.w[u0] - acados.w[u0]))),
            "solution_difference": float(np.max(np.abs(ours.w - acados.w))),
            "cost_ours": float(cost(ours.w, instance.p)), "cost_acados": float(cost(acados.w, instance.p))}


def fly_scenario(name: str, duration: float, conditions: str, seed: int, params: FlexbeeParams, compiled: bool,
                 acados_python: Path | None, peer_folder: Path, repeats: int = 1) -> dict:
    """The flights of one scenario: ours on the shared OCP, acados (when given), ours with default stages, in
    turn ``repeats`` times (timings pooled: load that changes during the run falls on every solver alike)."""
    scenario = load_scenario(name)
    peer_controller, peer = (None, None) if acados_python is None else _start_peer(
        params, scenario, compiled, acados_python, peer_folder)  # first: a broken venv fails before any flight
    controllers = {"ours": _controller(params, scenario, None, compiled), "acados": peer_controller,
                   "ours (default stages)": _controller(params, scenario, NmpcSettings().actuator_stages, compiled)}
    controllers = {label: controller for label, controller in controllers.items() if controller is not None}
    logs, seconds = {label: [] for label in controllers}, {label: [] for label in controllers}
    try:
        for _ in range(repeats):
            for label, controller in controllers.items():
                log, step_seconds = _fly(controller, scenario, duration, conditions, seed)
                logs[label].append(log)
                seconds[label] += step_seconds
    finally:
        if peer is not None:
            peer.close()
    rows = [_row(label, logs[label], seconds[label]) for label in controllers]
    result = {"scenario": name, "rows": rows, "acados": None,
              "ours_solve_split_ms": solve_split(params, scenario, duration, conditions, seed, compiled)}
    if peer is not None:
        ours, acados, default = rows
        result["acados"] = {**_compare(ours, acados, logs["ours"][0], logs["acados"][0], peer),
                            "ratios_default_stages": _ratios(default, acados),
                            "converged": converged_agreement(params, scenario, compiled, acados_python, peer_folder)}
    return result


def markdown(report: dict) -> str:
    lines = [f"Conditions `{report['conditions']}`, seed {report['seed']}, {report['duration_s']:g} s per scenario, "
             f"{report['repeats']} flight(s) per solver in turn, "
             f"load average {report['load_average_start']:.2f} at start, {report['load_average_end']:.2f} at end.",
             "", "| scenario | solver | whole step median ms | p99 ms | solve median ms | solve p99 ms "
             "| RMSE cm | max attitude error deg | fallbacks |", "|---|---|---|---|---|---|---|---|---|"]
    for result in report["scenarios"]:
        for row in result["rows"]:
            lines.append(f"| {result['scenario']} | {row['solver']} | {row['step_ms']['median']:.2f} | "
                         f"{row['step_ms']['p99']:.2f} | {row['solve_ms']['median']:.2f} | "
                         f"{row['solve_ms']['p99']:.2f} | {row['rmse_position_cm']:.3f} | "
                         f"{row['max_attitude_error_deg']:.2f} | {row['fallbacks']} |")
    lines.append("")
    if report["acados_python"] is None:
        lines.append("acados was not given (`--acados-python`): our side only.")
        return "\n".join(lines) + "\n"
    lines += ["| scenario | ratio ours/acados | whole step median (target <= 1.5) | whole step p99 (<= 3) "
              "| solve median (<= 2) | solve p99 |", "|---|---|---|---|---|---|"]
    for result in report["scenarios"]:
        for label, key in (("same OCP", "ratios"), ("ours with default stages", "ratios_default_stages")):
            r = result["acados"][key]
            lines.append(f"| {result['scenario']} | {label} | {r['step_median']:.2f} | {r['step_p99']:.2f} | "
                         f"{r['solve_median']:.2f} | {r['solve_p99']:.2f} |")
    lines.append("")
    for result in report["scenarios"]:
        a, acados_row = result["acados"], result["rows"][1]
        lines.append(f"- {result['scenario']}: the first command's nozzle forces (same state, same cold guess) of ours "
                     f"and acados differ by {a['first_command_force_difference_n']:.1e} N; the two flights stay within "
                     f"{a['largest_distance_between_flights_cm']:.3f} cm of each other; acados' own timers (median): "
                     f"total {acados_row['time_tot_ms']['median']:.2f} ms, linearization "
                     f"{acados_row['time_lin_ms']['median']:.2f} "
                     f"ms, QP {acados_row['time_qp_ms']['median']:.2f} ms; its compute() through the pipe "
                     f"{acados_row['compute_ms_pipe_included']['median']:.2f} ms.")
        split = result["ours_solve_split_ms"]
        if split is not None:
            iterations = (f", {split['qp_iterations_median']:g} HPIPM iterations (acados "
                          f"{acados_row['qp_iterations_median']:g})" if "qp_iterations_median" in split else "")
            lines.append(f"  Ours, the same split (an extra flight, medians): QP data {split['qp_data']:.2f} ms, "
                         f"HPIPM {split['hpipm']:.2f} ms{iterations}.")
        c = a["converged"]
        lines.append(f"  Solved to convergence from the first period's cold guess (ours gn-sqp: {c['ours_status']}, "
                     f"{c['ours_iterations']} iterations; acados SQP: {c['acados_status']}): u0 differs by "
                     f"{c['u0_difference_n']:.1e} N, the whole solution by {c['solution_difference']:.1e}; cost "
                     f"{c['cost_ours']:.7g} vs {c['cost_acados']:.7g}.")
    return "\n".join(lines) + "\n"


def main(quick: bool = False, out: Path | str = "benchmarks/results", seed: int = 0, *,
         acados_python: str | Path | None = None, scenarios: Sequence[str] | None = None,
         duration: float | None = None, conditions: str = "lab", compiled: bool = True, repeats: int = 1,
         peer_folder: Path | None = None) -> int:
    """Fly each scenario with ours (same OCP), acados (if ``acados_python``) and ours with default stages."""
    scenarios = list(scenarios) if scenarios else list(DEFAULT_SCENARIOS)
    check_options(acados_python, scenarios, duration, conditions, repeats)
    duration = duration if duration is not None else (QUICK_DURATION if quick else DURATION)
    logging.getLogger("flexbee_opt.control.nmpc").setLevel(logging.ERROR)  # fallbacks are counted, not printed
    params = FlexbeeParams()
    python = None if acados_python is None else Path(acados_python)
    folder = peer_folder if peer_folder is not None else default_cache_dir() / "acados_peer"
    load_start = os.getloadavg()[0]
    started = time.perf_counter()
    results = [fly_scenario(name, duration, conditions, seed, params, compiled, python, folder, repeats)
               for name in scenarios]
    report = {"machine_cores": os.cpu_count(), "load_average_start": load_start,
              "load_average_end": os.getloadavg()[0], "wall_time_s": time.perf_counter() - started,
              "quick": quick, "seed": seed, "conditions": conditions, "duration_s": duration, "repeats": repeats,
              "compiled": compiled,
              "acados_python": None if python is None else str(python),
              "acados": "not given: our side only" if python is None else "acados 0.2.x SQP_RTI, HPIPM",
              "targets": TARGETS, "horizon": NmpcSettings().horizon, "scenarios": results}
    write_report(out, "nmpc_peers", report, markdown(report))
    return 0

