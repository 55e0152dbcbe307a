"""The Panda with the deburring tool: one URDF text, read by both Pinocchio and MuJoCo.

The Panda of ``example-robot-data`` is stripped of its hand and fingers; the tool of
:mod:`deburr.models.tool` is appended on ``panda_link8`` as three links:

* ``ft_mount``  (the flange-side half of the force-torque sensor),
* ``ft_sensor`` (origin = the sensor's measurement frame; carries the tool-side sensor half, the
  shaft and the spherical tip),
* ``tool_tip``  (massless, origin = centre of the tip sphere).

Pinocchio reads the text with ``buildModelFromXML`` (frames ``ft_sensor`` and ``tool_tip``),
MuJoCo with ``MjSpec.from_string`` (the same bodies, inertias and joint limits), so the two worlds
start from one description and a test holds them equal.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import example_robot_data
import numpy as np
import pinocchio as pin

from deburr.models.tool import ToolSpec, load_tool

ARM_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
ARM_LINKS = [f"panda_link{i}" for i in range(0, 8)]
# libfranka's published limits: torque [Nm], torque rate [Nm/s], joint velocity [rad/s]
TORQUE_LIMIT = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
TORQUE_RATE_LIMIT = 1000.0
VELOCITY_LIMIT = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
# A comfortable configuration, tool pointing down in front of the robot.
Q_HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785398])


def _erd_share() -> Path:
    here = Path(example_robot_data.__file__).resolve()
    # <prefix>/lib/python3.X/site-packages/example_robot_data/__init__.py -> <prefix>/share
    for parent in here.parents:
        cand = parent / "share" / "example-robot-data" / "robots" / "panda_description"
        if cand.is_dir():
            return cand
    raise FileNotFoundError("example-robot-data's panda_description was not found next to its package")


def _cylinder_inertia(m: float, r: float, h: float) -> np.ndarray:
    ixx = m * (3 * r * r + h * h) / 12.0
    return np.diag([ixx, ixx, m * r * r / 2.0])


def _inertial_xml(parent: ET.Element, inertia: pin.Inertia) -> None:
    el = ET.SubElement(parent, "inertial")
    c = inertia.lever
    ET.SubElement(el, "origin", xyz=f"{c[0]:.9g} {c[1]:.9g} {c[2]:.9g}", rpy="0 0 0")
    ET.SubElement(el, "mass", value=f"{inertia.mass:.9g}")
    i = inertia.inertia  # about the centre of mass
    ET.SubElement(
        el,
        "inertia",
        ixx=f"{i[0, 0]:.9g}",
        ixy=f"{i[0, 1]:.9g}",
        ixz=f"{i[0, 2]:.9g}",
        iyy=f"{i[1, 1]:.9g}",
        iyz=f"{i[1, 2]:.9g}",
        izz=f"{i[2, 2]:.9g}",
    )


def _shape_xml(link: ET.Element, kind: str, shape: tuple[str, dict], z: float, name: str) -> None:
    el = ET.SubElement(link, kind, name=name)
    ET.SubElement(el, "origin", xyz=f"0 0 {z:.9g}", rpy="0 0 0")
    geom = ET.SubElement(el, "geometry")
    ET.SubElement(geom, shape[0], **{k: f"{v:.9g}" for k, v in shape[1].items()})


def _add_fixed_link(robot: ET.Element, name: str, parent: str, z: float) -> ET.Element:
    link = ET.SubElement(robot, "link", name=name)
    joint = ET.SubElement(robot, "joint", name=f"{name}_joint", type="fixed")
    ET.SubElement(joint, "origin", xyz=f"0 0 {z:.9g}", rpy="0 0 0")
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=name)
    return link


def tool_inertia(tool: ToolSpec) -> pin.Inertia:
    """Inertia of everything below the measurement frame, expressed in the ft_sensor frame."""
    parts = [
        (tool.body_mass, tool.body_radius, tool.body_length, tool.body_length / 2),
        (tool.shaft_mass, tool.shaft_radius, tool.shaft_length, tool.shaft_length / 2),
    ]
    total = pin.Inertia.Zero()
    for m, r, h, zc in parts:
        total += pin.Inertia(m, np.array([0.0, 0.0, zc]), _cylinder_inertia(m, r, h))
    rho = tool.tip_radius
    total += pin.Inertia(
        tool.tip_mass, np.array([0.0, 0.0, tool.shaft_length]), np.eye(3) * 0.4 * tool.tip_mass * rho * rho
    )
    return total


def robot_urdf(tool: ToolSpec | None = None) -> str:
    """URDF text of the Panda without hand, with the tool; mesh paths absolute, STL only."""
    tool = tool or load_tool()
    share = _erd_share()
    tree = ET.parse(share / "urdf" / "panda.urdf")
    robot = tree.getroot()
    drop_links = {"panda_hand", "panda_hand_tcp", "panda_leftfinger", "panda_rightfinger"}
    for el in list(robot):
        if el.tag == "link" and el.get("name") in drop_links:
            robot.remove(el)
        elif el.tag == "joint" and el.find("child").get("link") in drop_links:
            robot.remove(el)
    for mesh in robot.iter("mesh"):
        fname = mesh.get("filename")
        stem = Path(fname).stem
        mesh.set("filename", str(share / "meshes" / "collision" / f"{stem}.stl"))

    mount = _add_fixed_link(robot, "ft_mount", "panda_link8", 0.0)
    _inertial_xml(
        mount,
        pin.Inertia(
            tool.mount_mass,
            np.array([0.0, 0.0, tool.mount_length / 2]),
            _cylinder_inertia(tool.mount_mass, tool.mount_radius, tool.mount_length),
        ),
    )
    cyl = ("cylinder", {"radius": tool.mount_radius, "length": tool.mount_length})
    for kind in ("visual", "collision"):
        _shape_xml(mount, kind, cyl, tool.mount_length / 2, f"ft_mount_{kind}")

    sensor = _add_fixed_link(robot, "ft_sensor", "ft_mount", tool.sensor_offset)
    _inertial_xml(sensor, tool_inertia(tool))
    body = ("cylinder", {"radius": tool.body_radius, "length": tool.body_length})
    shaft_len = tool.shaft_length - tool.body_length - tool.tip_radius / 2
    shaft = ("cylinder", {"radius": tool.shaft_radius, "length": shaft_len})
    tip = ("sphere", {"radius": tool.tip_radius})
    for kind in ("visual", "collision"):
        _shape_xml(sensor, kind, body, tool.body_length / 2, f"tool_body_{kind}")
        _shape_xml(sensor, kind, shaft, tool.body_length + shaft_len / 2, f"tool_shaft_{kind}")
        _shape_xml(sensor, kind, tip, tool.shaft_length, f"tool_tip_{kind}")
    _add_fixed_link(robot, "tool_tip", "ft_sensor", tool.shaft_length)
    ET.indent(tree)
    return ET.tostring(robot, encoding="unicode")


def _read_stl(path: Path) -> np.ndarray:
    """Vertices (N, 3) of a binary STL file."""
    raw = path.read_bytes()
    n = int(np.frombuffer(raw, dtype="<u4", count=1, offset=80)[0])
    rec = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    tris = np.frombuffer(raw, dtype=rec, count=n, offset=84)
    return np.unique(tris["v"].reshape(-1, 3).astype(float), axis=0)


@dataclass(frozen=True)
class Capsule:
    """A capsule fixed to a robot frame: segment p0-p1 [m] in that frame, radius [m]."""

    name: str
    frame: str
    p0: np.ndarray
    p1: np.ndarray
    radius: float

    @property
    def half_length(self) -> float:
        return 0.5 * float(np.linalg.norm(self.p1 - self.p0))

    def placement(self) -> pin.SE3:
        """Frame -> capsule-centre placement, capsule axis along z (coal's convention)."""
        axis = self.p1 - self.p0
        n = np.linalg.norm(axis)
        z = axis / n if n > 1e-12 else np.array([0.0, 0.0, 1.0])
        rot = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), z).matrix()
        return pin.SE3(rot, 0.5 * (self.p0 + self.p1))


