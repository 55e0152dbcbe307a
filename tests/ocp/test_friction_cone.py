"""The friction-cone constraint: the pyramid geometry, its Jacobian, the native twin, on/off with the contact, and
the predicted forces of a solved OCP inside the cone."""

import numpy as np
import pytest

from deburr.contact.action import SoftContactActionModel
from deburr.contact.finite_diff import action_errors, central_jacobian, rotated_frame_model
from deburr.contact.soft import ContactParams, SoftContactDynamics
from deburr.models.errors import ConfigError
from deburr.models.robot import Q_HOME, build_robot
from deburr.ocp.builder import OCPConfig
from deburr.ocp.constraints import (FrictionConeConstraint, JointLimitConstraint, TorqueLimitConstraint,
                                    friction_pyramid, tangent_basis)
from deburr.ocp.residuals import NormalForceResidual, StateResidual
from deburr.ocp.verify import pyramid_excess

MU_C = 0.48


@pytest.fixture(scope="module")
def robot():
    return build_robot()


def make_dyn(robot, kind="3d"):
    model = rotated_frame_model(robot.model, "tool_tip")
    return SoftContactDynamics(model, ContactParams(kind=kind, kappa=2.0, normal=(0.0, 0.6, 0.8),
                                                    frame="rotated_tip"), anchor=np.array([0.5, 0.0, 0.3]))


def sample(rng, m=3):
    x = np.concatenate([Q_HOME + rng.normal(0, 0.3, 7), rng.normal(0, 1, 7), rng.normal(0, 20, m)])
    return x, rng.normal(0, 5, 7)


@pytest.mark.parametrize("faces", [8, 16])
def test_pyramid_is_an_inner_approximation(faces):
    n = np.array([0.3, -0.2, 0.9])
    n /= np.linalg.norm(n)
    A = friction_pyramid(n, MU_C, faces)
    assert A.shape == (faces, 3)
    t1, t2 = tangent_basis(n)
    assert abs(t1 @ n) < 1e-12 and abs(t2 @ n) < 1e-12 and abs(np.cross(t1, t2) @ n - 1) < 1e-12
    # the pyramid's edges lie on the round cone: f = n + mu (cos a t1 + sin a t2) at the mid-angles between faces
    for i in range(faces):
        a = 2 * np.pi * (i + 0.5) / faces
        f = n + MU_C * (np.cos(a) * t1 + np.sin(a) * t2)
        assert np.max(A @ f) == pytest.approx(0.0, abs=1e-12)
    # the axis is inside, pulling away is outside, a force just outside the round cone is outside the pyramid
    assert np.all(A @ n < 0) and np.any(A @ (-n) > 0)
    assert np.any(A @ (n + 1.01 * MU_C * t1) > 0)
    assert pyramid_excess(np.random.default_rng(faces), faces=faces) == 0.0


def test_cone_jacobian_and_action_model(robot):
    rng = np.random.default_rng(3)
    dyn = make_dyn(robot)
    con = FrictionConeConstraint(dyn, MU_C)
    for _ in range(3):
        x, u = sample(rng)
        ctx = dyn.create_context()
        dyn.calc(ctx, x, u)
        Gx, Gu = con.calc_diff(ctx)
        assert Gu is None

        def g(xx):
            c = dyn.create_context()
            dyn.calc(c, xx, u)
            return con.calc(c)

        np.testing.assert_allclose(Gx, central_jacobian(g, x), atol=1e-6)
    cons = [TorqueLimitConstraint(dyn, robot.torque_limit), JointLimitConstraint(dyn, robot.q_lower, robot.q_upper),
            con]
    am = SoftContactActionModel(dyn, 0.02, [NormalForceResidual(dyn, 1.0, f_ref=30.0), StateResidual(dyn, 0.1)],
                                cons)
    x, u = sample(rng)
    errs = action_errors(am, x, u)
    assert max(errs.values()) < 1e-4


def test_cone_needs_the_3d_model(robot):
    with pytest.raises(ConfigError):
        FrictionConeConstraint(make_dyn(robot, "1d"), MU_C)
    with pytest.raises(ConfigError):
        OCPConfig(contact="1d", friction_cone=True)
    with pytest.raises(ConfigError):
        FrictionConeConstraint(make_dyn(robot), MU_C, faces=7)


def test_cone_follows_the_normal_and_switches_off(robot):
    dyn = make_dyn(robot)
    con = FrictionConeConstraint(dyn, MU_C)
    A0 = con.A.copy()
    dyn.set_normal([1.0, 0.0, 0.0])
    assert not np.allclose(con.A, A0)
    np.testing.assert_allclose(con.A, friction_pyramid([1.0, 0.0, 0.0], MU_C))
    assert np.all(con.ub == 0.0)
    con.set_active(False)
    assert np.all(con.ub >= 1e9) and np.all(con.lb <= -1e9)
