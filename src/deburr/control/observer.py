"""A generalized-momentum observer of the external joint torque the controller's model does not hold.

The rigid-body dynamics M(q) dv/dt + C(q, v) v + g(q) = tau + tau_c + tau_d, with tau the commanded torque,
tau_c = J(q)^T f the measured contact force's torque (the soft-contact model already holds it) and tau_d the rest: a
person pushing a link, friction and damping the model does not have. With the momentum p = M v and
dp/dt = tau + tau_c + C^T v - g + tau_d, the residual

    r(t) = K_O (p(t) - p(0) - integral_0^t (tau + tau_c + C^T v - g + r) ds)

obeys dr/dt = K_O (tau_d - r): a first-order estimate of tau_d with bandwidth K_O [1/s] that needs no joint
acceleration (De Luca and Mattone, 2003; libfranka's tau_ext_hat_filtered is of this kind). ``estimate``, what the
controller uses, passes r through a second first-order stage at the same bandwidth (the plan holds it over a whole
horizon: it should not carry the sensor noise). The controller adds it to its model's controls (SoftContactDynamics.tau_ext), so a plan cancels a steady push instead of yielding
to it until the error it causes is large enough for the cost to answer (README, "Disturbance observer").

It runs at the sensor rate (every physics step of the closed loop) on the measured q, v, the torque the motors were
commanded and the contact force the controller reads (the 10 Hz-filtered one: with the raw, noisy force the estimate
carried the sensor noise into the plans, and in worlds with a noisy sensor the tip rattled on its seat more; README,
"Disturbance observer"); a non-finite reading leaves the estimate where it is.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from deburr.models.errors import ConfigError


class MomentumObserver:
    """tau_d [N m] of ``model`` from (q, v, tau, f) samples ``dt`` apart (see the module docstring).

    ``frame_id``: the frame whose point the contact force acts at (its LOCAL_WORLD_ALIGNED linear Jacobian maps the
    force to joint torques, as the soft-contact model does). ``limit`` (nv,) [N m]: the estimate is held within
    +-limit (a wrong estimate must not ask the plan for more than the motors have)."""

    def __init__(self, model: pin.Model, frame_id: int, gain: float, limit: np.ndarray | None = None):
        if not (np.isfinite(gain) and gain > 0):
            raise ConfigError(f"disturbance observer gain must be > 0 [1/s], got {gain!r}")
        self.model = model
        self.data = model.createData()
        self.frame_id = int(frame_id)
        self.gain = float(gain)
        self.limit = None if limit is None else np.asarray(limit, dtype=float).copy()
        self.reset()

    def reset(self) -> None:
        """Start again: the next sample sets p(0)."""
        self.tau_d = np.zeros(self.model.nv)
        self.estimate = np.zeros(self.model.nv)
        self._p0 = None
        self._integral = np.zeros(self.model.nv)
        self._state_terms = None  # tau_c + C^T v - g at the last sample
        self._last_f = np.zeros(3)
        self.samples = 0

    def _terms(self, q: np.ndarray, v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p, tau_c + C^T v - g) at one sample."""
        model, data = self.model, self.data
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        C = pin.computeCoriolisMatrix(model, data, q, v)
        g = pin.computeGeneralizedGravity(model, data, q)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacement(model, data, self.frame_id)
        J = pin.getFrameJacobian(model, data, self.frame_id, pin.LOCAL_WORLD_ALIGNED)
        return M @ v, J[:3].T @ f + C.T @ v - g

    def update(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, f: np.ndarray, dt: float) -> np.ndarray:
        """Advance to a new sample ``dt`` [s] after the previous one: the measured q, v and contact force f (3,)
        [N] on the tool in the world frame (zero out of contact), and tau [N m], the torque commanded since the
        previous sample. Returns the estimate (the integral by the rectangle rule over the previous sample)."""
        q, v, tau, f = (np.asarray(a, dtype=float) for a in (q, v, tau, f))
        if not np.all(np.isfinite(tau)):
            raise ConfigError(f"MomentumObserver.update: the commanded torque must be finite, got {tau!r}")
        if not np.all(np.isfinite(f)):
            f = self._last_f  # a dropped force reading: the last finite one
        self._last_f = f
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            # a dropped joint reading: hold the estimate; the commanded torque still enters the integral (with the
            # last sample's state terms) so that the next reading's momentum balance stays whole
            if self._p0 is not None:
                self._integral += dt * (tau + self._state_terms + self.tau_d)
            return self.tau_d
        p, terms = self._terms(q, v, f)
        if self._p0 is None:
            self._p0, self._state_terms = p, terms
            self.samples = 1
            return self.tau_d
        self._integral += dt * (tau + self._state_terms + self.tau_d)
        self._state_terms = terms
        r = self.gain * (p - self._p0 - self._integral)
        if self.limit is not None:
            r = np.clip(r, -self.limit, self.limit)
        self.tau_d = r
        # a second first-order stage at the same bandwidth: what the controller uses
        self.estimate = self.estimate + min(1.0, self.gain * dt) * (r - self.estimate)
        self.samples += 1
        return self.tau_d
