"""Controllers: the paper's cascaded PID, a locked-nozzle controller, NMPC and the mode manager."""

from .base import ControlOutput, Controller, Mode, NozzleShape, Reference

__all__ = ["ControlOutput", "Controller", "Mode", "NozzleShape", "Reference"]
