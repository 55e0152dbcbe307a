"""The disturbance observer (deburr.control.observer.MomentumObserver): it recovers an external joint torque from
the model's own dynamics and from the simulated world, holds through dropped readings, and the soft-contact model
adds its estimate to the controls (Python reference and native twin alike)."""

import numpy as np
import pinocchio as pin
import pytest

from deburr.control.observer import MomentumObserver
from deburr.models.errors import ConfigError
from deburr.models.mujoco_world import WorldParams
from deburr.models.robot import Q_HOME
from deburr.sim.world import Disturbance, SensorNoise, World

GAIN = 50.0  # [1/s]


def _tip_frame(robot):
    return int(robot.tip_frame)


def test_recovers_a_constant_external_torque_of_the_model(robot):
    """Integrated with the model's own dynamics (semi-implicit Euler, 1 ms) under a PD hold plus an unknown constant
    torque and a known contact force, the estimate converges to the unknown torque (first order, 1/GAIN)."""
    model = robot.model
    data = model.createData()
    fid = _tip_frame(robot)
    obs = MomentumObserver(model, fid, GAIN)
    tau_d = np.array([1.5, -2.0, 0.8, 1.0, -0.5, 0.3, 0.2])
    f = np.array([0.0, 0.0, 5.0])  # known contact force on the tip, world frame
    q, v, dt = Q_HOME.copy(), np.zeros(7), 1e-3
    est = []
    for k in range(400):
        tau = pin.computeGeneralizedGravity(model, data, q) + 50.0 * (Q_HOME - q) - 5.0 * v
        obs.update(q, v, tau, f, dt) if k else obs.update(q, v, np.zeros(7), f, dt)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacement(model, data, fid)
        J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        a = pin.aba(model, data, q, v, tau + tau_d + J[:3].T @ f)
        v = v + dt * a
        q = q + dt * v
        est.append(obs.tau_d.copy())
    est = np.array(est)
    # first order: within 3 % (the observer's rectangle rule against the integrator's semi-implicit Euler while the arm
    # moves) after 20 time constants, and before that on its way (not a copy of the truth)
    np.testing.assert_allclose(est[-1], tau_d, atol=0.03 * np.abs(tau_d).max())
    np.testing.assert_allclose(obs.estimate, tau_d, atol=0.03 * np.abs(tau_d).max())  # the smoothed second stage
    assert np.abs(est[10] - tau_d).max() > 0.2 * np.abs(tau_d).max()
    t63 = 1.0 / GAIN
    k63 = int(round(t63 / dt))
    ratio = est[k63] / tau_d
    assert np.all((ratio > 0.5) & (ratio < 0.75))


def test_estimates_a_push_in_the_simulated_world(robot):
    """The world (MuJoCo, its own inertias with the rotor armature) pushes link 5 with 20 N: the estimate is the
    push's joint torque J^T F at the body's centre of mass, and it returns to about zero once the push ends."""
    params = WorldParams(joint_damping=(0.0,) * 7, joint_frictionloss=(0.0,) * 7)
    push = np.array([12.0, -10.0, 12.0])
    world = World(robot, None, params=params, noise=SensorNoise.none(),
                  disturbances=[Disturbance("panda_link5", np.r_[push, 0, 0, 0], 0.2, 0.7)])
    model = robot.model
    data = model.createData()
    obs = MomentumObserver(model, _tip_frame(robot), GAIN)
    dt = world.dt
    tau = np.zeros(7)
    log = {}
    for k in range(1000):
        t = k * dt
        m = world.measure()
        if k:
            obs.update(m.q, m.v, tau, m.lambda_raw, dt)
        tau = pin.computeGeneralizedGravity(model, data, m.q) + 80.0 * (Q_HOME - m.q) - 8.0 * m.v
        if abs(t - 0.65) < 0.5 * dt:
            log["during"] = (obs.tau_d.copy(), m.q.copy())
        world.step(tau)
    est, q = log["during"]
    bid = model.getJointId("panda_joint5")
    pin.computeJointJacobians(model, data, q)
    body = world.model.body("panda_link5")
    com_world = world.data.xipos[body.id].copy()  # after the push ended the arm is back near where it was
    J = pin.getJointJacobian(model, data, bid, pin.LOCAL_WORLD_ALIGNED)
    r = com_world - data.oMi[bid].translation
    truth = J[:3].T @ push + J[3:].T @ np.cross(r, push)
    assert np.abs(est - truth).max() < 0.1 * np.abs(truth).max() + 0.2
    assert np.abs(obs.tau_d).max() < 0.1 * np.abs(truth).max() + 0.2  # 0.3 s after the push: back to about zero


