"""Scene and robot geometry as primitive solids, and the coal collision model built from them.

:func:`scene_solids` is the single place where a scene becomes boxes, planes and capsules in the
world frame. The Pinocchio/coal side (:func:`build_collision_model`, used by the MPC and the
planner) and the MuJoCo side (:mod:`deburr.models.mujoco_world`) are both built from it. The only
geometry MuJoCo has in addition is the countersink cone of each hole (:func:`countersink_capsules`),
which the planner and the MPC do not need (the tip is meant to touch it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import coal
import numpy as np
import pinocchio as pin

from deburr.models.robot import RobotModel
from deburr.models.scene import Hole, Scene, frame_from_axis


@dataclass(frozen=True)
class Solid:
    """A primitive solid fixed in the world."""

    name: str
    kind: str  # "box" | "plane" | "capsule"
    role: str  # "table" | "plate" | "obstacle"
    placement: pin.SE3  # solid_to_world; box/capsule centre, plane point (z = normal)
    size: np.ndarray | None = None  # box full extents
    radius: float = 0.0  # capsule
    half_length: float = 0.0  # capsule, along local z
    hole: str = ""  # plate: the hole it holds
    tag: str = ""


def plate_boxes(hole: Hole) -> list[tuple[np.ndarray, np.ndarray]]:
    """Four boxes (centre in the hole frame, full size) forming a plate with a square opening."""
    a = hole.countersink_diameter / 2 + 0.001  # [m] half-width of the opening
    half = hole.plate_size / 2
    t = hole.plate_thickness
    w = half - a
    c = a + w / 2
    return [
        (np.array([0.0, c, -t / 2]), np.array([hole.plate_size, w, t])),
        (np.array([0.0, -c, -t / 2]), np.array([hole.plate_size, w, t])),
        (np.array([c, 0.0, -t / 2]), np.array([w, 2 * a, t])),
        (np.array([-c, 0.0, -t / 2]), np.array([w, 2 * a, t])),
    ]


def countersink_capsules(hole: Hole, n: int = 24, radius: float = 0.0008) -> list[tuple[np.ndarray, np.ndarray]]:
    """Capsule segments (world p0, p1) of radius ``radius`` whose surfaces form the countersink cone."""
    a = hole.half_angle
    r_top, r_bot = hole.countersink_diameter / 2, hole.diameter / 2
    h = (r_top - r_bot) / math.tan(a)
    rot = hole.rotation()
    out = []
    for k in range(n):
        phi = 2 * math.pi * k / n
        e = np.array([math.cos(phi), math.sin(phi), 0.0])
        normal = -math.cos(a) * e + math.sin(a) * np.array([0.0, 0.0, 1.0])  # towards the free side
        top = r_top * e - radius * normal
        bot = r_bot * e + np.array([0.0, 0.0, -h]) - radius * normal
        out.append((hole.center + rot @ top, hole.center + rot @ bot))
    return out


def scene_solids(scene: Scene) -> list[Solid]:
    solids: list[Solid] = []
    if scene.table is not None:
        t = scene.table
        centre = np.array([t.center[0], t.center[1], t.height - t.thickness / 2])
        solids.append(Solid("table", "box", "table", pin.SE3(np.eye(3), centre),
                            size=np.array([t.size[0], t.size[1], t.thickness])))
    for hole in scene.holes:
        rot = hole.rotation()
        for k, (c, size) in enumerate(plate_boxes(hole)):
            solids.append(Solid(f"{hole.name}_plate{k}", "box", "plate", pin.SE3(rot, hole.center + rot @ c),
                                size=size, hole=hole.name))
    for o in scene.obstacles:
        if o.type == "plane":
            solids.append(Solid(o.name, "plane", "obstacle", pin.SE3(frame_from_axis(o.normal), o.point), tag=o.tag))
        elif o.type == "box":
            solids.append(Solid(o.name, "box", "obstacle", pin.SE3(o.rotation, o.center), size=o.size, tag=o.tag))
        else:
            axis = o.p1 - o.p0
            length = float(np.linalg.norm(axis))
            rot = frame_from_axis(axis) if length > 1e-12 else np.eye(3)
            solids.append(Solid(o.name, "capsule", "obstacle", pin.SE3(rot, 0.5 * (o.p0 + o.p1)),
                                radius=o.radius, half_length=length / 2, tag=o.tag))
    return solids


def coal_shape(solid: Solid):
    if solid.kind == "box":
        return coal.Box(*solid.size)
    if solid.kind == "capsule":
        return coal.Capsule(solid.radius, 2 * solid.half_length)
    # plane: the occupied half-space lies behind the point along -z of the placement
    return coal.Halfspace(np.array([0.0, 0.0, 1.0]), 0.0)


@dataclass
class CollisionModel:
    """coal geometry of robot capsules and scene solids, and the robot-scene pairs to check."""

    geom_model: pin.GeometryModel
    robot_geoms: list[str]
    scene_geoms: list[str]
    solids: dict[str, Solid] = field(default_factory=dict)  # scene solid of each scene geometry name

    def geom_id(self, name: str) -> int:
        gid = self.geom_model.getGeometryId(name)
        if gid >= self.geom_model.ngeoms:
            raise KeyError(f"no collision geometry '{name}'; have {[g.name for g in self.geom_model.geometryObjects]}")
        return gid

    def pair_index(self, robot_geom: str, scene_geom: str) -> int:
        cp = pin.CollisionPair(self.geom_id(robot_geom), self.geom_id(scene_geom))
        idx = self.geom_model.findCollisionPair(cp)
        if idx >= len(self.geom_model.collisionPairs):
            raise KeyError(f"pair ({robot_geom}, {scene_geom}) is not checked")
        return idx


TIP_GEOM = "tool_tip"


def _excluded(robot_geom: str, solid: Solid, tip_plates: bool) -> bool:
    # the tip is meant to touch the plates of the holes (unless asked for: then the user of the model
    # exempts the tip against its own hole's plate); the sensor/shaft may come close too
    return robot_geom == TIP_GEOM and solid.role == "plate" and not tip_plates


def build_collision_model(robot: RobotModel, scene: Scene, tip_plates: bool = False) -> CollisionModel:
    """coal model of the robot capsules and the scene solids with every robot-scene pair, except the tip
    sphere against the hole plates; ``tip_plates=True`` keeps those too (the whole-body MPC exempts only
    the pairs of the tip and the plate of the hole it works on, see :mod:`deburr.models.proximity`)."""
    model = robot.model
    gm = pin.GeometryModel()
    robot_geoms, scene_geoms = [], []
    for cap in robot.capsules:
        fid = model.getFrameId(cap.frame)
        frame = model.frames[fid]
        shape = coal.Sphere(cap.radius) if cap.half_length < 1e-9 else coal.Capsule(cap.radius, 2 * cap.half_length)
        geom = pin.GeometryObject(cap.name, frame.parentJoint, fid, frame.placement * cap.placement(), shape)
        gm.addGeometryObject(geom)
        robot_geoms.append(cap.name)
    solids = scene_solids(scene)
    for s in solids:
        gm.addGeometryObject(pin.GeometryObject(s.name, 0, 0, s.placement, coal_shape(s)))
        scene_geoms.append(s.name)
    for rg in robot_geoms:
        for s in solids:
            if not _excluded(rg, s, tip_plates):
                gm.addCollisionPair(pin.CollisionPair(gm.getGeometryId(rg), gm.getGeometryId(s.name)))
    return CollisionModel(gm, robot_geoms, scene_geoms, {s.name: s for s in solids})


def robot_side(gm: pin.GeometryModel, pair_index: int) -> tuple[int, bool]:
    """(robot geometry id, robot_first) of robot-scene pair ``pair_index``: the robot body is the one
    attached to a joint (scene solids hang from the universe, joint 0)."""
    cp = gm.collisionPairs[pair_index]
    if gm.geometryObjects[cp.first].parentJoint != 0:
        return int(cp.first), True
    return int(cp.second), False


def robot_witness(res, robot_first: bool) -> tuple[np.ndarray, np.ndarray]:
    """Witness point p on the robot body [m] and the unit normal n from the robot body towards the
    scene body, from coal's DistanceResult of the pair (coal's normal points from the pair's first
    object to its second)."""
    n12 = np.asarray(res.normal, dtype=float).copy()
    if robot_first:
        return np.asarray(res.getNearestPoint1(), dtype=float).copy(), n12
    return np.asarray(res.getNearestPoint2(), dtype=float).copy(), -n12


def distance_gradient(model: pin.Model, data: pin.Data, joint: int, p_robot: np.ndarray,
                      n_out: np.ndarray) -> np.ndarray:
    """d/dq of the signed distance of a robot-scene pair (nq,): ``-n^T J(p)``, J(p) the world linear
    Jacobian of the robot witness point p attached to ``joint`` (the joint Jacobians of ``data`` must
    be computed at q). The paper's linearisation; the one used by the MPC and the planner."""
    jj = pin.getJointJacobian(model, data, joint, pin.ReferenceFrame.WORLD)
    jp = jj[:3] - pin.skew(np.asarray(p_robot, dtype=float)) @ jj[3:]
    return -np.asarray(n_out, dtype=float) @ jp


def min_distance(robot: RobotModel, cm: CollisionModel, q: np.ndarray, data=None, gdata=None):
    """Smallest signed distance [m] over the checked pairs, and the pair's names."""
    data = data or robot.model.createData()
    gdata = gdata or pin.GeometryData(cm.geom_model)
    pin.updateGeometryPlacements(robot.model, data, cm.geom_model, gdata, q)
    pin.computeDistances(cm.geom_model, gdata)
    d = np.array([r.min_distance for r in gdata.distanceResults])
    k = int(np.argmin(d))
    p = cm.geom_model.collisionPairs[k]
    names = (cm.geom_model.geometryObjects[p.first].name, cm.geom_model.geometryObjects[p.second].name)
    return float(d[k]), names
