"""Control effectiveness: from nozzle geometry to the map of nozzle forces onto the body wrench.

Kept apart from allocation (as PX4 keeps ``ActuatorEffectiveness`` apart from ``ControlAllocation``):
this module only says what wrench a set of nozzle forces or commands produces. The matrices are
derived in code from d_i x f_i, with d_i = p_i - a e_z, never typed in: :func:`nozzle_wrench` is the
one place the wrench is assembled, and the plant, the NMPC's prediction, the allocators, the perching
OCP and the locked-mode thrust map all call it.

Wrench convention: w = [Fx, Fy, Fz, Mx, My, Mz] in body FLU axes, moments about the centre of mass.
Forces are stacked nozzle-major: f = [f1x, f1y, f1z, f2x, ..., f4z].
"""

from __future__ import annotations

import math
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


#: Moment arm models: ``exact`` a(alpha) = s tan(alpha / 2) / alpha, ``paper`` the fixed 0.5135 s.
ARMS = ("exact", "paper")


def command_tilts(alpha, beta):
    """Tilt vectors (8) of thrust tilts ``alpha`` (4) and thrust azimuths ``beta`` (4): the bend is toward beta + pi."""
    return ca.vertcat(*[svpn.tilt_vector(alpha[i], beta[i] + math.pi) for i in range(N_NOZZLES)])


def nozzle_wrench(params: FlexbeeParams, *, arm: str, reaction_torque: bool, forces=None, tilts=None,
                  thrusts=None, lengths=None, arm_length=None):
    """The body wrench (6) of the four nozzles: the one place it is assembled (CasADi expression).

    Give either ``forces`` (12; each nozzle's bend is its force's own tilt, its thrust |f_i|) or
    ``tilts`` (8, tilt vectors alpha (cos beta_bend, sin beta_bend)) and ``thrusts`` (4; the forces are
    T_i u(tilt_i)). ``arm``: ``exact`` (the arm a(alpha) of each nozzle's arc length ``lengths`` (4),
    default the nominal s) or ``paper`` (the fixed params.arm_paper). ``reaction_torque``: add the fans'
    k_q sigma_i T_i about body z (the fans sit in fixed ducts, so their axis is body z whatever the
    nozzle does; nothing is added while k_q = 0). There is no default for either choice, so no caller
    drops the fan torque by omission. Moments are d_i x f_i about the centre of mass, d_i = p_i - a_i e_z.
    ``arm_length``: l of the duct centres p_i instead of params.arm_length, e.g. a CasADi symbol so that one
    expression (one compiled plant) serves every drawn arm; the products l cos psi_i are the same either way.
    """
    if arm not in ARMS:
        raise ValueError(f"arm must be one of {ARMS}, got {arm!r}")
    if not isinstance(reaction_torque, bool):
        raise ValueError(f"reaction_torque must be True or False, got {reaction_torque!r}")
    if (forces is None) == (tilts is None) or (tilts is None) != (thrusts is None):
        raise ValueError("give either forces, or tilts and thrusts")
    if lengths is None:
        lengths = [params.nozzle_length] * N_NOZZLES
    if forces is None:
        tilt = [tilts[2 * i:2 * i + 2] for i in range(N_NOZZLES)]
        forces = ca.vertcat(*[thrusts[i] * svpn.thrust_direction_from_tilt(tilt[i]) for i in range(N_NOZZLES)])
        exact_arm = [svpn.arm_exact_from_tilt(tilt[i], lengths[i]) for i in range(N_NOZZLES)]
    else:
        thrusts = [ca.norm_2(forces[3 * i:3 * i + 3]) for i in range(N_NOZZLES)]
        exact_arm = [svpn.arm_exact_from_force(forces[3 * i:3 * i + 3], lengths[i]) for i in range(N_NOZZLES)]
    arms = exact_arm if arm == "exact" else [params.arm_paper] * N_NOZZLES
    if arm_length is None:
        centres = duct_centres(params)
    else:
        psi = np.asarray(params.nozzle_azimuths)
        centres = [[arm_length * float(np.cos(a)), arm_length * float(np.sin(a))] for a in psi]
    force_sum = 0
    moment_sum = 0
    for i in range(N_NOZZLES):
        f_i = forces[3 * i:3 * i + 3]
        d_i = ca.vertcat(centres[i][0], centres[i][1], -arms[i])
        force_sum = force_sum + f_i
        moment_sum = moment_sum + ca.cross(d_i, f_i)
    if reaction_torque and params.reaction_torque_coefficient > 0:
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
    wrench = nozzle_wrench(params, arm="paper", reaction_torque=False, forces=forces)
    return np.array(ca.DM(ca.evalf(ca.jacobian(wrench, forces))))


@dataclass(frozen=True)
class Effectiveness:
    """CasADi Functions of :func:`nozzle_wrench` for the paper (fixed arm) and exact (alpha-dependent arm) models.

    - ``matrix_paper``: the paper's constant A (6x12), no reaction torque.
    - ``wrench_from_forces_paper(f[12]) -> w[6]``: A f.
    - ``wrench_from_forces_exact(f[12], s[4]) -> w[6]``: the arm follows each force's own tilt, and the
      reaction torque k_q sigma_i |f_i| when k_q > 0 (what the exact allocator and the NMPC predict).
    - ``matrix_exact(f[12], s[4]) -> J (6x12)``: the Jacobian of ``wrench_from_forces_exact`` in f. The
      wrench is positively homogeneous of degree 1 in f (the arm depends on the direction only), so
      J(f) f = w(f); J itself differs from the fixed-arm matrix by the arm's own change with the tilt.
    - ``wrench_from_commands(alpha[4], beta[4], thrust[4], s[4]) -> w[6]``: exact arm, reaction torque.
    - ``wrench_from_commands_paper(alpha[4], beta[4], thrust[4]) -> w[6]``: the paper's fixed arm,
      reaction torque.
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
        exact_of_forces = nozzle_wrench(params, arm="exact", reaction_torque=True, forces=forces, lengths=s)
        tilts = command_tilts(alpha, beta)
        A_paper = effectiveness_matrix_paper(params)
        F = ca.Function
        return cls(
            params=params,
            matrix_paper=A_paper,
            matrix_exact=F("matrix_exact", [forces, s], [ca.jacobian(exact_of_forces, forces)], ["f", "s"], ["A"]),
            wrench_from_forces_paper=F("wrench_from_forces_paper", [forces], [ca.mtimes(ca.DM(A_paper), forces)],
                                       ["f"], ["w"]),
            wrench_from_forces_exact=F("wrench_from_forces_exact", [forces, s], [exact_of_forces], ["f", "s"], ["w"]),
            wrench_from_commands=F(
                "wrench_from_commands", [alpha, beta, thrust, s],
                [nozzle_wrench(params, arm="exact", reaction_torque=True, tilts=tilts, thrusts=thrust, lengths=s)],
                ["alpha", "beta", "thrust", "s"], ["w"]),
            wrench_from_commands_paper=F(
                "wrench_from_commands_paper", [alpha, beta, thrust],
                [nozzle_wrench(params, arm="paper", reaction_torque=True, tilts=tilts, thrusts=thrust)],
                ["alpha", "beta", "thrust"], ["w"]),
        )

    def default_lengths(self) -> np.ndarray:
        return np.full(N_NOZZLES, self.params.nozzle_length)

