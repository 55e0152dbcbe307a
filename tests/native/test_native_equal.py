"""The native (C++) action model equals the Python reference: values, derivatives, constraints and a full solve."""

import numpy as np
import pinocchio as pin
import pytest

native = pytest.importorskip("deburr.ocp.native_twin", reason="native extension not built")

from deburr.contact.action import SoftContactActionModel  # noqa: E402
from deburr.contact.finite_diff import rotated_frame_model  # noqa: E402
from deburr.contact.soft import ContactParams, SoftContactDynamics  # noqa: E402
from deburr.models.geometry import build_collision_model  # noqa: E402
from deburr.models.robot import Q_HOME  # noqa: E402
from deburr.models.scene import parse_scene  # noqa: E402
from deburr.ocp.builder import OCPConfig, build_ocp  # noqa: E402
from deburr.ocp.constraints import CollisionConstraint, JointLimitConstraint, TorqueLimitConstraint  # noqa: E402
from deburr.ocp.phases import INSERTION_WEIGHTS  # noqa: E402
from deburr.ocp.residuals import (  # noqa: E402
    ForceRateResidual,
    GravityControlResidual,
    NormalForceResidual,
    OrientationResidual,
    StateResidual,
    TangentialForceResidual,
    TipPositionResidual,
)

from deburr.ocp.verify import CHECK_SCENE as SCENE  # noqa: E402  (one solid of every kind)
from deburr.ocp.verify import CHECK_PAIRS as PAIRS  # noqa: E402
from native_compare import assert_equal, evaluate  # noqa: E402


@pytest.fixture(scope="module")
def cm(robot):
    return build_collision_model(robot, parse_scene(SCENE))


def make_dyn(robot, kind, kappa):
    # a tool frame rotated relative to its joint (the 1D model's known pitfall)
    model = rotated_frame_model(robot.model, "tool_tip")
    return SoftContactDynamics(model, ContactParams(kind=kind, kappa=kappa, normal=(0.0, 0.6, 0.8),
                                                    frame="rotated_tip"), anchor=np.array([0.5, 0.0, 0.3]))


def make_model(robot, cm, dyn, rng, terminal):
    R_ref = pin.rpy.rpyToMatrix(*rng.normal(0, 1, 3))
    terms = [TipPositionResidual(dyn, rng.uniform(0.5, 2.0, 3), rng.normal(0, 0.3, 3)),
             OrientationResidual(dyn, rng.uniform(0.5, 2.0, 3), R_ref),
             NormalForceResidual(dyn, 0.7, f_ref=30.0),
             StateResidual(dyn, rng.uniform(0.1, 1.0, dyn.nx), rng.normal(0, 1, dyn.nx))]
    if dyn.m == 3:
        terms.append(TangentialForceResidual(dyn, rng.uniform(0.5, 2.0, 3)))
    if not terminal:
        terms.append(GravityControlResidual(dyn, rng.uniform(0.1, 1.0, 7)))
        terms.append(ForceRateResidual(dyn, rng.uniform(1e-4, 1e-3, dyn.m)))
    cons = [JointLimitConstraint(dyn, robot.q_lower, robot.q_upper),
            CollisionConstraint(dyn, cm, PAIRS, eps=0.01)]
    if not terminal:
        cons.insert(0, TorqueLimitConstraint(dyn, robot.torque_limit))
    return SoftContactActionModel(dyn, 0.02, terms, cons, terminal=terminal)


def sample(rng, m):
    x = np.concatenate([Q_HOME + rng.normal(0, 0.3, 7), rng.normal(0, 1, 7), rng.normal(0, 20, m)])
    return x, rng.normal(0, 5, 7)


@pytest.mark.parametrize("kind", ["1d", "3d"])
@pytest.mark.parametrize("active", [True, False])
@pytest.mark.parametrize("terminal", [False, True])
def test_native_equals_python(robot, cm, kind, active, terminal):
    rng = np.random.default_rng(100 + 10 * (kind == "3d") + 2 * active + terminal)
    dyn = make_dyn(robot, kind, kappa=2.0 if active else 0.0)
    dyn.set_contact_active(active)
    model = make_model(robot, cm, dyn, rng, terminal)
    nmodel = native.native_twin(model)
    assert nmodel.nr == model.nr and nmodel.ng == model.ng and nmodel.nu == model.nu
    np.testing.assert_array_equal(nmodel.g_lb, model.g_lb)
    np.testing.assert_array_equal(nmodel.g_ub, model.g_ub)
    for i in range(4):
        x, u = sample(rng, dyn.m)
        assert_equal(evaluate(model, x, None if terminal else u), evaluate(nmodel, x, None if terminal else u),
                     (kind, active, terminal, i))


