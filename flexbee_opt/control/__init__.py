"""Controllers: the paper's cascaded PID, a locked-nozzle controller, NMPC and the mode manager."""

from .base import ConcurrentUseError, ControlOutput, Controller, Mode, NozzleShape, Reference, Trajectory
from ..shapes import check_locked_shape, grasp_shape
from .locked import LockedNozzleController
from .modes import ModeManager
from .nmpc import NmpcController
from .pid import CascadedPid

__all__ = [
    "CascadedPid",
    "ConcurrentUseError",
    "ControlOutput",
    "Controller",
    "LockedNozzleController",
    "Mode",
    "ModeManager",
    "NmpcController",
    "NozzleShape",
    "Reference",
    "Trajectory",
    "check_locked_shape",
    "grasp_shape",
]
