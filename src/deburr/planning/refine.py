"""OCP refinement of a planned joint path into a smooth, dynamically feasible trajectory.

The free-space approach is an OCP built from Crocoddyl's own C++ models (rigid free dynamics
with torque input, semi-implicit Euler), solved by mim_solvers' CSQP with hard constraints:
torque limits (running nodes), joint position/velocity bounds, signed distance d(q) >= eps to the
scene for the pairs that come close along the path (:class:`ResidualCollision`, analytic
gradient from coal's witness points), and the terminal state equal to (q_goal, 0). The cost
tracks the planned path under a minimum-jerk time law and regularises gravity-compensated torque.

The contact phase is the straight insertion along -axis from the pre-contact pose to the seated
tip centre (IK continuation, fixed orientation), the retract is that insertion reversed followed
by the approach reversed in time back to the start configuration (the rest pose): without
friction, rigid-body dynamics are time-reversible (tau(q, -v, a) = tau(q, v, a)), so the reversed
approach needs exactly the torques of the approach and is feasible too.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import crocoddyl
import mim_solvers
import numpy as np
import pinocchio as pin
from scipy.interpolate import CubicHermiteSpline

from deburr.models.geometry import distance_gradient, robot_side, robot_witness
from deburr.models.robot import VELOCITY_LIMIT, RobotModel
from deburr.planning.collision import CollisionChecker

BIG = 1e9  # stands for "no bound"


class RefinementError(RuntimeError):
    """The OCP did not produce a feasible trajectory."""


class ResidualCollision(crocoddyl.ResidualModelAbstract):
    """r_k(q) = d_k(q): signed distance [m] of the chosen robot-scene pairs (order of ``pairs``).

    dr_k/dq = -n_k^T J(p_k), n_k the unit normal from the robot witness point p_k to the scene,
    J(p_k) the world linear Jacobian of p_k attached to its joint."""

    def __init__(self, state: crocoddyl.StateMultibody, nu: int, checker: CollisionChecker, pairs: list[int]):
        crocoddyl.ResidualModelAbstract.__init__(self, state, len(pairs), nu, True, False, False)
        self.checker = checker
        self.pairs = list(pairs)
        gm = checker.gm
        self.sides = [robot_side(gm, idx) for idx in self.pairs]  # (robot geom id, robot_first)

    def createData(self, collector):
        return ResidualCollisionData(self, collector)

    def calc(self, data, x, u=None):
        q = np.asarray(x[: self.state.nq])
        m, gm = self.checker.robot.model, self.checker.gm
        pin.forwardKinematics(m, data.pdata, q)
        pin.updateGeometryPlacements(m, data.pdata, gm, data.gdata)
        data.witness = []
        for k, idx in enumerate(self.pairs):
            res = pin.computeDistance(gm, data.gdata, idx)
            data.r[k] = res.min_distance
            data.witness.append(robot_witness(res, self.sides[k][1]))

    def calcDiff(self, data, x, u=None):
        q = np.asarray(x[: self.state.nq])
        m, gm = self.checker.robot.model, self.checker.gm
        pin.computeJointJacobians(m, data.pdata, q)
        rx = np.zeros((len(self.pairs), self.state.ndx))
        for k, (p, n_out) in enumerate(data.witness):
            jid = gm.geometryObjects[self.sides[k][0]].parentJoint
            rx[k, : self.state.nq] = distance_gradient(m, data.pdata, jid, p, n_out)
        data.Rx[:, :] = rx


class ResidualCollisionData(crocoddyl.ResidualDataAbstract):
    def __init__(self, model: ResidualCollision, collector):
        crocoddyl.ResidualDataAbstract.__init__(self, model, collector)
        self.pdata = model.checker.robot.model.createData()
        self.gdata = pin.GeometryData(model.checker.gm)
        self.witness = []


@dataclass
class RefineConfig:
    n_nodes: int = 50  # shooting nodes of the approach OCP
    min_duration: float = 1.5  # [s]
    max_duration: float = 8.0  # [s]
    speed_fraction: float = 0.4  # peak reference joint speed as a fraction of the velocity limit
    w_track_q: float = 10.0  # tracking weight on q of the planned path
    w_track_v: float = 0.1  # tracking weight on v
    w_ureg: float = 1e-3  # gravity-compensated torque regularisation
    collision_eps: float = 0.01  # [m] hard lower bound on the selected pair distances
    pair_threshold: float = 0.08  # [m] pairs closer than this along the path are constrained
    max_pairs: int = 12
    velocity_fraction: float = 0.9  # velocity bound as a fraction of the libfranka limit
    max_iter: int = 40  # SQP iterations
    max_qp_iters: int = 200
    tol_goal_q: float = 1e-4  # [rad] terminal state equality tolerance
    tol_goal_v: float = 1e-3  # [rad/s]
    insertion_speed: float = 0.02  # [m/s] tip speed of the contact insertion


@dataclass
class Trajectory:
    t: np.ndarray  # (K,) [s]
    q: np.ndarray  # (K, 7) [rad]
    v: np.ndarray  # (K, 7) [rad/s]
    tau: np.ndarray | None = None  # (K-1, 7) [N m], approach only


def min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1] and ds/dtau."""
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5, 30 * tau**2 - 60 * tau**3 + 30 * tau**4


