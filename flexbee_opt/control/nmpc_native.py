"""The NMPC controller's own per-period CasADi calls as compiled kernels (:mod:`flexbee_opt.native`).

Each period the controller predicts its state forward through the commands in flight (the OCP's
``advance``: two pieces for the disturbance estimate's one-step prediction, one for the compute delay) and
evaluates the model's wrench of the command it sends. Called from Python, each CasADi Function call costs
tens of microseconds in argument conversion (DM in, DM out) before any arithmetic; a native kernel is a
few microseconds on preallocated buffers. The generated C is CasADi's code of the same SX functions, so the
results are the same to round-off (tests/test_nmpc.py compares both).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import native
from .ocp import NmpcOcp

STEM = "flexbee_nmpc_prediction"


class PredictionKernels:
    """``advance`` (x, u, p, h) -> x(h), ``wrench`` (body state, forces) and ``sensitivity`` (z, p) -> the thrust-gain
    and CoM estimate's regressor of one OCP, compiled and cached."""

    def __init__(self, ocp: NmpcOcp, cache_dir: Path | None = None):
        path, functions = native.library(ocp.fingerprint(), STEM,
                                         lambda: [native.dense(ocp.advance), native.dense(ocp.model.wrench),
                                                         native.dense(ocp.adaptation_sensitivity)], cache_dir)
        self._advance = native.NativeKernel(path, functions[0], STEM)
        self._wrench = native.NativeKernel(path, functions[1], STEM)
        self._sensitivity = native.NativeKernel(path, functions[2], STEM)
        self._advance.inputs[1][:] = 0.0  # the attitude slack does not enter the prediction

    def advance(self, z: np.ndarray, command: np.ndarray, p: np.ndarray, duration: float) -> np.ndarray:
        """The OCP state ``duration`` [s] after ``z`` under the nozzle forces ``command`` (12), parameters ``p``."""
        k = self._advance
        k.inputs[0][:], k.inputs[1][0:command.size], k.inputs[2][:], k.inputs[3][0] = z, command, p, duration
        k()
        return k.outputs[0].copy()

    def wrench(self, body: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """The model's body wrench (6) of the nozzle forces (12) at the rigid-body state ``body`` (13)."""
        k = self._wrench
        k.inputs[0][:], k.inputs[1][:] = body, forces
        k()
        return k.outputs[0].copy()

    def sensitivity(self, z: np.ndarray, p: np.ndarray) -> np.ndarray:
        """d(m v', J w') / d(g, r) (6 x 4) at the OCP state ``z``, parameters ``p`` (``NmpcOcp.adaptation_sensitivity``)."""
        k = self._sensitivity
        k.inputs[0][:], k.inputs[1][:] = z, p
        k()
        return k.outputs[0].copy()
