"""The direct HPIPM path (control/hpipm_rti.py) against CasADi's conic("hpipm") on the same Gauss-Newton QPs."""

from __future__ import annotations

import numpy as np
import pytest

from flexbee_opt.control.base import Mode, Reference
from flexbee_opt.control.compiled import compiler_available
from flexbee_opt.control.hpipm_rti import environment_ok
from flexbee_opt.control.nmpc import NmpcController
from flexbee_opt.control.nmpc_solvers import GaussNewtonSqp, Guess, OcpInstance, make_solver
from flexbee_opt.control.ocp import N_FORCES, NmpcSettings
from flexbee_opt.shapes import NozzleShape

pytestmark = pytest.mark.skipif(not (compiler_available() and environment_ok()),
                                reason="needs gcc and CasADi's HPIPM library with its headers")

#: a short horizon with both kinds of stage (actuator states on the first three, then the body only)
SETTINGS = NmpcSettings(horizon=6, actuator_stages=3)
#: both solve their QP to 1e-7 with HPIPM's own mu0 (the conic path, with its +-1e3 state boxes, does not reach 1e-8
#: on the locked QP within 100 iterations, nor 1e-7 from mu0 1e2; the direct path does both)
TIGHT = {"hpipm_tolerance": 1e-7, "qp_max_iterations": 100, "hpipm_mu0": None}


def _problem(params, reference: Reference, settings: NmpcSettings = SETTINGS):
    controller = NmpcController(params, settings=settings, compiled=False)
    body = controller.ocp.model.hover_state(np.array([0.0, 0.0, 1.0]))
    x0 = np.concatenate([body, controller.ocp.model.hover_input()])
    instance, _ = controller._instance(0.0, x0, reference)
    return controller, instance, controller._guess(x0, instance)


@pytest.fixture(scope="module")
def direct(params):
    controller, _, _ = _problem(params, Reference(position=[0.0, 0.0, 1.0]))
    return make_solver("rti", controller.ocp, TIGHT, compiled=True)  # the user's cache: built once


@pytest.mark.parametrize("locked", [False, True])
def test_direct_path_takes_the_conic_step(params, direct, locked):
    """Same QP, two interfaces: the step, the constraint multipliers (gap rows included) and the bound
    multipliers agree; from the multipliers of a first solve (constraint curvature in the Hessian) too. The
    conic path boxes every state at +-1e3 (never active), the direct one only x0 and the inputs."""
    shape = NozzleShape(alpha=np.radians([20.0, 20.0, 20.0, 20.0]), beta=np.radians([0.0, 90.0, 180.0, 270.0]))
    reference = (Reference(position=[0.0, 0.0, 1.0], mode=Mode.LOCKED, nozzle_shape=shape) if locked
                 else Reference(position=[0.3, 0.1, 0.9]))
    controller, instance, guess = _problem(params, reference)
    conic = make_solver("rti", controller.ocp, {**TIGHT, "direct_hpipm": False}, compiled=False)
    for _ in range(2):
        ours, theirs = direct.solve(instance, guess), conic.solve(instance, guess)
        assert ours.success and theirs.success
        force_scale = np.max(np.abs(theirs.w[controller.ocp.input_index(0)][0:N_FORCES]))
        np.testing.assert_allclose(ours.w, theirs.w, atol=1e-6 * max(force_scale, 1.0))
        lam_scale = max(np.max(np.abs(theirs.lam_g)), 1.0)
        np.testing.assert_allclose(ours.lam_g, theirs.lam_g, atol=1e-5 * lam_scale)
        np.testing.assert_allclose(ours.lam_x, theirs.lam_x, atol=1e-5 * lam_scale)
        guess = Guess(w=theirs.w, lam_g=theirs.lam_g)  # the second QP carries the constraint curvature


def _whole_horizon_from_blocks(ocp, layout, data):
    """The QP's Hessian and constraint Jacobian put together from HPIPM's stage blocks (dense, CasADi's signs:
    the gap row x_{k+1} - F has -[A B] on stage k and +I on x_{k+1})."""
    H, A = np.zeros((ocp.n_w, ocp.n_w)), np.zeros((ocp.n_g, ocp.n_w))
    for k in range(ocp.N + 1):
        xs = ocp.state_index(k)
        H[xs, xs] = layout.block(data, "Q", k)
        if k == ocp.N:
            continue
        us, gap = ocp.input_index(k), slice(layout.row_off[k], layout.row_off[k] + ocp.nx_stage[k + 1])
        path = slice(gap.stop, layout.row_off[k + 1])
        H[us, xs], H[xs, us], H[us, us] = layout.block(data, "S", k), layout.block(data, "S", k).T, layout.block(
            data, "R", k)
        A[gap, xs], A[gap, us] = -layout.block(data, "A", k), -layout.block(data, "B", k)
        A[gap, ocp.state_index(k + 1)] = np.eye(ocp.nx_stage[k + 1])
        A[path, xs], A[path, us] = layout.block(data, "C", k), layout.block(data, "D", k)
    return H, A


@pytest.mark.parametrize("settings", [SETTINGS, NmpcSettings(horizon=3, actuator_stages=None)],
                         ids=["mixed stages", "actuators on every stage"])
