"""Inequality constraints lb <= g(x, u) <= ub for mim_solvers CSQP, with analytic Jacobians.

* :class:`TorqueLimitConstraint`: |tau| <= tau_max (running nodes only);
* :class:`JointLimitConstraint`: q_lower + margin <= q <= q_upper - margin;
* :class:`CollisionConstraint`: d_ij(q) >= eps for chosen (robot capsule, scene solid) pairs, the
  signed distance from coal with its nearest points; its gradient is the paper's linearisation
  ``d/dq d_ij = -n^T J(p_robot)`` with n the unit normal from the robot body to the scene body and
  J(p_robot) the world linear Jacobian of the robot's witness point.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from deburr.contact.soft import NodeContext, SoftContactDynamics
from deburr.models.geometry import distance_gradient, robot_side, robot_witness
from deburr.models.errors import ConfigError

BIG = 1e10  # stands for "no bound" (CSQP needs finite numbers)


class TorqueLimitConstraint:
    name = "torque_limit"
    uses_control = True

    def __init__(self, dyn: SoftContactDynamics, limit: np.ndarray):
        limit = np.asarray(limit, dtype=float).reshape(-1)
        if limit.shape != (dyn.nv,) or np.any(limit <= 0):
            raise ConfigError(f"torque limit must be {dyn.nv} positive numbers [N m], got {limit!r}")
        self.dyn = dyn
        self.ng = dyn.nv
        self.lb = -limit
        self.ub = limit.copy()

    def calc(self, ctx: NodeContext):
        return ctx.tau.copy()

    def calc_diff(self, ctx):
        return None, np.eye(self.ng)


class JointLimitConstraint:
    name = "joint_limit"
    uses_control = False

    def __init__(self, dyn: SoftContactDynamics, lower: np.ndarray, upper: np.ndarray, margin: float = 0.02):
        lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        if not margin >= 0 or np.any(upper - lower <= 2 * margin):
            raise ConfigError(f"joint limit margin {margin!r} [rad] leaves no room between the limits")
        self.dyn = dyn
        self.ng = dyn.nq
        self.margin = float(margin)  # [rad]
        self.lb = lower + margin
        self.ub = upper - margin

    def calc(self, ctx):
        return ctx.q.copy()

    def calc_diff(self, ctx):
        G = np.zeros((self.ng, self.dyn.nx))
        G[:, : self.dyn.nq] = np.eye(self.dyn.nq)
        return G, None


class CollisionConstraint:
    """Signed distances d_ij(q) >= eps [m] between robot geometries and scene geometries, in slots.

    ``pairs`` (robot geom, scene geom) names fill the first slots, always active (the paper's fixed
    pair). ``n_slots`` more slots start empty and are given a pair (by its index in the coal model's
    collisionPairs) with :meth:`set_slots` at any time, without rebuilding the problem: an empty slot is
    a zero row (g = 0, zero Jacobian) with infinite bounds (-BIG, BIG), which the QP cannot notice."""

    name = "collision"
    uses_control = False

    def __init__(self, dyn: SoftContactDynamics, collision_model, pairs=(), eps: float = 0.01, n_slots: int = 0):
        if not eps >= 0:
            raise ConfigError(f"collision eps must be >= 0 [m], got {eps!r}")
        if not (isinstance(n_slots, int) and n_slots >= 0):
            raise ConfigError(f"collision n_slots must be an integer >= 0, got {n_slots!r}")
        if not pairs and n_slots == 0:
            raise ConfigError("collision constraint needs at least one (robot, scene) pair or slot")
        self.dyn = dyn
        self.cm = collision_model
        gm = collision_model.geom_model
        self.gm = gm
        self.eps = float(eps)  # [m]
        fixed = []
        for pair in pairs:
            if len(pair) != 2:
                raise ConfigError(f"collision pair must be (robot_geom, scene_geom), got {pair!r}")
            a, b = pair
            try:
                idx = collision_model.pair_index(a, b)
            except KeyError as exc:
                raise ConfigError(f"collision pair ({a}, {b}): {exc.args[0]}") from None
            fixed.append(self._entry(idx))
        self.n_fixed = len(fixed)
        self.slots: list[tuple | None] = fixed + [None] * n_slots
        self.ng = len(self.slots)
        self.lb = np.full(self.ng, self.eps)
        self.ub = np.full(self.ng, BIG)
        self.lb[self.n_fixed:] = -BIG
        self._slot_eps = np.full(self.ng, self.eps)
        self._refresh()

    def _entry(self, idx: int) -> tuple:
        """(robot name, scene name, pair index, robot geom id, scene geom id, robot_first) of pair ``idx``."""
        gm = self.gm
        if not 0 <= idx < len(gm.collisionPairs):
            raise ConfigError(f"collision pair index {idx} out of range (0..{len(gm.collisionPairs) - 1})")
        ga, robot_first = robot_side(gm, idx)
        cp = gm.collisionPairs[idx]
        gb = int(cp.second if robot_first else cp.first)
        return (gm.geometryObjects[ga].name, gm.geometryObjects[gb].name, int(idx), ga, gb, robot_first)

    def _refresh(self) -> None:
        self.pairs = [e for e in self.slots if e is not None]  # the active pairs
        self.robot_geoms = sorted({e[3] for e in self.pairs})

    @property
    def n_slots(self) -> int:
        """Number of assignable (non-fixed) slots."""
        return self.ng - self.n_fixed

    def slot_pairs(self) -> list[int | None]:
        """Pair index held by each assignable slot (None: empty)."""
        return [None if e is None else e[2] for e in self.slots[self.n_fixed:]]

    def set_slots(self, pair_indices, eps=None) -> None:
        """Assign the assignable slots: ``pair_indices`` has one entry per slot (a pair index, or None for
        an empty slot); ``eps`` [m] (one per slot, or None: ``self.eps``) the margin of each."""
        pair_indices = list(pair_indices)
        if len(pair_indices) != self.n_slots:
            raise ConfigError(f"set_slots needs {self.n_slots} entries (pair index or None), got {len(pair_indices)}")
        eps = [self.eps] * self.n_slots if eps is None else list(eps)
        for k, (idx, e) in enumerate(zip(pair_indices, eps)):
            s = self.n_fixed + k
            if idx is None:
                self.slots[s] = None
                self.lb[s], self.ub[s] = -BIG, BIG
            else:
                if self.slots[s] is None or self.slots[s][2] != idx:
                    self.slots[s] = self._entry(int(idx))
                self.lb[s], self.ub[s] = float(e), BIG
            self._slot_eps[s] = float(e)
        self._refresh()

    def set_eps(self, eps: float) -> None:
        self.eps = float(eps)
        self.lb[: self.n_fixed] = self.eps

    def prepare_context(self, ctx: NodeContext) -> None:
        key = ("collision", id(self))
        if key not in ctx.extra:
            gdata = pin.GeometryData(self.gm)
            for gid, go in enumerate(self.gm.geometryObjects):
                if go.parentJoint == 0:  # scene solids are fixed in the world
                    gdata.oMg[gid] = go.placement
            ctx.extra[key] = {"gdata": gdata}

    def _update(self, ctx):
        store = ctx.extra[("collision", id(self))]
        gdata, d = store["gdata"], ctx.pdata
        for gid in self.robot_geoms:
            go = self.gm.geometryObjects[gid]
            gdata.oMg[gid] = d.oMi[go.parentJoint] * go.placement
        for e in self.pairs:  # the scene side where the model holds it now (ForceFeedbackMPC.move_scene)
            gdata.oMg[e[4]] = self.gm.geometryObjects[e[4]].placement
        return store, gdata

    def calc(self, ctx):
        store, gdata = self._update(ctx)
        g = np.zeros(self.ng)
        witness = []
        for k, e in enumerate(self.slots):
            if e is None:  # empty slot: a zero row
                witness.append(None)
                continue
            res = pin.computeDistance(self.gm, gdata, e[2])
            g[k] = res.min_distance
            witness.append(robot_witness(res, e[5]))
        store["witness"] = witness
        return g

    def calc_diff(self, ctx):
        store = ctx.extra[("collision", id(self))]
        d, model = ctx.pdata, self.dyn.model
        G = np.zeros((self.ng, self.dyn.nx))
        for k, e in enumerate(self.slots):
            if e is None:
                continue
            p_robot, n_out = store["witness"][k]
            jid = self.gm.geometryObjects[e[3]].parentJoint
            G[k, : self.dyn.nq] = distance_gradient(model, d, jid, p_robot, n_out)
        return G, None


def tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (t1, t2) with (t1, t2, n) a right-handed orthonormal frame (deterministic in n)."""
    n = np.asarray(n, dtype=float).reshape(3)
    n = n / np.linalg.norm(n)
    e = np.zeros(3)
    e[int(np.argmin(np.abs(n)))] = 1.0
    t1 = e - n * (n @ e)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(n, t1)


