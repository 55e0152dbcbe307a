"""The world reports every collision: non-adjacent links touching each other, and the tip touching a plate
other than the one of the hole it works on."""

import numpy as np

from deburr.models.scene import parse_scene
from deburr.sim.world import SensorNoise, World

from .conftest import tip_ik

FOLDED = np.array([-0.8, 0.19, 2.47, -3.07, -1.96, 2.7, -0.61])  # elbow folded: link5 inside link2

TWO_HOLES = {
    "name": "two_holes",
    "holes": [
        {"name": "near", "center": [0.5, 0.0, 0.2], "axis": [0, 0, 1]},
        {"name": "far", "center": [0.5, 0.3, 0.2], "axis": [0, 0, 1]},
    ],
    "obstacles": [],
}


def test_self_collision_is_simulated_and_counted(robot):
    world = World(robot, None, noise=SensorNoise.none())
    world.reset(FOLDED)
    pairs = world.self_collisions()
    assert ("panda_link2_collision", "panda_link5_collision") in pairs
    assert world.other_collision()
    assert any({c.robot_geom, c.scene_geom} == {"panda_link2_collision", "panda_link5_collision"}
               for c in world.other_collisions())
    # MuJoCo pushes the links apart: the simulation really has the contact
    assert world.data.efc_force.size > 0


def test_adjacent_links_stay_excluded(robot):
    from deburr.models.robot import Q_HOME

    world = World(robot, None, noise=SensorNoise.none())
    world.reset(Q_HOME)
    assert world.self_collisions() == []
    assert not world.other_collision()


def test_tip_on_another_holes_plate_is_a_collision(robot):
    scene = parse_scene(TWO_HOLES)
    world = World(robot, scene, noise=SensorNoise.none())
    far = scene.hole("far")
    # the tip pressed 1 mm into the far hole's plate, beside its opening
    target = far.center + np.array([0.02, 0.0, robot.tool.tip_radius - 0.001])
    world.reset(tip_ik(robot, target, -far.axis))
    hits = world.other_collisions("near")
    assert any(c.robot_geom == "tool_tip_collision" and c.scene_geom.startswith("far_plate") for c in hits)
    assert not world.other_collisions("far")  # working on that hole, the tip may touch its plate
    assert not world.other_collisions()  # no hole named: any hole's plate is allowed (the old rule)
