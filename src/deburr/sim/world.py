"""The simulated world: MuJoCo stepping at 1 kHz, joint encoders and a noisy force-torque sensor,
scheduled disturbances, limit counters and contact classification for the metrics.

Sign convention (the one of :mod:`deburr.models.scene`): ``lambda`` is the force exerted BY THE
ENVIRONMENT ON THE ROBOT at the tool tip, expressed in the WORLD frame; pressing into a hole of
outward axis ``n`` gives ``n @ lambda > 0``.

The force-torque reading: MuJoCo's ``force``/``torque`` sensors at ``ft_site`` report the wrench
that the mount side of the sensor exerts on everything below the measurement frame (the tool half
of the sensor, the shaft and the tip), expressed in the ``ft_sensor`` frame, about the site. That
wrench carries the tool's weight and inertial load besides the contact. :meth:`World.measure`
returns it raw (with noise) as ``wrench_sensor`` and converts it to ``lambda_raw``::

    lambda = m (a_c - g) - R_sensor_to_world @ f_sensor

with ``m`` = ToolSpec.mass_below_sensor, ``a_c`` the acceleration of its centre of mass
(ToolSpec.com_below_sensor) and ``g`` = (0, 0, -9.81) m/s^2 (Newton's law for the tool below the
sensor: m a_c = m g + f_mount + lambda).

Timing: the sensor values and the contact list are those of the forward pass at the start of the
last physics step (one step, 1 ms, of latency); ``q`` and ``v`` are those after the step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from deburr.models.errors import ConfigError
from deburr.models.mujoco_world import WorldParams, build_mujoco
from deburr.models.robot import Q_HOME, TORQUE_LIMIT, TORQUE_RATE_LIMIT, VELOCITY_LIMIT, RobotModel
from deburr.models.scene import Hole, Scene

TIP_GEOM = "tool_tip_collision"
GRAVITY = np.array([0.0, 0.0, -9.81])  # [m/s^2]


@dataclass(frozen=True)
class SensorNoise:
    """Zero-mean Gaussian measurement noise (standard deviations) and constant biases.

    Defaults: joint encoders of a Panda (about 1e-5 rad resolution, velocity from differentiation)
    and an ATI Mini45 F/T sensor (resolution 1/16 N in x, y and 1/8 N in z, 1/752 Nm in torque)."""

    q_std: float = 1.0e-5  # [rad]
    v_std: float = 5.0e-4  # [rad/s]
    force_std: tuple[float, float, float] = (0.06, 0.06, 0.12)  # [N] per sensor axis
    torque_std: tuple[float, float, float] = (0.0015, 0.0015, 0.0015)  # [N m] per sensor axis
    force_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [N] sensor frame
    torque_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [N m] sensor frame

    def __post_init__(self) -> None:
        for name in ("force_std", "torque_std", "force_bias", "torque_bias"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ConfigError(f"SensorNoise.{name} needs 3 finite numbers, got {getattr(self, name)!r}")
        for name in ("q_std", "v_std", "force_std", "torque_std"):
            if np.any(np.asarray(getattr(self, name), dtype=float) < 0) or not np.all(
                np.isfinite(getattr(self, name))
            ):
                raise ConfigError(f"SensorNoise.{name} must be finite and >= 0, got {getattr(self, name)!r}")

    @classmethod
    def none(cls) -> "SensorNoise":
        """Noise-free sensors (for tests and reference runs)."""
        return cls(0.0, 0.0, (0.0,) * 3, (0.0,) * 3)


@dataclass(frozen=True)
class Disturbance:
    """A constant wrench on a robot body during [t_start, t_end).

    ``wrench`` = (force [N], torque [N m]) in the WORLD frame, applied at the body's centre of mass
    (MuJoCo's ``xfrc_applied``)."""

    body: str
    wrench: np.ndarray
    t_start: float  # [s]
    t_end: float  # [s]

    def __post_init__(self) -> None:
        w = np.asarray(self.wrench, dtype=float)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise ConfigError(f"Disturbance on '{self.body}': wrench needs 6 finite numbers, got {self.wrench!r}")
        object.__setattr__(self, "wrench", w)
        if not (np.isfinite(self.t_start) and np.isfinite(self.t_end) and self.t_end > self.t_start):
            raise ConfigError(
                f"Disturbance on '{self.body}': needs finite t_start < t_end, got [{self.t_start}, {self.t_end})"
            )


@dataclass(frozen=True)
class SensorDropout:
    """The F/T sensor delivers no reading during [t_start, t_end): :meth:`World.measure` returns NaN for the
    whole wrench (and so for ``lambda_raw``), as a driver does for a lost packet. The joint encoders go on."""

    t_start: float  # [s]
    t_end: float  # [s]

    def __post_init__(self) -> None:
        if not (np.isfinite(self.t_start) and np.isfinite(self.t_end) and self.t_end > self.t_start >= 0):
            raise ConfigError(f"SensorDropout: needs finite 0 <= t_start < t_end, got [{self.t_start}, {self.t_end})")


@dataclass(frozen=True)
class Measurement:
    t: float  # [s] time of q, v
    q: np.ndarray  # (7,) [rad]
    v: np.ndarray  # (7,) [rad/s]
    lambda_raw: np.ndarray  # (3,) [N] env-on-robot force at the tip, world frame, tool load compensated
    wrench_sensor: np.ndarray  # (6,) [N, N m] raw F/T (force, torque) in the ft_sensor frame


@dataclass(frozen=True)
class Contact:
    """One robot-scene contact. ``force`` [N] is exerted by the scene on the robot, world frame."""

    robot_geom: str
    scene_geom: str
    pos: np.ndarray  # (3,) [m] world
    dist: float  # [m] penetration is negative
    force: np.ndarray  # (3,) [N] world


@dataclass(frozen=True)
class HoleContact:
    """How the tip sits in one hole (see :meth:`World.hole_contact`)."""

    hole: str
    lateral: float  # [m] distance of the tip centre from the hole axis
    height: float  # [m] tip centre above the seated position, along the axis
    cone_contacts: int  # number of tip contacts with this hole's cone capsules
    foreign_contacts: int  # tip contacts with scene geoms outside this hole (cone or plate)
    in_hole: bool
    slipped: bool


@dataclass
class LimitCounters:
    """Counts of commands a real Panda would reject (per joint, over all steps since reset)."""

    torque_clipped: np.ndarray = field(default_factory=lambda: np.zeros(7, dtype=int))
    torque_rate: np.ndarray = field(default_factory=lambda: np.zeros(7, dtype=int))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(7, dtype=int))
    steps: int = 0
    max_torque_rate: float = 0.0  # [N m/s]

    def as_dict(self) -> dict:
        return {
            "steps": self.steps,
            "torque_clipped": self.torque_clipped.tolist(),
            "torque_rate": self.torque_rate.tolist(),
            "velocity": self.velocity.tolist(),
            "max_torque_rate": self.max_torque_rate,
        }


