"""The robot/tool/scene description and its two builders (Pinocchio and MuJoCo) agree."""

import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from deburr.models.errors import ConfigError
from deburr.models.geometry import build_collision_model, countersink_capsules, min_distance, scene_solids
from deburr.models.mujoco_world import WorldParams, build_mujoco
from deburr.models.robot import Q_HOME
from deburr.models.scene import load_scene, parse_scene, shipped_scenes
from deburr.models.tool import load_tool


@pytest.fixture(scope="module")
def scene():
    return load_scene("scenario1")


def test_tool_frames(robot):
    tool = robot.tool
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, Q_HOME)
    flange = data.oMf[robot.model.getFrameId("panda_link8")]
    tip = data.oMf[robot.tip_frame]
    sensor = data.oMf[robot.sensor_frame]
    # the tip sits on the flange z axis, tool_offset away, the sensor frame in between
    np.testing.assert_allclose(flange.actInv(tip.translation), [0, 0, tool.tip_offset], atol=1e-12)
    np.testing.assert_allclose(flange.actInv(sensor.translation), [0, 0, tool.sensor_offset], atol=1e-12)
    # no hand, no fingers: 7 joints only
    assert robot.model.nq == 7 and robot.model.nv == 7
    assert not any("finger" in n or "hand" in n for n in robot.model.names)


def test_tool_mass_is_in_the_model(robot):
    tool = robot.tool
    # the last joint carries link7 + tool: its mass exceeds link7's 0.7355 kg by the tool mass
    m7 = robot.model.inertias[7].mass
    assert m7 == pytest.approx(0.735522 + tool.mount_mass + tool.mass_below_sensor, abs=1e-6)


def test_pinocchio_and_mujoco_agree():
    """Mass matrix, gravity torque and tip pose at random configurations (the check of `deburr verify`)."""
    from deburr.ocp.verify import mujoco_checks

    rows = mujoco_checks(seed=1, n=10)
    assert len(rows) == 4
    for row in rows:
        assert row["ok"], row


def test_armature_takes_effect(robot):
    a = 0.3  # [kg m^2]
    m = build_mujoco(robot, None, WorldParams(armature=(a,) * 7))
    d = mujoco.MjData(m)
    d.qpos[:] = Q_HOME
    mujoco.mj_forward(m, d)
    mj_mass = np.zeros((7, 7))
    mujoco.mj_fullM(m, d, mj_mass)
    pin_mass = pin.crba(robot.model, robot.model.createData(), Q_HOME)
    np.testing.assert_allclose(np.diag(mj_mass) - np.diag(pin_mass), a, atol=1e-10)


def test_seated_tip_touches_cone(robot, scene):
    hole = scene.holes[0]
    rho = robot.tool.tip_radius
    c = hole.seated_tip_center(rho)
    for p0, p1 in countersink_capsules(hole, radius=0.0008):
        # distance from the tip centre to each capsule segment is rho + capsule radius
        s = np.clip((c - p0) @ (p1 - p0) / ((p1 - p0) @ (p1 - p0)), 0, 1)
        assert np.linalg.norm(c - (p0 + s * (p1 - p0))) == pytest.approx(rho + 0.0008, abs=1e-9)


def test_collision_model(robot, scene):
    cm = build_collision_model(robot, scene.without_tag("wall"))
    d, pair = min_distance(robot, cm, Q_HOME)
    assert d > 0.05, pair  # home is clear of the table and the plate
    names = [g.name for g in cm.geom_model.geometryObjects]
    assert "link5" in names and "table" in names
    with pytest.raises(KeyError):
        cm.pair_index("tool_tip", "hole1_plate0")  # the tip may touch its hole


def test_scene_solids_plate_has_opening(scene):
    plates = [s for s in scene_solids(scene) if s.role == "plate"]
    assert len(plates) == 4
    hole = scene.holes[0]
    for s in plates:  # no plate box covers the hole centre
        local = s.placement.actInv(hole.center)
        assert np.any(np.abs(local) > s.size / 2 - 1e-12)


BAD = [
    ({"name": "x", "holes": []}, "holes"),
    ({"name": "x", "holes": [{"name": "h", "center": [0, 0], "axis": [0, 0, 1]}]}, "holes[0].center"),
    ({"name": "x", "holes": [{"name": "h", "center": [0, 0, 0], "axis": [0, 0, 0]}]}, "holes[0].axis"),
    ({"name": "x", "holes": [{"name": "h", "center": [0, 0, 0], "axis": [0, 0, 1], "diameter": -1}]}, "diameter"),
    ({"name": "x", "holes": [{"name": "h", "center": [0, 0, 0], "axis": [0, 0, 1], "colour": 1}]}, "colour"),
    (
        {"name": "x", "holes": [{"name": "h", "center": [0, 0, 0], "axis": [0, 0, 1]}],
         "obstacles": [{"type": "cone", "name": "c"}]},
        "obstacles[0].type",
    ),
    (
        {"name": "x", "holes": [{"name": "h", "center": [0, 0, 0], "axis": [0, 0, 1]}],
         "obstacles": [{"type": "box", "name": "b", "center": [0, 0, 0], "size": [1, 0, 1]}]},
        "obstacles[0].size",
    ),
]


@pytest.mark.parametrize("raw, field", BAD)
def test_bad_scene_names_the_field(raw, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        parse_scene(raw, "test.yaml")


def test_shipped_scenes_load():
    assert "scenario1" in shipped_scenes()
    for name in shipped_scenes():
        s = load_scene(name)
        tool = load_tool()
        for h in s.holes:
            h.check_tip(tool.tip_radius)
            assert math.isclose(np.linalg.norm(h.axis), 1.0)


def test_unknown_scene_message():
    with pytest.raises(ConfigError, match="neither a shipped scene"):
        load_scene("no_such_scene")


def test_transformed_scene_moves_holes_and_obstacles(scene):

    R = pin.exp3(np.array([0.0, 0.0, math.radians(2.0)]))
    t = np.array([0.003, -0.002, 0.0])
    moved = scene.transformed(R, t, pivot=scene.holes[0].center)
    np.testing.assert_allclose(moved.holes[0].center, scene.holes[0].center + t)
    np.testing.assert_allclose(moved.holes[0].axis, scene.holes[0].axis)  # vertical axis, yaw only
    wall, wall2 = scene.obstacles[0], moved.obstacles[0]
    np.testing.assert_allclose(wall2.normal, R @ wall.normal)
    assert moved.table == scene.table
