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
    """Signed distances d_ij(q) >= eps [m] between robot geometries and scene geometries."""

    name = "collision"
    uses_control = False

    def __init__(self, dyn: SoftContactDynamics, collision_model, pairs, eps: float = 0.01):
        if not eps >= 0:
            raise ConfigError(f"collision eps must be >= 0 [m], got {eps!r}")
        if not pairs:
            raise ConfigError("collision constraint needs at least one (robot, scene) pair")
        self.dyn = dyn
        self.cm = collision_model
        gm = collision_model.geom_model
        self.gm = gm
        self.pairs = []
        for pair in pairs:
            if len(pair) != 2:
                raise ConfigError(f"collision pair must be (robot_geom, scene_geom), got {pair!r}")
            a, b = pair
            try:
                idx = collision_model.pair_index(a, b)
            except KeyError as exc:
                raise ConfigError(f"collision pair ({a}, {b}): {exc.args[0]}") from None
            cp = gm.collisionPairs[idx]
            ga, gb = collision_model.geom_id(a), collision_model.geom_id(b)
            # which side of coal's pair is the robot (first or second)
            robot_first = cp.first == ga
            self.pairs.append((a, b, idx, ga, gb, robot_first))
        self.robot_geoms = sorted({p[3] for p in self.pairs})
        self.ng = len(self.pairs)
        self.eps = float(eps)  # [m]
        self.lb = np.full(self.ng, self.eps)
        self.ub = np.full(self.ng, BIG)

    def set_eps(self, eps: float) -> None:
        self.eps = float(eps)
        self.lb[:] = self.eps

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
        return store, gdata

    def calc(self, ctx):
        store, gdata = self._update(ctx)
        g = np.empty(self.ng)
        witness = []
        for k, (_, _, idx, ga, _, robot_first) in enumerate(self.pairs):
            res = pin.computeDistance(self.gm, gdata, idx)
            g[k] = res.min_distance
            p1, p2 = res.getNearestPoint1().copy(), res.getNearestPoint2().copy()
            n12 = np.asarray(res.normal, dtype=float).copy()  # from the pair's first object to its second
            if robot_first:
                witness.append((p1, n12))
            else:
                witness.append((p2, -n12))
        store["witness"] = witness
        return g

    def calc_diff(self, ctx):
        store = ctx.extra[("collision", id(self))]
        d, model = ctx.pdata, self.dyn.model
        G = np.zeros((self.ng, self.dyn.nx))
        for k, (_, _, _, ga, _, _) in enumerate(self.pairs):
            p_robot, n_out = store["witness"][k]
            jid = self.gm.geometryObjects[ga].parentJoint
            Jj = pin.getJointJacobian(model, d, jid, pin.ReferenceFrame.WORLD)
            Jp = Jj[:3] - pin.skew(p_robot) @ Jj[3:]  # world linear Jacobian of the robot witness point
            G[k, : self.dyn.nq] = -n_out @ Jp
        return G, None
