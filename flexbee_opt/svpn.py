"""Kinematics of one soft vector propulsion nozzle (SVPN), piecewise constant curvature.

A nozzle's shape is (alpha, beta_bend, s): bend angle, bend azimuth in the body x-y plane and arc
length. The thrust points along u(alpha, beta) with beta = beta_bend + pi: the jet leaves toward the
bend, so the vehicle is pushed the other way (docs/conventions.md section 3). Code names keep ``beta`` (thrust
azimuth) and ``beta_bend`` (bend azimuth) apart.

Everything here is a CasADi expression of its inputs, so the same formulas serve numbers, SX and MX.
Formulas that divide by alpha are written through the tilt vector (a_x, a_y) = alpha (cos beta_bend,
sin beta_bend) and even series in alpha^2 near the straight shape, so values and gradients stay
finite at alpha = 0 (the nonsingular form of Della Santina et al., 2020).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

from .params import FlexbeeParams

#: Rope azimuths relative to the mounting offset gamma_i (docs/conventions.md section 3).
ROPE_AZIMUTHS = (math.pi / 2, math.pi / 2 + 2 * math.pi / 3, math.pi / 2 + 4 * math.pi / 3)

#: Below this alpha^2 the even functions of alpha switch to their Taylor series. At alpha = 1e-4 the
#: truncated series errors are below 1e-20 relative, far under double precision.
_SERIES_SWITCH = 1e-8

#: The paper's nozzle frame looks down the undeflected nozzle: a half turn about body x maps it to
#: body axes. Its azimuths are therefore the mirror images (negatives) of body azimuths.
BODY_FROM_NOZZLE_FRAME = ca.DM([[1, 0, 0], [0, -1, 0], [0, 0, -1]])


def _even(alpha_sq, exact, series):
    """Evaluate an even function of alpha exactly away from 0 and by its series near 0."""
    small = alpha_sq < _SERIES_SWITCH
    safe_sq = ca.if_else(small, _SERIES_SWITCH, alpha_sq)
    return ca.if_else(small, series(alpha_sq), exact(ca.sqrt(safe_sq)))


def sinc(alpha_sq):
    """sin(alpha) / alpha as a smooth function of alpha^2."""
    return _even(alpha_sq, lambda a: ca.sin(a) / a, lambda q: 1 - q / 6 + q**2 / 120)


def versine_ratio(alpha_sq):
    """(1 - cos alpha) / alpha^2 as a smooth function of alpha^2."""
    # 1 - cos a = 2 sin^2(a/2) avoids the cancellation of 1 - cos a at small a.
    return _even(alpha_sq, lambda a: 0.5 * (ca.sin(a / 2) / (a / 2)) ** 2, lambda q: 0.5 - q / 24 + q**2 / 720)


def arm_ratio_exact(alpha_sq):
    """tan(alpha / 2) / alpha, the exact moment arm over s, as a smooth function of alpha^2."""
    return _even(alpha_sq, lambda a: ca.tan(a / 2) / a, lambda q: 0.5 + q / 24 + q**2 / 240)


def wrap_angle(angle):
    """Angle wrapped into (-pi, pi]."""
    return ca.atan2(ca.sin(angle), ca.cos(angle))


# --- thrust direction -------------------------------------------------------------------------
def thrust_direction(alpha, beta):
    """Unit thrust direction u(alpha, beta) in body axes."""
    return ca.vertcat(ca.sin(alpha) * ca.cos(beta), ca.sin(alpha) * ca.sin(beta), ca.cos(alpha))


def tilt_vector(alpha, beta_bend):
    """Tilt vector (a_x, a_y) = alpha (cos beta_bend, sin beta_bend)."""
    return ca.vertcat(alpha * ca.cos(beta_bend), alpha * ca.sin(beta_bend))


def thrust_direction_from_tilt(tilt):
    """u from the tilt vector; the thrust's horizontal part points away from the bend."""
    alpha_sq = ca.sumsqr(tilt)
    horizontal = -sinc(alpha_sq) * tilt
    # cos(alpha) = 1 - alpha^2 (1 - cos alpha) / alpha^2, smooth in alpha^2.
    return ca.vertcat(horizontal, 1 - alpha_sq * versine_ratio(alpha_sq))


# --- ropes <-> shape --------------------------------------------------------------------------
def rope_directions(gamma):
    """The three rope azimuth unit vectors (3x2) of a nozzle mounted at offset gamma."""
    return ca.vertcat(*[ca.horzcat(ca.cos(gamma + t), ca.sin(gamma + t)) for t in ROPE_AZIMUTHS])


def ropes_from_tilt(tilt, s, gamma, h):
    """Rope lengths m_k = s - h (a_x cos theta_k + a_y sin theta_k): linear, smooth everywhere."""
    return s - h * ca.mtimes(rope_directions(gamma), tilt)


