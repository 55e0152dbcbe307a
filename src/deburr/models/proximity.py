"""Which robot-scene pairs are near: every pair of the coal collision model ranked by signed distance.

The whole-body collision constraint of the MPC holds a fixed number of slots; each control step,
:class:`PairRanker` picks the pairs that go into them from the measured configuration:

1. a cheap lower bound on every pair's distance (vectorised): exact against a plane; against a box or a
   capsule the largest of the bounding spheres' bound and the shapes' separation along the box's axes and
   the capsules' axes;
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


# the scene side of a pair, for PairRanker.lower_bounds (and the native pass): 0 = its bounding sphere alone
BOUND_PLANE, BOUND_BOX, BOUND_CAPSULE = 1, 2, 3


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
        # each robot body as a segment along its local z (half-length, 0 for a sphere) swept by a radius; its bounding
        # sphere about the segment's centre has radius half-length + radius
        self._robot_seg = np.array([self._segment(gm.geometryObjects[g].geometry) for g in robot_ids]).reshape(-1, 2)
        self._robot_radius = self._robot_seg.sum(axis=1)
        n = len(gm.collisionPairs)
        self._pr = np.empty(n, dtype=int)  # local robot index of each pair
        self._kind = np.zeros(n, dtype=int)  # scene side: BOUND_PLANE, BOUND_BOX, BOUND_CAPSULE or 0 (sphere only)
        self._c = np.zeros((n, 3))  # scene: bounding-sphere centre, or plane point
        self._nrm = np.zeros((n, 3))  # plane normal (occupied side behind it)
        self._axes = np.zeros((n, 3, 3))  # a box's axes (columns; a capsule's axis in column 2), world
        self._half = np.zeros((n, 3))  # a box's half sides; a capsule's (0, radius, half-length)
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
            shape = type(go.geometry).__name__
            if shape == "Halfspace":
                self._kind[k] = BOUND_PLANE
            else:
                self._sr[k] = self._bound_radius(go.geometry)
                if shape == "Box":
                    self._kind[k] = BOUND_BOX
                    self._half[k] = np.asarray(go.geometry.halfSide, dtype=float)
                elif shape == "Capsule":
                    self._kind[k] = BOUND_CAPSULE
                    self._half[k] = (0.0, go.geometry.radius, go.geometry.halfLength)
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
        self._exempt_i32: dict = {}  # hole -> exempt_mask(hole) as int32, for the native pass
        self._pass_cls = None
        self.n_pairs = n
        self.refresh_scene()
        self.last_exact = 0  # pairs whose exact distance the last rank computed
        # exact distance [m] at the first ranked configuration (the measured one) of the pairs whose bound there was
        # below the activation distance (any other pair is at least that far)
        self.first_distances: dict[int, float] = {}

    @staticmethod
    def _segment(shape) -> tuple[float, float]:
        """(half-length along local z, radius) of a robot body: a capsule, or a sphere (half-length 0)."""
        name = type(shape).__name__
        if name == "Capsule":
            return float(shape.halfLength), float(shape.radius)
        if name == "Sphere":
            return 0.0, float(shape.radius)
        raise ConfigError(f"robot collision bodies must be capsules or spheres, got a {name}")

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
            self._axes[k] = go.placement.rotation
            if self._kind[k] == BOUND_PLANE:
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
                              self._robot_seg, self._pr.astype(np.int32), self._kind.astype(np.int32), self._c,
                              self._nrm, self._axes.reshape(-1, 9), self._half, self._sr)

    def exempt_mask(self, hole: str | None) -> np.ndarray:
        """Pairs never constrained while working on ``hole``: the tip against that hole's plate (and the
        pairs of the skipped robot bodies)."""
        if not hole:
            return self._skip.copy()
        return self._skip | (self._tip & (self._hole_of == hole))

    def lower_bounds(self, q: np.ndarray) -> np.ndarray:
        """A lower bound [m] on every pair's signed distance at q (one forward kinematics pass): the robot body is a
        segment c +- L u swept by a radius r. Against a half-space it is exact, (c - p).n - L |u.n| - r; against a
        box or a capsule it is the largest of the bounding spheres' bound and the gaps between the two shapes'
        projections on the box's three axes and the segment's axis (or on the two segments' axes): distances
        between convex sets are at least their separation along any direction. Only pairs whose bound is below
        the activation distance get coal's exact distance (a seated Scenario 2 posture: 30 instead of 64). The
        native pass computes the same (tests/ocp/test_collision_slots.py)."""
        pin.forwardKinematics(self.model, self.data, q)
        gd = self.gdata
        centres = np.empty((len(self._robot_ids), 3))
        axes = np.empty((len(self._robot_ids), 3))
        for i, (g, joint, placement) in enumerate(self._robot_objs):
            oMg = self.data.oMi[joint] * placement
            gd.oMg[g] = oMg
            centres[i] = oMg.translation
            axes[i] = oMg.rotation[:, 2]
        rc, u = centres[self._pr], axes[self._pr]
        L, r = self._robot_seg[self._pr, 0], self._robot_seg[self._pr, 1]
        d = rc - self._c
        lb = np.linalg.norm(d, axis=1) - self._robot_radius[self._pr] - self._sr
        plane = self._kind == BOUND_PLANE
        lb[plane] = (np.einsum("ij,ij->i", d[plane], self._nrm[plane]) - L[plane]
                     * np.abs(np.einsum("ij,ij->i", u[plane], self._nrm[plane])) - r[plane])
        box = self._kind == BOUND_BOX
        if box.any():
            A, h, db, ub, Lb = self._axes[box], self._half[box], d[box], u[box], L[box]
            ua = np.abs(np.einsum("pij,pi->pj", A, ub))  # |u . a_j|
            gaps = np.abs(np.einsum("pij,pi->pj", A, db)) - Lb[:, None] * ua - h  # on the box's axes
            on_u = np.abs(np.einsum("pi,pi->p", db, ub)) - Lb - np.einsum("pj,pj->p", h, ua)  # on the segment's
            lb[box] = np.maximum(lb[box], np.maximum(gaps.max(axis=1), on_u) - r[box])
        cap = self._kind == BOUND_CAPSULE
        if cap.any():
            us, dc, uc, Lc = self._axes[cap][:, :, 2], d[cap], u[cap], L[cap]
            Ls, rs = self._half[cap, 2], self._half[cap, 1]
            uu = np.abs(np.einsum("pi,pi->p", us, uc))
            g1 = np.abs(np.einsum("pi,pi->p", dc, us)) - Ls - Lc * uu
            g2 = np.abs(np.einsum("pi,pi->p", dc, uc)) - Lc - Ls * uu
            lb[cap] = np.maximum(lb[cap], np.maximum(g1, g2) - r[cap] - rs)
        return lb

    def rank(self, q, hole: str | None = None, n: int | None = None) -> list[NearPair]:
        """The pairs within the activation distance, nearest first (at most ``n``), the tip against
        ``hole``'s plate left out, one pair per (robot body, scene part). ``q``: one configuration, or
        several (rows; e.g. the measured one and states of the last plan): a pair near at the first is ranked by its
        distance there, any other by its smallest over the rest (at a seated posture, with lower_bounds' bound, 40
        exact distances over the measured configuration and two of the last plan's, 30 at the measured one alone;
        native pass and ranking together 0.11 ms)."""
        qs = np.atleast_2d(np.asarray(q, dtype=float))
        if self._pass is not None:
            exempt_i = self._exempt_i32.get(hole)
            if exempt_i is None:  # once per hole (the mask compares strings)
                exempt_i = self._exempt_i32[hole] = self.exempt_mask(hole).astype(np.int32)
            best_a, first_a, exact = self._pass.rank(qs, exempt_i, self.activation)
            near = np.flatnonzero(np.isfinite(best_a))
            known = np.flatnonzero(~np.isnan(first_a))
            self.first_distances = dict(zip(known.tolist(), first_a[known].tolist()))
            self.last_exact = int(exact)
            return self._choose_sorted(near[np.argsort(best_a[near], kind="stable")].tolist(), best_a, n)
        exempt = self.exempt_mask(hole)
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

    def distances(self, q: np.ndarray, pairs) -> dict[int, float]:
        """The exact signed distances [m] of ``pairs`` (pair indices) at q, as ``first_distances`` (which it also
        sets): what a step between two rankings needs of its slots (ForceFeedbackMPC.select_pairs with
        ``collision_rank_every``). The native pass computes them with every other pair exempt."""
        pairs = [int(k) for k in pairs]
        q = np.asarray(q, dtype=float)
        if self._pass is not None:
            exempt = np.ones(self.n_pairs, dtype=np.int32)
            exempt[pairs] = 0
            _, first_a, exact = self._pass.rank(q[None, :], exempt, np.inf)
            out = dict(zip(pairs, first_a[pairs].tolist()))
        else:
            pin.updateGeometryPlacements(self.model, self.data, self.gm, self.gdata, q)
            out = {k: float(pin.computeDistance(self.gm, self.gdata, k).min_distance) for k in pairs}
            exact = len(pairs)
        self.first_distances = out
        self.last_exact = int(exact)
        return out

    def _choose(self, best: dict[int, float], n: int | None) -> list[NearPair]:
        """The near pairs of ``best`` (pair -> distance), nearest first, one per (robot body, scene part)."""
        return self._choose_sorted(sorted(best, key=best.__getitem__), best, n)

    def _choose_sorted(self, order: list[int], dist, n: int | None) -> list[NearPair]:
        """:meth:`_choose` from the pairs ``order`` already sorted nearest first (ties in pair order), ``dist[k]``
        their distances: the first of each (robot body, scene part), at most ``n``."""
        near, seen = [], set()
        for k in order:
            g = self.group[k]
            if g in seen:
                continue
            seen.add(g)
            near.append(NearPair(k, float(dist[k]), self.robot_names[k], self.scene_names[k]))
            if n is not None and len(near) == n:
                break
        return near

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
