"""Effectiveness matrices derived from geometry, checked against the paper, the vectors and each other."""

import math

import numpy as np
import pytest

from flexbee_opt import Effectiveness, duct_centres
from flexbee_opt.effectiveness import effectiveness_matrix_paper


def papers_printed_A(params):
    """Equation (A) of the paper, typed in as printed (moment rows from M_i = F_i x d_i)."""
    a, c = params.arm_paper, math.sqrt(2) / 2 * params.arm_length
    return np.array([
        [1, 0, 0] * 4,
        [0, 1, 0] * 4,
        [0, 0, 1] * 4,
        [0, -a, -c, 0, -a, -c, 0, -a, c, 0, -a, c],
        [a, 0, c, a, 0, -c, a, 0, -c, a, 0, c],
        [c, -c, 0, c, c, 0, -c, c, 0, -c, -c, 0],
    ], dtype=float)


def test_printed_A_is_code_A_with_moment_rows_negated(params, effectiveness):
    A = effectiveness.matrix_paper
    printed = papers_printed_A(params)
    np.testing.assert_allclose(printed[:3], A[:3], atol=1e-15)
    np.testing.assert_allclose(printed[3:], -A[3:], atol=1e-15)
    assert np.linalg.matrix_rank(A) == 6


def test_A_matches_vectors_and_pinv_forces(effectiveness, vectors):
    A = effectiveness.matrix_paper
    np.testing.assert_allclose(A, vectors["A_paper_model"], atol=1e-15)
    A_pinv = A.T @ np.linalg.inv(A @ A.T)
    for case in vectors["pinv"]:
        np.testing.assert_allclose(A_pinv @ np.array(case["wrench"]), case["forces"], atol=1e-12)


def _forces(alpha, beta, thrust):
    return np.concatenate([t * np.array([math.sin(a) * math.cos(b), math.sin(a) * math.sin(b), math.cos(a)])
                           for a, b, t in zip(alpha, beta, thrust)])


def test_exact_wrench_at_the_papers_arm_equals_paper_wrench(params, effectiveness, kinematics):
    # a(alpha) = 0.5135 s has one root in (0, 45 deg); there the exact model's wrench equals the paper's.
    lo, hi = 1e-6, params.alpha_max
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if float(kinematics.arm_exact(mid, params.nozzle_length)) < params.arm_paper else (lo, mid)
    rng = np.random.default_rng(5)
    for _ in range(5):
        forces = _forces([lo] * 4, rng.uniform(-math.pi, math.pi, 4), rng.uniform(0.2, 8.0, 4))
        exact = np.array(effectiveness.wrench_from_forces_exact(forces, effectiveness.default_lengths())).ravel()
        np.testing.assert_allclose(exact, effectiveness.matrix_paper @ forces, atol=1e-12)


def test_command_wrench_equals_force_wrench_and_jacobian_times_forces(effectiveness):
    # The exact wrench is positively homogeneous of degree 1 in f (the arm depends on the direction only):
    # Euler's theorem gives J(f) f = w(f) for its true Jacobian J.
    rng = np.random.default_rng(3)
    for _ in range(20):
        alpha = rng.uniform(0, math.radians(45), 4)
        beta = rng.uniform(-math.pi, math.pi, 4)
        thrust = rng.uniform(0.2, 8.0, 4)
        s = rng.uniform(0.10, 0.15, 4)
        forces = _forces(alpha, beta, thrust)
        w_commands = np.array(effectiveness.wrench_from_commands(alpha, beta, thrust, s)).ravel()
        w_matrix = np.array(effectiveness.matrix_exact(forces, s)) @ forces
        w_forces = np.array(effectiveness.wrench_from_forces_exact(forces, s)).ravel()
        np.testing.assert_allclose(w_commands, w_forces, atol=1e-12)
        np.testing.assert_allclose(w_matrix, w_forces, atol=1e-12)