def ropes_from_shape(alpha, beta_bend, s, gamma, h):
    """Rope lengths (m1, m2, m3) of a nozzle bent by alpha toward beta_bend, arc length s."""
    return ropes_from_tilt(tilt_vector(alpha, beta_bend), s, gamma, h)


def tilt_from_ropes(ropes, gamma, h):
    """(tilt vector, s) from rope lengths: the exact inverse of :func:`ropes_from_tilt`."""
    m1, m2, m3 = ropes[0], ropes[1], ropes[2]
    local = ca.vertcat(math.sqrt(3) * (m2 - m3), m2 + m3 - 2 * m1) / (3 * h)
    rotation = ca.vertcat(ca.horzcat(ca.cos(gamma), -ca.sin(gamma)), ca.horzcat(ca.sin(gamma), ca.cos(gamma)))
    return ca.mtimes(rotation, local), (m1 + m2 + m3) / 3


def shape_from_ropes(ropes, gamma, h):
    """(alpha, beta_bend, s, r) from rope lengths with the corrected beta formula.

    alpha = 2 q / (3 h), r = (m1 + m2 + m3) h / (2 q), b = atan2(m2 + m3 - 2 m1, sqrt(3) (m2 - m3)):
    the paper prints arctan((m2 + m3 - 2 m1) / sqrt(3 (m2 - m3))) with three quadrant cases, which
    misplaces the square root and the quadrants (docs/conventions.md section 8). r is infinite when straight.
    """
    m1, m2, m3 = ropes[0], ropes[1], ropes[2]
    # q^2 = m1^2 + m2^2 + m3^2 - m1 m2 - m1 m3 - m2 m3, written as a sum of squares: never negative.
    q = ca.sqrt(((m1 - m2) ** 2 + (m1 - m3) ** 2 + (m2 - m3) ** 2) / 2)
    alpha = 2 * q / (3 * h)
    s = (m1 + m2 + m3) / 3
    b = ca.atan2(m2 + m3 - 2 * m1, math.sqrt(3) * (m2 - m3))
    radius = (m1 + m2 + m3) * h / (2 * q)
    return alpha, wrap_angle(b + gamma), s, radius


# --- end pose -------------------------------------------------------------------------------
def tip_position(tilt, s, duct_centre):
    """Tip (exit centre) in body axes: p_i + r (1 - cos a) (cos bb, sin bb, 0) - r sin a e_z."""
    alpha_sq = ca.sumsqr(tilt)
    horizontal = s * versine_ratio(alpha_sq) * tilt
    return duct_centre + ca.vertcat(horizontal, -s * sinc(alpha_sq))


def exit_direction(tilt):
    """Direction in which the jet leaves the tip, body axes: -u."""
    return -thrust_direction_from_tilt(tilt)


def nozzle_frame_rotation(alpha, b):
    """The paper's Q = Rz(b) Ry(alpha) Rz(-b), corrected (the printed (1,2), (2,1) entries are wrong)."""
    ca_, sa, cb, sb = ca.cos(alpha), ca.sin(alpha), ca.cos(b), ca.sin(b)
    return ca.vertcat(
        ca.horzcat(cb**2 * ca_ + sb**2, cb * sb * (ca_ - 1), cb * sa),
        ca.horzcat(cb * sb * (ca_ - 1), sb**2 * ca_ + cb**2, sb * sa),
        ca.horzcat(-cb * sa, -sb * sa, ca_),
    )


def nozzle_frame_translation(alpha, b, s):
    """The paper's P = r (cos b (1 - cos a), sin b (1 - cos a), sin a), written with s = r alpha."""
    alpha_sq = alpha**2
    bend = s * alpha * versine_ratio(alpha_sq)
    return ca.vertcat(bend * ca.cos(b), bend * ca.sin(b), s * sinc(alpha_sq))


def nozzle_frame_transform(alpha, b, s):
    """The paper's homogeneous transform H(alpha, b, r) from the tip frame to the nozzle frame."""
    top = ca.horzcat(nozzle_frame_rotation(alpha, b), nozzle_frame_translation(alpha, b, s))
    return ca.vertcat(top, ca.DM([[0, 0, 0, 1]]))


def nozzle_frame_azimuth(beta_bend):
    """Bend azimuth in the paper's nozzle frame from the body bend azimuth (the mirror image)."""
    return -beta_bend


# --- moment arm -------------------------------------------------------------------------------
def arm_exact(alpha, s):
    """Exact equivalent action point a(alpha) = s tan(alpha / 2) / alpha below the duct centre."""
    return s * arm_ratio_exact(alpha**2)


def arm_exact_from_tilt(tilt, s):
    return s * arm_ratio_exact(ca.sumsqr(tilt))


def arm_exact_from_force(force, s):
    """Exact arm with alpha the tilt of the force itself, alpha = atan2(|f_xy|, f_z).

    The tiny offset under the square root keeps the gradient finite (zero) at a vertical force.
    """
    alpha = ca.atan2(ca.sqrt(force[0] ** 2 + force[1] ** 2 + 1e-300), force[2])
    return s * arm_ratio_exact(alpha**2)