def fit_capsule(points: np.ndarray, quantile: float = 0.99) -> tuple[np.ndarray, np.ndarray, float]:
    """Capsule along the principal axis of a point cloud, covering ``quantile`` of its points."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    a = vt[0]
    s = (points - c) @ a
    perp = np.linalg.norm((points - c) - np.outer(s, a), axis=1)
    r = float(np.quantile(perp, quantile))
    lo, hi = s.min() + r, s.max() - r
    if hi < lo:
        lo = hi = 0.5 * (s.min() + s.max())
    return c + lo * a, c + hi * a, r


@functools.lru_cache(maxsize=None)
def link_capsules() -> tuple[Capsule, ...]:
    """Capsule approximations of Panda links 1-7, fitted to the collision meshes."""
    share = _erd_share()
    caps = []
    for i in range(1, 8):
        pts = _read_stl(share / "meshes" / "collision" / f"link{i}.stl")
        p0, p1, r = fit_capsule(pts)
        caps.append(Capsule(f"link{i}", f"panda_link{i}", p0, p1, r))
    return tuple(caps)


def tool_capsules(tool: ToolSpec) -> tuple[Capsule, ...]:
    z0 = np.zeros(3)
    return (
        Capsule("tool_sensor", "ft_sensor", z0 - [0, 0, tool.mount_length], z0 + [0, 0, tool.body_length],
                tool.body_radius),
        Capsule("tool_shaft", "ft_sensor", np.array([0, 0, tool.body_length + tool.shaft_radius]),
                np.array([0, 0, tool.shaft_length - tool.tip_radius - tool.shaft_radius]), tool.shaft_radius),
        Capsule("tool_tip", "tool_tip", z0.copy(), z0.copy(), tool.tip_radius),
    )


# The paper's forearm capsule: Panda link 5 (elbow to wrist).
FOREARM = "link5"


@dataclass
class RobotModel:
    """Pinocchio model of the Panda with the tool, and its capsule collision description."""

    tool: ToolSpec
    model: pin.Model
    urdf: str
    capsules: tuple[Capsule, ...]
    tip_frame: int = field(init=False)
    sensor_frame: int = field(init=False)

    def __post_init__(self) -> None:
        self.tip_frame = self.model.getFrameId("tool_tip")
        self.sensor_frame = self.model.getFrameId("ft_sensor")

    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def torque_limit(self) -> np.ndarray:
        return TORQUE_LIMIT.copy()

    @property
    def q_lower(self) -> np.ndarray:
        return self.model.lowerPositionLimit.copy()

    @property
    def q_upper(self) -> np.ndarray:
        return self.model.upperPositionLimit.copy()

    def capsule(self, name: str) -> Capsule:
        for c in self.capsules:
            if c.name == name:
                return c
        raise KeyError(f"no robot capsule '{name}', have {[c.name for c in self.capsules]}")

    def tip_pose(self, q: np.ndarray, data: pin.Data | None = None) -> pin.SE3:
        """tip_to_world placement at configuration q."""
        data = data or self.model.createData()
        pin.framesForwardKinematics(self.model, data, q)
        return data.oMf[self.tip_frame].copy()

    def tip_jacobian(self, q: np.ndarray, data: pin.Data | None = None, angular: bool = False) -> np.ndarray:
        """Linear Jacobian (3, 7) of the tool tip at q, world axes (d tip / d q) [m/rad]; with ``angular`` the whole
        (6, 7) one, the angular rows [1] below the linear ones."""
        data = data or self.model.createData()
        pin.computeJointJacobians(self.model, data, q)
        pin.framesForwardKinematics(self.model, data, q)
        J = pin.getFrameJacobian(self.model, data, self.tip_frame, pin.LOCAL_WORLD_ALIGNED)
        return J.copy() if angular else J[:3].copy()


def build_robot(tool: ToolSpec | None = None) -> RobotModel:
    """The Panda + tool Pinocchio model (7 revolute joints, fixed base at the world origin)."""
    tool = tool or load_tool()
    urdf = robot_urdf(tool)
    model = pin.buildModelFromXML(urdf)
    model.effortLimit = TORQUE_LIMIT.copy()
    model.velocityLimit = VELOCITY_LIMIT.copy()
    return RobotModel(tool, model, urdf, link_capsules() + tool_capsules(tool))
