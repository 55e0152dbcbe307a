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
the tip goes to where the part is instead of where the model put it. A pure function of the seats given; no solver.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

COLLINEAR_M = 0.02  # [m] the seats span less than this across their best line: translation only
MIN_ROTATION_SEATS = 3  # seats needed to fit a rotation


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

    def corrected_task(self, task):
        """``task`` (a HoleTask) with its hole moved by the fit: centre and axis (the tool's reference frame with it);
        the joint path, the pass plan and the timing unchanged. ``task`` itself when no seat is known yet."""
        if not self.used:
            return task
        hole = task.hole
        moved = replace(hole, center=self.apply(hole.center), axis=self.R @ np.asarray(hole.axis, dtype=float))
        tool_x = None if task.tool_x is None else self.R @ np.asarray(task.tool_x, dtype=float)
        return replace(task, hole=moved, tool_x=tool_x)
