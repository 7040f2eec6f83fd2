"""The fixed-step RK4 plant as compiled C, one call per control period.

CasADi's ``rk`` integrator costs about 60 us + 28 us per RK4 step when called from Python (dict arguments,
NumPy -> DM conversion, its MX virtual machine), and under ``lab`` a control period is three of its calls.
Here one RK4 step of ``model.f`` (and the quaternion renormalisation the plant does at the end of each held
piece) is generated as C by CasADi, chained 1..``MAX_SUBSTEPS`` times in one library, built once per machine
through the NMPC's checksum-verified compile cache and called through ``ctypes`` on preallocated buffers
(:mod:`flexbee_opt.native`): a whole period, every piece of it, is one call of a few microseconds.

The arithmetic is the classic RK4 of :mod:`flexbee_opt.rk4` on the same right-hand side, so the states agree
with CasADi's ``rk`` to round-off (tests/test_plant_compiled.py: 1e-12 per period, and a whole ``lab`` flight
against cvodes as the RK4 plant always did). The drawn vehicle's quantities are all entries of p (the arm
through ``FlexbeeModel(arm_parameter=True)``), so one library serves every seed; a model whose source differs
(another scenario's parameters, a contact) is another library, compiled on first use (about a second).
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from . import native
from .rk4 import rk4_states

MAX_SUBSTEPS = 8  # a period's RK4 steps in one call (lab: 5-6); more are chained calls


def rk4_substep(model) -> ca.Function:
    """x+ = one RK4 step of length h of model.f with u and p held, then, when ``renormalise`` is 1, the
    quaternion divided by its norm (0 leaves it: q / (0 |q| + 1) is q exactly)."""
    x, u, p = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("p", model.np)
    h, renormalise = ca.SX.sym("h"), ca.SX.sym("renormalise")
    (x_next,) = rk4_states(lambda state: model.f(state, u, p), x, (), h, 1)
    q = model.state.quaternion
    quaternion = x_next[q] / (renormalise * ca.norm_2(x_next[q]) + (1 - renormalise))
    x_next = ca.vertcat(x_next[:q.start], quaternion, x_next[q.stop:])
    return ca.Function("plant_rk4_substep", [x, u, p, h, renormalise], [x_next])


def substep_chain(substep: ca.Function, model, steps: int) -> ca.Function:
    """``steps`` sub-steps in a row: (x0, U (nu x steps), p, H (steps), N (steps)) -> the states after each."""
    x, U, p = ca.MX.sym("x", model.nx), ca.MX.sym("U", model.nu, steps), ca.MX.sym("p", model.np)
    H, N = ca.MX.sym("H", steps), ca.MX.sym("N", steps)
    states, current = [], x
    for j in range(steps):
        current = substep(current, U[:, j], p, H[j], N[j])
        states.append(current)
    return ca.Function(f"plant_rk4_chain{steps}", [x, U, p, H, N], [ca.horzcat(*states)])


STEM = "flexbee_plant_rk4"


class CompiledRk4:
    """The chained RK4 sub-steps of one model as native kernels sharing one set of buffers: write the start
    state, the inputs, p and the sub-steps' lengths and renormalisation flags, then :meth:`run` (one per plant;
    not thread-safe, the plant's guard keeps it to one thread)."""

    def __init__(self, model, cache_dir: Path | None = None):
        def build():
            substep = rk4_substep(model)
            return [native.dense(substep_chain(substep, model, n)) for n in range(1, MAX_SUBSTEPS + 1)]

        path, chains = native.library(model.f.serialize(), STEM, build, cache_dir)
        self._kernels = [native.NativeKernel(path, chain, STEM) for chain in chains]
        longest = self._kernels[-1]
        self.x, self.u, self.p, self.h, self.renormalise = longest.inputs
        self.states = longest.outputs[0]
        for kernel in self._kernels[:-1]:  # the shorter chains read and write the leading columns of the same arrays
            kernel.inputs[:] = longest.inputs
            kernel.outputs[:] = longest.outputs
            kernel.rebind()

    def run(self, steps: int) -> np.ndarray:
        """Run the first ``steps`` sub-steps set in the buffers from ``self.x``; the states after each (a view)."""
        if not 1 <= steps <= MAX_SUBSTEPS:
            raise ValueError(f"steps must be 1..{MAX_SUBSTEPS}, got {steps}")
        self._kernels[steps - 1]()
        return self.states[:, :steps]