def path_at(path: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Configurations at arc-length fractions s in [0, 1] of a piecewise-linear joint path."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] < 1e-12:
        return np.repeat(path[:1], len(s), axis=0)
    return np.column_stack([np.interp(s * cum[-1], cum, path[:, j]) for j in range(path.shape[1])])


def time_law(path: np.ndarray, cfg: RefineConfig) -> float:
    """Duration [s] so that the min-jerk reference's peak joint speed is speed_fraction * limit."""
    dq = np.sum(np.abs(np.diff(path, axis=0)), axis=0)  # (7,) joint travel along the path [rad]
    t = float(np.max(1.875 * dq / (cfg.speed_fraction * VELOCITY_LIMIT)))  # min-jerk peak speed 1.875 L/T
    return float(np.clip(t, cfg.min_duration, cfg.max_duration))


def select_pairs(checker: CollisionChecker, path: np.ndarray, cfg: RefineConfig) -> list[int]:
    """Pairs whose distance drops below ``pair_threshold`` somewhere along the (densified) path."""
    dense = path_at(path, np.linspace(0.0, 1.0, 4 * cfg.n_nodes))
    dmin = np.min(np.array([checker.distances(q) for q in dense]), axis=0)
    order = np.argsort(dmin)
    return [int(i) for i in order[: cfg.max_pairs] if dmin[i] < cfg.pair_threshold]


def refine_approach(robot: RobotModel, checker: CollisionChecker, path: np.ndarray, v0: np.ndarray | None = None,
                    cfg: RefineConfig | None = None) -> tuple[Trajectory, dict]:
    """Solve the approach OCP initialised from ``path`` (K, 7); returns the knot trajectory and info."""
    cfg = cfg or RefineConfig()
    model = robot.model
    nq, nv = model.nq, model.nv
    path = np.asarray(path, float)
    v0 = np.zeros(nv) if v0 is None else np.asarray(v0, float)
    t0 = time.perf_counter()
    duration = time_law(path, cfg)
    n = cfg.n_nodes
    dt = duration / n
    tk = np.linspace(0.0, duration, n + 1)
    s, ds = min_jerk(tk / duration)
    q_ref = path_at(path, s)
    seg_len = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    v_ref = np.gradient(q_ref, tk, axis=0)
    v_ref[0] = v_ref[-1] = 0.0
    pairs = select_pairs(checker, path, cfg)

    state = crocoddyl.StateMultibody(model)
    actuation = crocoddyl.ActuationModelFull(state)
    nu = actuation.nu
    v_lim = cfg.velocity_fraction * VELOCITY_LIMIT
    x_lo = np.concatenate([robot.q_lower, -v_lim])
    x_hi = np.concatenate([robot.q_upper, v_lim])
    w_track = np.concatenate([np.full(nq, cfg.w_track_q), np.full(nv, cfg.w_track_v)])
    x_goal = np.concatenate([path[-1], np.zeros(nv)])

    def constraints(terminal: bool) -> crocoddyl.ConstraintModelManager:
        cons = crocoddyl.ConstraintModelManager(state, nu)
        cons.addConstraint("x_bounds", crocoddyl.ConstraintModelResidual(
            state, crocoddyl.ResidualModelState(state, np.zeros(state.nx), nu), x_lo, x_hi))
        if pairs:
            cons.addConstraint("collision", crocoddyl.ConstraintModelResidual(
                state, ResidualCollision(state, nu, checker, pairs),
                np.full(len(pairs), cfg.collision_eps), np.full(len(pairs), BIG)))
        if terminal:
            tol = np.concatenate([np.full(nq, cfg.tol_goal_q), np.full(nv, cfg.tol_goal_v)])
            cons.addConstraint("goal", crocoddyl.ConstraintModelResidual(
                state, crocoddyl.ResidualModelState(state, x_goal, nu), -tol, tol))
        else:  # control constraints on running nodes only (CSQP)
            cons.addConstraint("torque", crocoddyl.ConstraintModelResidual(
                state, crocoddyl.ResidualModelControl(state, nu), -robot.torque_limit, robot.torque_limit))
        return cons

    running = []
    for k in range(n):
        costs = crocoddyl.CostModelSum(state, nu)
        xr = np.concatenate([q_ref[k], v_ref[k]])
        costs.addCost("track", crocoddyl.CostModelResidual(
            state, crocoddyl.ActivationModelWeightedQuad(w_track), crocoddyl.ResidualModelState(state, xr, nu)), dt)
        costs.addCost("u_reg", crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelControlGrav(state, nu)),
                      cfg.w_ureg * dt)
        dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs, constraints(False))
        running.append(crocoddyl.IntegratedActionModelEuler(dam, dt))
    tcosts = crocoddyl.CostModelSum(state, nu)
    tcosts.addCost("goal", crocoddyl.CostModelResidual(
        state, crocoddyl.ActivationModelWeightedQuad(w_track), crocoddyl.ResidualModelState(state, x_goal, nu)), 1.0)
    tdam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, tcosts, constraints(True))
    terminal = crocoddyl.IntegratedActionModelEuler(tdam, 0.0)
    x0 = np.concatenate([path[0], v0])
    problem = crocoddyl.ShootingProblem(x0, running, terminal)

    data = model.createData()
    xs_init = [np.concatenate([q_ref[k], v_ref[k]]) for k in range(n + 1)]
    xs_init[0] = x0.copy()
    a_ref = np.gradient(v_ref, tk, axis=0)
    us_init = [pin.rnea(model, data, q_ref[k], v_ref[k], a_ref[k]).copy() for k in range(n)]
    us_init = [np.clip(u, -robot.torque_limit, robot.torque_limit) for u in us_init]
    solver = mim_solvers.SolverCSQP(problem)
    solver.max_qp_iters = cfg.max_qp_iters
    solver.termination_tolerance = 1e-4
    solver.with_callbacks = False
    solver.use_filter_line_search = True
    t_build = time.perf_counter() - t0
    solver.solve(xs_init, us_init, cfg.max_iter, False)
    xs = np.array([np.array(x) for x in solver.xs])
    us = np.array([np.array(u) for u in solver.us])
    info = {
        "duration": duration, "dt": dt, "n_pairs": len(pairs), "iterations": int(solver.iter),
        "kkt": float(solver.KKT), "constraint_norm": float(solver.constraint_norm),
        "build_time": t_build, "solve_time": time.perf_counter() - t0 - t_build, "path_length": seg_len,
    }
    # dynamic consistency: each knot must follow from the previous one and its torque (closed gaps)
    defect = 0.0
    for k, (m_k, d_k) in enumerate(zip(problem.runningModels, problem.runningDatas)):
        m_k.calc(d_k, xs[k], us[k])
        defect = max(defect, float(np.max(np.abs(np.array(d_k.xnext) - xs[k + 1]))))
    info["defect"] = defect
    traj = Trajectory(tk, xs[:, :nq], xs[:, nq:], us)
    problems = check_approach(robot, traj, path[-1], cfg)
    if info["defect"] > 1e-3:
        problems.append(f"dynamics defect {info['defect']:.2e} (state units) between knots and torque rollout")
    if problems:
        raise RefinementError("; ".join(problems) + f" (iterations {info['iterations']}, KKT {info['kkt']:.2e}, "
                              f"constraint norm {info['constraint_norm']:.2e})")
    return traj, info