def friction_pyramid(n: np.ndarray, mu: float, faces: int = 8) -> np.ndarray:
    """Rows A (faces, 3) of the inner linearised friction pyramid ``A f <= 0`` around the axis ``n``.

    Row i is ``d_i^T - mu cos(pi / F) n^T`` with d_i = cos(2 pi i / F) t1 + sin(2 pi i / F) t2 the
    face directions in the plane orthogonal to n. The polygon ``d_i^T f_perp <= mu cos(pi/F) f_par``
    is inscribed in the circle of radius ``mu f_par`` (its vertices lie on the circle): every force
    inside the pyramid is inside the round cone ``|f_perp| <= mu f_par`` (inner approximation; in
    the worst direction it allows ``mu cos(pi/F)``, 0.924 mu with 8 faces). Opposite faces sum to
    ``-2 mu cos(pi/F) f_par <= 0``, so the pyramid also holds ``f_par >= 0``.
    """
    t1, t2 = tangent_basis(n)
    n = np.asarray(n, dtype=float).reshape(3)
    n = n / np.linalg.norm(n)
    ang = 2.0 * np.pi * np.arange(faces) / faces
    d = np.cos(ang)[:, None] * t1[None, :] + np.sin(ang)[:, None] * t2[None, :]
    return d - mu * np.cos(np.pi / faces) * n[None, :]


