"""The perched mode's controller: the grip shape held, the fans at idle, nothing fed back.

While perched an object (the pipe) carries the vehicle through the nozzles' grip; the fans run at
``thrust_min`` (idle) and the servos hold the reference's nozzle shape. The mode manager runs it for
:attr:`~flexbee_opt.control.base.Mode.PERCHED` and, since it keeps no integrators, hands the release
the ones from before the perch.
"""

from __future__ import annotations

import numpy as np

from ..params import FlexbeeParams
from .base import ControlOutput, Controller, Mode, Reference


class IdleFans(Controller):
    """Perched: hold the reference's nozzle shape, fans at idle (``params.thrust_min``)."""

    name = "idle"

    def __init__(self, params: FlexbeeParams, *, dt: float):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive finite period [s], got {dt!r}")
        self.thrust_min, self.dt = float(params.thrust_min), dt

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        """Nothing to clear: the idle fans keep no state."""

    def compute(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        shape = reference.nozzle_shape
        if shape is None:
            raise ValueError(f"perched at t = {t} s without a nozzle_shape in the reference: nothing to grip with")
        commands = np.concatenate([shape.alpha, shape.beta, np.full(4, self.thrust_min)])
        return ControlOutput(commands=commands, wrench=np.zeros(6), mode=Mode.PERCHED)
