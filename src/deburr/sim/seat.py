"""The seat experiment: the robot's spherical tip, pressed into a hole with an axial force, pushed
sideways; does it stay seated?

This is how the world's hole is checked (DESIGN "The simulated hole"): with the paper's friction
cone (mu = 0.6 at 30 N, i.e. 18 N), a push well inside the cone must hold and a push well beyond it
must slip the tip out. The experiment runs in the very world the controller runs in (:class:`World`),
with the real arm: a Cartesian force command ``tau = g + J^T F + J_rot^T K_rot e_rot - D v`` (no
translational stiffness, so the tip goes where the forces take it; the tool orientation is held by
a rotational spring, as a controller holding the tool would).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from deburr.models.errors import ConfigError
from deburr.models.mujoco_world import WorldParams
from deburr.models.robot import RobotModel
from deburr.models.scene import Scene
from deburr.sim.world import SensorNoise, World


@dataclass(frozen=True)
class SeatPush:
    lateral_force: float  # [N] push perpendicular to the hole axis
    axial_force: float  # [N] push along -axis (into the hole)
    displacement: float  # [m] lateral motion of the tip centre at the end of the push
    rise: float  # [m] motion of the centre along +axis at the end of the push
    slipped: bool  # the centre left the axis by more than the slip distance
    axial_stiffness: float  # [N/m] axial force / axial sink below the geometric seat, before the push


def seat_push(
    robot: RobotModel,
    scene: Scene,
    lateral_force: float,
    q_seat: np.ndarray,
    axial_force: float = 30.0,
    hole: str | int = 0,
    params: WorldParams | None = None,
    direction: np.ndarray | None = None,
    settle: float = 0.5,
    ramp: float = 0.5,
    hold: float = 1.0,
    slip_distance: float = 0.0015,
) -> SeatPush:
    """Press with ``axial_force`` [N] for ``settle`` [s], ramp a lateral push to ``lateral_force``
    [N] over ``ramp`` [s], hold it ``hold`` [s]; report where the tip went.

    ``q_seat``: a configuration with the tip centre at the hole's seated position, tool axis along
    ``-axis``."""
    if not (np.isfinite(lateral_force) and lateral_force >= 0 and np.isfinite(axial_force) and axial_force > 0):
        raise ConfigError(
            f"seat_push: needs lateral_force >= 0 and axial_force > 0 [N], got {lateral_force}, {axial_force}"
        )
    h = scene.hole(hole)
    world = World(robot, scene, params or WorldParams(), SensorNoise.none())
    seated = h.seated_tip_center(robot.tool.tip_radius)
    world.reset(q_seat)
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, q_seat)
    rot_ref = data.oMf[robot.tip_frame].rotation.copy()
    lat = h.rotation()[:, 0] if direction is None else np.asarray(direction, float)
    lat = lat - h.axis * (h.axis @ lat)
    lat /= np.linalg.norm(lat)
    k_rot, d_joint = 60.0, 2.0  # [N m/rad] tool orientation spring, [N m s/rad] joint damping
    dt = world.dt
    sink = 0.0
    n_settle, n_ramp, n_hold = (int(round(x / dt)) for x in (settle, ramp, hold))
    for k in range(n_settle + n_ramp + n_hold):
        q, v = world.data.qpos.copy(), world.data.qvel.copy()
        s = min(max(k - n_settle, 0) / max(n_ramp, 1), 1.0)
        force = -axial_force * h.axis + s * lateral_force * lat  # [N] robot on the environment
        pin.computeJointJacobians(model, data, q)
        pin.framesForwardKinematics(model, data, q)
        jac = pin.getFrameJacobian(model, data, robot.tip_frame, pin.LOCAL_WORLD_ALIGNED)
        e_rot = pin.log3(rot_ref @ data.oMf[robot.tip_frame].rotation.T)  # [rad] world frame
        tau = pin.computeGeneralizedGravity(model, data, q) + jac[:3].T @ force + jac[3:].T @ (k_rot * e_rot)
        world.step(tau - d_joint * v)
        if k == n_settle - 1:
            sink = float(h.axis @ (seated - world.tip_center()))
    rel = world.tip_center() - seated
    rise = float(h.axis @ rel)
    disp = float(np.linalg.norm(rel - rise * h.axis))
    stiffness = axial_force / sink if sink > 0 else float("inf")
    return SeatPush(lateral_force, axial_force, disp, rise, disp > slip_distance, stiffness)


def slip_threshold(robot: RobotModel, scene: Scene, q_seat: np.ndarray, lo: float = 0.0, hi: float = 80.0, tol: float = 1.0,
                   **kw) -> float:
    """Smallest lateral force [N] (bisection to ``tol``) that slips the tip out of the seat."""
    if seat_push(robot, scene, hi, q_seat, **kw).slipped is False:
        return float("inf")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if seat_push(robot, scene, mid, q_seat, **kw).slipped:
            hi = mid
        else:
            lo = mid
    return hi
