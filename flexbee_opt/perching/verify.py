"""Check a plan against its limits by flying its commands open loop in the shared plant.

The plan's inputs are held over each interval, as the plant holds commands; each interval is cut
into ``fine`` plant steps and every limit is checked at every fine step: tilt, thrust, roll, pitch,
body rates, speed, clearance of the body points and nozzle tips from the pipe. The margins are
positive when a limit holds (limit minus worst value).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..dynamics import STATE, FlexbeeModel
from ..plant import Plant
from ..rotations import euler_from_quat
from .ocp import clearance_points
from .result import PerchPlan


@dataclass(frozen=True)
class PlanCheck:
    """Worst values over the re-simulated plan and the margins to the limits (same units)."""

    samples: int
    max_tilt: float
    min_thrust: float
    max_thrust: float
    max_roll: float
    max_pitch: float
    max_rate: float
    max_speed: float
    min_clearance: float
    final_position_error: float
    margins: dict

    @property
    def ok(self) -> bool:
        return all(margin >= 0.0 for margin in self.margins.values())

    def as_dict(self) -> dict:
        return {**{k: float(v) if not isinstance(v, dict) else v for k, v in self.__dict__.items()}, "ok": self.ok}


def verify_plan(plan: PerchPlan, fine: int = 10, method: str = "cvodes") -> PlanCheck:
    problem = plan.problem
    prm, lim = problem.params, problem.limits
    model = FlexbeeModel(prm)
    plant = Plant(model, method=method)
    x0 = model.hover_state()
    x0[:] = plan.states[0]
    plant.reset(x0)
    x_sym, tilt_sym = ca.SX.sym("x", STATE.size), ca.SX.sym("tilt", 8)
    points = ca.Function("points", [x_sym, tilt_sym], [ca.horzcat(*clearance_points(problem, x_sym, tilt_sym))])
    commands = plan.commands
    states, tilts = [plan.states[0]], [plan.tilts[0]]
    for k in range(len(commands)):
        dt = (plan.times[k + 1] - plan.times[k]) / fine
        for _ in range(fine):
            states.append(plant.step(commands[k], dt))
            tilts.append(plan.tilts[k])
    states, tilts = np.array(states), np.array(tilts)
    clearance = np.array([np.min(problem.pipe.distance_to_axis(np.array(points(x, t.reshape(-1))).T))
                          for x, t in zip(states, tilts)]) - problem.pipe.radius
    euler = euler_from_quat(states[:, STATE.quaternion])
    alpha, thrust = np.linalg.norm(plan.tilts, axis=2), plan.thrusts
    check = dict(
        max_tilt=float(np.max(alpha)), min_thrust=float(np.min(thrust)), max_thrust=float(np.max(thrust)),
        max_roll=float(np.max(np.abs(euler[:, 0]))), max_pitch=float(np.max(np.abs(euler[:, 1]))),
        max_rate=float(np.max(np.abs(states[:, STATE.angular_velocity]))),
        max_speed=float(np.max(np.linalg.norm(states[:, STATE.velocity], axis=1))),
        min_clearance=float(np.min(clearance)),
        final_position_error=float(np.linalg.norm(states[-1, STATE.position] - problem.target_position)),
    )
    margins = {
        "tilt": prm.alpha_max - check["max_tilt"], "thrust_min": check["min_thrust"] - prm.thrust_min,
        "thrust_max": prm.thrust_max - check["max_thrust"], "roll": prm.roll_max - check["max_roll"],
        "pitch": prm.pitch_max - check["max_pitch"], "rate": lim.rate_max - check["max_rate"],
        "speed": lim.speed_max - check["max_speed"], "clearance": check["min_clearance"] - lim.clearance,
    }
    # Bounds met to the solver's tolerance count as met (IPOPT's bounds are inclusive up to ~1e-8).
    margins = {name: (0.0 if -1e-7 < value < 0.0 else value) for name, value in margins.items()}
    return PlanCheck(samples=len(states), margins=margins, **check)
