"""Which robot-scene pairs are near: every pair of the coal collision model ranked by signed distance.

The whole-body collision constraint of the MPC holds a fixed number of slots; each control step,
:class:`PairRanker` picks the pairs that go into them from the measured configuration:

1. a cheap lower bound on every pair's distance (vectorised): the robot capsule's bounding sphere
   against the scene solid's bounding sphere, or exactly its signed distance along a plane's normal;
2. coal's exact signed distance only for the pairs whose bound is below the activation distance;
3. the nearest ``n`` of those within the activation distance, one per (robot body, scene part) (a plate's
   four boxes are one part), the tip sphere against the plate of the hole it works on exempt (the tip is
   meant to seat in that plate's countersink). Ranked over several configurations (the measured one and
   states the last plan predicts), a pair counts with its smallest distance.

:func:`assign_slots` then places the chosen pairs into the slots, leaving a pair that stays chosen in
the slot it had (so the QP's warm start keeps its multiplier).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from deburr.models.errors import ConfigError
from deburr.models.geometry import TIP_GEOM, CollisionModel, robot_side
from deburr.models.robot import RobotModel


@dataclass(frozen=True)
class NearPair:
    pair_index: int  # in the coal model's collisionPairs
    distance: float  # [m] signed distance at the ranked configuration
    robot_geom: str
    scene_geom: str


class PairRanker:
    """Every robot-scene pair of ``cm``, ranked by distance at a configuration."""

    def __init__(self, robot: RobotModel, cm: CollisionModel, activation: float = 0.08,
                 skip_robot: tuple[str, ...] = ("link1",)):
        if not (np.isfinite(activation) and activation > 0):
            raise ConfigError(f"collision activation distance must be > 0 [m], got {activation!r}")
        self.activation = float(activation)  # [m]
        self.model = robot.model
        self.data = robot.model.createData()
        self.cm = cm
        gm = cm.geom_model
        self.gm = gm
        self.gdata = pin.GeometryData(gm)
        robot_ids = sorted({robot_side(gm, k)[0] for k in range(len(gm.collisionPairs))})
        self._robot_ids = [int(g) for g in robot_ids]
        self._robot_objs = [(g, gm.geometryObjects[g].parentJoint, gm.geometryObjects[g].placement) for g in robot_ids]
        local = {g: i for i, g in enumerate(robot_ids)}
        self._robot_radius = np.array([self._bound_radius(gm.geometryObjects[g].geometry) for g in robot_ids])
        n = len(gm.collisionPairs)
        self._pr = np.empty(n, dtype=int)  # local robot index of each pair
        self._is_plane = np.zeros(n, dtype=bool)
        self._c = np.zeros((n, 3))  # scene: bounding-sphere centre, or plane point
        self._nrm = np.zeros((n, 3))  # plane normal (occupied side behind it)
        self._sr = np.zeros(n)  # scene bounding radius
        self._scene_gid = np.zeros(n, dtype=int)  # geometry index of each pair's scene side
        self.robot_names, self.scene_names, self.hole_of = [], [], []
        for k in range(n):
            ga, first = robot_side(gm, k)
            cp = gm.collisionPairs[k]
            gb = int(cp.second if first else cp.first)
            go = gm.geometryObjects[gb]
            self._pr[k] = local[ga]
            self._scene_gid[k] = gb
            if type(go.geometry).__name__ == "Halfspace":
                self._is_plane[k] = True
            else:
                self._sr[k] = self._bound_radius(go.geometry)
            self.robot_names.append(gm.geometryObjects[ga].name)
            self.scene_names.append(go.name)
            solid = cm.solids.get(go.name)
            self.hole_of.append(solid.hole if solid is not None and solid.role == "plate" else "")
        self._tip = np.array([r == TIP_GEOM for r in self.robot_names])
        # bodies never constrained: link 1 only turns about the vertical axis at the base
        self._skip = np.array([r in skip_robot for r in self.robot_names])
        # one group per (robot body, scene part): the four boxes of a plate are one part (its nearest box
        # stands for it), so that one plate cannot fill the slots while another solid comes close
        part = [f"plate:{h}" if h else s for h, s in zip(self.hole_of, self.scene_names)]
        self.group = [(r, g) for r, g in zip(self.robot_names, part)]
        self._hole_of = np.array(self.hole_of)
        self._pass = None  # the native distance pass (attach_native), else the Python loop of rank
        self._pass_cls = None
        self.n_pairs = n
        self.refresh_scene()
        self.last_exact = 0  # pairs whose exact distance the last rank computed
        # exact distance [m] at the first ranked configuration (the measured one) of the pairs whose bound there was
        # below the activation distance (any other pair is at least that far)
        self.first_distances: dict[int, float] = {}

    @staticmethod
    def _bound_radius(shape) -> float:
        name = type(shape).__name__
        if name == "Capsule":
            return float(shape.radius + shape.halfLength)
        if name == "Sphere":
            return float(shape.radius)
        if name == "Box":
            return float(np.linalg.norm(shape.halfSide))
        if name == "Cylinder":
            return float(np.hypot(shape.radius, shape.halfLength))
        raise ConfigError(f"no bounding sphere for a {name} collision shape")

    def refresh_scene(self) -> None:
        """Read the scene solids' placements from the model again (bounding-sphere centres, plane points and
        normals; the native pass rebuilt from them): after the solids moved (ForceFeedbackMPC.move_scene)."""
        gm = self.gm
        for k in range(self.n_pairs):
            go = gm.geometryObjects[int(self._scene_gid[k])]
            self._c[k] = go.placement.translation
            if self._is_plane[k]:
                self._nrm[k] = go.placement.rotation @ np.asarray(go.geometry.n, dtype=float)
        for gid, go in enumerate(gm.geometryObjects):  # the scene solids, fixed between moves
            if go.parentJoint == 0:
                self.gdata.oMg[gid] = go.placement
        if self._pass_cls is not None:
            self.attach_native(self._pass_cls)

    def attach_native(self, pass_cls) -> None:
        """Run the distance pass of :meth:`rank` (bounds, then coal for the near pairs) in one native call:
        ``pass_cls`` is the compiled ``PairDistancePass``. The Python loop stays the reference (the tests hold the
        two equal); the ranking's choice (groups, nearest first) stays here."""
        self._pass_cls = pass_cls
        self._pass = pass_cls(self.model, self.gm, np.array(self._robot_ids, dtype=np.int32), self._robot_radius,
                              self._pr.astype(np.int32), self._is_plane.astype(np.int32), self._c, self._nrm, self._sr)

    def exempt_mask(self, hole: str | None) -> np.ndarray:
        """Pairs never constrained while working on ``hole``: the tip against that hole's plate (and the
        pairs of the skipped robot bodies)."""
        if not hole:
            return self._skip.copy()
        return self._skip | (self._tip & (self._hole_of == hole))

    def lower_bounds(self, q: np.ndarray) -> np.ndarray:
        """A lower bound [m] on every pair's signed distance at q (one forward kinematics pass)."""
        pin.forwardKinematics(self.model, self.data, q)
        gd = self.gdata
        centres = np.empty((len(self._robot_ids), 3))
        for i, (g, joint, placement) in enumerate(self._robot_objs):
            oMg = self.data.oMi[joint] * placement
            gd.oMg[g] = oMg
            centres[i] = oMg.translation
        rc = centres[self._pr]
        rr = self._robot_radius[self._pr]
        lb = np.linalg.norm(rc - self._c, axis=1) - rr - self._sr
        plane = self._is_plane
        lb[plane] = np.einsum("ij,ij->i", rc[plane] - self._c[plane], self._nrm[plane]) - rr[plane]
        return lb

    def rank(self, q, hole: str | None = None, n: int | None = None) -> list[NearPair]:
        """The pairs within the activation distance, nearest first (at most ``n``), the tip against
        ``hole``'s plate left out, one pair per (robot body, scene part). ``q``: one configuration, or
        several (rows; e.g. the measured one and states of the last plan): a pair near at the first is ranked by its
        distance there, any other by its smallest over the rest (the exact distances of one step: 65 instead of 195
        at a seated posture, 0.44 -> 0.2 ms)."""
        qs = np.atleast_2d(np.asarray(q, dtype=float))
        exempt = self.exempt_mask(hole)
        if self._pass is not None:
            best_a, first_a, exact = self._pass.rank(qs, exempt.astype(np.int32), self.activation)
            best = {int(k): float(best_a[k]) for k in np.flatnonzero(np.isfinite(best_a))}
            self.first_distances = {int(k): float(first_a[k]) for k in np.flatnonzero(~np.isnan(first_a))}
            self.last_exact = int(exact)
            return self._choose(best, n)
        best: dict[int, float] = {}
        exact = 0
        self.first_distances = {}
        for i, qk in enumerate(qs):
            lb = self.lower_bounds(qk)
            near_bound = (lb < self.activation) & ~exempt
            if i > 0 and best:  # a pair already near at the measured q keeps that distance (its rank barely moves)
                near_bound[list(best)] = False
            cand = np.flatnonzero(near_bound)
            for k in cand:
                d = float(pin.computeDistance(self.gm, self.gdata, int(k)).min_distance)
                if i == 0:
                    self.first_distances[int(k)] = d
                if d < self.activation and d < best.get(int(k), np.inf):
                    best[int(k)] = d
            exact += len(cand)
        self.last_exact = exact
        return self._choose(best, n)

    def _choose(self, best: dict[int, float], n: int | None) -> list[NearPair]:
        """The near pairs of ``best`` (pair -> distance), nearest first, one per (robot body, scene part)."""
        near, seen = [], set()
        for k, d in sorted(best.items(), key=lambda kv: kv[1]):
            if self.group[k] in seen:
                continue
            seen.add(self.group[k])
            near.append(NearPair(k, d, self.robot_names[k], self.scene_names[k]))
        return near if n is None else near[:n]

    def exact(self, q: np.ndarray) -> np.ndarray:
        """Every pair's exact signed distance [m] at q (for tests and checks)."""
        pin.updateGeometryPlacements(self.model, self.data, self.gm, self.gdata, np.asarray(q, dtype=float))
        return np.array([pin.computeDistance(self.gm, self.gdata, k).min_distance for k in range(self.n_pairs)])


def assign_slots(previous: list[int | None], chosen: list[int]) -> list[int | None]:
    """Slots (pair index or None) holding exactly the pairs ``chosen`` (at most as many as slots): a
    pair already in a slot stays there, the others fill the free slots in order."""
    if len(chosen) > len(previous):
        raise ConfigError(f"{len(chosen)} pairs chosen for {len(previous)} slots")
    keep = set(chosen)
    slots = [p if p in keep else None for p in previous]
    placed = {p for p in slots if p is not None}
    free = iter(i for i, p in enumerate(slots) if p is None)
    for p in chosen:
        if p not in placed:
            slots[next(free)] = p
            placed.add(p)
    return slots
