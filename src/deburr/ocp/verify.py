"""``deburr verify``: every hand-written derivative against central finite differences, and the
Pinocchio model against the MuJoCo world (mass matrix, gravity torque, tip pose).

Each check is a dict ``{name, max_abs_err, tol, ok}``; :func:`verify_main` prints the table, writes
it as JSON when asked and returns 0 when every check passes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pinocchio as pin

from deburr.contact.action import SoftContactActionModel
from deburr.contact.finite_diff import action_errors, central_jacobian, dynamics_errors, rotated_frame_model
from deburr.contact.soft import ContactParams, SoftContactDynamics
from deburr.models.geometry import build_collision_model
from deburr.models.robot import Q_HOME, build_robot
from deburr.models.scene import parse_scene
from deburr.ocp.constraints import (CollisionConstraint, FrictionConeConstraint, JointLimitConstraint,
                                    TorqueLimitConstraint, friction_pyramid)
from deburr.ocp.residuals import (
    ForceRateResidual,
    GravityControlResidual,
    NormalForceResidual,
    OrientationResidual,
    StateResidual,
    TangentialForceResidual,
    TipPositionResidual,
)

N_SAMPLES = 3

# A scene with one solid of every kind, far enough from random arm configurations for smooth distances.
CHECK_SCENE = {
    "name": "verify",
    "table": {"height": -0.3, "center": [0.5, 0.0], "size": [0.8, 1.0], "thickness": 0.05},
    "holes": [{"name": "h1", "center": [0.5, 0.0, -0.3], "axis": [0, 0, 1]}],
    "obstacles": [
        {"type": "plane", "name": "wall", "point": [0.0, 0.0, 1.4], "normal": [0.1, 0.0, -1.0]},
        {"type": "box", "name": "rib", "center": [0.0, 0.7, 0.4], "size": [0.2, 0.1, 0.3], "rpy": [0.2, 0.1, 0.4]},
        {"type": "capsule", "name": "bar", "p0": [-0.6, -0.5, 0.2], "p1": [-0.6, 0.5, 0.3], "radius": 0.03},
    ],
}
CHECK_PAIRS = [("link5", "wall"), ("link4", "rib"), ("link7", "table"), ("tool_shaft", "bar")]


def _row(name: str, err: float, tol: float) -> dict:
    err = float(err)
    return {"name": name, "max_abs_err": err, "tol": float(tol), "ok": bool(np.isfinite(err) and err <= tol)}


def _sample(rng, m):
    x = np.concatenate([Q_HOME + rng.normal(0, 0.3, 7), rng.normal(0, 1, 7), rng.normal(0, 20, m)])
    return x, rng.normal(0, 5, 7)


def _dyn(model, kind, kappa, frame="rotated_tip"):
    params = ContactParams(kind=kind, kappa=kappa, normal=(0.0, 0.6, 0.8), frame=frame,
                           stiffness=(1000.0, 3000.0, 6000.0), damping=(80.0, 100.0, 120.0))
    return SoftContactDynamics(model, params, anchor=np.array([0.5, 0.0, 0.3]))


def _residuals(dyn, rng):
    out = [TipPositionResidual(dyn, 1.0, rng.normal(0, 0.3, 3)),
           OrientationResidual(dyn, 1.0, pin.rpy.rpyToMatrix(*rng.normal(0, 1, 3))),
           NormalForceResidual(dyn, 1.0, f_ref=30.0), StateResidual(dyn, 1.0, rng.normal(0, 1, dyn.nx)),
           GravityControlResidual(dyn, 1.0),
           ForceRateResidual(dyn, 1e-3)]  # lambda_dot is O(1e4) N/s at these samples: a weight of its scale
    if dyn.m == 3:
        out.append(TangentialForceResidual(dyn, 1.0))
    return out


def _ctx(dyn, term, x, u):
    ctx = dyn.create_context()
    if hasattr(term, "prepare_context"):
        term.prepare_context(ctx)
    dyn.calc(ctx, x, u)
    if isinstance(term, ForceRateResidual):  # its Jacobians are the dynamics' own
        dyn.calc_diff(ctx)
    return ctx


def pyramid_excess(rng, n_dirs: int = 20, n_forces: int = 2000, mu: float = 0.48, faces: int = 8) -> float:
    """Largest |f_perp| / f_par - mu over random forces inside the pyramid ``A f <= 0`` (random axes): <= 0 for an
    inner approximation (its vertices lie on the round cone)."""
    worst = -np.inf
    for _ in range(n_dirs):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        A = friction_pyramid(n, mu, faces)
        f = rng.normal(size=(n_forces, 3)) * [1.0, 1.0, 1.0] + 2.0 * n  # around the axis
        inside = np.all(f @ A.T <= 0.0, axis=1)
        par = f[inside] @ n
        perp = np.linalg.norm(f[inside] - par[:, None] * n[None, :], axis=1)
        if inside.any():
            worst = max(worst, float(np.max(perp / par - mu)))
    return max(worst, 0.0)


def derivative_checks(seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    robot = build_robot()
    model = rotated_frame_model(robot.model, "tool_tip")
    cm = build_collision_model(robot, parse_scene(CHECK_SCENE, "verify scene"))
    rows = []
    # continuous dynamics
    for kind in ("1d", "3d"):
        for kappa in (0.0, 5.0):
            dyn = _dyn(model, kind, kappa)
            worst = 0.0
            for _ in range(N_SAMPLES):
                x, u = _sample(rng, dyn.m)
                e = dynamics_errors(dyn, x, u)
                worst = max(worst, e["da_dx"], e["da_du"], e["dlambda_dot_dx"], e["dlambda_dot_du"])
            rows.append(_row(f"dynamics {kind} kappa={kappa:g} (rotated frame)", worst, 1e-4))
    # residuals, each separately
    for kind in ("1d", "3d"):
        dyn = _dyn(model, kind, 2.0)
        worst: dict[str, float] = {}
        for _ in range(N_SAMPLES):
            x, u = _sample(rng, dyn.m)
            for term in _residuals(dyn, rng):
                ctx = _ctx(dyn, term, x, u)
                Rx, Ru = term.calc_diff(ctx)
                err = np.abs(Rx - central_jacobian(lambda xx: term.calc(_ctx(dyn, term, xx, u)), x)).max()
                if term.uses_control:
                    num_u = central_jacobian(lambda uu: term.calc(_ctx(dyn, term, x, uu)), u)
                    err = max(err, np.abs(Ru - num_u).max())
                worst[term.name] = max(worst.get(term.name, 0.0), float(err))
        for name, err in worst.items():
            # the force rate's Jacobians are the dynamics' own (entries up to ~1e5): the dynamics' tolerance
            rows.append(_row(f"residual {name} {kind}", err, 1e-4 if name == "force_rate" else 1e-6))
    # collision constraint, away from contact
    dyn = _dyn(model, "3d", 0.0)
    con = CollisionConstraint(dyn, cm, CHECK_PAIRS, eps=0.01)
    worst, done = 0.0, 0
    while done < N_SAMPLES:
        x, u = _sample(rng, 3)
        ctx = _ctx(dyn, con, x, u)
        if np.min(con.calc(ctx)) < 0.02:
            continue
        Gx, _ = con.calc_diff(ctx)
        num = central_jacobian(lambda xx: con.calc(_ctx(dyn, con, xx, u)), x, h=1e-7)
        worst = max(worst, float(np.abs(Gx - num).max()))
        done += 1
    rows.append(_row("collision distance gradient (plane, box, capsule)", worst, 1e-5))
    # the whole-body constraint's slots: assigned pairs (one of them changed between samples), empty slots
    # zero rows
    con = CollisionConstraint(dyn, cm, (), eps=0.01, n_slots=4)
    idx = [cm.pair_index(a, b) for a, b in CHECK_PAIRS]
    worst, done = 0.0, 0
    while done < N_SAMPLES:
        con.set_slots([idx[done % 4], None, idx[(done + 1) % 4], idx[(done + 2) % 4]])
        x, u = _sample(rng, 3)
        ctx = _ctx(dyn, con, x, u)
        g = con.calc(ctx)
        if np.min(g[[0, 2, 3]]) < 0.02:
            continue
        Gx, _ = con.calc_diff(ctx)
        num = central_jacobian(lambda xx: con.calc(_ctx(dyn, con, xx, u)), x, h=1e-7)
        err = float(np.abs(Gx - num).max())
        empty = float(abs(g[1]) + np.abs(Gx[1]).max())  # an empty slot is a zero row
        worst = max(worst, err, empty if con.lb[1] <= -1e9 else float("inf"))
        done += 1
    rows.append(_row("collision slot gradient (assigned and empty slots)", worst, 1e-5))
    # friction cone: Jacobian of the pyramid rows, and the pyramid inside the round cone (inner approximation)
    dyn = _dyn(model, "3d", 0.0)
    con = FrictionConeConstraint(dyn, 0.48, faces=8)
    worst = 0.0
    for _ in range(N_SAMPLES):
        x, u = _sample(rng, 3)
        ctx = _ctx(dyn, con, x, u)
        Gx, _ = con.calc_diff(ctx)
        num = central_jacobian(lambda xx: con.calc(_ctx(dyn, con, xx, u)), x)
        worst = max(worst, float(np.abs(Gx - num).max()))
    rows.append(_row("friction cone rows A lambda (8-face pyramid)", worst, 1e-6))
    rows.append(_row("friction pyramid inside the round cone (max excess [-])", pyramid_excess(rng), 1e-12))
    # full action models
    for kind in ("1d", "3d"):
        for kappa in (0.0, 5.0):
            dyn = _dyn(model, kind, kappa)
            for terminal in (False, True):
                terms = [t for t in _residuals(dyn, rng) if not (terminal and t.uses_control)]
                cons = [JointLimitConstraint(dyn, robot.q_lower, robot.q_upper),
                        CollisionConstraint(dyn, cm, CHECK_PAIRS[:2])]
                if kind == "3d":
                    cons.append(FrictionConeConstraint(dyn, 0.48))
                if not terminal:
                    cons.insert(0, TorqueLimitConstraint(dyn, robot.torque_limit))
                am = SoftContactActionModel(dyn, 0.02, terms, cons, terminal=terminal)
                worst_f, worst_l = 0.0, 0.0
                for _ in range(N_SAMPLES):
                    x, u = _sample(rng, dyn.m)
                    e = action_errors(am, x, None if terminal else u)
                    worst_f = max([worst_f] + [v for k, v in e.items() if not k.startswith("L")])
                    worst_l = max([worst_l] + [v for k, v in e.items() if k.startswith("L")])
                tag = f"action {kind} kappa={kappa:g} {'terminal' if terminal else 'running'}"
                if not terminal:
                    rows.append(_row(f"{tag}: Fx Fu Gx Gu", worst_f, 1e-5))
                else:
                    rows.append(_row(f"{tag}: Gx", worst_f, 1e-5))
                rows.append(_row(f"{tag}: Lx Lu, Gauss-Newton Lxx Lxu Luu", worst_l, 1e-4))
    return rows


def mujoco_checks(seed: int = 0, n: int = 10) -> list[dict]:
    import mujoco

    from deburr.models.mujoco_world import WorldParams, build_mujoco

    robot = build_robot()
    params = WorldParams(armature=(0.0,) * 7, joint_damping=(0.0,) * 7, joint_frictionloss=(0.0,) * 7)
    m = build_mujoco(robot, None, params)
    d = mujoco.MjData(m)
    pdata = robot.model.createData()
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip_site")
    rng = np.random.default_rng(seed)
    err_m = err_g = err_p = err_r = 0.0
    for _ in range(n):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        d.qpos[:] = q
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        mj_mass = np.zeros((7, 7))
        mujoco.mj_fullM(m, d, mj_mass)
        pm = pin.crba(robot.model, pdata, q)
        pm = np.triu(pm) + np.triu(pm, 1).T
        err_m = max(err_m, float(np.abs(mj_mass - pm).max()))
        err_g = max(err_g, float(np.abs(d.qfrc_bias - pin.computeGeneralizedGravity(robot.model, pdata, q)).max()))
        pin.framesForwardKinematics(robot.model, pdata, q)
        err_p = max(err_p, float(np.abs(d.site_xpos[site] - pdata.oMf[robot.tip_frame].translation).max()))
        err_r = max(err_r, float(np.abs(d.site_xmat[site].reshape(3, 3) - pdata.oMf[robot.tip_frame].rotation).max()))
    return [_row("pinocchio vs mujoco: mass matrix [kg m^2]", err_m, 1e-9),
            _row("pinocchio vs mujoco: gravity torque [N m]", err_g, 1e-8),
            _row("pinocchio vs mujoco: tip position [m]", err_p, 1e-10),
            _row("pinocchio vs mujoco: tip rotation [-]", err_r, 1e-10)]


def run_checks(seed: int = 0) -> list[dict]:
    return derivative_checks(seed) + mujoco_checks(seed)


def print_table(results: list[dict]) -> None:
    width = max(len(r["name"]) for r in results)
    print(f"{'check':<{width}}  {'max abs err':>12}  {'tol':>9}  ok")
    for r in results:
        print(f"{r['name']:<{width}}  {r['max_abs_err']:12.3e}  {r['tol']:9.1e}  {'yes' if r['ok'] else 'NO'}")
    bad = sum(not r["ok"] for r in results)
    print(f"{len(results) - bad}/{len(results)} checks passed")


def verify_main(json_path: str | None = None, seed: int = 0) -> int:
    results = run_checks(seed)
    print_table(results)
    if json_path:
        Path(json_path).write_text(json.dumps(results, indent=2))
    return 0 if all(r["ok"] for r in results) else 1