def test_per_stage_qp_data_is_the_whole_horizon_qp(params, settings):
    """What HPIPM is given, from the small per-stage SX functions, equals to rounding (1e-12 of the largest entry)
    the QP of the one MX Function over the whole horizon that they replace: Hessian (with constraint curvature),
    gradient, constraint Jacobian, the bound vectors, the cost; away from hover, on free and locked stages."""
    shape = NozzleShape(alpha=np.radians([20.0, 20.0, 20.0, 20.0]), beta=np.radians([0.0, 90.0, 180.0, 270.0]))
    rng = np.random.default_rng(7)
    whole = None
    for reference in (Reference(position=[0.3, 0.1, 0.9]),
                      Reference(position=[0.0, 0.0, 1.0], mode=Mode.LOCKED, nozzle_shape=shape)):
        controller, instance, guess = _problem(params, reference, settings)
        ocp = controller.ocp
        if whole is None:
            solver = make_solver("rti", ocp, compiled=True)
            whole = GaussNewtonSqp._functions(ocp)[0]  # the whole horizon's QP data, as the conic path has it
        for _ in range(2):
            w = guess.w + 0.05 * rng.standard_normal(ocp.n_w)  # not a hover plan: residuals and rates everywhere
            abs_lam = rng.uniform(0.0, 2.0, ocp.n_g)  # every path row's curvature weighted
            data, grad, con, f = solver._direct.qp_data(w, instance.p, abs_lam, instance.lbx, instance.ubx,
                                                        instance.lbg, instance.ubg)
            H_ref, g_ref, A_ref, con_ref, f_ref = (np.asarray(value.full()) for value in
                                                   whole(w, instance.p, abs_lam))
            H, A = _whole_horizon_from_blocks(ocp, solver._direct.layout, data)
            for name, ours, theirs in (("H", H, H_ref), ("grad", grad, g_ref.ravel()), ("A", A, A_ref),
                                       ("con", con, con_ref.ravel()), ("f", f, f_ref.item())):
                np.testing.assert_allclose(ours, theirs, rtol=0.0, atol=1e-12 * max(1.0, np.max(np.abs(theirs))),
                                           err_msg=name)
            layout = solver._direct.layout
            for k in range(ocp.N):
                path = slice(layout.row_off[k] + ocp.nx_stage[k + 1], layout.row_off[k + 1])
                np.testing.assert_allclose(layout.block(data, "lg", k), instance.lbg[path] - con_ref.ravel()[path],
                                           atol=1e-12 * max(1.0, np.max(np.abs(con_ref))))
                np.testing.assert_allclose(layout.block(data, "ubu", k),
                                           (instance.ubx - w)[ocp.input_index(k)], atol=1e-15)


def test_direct_path_reports_hpipm_and_the_data_apart(params, direct):
    _, instance, guess = _problem(params, Reference(position=[0.2, 0.0, 1.0]))
    direct.solve(instance, guess)
    data_s, hpipm_s = direct.last_split
    assert 0.0 < data_s < 1.0 and 0.0 < hpipm_s < 1.0
    assert 1 <= direct.last_qp_iterations <= direct.options.qp_max_iterations


def test_direct_path_refuses_a_bound_it_was_built_without(params, direct):
    controller, instance, guess = _problem(params, Reference(position=[0.0, 0.0, 1.0]))
    lbx = instance.lbx.copy()
    lbx[controller.ocp.state_index(2).start] = -5.0  # a state bound the QP layout has no box for
    bounded = OcpInstance(p=instance.p, lbx=lbx, ubx=instance.ubx, lbg=instance.lbg, ubg=instance.ubg)
    with pytest.raises(ValueError, match="bound"):
        direct.solve(bounded, guess)


def test_bad_hpipm_options_are_named(params):
    controller, _, _ = _problem(params, Reference(position=[0.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="hpipm_mu0"):
        make_solver("rti", controller.ocp, {"hpipm_mu0": -1.0})
    with pytest.raises(ValueError, match="hpipm_warm_start"):
        make_solver("rti", controller.ocp, {"hpipm_warm_start": 5})
    with pytest.raises(ValueError, match="hpipm_arg"):
        make_solver("rti", controller.ocp, {"hpipm_arg": {"mu0": "large"}})
    with pytest.raises(ValueError, match="hpipm_fallback_mode"):
        make_solver("rti", controller.ocp, {"hpipm_fallback_mode": "fastest"}, compiled=True)
    with pytest.raises(ValueError, match="unknown HPIPM option 'mu_zero'"):  # named, not HPIPM's exit(1)
        make_solver("rti", controller.ocp, {"hpipm_arg": {"mu_zero": 1.0}}, compiled=True)


def test_a_qp_both_modes_fail_is_solved_again_by_the_retry(params, direct):
    """A main mode starved of iterations (1) with no fallback mode fails the QP; without retries the step is
    reported failed, with one (plain balance, x0 kept in the QP) it is solved, to the step the full solver takes."""
    controller, instance, guess = _problem(params, Reference(position=[0.3, 0.1, 0.9]))
    starved = {**TIGHT, "hpipm_arg": {"iter_max": 1}, "hpipm_fallback_mode": None}
    without = make_solver("rti", controller.ocp, {**starved, "hpipm_retry_mu0": ()}, compiled=True)
    failed = without.solve(instance, guess)
    assert not failed.success and failed.status == "QP: MAX_ITER"
    retried = make_solver("rti", controller.ocp, {**starved, "hpipm_retry_mu0": (1e1,)}, compiled=True)
    ours, full = retried.solve(instance, guess), direct.solve(instance, guess)
    assert ours.success and retried.qp_retries == 1
    force_scale = np.max(np.abs(full.w[controller.ocp.input_index(0)][0:N_FORCES]))
    np.testing.assert_allclose(ours.w, full.w, atol=1e-5 * max(force_scale, 1.0))
    with pytest.raises(ValueError, match="hpipm_retry_mu0"):
        make_solver("rti", controller.ocp, {"hpipm_retry_mu0": (0.0,)}, compiled=True)
