"""The deburring passes a posture can make with the arm clear of the scene: the tilt of each circular pass, truncated
where the nominal tilt would take a link into its margin (paper, Scenario 2: "the avoidance constraint truncated the
path").

Near the workpiece's base plane and ribs, the nominal 15 deg circle of some holes is out of reach for this arm and
tool with the links kept clear (README, "Why Scenario 2's short horizon lost the arm in contact", causes 7-8). Left
to the MPC's hard constraint alone, the orientation cost presses the arm against the constraint for the whole pass,
and a 30 ms horizon cannot see the way round: slips of 0.55-0.75 s at holes 2 and 3 (0.07-0.14 s with the planned
truncation). :func:`plan_passes` plans the truncation instead: at each azimuth of each pass, the largest tilt up to
the nominal one that an IK posture reaches with the arm's links at least ``margin`` from the scene, the null space
of the 7-joint arm used for clearance (the tilt is one more unknown of the IK, with a weak pull towards the nominal
value; the clearance and the pose are strong terms). The timeline (:class:`deburr.task.timeline.HoleTask`,
``tilt_limit_deg``) takes the smaller of that and the nominal tilt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares

from deburr.models.robot import RobotModel
from deburr.models.scene import Hole
from deburr.planning.collision import CollisionChecker
from deburr.planning.ik import arm_pairs, insertion_poses, solve_ik, straight_line_ik

POS_SCALE = 5e-4  # [m] pose residual unit: 0.5 mm of tip position ...
AXIS_SCALE = 5e-3  # [-] ... 5 mrad of rotation-matrix column ...
CLEAR_SCALE = 5e-4  # [m] ... 0.5 mm of clearance below the target weigh as much as ...
TILT_SCALE = math.radians(15.0)  # [rad] ... the whole nominal tilt: tilt is given up before pose or clearance
POSE_TOL = 1e-3  # [m] a planned posture is accepted with its tip within this of the seat ...
AXIS_TOL = math.radians(1.0)  # [rad] ... and its tool rotation within this of the planned one
CLEAR_TOL = 5e-4  # [m] ... and its links at most this inside ``margin``
# Dexterity: the smallest singular value of the (6, 7) tip Jacobian (world axes; linear rows [m/rad], angular [1]).
# Left to the IK continuation, the 15 deg pass of holes 2-4 of the workpiece went through a wrist near-singularity
# (0.000-0.014, against 0.055-0.175 seated): the MPC's tool then lagged its reference by up to 14 deg, caught up at
# 1.6 rad/s and bounced the tip off its seat (Scenario 2, hole 3). A posture below DEXTERITY_MIN is penalised, a
# deficit of DEXTERITY_SCALE weighing as much as the whole nominal tilt: the tilt is given up before the dexterity.
# Scenario 2, ideal timing, with the joint path as the contact phases' reference (MPCSettings.contact_posture 50):
# 0.04: 4/5 (hole 3's path asks 1.5-2 rad/s of the wrist near 0.04, and the tip slipped); 0.05: 3/5; 0.06: 5/5, no
# slip, fastest joint 0.68 of its limit (holes 2 and 3 then tilt 4.6-8.3 deg on average instead of 7.5-15).
DEXTERITY_MIN = 0.06
DEXTERITY_SCALE = 0.01
# [rad] Redundancy of the joint path (the postures at the planned tilts): a weak pull of every posture towards the
# seated one, this far from it weighing as much as 0.5 mm of tip position. It makes the posture a function of the
# tool's pose alone, so the joint path closes at the end of each circle; continued from the previous azimuth without
# it, the arm came back round 0.3 rad away in the null space and the joint reference jumped there. (In the search for
# the tilt it is left out: there it traded the tilt for posture, 2-3.5 deg instead of 7.5 at hole 2.)
POSTURE_SCALE = 2.0


@dataclass
class PassPlan:
    """The planned passes of one hole from one seated posture."""

    azimuth: np.ndarray  # (M,) [rad] evenly spaced over [0, 2 pi), from the task's e1 towards e2
    tilt_deg: np.ndarray  # (passes, M) planned tilt [deg] (at most the nominal one)
    nominal_deg: np.ndarray  # (passes,) the nominal tilts
    q: np.ndarray  # (passes, M, 7) the postures at the planned tilt_deg: the joint path of the passes
    q_seated: np.ndarray  # (7,) the seated posture the passes start from (tool upright, as clear as the null space lets)
    clearance: np.ndarray  # (passes, M) [m] the arm links' smallest distance to the scene at q
    dexterity: np.ndarray  # (passes, M) [-] the smallest singular value of the tip Jacobian at q (see DEXTERITY_MIN)
    margin: float  # [m] the clearance kept: the asked margin, or less where the seated posture itself has less

    @property
    def truncated(self) -> np.ndarray:
        """(passes,) share of the azimuths at which a pass is below its nominal tilt by more than 0.1 deg."""
        return (self.tilt_deg < self.nominal_deg[:, None] - 0.1).mean(axis=1)


def seated_posture(robot: RobotModel, hole: Hole, q_precontact: np.ndarray, standoff: float) -> np.ndarray | None:
    """The configuration with the tip seated in ``hole``, reached from the pre-contact configuration ``q_precontact``
    (tip ``standoff`` [m] out on the axis) by the straight insertion (IK continuation, tool rotation kept), or, when
    that continuation fails (a reference that ends near, not at, the pre-contact pose), by one IK solve to the seated
    pose from it; None when neither reaches it."""
    rot = robot.tip_pose(q_precontact).rotation
    path = straight_line_ik(robot, q_precontact, insertion_poses(hole, robot.tool.tip_radius, standoff, rot), False)
    if path is not None:
        return path[-1]
    q, ok = solve_ik(robot, pin.SE3(rot, hole.seated_tip_center(robot.tool.tip_radius)), q_precontact, free_roll=False)
    return q if ok else None


def dexterity(robot: RobotModel, q: np.ndarray, data=None) -> float:
    """The smallest singular value of the (6, 7) tip Jacobian at ``q`` (world axes): how far the posture is from a
    configuration where some tool motion needs unbounded joint speed (see DEXTERITY_MIN)."""
    return float(np.linalg.svd(robot.tip_jacobian(q, data, angular=True), compute_uv=False)[-1])


def _smooth_limit(tilt: np.ndarray, erode: int, average: int) -> np.ndarray:
    """A periodic lower envelope of ``tilt`` (M,): the minimum over +-``erode`` samples (the reference lowers
    its tilt before it reaches the place that needs it), then a moving average over +-``average`` samples."""
    m = tilt.shape[0]
    idx = np.arange(m)
    low = np.min([tilt[(idx + d) % m] for d in range(-erode, erode + 1)], axis=0)
    return np.mean([low[(idx + d) % m] for d in range(-average, average + 1)], axis=0)


def plan_passes(robot: RobotModel, checker: CollisionChecker, hole: Hole, q_seated: np.ndarray, timing=None,
                margin: float = 0.007, n_azimuth: int = 48, tool_x: np.ndarray | None = None,
                smooth_deg: float = 15.0, joint_path: bool = True) -> PassPlan:
    """Plan the passes of ``timing`` (default TaskTiming()) from the seated posture ``q_seated`` of ``hole``.

    ``checker``'s collision model is the controller's (capsules); the arm's links (not the tool, whose place
    the hole fixes) are kept ``margin`` [m] clear. Azimuths are followed in order (IK continuation), pass after
    pass. The tool's rotation about its axis is that of ``tool_x`` (default: the seated posture's), as the
    timeline sets it. ``smooth_deg``: the planned tilt is lowered ``smooth_deg`` of azimuth ahead of where it must
    be and averaged over as much (:func:`_smooth_limit`), so that the reference changes slowly. ``joint_path``: the
    postures keep the dexterity floor DEXTERITY_MIN and ``q`` is the joint path at the planned tilts (for a controller
    that tracks it); False: the tilts planned for clearance alone, ``q`` the postures found at the unsmoothed tilts."""
    from deburr.task.timeline import HoleTask, TaskTiming

    dexterity_min = DEXTERITY_MIN if joint_path else 0.0

    tm = timing or TaskTiming()
    data = robot.model.createData()
    q_seated = np.asarray(q_seated, dtype=float)
    if tool_x is None:
        tool_x = robot.tip_pose(q_seated, data).rotation[:, 0]
    task = HoleTask(hole, robot.tool.tip_radius, np.zeros((2, 7)), np.array([0.0, 1.0]), tm, tool_x=tool_x)
    arm = np.array(arm_pairs(checker))
    lo, hi = robot.q_lower, robot.q_upper
    frame = robot.tip_frame

    def residual(z: np.ndarray, phi: float, nominal: float, need: float, home: np.ndarray | None = None,
                 fixed_tilt: float = 0.0) -> np.ndarray:
        """z: the posture, and the tilt as an eighth unknown (pulled towards ``nominal``); or the posture alone, at
        ``fixed_tilt``; ``home``: the posture the null space is pulled towards (POSTURE_SCALE), None: no pull."""
        q, tilt = z[:7], (z[7] if z.shape[0] > 7 else fixed_tilt)
        if dexterity_min > 0.0:
            dex = [max(0.0, dexterity_min - dexterity(robot, q, data)) / DEXTERITY_SCALE]  # (places the frames too)
        else:  # the residual of the clearance-only plan, exactly
            pin.framesForwardKinematics(robot.model, data, q)
            dex = []
        cur = data.oMf[frame]
        R = task.tilted(tilt, phi)
        d = checker.distances(q)[arm]
        return np.concatenate([
            (cur.translation - task.seat) / POS_SCALE,
            (cur.rotation[:, 2] - R[:, 2]) / AXIS_SCALE, (cur.rotation[:, 0] - R[:, 0]) / AXIS_SCALE,
            np.maximum(0.0, need - d) / CLEAR_SCALE,
            dex,
            (q - home) / POSTURE_SCALE if home is not None else [],
            [(nominal - tilt) / TILT_SCALE if z.shape[0] > 7 else 0.0],
        ])

    def accepted(q: np.ndarray, tilt: float, phi: float, need: float) -> tuple[bool, float]:
        pin.framesForwardKinematics(robot.model, data, q)
        cur = data.oMf[frame]
        e_rot = float(np.linalg.norm(pin.log3(cur.rotation.T @ task.tilted(tilt, phi))))
        d = float(checker.distances(q)[arm].min())
        return bool(np.linalg.norm(cur.translation - task.seat) < POSE_TOL and e_rot < AXIS_TOL
                    and d >= need - CLEAR_TOL), d

    # The seated posture made as clear as the null space allows (tilt 0). Where even that stays inside the margin
    # (hole 1 of the workpiece sits between two ribs), the passes must keep that clearance instead.
    res = least_squares(residual, np.clip(q_seated, lo + 1e-9, hi - 1e-9), args=(0.0, 0.0, margin),
                        bounds=(lo, hi), method="trf", diff_step=1e-6, xtol=1e-8, ftol=1e-10, max_nfev=100)
    ok0, d0 = accepted(np.clip(res.x, lo, hi), 0.0, 0.0, -np.inf)
    q_start = np.clip(res.x, lo, hi) if ok0 else q_seated
    if not ok0:
        d0 = float(checker.distances(q_seated)[arm].min())
    need = min(margin, d0)  # [m] the clearance every planned posture keeps
    azimuth = np.linspace(0.0, 2.0 * math.pi, n_azimuth, endpoint=False)
    nominal = np.asarray(tm.tilts_deg, dtype=float)
    P = len(nominal)
    tilts, qs, clear = np.zeros((P, n_azimuth)), np.zeros((P, n_azimuth, 7)), np.zeros((P, n_azimuth))
    q_prev, tilt_prev = q_start.copy(), 0.0
    for k in range(P):
        nom = math.radians(nominal[k])
        for j, phi in enumerate(azimuth):
            z0 = np.concatenate([np.clip(q_prev, lo + 1e-9, hi - 1e-9), [min(max(tilt_prev, 0.0), nom)]])
            res = least_squares(residual, z0, args=(phi, nom, need), bounds=(np.r_[lo, 0.0], np.r_[hi, nom]),
                                method="trf", diff_step=1e-6, xtol=1e-8, ftol=1e-10, max_nfev=60)
            q, tilt = np.clip(res.x[:7], lo, hi), float(res.x[7])
            ok, d = accepted(q, tilt, phi, need)
            if not ok:  # no clear posture at any tilt from here: the reference stays upright at this azimuth
                q, tilt = q_start, 0.0
                d = float(checker.distances(q)[arm].min())
            tilts[k, j], qs[k, j], clear[k, j] = math.degrees(tilt), q, d
            q_prev, tilt_prev = q, tilt
    step = 2.0 * math.pi / n_azimuth
    w = max(0, int(round(math.radians(smooth_deg) / step)))
    planned = np.array([np.minimum(_smooth_limit(tilts[k], w, w), nominal[k]) for k in range(P)])
    # the joint path at the planned (smoothed) tilts, by the same continuation; where a posture is not accepted there,
    # the one found at the unsmoothed tilt stays
    q_prev = q_start.copy()
    for k in range(P if joint_path else 0):
        for j, phi in enumerate(azimuth):
            tilt = math.radians(planned[k, j])
            res = least_squares(residual, np.clip(q_prev, lo + 1e-9, hi - 1e-9), args=(phi, 0.0, need, q_start, tilt),
                                bounds=(lo, hi), method="trf", diff_step=1e-6, xtol=1e-8, ftol=1e-10, max_nfev=60)
            q = np.clip(res.x, lo, hi)
            ok, d = accepted(q, tilt, phi, need)
            if ok:
                qs[k, j], clear[k, j] = q, d
            q_prev = qs[k, j]
    dex = np.array([[dexterity(robot, q, data) for q in qs[k]] for k in range(P)])
    return PassPlan(azimuth, planned, nominal, qs, q_start, clear, dex, float(need))


def hole_passes(robot: RobotModel, checker: CollisionChecker | None, hole: Hole, q_precontact: np.ndarray, timing,
                margin: float | None, tool_x: np.ndarray, joint_path: bool = True) -> PassPlan | None:
    """The planned passes (:class:`PassPlan`: the tilt of each pass, a timeline's ``tilt_limit_deg``, and their joint
    path) of a hole approached at the pre-contact configuration ``q_precontact``: planned from its straight insertion's
    seated posture with the links ``margin`` [m] clear in ``checker``'s model; None (the nominal circles) when
    ``margin`` is None or no seated posture is reached from ``q_precontact`` (the run meta then lists no plan for the
    hole). ``joint_path``: as :func:`plan_passes`."""
    if margin is None:
        return None
    q_seated = seated_posture(robot, hole, q_precontact, timing.standoff)
    if q_seated is None:
        return None
    return plan_passes(robot, checker, hole, q_seated, timing, margin=margin, tool_x=tool_x, joint_path=joint_path)


def task_passes(plan: PassPlan | None, posture: bool) -> dict:
    """The :class:`deburr.task.timeline.HoleTask` fields of ``plan``: its tilts (``tilt_limit_deg``) and, with
    ``posture``, its joint path (``pass_q``, ``seated_q``); none without a plan."""
    if plan is None:
        return {}
    fields = {"tilt_limit_deg": plan.tilt_deg}
    if posture:
        fields.update(pass_q=plan.q, seated_q=plan.q_seated)
    return fields
