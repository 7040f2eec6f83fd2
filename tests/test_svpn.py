"""Nozzle kinematics against closed forms, the independent vectors and the paper's printed formulas."""

import math

import casadi as ca
import numpy as np
import pytest

from flexbee_opt import duct_centres, svpn


def _np(value):
    return np.array(ca.DM(value)).reshape(-1)


def _shape_grid(params):
    alphas = np.linspace(0.0, params.alpha_max, 7)
    azimuths = np.linspace(-math.pi, math.pi, 25)  # crosses all four quadrants of b for every gamma
    lengths = np.linspace(params.nozzle_length_min, params.nozzle_length_max, 4)
    return [(a, bb, s) for a in alphas for bb in azimuths for s in lengths]


def test_vectors_ropes_tips_directions(kinematics, params, vectors):
    centres = duct_centres(params)
    for shape in vectors["shapes"]:
        i = shape["nozzle"] - 1
        gamma = params.mount_offsets[i]
        ropes = kinematics.ropes_from_shape(shape["alpha"], shape["beta_bend"], shape["s"], gamma)
        tilt = svpn.tilt_vector(shape["alpha"], shape["beta_bend"])
        np.testing.assert_allclose(_np(ropes), shape["ropes"], atol=1e-14)
        np.testing.assert_allclose(_np(kinematics.tip_position(tilt, shape["s"], centres[i])), shape["tip"], atol=1e-14)
        np.testing.assert_allclose(_np(kinematics.thrust_direction(shape["alpha"], shape["beta"])),
                                   shape["thrust_dir"], atol=1e-14)
        np.testing.assert_allclose(_np(kinematics.exit_direction(tilt)), -np.array(shape["thrust_dir"]), atol=1e-14)


def test_vectors_arm_is_at_nominal_length(kinematics, params, vectors):
    # The vector file's "arm" uses the nominal s = 0.12 m for every shape (its s_default), while the
    # code's arm follows the shape's own arc length: a = s tan(a/2)/a holds for the actual s (see
    # test_arm_is_where_the_thrust_line_crosses_the_axis). At the nominal length both agree.
    for shape in vectors["shapes"]:
        arm = float(kinematics.arm_exact(shape["alpha"], vectors["params"]["s_default"]))
        assert arm == pytest.approx(shape["arm"], abs=1e-14)


def test_ropes_shape_ropes_round_trip(kinematics, params):
    worst = 0.0
    for i, gamma in enumerate(params.mount_offsets):
        for alpha, beta_bend, s in _shape_grid(params):
            ropes = kinematics.ropes_from_shape(alpha, beta_bend, s, gamma)
            alpha2, beta_bend2, s2, _ = kinematics.shape_from_ropes(ropes, gamma)
            again = kinematics.ropes_from_shape(alpha2, beta_bend2, s2, gamma)
            worst = max(worst, np.abs(_np(again) - _np(ropes)).max())
            assert float(s2) == pytest.approx(s, abs=1e-12)
            assert float(alpha2) == pytest.approx(alpha, abs=1e-7 if alpha == 0 else 1e-12)
            if alpha > 0:
                assert math.remainder(float(beta_bend2) - beta_bend, 2 * math.pi) == pytest.approx(0, abs=1e-11)
    assert worst < 1e-12


def test_tilt_round_trip_is_exact_at_straight_shape(kinematics, params):
    for gamma in params.mount_offsets:
        for tilt in ([0.0, 0.0], [0.3, -0.2], [-0.5, 0.4]):
            ropes = kinematics.ropes_from_tilt(tilt, 0.13, gamma)
            tilt2, s2 = kinematics.tilt_from_ropes(ropes, gamma)
            np.testing.assert_allclose(_np(tilt2), tilt, atol=1e-14)
            assert float(s2) == pytest.approx(0.13, abs=1e-15)


