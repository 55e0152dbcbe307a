"""Configuration validity for the planner: joint limits + coal collision checks with a margin.

Built on :func:`deburr.models.geometry.build_collision_model` (the one collision description of
the project); this module only adds a security margin, a fast boolean check, segment checks at a
fixed joint-space resolution, and signed distances with nearest points for the OCP constraint.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from deburr.models.geometry import CollisionModel, build_collision_model
from deburr.models.robot import RobotModel
from deburr.models.scene import Scene


class CollisionChecker:
    """Joint limits and robot-scene collisions of one (robot, scene) pair.

    ``margin`` [m]: a configuration is valid when every checked pair is at least ``margin`` apart.
    Not thread-safe (owns its Pinocchio/coal data); make one per process.
    """

    def __init__(self, robot: RobotModel, scene: Scene, margin: float = 0.01, cm: CollisionModel | None = None):
        if margin < 0:
            raise ValueError(f"margin must be >= 0 m, got {margin}")
        self.robot = robot
        self.scene = scene
        self.cm = cm or build_collision_model(robot, scene)
        self.gm = self.cm.geom_model
        self.data = robot.model.createData()
        self.gdata = pin.GeometryData(self.gm)
        self.margin = float(margin)
        for req in self.gdata.collisionRequests:
            req.security_margin = self.margin
        self.q_lower = robot.q_lower
        self.q_upper = robot.q_upper
        self.n_checks = 0

    def in_limits(self, q: np.ndarray, tol: float = 0.0) -> bool:
        return bool(np.all(q >= self.q_lower - tol) and np.all(q <= self.q_upper + tol))

    def collides(self, q: np.ndarray) -> bool:
        """True when some robot-scene pair is closer than the margin."""
        self.n_checks += 1
        return bool(pin.computeCollisions(self.robot.model, self.data, self.gm, self.gdata, q, True))

    def is_valid(self, q: np.ndarray) -> bool:
        return self.in_limits(q) and not self.collides(q)

    def distances(self, q: np.ndarray) -> np.ndarray:
        """Signed distance [m] of every checked pair (order of ``geom_model.collisionPairs``)."""
        pin.updateGeometryPlacements(self.robot.model, self.data, self.gm, self.gdata, q)
        pin.computeDistances(self.gm, self.gdata)
        return np.array([r.min_distance for r in self.gdata.distanceResults])

    def min_distance(self, q: np.ndarray) -> tuple[float, tuple[str, str]]:
        d = self.distances(q)
        k = int(np.argmin(d))
        return float(d[k]), self.pair_names(k)

    def pair_names(self, k: int) -> tuple[str, str]:
        p = self.gm.collisionPairs[k]
        return self.gm.geometryObjects[p.first].name, self.gm.geometryObjects[p.second].name

    def segment_valid(self, qa: np.ndarray, qb: np.ndarray, resolution: float = 0.01) -> bool:
        """Every configuration on the straight joint-space segment, sampled every ``resolution`` [rad]
        (largest joint step), is valid."""
        n = max(1, int(np.ceil(np.max(np.abs(qb - qa)) / resolution)))
        for s in np.linspace(0.0, 1.0, n + 1)[1:]:
            if not self.is_valid(qa + s * (qb - qa)):
                return False
        return True

    def path_valid(self, qs: np.ndarray, resolution: float = 0.01) -> bool:
        qs = np.asarray(qs)
        if not self.is_valid(qs[0]):
            return False
        return all(self.segment_valid(qs[i], qs[i + 1], resolution) for i in range(len(qs) - 1))

    def path_min_distance(self, qs: np.ndarray, resolution: float = 0.01) -> tuple[float, int, tuple[str, str]]:
        """Smallest signed distance [m] along a piecewise-linear joint path (sampled every
        ``resolution`` [rad]), the waypoint segment where it occurs and the pair."""
        qs = np.asarray(qs)
        best, where, names = np.inf, 0, ("", "")
        for i in range(max(1, len(qs) - 1)):
            qa, qb = qs[i], qs[min(i + 1, len(qs) - 1)]
            n = max(1, int(np.ceil(np.max(np.abs(qb - qa)) / resolution)))
            for s in np.linspace(0.0, 1.0, n + 1):
                d = self.distances(qa + s * (qb - qa))
                k = int(np.argmin(d))
                if d[k] < best:
                    best, where, names = float(d[k]), i, self.pair_names(k)
        return best, where, names
