"""Grasp planner: tips on the surface, infeasible objects reported (and truly infeasible), locked-mode rank."""

import math

import casadi as ca
import numpy as np
import pytest

from flexbee_opt import duct_centres, svpn
from flexbee_opt.grasp import Cylinder, GraspOptions, Plate, Sphere, nozzle_arc_points, plan_grasp, plan_grasp_with_yaw

#: The airframe's inner span: opposite duct centres are 2 l = 0.2 m apart; the two rows of nozzles
#: that straddle a pipe along body x are l sqrt(2) = 0.141 m apart.
OBJECTS = {
    "sphere larger than the span (0.24 m)": Sphere([0.0, 0.0, -0.14], 0.12),
    "sphere smaller than the span (0.12 m)": Sphere([0.0, 0.0, -0.12], 0.06),
    "pipe smaller than the rows' span": Cylinder([0.0, 0.0, -0.14], 0.05, [1.0, 0.0, 0.0]),
    "pipe larger than the rows' span": Cylinder([0.0, 0.0, -0.2], 0.09, [0.0, 1.0, 0.0]),
    "pole": Cylinder([0.0, 0.0, -0.03], 0.05, [0.0, 0.0, 1.0]),
    "plate": Plate([0.0, 0.0, -0.03], [0.0, 1.0, 0.0], 0.04),
}


def _independent_distance(obj, point):
    """Signed distance written out again per shape, not through the objects' own code."""
    if isinstance(obj, Sphere):
        return math.dist(point, obj.centre) - obj.radius
    if isinstance(obj, Cylinder) and not obj.vertical:
        d = point - obj.centre
        return float(np.linalg.norm(np.cross(d, obj.axis))) - obj.radius
    if isinstance(obj, Cylinder):
        across, above = math.hypot(point[0] - obj.centre[0], point[1] - obj.centre[1]) - obj.radius, point[2] - obj.centre[2]
    else:
        across = abs(float((point - obj.top_centre) @ obj.normal)) - obj.thickness / 2
        above = point[2] - obj.top_centre[2]
    if above <= 0:  # beside the side face, or inside
        return across if across > 0 else max(across, above)
    return math.hypot(max(across, 0.0), above)  # above the top: to its edge or its face


@pytest.mark.parametrize("name", list(OBJECTS))
def test_grasp_tips_land_on_the_surface(params, kinematics, name):
    obj = OBJECTS[name]
    result = plan_grasp(params, obj)
    assert result.feasible, result.reason
    centres = duct_centres(params)
    for i in range(4):
        tip = np.array(kinematics.tip_position(result.grasp.tilt[i], result.grasp.s[i], centres[i])).ravel()
        assert abs(_independent_distance(obj, tip)) < 1e-3  # the requirement: within 1 mm
        assert abs(_independent_distance(obj, tip)) < 1e-8  # what the bisection actually gives
        assert result.grasp.alpha[i] <= params.alpha_max + 1e-12
        assert params.nozzle_length_min <= result.grasp.s[i] <= params.nozzle_length_max
        # The open shape clears the object by the margin along the whole nozzle; the grasp does not cut it.
        open_arc = nozzle_arc_points(result.pre_grasp.tilt[i], result.pre_grasp.s[i], centres[i])[0]
        assert min(_independent_distance(obj, p) for p in open_arc) >= GraspOptions().clearance
        grasp_arc = nozzle_arc_points(result.grasp.tilt[i], result.grasp.s[i], centres[i])[0]
        assert min(_independent_distance(obj, p) for p in grasp_arc) > -2e-4


def test_larger_objects_are_held_by_opening_smaller_by_closing(params):
    """Over a sphere wider than the span the tips rest on it bent outward; round a smaller one, inward."""
    psi = np.asarray(params.nozzle_azimuths)
    big = plan_grasp(params, OBJECTS["sphere larger than the span (0.24 m)"]).grasp
    small = plan_grasp(params, OBJECTS["sphere smaller than the span (0.12 m)"]).grasp
    outward = np.cos(big.beta_bend - psi)
    inward = np.cos(small.beta_bend - psi)
    assert np.all(outward > 0.99) and np.all(inward < -0.99)


