"""Inverse kinematics of the tool tip from many seeds, to the pre-contact pose of a hole.

Pre-contact pose of a hole (conventions of :mod:`deburr.models.scene`): the tip centre lies on the
hole axis ``standoff`` [m] out of the surface, the tool's +z axis is ``-hole.axis``; the rotation
about the tool axis is free (the tool is axisymmetric), so the IK solves a 5D task (position and
the direction of the tool axis) and every seed may find a different roll.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares

from deburr.eval.metrics import axis_mobility, force_manipulability
from deburr.models.errors import ConfigError
from deburr.models.robot import RobotModel
from deburr.models.scene import Hole, frame_from_axis
from deburr.planning.collision import CollisionChecker


class UnreachableHoleError(ConfigError):
    """No collision-free IK solution within the joint limits reaches the hole."""

    def __init__(self, hole: str, detail: str):
        self.hole = hole
        super().__init__(f"hole '{hole}' is unreachable: {detail}")


def tool_rotation(axis: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """tool_to_world rotation with tool z = -axis, rotated by ``roll`` [rad] about the tool axis."""
    r = frame_from_axis(-np.asarray(axis, float))
    c, s = np.cos(roll), np.sin(roll)
    return r @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def precontact_pose(hole: Hole, standoff: float = 0.03, roll: float = 0.0) -> pin.SE3:
    """tool_to_world target: tip ``standoff`` [m] out of the surface on the axis, tool z = -axis."""
    return pin.SE3(tool_rotation(hole.axis, roll), hole.center + standoff * hole.axis)


TOOL_PREFIX = "tool_"  # robot geometries of the tool (sensor, shaft, tip), axisymmetric about the tool axis


def arm_pairs(checker: CollisionChecker) -> list[int]:
    """Indices of ``checker``'s pairs whose robot side is an arm link, not the tool (whose place the hole fixes)."""
    return [k for k in range(len(checker.gm.collisionPairs)) if not checker.pair_names(k)[0].startswith(TOOL_PREFIX)]
ROT_WEIGHT = 0.1  # [m/rad] weight of the axis error against the position error


def _residual(robot: RobotModel, data: pin.Data, q: np.ndarray, target: pin.SE3, free_roll: bool, jac: bool):
    """Stacked residual [p - p*, w (z - z*)] (+ w (x - x*) without free roll) and its Jacobian."""
    pin.framesForwardKinematics(robot.model, data, q)
    cur = data.oMf[robot.tip_frame]
    cols = [2] if free_roll else [2, 0]
    r = [cur.translation - target.translation]
    r += [ROT_WEIGHT * (cur.rotation[:, c] - target.rotation[:, c]) for c in cols]
    if not jac:
        return np.concatenate(r), None
    pin.computeJointJacobians(robot.model, data, q)
    j6 = pin.getFrameJacobian(robot.model, data, robot.tip_frame, pin.LOCAL_WORLD_ALIGNED)
    rows = [j6[:3]] + [-ROT_WEIGHT * pin.skew(cur.rotation[:, c]) @ j6[3:] for c in cols]
    return np.concatenate(r), np.vstack(rows)


def pose_errors(robot: RobotModel, q: np.ndarray, target: pin.SE3, data: pin.Data | None = None):
    """(position error [m], tool-axis angle error [rad], roll error [rad]) of the tip at q."""
    data = data or robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    cur = data.oMf[robot.tip_frame]
    e_pos = float(np.linalg.norm(cur.translation - target.translation))
    e_axis = float(np.arccos(np.clip(cur.rotation[:, 2] @ target.rotation[:, 2], -1.0, 1.0)))
    e_rot = float(np.linalg.norm(pin.log3(cur.rotation.T @ target.rotation)))
    return e_pos, e_axis, e_rot


