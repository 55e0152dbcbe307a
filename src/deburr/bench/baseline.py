"""The timing baseline: the same horizon built from Crocoddyl's own rigid models, solved by the same CSQP.

The problem is :class:`deburr.control.classical.RigidTrackingOCP` (the classical controller's): per node
``DifferentialActionModelFreeFwdDynamics`` (``StateMultibody``, full actuation, no force state) integrated by
``IntegratedActionModelEuler``; costs ``0.5 w ||r||^2`` on the tool-tip translation (``ResidualModelFrameTranslation``),
its rotation (``ResidualModelFrameRotation``, log3(R_ref^T R)), the state (``ResidualModelState``) and the
gravity-compensated control (``ResidualModelControlGrav``), with the weights of the deburring phase; torque limits as a
``ConstraintModelResidual`` on the control of the running nodes only (CSQP segfaults with a constrained terminal
control). Here without its joint-limit and collision constraints: the soft-contact OCP carries both (the collision
pair only in the "collision" configurations).

:class:`RigidBaselineMPC` updates the references per node and shifts the warm start by the time elapsed
since its last solve exactly as :class:`deburr.control.mpc.ForceFeedbackMPC` does.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from deburr.control.classical import RigidTrackingOCP
from deburr.control.mpc import shifted_warm_start
from deburr.models.robot import Q_HOME, RobotModel
from deburr.ocp.phases import DEBURRING_WEIGHTS, PhaseWeights


class RigidBaselineMPC:
    def __init__(self, robot: RobotModel, n_nodes: int, dt: float, max_qp_iters: int, termination_tolerance: float,
                 max_sqp_iters: int = 3, eps_abs: float = 1e-4, eps_rel: float = 0.0,
                 weights: PhaseWeights = DEBURRING_WEIGHTS, q0: np.ndarray | None = None):
        self.robot = robot
        self.N, self.dt, self.max_sqp_iters = int(n_nodes), float(dt), int(max_sqp_iters)
        q0 = Q_HOME if q0 is None else np.asarray(q0, float)
        self.ocp = RigidTrackingOCP(robot, self.N, self.dt, q0, weights)
        self.ocp.configure_solver(max_qp_iters, termination_tolerance, eps_abs, eps_rel)
        self.state = self.ocp.state
        self.running_models = self.ocp.running_models
        self.terminal_model = self.ocp.terminal_model
        self.problem = self.ocp.problem
        self.solver = self.ocp.solver
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None
        self.nx = self.state.nx

    def reset(self) -> None:
        """Forget the last solution (the next solve starts cold)."""
        self._last = None

    def set_references(self, t: float, task) -> None:
        """Per-node references of the task at t + k dt (tip position, tool rotation, joint reference)."""
        refs = [task.at(t + k * self.dt) for k in range(self.N + 1)]
        self.ocp.set_references(np.array([r.p_ref for r in refs]), np.array([r.R_ref for r in refs]),
                                np.array([np.concatenate([r.q_ref, r.v_ref]) for r in refs]))

    def warm_start(self, t: float, x0: np.ndarray):
        """The last solution shifted by the nodes elapsed since it (linear interpolation), or gravity holds."""
        if self._last is None:
            return self.ocp.gravity_guess(x0)
        t_prev, xs_prev, us_prev = self._last
        return shifted_warm_start(t, t_prev, xs_prev, us_prev, self.dt, x0)

    def solve(self, t: float, x0: np.ndarray, xs_init, us_init) -> dict:
        """One timed solve; the result is kept for the next warm start."""
        self.problem.x0 = x0
        t0 = time.perf_counter()
        converged = bool(self.solver.solve(xs_init, us_init, self.max_sqp_iters, False))
        ms = (time.perf_counter() - t0) * 1e3
        xs = np.array([np.array(x) for x in self.solver.xs])
        us = np.array([np.array(u) for u in self.solver.us])
        ok = bool(np.all(np.isfinite(xs)) and np.all(np.isfinite(us)))
        self._last = (t, xs, us) if ok else None
        return {"time_ms": ms, "iters": int(self.solver.iter), "qp_iters": int(self.solver.qp_iters),
                "kkt": float(self.solver.KKT), "converged": converged, "ok": ok, "xs": xs, "us": us}