class FrictionConeConstraint:
    """The predicted contact force of the 3D model inside a friction pyramid about the hole axis.

    Rows ``g = A(n) lambda <= 0`` (:func:`friction_pyramid`, inner approximation of
    ``|lambda_perp| <= mu_c lambda_par``), n the dynamics' current contact direction. While the
    contact model is off (free motion) the rows are switched off (:meth:`set_active`: upper bound
    +BIG): the force state is then held at zero, where the pyramid would be active at its apex.
    """

    name = "friction_cone"
    uses_control = False

    def __init__(self, dyn: SoftContactDynamics, mu: float, faces: int = 8, active: bool = True):
        if dyn.m != 3:
            raise ConfigError("the friction-cone constraint needs the 3D contact model (the 1D force has no "
                              "tangential part)")
        if not (isinstance(mu, (int, float)) and np.isfinite(mu) and mu > 0):
            raise ConfigError(f"friction-cone mu must be a number > 0, got {mu!r}")
        if not (isinstance(faces, int) and faces >= 4 and faces % 2 == 0):
            raise ConfigError(f"friction-cone faces must be an even integer >= 4, got {faces!r}")
        self.dyn = dyn
        self.mu = float(mu)  # [-] mu_c of the constraint (the world's mu times a safety factor)
        self.faces = int(faces)
        self.ng = self.faces
        self.lb = np.full(self.ng, -BIG)
        self.ub = np.zeros(self.ng)
        self.active = True
        self.set_active(active)
        self._n_key = None
        self._A = None

    def set_active(self, active: bool) -> None:
        self.active = bool(active)
        self.ub[:] = 0.0 if self.active else BIG

    @property
    def A(self) -> np.ndarray:
        """(faces, 3) rows about the dynamics' current normal."""
        key = tuple(np.asarray(self.dyn.n, dtype=float))
        if key != self._n_key:
            self._A = friction_pyramid(self.dyn.n, self.mu, self.faces)
            self._n_key = key
        return self._A

    def calc(self, ctx):
        return self.A @ ctx.lam

    def calc_diff(self, ctx):
        G = np.zeros((self.ng, self.dyn.nx))
        G[:, self.dyn.nq + self.dyn.nv:] = self.A
        return G, None