def solve_ik(robot: RobotModel, target: pin.SE3, q_init: np.ndarray, free_roll: bool = True,
             max_iter: int = 100, tol_pos: float = 1e-4, tol_rot: float = 1e-3,
             data: pin.Data | None = None) -> tuple[np.ndarray, bool]:
    """Bounded Gauss-Newton (trust-region reflective, scipy) on the tip pose error.

    With ``free_roll`` only the tool axis (z of frame tool_tip) is constrained, not the rotation
    about it. Joint limits are hard bounds. Returns (q, converged) with tolerances ``tol_pos`` [m]
    on the position and ``tol_rot`` [rad] on the axis (and on the full rotation without free roll)."""
    data = data or robot.model.createData()
    lo, hi = robot.q_lower, robot.q_upper
    eps = 1e-9
    q0 = np.clip(np.asarray(q_init, float), lo + eps, hi - eps)
    res = least_squares(
        lambda q: _residual(robot, data, q, target, free_roll, False)[0],
        q0,
        jac=lambda q: _residual(robot, data, q, target, free_roll, True)[1],
        bounds=(lo, hi), method="trf", xtol=1e-10, ftol=1e-12, gtol=1e-10, max_nfev=max_iter,
    )
    q = np.clip(res.x, lo, hi)
    e_pos, e_axis, e_rot = pose_errors(robot, q, target, data)
    ok = e_pos < tol_pos and e_axis < tol_rot and (free_roll or e_rot < tol_rot)
    return q, bool(ok)


def straight_line_ik(robot: RobotModel, q_start: np.ndarray, targets: list[pin.SE3], free_roll: bool = True,
                     data: pin.Data | None = None) -> np.ndarray | None:
    """Follow a sequence of nearby poses by IK continuation; None when a pose is not reached."""
    qs, q = [], np.asarray(q_start, float)
    for tgt in targets:
        q, ok = solve_ik(robot, tgt, q, free_roll=free_roll, max_iter=30, data=data)
        if not ok:
            return None
        qs.append(q.copy())
    return np.array(qs)


@dataclass
class IKSolution:
    q: np.ndarray  # (7,) pre-contact configuration [rad]
    q_seated: np.ndarray  # (7,) configuration with the tip seated in the countersink [rad]
    clearance: float  # [m] smallest robot-scene distance at q
    roll: float  # [rad] roll of the tool about its axis relative to tool_rotation(axis, 0)
    # force authority of the seated posture (see seated_authority)
    mobility: float = float("nan")  # [m/rad] tip mobility along the hole axis at q_seated (the score)
    w_f: float = float("nan")  # [-] the paper's force manipulability at q_seated (smaller = better)
    sigma_min: float = float("nan")  # [m/rad] smallest singular value of the tip Jacobian at q_seated
    # [m] smallest distance of the arm's links (not the tool) to the scene along the insertion, and the
    # (link, scene solid) pair: the tool's capsules lie on the tool axis, placed by the hole alone
    insertion_clearance: float = float("nan")
    insertion_pair: tuple = ("", "")
    # [m] the same over the deburring passes from the seated posture (IK continuation along the timeline's tilt
    # circles; -inf when a pose of them is out of reach)
    pass_clearance: float = float("nan")


def seated_authority(robot: RobotModel, q: np.ndarray, axis: np.ndarray, data: pin.Data | None = None):
    """Force authority of the posture ``q`` on a hole of axis ``axis``: (mobility, w_f, sigma_min).

    The score is the tip's mobility along the hole axis, m_n = 1 / sqrt(n^T (J J^T)^-1 n) [m/rad]
    (:func:`deburr.eval.metrics.axis_mobility`, larger = better), J the (3, 7) linear Jacobian of the
    tip. Chosen by measurement on the workpiece's seated IK postures (4 runs of 513 seeds per hole): the
    far holes' postures are near the reach limit, where the poor direction of J is the arm's extension,
    nearly the hole axis (m_n 0.076-0.093 against 0.37-0.80 m/rad at the other holes, close to the
    smallest singular value). The paper's w_f = 1 / sqrt(det(J J^T)) (:func:`force_manipulability`,
    smaller = better) is a volume: it ranks hole3's postures the wrong way round (over its 161
    postures w_f and m_n correlate at +0.96; the six of lowest w_f have the lowest m_n and put link5
    0.8-2.1 mm from rib_right). The torque-limited force along the axis,
    min_i tau_max_i / |(J^T n)_i|, is 136 N in every posture measured (joint 6, 12 Nm over the wrist
    offset), so it separates none. w_f and sigma_min are returned for the reports."""
    jac = robot.tip_jacobian(q, data)
    return axis_mobility(jac, axis), force_manipulability(jac), float(np.linalg.svd(jac, compute_uv=False).min())