def check_approach(robot: RobotModel, traj: Trajectory, q_goal: np.ndarray, cfg: RefineConfig) -> list[str]:
    """Problems of an approach trajectory: limits, torque, velocity, terminal state (empty = ok)."""
    out = []
    if not np.all(np.isfinite(traj.q)) or not np.all(np.isfinite(traj.v)):
        return ["non-finite trajectory"]
    tol = 1e-4
    if np.any(traj.q < robot.q_lower - tol) or np.any(traj.q > robot.q_upper + tol):
        out.append("joint limits violated")
    if np.any(np.abs(traj.v) > VELOCITY_LIMIT + 1e-3):
        out.append(f"velocity limit violated (max ratio {np.max(np.abs(traj.v) / VELOCITY_LIMIT):.3f})")
    if traj.tau is not None and np.any(np.abs(traj.tau) > robot.torque_limit + 1e-3):
        out.append(f"torque limit violated (max ratio {np.max(np.abs(traj.tau) / robot.torque_limit):.3f})")
    if np.max(np.abs(traj.q[-1] - q_goal)) > 10 * cfg.tol_goal_q or np.max(np.abs(traj.v[-1])) > 10 * cfg.tol_goal_v:
        out.append(f"terminal state missed (|dq| {np.max(np.abs(traj.q[-1] - q_goal)):.2e} rad, "
                   f"|v| {np.max(np.abs(traj.v[-1])):.2e} rad/s)")
    return out


def resample(traj: Trajectory, n_wp: int) -> tuple[np.ndarray, np.ndarray]:
    """(t (n_wp,), q (n_wp, 7)) at uniform times by cubic Hermite interpolation of the knots."""
    t = np.linspace(traj.t[0], traj.t[-1], n_wp)
    q = CubicHermiteSpline(traj.t, traj.q, traj.v)(t)
    q[0], q[-1] = traj.q[0], traj.q[-1]
    return t, q


def timed_path(path: np.ndarray, duration: float, n_wp: int) -> tuple[np.ndarray, np.ndarray]:
    """A joint path under the min-jerk time law, sampled at n_wp uniform times."""
    t = np.linspace(0.0, duration, n_wp)
    s, _ = min_jerk(t / duration)
    return t, path_at(path, s)