def test_papers_printed_beta_formula_fails_where_atan2_holds(params):
    # Printed: arctan((m2 + m3 - 2 m1) / sqrt(3 (m2 - m3))) with quadrant cases on the tip position.
    h, gamma = params.rope_radius, 0.0
    failures = 0
    for b in np.linspace(-3.0, 3.0, 13):
        m = _np(svpn.ropes_from_shape(0.5, b, 0.12, gamma, h))
        corrected = math.atan2(m[1] + m[2] - 2 * m[0], math.sqrt(3) * (m[1] - m[2]))
        assert math.remainder(corrected - b, 2 * math.pi) == pytest.approx(0, abs=1e-12)
        with np.errstate(invalid="ignore"):
            printed = np.arctan((m[1] + m[2] - 2 * m[0]) / np.sqrt(3 * (m[1] - m[2])))
        if not np.isfinite(printed) or abs(math.remainder(printed - b, math.pi)) > 1e-6:
            failures += 1
    assert failures > 0


def test_straight_shape_values_and_gradients_are_finite(params):
    tilt = ca.SX.sym("tilt", 2)
    s = params.nozzle_length
    centre = duct_centres(params)[0]
    expressions = {
        "u": svpn.thrust_direction_from_tilt(tilt),
        "tip": svpn.tip_position(tilt, s, centre),
        "arm": svpn.arm_exact_from_tilt(tilt, s),
        "ropes": svpn.ropes_from_tilt(tilt, s, 0.0, params.rope_radius),
    }
    for name, expr in expressions.items():
        f = ca.Function(name, [tilt], [expr, ca.jacobian(expr, tilt), ca.hessian(ca.sum1(expr), tilt)[0]])
        for value in ([0.0, 0.0], [1e-9, 0.0], [1e-5, -1e-5]):
            for out in f(value):
                assert np.all(np.isfinite(_np(out))), (name, value)
    f = ca.Function("straight", [tilt], [expressions["u"], expressions["tip"], expressions["arm"]])
    u, tip, arm = (_np(v) for v in f([0.0, 0.0]))
    np.testing.assert_allclose(u, [0, 0, 1])
    np.testing.assert_allclose(tip, centre - [0, 0, s])
    assert arm[0] == pytest.approx(s / 2)


def test_series_and_exact_branches_meet_continuously(params):
    # The even functions switch to series below alpha^2 = 1e-8: both sides must agree to rounding.
    for fn in (svpn.sinc, svpn.versine_ratio, svpn.arm_ratio_exact):
        below = float(ca.DM(fn(ca.DM(0.999e-8))))
        above = float(ca.DM(fn(ca.DM(1.001e-8))))
        assert below == pytest.approx(above, rel=1e-10)


def test_arm_limits_and_paper_constant(kinematics, params):
    s = params.nozzle_length
    assert float(kinematics.arm_exact(1e-6, s)) == pytest.approx(s / 2, rel=1e-10)
    assert float(kinematics.arm_exact(math.radians(45), s)) / s == pytest.approx(0.5274, abs=5e-5)
    alphas = np.linspace(0, math.radians(45), 200)
    exact = np.array([float(kinematics.arm_exact(a, s)) for a in alphas])
    assert np.all(np.diff(exact) > 0)
    assert np.max(np.abs(params.arm_paper - exact) / exact) < 0.027


def test_arm_is_where_the_thrust_line_crosses_the_axis(kinematics, params):
    # Geometry check of a = s tan(alpha/2)/alpha with the shape's own s: follow the jet line back
    # from the tip to the undeflected axis of the nozzle.
    centre = duct_centres(params)[1]
    for alpha, beta_bend, s in [(0.3, 1.0, 0.12), (0.7, -2.0, 0.15), (0.05, 3.0, 0.10)]:
        tilt = svpn.tilt_vector(alpha, beta_bend)
        tip = _np(kinematics.tip_position(tilt, s, centre))
        direction = _np(kinematics.exit_direction(tilt))
        t = np.linalg.norm(tip[:2] - centre[:2]) / np.linalg.norm(direction[:2])
        crossing = tip - t * direction
        np.testing.assert_allclose(crossing[:2], centre[:2], atol=1e-14)
        assert -crossing[2] == pytest.approx(float(kinematics.arm_exact(alpha, s)), rel=1e-12)


