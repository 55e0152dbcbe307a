"""The timing baseline: the same horizon built from Crocoddyl's own rigid models, solved by the same CSQP.

The problem is :class:`deburr.control.classical.RigidTrackingOCP` (the classical controller's), with these terms:

Per node: ``DifferentialActionModelFreeFwdDynamics`` (``StateMultibody``, full actuation, no force state)
integrated by ``IntegratedActionModelEuler``; costs ``0.5 w ||r||^2`` on the tool-tip translation
(``ResidualModelFrameTranslation``), its rotation (``ResidualModelFrameRotation``, log3(R_ref^T R)), the state
(``ResidualModelState``) and the gravity-compensated control (``ResidualModelControlGrav``), with the weights of
the deburring phase; torque limits as a ``ConstraintModelResidual`` on the control of the running nodes only
(CSQP segfaults with a constrained terminal control). No joint-limit constraint. Robot-scene collision pairs
(``collision_pairs`` with a collision model) become one ``ConstraintModelResidual`` per node on a signed-distance
residual (``deburr.native.SignedDistanceResidual``, d_ij(q) >= eps, the soft-contact OCP's formulas), so that a
configuration with k pairs is compared with a baseline carrying the same k pairs.

:class:`RigidBaselineMPC` updates the references per node and shifts the warm start by the time elapsed
since its last solve exactly as :class:`deburr.control.mpc.ForceFeedbackMPC` does.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from deburr.control.classical import RigidTrackingOCP
from deburr.control.mpc import shifted_warm_start
from deburr.models.errors import ConfigError
from deburr.models.robot import Q_HOME, RobotModel
from deburr.ocp.phases import DEBURRING_WEIGHTS, PhaseWeights


class RigidBaselineMPC:
    def __init__(self, robot: RobotModel, n_nodes: int, dt: float, max_qp_iters: int, termination_tolerance: float,
                 max_sqp_iters: int = 3, eps_abs: float = 1e-4, eps_rel: float = 0.0,
                 weights: PhaseWeights = DEBURRING_WEIGHTS, q0: np.ndarray | None = None,
                 collision_model=None, collision_pairs=(), collision_eps: float = 0.01,
                 qp_kernels: str = "fixed-size"):
        self.robot = robot
        self.N, self.dt, self.max_sqp_iters = int(n_nodes), float(dt), int(max_sqp_iters)
        self.collision_pairs = tuple(tuple(p) for p in collision_pairs)
        if self.collision_pairs and collision_model is None:
            raise ConfigError("the baseline's collision pairs need a collision model")
        # the classical controller's problem, without its joint limits, the pairs on the C++ residual
        self.ocp = RigidTrackingOCP(robot, self.N, self.dt, Q_HOME if q0 is None else np.asarray(q0, float), weights,
                                    collision_model=collision_model, collision_pairs=self.collision_pairs,
                                    collision_eps=collision_eps, native_collision=True, qp_kernels=qp_kernels)
        self.ocp.configure_solver(max_qp_iters, termination_tolerance, eps_abs, eps_rel)
        self.state, self.nx = self.ocp.state, self.ocp.nx
        self.running_models, self.terminal_model = self.ocp.running_models, self.ocp.terminal_model
        self.problem, self.solver = self.ocp.problem, self.ocp.solver
        self._pos, self._rot, self._state = self.ocp._pos, self.ocp._rot, self.ocp._state
        self._data = robot.model.createData()
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        """Forget the last solution (the next solve starts cold)."""
        self._last = None

    def set_references(self, t: float, task) -> None:
        """Per-node references of the task at t + k dt (tip position, tool rotation, joint reference); the task's
        references are computed at once (``at_many``) and set node by node (Crocoddyl's residuals hold them)."""
        if hasattr(task, "at_many"):
            r = task.at_many(t + self.dt * np.arange(self.N + 1))
            xr = np.hstack([r.q_ref, r.v_ref])
            for k in range(self.N + 1):
                self._pos[k].reference = r.p_ref[k]
                self._rot[k].reference = r.R_ref[k]
                self._state[k].reference = xr[k]
            return
        for k in range(self.N + 1):
            r = task.at(t + k * self.dt)
            self._pos[k].reference = r.p_ref
            self._rot[k].reference = r.R_ref
            self._state[k].reference = np.concatenate([r.q_ref, r.v_ref])

    def warm_start(self, t: float, x0: np.ndarray):
        """The last solution shifted by the nodes elapsed since it (linear interpolation), or gravity holds."""
        if self._last is None:
            g = pin.computeGeneralizedGravity(self.robot.model, self._data, x0[: self.robot.model.nq])
            return [x0.copy() for _ in range(self.N + 1)], [g.copy() for _ in range(self.N)]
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
