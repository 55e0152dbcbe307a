"""Part localisation from the seats the tip has found: where the workpiece really is, from contact alone.

The controller's scene places the workpiece where its model says; the real part may be a few millimetres and a degree
or two off (Scenario 3, the robustness campaign). Every hole the tip seats in tells where that hole really is: the
tip centre at the first deburring step (forward kinematics of the measured joints, as the seat spring registers it,
``MPCSettings.seat_stiffness``) against the model's seated tip centre of that hole. The workpiece being rigid, those
pairs give its placement error as one rigid transform ``x_real = R x_model + p``:

* one or two seats, or seats nearly on a line: the mean offset (a translation);
* three or more: the least-squares rotation and translation (Kabsch), after which a seat that misses the fit by more
  than ``outlier_m`` (a tip that pressed on the plate beside its countersink, say) is left out and the fit redone.

A seat whose offset from the model exceeds ``max_offset_m`` is not taken at all (a tip far off its hole registered
no seat of it). The holes of later tasks are then moved by the transform (:meth:`PartLocaliser.corrected_task`), so
the tip goes to where the part is instead of where the model put it, and so are their joint references (the end of
the approach, the seated posture, the passes' joint path: :func:`follow_fit`, a few damped least-squares steps from
each posture to the one whose tip centre and tool axis the transform moved), so that no posture cost pulls the tip
back towards the model's hole. A pure function of the seats given and the robot's kinematics; no solver.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

COLLINEAR_M = 0.02  # [m] the seats span less than this across their best line: translation only
MIN_ROTATION_SEATS = 3  # seats needed to fit a rotation
FOLLOW_ITERS = 8  # damped least-squares steps of follow_fit (millimetre moves: two or three reach 1e-9 m)
FOLLOW_DAMPING = 1e-6  # [-] of follow_fit's steps


def follow_fit(robot, q: np.ndarray, R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The configuration near ``q`` whose tool tip centre and tool axis are q's moved by x -> R x + p: damped
    least-squares steps from q on the tip's Jacobian, the angular rows without their part about the tool axis (the
    tool is round: its roll about its own axis is left as it was, which near the far holes' wrist postures would
    otherwise cost tenths of a radian for a degree of the fit), the least joint motion for the rest, so the posture's
    redundancy stays where it was; within the joint limits. ``robot``: a deburr.models.robot.RobotModel."""
    q = np.asarray(q, dtype=float).copy()
    data = robot.model.createData()
    T0 = robot.tip_pose(q, data)
    pos_goal, axis_goal = R @ T0.translation + p, R @ T0.rotation[:, 2]
    for _ in range(FOLLOW_ITERS):
        T = robot.tip_pose(q, data)
        z = T.rotation[:, 2]
        err = np.concatenate([pos_goal - T.translation, np.cross(z, axis_goal)])  # the axis error, ~ its angle
        if np.max(np.abs(err)) < 1e-11:
            break
        J = robot.tip_jacobian(q, data, angular=True)
        J[3:] -= np.outer(z, z @ J[3:])  # no roll about the tool axis
        A = J @ J.T + FOLLOW_DAMPING * np.eye(6)
        q = np.clip(q + J.T @ np.linalg.solve(A, err), robot.q_lower, robot.q_upper)
    return q


