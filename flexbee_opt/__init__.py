"""flexbee-opt: optimal control and control allocation for the Flexbee soft-nozzle drone."""

from .dynamics import FlexbeeModel
from .effectiveness import Effectiveness, duct_centres, effectiveness_matrix_paper
from .params import FlexbeeParams
from .plant import Plant, PlantHistory
from .svpn import NozzleKinematics

__all__ = [
    "Effectiveness",
    "FlexbeeModel",
    "FlexbeeParams",
    "NozzleKinematics",
    "Plant",
    "PlantHistory",
    "duct_centres",
    "effectiveness_matrix_paper",
]
__version__ = "0.1.0"
