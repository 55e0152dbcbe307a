"""The friction-cone constraint of the native (C++) model equals the Python one, follows the normal and the contact
switch, and the predicted forces of a solved deburring OCP stay inside the cone (both backends)."""

from dataclasses import replace

import numpy as np
import pytest

native = pytest.importorskip("deburr.ocp.native_twin", reason="native extension not built")

from deburr.contact.action import SoftContactActionModel  # noqa: E402
from deburr.contact.finite_diff import rotated_frame_model  # noqa: E402
from deburr.contact.soft import ContactParams  # noqa: E402
from deburr.models.robot import Q_HOME, build_robot  # noqa: E402
from deburr.ocp.builder import OCPConfig, build_ocp  # noqa: E402
from deburr.ocp.constraints import FrictionConeConstraint, JointLimitConstraint, TorqueLimitConstraint  # noqa: E402
from deburr.ocp.phases import DEBURRING_WEIGHTS  # noqa: E402
from deburr.ocp.residuals import NormalForceResidual, StateResidual, TangentialForceResidual  # noqa: E402
from native_compare import assert_equal, evaluate  # noqa: E402

MU_C = 0.48


@pytest.fixture(scope="module")
def robot():
    return build_robot()


def make_model(robot, dyn, terminal, faces):
    terms = [NormalForceResidual(dyn, 0.7, f_ref=30.0), TangentialForceResidual(dyn, 0.3),
             StateResidual(dyn, 0.1)]
    cons = [JointLimitConstraint(dyn, robot.q_lower, robot.q_upper), FrictionConeConstraint(dyn, MU_C, faces)]
    if not terminal:
        cons.insert(0, TorqueLimitConstraint(dyn, robot.torque_limit))
    return SoftContactActionModel(dyn, 0.02, terms, cons, terminal=terminal)


@pytest.mark.parametrize("terminal", [False, True])
@pytest.mark.parametrize("faces", [8, 12])
def test_native_cone_equals_python(robot, terminal, faces):
    rng = np.random.default_rng(faces + terminal)
    dyn = native.LinkedDynamics(rotated_frame_model(robot.model, "tool_tip"),
                                ContactParams(kind="3d", kappa=2.0, normal=(0.0, 0.6, 0.8), frame="rotated_tip"))
    model = make_model(robot, dyn, terminal, faces)
    nmodel = native.native_twin(model, dyn.native)
    assert nmodel.ng == model.ng
    np.testing.assert_array_equal(nmodel.g_ub, model.g_ub)
    for i in range(3):
        x = np.concatenate([Q_HOME + rng.normal(0, 0.3, 7), rng.normal(0, 1, 7), rng.normal(0, 20, 3)])
        u = None if terminal else rng.normal(0, 5, 7)
        assert_equal(evaluate(model, x, u), evaluate(nmodel, x, u), (terminal, faces, i))
    # a new normal and the cone switched off reach the native model
    dyn.set_normal([0.2, 0.0, 1.0])
    model.constraints[-1].set_active(False)
    model.refresh_bounds()
    native.push_params(model, nmodel)
    np.testing.assert_array_equal(nmodel.g_ub, model.g_ub)
    assert_equal(evaluate(model, x, u), evaluate(nmodel, x, u), "updated")


def deburring_ocp(robot, backend, cone):
    # the measured force starts outside the cone (0.64 of the normal force; node 0 is not constrained)
    x0 = np.concatenate([Q_HOME, np.zeros(7), [16.0, 0.0, 25.0]])
    tip = robot.tip_pose(Q_HOME)
    n = np.array([0.0, 0.0, 1.0])
    weights = replace(DEBURRING_WEIGHTS, tangential_force=0.0, tangential_force_terminal=0.0)
    cfg = OCPConfig(contact="3d", dt=0.02, n_nodes=15, weights=weights, max_qp_iters=300, backend=backend,
                    friction_cone=cone, friction_cone_mu=MU_C)
    ocp = build_ocp(robot, None, cfg, x0)
    ocp.dyn.set_contact_active(True)
    ocp.set_anchor(tip.translation)
    # the tip pressed down with 30 N while the reference drags it sideways (no tangential-force cost): the
    # unconstrained plan keeps a tangential force well outside the cone
    p_ref = tip.translation + np.array([0.03, 0.0, -0.01])
    ocp.set_references(p_ref=p_ref, R_ref=tip.rotation, f_ref=30.0, n=n)
    return ocp, x0, n


@pytest.mark.parametrize("backend", ["python", "native"])
def test_predicted_forces_inside_the_cone_after_a_solve(robot, backend):
    free, x0, n = deburring_ocp(robot, backend, cone=False)
    res_free = free.solve(x0, max_sqp_iters=5)
    lam = res_free.xs[1:, 14:]
    par = lam @ n
    perp = np.linalg.norm(lam - par[:, None] * n, axis=1)
    assert np.max(perp - MU_C * par) > 1.0, "the unconstrained plan must leave the cone for the test to mean anything"
    ocp, x0, n = deburring_ocp(robot, backend, cone=True)
    assert len(ocp.cone_constraints) == ocp.N  # nodes 1..N
    res = ocp.solve(x0, max_sqp_iters=5)
    assert res.ok
    lam = res.xs[1:, 14:]
    par = lam @ n
    perp = np.linalg.norm(lam - par[:, None] * n, axis=1)
    assert np.all(par > 0)
    assert np.max(perp - MU_C * par) <= 1e-3
    assert ocp.predicted_cone_margin() <= 1e-3


def test_cone_rows_off_in_free_motion(robot):
    ocp, x0, _ = deburring_ocp(robot, "native", cone=True)
    ocp.dyn.set_contact_active(False)
    ocp.set_references(f_ref=0.0)
    for k, con in ocp.cone_constraints:
        assert not con.active
        assert np.all(np.asarray(ocp.native_models[k].g_ub)[-con.ng:] >= 1e9)
    res = ocp.solve(np.concatenate([Q_HOME, np.zeros(7), np.zeros(3)]), max_sqp_iters=2)
    assert res.ok
    ocp.dyn.set_contact_active(True)
    ocp.set_references(f_ref=30.0)
    assert all(con.active for _, con in ocp.cone_constraints)
    assert np.all(np.asarray(ocp.native_models[1].g_ub)[-8:] == 0.0)