def choose_solution(sols: list[IKSolution], min_clearance: float = 0.0, tolerance: float = 0.0,
                    rng: np.random.Generator | None = None,
                    min_pass_clearance: float = float("-inf")) -> IKSolution | None:
    """The solution of best force authority (largest ``mobility``) among those whose insertion keeps
    the arm's links at least ``min_clearance`` [m] from the scene and whose passes keep them
    ``min_pass_clearance`` [m] from it; when no posture's passes do, the one whose passes come closest (the
    controller then truncates them); None when no insertion keeps ``min_clearance``. (By authority alone the
    choice took holes 4 and 5 to postures 17-28 mm from the base plane instead of 34-46, and their 15 deg
    passes then brought links 5 and 6 down onto it: slips and contacts in Scenario 2.)

    ``tolerance`` [-] > 0 (with ``rng``): one drawn uniformly among the admissible solutions whose
    mobility is within that fraction of the best, for a dataset that needs several postures per hole
    while keeping the poor ones out."""
    ok = [s for s in sols if s.insertion_clearance >= min_clearance]
    if not ok:
        return None
    passing = [s for s in ok if not s.pass_clearance < min_pass_clearance]  # (nan: passes not evaluated)
    ok = passing or [max(ok, key=lambda s: s.pass_clearance)]
    best = max(ok, key=lambda s: s.mobility)
    if tolerance <= 0.0 or rng is None:
        return best
    near = [s for s in ok if s.mobility >= (1.0 - tolerance) * best.mobility]
    return near[int(rng.integers(len(near)))]


@dataclass
class IKReport:
    n_seeds: int
    n_converged: int
    n_in_limits: int
    n_collision_free: int
    n_seatable: int
    n_distinct: int


def pass_poses(hole: Hole, tip_radius: float, rot_seated: np.ndarray, timing=None, n: int = 40) -> list[pin.SE3]:
    """``n`` tip poses along the deburring passes of ``timing`` (default TaskTiming()): the seated tip, the tool
    tilted as the task's timeline tilts it (:meth:`deburr.task.timeline.HoleTask.tilt_rotation`), its roll that of
    ``rot_seated``."""
    from deburr.task.timeline import HoleTask, TaskTiming

    tm = timing or TaskTiming()
    task = HoleTask(hole, tip_radius, np.zeros((2, 7)), np.array([0.0, 1.0]), tm, tool_x=rot_seated[:, 0])
    return [pin.SE3(task.tilt_rotation(x), task.seat) for x in np.linspace(0.0, tm.deburring, n, endpoint=False)]


def insertion_poses(hole: Hole, tip_radius: float, standoff: float, rot: np.ndarray, step: float = 0.005):
    """Poses along the straight insertion from the pre-contact point to the seated tip centre."""
    p0 = hole.center + standoff * hole.axis
    p1 = hole.seated_tip_center(tip_radius)
    n = max(2, int(np.ceil(np.linalg.norm(p1 - p0) / step)) + 1)
    return [pin.SE3(rot, p0 + s * (p1 - p0)) for s in np.linspace(0.0, 1.0, n)]


