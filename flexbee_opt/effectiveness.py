"""Control effectiveness: from nozzle geometry to the map of nozzle forces onto the body wrench.

Kept apart from allocation (as PX4 keeps ``ActuatorEffectiveness`` apart from ``ControlAllocation``):
this module only says what wrench a set of nozzle forces or commands produces. The matrices are
derived in code from d_i x f_i, with d_i = p_i - a e_z, never typed in.

Wrench convention: w = [Fx, Fy, Fz, Mx, My, Mz] in body FLU axes, moments about the centre of mass.
Forces are stacked nozzle-major: f = [f1x, f1y, f1z, f2x, ..., f4z].
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import svpn
from .params import FlexbeeParams

N_NOZZLES = 4


def duct_centres(params: FlexbeeParams) -> np.ndarray:
    """Duct centres p_i = l (cos psi_i, sin psi_i, 0), one row a nozzle (4x3) [m]."""
    psi = np.asarray(params.nozzle_azimuths)
    return params.arm_length * np.column_stack([np.cos(psi), np.sin(psi), np.zeros(4)])


def body_wrench(forces, arms, params: FlexbeeParams, thrusts=None):
    """Wrench (6) of nozzle forces (12) acting at depths ``arms`` (4) below the duct centres.

    With ``thrusts`` and k_q > 0, adds the fans' reaction torque k_q sigma_i T_i about body z
    (the fans sit in fixed ducts, so their axis is body z whatever the nozzle does).
    """
    centres = duct_centres(params)
    force_sum = 0
    moment_sum = 0
    for i in range(N_NOZZLES):
        f_i = forces[3 * i:3 * i + 3]
        d_i = ca.vertcat(centres[i, 0], centres[i, 1], -arms[i])
        force_sum = force_sum + f_i
        moment_sum = moment_sum + ca.cross(d_i, f_i)
    if thrusts is not None and params.reaction_torque_coefficient > 0:
        spin = params.spin_directions
        yaw = params.reaction_torque_coefficient * sum(spin[i] * thrusts[i] for i in range(N_NOZZLES))
        moment_sum = moment_sum + ca.vertcat(0, 0, yaw)
    return ca.vertcat(force_sum, moment_sum)


def effectiveness_matrix_paper(params: FlexbeeParams) -> np.ndarray:
    """The paper's constant A (6x12) with the fixed arm a = 0.5135 s, in the d x f convention.

    The paper's printed matrix is this one with its three moment rows negated (it writes
    M_i = F_i x d_i); see docs/conventions.md section 8.
    """
    forces = ca.SX.sym("f", 3 * N_NOZZLES)
    wrench = body_wrench(forces, [params.arm_paper] * N_NOZZLES, params)
    return np.array(ca.DM(ca.evalf(ca.jacobian(wrench, forces))))


@dataclass(frozen=True)
class Effectiveness:
    """CasADi Functions of the force-to-wrench maps, paper (fixed arm) and exact (alpha-dependent arm).

    - ``matrix_exact(alpha[4], s[4]) -> A (6x12)``: the exact model's A at the given bend angles.
    - ``wrench_from_forces_paper(f[12]) -> w[6]``.
    - ``wrench_from_forces_exact(f[12], s[4]) -> w[6]``: the arm follows each force's own tilt.
    - ``wrench_from_commands(alpha[4], beta[4], thrust[4], s[4]) -> w[6]``: exact arm, and the
      reaction torque when k_q > 0.
    - ``wrench_from_commands_paper(alpha[4], beta[4], thrust[4]) -> w[6]``: the paper's fixed arm.
    """

    params: FlexbeeParams
    matrix_paper: np.ndarray
    matrix_exact: ca.Function
    wrench_from_forces_paper: ca.Function
    wrench_from_forces_exact: ca.Function
    wrench_from_commands: ca.Function
    wrench_from_commands_paper: ca.Function

    @classmethod
    def from_params(cls, params: FlexbeeParams) -> Effectiveness:
        forces = ca.SX.sym("f", 3 * N_NOZZLES)
        alpha, beta, thrust, s = (ca.SX.sym(n, N_NOZZLES) for n in ("alpha", "beta", "thrust", "s"))
        arms_exact = [svpn.arm_exact(alpha[i], s[i]) for i in range(N_NOZZLES)]
        matrix_exact = ca.jacobian(body_wrench(forces, arms_exact, params), forces)
        arms_from_forces = [svpn.arm_exact_from_force(forces[3 * i:3 * i + 3], s[i]) for i in range(N_NOZZLES)]
        commanded = ca.vertcat(*[thrust[i] * svpn.thrust_direction(alpha[i], beta[i]) for i in range(N_NOZZLES)])
        A_paper = effectiveness_matrix_paper(params)
        return cls(
            params=params,
            matrix_paper=A_paper,
            matrix_exact=ca.Function("matrix_exact", [alpha, s], [matrix_exact], ["alpha", "s"], ["A"]),
            wrench_from_forces_paper=ca.Function("wrench_from_forces_paper", [forces], [ca.mtimes(ca.DM(A_paper), forces)],
                                                 ["f"], ["w"]),
            wrench_from_forces_exact=ca.Function("wrench_from_forces_exact", [forces, s],
                                                 [body_wrench(forces, arms_from_forces, params)], ["f", "s"], ["w"]),
            wrench_from_commands=ca.Function(
                "wrench_from_commands", [alpha, beta, thrust, s],
                [body_wrench(commanded, arms_exact, params, thrusts=thrust)], ["alpha", "beta", "thrust", "s"], ["w"]),
            wrench_from_commands_paper=ca.Function(
                "wrench_from_commands_paper", [alpha, beta, thrust],
                [body_wrench(commanded, [params.arm_paper] * N_NOZZLES, params, thrusts=thrust)],
                ["alpha", "beta", "thrust"], ["w"]),
        )

    def default_lengths(self) -> np.ndarray:
        return np.full(N_NOZZLES, self.params.nozzle_length)

