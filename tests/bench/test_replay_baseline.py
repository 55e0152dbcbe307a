"""The benchmark's inputs: the replayed deburring measurements follow the task, and the rigid baseline solves
the same horizon to a usable plan with the controller's own warm-start shift."""

import numpy as np
import pinocchio as pin
import pytest

from deburr.bench.baseline import RigidBaselineMPC
from deburr.bench.replay import deburring_pass
from deburr.models.errors import ConfigError
from deburr.models.scene import load_scene


@pytest.fixture(scope="module")
def dpass(robot):
    return deburring_pass(robot, load_scene("scenario1"), window_s=0.3)


def test_replay_follows_the_deburring_references(robot, dpass):
    rep = dpass.replay(period=0.01, n=20, seed=0)
    assert len(rep) == 20 and rep.q.shape == (20, 7) and rep.force_world.shape == (20, 3)
    data = robot.model.createData()
    for ti in rep.t[::5]:
        q = dpass.spline(ti)
        pin.framesForwardKinematics(robot.model, data, q)
        ref = dpass.task.at(float(ti))
        tip = data.oMf[robot.tip_frame]
        assert np.linalg.norm(tip.translation - dpass.task.seat) < 1e-4  # the tip stays in the seat
        assert np.linalg.norm(pin.log3(ref.R_ref.T @ tip.rotation)) < 1e-3  # the tool follows the tilt
    # velocities are the spline's slope (noise std 2e-3 rad/s)
    h = 1e-5
    fd = (dpass.spline(rep.t + h) - dpass.spline(rep.t - h)) / (2 * h)
    assert np.max(np.abs(rep.v - fd)) < 0.02
    # the measured force is the reference along the hole axis (noise std 0.3 N)
    assert np.allclose(rep.force_world.mean(0), 30.0 * dpass.task.n, atol=0.5)
    # the same seed gives the same replay, another one another
    assert np.array_equal(dpass.replay(0.01, 20, seed=0).q, rep.q)
    assert not np.array_equal(dpass.replay(0.01, 20, seed=1).q, rep.q)


def test_replay_window_is_checked(robot, dpass):
    with pytest.raises(ConfigError, match="window"):
        dpass.replay(period=0.01, n=100)
    with pytest.raises(ConfigError, match="past its end"):
        deburring_pass(robot, load_scene("scenario1"), window_s=20.0)


def test_rigid_baseline_solves_a_usable_plan(robot, dpass):
    rep = dpass.replay(period=0.005, n=3, seed=0)
    mpc = RigidBaselineMPC(robot, n_nodes=15, dt=0.02, max_qp_iters=50, termination_tolerance=1e-4,
                           q0=rep.q[0])
    lim = robot.torque_limit
    prev = None
    for i in range(3):
        t = float(rep.t[i])
        mpc.set_references(t, dpass.task)
        ref = dpass.task.at(t + 3 * mpc.dt)
        assert np.allclose(mpc._pos[3].reference, ref.p_ref) and np.allclose(mpc._rot[3].reference, ref.R_ref)
        x0 = np.concatenate([rep.q[i], rep.v[i]])
        xs, us = mpc.warm_start(t, x0)
        assert np.array_equal(xs[0], x0)
        if prev is not None:  # the shift moves the last solution on by the elapsed time (1/4 node here)
            assert np.allclose(us[0], 0.75 * prev["us"][0] + 0.25 * prev["us"][1])
        res = mpc.solve(t, x0, xs, us)
        assert res["ok"] and res["iters"] >= 1
        assert np.all(np.abs(res["us"]) <= lim + 1e-6)
        prev = res
    # the plan holds the arm near its measured state over the horizon (the tip tracks the seat)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, prev["xs"][-1][:7])
    assert np.linalg.norm(data.oMf[robot.tip_frame].translation - dpass.task.seat) < 0.02
