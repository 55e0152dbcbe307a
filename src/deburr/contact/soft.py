"""Soft-contact (spring-damper) force-feedback dynamics of the paper, with analytic derivatives.

State ``x = (q, v, lambda)`` with ``q, v`` in R^7 (all joints revolute: q is Euclidean) and
``lambda`` in R^m:

* ``m = 3`` ("3d"): ``lambda`` is the force vector itself, in the world frame (LOCAL_WORLD_ALIGNED at
  the contact frame), ``f = lambda``;
* ``m = 1`` ("1d"): ``lambda`` is the force along the unit direction ``n`` (the hole axis),
  ``f = n lambda``.

In both cases ``f = S lambda`` with ``S = I_3`` or ``S = n`` (3 x m).

Sign convention (the one of :mod:`deburr.models.scene`): ``f`` is the force exerted BY THE
ENVIRONMENT ON THE ROBOT at the contact point, expressed in the world frame; pressing along ``-n``
into a surface whose outward normal is ``n`` gives ``n^T f > 0``.

Continuous dynamics (paper, eq. full_dynamics), with J the linear LOCAL_WORLD_ALIGNED Jacobian of the
contact point and ``p_dd = J a + Jdot v`` its classical acceleration::

    a          = M^-1 (tau - h(q, v) + J^T f)
    lambda_dot = S^T (-K J v - B p_dd) - kappa (lambda - lambda_s(q, v))
    lambda_s   = S^T (-K (p(q) - p_c) - B J v)          (the spring-damper law with anchor p_c)

``kappa`` [1/s] >= 0 pulls the predicted force towards the spring law with the anchor ``p_c``; with
``kappa = 0`` it is the paper's model (the anchor only fixes the initial force).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from deburr.models.errors import ConfigError

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
WORLD = pin.ReferenceFrame.WORLD
LOCAL = pin.ReferenceFrame.LOCAL


@dataclass
class ContactParams:
    """Soft-contact model parameters."""

    kind: str = "3d"  # "1d" | "3d"
    stiffness: tuple[float, float, float] = (3000.0, 3000.0, 3000.0)  # [N/m] diagonal of K (world axes)
    damping: tuple[float, float, float] = (100.0, 100.0, 100.0)  # [N s/m] diagonal of B (world axes)
    kappa: float = 0.0  # [1/s] pull of lambda towards the anchored spring law (0 = the paper's model)
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)  # unit force direction of the 1D model (world)
    frame: str = "tool_tip"  # contact frame

    def __post_init__(self) -> None:
        if self.kind not in ("1d", "3d"):
            raise ConfigError(f"contact.kind must be '1d' or '3d', got {self.kind!r}")
        for name in ("stiffness", "damping"):
            val = np.asarray(getattr(self, name), dtype=float)
            if val.shape != (3,) or not np.all(np.isfinite(val)) or np.any(val <= 0):
                raise ConfigError(f"contact.{name} must be 3 positive numbers, got {getattr(self, name)!r}")
        if not (np.isfinite(self.kappa) and self.kappa >= 0):
            raise ConfigError(f"contact.kappa must be a number >= 0 [1/s], got {self.kappa!r}")
        n = np.asarray(self.normal, dtype=float)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-9:
            raise ConfigError(f"contact.normal must be a non-zero 3-vector, got {self.normal!r}")

    @property
    def m(self) -> int:
        return 1 if self.kind == "1d" else 3


@dataclass
class NodeContext:
    """Per-node working buffers: one Pinocchio pass per node, shared by dynamics, costs and constraints."""

    pdata: pin.Data
    fext: list
    q: np.ndarray = None
    v: np.ndarray = None
    lam: np.ndarray = None
    tau: np.ndarray = None  # (7,) the controls [N m]
    tau_act: np.ndarray = None  # (7,) tau + SoftContactDynamics.tau_ext: the joint torque the dynamics integrate
    f: np.ndarray = None  # (3,) contact force in the world frame [N]
    a: np.ndarray = None  # (7,) joint acceleration [rad/s^2]
    p: np.ndarray = None  # (3,) contact point in the world [m]
    R: np.ndarray = None  # (3, 3) contact_frame_to_world rotation
    vlin: np.ndarray = None  # (3,) contact point velocity, world [m/s]
    omega: np.ndarray = None  # (3,) contact frame angular velocity, world [rad/s]
    pdd: np.ndarray = None  # (3,) classical acceleration of the contact point, world [m/s^2]
    lamdot: np.ndarray = None  # (m,)
    J: np.ndarray = None  # (6, 7) LOCAL_WORLD_ALIGNED frame Jacobian
    # derivatives (filled by calc_diff)
    da_dx: np.ndarray = None  # (7, nx)
    da_du: np.ndarray = None  # (7, 7) = M^-1
    dld_dx: np.ndarray = None  # (m, nx)
    dld_du: np.ndarray = None  # (m, 7)
    dvlin_dq: np.ndarray = None  # (3, 7)
    has_dynamics: bool = False
    extra: dict = field(default_factory=dict)


class SoftContactDynamics:
    """The continuous soft-contact dynamics (model side; all buffers live in :class:`NodeContext`)."""

    def __init__(self, model: pin.Model, params: ContactParams, anchor: np.ndarray | None = None):
        if model.nq != model.nv:
            raise ConfigError("soft-contact dynamics need a Euclidean configuration space (nq == nv)")
        if not model.existFrame(params.frame):
            raise ConfigError(f"contact.frame '{params.frame}' is not a frame of the robot model")
        self.model = model
        self.params = params
        self.nq = model.nq
        self.nv = model.nv
        self.m = params.m
        self.nx = self.nq + self.nv + self.m
        self.frame_id = model.getFrameId(params.frame)
        self.joint_id = model.frames[self.frame_id].parentJoint
        self.K_active = np.diag(np.asarray(params.stiffness, dtype=float))  # [N/m]
        self.B_active = np.diag(np.asarray(params.damping, dtype=float))  # [N s/m]
        self.K = self.K_active.copy()  # [N/m] in use (zero while the contact is inactive)
        self.B = self.B_active.copy()  # [N s/m]
        self.contact_active = True
        self.kappa = float(params.kappa)  # [1/s]
        self.set_normal(np.asarray(params.normal, dtype=float))
        self.anchor = np.zeros(3) if anchor is None else np.asarray(anchor, dtype=float).copy()  # [m] world
        # (nv,) [N m] a known external joint torque acting with the controls (a disturbance estimate,
        # deburr.control.observer): the dynamics integrate tau + tau_ext and the control cost regularises that total
        # about the gravity compensation; the torque limits stay on tau. Zero by default.
        self.tau_ext = np.zeros(self.nv)

    # ---------------------------------------------------------------------------------------------
    def set_normal(self, n: np.ndarray) -> None:
        n = np.asarray(n, dtype=float).reshape(3)
        norm = np.linalg.norm(n)
        if not np.isfinite(norm) or norm < 1e-9:
            raise ConfigError(f"contact normal must be a non-zero 3-vector, got {n!r}")
        self.n = n / norm
        self.S = self.n.reshape(3, 1) if self.m == 1 else np.eye(3)  # (3, m): f = S lambda

    def set_contact_active(self, active: bool) -> None:
        """Switch the spring-damper on or off. Off (free motion), K = B = 0: the force state keeps
        its initial value (zero in free space) and exerts no spring on the arm."""
        self.contact_active = bool(active)
        self.K = self.K_active.copy() if active else np.zeros((3, 3))
        self.B = self.B_active.copy() if active else np.zeros((3, 3))

    def set_anchor(self, p_c: np.ndarray) -> None:
        p_c = np.asarray(p_c, dtype=float).reshape(3)
        if not np.all(np.isfinite(p_c)):
            raise ConfigError(f"contact anchor must be finite, got {p_c!r}")
        self.anchor = p_c.copy()

    def set_tau_ext(self, tau: np.ndarray) -> None:
        tau = np.asarray(tau, dtype=float).reshape(-1)
        if tau.shape != (self.nv,) or not np.all(np.isfinite(tau)):
            raise ConfigError(f"tau_ext must be a finite ({self.nv},) vector [N m], got {tau!r}")
        self.tau_ext = tau.copy()

    def create_context(self) -> NodeContext:
        fext = pin.StdVec_Force()
        for _ in range(self.model.njoints):
            fext.append(pin.Force.Zero())
        return NodeContext(pdata=self.model.createData(), fext=fext)

    def split(self, x: np.ndarray):
        nq, nv = self.nq, self.nv
        return x[:nq], x[nq:nq + nv], x[nq + nv:]

    # ---------------------------------------------------------------------------------------------
    # spring-damper law and anchor
    def _kinematics_qv(self, q, v, pdata=None):
        pdata = pdata or self.model.createData()
        pin.forwardKinematics(self.model, pdata, q, v)
        pin.updateFramePlacement(self.model, pdata, self.frame_id)
        p = pdata.oMf[self.frame_id].translation.copy()
        vlin = pin.getFrameVelocity(self.model, pdata, self.frame_id, LWA).linear.copy()
        return p, vlin

    def spring_force(self, q: np.ndarray, v: np.ndarray, pdata: pin.Data | None = None) -> np.ndarray:
        """lambda_s = S^T (-K (p(q) - p_c) - B J v), shape (m,)."""
        p, vlin = self._kinematics_qv(q, v, pdata)
        return self.S.T @ (-self.K @ (p - self.anchor) - self.B @ vlin)

    def anchor_from_measurement(self, q0: np.ndarray, v0: np.ndarray, lambda0: np.ndarray) -> np.ndarray:
        """Anchor p_c [m] making the spring law reproduce the measured force: p(q0) + K^-1 (f0 + B J v0)."""
        p, vlin = self._kinematics_qv(q0, v0)
        f0 = self.S @ np.asarray(lambda0, dtype=float).reshape(self.m)
        return p + np.linalg.solve(self.K_active, f0 + self.B_active @ vlin)

    # ---------------------------------------------------------------------------------------------
    def kinematics(self, ctx: NodeContext, x: np.ndarray) -> None:
        """Kinematics only (terminal nodes): placement, velocity and Jacobian of the contact frame."""
        model, d = self.model, ctx.pdata
        q, v, lam = self.split(x)
        ctx.q, ctx.v, ctx.lam = q, v, lam
        ctx.f = self.S @ lam
        pin.forwardKinematics(model, d, q, v)
        pin.computeJointJacobians(model, d)
        self._frame_quantities(ctx)
        ctx.has_dynamics = False

    def _frame_quantities(self, ctx: NodeContext) -> None:
        model, d, fid = self.model, ctx.pdata, self.frame_id
        pin.updateFramePlacement(model, d, fid)
        ctx.p = d.oMf[fid].translation.copy()
        ctx.R = d.oMf[fid].rotation.copy()
        vel = pin.getFrameVelocity(model, d, fid, LWA)
        ctx.vlin = vel.linear.copy()
        ctx.omega = vel.angular.copy()
        ctx.J = pin.getFrameJacobian(model, d, fid, LWA)

    def calc(self, ctx: NodeContext, x: np.ndarray, u: np.ndarray) -> None:
        """Forward dynamics: a, lambda_dot and the contact-frame kinematics at (x, u)."""
        model, d = self.model, ctx.pdata
        q, v, lam = self.split(x)
        ctx.q, ctx.v, ctx.lam, ctx.tau = q, v, lam, u
        ctx.tau_act = u + self.tau_ext
        f = self.S @ lam
        ctx.f = f
        # placements first (the external force must be expressed in the joint frame)
        pin.computeJointJacobians(model, d, q)
        pin.updateFramePlacement(model, d, self.frame_id)
        p_tip = d.oMf[self.frame_id].translation
        # force f at the contact point -> spatial force in the world frame -> local joint frame
        f_world = pin.Force(f, np.cross(p_tip, f))
        ctx.fext[self.joint_id] = d.oMi[self.joint_id].actInv(f_world)
        ctx.a = pin.aba(model, d, q, v, ctx.tau_act, ctx.fext).copy()
        pin.forwardKinematics(model, d, q, v, ctx.a)
        self._frame_quantities(ctx)
        acc = pin.getFrameAcceleration(model, d, self.frame_id, LWA)
        ctx.pdd = acc.linear + np.cross(ctx.omega, ctx.vlin)
        ld3 = -self.K @ ctx.vlin - self.B @ ctx.pdd
        ctx.lamdot = self.S.T @ ld3
        if self.kappa > 0.0:
            lam_s = self.S.T @ (-self.K @ (ctx.p - self.anchor) - self.B @ ctx.vlin)
            ctx.lamdot = ctx.lamdot - self.kappa * (lam - lam_s)
        ctx.has_dynamics = True

    def integrate(self, ctx: NodeContext, x: np.ndarray, u: np.ndarray, h: float) -> np.ndarray:
        """The state h [s] after x under the constant torque u: one semi-implicit Euler step (the action model's
        integrator with h for its dt; :meth:`calc` runs on ``ctx`` on the way)."""
        self.calc(ctx, x, u)
        nq, nv = self.nq, self.nv
        v_next = ctx.v + h * ctx.a
        xn = np.empty(self.nx)
        xn[:nq] = ctx.q + h * v_next
        xn[nq:nq + nv] = v_next
        xn[nq + nv:] = ctx.lam + h * ctx.lamdot
        return xn

    def calc_diff(self, ctx: NodeContext) -> None:
        """Derivatives of a and lambda_dot w.r.t. x = (q, v, lambda) and u = tau (after :meth:`calc`)."""
        model, d, fid = self.model, ctx.pdata, self.frame_id
        nq, nv, m = self.nq, self.nv, self.m
        q, v, f = ctx.q, ctx.v, ctx.f
        da_dq, da_dv, minv = pin.computeABADerivatives(model, d, q, v, ctx.tau_act, ctx.fext)
        minv = np.array(minv)
        minv = np.triu(minv) + np.triu(minv, 1).T
        J = ctx.J
        Jl, Jw = J[:3], J[3:]
        # the external force is fixed in the world, not in the joint frame: d(J^T f)/dq correction
        da_dq = np.array(da_dq) + minv @ (Jl.T @ pin.skew(f) @ Jw)
        da_dl = minv @ (Jl.T @ self.S)
        da_dx = np.hstack([da_dq, np.array(da_dv), da_dl])
        ctx.da_dx, ctx.da_du = da_dx, minv
        # contact-point velocity and classical acceleration derivatives. Pinocchio's LOCAL derivatives
        # are those of the local vectors; a world vector R w_l has d(R w_l)/dq = R dw_l/dq - [R w_l]x Jw.
        pin.computeForwardKinematicsDerivatives(model, d, q, v, ctx.a)
        dvl_dq_loc, jac_loc = pin.getFrameVelocityDerivatives(model, d, fid, LOCAL)
        _, dacc_dq_loc, dacc_dv_loc, _ = pin.getFrameAccelerationDerivatives(model, d, fid, LOCAL)
        R = ctx.R
        v_l, w_l = R.T @ ctx.vlin, R.T @ ctx.omega
        wlx, vlx = pin.skew(w_l), pin.skew(v_l)
        dvl_dq = R @ dvl_dq_loc[:3] - pin.skew(ctx.vlin) @ Jw
        dac_dq_l = dacc_dq_loc[:3] + wlx @ dvl_dq_loc[:3] - vlx @ dvl_dq_loc[3:]
        dac_dv_l = dacc_dv_loc[:3] + wlx @ jac_loc[:3] - vlx @ jac_loc[3:]
        A_q = R @ dac_dq_l - pin.skew(ctx.pdd) @ Jw
        A_v = R @ dac_dv_l
        ctx.dvlin_dq = dvl_dq
        K, B, St = self.K, self.B, self.S.T
        BJl = B @ Jl
        dld = np.empty((m, nq + nv + m))
        dld[:, :nq] = St @ (-K @ dvl_dq - B @ A_q - BJl @ da_dq)
        dld[:, nq:nq + nv] = St @ (-K @ Jl - B @ A_v - BJl @ da_dx[:, nq:nq + nv])
        dld[:, nq + nv:] = St @ (-BJl @ da_dl)
        if self.kappa > 0.0:
            k = self.kappa
            dld[:, :nq] += k * (St @ (-K @ Jl - B @ dvl_dq))
            dld[:, nq:nq + nv] += k * (St @ (-BJl))
            dld[:, nq + nv:] -= k * np.eye(m)
        ctx.dld_dx = dld
        ctx.dld_du = St @ (-BJl @ minv)