def test_bisection_agrees_with_a_casadi_newton_root(params):
    """The tip distance along one nozzle's closing plane, solved again by CasADi's Newton rootfinder."""
    sphere = OBJECTS["sphere smaller than the span (0.12 m)"]
    result = plan_grasp(params, sphere)
    centre = duct_centres(params)[0]
    direction = np.array([math.cos(result.grasp.beta_bend[0]), math.sin(result.grasp.beta_bend[0])])
    theta, s = ca.SX.sym("theta"), float(result.grasp.s[0])
    tip = svpn.tip_position(theta * ca.DM(direction), s, ca.DM(centre))
    residual = ca.Function("g", [theta], [ca.norm_2(tip - ca.DM(sphere.centre)) - sphere.radius])
    newton = ca.rootfinder("newton_root", "newton", residual)
    root = float(newton(result.grasp.alpha[0] + 0.05))
    assert root == pytest.approx(result.grasp.alpha[0], abs=1e-9)


def test_unreachable_object_is_reported_and_truly_unreachable(params, kinematics):
    tiny = Sphere([0.0, 0.0, -0.1], 0.02)
    result = plan_grasp(params, tiny)
    assert not result.feasible and result.grasp is None and result.pre_grasp is None
    assert "alpha_max" in result.reason
    # Brute force over every bend toward the sphere and every length: no tip ever reaches it.
    centre = duct_centres(params)[0]
    direction = -centre[:2] / np.linalg.norm(centre[:2])
    closest = min(_independent_distance(tiny, np.array(kinematics.tip_position(a * direction, s, centre)).ravel())
                  for a in np.linspace(0, params.alpha_max, 91)
                  for s in np.linspace(params.nozzle_length_min, params.nozzle_length_max, 7))
    assert closest > 0.005


@pytest.mark.parametrize("obj, words", [
    (Sphere([0.0, 0.0, -0.05], 0.08), "intersects the body"),
    (Sphere([0.05, 0.05, -0.17], 0.10), "open (pre-grasp) shape"),  # under nozzle 1: no room to open
    (Sphere([0.05, 0.05, -0.17], 0.08), "arc runs into"),  # nozzle 1 would cut it before its tip lands
    (Plate([0.0, 0.0, -0.03], [1.0, 1.0, 0.0], 0.01), "no side"),  # nozzles 2 and 4 sit over its mid-plane
])
def test_other_impossible_grasps_are_reported(params, obj, words):
    result = plan_grasp(params, obj)
    assert not result.feasible and words in result.reason


def test_pre_grasp_beyond_alpha_max_is_reported(params):
    result = plan_grasp(params, OBJECTS["pole"], GraspOptions(pre_grasp_alpha=params.alpha_max + 0.1))
    assert not result.feasible and "alpha_max" in result.reason


def test_bad_object_fields_raise():
    with pytest.raises(ValueError, match="radius"):
        Sphere([0, 0, -0.1], -0.05)
    with pytest.raises(ValueError, match="axis"):
        Cylinder([0, 0, -0.1], 0.05, [1.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="normal"):
        Plate([0, 0, -0.1], [0.0, 0.0, 1.0], 0.01)


def test_radial_grasp_loses_yaw_and_the_alternate_skew_restores_it(params, kinematics):
    sphere = OBJECTS["sphere smaller than the span (0.12 m)"]
    plain = plan_grasp(params, sphere)
    assert plain.controllability.rank == 3 and plain.controllability.uncontrollable_axes == ("Mz",)
    skewed = plan_grasp_with_yaw(params, sphere)
    assert skewed.controllability.rank == 4
    d = (skewed.grasp.beta_bend - plain.grasp.beta_bend + np.pi) % (2 * np.pi) - np.pi
    assert d[0] > 0 and d[1] < 0 and d[0] == pytest.approx(d[2]) and d[1] == pytest.approx(d[3])
    assert np.max(np.abs(skewed.tip_distances)) < 1e-3  # still touching the sphere


def test_pipe_grasp_keeps_yaw(params):
    """Bends across a pipe along body x push along +-y at x = +-l/sqrt2: a yaw couple, so rank 4."""
    result = plan_grasp(params, OBJECTS["pipe smaller than the rows' span"])
    assert result.controllability.rank == 4