@pytest.mark.parametrize("reaction_torque_coefficient", [0.0, 0.01])
def test_exact_matrix_is_the_jacobian_of_the_exact_wrench(params, reaction_torque_coefficient):
    effectiveness = Effectiveness.from_params(params.with_(reaction_torque_coefficient=reaction_torque_coefficient))
    rng = np.random.default_rng(7)
    s = effectiveness.default_lengths()
    worst_fixed_arm = 0.0
    for _ in range(10):
        forces = _forces(rng.uniform(math.radians(5), math.radians(45), 4), rng.uniform(-math.pi, math.pi, 4),
                         rng.uniform(0.5, 8.0, 4))
        jacobian = np.array(effectiveness.matrix_exact(forces, s))
        step = 1e-6
        central = np.column_stack([
            (np.array(effectiveness.wrench_from_forces_exact(forces + step * e, s)).ravel()
             - np.array(effectiveness.wrench_from_forces_exact(forces - step * e, s)).ravel()) / (2 * step)
            for e in np.eye(12)])
        np.testing.assert_allclose(jacobian, central, atol=1e-8)
        # the matrix with each arm held fixed at its force's tilt is not the Jacobian: it misses da/df
        fixed = np.zeros((6, 12))
        for i, centre in enumerate(duct_centres(params)):
            f_i = forces[3 * i:3 * i + 3]
            alpha = math.atan2(math.hypot(f_i[0], f_i[1]), f_i[2])
            d = centre - [0.0, 0.0, s[i] * math.tan(alpha / 2) / alpha]
            fixed[:3, 3 * i:3 * i + 3] = np.eye(3)
            fixed[3:, 3 * i:3 * i + 3] = [[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]]
            fixed[5, 3 * i:3 * i + 3] += reaction_torque_coefficient * params.spin_directions[i] * f_i / np.linalg.norm(f_i)
        np.testing.assert_allclose(fixed @ forces, jacobian @ forces, atol=1e-12)  # same wrench at f ...
        worst_fixed_arm = max(worst_fixed_arm, np.abs(fixed[3:5] - jacobian[3:5]).max() / np.abs(jacobian[3:5]).max())
    assert worst_fixed_arm > 0.01  # ... but not the same derivative


def test_moment_rows_are_the_cross_product_of_arm_and_force(params, effectiveness):
    centres = duct_centres(params)
    A = effectiveness.matrix_paper
    rng = np.random.default_rng(0)
    f = rng.normal(size=12)
    expected = sum(np.cross(centres[i] - [0, 0, params.arm_paper], f[3 * i:3 * i + 3]) for i in range(4))
    np.testing.assert_allclose(A[3:] @ f, expected, atol=1e-14)


def test_symmetry_quarter_turn_permutes_nozzles(effectiveness):
    # Turning the body by 90 deg about z maps nozzle i onto nozzle i+1: the wrench turns with it.
    rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=float)
    rng = np.random.default_rng(1)
    f = rng.normal(size=12).reshape(4, 3)
    turned = np.roll(f @ rz.T, 1, axis=0)  # nozzle i's turned force acts at nozzle i+1
    w, w_turned = effectiveness.matrix_paper @ f.ravel(), effectiveness.matrix_paper @ turned.ravel()
    np.testing.assert_allclose(w_turned[:3], rz @ w[:3], atol=1e-14)
    np.testing.assert_allclose(w_turned[3:], rz @ w[3:], atol=1e-14)


def test_reaction_torque_adds_yaw_with_spin_pattern(params):
    effectiveness = Effectiveness.from_params(params.with_(reaction_torque_coefficient=0.01))
    thrust = np.array([3.0, 2.0, 3.0, 2.0])
    w = np.array(effectiveness.wrench_from_commands(np.zeros(4), np.zeros(4), thrust, np.full(4, 0.12))).ravel()
    assert w[5] == pytest.approx(0.01 * (3 - 2 + 3 - 2))
    np.testing.assert_allclose(w[:5], [0, 0, 10, 0, 0], atol=1e-14)


def test_matrix_helper_matches_dataclass(params, effectiveness):
    np.testing.assert_array_equal(effectiveness_matrix_paper(params), effectiveness.matrix_paper)
