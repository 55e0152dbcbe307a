"""Cost residuals of the force-feedback OCP (paper, "Cost and constraints"), with analytic Jacobians.

Each residual reads the node's shared :class:`deburr.contact.soft.NodeContext` (filled once per node
by the dynamics) and returns ``r`` and its Jacobians ``Rx`` (nr, nx) and ``Ru`` (nr, nu) or None.
Each carries its own weight vector ``weight`` (nr,) and its references, both updatable per node
without rebuilding the problem. The cost of a term is ``0.5 * sum_i weight_i r_i^2``.

:data:`COST_TERMS` is the one registry of the node's cost terms, in the order every node carries them: a term's
``name`` is its weight field in :class:`deburr.ocp.phases.PhaseWeights` (``name`` on running nodes,
``name + "_terminal"`` on the terminal one; a term that uses the control exists on running nodes only) and
``native_kind`` the name of its C++ twin's kind in ``deburr.native._native``. Adding a cost term: its class here
(with those attributes) and in :data:`COST_TERMS`, its weight fields in ``PhaseWeights``, its C++ twin.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from deburr.contact.soft import NodeContext, SoftContactDynamics


class Residual:
    name = "residual"
    native_kind = ""  # name of the C++ twin's kind (deburr.native._native.COST_*)
    uses_control = False  # depends on u: running nodes only
    needs_3d = False  # only with the 3D contact model

    def __init__(self, dyn: SoftContactDynamics, nr: int, weight=0.0):
        self.dyn = dyn
        self.nr = nr
        self.nx = dyn.nx
        self.nu = dyn.nv
        self.weight = np.zeros(nr)
        self.set_weight(weight)

    def set_weight(self, weight) -> None:
        w = np.broadcast_to(np.asarray(weight, dtype=float), (self.nr,))
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError(f"{self.name}: weights must be finite and >= 0, got {weight!r}")
        self.weight[:] = w

    def apply_phase_weights(self, w, terminal: bool) -> None:
        """Set this term's weight from a :class:`~deburr.ocp.phases.PhaseWeights` (its field ``name``, or
        ``name_terminal`` on the terminal node)."""
        self.set_weight(getattr(w, f"{self.name}_terminal" if terminal else self.name))

    def native_ref(self) -> np.ndarray:
        """The references as the C++ twin takes them (a flat vector; empty for a term without one)."""
        return np.zeros(0)

    def cost(self, ctx: NodeContext) -> float:
        r = self.calc(ctx)
        return 0.5 * float(np.dot(self.weight * r, r))


class TipPositionResidual(Residual):
    """e_p = p(q) - p_ref [m] (contact frame origin, world)."""

    name = "position"
    native_kind = "COST_POSITION"

    def __init__(self, dyn, weight=0.0, p_ref=None):
        super().__init__(dyn, 3, weight)
        self.p_ref = np.zeros(3) if p_ref is None else np.asarray(p_ref, dtype=float).copy()

    def native_ref(self) -> np.ndarray:
        return np.asarray(self.p_ref, dtype=float).reshape(3)

    def calc(self, ctx):
        return ctx.p - self.p_ref

    def calc_diff(self, ctx):
        Rx = np.zeros((3, self.nx))
        Rx[:, : self.dyn.nq] = ctx.J[:3]
        return Rx, None


class OrientationResidual(Residual):
    """e_R = log3(R_ref^T R(q)) [rad] (rotation vector in the contact frame)."""

    name = "orientation"
    native_kind = "COST_ORIENTATION"

    def __init__(self, dyn, weight=0.0, R_ref=None):
        super().__init__(dyn, 3, weight)
        self.R_ref = np.eye(3) if R_ref is None else np.asarray(R_ref, dtype=float).copy()

    def native_ref(self) -> np.ndarray:
        return np.asarray(self.R_ref, dtype=float).reshape(9)  # row-major

    def calc(self, ctx):
        return pin.log3(self.R_ref.T @ ctx.R)

    def calc_diff(self, ctx):
        Rx = np.zeros((3, self.nx))
        # d(R) = R [w_local]x with w_local = R^T J_w dq
        Rx[:, : self.dyn.nq] = pin.Jlog3(self.R_ref.T @ ctx.R) @ (ctx.R.T @ ctx.J[3:])
        return Rx, None


class NormalForceResidual(Residual):
    """e_par = n^T f - f_ref [N], f = S lambda the contact force (environment on robot, world)."""

    name = "normal_force"
    native_kind = "COST_NORMAL_FORCE"

    def __init__(self, dyn, weight=0.0, n=None, f_ref=0.0):
        super().__init__(dyn, 1, weight)
        self.n = dyn.n.copy() if n is None else np.asarray(n, dtype=float) / np.linalg.norm(n)
        self.f_ref = float(f_ref)  # [N]

    def native_ref(self) -> np.ndarray:
        return np.concatenate([np.asarray(self.n, dtype=float).reshape(3), [float(self.f_ref)]])

    def calc(self, ctx):
        return np.array([self.n @ ctx.f - self.f_ref])

    def calc_diff(self, ctx):
        Rx = np.zeros((1, self.nx))
        Rx[0, self.dyn.nq + self.dyn.nv:] = self.n @ self.dyn.S
        return Rx, None


class TangentialForceResidual(Residual):
    """e_perp = (I - n n^T) f [N] (3D model only)."""

    name = "tangential_force"
    native_kind = "COST_TANGENTIAL_FORCE"
    needs_3d = True

    def __init__(self, dyn, weight=0.0, n=None):
        if dyn.m != 3:
            raise ValueError("the tangential force residual needs the 3D contact model")
        super().__init__(dyn, 3, weight)
        self.n = dyn.n.copy() if n is None else np.asarray(n, dtype=float) / np.linalg.norm(n)

    def native_ref(self) -> np.ndarray:
        return np.asarray(self.n, dtype=float).reshape(3)

    def calc(self, ctx):
        return ctx.f - self.n * (self.n @ ctx.f)

    def calc_diff(self, ctx):
        Rx = np.zeros((3, self.nx))
        Rx[:, self.dyn.nq + self.dyn.nv:] = np.eye(3) - np.outer(self.n, self.n)
        return Rx, None


class ForceRateResidual(Residual):
    """lambda_dot [N/s]: the force derivative of the soft-contact model (m entries), its Jacobians
    ``dld_dx``, ``dld_du`` those of the dynamics. It depends on the torque through the tip acceleration
    (lambda_dot = S^T (-K J v - B p_dd) - kappa (...)), so it is a control term: it weighs how fast the
    plan makes the force change, and so sets the speed of the force loop the OCP plans. Running nodes only."""

    name = "force_rate"
    native_kind = "COST_FORCE_RATE"
    uses_control = True

    def __init__(self, dyn, weight=0.0):
        super().__init__(dyn, dyn.m, weight)

    def calc(self, ctx):
        return np.array(ctx.lamdot, dtype=float).reshape(self.nr)

    def calc_diff(self, ctx):
        return np.array(ctx.dld_dx), np.array(ctx.dld_du)


class StateResidual(Residual):
    """x - x_ref, weights (w_q [1/rad^2], w_v [s^2/rad^2], w_lambda [1/N^2]) per block."""

    name = "state"
    native_kind = "COST_STATE"

    def __init__(self, dyn, weight=0.0, x_ref=None):
        super().__init__(dyn, dyn.nx, weight)
        self.x_ref = np.zeros(dyn.nx) if x_ref is None else np.asarray(x_ref, dtype=float).copy()

    def apply_phase_weights(self, w, terminal: bool) -> None:
        """The three block weights of the phase; on the terminal node ``state_terminal_scale`` x the rates."""
        s = w.state_terminal_scale if terminal else 1.0
        self.set_block_weights(s * w.state_q, s * w.state_v, s * w.state_lambda)

    def set_block_weights(self, w_q: float, w_v: float, w_lambda: float) -> None:
        nq, nv = self.dyn.nq, self.dyn.nv
        w = np.empty(self.nx)
        w[:nq], w[nq:nq + nv], w[nq + nv:] = w_q, w_v, w_lambda
        self.set_weight(w)

    def native_ref(self) -> np.ndarray:
        return np.asarray(self.x_ref, dtype=float).reshape(-1)

    def calc(self, ctx):
        return np.concatenate([ctx.q, ctx.v, ctx.lam]) - self.x_ref

    def calc_diff(self, ctx):
        return np.eye(self.nx), None


class GravityControlResidual(Residual):
    """u + tau_ext - tau_ref(q, lambda), tau_ref = g(q) - J(q)^T f (gravity compensation of the contact force; tau_ext
    the dynamics' known external torque, zero unless a disturbance observer sets it)."""

    name = "control"
    native_kind = "COST_GRAVITY_CONTROL"
    uses_control = True

    def __init__(self, dyn, weight=0.0):
        super().__init__(dyn, dyn.nv, weight)

    def tau_ref(self, ctx) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.dyn.model, ctx.pdata, ctx.q) - ctx.J[:3].T @ ctx.f

    def calc(self, ctx):
        return ctx.tau_act - self.tau_ref(ctx)

    def calc_diff(self, ctx):
        dyn = self.dyn
        nq, nv = dyn.nq, dyn.nv
        Jl, Jw = ctx.J[:3], ctx.J[3:]
        # static torque g - J_j^T phi with phi fixed in the joint frame, plus the world-fixed force term
        dstatic = pin.computeStaticTorqueDerivatives(dyn.model, ctx.pdata, ctx.q, ctx.fext)
        dtau_dq = np.array(dstatic) - Jl.T @ pin.skew(ctx.f) @ Jw
        Rx = np.zeros((nv, self.nx))
        Rx[:, :nq] = -dtau_dq
        Rx[:, nq + nv:] = Jl.T @ dyn.S
        return Rx, np.eye(nv)


# The cost terms of every node, in this order (the C++ twin is built term by term in the same order).
COST_TERMS: tuple[type[Residual], ...] = (TipPositionResidual, OrientationResidual, NormalForceResidual,
                                          TangentialForceResidual, StateResidual, GravityControlResidual,
                                          ForceRateResidual)
