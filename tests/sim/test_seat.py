"""The world's hole: a push inside the paper's friction cone (0.6 x 30 N = 18 N) holds the seated
tip, a push well beyond it slips the tip out; the world's parameters take effect."""

import mujoco
import numpy as np
import pytest

from deburr.models.mujoco_world import WorldParams, build_mujoco
from deburr.models.robot import Q_HOME
from deburr.sim.seat import seat_push
from deburr.sim.world import SensorNoise, World


def test_push_inside_the_cone_holds(robot, scene, seat_q):
    r = seat_push(robot, scene, 10.0, seat_q)
    assert not r.slipped
    assert r.displacement < 1e-4  # [m]
    assert r.axial_stiffness > 1e5  # [N/m] a stiff seat, not a soft spring


def test_push_beyond_the_cone_slips_out(robot, scene, seat_q):
    r = seat_push(robot, scene, 40.0, seat_q)
    assert r.slipped
    assert r.displacement > 0.01  # [m] out of the 6 mm countersink, not a creep


def test_seat_holds_in_every_lateral_direction(robot, scene, seat_q):
    for phi in (np.pi / 4, np.pi / 2, np.pi):
        r = seat_push(robot, scene, 10.0, seat_q, direction=np.array([np.cos(phi), np.sin(phi), 0.0]),
                      settle=0.3, ramp=0.3, hold=0.4)
        assert not r.slipped, phi


def test_world_parameters_take_effect(robot, scene):
    plain = WorldParams(joint_damping=(0.0,) * 7, joint_frictionloss=(0.0,) * 7, armature=(0.0,) * 7)
    real = WorldParams()
    m0, m1 = build_mujoco(robot, scene, plain), build_mujoco(robot, scene, real)
    np.testing.assert_allclose(m1.dof_armature, real.armature)
    np.testing.assert_allclose(m1.dof_damping, real.joint_damping)
    np.testing.assert_allclose(m1.dof_frictionloss, real.joint_frictionloss)
    # armature adds to the mass matrix diagonal
    d0, d1 = mujoco.MjData(m0), mujoco.MjData(m1)
    for m, d in ((m0, d0), (m1, d1)):
        d.qpos[:] = Q_HOME
        mujoco.mj_forward(m, d)
    full = [np.zeros((7, 7)), np.zeros((7, 7))]
    mujoco.mj_fullM(m0, d0, full[0])
    mujoco.mj_fullM(m1, d1, full[1])
    np.testing.assert_allclose(np.diag(full[1] - full[0]), real.armature, atol=1e-12)
    # friction and damping slow a free wrist joint spinning at 1 rad/s under gravity compensation
    speeds = []
    for params in (plain, real):
        w = World(robot, scene, params, SensorNoise.none())
        w.reset(Q_HOME, v=np.array([0, 0, 0, 0, 0, 0, 1.0]))
        for _ in range(100):
            w.step(w.data.qfrc_bias.copy())
        speeds.append(w.data.qvel[6])
    assert speeds[0] > 0.9 and speeds[1] < 0.5 * speeds[0], speeds
    with pytest.raises(ValueError, match="armature"):
        WorldParams(armature=(0.1,) * 6)
    with pytest.raises(ValueError, match="friction"):
        WorldParams(friction=-1.0)
