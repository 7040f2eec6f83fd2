"""Grasp planning: object models and the pre-grasp / grasp / grip nozzle shapes that envelop them."""

from .objects import Cylinder, GraspObject, Plate, Sphere
from .planner import GraspOptions, GraspResult, GraspShape, nozzle_arc_points, plan_grasp, plan_grasp_with_yaw

__all__ = ["Cylinder", "GraspObject", "GraspOptions", "GraspResult", "GraspShape", "Plate", "Sphere",
           "nozzle_arc_points", "plan_grasp", "plan_grasp_with_yaw"]
