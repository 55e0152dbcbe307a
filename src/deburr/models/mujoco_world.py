"""The MuJoCo model of the simulated world: robot + tool (from the same URDF text as Pinocchio),
the scene solids of :func:`deburr.models.geometry.scene_solids`, and each hole's countersink cone
built from convex capsules so that the spherical tip can really seat in it.

The world is deliberately *not* the controller's model: its joint damping, dry friction, rotor
armature and contact compliance are set by :class:`WorldParams`, which the controller never sees.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from deburr.models.geometry import countersink_capsules, scene_solids
from deburr.models.robot import ARM_JOINTS, TORQUE_LIMIT, RobotModel
from deburr.models.scene import Scene

ROBOT_GROUP = 1  # contype bit of the robot geoms
SCENE_GROUP = 2  # contype bit of the scene geoms
# Robot geoms collide with the scene and with each other (conaffinity ROBOT | SCENE): self-collision is
# simulated. MuJoCo never collides two bodies welded together (the flange, the sensor and the tool move with
# link 7) nor a body with its parent: adjacent links stay excluded.
ROBOT_AFFINITY = ROBOT_GROUP | SCENE_GROUP


@dataclass(frozen=True)
class WorldParams:
    """Physical parameters of the simulated world that the MPC does not know."""

    timestep: float = 0.001  # [s] physics step
    # Joint friction left over after the Panda's link-side torque loop (the MPC assumes none):
    # viscous and dry (Coulomb) friction of the order of a few tenths of N m on the big joints.
    joint_damping: tuple[float, ...] = (0.2, 0.2, 0.2, 0.2, 0.1, 0.1, 0.1)  # [N m s/rad] viscous
    joint_frictionloss: tuple[float, ...] = (0.3, 0.3, 0.3, 0.3, 0.15, 0.15, 0.15)  # [N m] dry
    # Reflected rotor inertia that the torque loop does not hide (the MPC assumes none): a few
    # percent of the link inertia on joints 1-4, comparable to it on the wrist.
    armature: tuple[float, ...] = (0.04, 0.04, 0.04, 0.04, 0.01, 0.01, 0.01)  # [kg m^2]
    # MuJoCo contacts are mass-normalised: a negative solref sets the reference acceleration
    # a_ref = -b v - k r, so k is in [1/s^2] and b in [1/s]. The force/penetration stiffness this
    # gives depends on the contact's effective mass (measured in the scenario-1 seat with 30 N:
    # about 1e7 N/m; see deburr.sim.seat).
    contact_stiffness: float = 2.0e4  # [1/s^2] reference stiffness of the tip-hole contact
    contact_damping: float = 50.0  # [1/s] reference damping of the tip-hole contact
    friction: float = 0.6  # [-] Coulomb friction at the tip
    cone: str = "elliptic"

    def __post_init__(self) -> None:
        for name in ("joint_damping", "joint_frictionloss", "armature"):
            v = getattr(self, name)
            if len(v) != 7 or not all(np.isfinite(x) and x >= 0 for x in v):
                raise ValueError(f"WorldParams.{name} needs 7 finite values >= 0, got {v!r}")
        for name, lo in (("timestep", 0.0), ("contact_stiffness", 0.0), ("contact_damping", 0.0), ("friction", 0.0)):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > lo):
                raise ValueError(f"WorldParams.{name} must be a finite number > {lo}, got {v!r}")
        if self.cone not in ("elliptic", "pyramidal"):
            raise ValueError(f"WorldParams.cone must be 'elliptic' or 'pyramidal', got {self.cone!r}")


def _quat(rot: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot, dtype=float).reshape(-1))
    return q


def build_spec(robot: RobotModel, scene: Scene | None, params: WorldParams | None = None) -> mujoco.MjSpec:
    params = params or WorldParams()
    compiler = (
        '<mujoco><compiler fusestatic="false" discardvisual="true" strippath="false" '
        'balanceinertia="false" inertiafromgeom="false"/></mujoco>'
    )
    head = robot.urdf.index(">", robot.urdf.index("<robot")) + 1
    spec = mujoco.MjSpec.from_string(robot.urdf[:head] + compiler + robot.urdf[head:])
    spec.option.timestep = params.timestep
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC if params.cone == "elliptic" else mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 720

    for i, jname in enumerate(ARM_JOINTS):
        j = spec.joint(jname)
        j.damping = [params.joint_damping[i], 0.0, 0.0]  # linear viscous term only
        j.frictionloss = params.joint_frictionloss[i]
        j.armature = params.armature[i]
        act = spec.add_actuator()
        act.name = f"motor{i + 1}"
        act.target = jname
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.ctrllimited = True
        act.ctrlrange = [-TORQUE_LIMIT[i], TORQUE_LIMIT[i]]
        act.gainprm[0] = 1.0

    solref = [-params.contact_stiffness, -params.contact_damping]
    link_count: dict[str, int] = {}
    for g in spec.geoms:
        if not g.name:  # the Panda's mesh geoms come unnamed from the URDF
            body = g.parent.name
            k = link_count.get(body, 0)
            link_count[body] = k + 1
            g.name = f"{body}_collision" if k == 0 else f"{body}_collision{k}"
        g.contype, g.conaffinity = ROBOT_GROUP, ROBOT_AFFINITY
        g.rgba = [0.85, 0.85, 0.88, 1.0]
    tip = spec.geom("tool_tip_collision")
    tip.friction = [params.friction, 0.005, 0.0001]
    tip.solref = solref
    tip.condim = 6
    tip.rgba = [0.8, 0.3, 0.1, 1.0]

    sensor_body = spec.body("ft_sensor")
    site = sensor_body.add_site()
    site.name = "ft_site"
    site.size = [0.005, 0.005, 0.005]
    tip_site = spec.body("tool_tip").add_site()
    tip_site.name = "tip_site"
    tip_site.size = [0.002, 0.002, 0.002]
    for kind, stype in (("force", mujoco.mjtSensor.mjSENS_FORCE), ("torque", mujoco.mjtSensor.mjSENS_TORQUE)):
        s = spec.add_sensor()
        s.name = f"ft_{kind}"
        s.type = stype
        s.objtype = mujoco.mjtObj.mjOBJ_SITE
        s.objname = "ft_site"

    world = spec.worldbody
    light = world.add_light()
    light.pos = [0.5, -0.5, 2.0]
    light.dir = [-0.2, 0.2, -1.0]
    cam = world.add_camera()
    cam.name = "overview"
    cam.pos = [1.6, -1.1, 0.9]
    x_axis = np.array([0.57, 0.82, 0.0])
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.array([-0.3, 0.2, 0.93])
    y_axis -= x_axis * (x_axis @ y_axis)
    y_axis /= np.linalg.norm(y_axis)
    cam.quat = _quat(np.column_stack([x_axis, y_axis, np.cross(x_axis, y_axis)]))
    # a light grey gradient behind the scene instead of black (rendering only)
    sky = spec.add_texture()
    sky.name = "sky"
    sky.type = mujoco.mjtTexture.mjTEXTURE_SKYBOX
    sky.builtin = mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
    sky.rgb1 = [0.93, 0.94, 0.96]
    sky.rgb2 = [0.62, 0.66, 0.72]
    sky.width, sky.height = 64, 64
    # the URDF's visual elements were dropped when it was parsed; compiling with discardvisual
    # would also drop this unreferenced texture (same geoms, meshes and inertias either way)
    spec.compiler.discardvisual = False

    if scene is not None:
        colours = {"table": [0.55, 0.45, 0.35, 1.0], "plate": [0.6, 0.62, 0.66, 1.0], "obstacle": [0.3, 0.5, 0.8, 0.5]}
        for s in scene_solids(scene):
            g = world.add_geom()
            g.name = s.name
            g.pos = s.placement.translation
            g.quat = _quat(s.placement.rotation)
            g.contype, g.conaffinity = SCENE_GROUP, ROBOT_GROUP
            g.rgba = colours[s.role]
            if s.kind == "box":
                g.type = mujoco.mjtGeom.mjGEOM_BOX
                g.size = 0.5 * s.size
            elif s.kind == "capsule":
                g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
                g.size = [s.radius, s.half_length, 0.0]
            else:
                g.type = mujoco.mjtGeom.mjGEOM_PLANE
                g.size = [2.0, 2.0, 0.05]
        for hole in scene.holes:
            for k, (p0, p1) in enumerate(countersink_capsules(hole)):
                g = world.add_geom()
                g.name = f"{hole.name}_cone{k}"
                g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
                g.fromto = np.concatenate([p0, p1])
                g.size = [0.0008, 0.0, 0.0]
                g.contype, g.conaffinity = SCENE_GROUP, ROBOT_GROUP
                g.friction = [params.friction, 0.005, 0.0001]
                g.solref = solref
                g.rgba = [0.7, 0.7, 0.2, 1.0]
    return spec


def build_mujoco(robot: RobotModel, scene: Scene | None, params: WorldParams | None = None) -> mujoco.MjModel:
    """Compile the simulated world."""
    return build_spec(robot, scene, params).compile()