def ik_many(robot: RobotModel, checker: CollisionChecker, hole: Hole, n_seeds: int = 64, standoff: float = 0.03,
            rng: np.random.Generator | None = None, extra_seeds: list[np.ndarray] | None = None,
            dedup_dist: float = 0.3, contact_margin: float = 0.0) -> tuple[list[IKSolution], IKReport]:
    """Collision-free pre-contact IK solutions of ``hole`` from ``n_seeds`` seeds, deduplicated.

    Seeds are uniform in the joint limits (plus ``extra_seeds``, e.g. the start configuration).
    A solution is kept when it converged, lies within the joint limits, is valid for ``checker``
    (margin included) and the straight insertion to the seated tip is reachable and at least
    ``contact_margin`` [m] from the scene (tip-plate pairs are not checked). Solutions closer than
    ``dedup_dist`` [rad] (joint-space norm) to a kept one are dropped. Each solution carries the
    force authority of its seated posture (:func:`seated_authority`) and the clearance of its
    insertion (the arm's links, the part that depends on the posture), for :func:`choose_solution`. Raises
    :class:`UnreachableHoleError` naming the hole when none is left."""
    rng = rng or np.random.default_rng(0)
    data = robot.model.createData()
    lo, hi = robot.q_lower, robot.q_upper
    seeds = list(extra_seeds or []) + [rng.uniform(lo, hi) for _ in range(n_seeds)]
    target = precontact_pose(hole, standoff)
    z_rot0 = target.rotation
    rep = IKReport(len(seeds), 0, 0, 0, 0, 0)
    arm = arm_pairs(checker)
    sols: list[IKSolution] = []
    for seed in seeds:
        q, ok = solve_ik(robot, target, seed, free_roll=True, data=data)
        if not ok:
            continue
        rep.n_converged += 1
        if not checker.in_limits(q):
            continue
        rep.n_in_limits += 1
        if checker.collides(q):
            continue
        rep.n_collision_free += 1
        if any(np.linalg.norm(q - s.q) < dedup_dist for s in sols):
            continue
        rot = robot.tip_pose(q, data).rotation
        path = straight_line_ik(robot, q, insertion_poses(hole, robot.tool.tip_radius, standoff, rot), False, data)
        if path is None or not all(checker.in_limits(p) for p in path):
            continue
        d_path = np.array([checker.distances(p) for p in path])  # (n_poses, n_pairs)
        if d_path.min() < contact_margin:
            continue
        d_arm = d_path[:, arm].min(axis=0)
        k_ins = arm[int(np.argmin(d_arm))]
        d_ins, pair_ins = float(d_arm.min()), checker.pair_names(k_ins)
        rep.n_seatable += 1
        x0 = z_rot0[:, 0]
        roll = float(np.arctan2(rot[:, 0] @ z_rot0[:, 1], rot[:, 0] @ x0))
        mob, w_f, s_min = seated_authority(robot, path[-1], hole.axis, data)
        sweep = straight_line_ik(robot, path[-1], pass_poses(hole, robot.tool.tip_radius, robot.tip_pose(path[-1], data).rotation),
                                 False, data)
        d_pass = -np.inf if sweep is None else float(np.array([checker.distances(p) for p in sweep])[:, arm].min())
        sols.append(IKSolution(q, path[-1], checker.min_distance(q)[0], roll, mob, w_f, s_min, d_ins, pair_ins, d_pass))
    rep.n_distinct = len(sols)
    if not sols:
        raise UnreachableHoleError(
            hole.name,
            f"of {rep.n_seeds} IK seeds {rep.n_converged} converged to the pre-contact pose "
            f"(tip {standoff} m out on the axis, tool z = -axis), {rep.n_in_limits} within joint limits, "
            f"{rep.n_collision_free} collision-free (margin {checker.margin} m), {rep.n_seatable} could insert "
            f"to the seated position; hole centre {np.round(hole.center, 4).tolist()} at "
            f"{np.linalg.norm(hole.center[:2]):.3f} m from the base z axis",
        )
    return sols, rep