def test_nozzle_frame_rotation_is_orthogonal_and_matches_vectors(kinematics, vectors):
    data = vectors["Q_nozzle_frame"]
    H = np.array(kinematics.nozzle_frame_transform(data["alpha"], data["b"], 0.12))
    Q = H[:3, :3]
    np.testing.assert_allclose(Q, data["Q"], atol=1e-14)
    for alpha, b in [(0.6, 1.1), (0.0, 2.0), (0.78, -2.5)]:
        Q = np.array(kinematics.nozzle_frame_transform(alpha, b, 0.12))[:3, :3]
        np.testing.assert_allclose(Q @ Q.T, np.eye(3), atol=1e-14)
        assert np.linalg.det(Q) == pytest.approx(1.0)


def test_papers_printed_rotation_is_not_orthogonal():
    a, b = 0.6, 1.1
    ca_, sa, cb, sb = math.cos(a), math.sin(a), math.cos(b), math.sin(b)
    printed = np.array([  # equation (rotation_matrix) of the paper, as printed
        [cb**2 * ca_ + sb**2, cb * sb * ca_ - cb * sa, cb * sa],
        [cb * sb * ca_ - cb * sa, sb**2 * ca_ + cb**2, sb * sa],
        [-cb * sa, -sb * sa, ca_],
    ])
    assert np.abs(printed @ printed.T - np.eye(3)).max() == pytest.approx(0.27, abs=0.01)


def test_nozzle_frame_pose_is_the_body_pose_mirrored(kinematics, params):
    centre = duct_centres(params)[2]
    mirror = np.array(svpn.BODY_FROM_NOZZLE_FRAME)
    for alpha, beta_bend, s in [(0.4, 0.7, 0.12), (0.78, -2.2, 0.15), (0.0, 1.0, 0.11)]:
        H = np.array(kinematics.nozzle_frame_transform(alpha, svpn.nozzle_frame_azimuth(beta_bend), s))
        tilt = svpn.tilt_vector(alpha, beta_bend)
        np.testing.assert_allclose(centre + mirror @ H[:3, 3], _np(kinematics.tip_position(tilt, s, centre)), atol=1e-14)
        np.testing.assert_allclose(mirror @ H[:3, 2], _np(kinematics.exit_direction(tilt)), atol=1e-14)


def test_shortest_rope_is_on_the_bend_side(kinematics, params):
    for gamma in params.mount_offsets:
        for k, theta in enumerate(svpn.ROPE_AZIMUTHS):
            ropes = _np(kinematics.ropes_from_shape(0.5, gamma + theta, 0.12, gamma))
            assert np.argmin(ropes) == k


def test_servo_angles_round_trip_and_sign(kinematics, params):
    ropes = [0.11, 0.12, 0.125]
    angles = _np(kinematics.servo_angles_from_ropes(ropes))
    np.testing.assert_allclose(angles, (0.12 - np.array(ropes)) / params.reel_radius)
    assert angles[0] > 0  # a shorter rope means the reel wound it in
    np.testing.assert_allclose(_np(kinematics.ropes_from_servo_angles(angles)), ropes, atol=1e-15)


def test_functions_accept_mx(kinematics):
    alpha = ca.MX.sym("alpha")
    expr = kinematics.ropes_from_shape(alpha, 0.3, 0.12, 0.0)
    value = ca.Function("f", [alpha], [expr])(0.2)
    np.testing.assert_allclose(_np(value), _np(kinematics.ropes_from_shape(0.2, 0.3, 0.12, 0.0)))
