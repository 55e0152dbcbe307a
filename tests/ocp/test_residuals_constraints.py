"""Every residual and constraint Jacobian against central finite differences (fixed seeds)."""

import numpy as np
import pinocchio as pin
import pytest

from deburr.contact.action import SoftContactActionModel
from deburr.contact.finite_diff import action_errors, central_jacobian, rotated_frame_model
from deburr.contact.soft import ContactParams, SoftContactDynamics
from deburr.models.errors import ConfigError
from deburr.models.geometry import build_collision_model
from deburr.models.robot import Q_HOME
from deburr.models.scene import parse_scene
from deburr.ocp.constraints import CollisionConstraint, JointLimitConstraint, TorqueLimitConstraint
from deburr.ocp.residuals import (
    ForceRateResidual,
    GravityControlResidual,
    NormalForceResidual,
    OrientationResidual,
    StateResidual,
    TangentialForceResidual,
    TipPositionResidual,
)

from deburr.ocp.verify import CHECK_SCENE as SCENE  # one solid of every kind


@pytest.fixture(scope="module")
def cm(robot):
    return build_collision_model(robot, parse_scene(SCENE))


def make_dyn(robot, kind, frame="rotated_tip"):
    model = rotated_frame_model(robot.model, "tool_tip")
    return SoftContactDynamics(model, ContactParams(kind=kind, kappa=2.0, normal=(0.0, 0.6, 0.8), frame=frame),
                               anchor=np.array([0.5, 0.0, 0.3]))


def residuals(dyn, rng):
    R_ref = pin.rpy.rpyToMatrix(*rng.normal(0, 1, 3))
    out = [TipPositionResidual(dyn, 1.0, rng.normal(0, 0.3, 3)), OrientationResidual(dyn, 1.0, R_ref),
           NormalForceResidual(dyn, 1.0, f_ref=30.0), StateResidual(dyn, 1.0, rng.normal(0, 1, dyn.nx)),
           GravityControlResidual(dyn, 1.0)]
    if dyn.m == 3:
        out.append(TangentialForceResidual(dyn, 1.0))
    return out


def sample(rng, m):
    x = np.concatenate([Q_HOME + rng.normal(0, 0.3, 7), rng.normal(0, 1, 7), rng.normal(0, 20, m)])
    return x, rng.normal(0, 5, 7)


def eval_term(dyn, term, x, u):
    ctx = dyn.create_context()
    if hasattr(term, "prepare_context"):
        term.prepare_context(ctx)
    dyn.calc(ctx, x, u)
    return ctx


@pytest.mark.parametrize("kind", ["1d", "3d"])
def test_residual_jacobians(robot, kind):
    rng = np.random.default_rng(10)
    dyn = make_dyn(robot, kind)
    for _ in range(3):
        x, u = sample(rng, dyn.m)
        for term in residuals(dyn, rng):
            ctx = eval_term(dyn, term, x, u)
            Rx, Ru = term.calc_diff(ctx)
            num_x = central_jacobian(lambda xx: term.calc(eval_term(dyn, term, xx, u)), x)
            assert np.abs(Rx - num_x).max() < 1e-6, term.name
            if term.uses_control:
                num_u = central_jacobian(lambda uu: term.calc(eval_term(dyn, term, x, uu)), u)
                assert np.abs(Ru - num_u).max() < 1e-6, term.name
            else:
                assert Ru is None


