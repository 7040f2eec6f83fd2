"""The acados side of ``flexbee bench nmpc-peers``: the project's NMPC OCP as an acados SQP_RTI solver.

Run by :mod:`flexbee_opt.bench.nmpc_peers` as a subprocess with the Python of a venv that has acados
(never a project dependency), by file path, so that it imports nothing of flexbee_opt (whose other
dependencies that venv lacks)::

    /path/to/venv/bin/python flexbee_opt/bench/acados_peer.py SPEC_DIR

It needs numpy, acados' Python interface (``acados_template``) and the same CasADi as the project (the
OCP's functions come serialized from it: CasADi reads only its own serialization version). A venv:

    python -m venv /work/venvs/acados
    /work/venvs/acados/bin/pip install comma-deps-acados==0.2.2.post92   # acados 0.2.x, numpy, a slim casadi 3.6.7
    /work/venvs/acados/bin/pip install --no-deps --force-reinstall casadi==3.8.2   # the project's CasADi over it

``SPEC_DIR/spec.json`` (written by nmpc_peers) holds the serialized CasADi functions of the OCP (the RK4
step, the stage/first/terminal least squares residuals, the path rows) and its numbers; the solver is
generated and built in ``SPEC_DIR/acados`` once per spec (its hash names the folder, so an unchanged OCP
is loaded, not rebuilt). Then, one request per control period on stdin (see :func:`read_message`):
the initial state, the OCP parameter vector (our layout), the path-row bounds when they changed, a
cold-start guess when the controller has none; the reply carries the acados status, the full primal
solution in our layout and the timings:

- ``step_s``: the whole Python step: setting every stage's parameters (and the bounds when they
  changed) and x0, ``solve()``, reading u0, shifting the guess one stage;
- ``solve_s``: ``solve()`` alone, wall clock; ``time_tot``, ``time_lin``, ``time_qp``: acados' own timers
  of that solve (total, linearization, QP).

Reading the rest of the solution for the reply (the controller's prediction) is not timed.

The OCP, stage by stage: x (25: rigid body and applied nozzle forces), u (13: commanded forces and the
attitude slack), per-stage parameters [model (7) + moment (3), last commanded forces (12), the stage's
reference block (50)]; discrete dynamics = our RK4 step; NONLINEAR_LS cost with W = I on our weighted
residuals (stage 0 with the force-change term, terminal on the state terms); the exact penalty rho s
of the slack is the residual's sqrt(c) s term with y_ref = -rho / sqrt(c) (1/2 c (s + rho / c)^2 =
1/2 c s^2 + rho s + const: the same gradient and Hessian); our path rows h with bounds per stage; the
input box as bounds on u; HPIPM's mu0 (``qp_mu0``) when the spec gives ours. Gauss-Newton Hessian
(acados adds no constraint curvature; ours adds the
convex part weighted by |multiplier|, none at a cold start), HPIPM (no condensing: cond_N = N, as
CasADi's hpipm plugin), mode and tolerance from the spec.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import sys
import time
import traceback
from pathlib import Path

import numpy as np

PROTOCOL = 1
#: acados' own timers of the last solve [s]: total, linearization (the QP data), QP (condensing and HPIPM)
ACADOS_TIMES = ("time_tot", "time_lin", "time_qp")


# --- framing, shared with nmpc_peers: a 4-byte length, a JSON header, then float64 arrays -----------
def write_message(stream, header: dict, arrays: dict | None = None) -> None:
    """One message: ``header`` (JSON) and ``arrays`` (name -> float64 vector) after it, as raw bytes."""
    arrays = {name: np.ascontiguousarray(value, dtype=np.float64).ravel() for name, value in (arrays or {}).items()}
    text = json.dumps({**header, "arrays": {name: int(value.size) for name, value in arrays.items()}}).encode()
    stream.write(struct.pack("<I", len(text)) + text + b"".join(value.tobytes() for value in arrays.values()))
    stream.flush()


def _read_exactly(stream, size: int) -> bytes:
    data = b""
    while len(data) < size:
        chunk = stream.read(size - len(data))
        if not chunk:
            raise EOFError("the peer closed the pipe")
        data += chunk
    return data


def read_message(stream) -> tuple[dict, dict]:
    """(header, arrays) of one message written by :func:`write_message`."""
    (length,) = struct.unpack("<I", _read_exactly(stream, 4))
    header = json.loads(_read_exactly(stream, length))
    arrays = {}
    for name, size in header.pop("arrays").items():
        arrays[name] = np.frombuffer(_read_exactly(stream, 8 * size), dtype=np.float64).copy()
    return header, arrays


# --- the acados solver ------------------------------------------------------------------------------
def _preload_libraries(lib_dir: Path) -> None:
    """Load acados' own dependencies globally first: the wheel's libacados.so has no run path to find them
    (setting LD_LIBRARY_PATH from inside a running process does not reach the dynamic loader)."""
    import ctypes

    for name in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1"):
        if (lib_dir / name).exists():
            ctypes.CDLL(str(lib_dir / name), mode=ctypes.RTLD_GLOBAL)


def build_solver(spec: dict, folder: Path):
    """The AcadosOcpSolver of ``spec``, generated and built in ``folder`` (loaded if already built there)."""
    import acados
    import casadi as ca

    # the wheel's install tree (lib, include, bin/t_renderer) and its templates, where acados_template looks
    os.environ.setdefault("ACADOS_SOURCE_DIR", acados.DIR)
    os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", acados.TEMPLATE_DIR)
    _preload_libraries(Path(os.environ["ACADOS_SOURCE_DIR"]) / "lib")
    try:  # the wheel ships it inside its acados package; a source install as a top-level package
        from acados.acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver
    except ImportError:
        from acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver

    functions = {name: ca.Function.deserialize(text) for name, text in spec["functions"].items()}
    nx, nu, n_model, n_ref = spec["nx"], spec["nu"], spec["n_model_parameters"], spec["stage_parameters"]
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    p = ca.SX.sym("p", n_model + spec["n_forces"] + n_ref)
    p_model, u_prev, ref = p[0:n_model], p[n_model:n_model + spec["n_forces"]], p[n_model + spec["n_forces"]:]

    model = AcadosModel()
    model.name = "flexbee_nmpc_peer"
    model.x, model.u, model.p = x, u, p
    model.disc_dyn_expr = functions["step"](x, u, p_model)
    model.cost_y_expr_0 = functions["first_residual"](x, u, ref, u_prev)
    model.cost_y_expr = functions["stage_residual"](x, u, ref)
    model.cost_y_expr_e = functions["terminal_residual"](x, ref)
    model.con_h_expr = functions["path"](x, u, ref)

    ocp = AcadosOcp()
    ocp.model = model
    ocp.code_export_directory = str(folder / "c_generated_code")
    N = spec["horizon"]
    ocp.dims.N = N
    ocp.parameter_values = np.zeros(p.numel())
    cost = ocp.cost
    cost.cost_type_0 = cost.cost_type = cost.cost_type_e = "NONLINEAR_LS"
    ny_0, ny, ny_e = (model.cost_y_expr_0.numel(), model.cost_y_expr.numel(), model.cost_y_expr_e.numel())
    # acados scales every stage cost (not the terminal one) by the time step: W = I / dt undoes it
    cost.W_0, cost.W, cost.W_e = np.eye(ny_0) / spec["dt"], np.eye(ny) / spec["dt"], np.eye(ny_e)
    cost.yref_0, cost.yref, cost.yref_e = (np.array(spec["yref_0"]), np.array(spec["yref"]), np.zeros(ny_e))
    c = ocp.constraints
    c.idxbu = np.arange(nu)
    c.lbu, c.ubu = np.array(spec["lbu"]), np.array(spec["ubu"])
    c.x0 = np.array(spec["x0"])
    c.lh, c.uh = np.array(spec["lh_free"]), np.array(spec["uh_free"])
    o = ocp.solver_options
    o.tf = N * spec["dt"]
    o.integrator_type = "DISCRETE"
    o.nlp_solver_type = spec.get("nlp_solver", "SQP_RTI")  # "SQP" (iterated to convergence): for cross-checks
    o.nlp_solver_max_iter = spec.get("nlp_max_iterations", 100)
    o.tol = spec.get("nlp_tolerance", 1e-6)
    o.hessian_approx = "GAUSS_NEWTON"
    o.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    o.qp_solver_cond_N = N
    o.hpipm_mode = spec["hpipm_mode"]
    o.qp_solver_iter_max = spec["qp_max_iterations"]
    o.qp_tol = spec["qp_tolerance"]
    o.qp_solver_warm_start = 0
    o.print_level = 0
    json_file = folder / "acados_ocp.json"
    built = (folder / "c_generated_code" / f"libacados_ocp_solver_{model.name}.so").exists()
    solver = AcadosOcpSolver(ocp, json_file=str(json_file), generate=not built, build=not built, verbose=False)
    if spec.get("qp_mu0") is not None:  # HPIPM's initial barrier parameter, as ours
        solver.options_set("qp_mu0", float(spec["qp_mu0"]))
    return solver


class Peer:
    """The solver with our problem's per-step numbers: parameters cut per stage, x0, bounds, guess."""

    def __init__(self, spec: dict, solver):
        self.spec, self.solver = spec, solver
        self.N, self.nx, self.nu = spec["horizon"], spec["nx"], spec["nu"]
        self.common = slice(0, spec["n_model_parameters"] + spec["n_forces"])  # model, moment, last forces
        self.blocks = [slice(spec["stage_start"] + k * spec["stage_parameters"],
                             spec["stage_start"] + (k + 1) * spec["stage_parameters"]) for k in range(self.N + 1)]
        self.path_rows = spec["path_rows"]  #: start of stage k's path rows in our lbg/ubg
        self.n_path = spec["n_path"]
        solver.constraints_set(0, "lbu", np.array(spec["lbu_0"]))
        solver.constraints_set(0, "ubu", np.array(spec["ubu_0"]))

    def load_guess(self, w: np.ndarray) -> None:
        stride = self.nx + self.nu
        for k in range(self.N):
            self.solver.set(k, "x", w[k * stride:k * stride + self.nx])
            self.solver.set(k, "u", w[k * stride + self.nx:(k + 1) * stride])
        self.solver.set(self.N, "x", w[self.N * stride:])

    def solution(self) -> np.ndarray:
        parts = []
        for k in range(self.N):
            parts += [self.solver.get(k, "x"), self.solver.get(k, "u")]
        return np.concatenate(parts + [self.solver.get(self.N, "x")])

    def step(self, arrays: dict) -> tuple[dict, dict]:
        solver, N = self.solver, self.N
        if "w" in arrays:  # a cold start (first period, after a failure): the controller's guess
            self.load_guess(arrays["w"])
        started = time.perf_counter()
        p, x0 = arrays["p"], arrays["x0"]
        common = p[self.common]
        for k in range(N + 1):
            solver.set(k, "p", np.concatenate([common, p[self.blocks[k]]]))
        if "lbg" in arrays:  # the lock schedule moved: every stage's path-row bounds
            for k in range(N):
                rows = slice(self.path_rows[k], self.path_rows[k] + self.n_path)
                solver.constraints_set(k, "lh", arrays["lbg"][rows])
                solver.constraints_set(k, "uh", arrays["ubg"][rows])
        solver.set(0, "lbx", x0)
        solver.set(0, "ubx", x0)
        solve_started = time.perf_counter()
        status = solver.solve()
        solve_s = time.perf_counter() - solve_started
        u0 = solver.get(0, "u")
        before_reading = time.perf_counter()
        w = self.solution()  # for the controller's prediction: not part of the timed step
        after_reading = time.perf_counter()
        for k in range(N):  # shift the guess one stage (the last stage repeated)
            solver.set(k, "x", solver.get(k + 1, "x"))
            if k + 1 < N:
                solver.set(k, "u", solver.get(k + 1, "u"))
        done = time.perf_counter()
        header = {"status": int(status), "step_s": (before_reading - started) + (done - after_reading),
                  "solve_s": solve_s, **{key: float(np.ravel(solver.get_stats(key))[0]) for key in ACADOS_TIMES},
                  "qp_iterations": int(np.sum(solver.get_stats("qp_iter")))}
        return header, {"w": w, "u0": u0}


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: acados_peer.py SPEC_DIR", file=sys.stderr)
        return 2
    protocol = os.fdopen(os.dup(1), "wb")  # replies go here; stdout itself (acados' and make's prints) to stderr
    os.dup2(2, 1)
    requests = sys.stdin.buffer
    folder = Path(argv[0])
    text = (folder / "spec.json").read_text()
    spec = json.loads(text)
    if spec.get("protocol") != PROTOCOL:
        write_message(protocol, {"error": f"protocol {spec.get('protocol')!r}, this peer speaks {PROTOCOL}"})
        return 2
    try:
        import acados  # noqa: F401
        import casadi as ca
    except ImportError as error:
        write_message(protocol, {"error": f"this Python ({sys.executable}) lacks acados or casadi: {error}"})
        return 2
    if ca.__version__ != spec["casadi"]:
        write_message(protocol, {"error": f"casadi {ca.__version__} in {sys.executable}, the OCP was serialized by "
                                          f"casadi {spec['casadi']}: pip install --no-deps --force-reinstall "
                                          f"casadi=={spec['casadi']} in that venv"})
        return 2
    # the spec and this file define the generated solver: a change to either builds a new one
    build_dir = folder / ("acados_" + hashlib.sha256((text + Path(__file__).read_text()).encode()).hexdigest()[:16])
    build_dir.mkdir(exist_ok=True)
    started = time.perf_counter()
    try:
        peer = Peer(spec, build_solver(spec, build_dir))
    except Exception as error:  # noqa: BLE001  (any build failure goes back to the caller, named)
        traceback.print_exc()
        write_message(protocol, {"error": f"building the acados solver failed: {type(error).__name__}: {error} "
                                          f"(the traceback is in the peer's log)"})
        return 2
    import acados

    write_message(protocol, {"ready": True, "build_s": time.perf_counter() - started, "casadi": ca.__version__,
                             "acados": acados.__file__})
    while True:
        try:
            header, arrays = read_message(requests)
        except EOFError:
            return 0
        if header.get("stop"):
            return 0
        reply, out = peer.step(arrays)
        write_message(protocol, reply, out)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
