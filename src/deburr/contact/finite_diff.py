"""Slow, obvious central finite differences: the reference the analytic derivatives are held to.

The state of the soft-contact models is Euclidean (revolute joints only), so plain central
differences in x and u are the manifold differences.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from deburr.contact.action import SoftContactActionModel
from deburr.contact.soft import SoftContactDynamics


def central_jacobian(fun, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """d fun / d x by central differences, shape (len(fun(x)), len(x))."""
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((np.atleast_1d(fun(x + e)) - np.atleast_1d(fun(x - e))) / (2 * h))
    return np.array(cols).T


def rotated_frame_model(model: pin.Model, frame: str, rpy=(0.3, -0.5, np.pi / 4), name: str = "rotated_tip"):
    """A copy of ``model`` with an extra frame at ``frame``'s origin, rotated by ``rpy`` [rad] w.r.t. it.

    The contact derivatives must not depend on whether the contact frame is rotated relative to its
    joint (a known error of the reference code); tests run the models on this frame."""
    model = model.copy()
    fr = model.frames[model.getFrameId(frame)]
    rot = pin.SE3(fr.placement.rotation @ pin.rpy.rpyToMatrix(*rpy), fr.placement.translation.copy())
    model.addFrame(pin.Frame(name, fr.parentJoint, fr.parentFrame, rot, pin.FrameType.OP_FRAME))
    return model


def dynamics_errors(dyn: SoftContactDynamics, x: np.ndarray, u: np.ndarray, h: float = 1e-6) -> dict:
    """Max abs error of the analytic d(a, lambda_dot)/d(x, u) against central differences."""
    ctx = dyn.create_context()
    dyn.calc(ctx, x, u)
    dyn.calc_diff(ctx)

    def f(xx, uu):
        c = dyn.create_context()
        dyn.calc(c, xx, uu)
        return np.concatenate([c.a, c.lamdot])

    Ax = central_jacobian(lambda xx: f(xx, u), x, h)
    Au = central_jacobian(lambda uu: f(x, uu), u, h)
    nv = dyn.nv
    return {
        "da_dx": float(np.abs(ctx.da_dx - Ax[:nv]).max()),
        "da_du": float(np.abs(ctx.da_du - Au[:nv]).max()),
        "dlambda_dot_dx": float(np.abs(ctx.dld_dx - Ax[nv:]).max()),
        "dlambda_dot_du": float(np.abs(ctx.dld_du - Au[nv:]).max()),
        "scale": float(max(np.abs(Ax).max(), np.abs(Au).max())),
    }


def action_errors(model: SoftContactActionModel, x: np.ndarray, u: np.ndarray | None, h: float = 1e-6) -> dict:
    """Max abs errors of Fx, Fu, Lx, Lu, Gx, Gu (and Lxx/Luu/Lxu against the Gauss-Newton product of
    finite-difference residual Jacobians, weighted by dt * w on a running node and by w on the
    terminal one) of one action model at (x, u)."""
    terminal = u is None
    data = model.createData()

    def run(xx, uu):
        d = model.createData()
        if terminal:
            model.calc(d, xx)
        else:
            model.calc(d, xx, uu)
        r = [np.zeros(t.nr) if rr is None else np.asarray(rr) for t, rr in zip(model.costs, d.r_terms)]
        return (np.array(d.xnext).copy(), float(d.cost), np.array(d.g).copy() if model.ng else np.zeros(0),
                np.concatenate(r) if r else np.zeros(0))

    if terminal:
        model.calc(data, x)
        model.calcDiff(data, x)
    else:
        model.calc(data, x, u)
        model.calcDiff(data, x, u)
    out = {}
    Fx_n = central_jacobian(lambda xx: run(xx, u)[0], x, h)
    Lx_n = central_jacobian(lambda xx: run(xx, u)[1], x, h).reshape(-1)
    Rx_n = central_jacobian(lambda xx: run(xx, u)[3], x, h)
    w = np.concatenate([t.weight for t in model.costs]) if model.costs else np.zeros(0)
    if not terminal:
        w = model.dt * w  # a running node's cost is integrated over its duration
    out["Lx"] = float(np.abs(np.array(data.Lx) - Lx_n).max())
    out["Lxx_gn"] = float(np.abs(np.array(data.Lxx) - Rx_n.T @ (w[:, None] * Rx_n)).max())
    if not terminal:
        out["Fx"] = float(np.abs(np.array(data.Fx) - Fx_n).max())
        Fu_n = central_jacobian(lambda uu: run(x, uu)[0], u, h)
        Lu_n = central_jacobian(lambda uu: run(x, uu)[1], u, h).reshape(-1)
        Ru_n = central_jacobian(lambda uu: run(x, uu)[3], u, h)
        out["Fu"] = float(np.abs(np.array(data.Fu) - Fu_n).max())
        out["Lu"] = float(np.abs(np.array(data.Lu) - Lu_n).max())
        out["Luu_gn"] = float(np.abs(np.array(data.Luu) - Ru_n.T @ (w[:, None] * Ru_n)).max())
        out["Lxu_gn"] = float(np.abs(np.array(data.Lxu) - Rx_n.T @ (w[:, None] * Ru_n)).max())
    if model.ng:
        Gx_n = central_jacobian(lambda xx: run(xx, u)[2], x, h)
        out["Gx"] = float(np.abs(np.array(data.Gx) - Gx_n).max())
        if not terminal:
            Gu_n = central_jacobian(lambda uu: run(x, uu)[2], u, h)
            out["Gu"] = float(np.abs(np.array(data.Gu) - Gu_n).max())
    return out
