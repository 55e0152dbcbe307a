"""Torque commands between MPC solutions: linear interpolation at 1 kHz, and the safe fallback.

A solution of the OCP solved from the state at ``t_solve`` is a torque plan ``us[k]`` on the nodes
``t_solve + k dt``. It reaches the motors only once the solve has finished (``t_apply``); from then
on the command at time t is the plan linearly interpolated at ``t - t_solve``, which is what the
paper's 1 kHz interpolation does. Beyond the plan's end the last torque is held.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin


@dataclass
class TorquePlan:
    t_solve: float  # [s] time of the state the plan was computed from
    dt: float  # [s] node spacing
    us: np.ndarray  # (N, 7) [N m]
    # optional joint damping about the plan (command): the planned joint velocities at the nodes (N + 1, 7) [rad/s]
    # and the gain [N m s/rad]; 0 or no velocities: the torques alone
    vs: np.ndarray | None = None
    kd: float = 0.0

    def __post_init__(self) -> None:
        self.us = np.asarray(self.us, dtype=float)
        if self.us.ndim != 2 or not np.isfinite(self.us).all():
            raise ValueError("a torque plan must be a finite (N, nu) array")
        if self.vs is not None:
            self.vs = np.asarray(self.vs, dtype=float)
            if self.vs.shape != (len(self.us) + 1, self.us.shape[1]) or not np.isfinite(self.vs).all():
                raise ValueError("a torque plan's velocities must be a finite (N + 1, nu) array")
        if not (np.isfinite(self.kd) and self.kd >= 0):
            raise ValueError(f"a torque plan's damping gain must be >= 0, got {self.kd!r}")

    @classmethod
    def unchecked(cls, t_solve: float, dt: float, us: np.ndarray, vs: np.ndarray | None = None,
                  kd: float = 0.0) -> "TorquePlan":
        """A plan from arrays its caller has already checked (finite float arrays of the shapes above, kd >= 0: the
        native controller step's verdict), without the constructor's checks, which cost tens of microseconds of a
        500 Hz step."""
        plan = object.__new__(cls)
        plan.t_solve, plan.dt, plan.us, plan.vs, plan.kd = t_solve, dt, us, vs, kd
        return plan

    def velocity(self, t: float) -> np.ndarray:
        """The planned joint velocity at t, linear between the nodes, held beyond the ends."""
        return _row_at(self.vs, (t - self.t_solve) / self.dt)

    def command(self, t: float, v: np.ndarray) -> np.ndarray:
        """The motors' torque at t given the measured joint velocity v: the plan's torque, plus kd (v_plan - v) when
        the plan carries velocities and a gain (a non-finite v: the torque alone)."""
        tau = self.torque(t)
        if self.kd > 0 and self.vs is not None and np.all(np.isfinite(v)):
            tau = tau + self.kd * (self.velocity(t) - np.asarray(v, dtype=float))
        return tau

    @property
    def t_end(self) -> float:
        """[s] end of the plan's horizon (its last torque spans the last node interval)."""
        return self.t_solve + len(self.us) * self.dt

    def torque(self, t: float) -> np.ndarray:
        return _row_at(self.us, (t - self.t_solve) / self.dt)


def _row_at(rows: np.ndarray, s: float) -> np.ndarray:
    """The rows (M, n) linearly interpolated at the fractional index s, held beyond both ends (a new array)."""
    if s <= 0.0:
        return rows[0].copy()
    k = int(s)
    if k >= len(rows) - 1:
        return rows[-1].copy()
    a = s - k
    return (1.0 - a) * rows[k] + a * rows[k + 1]


class SafeHold:
    """Safe command: gravity compensation plus joint damping, holding the arm where it is.

    tau = g(q) + w(t) tau_ff - D v - K_p (q - q_hold), with q_hold latched when the fallback engages. Engaged with
    the last torque the motors received (``engage(q, t, tau_last)``), the hold starts from that command exactly:
    tau_ff = tau_last - g(q_hold), faded out linearly over ``fade_s`` (w from 1 to 0), so a controller late by a few
    tens of milliseconds does not drop the contact force it was pressing with; engaged without it, or once faded,
    it is gravity compensation and damping alone."""

    def __init__(self, model: pin.Model, damping: float = 5.0, stiffness: float = 50.0, torque_limit=None,
                 fade_s: float = 0.2):
        self.model = model
        self.data = model.createData()
        self.damping = damping  # [N m s/rad]
        self.stiffness = stiffness  # [N m/rad]
        self.torque_limit = None if torque_limit is None else np.asarray(torque_limit, float)
        if not (np.isfinite(fade_s) and fade_s > 0):
            raise ValueError(f"SafeHold fade_s must be a number > 0 [s], got {fade_s!r}")
        self.fade_s = float(fade_s)  # [s]
        self.q_hold: np.ndarray | None = None
        self.t_hold = 0.0  # [s] when it engaged
        self.tau_ff: np.ndarray | None = None  # [N m] feedforward at engagement (None: none)

    def engage(self, q: np.ndarray, t: float = 0.0, tau_last: np.ndarray | None = None) -> None:
        self.q_hold = np.array(q, dtype=float)
        self.t_hold = float(t)
        self.tau_ff = None
        if tau_last is not None and np.all(np.isfinite(tau_last)):
            self.tau_ff = np.asarray(tau_last, dtype=float) - pin.computeGeneralizedGravity(
                self.model, self.data, self.q_hold)

    def release(self) -> None:
        self.q_hold = None
        self.tau_ff = None

    def torque(self, q: np.ndarray, v: np.ndarray, t: float | None = None) -> np.ndarray:
        if self.q_hold is None:
            self.engage(q)
        tau = pin.computeGeneralizedGravity(self.model, self.data, q) - self.damping * v
        tau -= self.stiffness * (q - self.q_hold)
        if self.tau_ff is not None and t is not None:
            w = 1.0 - (t - self.t_hold) / self.fade_s
            if w > 0.0:
                tau += min(w, 1.0) * self.tau_ff
        if self.torque_limit is not None:
            tau = np.clip(tau, -self.torque_limit, self.torque_limit)
        return tau


class RateLimiter:
    """Torque-rate limiter in front of the motors, like libfranka's ``limitRate``: each 1 kHz command
    moves from the previous one by at most ``max_rate * dt`` per joint (a new MPC plan otherwise
    starts with a step that a real Panda rejects above 1000 N m/s). Counts the steps it acted on."""

    def __init__(self, max_rate: float, dt: float):
        self.max_step = float(max_rate) * float(dt)  # [N m] per step
        self.prev: np.ndarray | None = None
        self.limited_steps = 0

    def __call__(self, tau: np.ndarray) -> np.ndarray:
        tau = np.asarray(tau, dtype=float)
        if self.prev is None:
            self.prev = tau.copy()
            return tau
        step = np.clip(tau - self.prev, -self.max_step, self.max_step)
        if np.any(step != tau - self.prev):
            self.limited_steps += 1
        self.prev = self.prev + step
        return self.prev.copy()