def rigid_fit(nominal: np.ndarray, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R (3, 3), p (3,)) with ``measured ~ R nominal + p`` in least squares, for (k, 3) point pairs: the identity and
    the mean offset for fewer than MIN_ROTATION_SEATS pairs or pairs that span less than COLLINEAR_M off a line; the
    Kabsch solution (a proper rotation) otherwise. The identity and zero for no pairs."""
    a, b = np.asarray(nominal, dtype=float).reshape(-1, 3), np.asarray(measured, dtype=float).reshape(-1, 3)
    if a.shape != b.shape:
        raise ValueError(f"rigid_fit needs point pairs of the same shape, got {a.shape} and {b.shape}")
    if len(a) == 0:
        return np.eye(3), np.zeros(3)
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    if len(a) < MIN_ROTATION_SEATS or np.linalg.svd(a - ca, compute_uv=False)[1] < COLLINEAR_M:
        return np.eye(3), cb - ca
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cb - R @ ca


class PartLocaliser:
    """The workpiece's placement error from the seats found so far (see the module's docstring)."""

    def __init__(self, outlier_m: float = 0.002, max_offset_m: float = 0.010) -> None:
        if not (outlier_m > 0 and max_offset_m > 0):
            raise ValueError("PartLocaliser needs outlier_m > 0 and max_offset_m > 0")
        self.outlier_m, self.max_offset_m = float(outlier_m), float(max_offset_m)
        self.seats: list[tuple[str, np.ndarray, np.ndarray]] = []  # (hole, model's seated tip centre, measured)
        self.R, self.p = np.eye(3), np.zeros(3)
        self.used: list[str] = []  # the holes the current fit rests on
        self.log: list[dict] = []  # one entry per seat offered: taken or not, and the fit after it

    def observe(self, hole: str, nominal: np.ndarray, measured: np.ndarray) -> bool:
        """Offer the seat of ``hole``: the model's seated tip centre and the measured one [m]. Returns whether it was
        taken (a hole already seen replaces its earlier seat)."""
        nominal, measured = np.asarray(nominal, dtype=float), np.asarray(measured, dtype=float)
        off = float(np.linalg.norm(measured - nominal))
        ok = bool(np.all(np.isfinite(measured)) and off <= self.max_offset_m)
        if ok:
            self.seats = [s for s in self.seats if s[0] != hole] + [(hole, nominal, measured)]
            self._fit()
        self.log.append({"hole": hole, "offset_m": off, "taken": ok, "used": list(self.used),
                         "model_seat_m": [float(x) for x in nominal], "measured_seat_m": [float(x) for x in measured],
                         "rotation_deg": float(np.degrees(np.arccos(np.clip((np.trace(self.R) - 1) / 2, -1, 1)))),
                         "translation_m": [float(x) for x in self.p]})
        return ok

    def _fit(self) -> None:
        seats = list(self.seats)
        while True:
            a = np.array([s[1] for s in seats])
            b = np.array([s[2] for s in seats])
            R, p = rigid_fit(a, b)
            res = np.linalg.norm(a @ R.T + p - b, axis=1)
            if len(seats) <= MIN_ROTATION_SEATS or res.max() <= self.outlier_m:
                break
            seats.pop(int(np.argmax(res)))
        self.R, self.p, self.used = R, p, [s[0] for s in seats]

    def apply(self, x: np.ndarray) -> np.ndarray:
        """A point of the model's workpiece [m] where the fit puts it."""
        return self.R @ np.asarray(x, dtype=float) + self.p

    def corrected_task(self, task, robot=None):
        """``task`` (a HoleTask) with its hole moved by the fit: centre and axis (the tool's reference frame with it).
        With ``robot`` (a RobotModel) its joint references follow (:func:`follow_fit`): the approach's path by the
        correction of its last posture, faded in from nothing at its start (a smoothstep over its time), and the
        seated posture and every posture of the passes' joint path each by its own; without, they stay the model's.
        The pass plan's tilts and the timing are unchanged. ``task`` itself when no seat is known yet."""
        if not self.used:
            return task
        hole = task.hole
        moved = replace(hole, center=self.apply(hole.center), axis=self.R @ np.asarray(hole.axis, dtype=float))
        tool_x = None if task.tool_x is None else self.R @ np.asarray(task.tool_x, dtype=float)
        if robot is None:
            return replace(task, hole=moved, tool_x=tool_x)
        q_path = np.asarray(task.q_path, dtype=float)
        dq = follow_fit(robot, q_path[-1], self.R, self.p) - q_path[-1]
        t = np.asarray(task.t_path, dtype=float)
        s = (t - t[0]) / (t[-1] - t[0]) if t[-1] > t[0] else np.ones_like(t)
        q_path = q_path + (s * s * (3.0 - 2.0 * s))[:, None] * dq
        seated_q, pass_q = task.seated_q, task.pass_q
        if seated_q is not None:
            seated_q = follow_fit(robot, seated_q, self.R, self.p)
            pass_q = np.array([[follow_fit(robot, q, self.R, self.p) for q in row] for row in task.pass_q])
        return replace(task, hole=moved, tool_x=tool_x, q_path=q_path, seated_q=seated_q, pass_q=pass_q)