# --- servos -----------------------------------------------------------------------------------
def servo_angles_from_ropes(ropes, rope_zero, reel_radius):
    """Servo angles [rad]: positive winds the rope in. Zero is the straight nozzle of length rope_zero."""
    return (rope_zero - ropes) / reel_radius


def ropes_from_servo_angles(angles, rope_zero, reel_radius):
    return rope_zero - reel_radius * angles


@dataclass(frozen=True)
class NozzleKinematics:
    """The SVPN formulas as CasADi Functions with the vehicle's h, s and reel radius baked in.

    Each attribute is a ``casadi.Function``: call it with floats, NumPy arrays, DM, SX or MX.
    ``gamma`` is the nozzle's mounting offset (``params.mount_offsets[i]``).
    """

    ropes_from_shape: ca.Function  # (alpha, beta_bend, s, gamma) -> ropes[3]
    shape_from_ropes: ca.Function  # (ropes[3], gamma) -> (alpha, beta_bend, s, r)
    ropes_from_tilt: ca.Function  # (tilt[2], s, gamma) -> ropes[3]
    tilt_from_ropes: ca.Function  # (ropes[3], gamma) -> (tilt[2], s)
    thrust_direction: ca.Function  # (alpha, beta) -> u[3]
    thrust_direction_from_tilt: ca.Function  # (tilt[2]) -> u[3]
    tip_position: ca.Function  # (tilt[2], s, duct_centre[3]) -> tip[3]
    exit_direction: ca.Function  # (tilt[2]) -> direction[3]
    nozzle_frame_transform: ca.Function  # (alpha, b, s) -> H 4x4 (paper's frame)
    arm_exact: ca.Function  # (alpha, s) -> a
    servo_angles_from_ropes: ca.Function  # (ropes[3]) -> angles[3]
    ropes_from_servo_angles: ca.Function  # (angles[3]) -> ropes[3]

    @classmethod
    def from_params(cls, params: FlexbeeParams) -> NozzleKinematics:
        h, reel, s0 = params.rope_radius, params.reel_radius, params.nozzle_length
        alpha, beta, s, gamma, b = (ca.SX.sym(n) for n in ("alpha", "beta", "s", "gamma", "b"))
        tilt, ropes, centre, angles = ca.SX.sym("tilt", 2), ca.SX.sym("ropes", 3), ca.SX.sym("p", 3), ca.SX.sym("servo", 3)
        shape = shape_from_ropes(ropes, gamma, h)
        tilt_s = tilt_from_ropes(ropes, gamma, h)
        F = ca.Function
        return cls(
            ropes_from_shape=F("ropes_from_shape", [alpha, beta, s, gamma], [ropes_from_shape(alpha, beta, s, gamma, h)],
                               ["alpha", "beta_bend", "s", "gamma"], ["ropes"]),
            shape_from_ropes=F("shape_from_ropes", [ropes, gamma], list(shape),
                               ["ropes", "gamma"], ["alpha", "beta_bend", "s", "r"]),
            ropes_from_tilt=F("ropes_from_tilt", [tilt, s, gamma], [ropes_from_tilt(tilt, s, gamma, h)],
                              ["tilt", "s", "gamma"], ["ropes"]),
            tilt_from_ropes=F("tilt_from_ropes", [ropes, gamma], list(tilt_s), ["ropes", "gamma"], ["tilt", "s"]),
            thrust_direction=F("thrust_direction", [alpha, beta], [thrust_direction(alpha, beta)], ["alpha", "beta"], ["u"]),
            thrust_direction_from_tilt=F("thrust_direction_from_tilt", [tilt], [thrust_direction_from_tilt(tilt)],
                                         ["tilt"], ["u"]),
            tip_position=F("tip_position", [tilt, s, centre], [tip_position(tilt, s, centre)],
                           ["tilt", "s", "duct_centre"], ["tip"]),
            exit_direction=F("exit_direction", [tilt], [exit_direction(tilt)], ["tilt"], ["direction"]),
            nozzle_frame_transform=F("nozzle_frame_transform", [alpha, b, s], [nozzle_frame_transform(alpha, b, s)],
                                     ["alpha", "b", "s"], ["H"]),
            arm_exact=F("arm_exact", [alpha, s], [arm_exact(alpha, s)], ["alpha", "s"], ["a"]),
            servo_angles_from_ropes=F("servo_angles_from_ropes", [ropes], [servo_angles_from_ropes(ropes, s0, reel)],
                                      ["ropes"], ["angles"]),
            ropes_from_servo_angles=F("ropes_from_servo_angles", [angles], [ropes_from_servo_angles(angles, s0, reel)],
                                      ["angles"], ["ropes"]),
        )
