"""Shared fixtures of the simulated-world tests: the robot, scenario 1 without its wall, and a
configuration that seats the tip in hole1."""

import numpy as np
import pinocchio as pin
import pytest

from deburr.models.robot import Q_HOME
from deburr.models.scene import load_scene


@pytest.fixture(scope="session")
def scene():
    return load_scene("scenario1").without_tag("wall")


def tip_ik(robot, p_target, z_target, q0=Q_HOME, iters=200):
    """Damped least squares IK: tip centre at p_target [m], tool axis along z_target."""
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, q0)
    r0 = data.oMf[robot.tip_frame].rotation
    z = np.asarray(z_target, float) / np.linalg.norm(z_target)
    # rotation closest to the home one whose z column is z_target
    x = r0[:, 0] - z * (z @ r0[:, 0])
    x /= np.linalg.norm(x)
    target = pin.SE3(np.column_stack([x, np.cross(z, x), z]), np.asarray(p_target, float))
    q = np.array(q0, float)
    for _ in range(iters):
        pin.framesForwardKinematics(model, data, q)
        err = pin.log6(data.oMf[robot.tip_frame].actInv(target)).vector
        if np.linalg.norm(err) < 1e-10:
            break
        jac = pin.computeFrameJacobian(model, data, q, robot.tip_frame, pin.LOCAL)
        q = q + jac.T @ np.linalg.solve(jac @ jac.T + 1e-8 * np.eye(6), err)
    return q


@pytest.fixture(scope="session")
def seat_q(robot, scene):
    hole = scene.holes[0]
    return tip_ik(robot, hole.seated_tip_center(robot.tool.tip_radius), -hole.axis)


class PressController:
    """Joint PD around q_ref + gravity + J^T feed-forward of an axial push (tests only)."""

    def __init__(self, robot, q_ref, push_world, kp=300.0, kd=20.0):
        self.robot, self.q_ref = robot, np.asarray(q_ref, float)
        self.push = np.asarray(push_world, float)  # [N] force of the robot on the environment, world
        self.kp, self.kd = kp, kd  # [N m/rad], [N m s/rad]
        self.data = robot.model.createData()

    def __call__(self, q, v):
        model, data = self.robot.model, self.data
        g = pin.computeGeneralizedGravity(model, data, q)
        pin.computeJointJacobians(model, data, q)
        pin.framesForwardKinematics(model, data, q)
        jac = pin.getFrameJacobian(model, data, self.robot.tip_frame, pin.LOCAL_WORLD_ALIGNED)[:3]
        return g + jac.T @ self.push + self.kp * (self.q_ref - q) - self.kd * v
