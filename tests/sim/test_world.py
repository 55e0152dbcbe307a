"""The simulated world: stepping, limit counters, the F/T sensor turned into lambda, disturbances,
contact classification and clearance."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from deburr.models.errors import ConfigError
from deburr.models.mujoco_world import WorldParams
from deburr.models.robot import Q_HOME, TORQUE_LIMIT
from deburr.sim.world import Disturbance, SensorNoise, World

from .conftest import PressController


def hold(world, robot, q_ref, steps, push=np.zeros(3), noise_free=True):
    ctrl = PressController(robot, q_ref, push)
    for _ in range(steps):
        world.step(ctrl(world.data.qpos.copy(), world.data.qvel.copy()))


def test_at_rest_in_free_space_reads_zero(robot, scene):
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    hold(world, robot, Q_HOME, 500)
    m = world.measure()
    raw = m.wrench_sensor
    # the raw reading carries the tool's weight, the compensated force does not
    assert np.linalg.norm(raw[:3]) == pytest.approx(robot.tool.mass_below_sensor * 9.81, rel=1e-3)
    assert np.linalg.norm(m.lambda_raw) < 1e-6
    assert world.contacts() == []


def test_moving_arm_inertial_load_is_compensated(robot, scene):
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME, v=np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.5, 2.0]))
    worst = 0.0
    for k in range(300):
        tau = 5.0 * np.sin(2 * np.pi * 3 * k * 1e-3) * np.array([0, 1, 0, 1, 0.2, 0.2, 0.2])
        g = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), world.data.qpos)
        world.step(g + tau)
        m = world.measure()
        worst = max(worst, np.linalg.norm(m.lambda_raw))
        raw = np.linalg.norm(m.wrench_sensor[:3])
    assert world.contacts() == []
    assert worst < 1e-6, worst
    assert raw > 0.5  # the uncompensated reading does move


def test_pressing_into_the_hole_matches_the_contact_force(robot, scene, seat_q):
    hole = scene.holes[0]
    for noise, tol in ((SensorNoise.none(), 1e-6), (SensorNoise(), 0.8)):
        world = World(robot, scene, noise=noise, seed=3)
        world.reset(seat_q)
        hold(world, robot, seat_q, 1500, push=-30.0 * hole.axis)
        true = world.true_tip_force()
        m = world.measure()
        assert hole.axis @ true == pytest.approx(30.0, abs=3.0)  # the joint PD takes a little
        assert hole.axis @ m.lambda_raw == pytest.approx(hole.axis @ true, abs=tol)
        assert np.linalg.norm(m.lambda_raw - true) < tol * np.sqrt(3)
        state = world.hole_contact(hole)
        assert state.in_hole and not state.slipped and state.cone_contacts >= 3
        assert not world.other_collision()


def test_noise_statistics(robot, scene):
    world = World(robot, scene, noise=SensorNoise(force_std=(0.1, 0.1, 0.2)), seed=1)
    world.reset(Q_HOME)
    hold(world, robot, Q_HOME, 200)
    true = world.true_wrench_sensor()
    samples = np.array([world.measure().wrench_sensor - true for _ in range(2000)])
    np.testing.assert_allclose(samples[:, :3].std(0), [0.1, 0.1, 0.2], rtol=0.1)
    assert np.all(np.abs(samples[:, :3].mean(0)) < 0.02)
    # the same seed gives the same noise after reset
    a = world.reset(Q_HOME, seed=7)
    b = world.reset(Q_HOME, seed=7)
    np.testing.assert_array_equal(a.wrench_sensor, b.wrench_sensor)


def test_limit_counters(robot, scene):
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    g = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), Q_HOME)
    world.step(g)
    world.step(g + np.array([0, 0, 0, 0, 0, 0, 0.5]))  # 500 N m/s: allowed
    assert world.limits.torque_rate.sum() == 0
    world.step(g + np.array([0, 0, 0, 0, 0, 0, 2.0]))  # 1500 N m/s on joint 7
    assert world.limits.torque_rate.tolist() == [0, 0, 0, 0, 0, 0, 1]
    world.step(np.array([200.0, 0, 0, 0, 0, 0, -50.0]))
    assert world.limits.torque_clipped.tolist() == [1, 0, 0, 0, 0, 0, 1]
    np.testing.assert_array_equal(world.tau_applied[[0, 6]], [TORQUE_LIMIT[0], -TORQUE_LIMIT[6]])
    world.reset(Q_HOME, v=np.array([0, 0, 0, 0, 0, 0, 3.0]))
    world.step(np.zeros(7))
    assert world.limits.velocity[6] == 1 and world.limits.steps == 1
    with pytest.raises(ConfigError, match="7 joint torques"):
        world.step(np.zeros(6))
    with pytest.raises(ConfigError, match="non-finite"):
        world.step(np.full(7, np.nan))
    with pytest.raises(ConfigError, match="finite q"):
        world.reset(np.zeros(3))


def test_disturbance_moves_the_arm(robot, scene):
    push = Disturbance("panda_link7", np.array([0.0, 20.0, 0.0, 0.0, 0.0, 0.0]), 0.1, 0.3)
    runs = {}
    for name, dists in (("calm", []), ("pushed", [push])):
        world = World(robot, scene, noise=SensorNoise.none(), disturbances=dists)
        world.reset(Q_HOME)
        hold(world, robot, Q_HOME, 250)
        runs[name] = world.tip_center()
        assert world.data.xfrc_applied.any() == (name == "pushed")
        hold(world, robot, Q_HOME, 100)
        assert not world.data.xfrc_applied.any()  # switched off at t_end
    dy = runs["pushed"][1] - runs["calm"][1]
    assert dy > 0.01, dy  # pushed along +y by several centimetres against the joint PD
    with pytest.raises(ConfigError, match="no body 'nope'"):
        World(robot, scene, disturbances=[Disturbance("nope", np.zeros(6), 0, 1)])
    with pytest.raises(ConfigError, match="t_start < t_end"):
        Disturbance("panda_link7", np.zeros(6), 1.0, 0.5)


@pytest.mark.parametrize("j1, colliding", [(0.0, False), (0.25, False), (0.75, True)])
def test_other_collision_and_clearance(robot, j1, colliding):
    """Clearance equals a brute force over every robot/scene geom pair; turning the base joint towards the
    wall of scenario1 (at y = 0.235 m) first brings the arm close (13 mm at 0.25 rad), then through it."""
    from deburr.models.scene import load_scene

    full = load_scene("scenario1")  # with its wall
    world = World(robot, full, noise=SensorNoise.none())
    q = Q_HOME.copy()
    q[0] = j1
    world.reset(q)
    d, a, b = world.min_clearance()
    # reference: brute force over every robot/scene geom pair, with the same cutoff
    m = world.model
    ref = min(
        mujoco.mj_geomDistance(m, world.data, gr, gs, 0.1, None)
        for gr in world._clear_robot for gs in world._clear_scene
    )
    assert d == pytest.approx(min(ref, 0.1), abs=1e-9)
    assert world.other_collision() == colliding == (d < 0)
    if colliding:
        hits = world.other_collisions()
        assert hits and all(c.scene_geom == "wall" for c in hits)
        assert {c.robot_geom for c in hits} >= {"panda_link5_collision"}
    else:
        assert not world.other_collisions()


def test_hole_contact_uses_the_holes_placement_in_this_world(robot):
    """A workpiece placed off its nominal pose: the tip seated in the real hole is in it, even when the caller
    (the controller's task) names the nominal hole."""
    from deburr.models.scene import load_scene

    nominal = load_scene("scenario1").without_tag("wall")
    placed = nominal.transformed(pin.exp3(np.zeros(3)), np.array([0.0, 0.0025, 0.0]))
    world = World(robot, placed)
    assert np.allclose(world.scene.hole("hole1").center, nominal.hole("hole1").center + [0.0, 0.0025, 0.0])
    a = world.hole_contact(nominal.hole("hole1"))
    b = world.hole_contact("hole1")
    assert a == b