@pytest.mark.parametrize("kind", ["1d", "3d"])
@pytest.mark.parametrize("kappa", [0.0, 2.0])
def test_force_rate_residual_is_lambda_dot_with_its_jacobians(robot, kind, kappa):
    rng = np.random.default_rng(13)
    model = rotated_frame_model(robot.model, "tool_tip")
    dyn = SoftContactDynamics(model, ContactParams(kind=kind, kappa=kappa, normal=(0.0, 0.6, 0.8), frame="rotated_tip"),
                              anchor=np.array([0.5, 0.0, 0.3]))
    term = ForceRateResidual(dyn, 1e-3)
    assert term.uses_control and term.nr == dyn.m

    def lam_dot(xx, uu):
        ctx = dyn.create_context()
        dyn.calc(ctx, xx, uu)
        return term.calc(ctx)

    for _ in range(3):
        x, u = sample(rng, dyn.m)
        ctx = dyn.create_context()
        dyn.calc(ctx, x, u)
        dyn.calc_diff(ctx)
        np.testing.assert_array_equal(term.calc(ctx), ctx.lamdot)
        Rx, Ru = term.calc_diff(ctx)
        # entries up to ~1e5 (K J, B J M^-1): the tolerance of the dynamics' own check
        assert np.abs(Rx - central_jacobian(lambda xx: lam_dot(xx, u), x)).max() < 1e-4
        assert np.abs(Ru - central_jacobian(lambda uu: lam_dot(x, uu), u)).max() < 1e-4
    # in free space (contact inactive, kappa = 0) the force does not move: the term is zero
    if kappa == 0.0:
        dyn.set_contact_active(False)
        ctx = dyn.create_context()
        dyn.calc(ctx, x, u)
        np.testing.assert_array_equal(term.calc(ctx), np.zeros(dyn.m))


def test_control_reference_is_gravity_minus_contact_torque(robot):
    dyn = make_dyn(robot, "3d", frame="tool_tip")
    x = np.concatenate([Q_HOME, np.zeros(7), [1.0, -2.0, 30.0]])
    ctx = eval_term(dyn, None, x, np.zeros(7))
    tau_ref = GravityControlResidual(dyn).tau_ref(ctx)
    # with tau = tau_ref the robot is in static equilibrium: a = 0
    ctx2 = eval_term(dyn, None, x, tau_ref)
    np.testing.assert_allclose(ctx2.a, 0.0, atol=1e-9)


def test_collision_gradient_matches_finite_differences(robot, cm):
    rng = np.random.default_rng(11)
    dyn = make_dyn(robot, "3d")
    pairs = [("link5", "wall"), ("link4", "rib"), ("link7", "table"), ("tool_shaft", "bar"), ("link3", "rib")]
    con = CollisionConstraint(dyn, cm, pairs, eps=0.01)
    checked = 0
    for _ in range(6):
        x, u = sample(rng, 3)
        ctx = eval_term(dyn, con, x, u)
        g = con.calc(ctx)
        if np.min(g) < 0.01:  # away from contact only (the distance is not smooth there)
            continue
        Gx, Gu = con.calc_diff(ctx)
        assert Gu is None
        num = central_jacobian(lambda xx: con.calc(eval_term(dyn, con, xx, u)), x, h=1e-7)
        assert np.abs(Gx - num).max() < 1e-5, np.abs(Gx - num).max(axis=1)
        checked += 1
    assert checked >= 3


def test_collision_pair_names_are_checked(robot, cm):
    dyn = make_dyn(robot, "3d")
    with pytest.raises(ConfigError, match="nope"):
        CollisionConstraint(dyn, cm, [("link5", "nope")])


def test_full_action_models_with_all_terms(robot, cm):
    rng = np.random.default_rng(12)
    for kind in ("1d", "3d"):
        dyn = make_dyn(robot, kind)
        for terminal in (False, True):
            terms = [t for t in residuals(dyn, rng) + [ForceRateResidual(dyn, 1e-3)]
                     if not (terminal and t.uses_control)]
            cons = [JointLimitConstraint(dyn, robot.q_lower, robot.q_upper),
                    CollisionConstraint(dyn, cm, [("link5", "wall"), ("link4", "rib")])]
            if not terminal:
                cons.insert(0, TorqueLimitConstraint(dyn, robot.torque_limit))
            model = SoftContactActionModel(dyn, 0.02, terms, cons, terminal=terminal)
            for _ in range(2):
                x, u = sample(rng, dyn.m)
                err = action_errors(model, x, None if terminal else u)
                for key, val in err.items():
                    scale = 1e-4 if key.startswith("L") else 1e-5
                    assert val < scale, (kind, terminal, key, val)


def test_terminal_model_refuses_control_terms(robot):
    dyn = make_dyn(robot, "3d")
    with pytest.raises(ValueError, match="terminal"):
        SoftContactActionModel(dyn, 0.02, [GravityControlResidual(dyn)], [], terminal=True)
    with pytest.raises(ValueError, match="terminal"):
        SoftContactActionModel(dyn, 0.02, [], [TorqueLimitConstraint(dyn, robot.torque_limit)], terminal=True)
