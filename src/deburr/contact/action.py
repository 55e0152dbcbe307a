"""The integrated (discrete-time) soft-contact action model for Crocoddyl / mim_solvers CSQP.

Semi-implicit Euler with step ``dt`` [s]::

    v+      = v + dt a
    q+      = q + dt v+
    lambda+ = lambda + dt lambda_dot

Cost (Crocoddyl's convention for integrated action models, Gauss-Newton Hessians): a running node
costs ``dt * sum over terms of 0.5 * sum_i w_i r_i^2``, the running cost integrated over the node's
duration, so a running weight is a cost rate [1/s] and the sum over the nodes approximates the
integral over the horizon whatever the number of nodes; the terminal node (and a running model
evaluated without a control, as Crocoddyl does at the end of a horizon) costs
``sum 0.5 * w_i r_i^2``, not multiplied by dt. Terms and constraints are small objects evaluated over one shared :class:`NodeContext` per node
(one Pinocchio pass per node). The terminal model (``terminal=True``) has no control: no dynamics,
no control terms and no control constraints (CSQP segfaults on a constrained terminal control).

A cost term is any object with ``nr``, ``weight`` (array, nr), ``uses_control`` and
``calc(ctx) -> r``, ``calc_diff(ctx) -> (Rx (nr, nx), Ru (nr, nu) or None)``.
A constraint is any object with ``ng``, ``lb``, ``ub``, ``uses_control`` and
``calc(ctx) -> g``, ``calc_diff(ctx) -> (Gx, Gu or None)``.
"""

from __future__ import annotations

import crocoddyl
import numpy as np

from deburr.contact.soft import SoftContactDynamics


class SoftContactActionModel(crocoddyl.ActionModelAbstract):
    def __init__(self, dynamics: SoftContactDynamics, dt: float, costs=(), constraints=(), terminal: bool = False):
        if not dt > 0:
            raise ValueError(f"dt must be > 0 [s], got {dt!r}")
        self.dynamics = dynamics
        self.dt = float(dt)  # [s]
        self.terminal = bool(terminal)
        self.costs = list(costs)
        self.constraints = list(constraints)
        if self.terminal:
            bad = [type(c).__name__ for c in self.costs + self.constraints if c.uses_control]
            if bad:
                raise ValueError(f"a terminal model cannot hold control terms: {bad}")
        ng = int(sum(c.ng for c in self.constraints))
        nr = int(sum(c.nr for c in self.costs))
        nu = dynamics.nv
        if self.terminal:
            crocoddyl.ActionModelAbstract.__init__(self, crocoddyl.StateVector(dynamics.nx), nu, nr, ng, 0, ng, 0)
        else:
            crocoddyl.ActionModelAbstract.__init__(self, crocoddyl.StateVector(dynamics.nx), nu, nr, ng, 0)
        self.refresh_bounds()
        self._zero_u = np.zeros(nu)

    def refresh_bounds(self) -> None:
        """Copy the constraints' current bounds into g_lb / g_ub (after a bound changed)."""
        if self.constraints:
            self.g_lb = np.concatenate([np.asarray(c.lb, dtype=float) for c in self.constraints])
            self.g_ub = np.concatenate([np.asarray(c.ub, dtype=float) for c in self.constraints])

    def createData(self):
        return SoftContactActionData(self)

    # ---------------------------------------------------------------------------------------------
    def calc(self, data, x, u=None):
        dyn, ctx = self.dynamics, data.ctx
        x = np.asarray(x)
        terminal = self.terminal or u is None
        if terminal:
            dyn.kinematics(ctx, x)
            data.xnext[:] = x
        else:
            data.xnext[:] = dyn.integrate(ctx, x, np.asarray(u), self.dt)
        cost = 0.0
        data.r_terms = []
        scale = 1.0 if terminal else self.dt  # running cost integrated over the node
        for term in self.costs:
            if terminal and term.uses_control:
                data.r_terms.append(None)
                continue
            r = term.calc(ctx)
            data.r_terms.append(r)
            cost += 0.5 * float(np.dot(term.weight * r, r))
        data.cost = scale * cost
        if self.constraints:
            g = [c.calc(ctx) for c in self.constraints if not (terminal and c.uses_control)]
            data.g[:] = np.concatenate(g) if g else np.zeros(0)

    def calcDiff(self, data, x, u=None):
        dyn, ctx = self.dynamics, data.ctx
        nx, nu = dyn.nx, dyn.nv
        terminal = self.terminal or u is None
        if not terminal:
            dyn.calc_diff(ctx)
            nq, nv = dyn.nq, dyn.nv
            dt = self.dt
            Fx = np.zeros((nx, nx))
            Fu = np.zeros((nx, nu))
            # v+ rows
            Fx[nq:nq + nv] = dt * ctx.da_dx
            Fx[nq:nq + nv, nq:nq + nv] += np.eye(nv)
            Fu[nq:nq + nv] = dt * ctx.da_du
            # q+ rows: q + dt v+
            Fx[:nq] = dt * Fx[nq:nq + nv]
            Fx[:nq, :nq] += np.eye(nq)
            Fu[:nq] = dt * Fu[nq:nq + nv]
            # lambda+ rows
            Fx[nq + nv:] = dt * ctx.dld_dx
            Fx[nq + nv:, nq + nv:] += np.eye(dyn.m)
            Fu[nq + nv:] = dt * ctx.dld_du
            data.Fx = Fx
            data.Fu = Fu
        Lx = np.zeros(nx)
        Lu = np.zeros(nu)
        Lxx = np.zeros((nx, nx))
        Lxu = np.zeros((nx, nu))
        Luu = np.zeros((nu, nu))
        for term, r in zip(self.costs, data.r_terms):
            if r is None:
                continue
            w = term.weight
            if not np.any(w):
                continue
            Rx, Ru = term.calc_diff(ctx)
            wr = w * r
            if Rx is not None:
                WRx = w[:, None] * Rx
                Lx += Rx.T @ wr
                Lxx += Rx.T @ WRx
            if Ru is not None:
                WRu = w[:, None] * Ru
                Lu += Ru.T @ wr
                Luu += Ru.T @ WRu
                if Rx is not None:
                    Lxu += Rx.T @ WRu
        scale = 1.0 if terminal else self.dt  # as in calc
        data.Lx = scale * Lx
        data.Lxx = scale * Lxx
        if not terminal:
            data.Lu = scale * Lu
            data.Luu = scale * Luu
            data.Lxu = scale * Lxu
        if self.constraints:
            Gx = np.zeros((self.ng, nx))
            Gu = np.zeros((self.ng, nu))
            k = 0
            for c in self.constraints:
                if terminal and c.uses_control:
                    continue
                gx, gu = c.calc_diff(ctx)
                if gx is not None:
                    Gx[k:k + c.ng] = gx
                if gu is not None:
                    Gu[k:k + c.ng] = gu
                k += c.ng
            data.Gx = Gx
            data.Gu = Gu


class SoftContactActionData(crocoddyl.ActionDataAbstract):
    def __init__(self, model: SoftContactActionModel):
        crocoddyl.ActionDataAbstract.__init__(self, model)
        self.ctx = model.dynamics.create_context()
        for term in model.costs + model.constraints:
            if hasattr(term, "prepare_context"):
                term.prepare_context(self.ctx)
        self.r_terms: list = []
