"""Controllers: the paper's cascaded PID, a locked-nozzle controller, NMPC and the mode manager."""

from .base import ControlOutput, Controller, Mode, NozzleShape, Reference, Trajectory

__all__ = ["ControlOutput", "Controller", "Mode", "NozzleShape", "Reference", "Trajectory"]
