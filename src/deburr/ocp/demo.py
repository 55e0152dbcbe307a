"""OCP demo: the tool tip seated in ``hole1`` of ``scenario1`` and pressed with f_ref = 30 N.

The tip starts seated at ``hole.seated_tip_center(tip_radius)`` with the tool axis along
``-hole.axis``, at rest, with lambda0 = 0 and the spring anchor at the seated position. One CSQP
solve predicts how the force builds along the horizon.
"""

from __future__ import annotations

import crocoddyl  # noqa: F401  (loads the shared libraries mim_solvers needs)
import mim_solvers
import numpy as np
import pinocchio as pin

from deburr.models.errors import ConfigError
from deburr.models.robot import Q_HOME, RobotModel, build_robot
from deburr.models.scene import frame_from_axis, load_scene
from deburr.ocp.builder import OCPConfig, build_ocp
from deburr.ocp.phases import INSERTION_WEIGHTS


class _IterationPrinter(mim_solvers.CallbackAbstract):
    def __init__(self, log: list):
        mim_solvers.CallbackAbstract.__init__(self)
        self.log = log

    def __call__(self, solver, *args):
        row = {"iter": int(solver.iter), "cost": float(solver.cost), "kkt": float(solver.KKT),
               "qp_iters": int(solver.qp_iters)}
        self.log.append(row)
        print(f"  iter {row['iter']:2d}  cost {row['cost']:12.6f}  KKT {row['kkt']:.3e}  qp_iters {row['qp_iters']}")


def seat_configuration(robot: RobotModel, p_target: np.ndarray, R_target: np.ndarray, q_init=None,
                       iters: int = 200, tol: float = 1e-9) -> np.ndarray:
    """Damped least-squares IK of the tip pose (tip_to_world = (R_target, p_target)) from q_init."""
    model, data, fid = robot.model, robot.model.createData(), robot.tip_frame
    q = np.array(Q_HOME if q_init is None else q_init, dtype=float)
    target = pin.SE3(R_target, p_target)
    for _ in range(iters):
        pin.framesForwardKinematics(model, data, q)
        err = pin.log6(target.actInv(data.oMf[fid])).vector  # tip error in the tip frame
        if np.linalg.norm(err) < tol:
            return q
        J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)
        J = pin.Jlog6(target.actInv(data.oMf[fid])) @ J
        dq = -J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(6), err)
        q = np.clip(q + dq, robot.q_lower, robot.q_upper)
    raise ConfigError(f"no configuration seats the tip at {p_target} (IK residual {np.linalg.norm(err):.2e})")


def run_demo(contact: str = "3d", n_nodes: int = 15, dt: float = 0.02, max_sqp_iters: int = 3,
             f_ref: float = 30.0, verbose: bool = True) -> dict:
    robot = build_robot()
    scene = load_scene("scenario1")
    hole = scene.hole("hole1")
    p_seat = hole.seated_tip_center(robot.tool.tip_radius)
    R_tip = frame_from_axis(-hole.axis)  # tool axis (tip z) along -hole.axis
    q0 = seat_configuration(robot, p_seat, R_tip)
    m = 1 if contact == "1d" else 3
    x0 = np.concatenate([q0, np.zeros(7), np.zeros(m)])
    cfg = OCPConfig(contact=contact, dt=dt, n_nodes=n_nodes, normal=tuple(hole.axis), weights=INSERTION_WEIGHTS,
                    max_sqp_iters=max_sqp_iters)
    ocp = build_ocp(robot, None, cfg, x0)
    ocp.set_references(p_ref=p_seat, R_ref=R_tip, f_ref=f_ref, n=hole.axis, x_ref=x0)
    ocp.set_anchor(p_seat)
    log: list = []
    if verbose:
        print(f"{contact} soft contact, {n_nodes} nodes x {dt * 1e3:.0f} ms, f_ref = {f_ref:.1f} N into {hole.name}")
        ocp.solver.setCallbacks([_IterationPrinter(log)])
    res = ocp.solve(x0)
    ocp.solver.setCallbacks([])
    # timing of repeated cold solves (no printing) and of one problem calc + calcDiff
    times = []
    for _ in range(5):
        times.append(ocp.solve(x0).time_ms)
    calc_ms = ocp.calc_diff_time_ms(res.xs, res.us)
    fn = res.xs[:, 14:14 + m] @ (np.ones(1) if m == 1 else hole.axis)
    if verbose:
        print("predicted normal force along the horizon [N]:")
        print("  " + " ".join(f"{f:5.1f}" for f in fn))
        print(f"solve: {np.median(times):.1f} ms (median of 5, {res.iters} SQP iters, {res.qp_iters} QP iters), "
              f"calc+calcDiff: {calc_ms:.2f} ms, final predicted force {fn[-1]:.2f} N, KKT {res.kkt:.2e}")
    return {
        "contact": contact,
        "solve_ms": float(np.median(times)),
        "solve_ms_all": [float(t) for t in times],
        "calc_diff_ms": float(calc_ms),
        "iters": res.iters,
        "qp_iters": res.qp_iters,
        "kkt": res.kkt,
        "cost": res.cost,
        "iterations": log,
        "force_profile": fn.tolist(),
        "final_force": float(fn[-1]),
        "max_abs_torque": float(np.abs(res.us).max()),
    }


if __name__ == "__main__":  # pragma: no cover
    run_demo("3d")
    run_demo("1d")
