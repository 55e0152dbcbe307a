"""Where a hole can be at all for this arm and tool: within reach of the shoulder, and outside the base.

Checked when a scene is described (``deburr scene``) and before a scenario runs, so that an impossible
scene ends with one line naming the hole, before any IK or simulation:

- reach: the tip can be at most :func:`reach` from the shoulder (the origin of joint 2): the length of the
  chain shoulder -> elbow (joint 4) -> wrist (joint 6) -> tip, each distance fixed whatever the joints do
  (every joint turns about an axis through its origin), 0.95 m with the shipped tool;
- base clearance: a hole whose centre lies inside the robot base's footprint (the base link's collision mesh,
  radius about 0.11 m around the base axis) below the shoulder cannot be reached without the tool or the arm
  passing through the base.
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin

from deburr.models.errors import ConfigError
from deburr.models.robot import RobotModel, _erd_share, _read_stl
from deburr.models.scene import Scene


def shoulder(robot: RobotModel) -> np.ndarray:
    """[m] world position of the axis of joint 2 (it does not move with the arm)."""
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, pin.neutral(robot.model))
    return data.oMi[robot.model.getJointId("panda_joint2")].translation.copy()


def reach(robot: RobotModel) -> float:
    """[m] an upper bound of the shoulder-tip distance: |j2 j4| + |j4 j6| + |j6 tip|, each rigid."""
    m = robot.model
    data = m.createData()
    q = pin.neutral(m)
    pin.forwardKinematics(m, data, q)
    p = [data.oMi[m.getJointId(f"panda_joint{i}")].translation for i in (2, 4, 6)]
    p.append(robot.tip_pose(q).translation)
    return float(sum(np.linalg.norm(b - a) for a, b in zip(p[:-1], p[1:])))


@functools.lru_cache(maxsize=None)
def base_footprint() -> tuple[float, float]:
    """(radius, height) [m] of the base link's collision mesh around the base axis (base frame = world)."""
    pts = _read_stl(_erd_share() / "meshes" / "collision" / "link0.stl")
    return float(np.max(np.linalg.norm(pts[:, :2], axis=1))), float(np.max(pts[:, 2]))


def workspace_problems(robot: RobotModel, scene: Scene) -> list[str]:
    """One sentence per hole that no configuration can reach."""
    s, r_max = shoulder(robot), reach(robot)
    radius, _ = base_footprint()
    out = []
    for h in scene.holes:
        d = float(np.linalg.norm(h.center - s))
        if d > r_max:
            out.append(f"hole '{h.name}' is {d:.3f} m from the shoulder, beyond the reach of the arm and tool "
                       f"({r_max:.3f} m)")
        radial = float(np.linalg.norm(h.center[:2]))
        if radial < radius and h.center[2] < s[2]:
            out.append(f"hole '{h.name}' lies inside the robot base's footprint ({radial:.3f} m from the base axis, "
                       f"footprint radius {radius:.3f} m, below the shoulder)")
    return out


def check_workspace(robot: RobotModel, scene: Scene) -> None:
    """Raise a ConfigError naming the first hole out of the workspace (and how many more there are)."""
    problems = workspace_problems(robot, scene)
    if problems:
        more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
        raise ConfigError(f"scene '{scene.name}': {problems[0]}{more}")
