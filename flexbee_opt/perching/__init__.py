"""Perching trajectory optimisation: the approach to the pre-grasp pose above a pipe."""

from .ocp import SOLVERS, solve_perch
from .problem import OBJECTIVES, PerchLimits, PerchProblem, PerchScenario, load_perch_scenario
from .result import PerchPlan, commands_from_tilts
from .verify import PlanCheck, verify_plan

__all__ = ["OBJECTIVES", "SOLVERS", "PerchLimits", "PerchPlan", "PerchProblem", "PerchScenario", "PlanCheck",
           "commands_from_tilts", "load_perch_scenario", "solve_perch", "verify_plan"]