def test_a_dropped_reading_holds_the_estimate(robot):
    model = robot.model
    obs = MomentumObserver(model, _tip_frame(robot), GAIN, limit=np.full(7, 3.0))
    g = pin.computeGeneralizedGravity(model, model.createData(), Q_HOME)
    obs.update(Q_HOME, np.zeros(7), g, np.zeros(3), 1e-3)
    for _ in range(50):  # held still on 10 N m less than gravity: something holds it up, saturated at the limit
        obs.update(Q_HOME, np.zeros(7), g - 10.0, np.zeros(3), 1e-3)
    np.testing.assert_allclose(obs.tau_d, 3.0)
    before = obs.tau_d.copy()
    assert np.array_equal(obs.update(np.full(7, np.nan), np.zeros(7), g, np.zeros(3), 1e-3), before)
    obs.update(Q_HOME, np.zeros(7), g, np.full(3, np.nan), 1e-3)  # a dropped force reading: the last finite one
    assert np.all(np.isfinite(obs.tau_d))
    with pytest.raises(ConfigError):
        obs.update(Q_HOME, np.zeros(7), np.full(7, np.nan), np.zeros(3), 1e-3)
    with pytest.raises(ConfigError):
        MomentumObserver(model, 0, 0.0)


@pytest.mark.parametrize("backend", ["python", "native"])
def test_the_model_adds_tau_ext_to_the_controls(robot, backend):
    """SoftContactDynamics.tau_ext: a node's dynamics and its costs at (x, u) with tau_ext equal those at
    (x, u + tau_ext) without it (the dynamics integrate the total, the control cost regularises the total), while its
    torque constraint rows stay on u; the Python reference and the native twin alike."""
    from deburr.ocp.builder import OCPConfig, build_ocp

    if backend == "native":
        pytest.importorskip("deburr.ocp.native_twin", reason="native extension not built")
    x0 = np.concatenate([Q_HOME, 0.1 * np.ones(7), np.array([0.0, 0.0, 3.0])])
    ocp = build_ocp(robot, None, OCPConfig(contact="3d", dt=0.01, n_nodes=4, backend=backend), x0)
    ocp.dyn.set_contact_active(True)
    model = ocp.problem.runningModels[0]
    tau_ext = np.array([0.5, -1.0, 0.3, 0.7, -0.2, 0.1, 0.05])
    u = np.array([1.0, -2.0, 0.5, 3.0, 0.2, -0.4, 0.1])
    out = {}
    for name, ext, uu in (("with", tau_ext, u), ("total", np.zeros(7), u + tau_ext)):
        ocp.dyn.set_tau_ext(ext)
        d = model.createData()
        model.calc(d, x0, uu)
        out[name] = (np.array(d.xnext), float(d.cost), np.array(d.g))
    np.testing.assert_allclose(out["with"][0], out["total"][0], rtol=0, atol=1e-12)
    assert out["with"][1] == pytest.approx(out["total"][1], rel=1e-12)
    ng = out["with"][2].size
    assert ng >= 7, "no torque constraint rows: the test would not see where the limits act"
    np.testing.assert_allclose(out["with"][2][:7] - out["total"][2][:7], -tau_ext, atol=1e-12)
    assert np.abs(out["with"][0] - x0).max() > 1e-6  # the node moves
    with pytest.raises(ConfigError):
        ocp.dyn.set_tau_ext(np.ones(6))
    if backend == "native":
        ocp.dyn.set_tau_ext(tau_ext)
        np.testing.assert_allclose(np.asarray(ocp.dyn.native.tau_ext), tau_ext)
        with pytest.raises(Exception):
            ocp.dyn.native.tau_ext = np.full(7, np.nan)