class World:
    """The simulated Panda + tool + scene, stepped at ``params.timestep`` (1 ms)."""

    def __init__(
        self,
        robot: RobotModel,
        scene: Scene | None,
        params: WorldParams | None = None,
        noise: SensorNoise | None = None,
        seed: int = 0,
        disturbances: list[Disturbance] | tuple[Disturbance, ...] = (),
        lateral_tolerance: float = 0.0015,
        dropouts: list[SensorDropout] | tuple[SensorDropout, ...] = (),
    ):
        self.robot = robot
        self.scene = scene
        self.params = params or WorldParams()
        self.noise = noise if noise is not None else SensorNoise()
        self.model = build_mujoco(robot, scene, self.params)
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)  # [s]
        self.lateral_tolerance = float(lateral_tolerance)  # [m] slip if the tip centre leaves the axis by more
        self._seed = seed
        self.rng = np.random.default_rng(seed)
        m = self.model
        self._site = m.site("ft_site").id
        self._tip_site = m.site("tip_site").id
        self._force_adr = int(m.sensor_adr[m.sensor("ft_force").id])
        self._torque_adr = int(m.sensor_adr[m.sensor("ft_torque").id])
        self._tool_mass = robot.tool.mass_below_sensor  # [kg]
        self._tool_com = robot.tool.com_below_sensor()  # [m] in ft_sensor frame
        self._tip_geom = m.geom(TIP_GEOM).id
        robot_body_min = m.body("panda_link0").id
        self._is_robot_geom = np.array([m.geom_bodyid[g] >= robot_body_min for g in range(m.ngeom)])
        self._geom_names = [m.geom(g).name for g in range(m.ngeom)]
        self._robot_geoms = [g for g in range(m.ngeom) if self._is_robot_geom[g]]
        self._scene_geoms = [g for g in range(m.ngeom) if not self._is_robot_geom[g]]
        self._hole_geoms: dict[str, set[int]] = {}
        self._hole_cone: dict[str, set[int]] = {}
        for hole in scene.holes if scene is not None else ():
            cone = {g for g in self._scene_geoms if self._geom_names[g].startswith(f"{hole.name}_cone")}
            plate = {g for g in self._scene_geoms if self._geom_names[g].startswith(f"{hole.name}_plate")}
            self._hole_cone[hole.name] = cone
            self._hole_geoms[hole.name] = cone | plate
        self._all_hole_geoms = set().union(*self._hole_geoms.values()) if self._hole_geoms else set()
        # clearance: every non-tip robot geom against every scene geom except the cone capsules
        # (they lie inside the plate opening; the shaft reaching them reads as a plate distance)
        # (the base link is welded to the world: it never moves, may sit below a base plane, and
        # MuJoCo does not collide it with the static scene either)
        base_body = m.body("panda_link0").id
        self._clear_robot = [g for g in self._robot_geoms if g != self._tip_geom and m.geom_bodyid[g] != base_body]
        self._clear_scene = [g for g in self._scene_geoms if not any(g in c for c in self._hole_cone.values())]
        self._disturbances: list[tuple[int, Disturbance]] = []
        for dist in disturbances:
            self.add_disturbance(dist)
        self.dropouts = tuple(dropouts)
        self.dropped_readings = 0  # F/T readings lost to a dropout since reset
        self.limits = LimitCounters()
        self._tau_prev: np.ndarray | None = None
        self.tau_applied = np.zeros(7)
        start = scene.start_q if scene is not None and scene.start_q is not None else Q_HOME
        self.reset(start)

    # ------------------------------------------------------------------ stepping

    @property
    def t(self) -> float:
        return float(self.data.time)

    def add_disturbance(self, dist: Disturbance) -> None:
        bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, dist.body)
        if bid < 0:
            names = [self.model.body(b).name for b in range(1, self.model.nbody)]
            raise ConfigError(f"Disturbance: no body '{dist.body}' in the world; bodies: {names}")
        self._disturbances.append((bid, dist))

    def reset(self, q: np.ndarray, v: np.ndarray | None = None, seed: int | None = None) -> Measurement:
        """Put the robot at (q, v) at time 0, clear the counters; returns the first measurement."""
        q = np.asarray(q, dtype=float)
        v = np.zeros(7) if v is None else np.asarray(v, dtype=float)
        if q.shape != (7,) or v.shape != (7,) or not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise ConfigError(f"World.reset needs finite q (7,) and v (7,), got shapes {q.shape}, {v.shape}")
        if seed is not None:
            self._seed = seed
        self.rng = np.random.default_rng(self._seed)
        d = self.data
        mujoco.mj_resetData(self.model, d)
        d.qpos[:] = q
        d.qvel[:] = v
        mujoco.mj_forward(self.model, d)
        self.limits = LimitCounters()
        self._tau_prev = None
        self.tau_applied = np.zeros(7)
        self.dropped_readings = 0
        return self.measure()

    def step(self, tau: np.ndarray) -> None:
        """Apply joint torques ``tau`` [N m] for one physics step (clipped to the torque limits)."""
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (7,):
            raise ConfigError(f"World.step needs 7 joint torques, got shape {tau.shape}")
        if not np.all(np.isfinite(tau)):
            raise ConfigError(f"World.step got a non-finite torque command {tau}")
        lim = self.limits
        clipped = np.clip(tau, -TORQUE_LIMIT, TORQUE_LIMIT)
        lim.torque_clipped += (clipped != tau).astype(int)
        if self._tau_prev is not None:
            rate = np.abs(clipped - self._tau_prev) / self.dt  # [N m/s]
            lim.torque_rate += (rate > TORQUE_RATE_LIMIT * (1 + 1e-9)).astype(int)
            lim.max_torque_rate = max(lim.max_torque_rate, float(rate.max()))
        self._tau_prev = clipped.copy()
        self.tau_applied = clipped
        d = self.data
        d.ctrl[:] = clipped
        d.xfrc_applied[:] = 0.0
        for bid, dist in self._disturbances:
            if dist.t_start <= d.time < dist.t_end:
                d.xfrc_applied[bid] += dist.wrench
        mujoco.mj_step(self.model, d)
        lim.steps += 1
        lim.velocity += (np.abs(d.qvel) > VELOCITY_LIMIT).astype(int)
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            raise RuntimeError(f"the simulation diverged at t = {d.time:.3f} s (non-finite state)")

    # ------------------------------------------------------------------ sensors

    def sensor_to_world(self) -> np.ndarray:
        """ft_sensor -> world rotation (3, 3) of the last forward pass."""
        return self.data.site_xmat[self._site].reshape(3, 3).copy()

    def true_wrench_sensor(self) -> np.ndarray:
        """Noise-free F/T reading (6,) [N, N m] in the ft_sensor frame."""
        s = self.data.sensordata
        return np.concatenate([s[self._force_adr:self._force_adr + 3], s[self._torque_adr:self._torque_adr + 3]])

    def tool_load(self) -> np.ndarray:
        """m (a_c - g) [N], world frame: the force the tool below the sensor needs for its motion."""
        acc = np.zeros(6)
        mujoco.mj_objectAcceleration(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self._site, acc, 0)
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self._site, vel, 0)
        # MuJoCo's accelerations carry -gravity as the base acceleration (accelerometer
        # semantics): the linear part is already a_site - g
        alpha, a_o_minus_g, w = acc[:3], acc[3:], vel[:3]
        r = self.sensor_to_world() @ self._tool_com  # [m] site -> tool com, world
        a_c_minus_g = a_o_minus_g + np.cross(alpha, r) + np.cross(w, np.cross(w, r))
        return self._tool_mass * a_c_minus_g

    def lambda_from_wrench(self, wrench_sensor: np.ndarray) -> np.ndarray:
        """Tip force on the robot (3,) [N], world frame, from a sensor-frame F/T reading."""
        return self.tool_load() - self.sensor_to_world() @ np.asarray(wrench_sensor)[:3]

    def measure(self) -> Measurement:
        d, n = self.data, self.noise
        q = d.qpos.copy() + n.q_std * self.rng.standard_normal(7)
        v = d.qvel.copy() + n.v_std * self.rng.standard_normal(7)
        w = self.true_wrench_sensor()
        w[:3] += np.asarray(n.force_bias) + np.asarray(n.force_std) * self.rng.standard_normal(3)
        w[3:] += np.asarray(n.torque_bias) + np.asarray(n.torque_std) * self.rng.standard_normal(3)
        if any(dr.t_start <= d.time < dr.t_end for dr in self.dropouts):
            w[:] = np.nan  # drawn first, so that a dropout leaves the noise sequence of the run unchanged
            self.dropped_readings += 1
        return Measurement(float(d.time), q, v, self.lambda_from_wrench(w), w)

    # ------------------------------------------------------------------ contacts

    def contacts(self) -> list[Contact]:
        """Robot-scene contacts of the last forward pass (force by the scene on the robot, world)."""
        m, d = self.model, self.data
        out = []
        f6 = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            r1, r2 = self._is_robot_geom[g1], self._is_robot_geom[g2]
            if r1 == r2:
                continue
            mujoco.mj_contactForce(m, d, i, f6)
            frame = c.frame.reshape(3, 3)  # rows: normal (from geom1 to geom2), two tangents
            f_on_geom2 = frame.T @ f6[:3]
            robot_g, scene_g, f = (g2, g1, f_on_geom2) if r2 else (g1, g2, -f_on_geom2)
            out.append(Contact(self._geom_names[robot_g], self._geom_names[scene_g], c.pos.copy(), float(c.dist), f))
        return out

    def true_tip_force(self) -> np.ndarray:
        """Sum of the contact forces on the tip sphere (3,) [N], world frame, env on robot."""
        f = np.zeros(3)
        for c in self.contacts():
            if c.robot_geom == TIP_GEOM:
                f += c.force
        return f

    def tip_center(self) -> np.ndarray:
        return self.data.site_xpos[self._tip_site].copy()

    def hole_contact(self, hole: Hole | str, seated: bool = True) -> HoleContact:
        """Classify the tip against one hole (by name: this world's own placement of it is used).

        ``in_hole``: the tip touches this hole's cone, touches no scene geom outside this hole, and
        its centre is within ``lateral_tolerance`` of the hole axis. ``slipped`` (only meaningful
        while the tip is supposed to be seated, ``seated=True``): the centre left the axis by more
        than ``lateral_tolerance`` or the tip lost contact with the cone."""
        if isinstance(hole, str):
            if self.scene is None:
                raise ConfigError(f"no scene, so no hole '{hole}'")
            hole = self.scene.hole(hole)
        elif self.scene is not None and hole.name in self._hole_cone:
            # the hole as placed in this world: the caller (the controller's task) may hold the nominal one
            # of a workpiece the world has placed with a pose error
            hole = self.scene.hole(hole.name)
        if hole.name not in self._hole_cone:
            raise ConfigError(f"hole '{hole.name}' is not part of this world's scene")
        p = self.tip_center()
        rel = p - hole.center
        along = float(hole.axis @ rel)
        lateral = float(np.linalg.norm(rel - along * hole.axis))
        height = along - hole.seat_depth(self.robot.tool.tip_radius)
        cone, foreign = 0, 0
        d = self.data
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if self._tip_geom not in (g1, g2):
                continue
            other = g2 if g1 == self._tip_geom else g1
            if self._is_robot_geom[other]:
                continue
            if other in self._hole_cone[hole.name]:
                cone += 1
            elif other not in self._hole_geoms[hole.name]:
                foreign += 1
        near_axis = lateral <= self.lateral_tolerance
        in_hole = cone > 0 and foreign == 0 and near_axis
        slipped = bool(seated and (not near_axis or cone == 0))
        return HoleContact(hole.name, lateral, height, cone, foreign, in_hole, slipped)

    def self_collisions(self) -> list[tuple[str, str]]:
        """Robot-robot contacts of the last forward pass (geom names): two links that are not adjacent
        (MuJoCo never collides a body with its parent or with a body welded to it)."""
        d, out = self.data, []
        for i in range(d.ncon):
            g1, g2 = int(d.contact[i].geom1), int(d.contact[i].geom2)
            if self._is_robot_geom[g1] and self._is_robot_geom[g2]:
                out.append((self._geom_names[g1], self._geom_names[g2]))
        return out

    def other_collisions(self, hole: Hole | str | None = None) -> list[Contact]:
        """Contacts that count as collisions: every robot-scene contact except the tip touching the hole
        it works on (``hole``: its cone or plate; None: any hole), and every self-collision (reported as
        a Contact whose ``scene_geom`` is the other robot geom, force zero)."""
        if hole is None:
            allowed = self._all_hole_geoms
        else:
            name = hole if isinstance(hole, str) else hole.name
            if name not in self._hole_geoms:
                raise ConfigError(f"hole '{name}' is not part of this world's scene")
            allowed = self._hole_geoms[name]
        out = [c for c in self.contacts()
               if not (c.robot_geom == TIP_GEOM and self.model.geom(c.scene_geom).id in allowed)]
        d = self.data
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if self._is_robot_geom[g1] and self._is_robot_geom[g2]:
                out.append(Contact(self._geom_names[g1], self._geom_names[g2], c.pos.copy(), float(c.dist),
                                   np.zeros(3)))
        return out

    def other_collision(self, hole: Hole | str | None = None) -> bool:
        return len(self.other_collisions(hole)) > 0

    def min_clearance(self, cutoff: float = 0.10) -> tuple[float, str, str]:
        """Smallest signed distance [m] between a robot geom other than the tip and a scene geom
        (hole cones excluded, their plates included), capped at ``cutoff`` [m]; and the pair.

        Pairs whose bounding spheres are farther apart than ``cutoff`` are skipped (cheap enough
        for every 10 ms)."""
        m, d = self.model, self.data
        best, pair = float(cutoff), ("", "")
        for gr in self._clear_robot:
            pr, rr = d.geom_xpos[gr], m.geom_rbound[gr]
            for gs in self._clear_scene:
                if m.geom_type[gs] != mujoco.mjtGeom.mjGEOM_PLANE:
                    if np.linalg.norm(pr - d.geom_xpos[gs]) - rr - m.geom_rbound[gs] > best:
                        continue
                dist = mujoco.mj_geomDistance(m, d, gr, gs, best, None)
                if dist < best:
                    best, pair = float(dist), (self._geom_names[gr], self._geom_names[gs])
        return best, pair[0], pair[1]