def test_parameter_updates_reach_the_native_model(robot, cm):
    rng = np.random.default_rng(7)
    dyn = native.LinkedDynamics(rotated_frame_model(robot.model, "tool_tip"),
                                ContactParams(kind="1d", kappa=3.0, frame="rotated_tip"))
    model = make_model(robot, cm, dyn, rng, terminal=False)
    nmodel = native.native_twin(model, dyn.native)
    x, u = sample(rng, 1)
    dyn.set_anchor([0.4, 0.1, 0.2])
    dyn.set_normal([0.0, 1.0, 1.0])
    dyn.set_contact_active(False)
    dyn.set_contact_active(True)
    model.costs[0].p_ref = np.array([0.1, 0.2, 0.3])
    model.costs[2].f_ref = -12.0
    model.costs[1].set_weight([3.0, 0.0, 1.0])
    model.constraints[2].set_eps(0.05)
    model.refresh_bounds()
    native.push_params(model, nmodel)
    assert_equal(evaluate(model, x, u), evaluate(nmodel, x, u), "updated")
    np.testing.assert_array_equal(nmodel.g_lb, model.g_lb)


@pytest.mark.parametrize("kind", ["1d", "3d"])
def test_full_solve_same_with_both_backends(robot, cm, kind):
    m = 1 if kind == "1d" else 3
    x0 = np.concatenate([Q_HOME, np.zeros(7), np.zeros(m)])
    tip = robot.tip_pose(Q_HOME)
    results = {}
    for backend in ("python", "native"):
        cfg = OCPConfig(contact=kind, dt=0.02, n_nodes=10, weights=INSERTION_WEIGHTS, max_qp_iters=100, kappa=1.0,
                        collision_pairs=(("link5", "wall"), ("link4", "rib")), backend=backend)
        ocp = build_ocp(robot, cm, cfg, x0)
        assert ocp.backend == backend
        ocp.set_references(p_ref=tip.translation + np.array([0.0, 0.0, -0.005]), R_ref=tip.rotation, f_ref=20.0,
                           n=[0.0, 0.0, 1.0])
        ocp.set_anchor(tip.translation)
        ocp.dyn.set_contact_active(True)
        results[backend] = ocp.solve(x0, max_sqp_iters=3)
    py, nat = results["python"], results["native"]
    assert py.ok and nat.ok
    np.testing.assert_allclose(nat.xs, py.xs, atol=1e-6, rtol=0)
    np.testing.assert_allclose(nat.us, py.us, atol=1e-6, rtol=0)
    assert abs(nat.cost - py.cost) <= 1e-6 * max(1.0, abs(py.cost))



@pytest.mark.parametrize("dt", [0.002, 0.02])
def test_running_cost_is_integrated_over_the_node_in_both(robot, cm, dt):
    """Crocoddyl's convention: a running node costs dt * 0.5 w r^2 (derivatives likewise); the terminal
    node, and a running node evaluated without a control, cost 0.5 w r^2. Python and C++ alike."""
    rng = np.random.default_rng(31)
    dyn = make_dyn(robot, "3d", kappa=0.0)
    model = SoftContactActionModel(dyn, dt, make_model(robot, cm, dyn, rng, terminal=False).costs)
    x, u = sample(rng, dyn.m)

    def unscaled(d):
        return sum(0.5 * float(np.dot(t.weight * r, r)) for t, r in zip(model.costs, d.r_terms) if r is not None)

    d = model.createData()
    model.calc(d, x, u)
    assert d.cost == pytest.approx(dt * unscaled(d), rel=1e-12)
    d0 = model.createData()
    model.calc(d0, x)
    assert d0.cost == pytest.approx(unscaled(d0), rel=1e-12)
    nat = native.native_twin(model)
    assert_equal(evaluate(model, x, u), evaluate(nat, x, u), ("dt", dt))
    assert_equal(evaluate(model, x, None), evaluate(nat, x, None), ("dt, no control", dt))
