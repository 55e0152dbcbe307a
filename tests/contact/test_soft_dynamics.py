"""Soft-contact dynamics and the integrated action model against finite differences."""

import numpy as np
import pytest

from deburr.contact.action import SoftContactActionModel
from deburr.contact.finite_diff import action_errors, dynamics_errors, rotated_frame_model
from deburr.contact.soft import ContactParams, SoftContactDynamics
from deburr.models.errors import ConfigError
from deburr.models.robot import Q_HOME


@pytest.fixture(scope="module")
def rot_model(robot):
    return rotated_frame_model(robot.model, "tool_tip")


def random_point(rng, m):
    q = Q_HOME + rng.normal(0.0, 0.3, 7)
    v = rng.normal(0.0, 1.0, 7)
    lam = rng.normal(0.0, 20.0, m)
    u = rng.normal(0.0, 5.0, 7)
    return np.concatenate([q, v, lam]), u


@pytest.mark.parametrize("kind", ["1d", "3d"])
@pytest.mark.parametrize("kappa", [0.0, 7.0])
@pytest.mark.parametrize("frame", ["tool_tip", "rotated_tip"])
def test_continuous_dynamics_derivatives(rot_model, kind, kappa, frame):
    rng = np.random.default_rng(1)
    params = ContactParams(kind=kind, kappa=kappa, normal=(0.2, -0.3, 0.9), frame=frame,
                           stiffness=(1000.0, 2000.0, 6000.0), damping=(80.0, 100.0, 120.0))
    dyn = SoftContactDynamics(rot_model, params, anchor=np.array([0.5, 0.1, 0.2]))
    for _ in range(3):
        x, u = random_point(rng, dyn.m)
        err = dynamics_errors(dyn, x, u)
        tol = 1e-4  # entries reach 1e4 (d lambda_dot / d q); central differences with h = 1e-6
        for key in ("da_dx", "da_du", "dlambda_dot_dx", "dlambda_dot_du"):
            assert err[key] < tol, (key, err)


def test_rotated_frame_is_really_rotated(rot_model):
    fr = rot_model.frames[rot_model.getFrameId("rotated_tip")]
    assert np.linalg.norm(fr.placement.rotation - np.eye(3)) > 0.5


@pytest.mark.parametrize("kind", ["1d", "3d"])
def test_integrated_model_derivatives(rot_model, kind):
    rng = np.random.default_rng(2)
    params = ContactParams(kind=kind, kappa=3.0, normal=(0.0, 0.6, 0.8), frame="rotated_tip")
    dyn = SoftContactDynamics(rot_model, params, anchor=np.array([0.4, 0.0, 0.3]))
    model = SoftContactActionModel(dyn, 0.02)
    for _ in range(3):
        x, u = random_point(rng, dyn.m)
        err = action_errors(model, x, u)
        assert err["Fx"] < 1e-5 and err["Fu"] < 1e-6, err
        # d(xnext)/d(lambda) specifically (the known pitfall with rotated frames)
    data = model.createData()
    model.calc(data, x, u)
    model.calcDiff(data, x, u)
    from deburr.contact.finite_diff import central_jacobian

    def xnext(lam):
        d = model.createData()
        model.calc(d, np.concatenate([x[:14], lam]), u)
        return np.array(d.xnext)

    num = central_jacobian(xnext, x[14:])
    assert np.abs(np.array(data.Fx)[:, 14:] - num).max() < 1e-7


def test_semi_implicit_euler_step(robot):
    dyn = SoftContactDynamics(robot.model, ContactParams(kind="1d"))
    model = SoftContactActionModel(dyn, 0.01)
    data = model.createData()
    rng = np.random.default_rng(3)
    x, u = random_point(rng, 1)
    model.calc(data, x, u)
    ctx = data.ctx
    v_next = x[7:14] + 0.01 * ctx.a
    np.testing.assert_allclose(np.array(data.xnext)[7:14], v_next, atol=1e-12)
    np.testing.assert_allclose(np.array(data.xnext)[:7], x[:7] + 0.01 * v_next, atol=1e-12)
    np.testing.assert_allclose(np.array(data.xnext)[14:], x[14:] + 0.01 * ctx.lamdot, atol=1e-12)


def test_sign_convention_pressing_gives_positive_normal_force(robot):
    """Tip pushed 5 mm past the anchor along -n: the environment pushes back, n^T f > 0."""
    n = np.array([0.0, 0.0, 1.0])
    dyn3 = SoftContactDynamics(robot.model, ContactParams(kind="3d", stiffness=(3000.0,) * 3))
    dyn1 = SoftContactDynamics(robot.model, ContactParams(kind="1d", normal=tuple(n), stiffness=(3000.0,) * 3))
    q = Q_HOME
    p = robot.tip_pose(q).translation
    for dyn in (dyn3, dyn1):
        dyn.set_anchor(p + 0.005 * n)  # surface anchor above the tip: tip is 5 mm into the material
        lam = dyn.spring_force(q, np.zeros(7))
        f = dyn.S @ lam
        assert n @ f == pytest.approx(15.0, rel=1e-9)  # K * 5 mm
    # moving further into the material (along -n) increases the force rate
    ctx = dyn3.create_context()
    J = robot.model.createData()
    import pinocchio as pin

    pin.computeJointJacobians(robot.model, J, q)
    Jl = pin.getFrameJacobian(robot.model, J, robot.tip_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
    v = np.linalg.pinv(Jl) @ (-0.01 * n)  # tip velocity 1 cm/s along -n
    dyn3.calc(ctx, np.concatenate([q, v, np.zeros(3)]), np.zeros(7))
    assert n @ ctx.lamdot > 0


def test_anchor_reproduces_measured_force(robot):
    rng = np.random.default_rng(4)
    for kind in ("1d", "3d"):
        dyn = SoftContactDynamics(robot.model, ContactParams(kind=kind, normal=(0.0, 0.6, 0.8)))
        q, v = Q_HOME + rng.normal(0, 0.2, 7), rng.normal(0, 0.5, 7)
        lam0 = rng.normal(0, 10, dyn.m)
        dyn.set_anchor(dyn.anchor_from_measurement(q, v, lam0))
        np.testing.assert_allclose(dyn.spring_force(q, v), lam0, atol=1e-9)


def test_kappa_pulls_towards_spring_law(robot):
    dyn0 = SoftContactDynamics(robot.model, ContactParams(kind="3d", kappa=0.0))
    dyn1 = SoftContactDynamics(robot.model, ContactParams(kind="3d", kappa=10.0))
    p = robot.tip_pose(Q_HOME).translation
    for d in (dyn0, dyn1):
        d.set_anchor(p)  # spring law gives 0 N at rest
    x = np.concatenate([Q_HOME, np.zeros(7), [0.0, 0.0, 20.0]])
    c0, c1 = dyn0.create_context(), dyn1.create_context()
    dyn0.calc(c0, x, np.zeros(7))
    dyn1.calc(c1, x, np.zeros(7))
    np.testing.assert_allclose(c1.lamdot - c0.lamdot, -10.0 * np.array([0.0, 0.0, 20.0]), atol=1e-9)


def test_bad_parameters_raise_config_error(robot):
    with pytest.raises(ConfigError, match="kind"):
        ContactParams(kind="2d")
    with pytest.raises(ConfigError, match="stiffness"):
        ContactParams(stiffness=(1.0, -2.0, 3.0))
    with pytest.raises(ConfigError, match="kappa"):
        ContactParams(kappa=-1.0)
    with pytest.raises(ConfigError, match="frame"):
        SoftContactDynamics(robot.model, ContactParams(frame="nope"))
