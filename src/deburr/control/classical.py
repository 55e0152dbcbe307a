"""The classical MPC baseline: the standard pipeline that the paper argues against.

Same arm, tool, phases, constraints, solver (CSQP) and budget as :class:`deburr.control.mpc.ForceFeedbackMPC`, but
a rigid model: per node Crocoddyl's own ``DifferentialActionModelFreeFwdDynamics`` (state (q, v), no force in the
state) integrated by ``IntegratedActionModelEuler``, with costs ``0.5 w ||r||^2`` on the tool-tip translation,
its rotation (log3(R_ref^T R)), the state and the gravity-compensated control (u - g(q)). The contact is not
modelled: the normal force is produced by pushing the tool-tip reference into the hole by ``f_ref / K`` along the
axis, K the stiffness the controller assumes; the measured force is never used (no force feedback).

Constraints: torque limits (running nodes), joint limits and the robot-scene collision pairs (every node), the
latter the signed distance of :class:`deburr.ocp.constraints.CollisionConstraint` with its analytic gradient,
wrapped as a Crocoddyl residual (:class:`CollisionResidual`).

:class:`RigidTrackingOCP` is the problem alone; the timing baseline of ``deburr bench mpc``
(:mod:`deburr.bench.baseline`) is the same problem without joint-limit and collision constraints.
"""

from __future__ import annotations

import time
from dataclasses import replace
from types import SimpleNamespace

import crocoddyl
import numpy as np
import pinocchio as pin

from deburr.contact.soft import NodeContext
from deburr.control.mpc import ForceFeedbackMPC, MPCSettings, StepOutput, checked_plan, shifted_warm_start
from deburr.models.errors import ConfigError
from deburr.models.robot import RobotModel
from deburr.ocp import PHASE_WEIGHTS, SolveResult, blend, make_csqp
from deburr.ocp.constraints import BIG, CollisionConstraint
from deburr.ocp.phases import PhaseWeights


class CollisionResidual(crocoddyl.ResidualModelAbstract):
    """Signed distances d_ij(q) [m] of robot-scene pairs (``CollisionConstraint``'s), as a Crocoddyl residual."""

    def __init__(self, state: crocoddyl.StateMultibody, nu: int, collision_model, pairs, eps: float = 0.01):
        model = state.pinocchio
        shim = SimpleNamespace(model=model, nq=model.nq, nv=model.nv, nx=model.nq + model.nv)
        self.con = CollisionConstraint(shim, collision_model, pairs, eps)
        crocoddyl.ResidualModelAbstract.__init__(self, state, self.con.ng, nu, True, False, False)
        self._model = model

    def createData(self, collector):
        return CollisionResidualData(self, collector)

    # The node's pinocchio data (the collector's) already holds the joint placements when calc runs (the
    # free-dynamics model's forward kinematics) and the joint Jacobians when calcDiff runs (its ABA derivatives).
    def calc(self, data, x, u=None):
        data.r[:] = self.con.calc(data.ctx)

    def calcDiff(self, data, x, u=None):
        G, _ = self.con.calc_diff(data.ctx)
        Rx = data.Rx  # (nr, nx); a single row comes as a 1-D view
        Rx[:] = G.reshape(Rx.shape)


class CollisionResidualData(crocoddyl.ResidualDataAbstract):
    def __init__(self, model: CollisionResidual, collector):
        crocoddyl.ResidualDataAbstract.__init__(self, model, collector)
        self.ctx = NodeContext(pdata=collector.pinocchio, fext=[])
        model.con.prepare_context(self.ctx)


def native_signed_distance(state, nu: int, model, collision_model, pairs):
    """The C++ signed-distance residual (``deburr.native.SignedDistanceResidual``) of (robot geometry, scene solid)
    name pairs of ``collision_model``: d_ij(q), with the soft-contact OCP's formulas."""
    from deburr.native import CollisionSet, SignedDistanceResidual  # the compiled extension (optional elsewhere)

    gm = collision_model.geom_model
    cs = CollisionSet(gm)
    for a, b in pairs:
        idx = collision_model.pair_index(a, b)
        ga = collision_model.geom_id(a)
        cs.add_pair(int(idx), int(ga), bool(gm.collisionPairs[idx].first == ga))
    return SignedDistanceResidual(state, nu, model, cs)


class RigidTrackingOCP:
    """The rigid free-dynamics tracking problem of N + 1 nodes and its CSQP solver (references and weights updated
    in place, per node)."""

    def __init__(self, robot: RobotModel, n_nodes: int, dt: float, q0: np.ndarray, weights: PhaseWeights,
                 torque_limits: bool = True, joint_limits: bool = False, joint_limit_margin: float = 0.02,
                 collision_model=None, collision_pairs=(), collision_eps: float = 0.01, running_scale: float = 1.0,
                 native_collision: bool = False, qp_kernels: str = "fixed-size"):
        if collision_pairs and collision_model is None:
            raise ConfigError("collision pairs given without a collision model")
        self.robot = robot
        self.N, self.dt = int(n_nodes), float(dt)
        # Crocoddyl's Euler model weighs a running node's cost by dt (the terminal's not): running_scale multiplies the
        # running weights (1 / dt gives the soft-contact OCP's sum of 0.5 w r^2 over every node)
        self.running_scale = float(running_scale)
        model = robot.model
        self.state = crocoddyl.StateMultibody(model)
        nu = self.state.nv
        self.nx, self.nu = self.state.nx, nu
        actuation = crocoddyl.ActuationModelFull(self.state)
        fid = robot.tip_frame
        lim = robot.torque_limit
        x0 = np.concatenate([np.asarray(q0, float), np.zeros(model.nv)])
        self._pos, self._rot, self._state, self._costs = [], [], [], []
        running = []
        for k in range(self.N + 1):
            terminal = k == self.N
            costs = crocoddyl.CostModelSum(self.state, nu)
            pos = crocoddyl.ResidualModelFrameTranslation(self.state, fid, np.zeros(3), nu)
            rot = crocoddyl.ResidualModelFrameRotation(self.state, fid, np.eye(3), nu)
            xres = crocoddyl.ResidualModelState(self.state, x0.copy(), nu)
            costs.addCost("position", crocoddyl.CostModelResidual(
                self.state, crocoddyl.ActivationModelWeightedQuad(np.ones(3)), pos), 1.0)
            costs.addCost("orientation", crocoddyl.CostModelResidual(
                self.state, crocoddyl.ActivationModelWeightedQuad(np.ones(3)), rot), 1.0)
            costs.addCost("state", crocoddyl.CostModelResidual(
                self.state, crocoddyl.ActivationModelWeightedQuad(np.ones(self.nx)), xres), 1.0)
            if not terminal:
                costs.addCost("control", crocoddyl.CostModelResidual(
                    self.state, crocoddyl.ActivationModelWeightedQuad(np.ones(nu)),
                    crocoddyl.ResidualModelControlGrav(self.state, nu)), 1.0)
            cons = crocoddyl.ConstraintModelManager(self.state, nu)
            if torque_limits and not terminal:  # never on the terminal control (CSQP)
                cons.addConstraint("torque", crocoddyl.ConstraintModelResidual(
                    self.state, crocoddyl.ResidualModelControl(self.state, nu), -lim, lim))
            if joint_limits:
                lb = np.concatenate([robot.q_lower + joint_limit_margin, np.full(model.nv, -BIG)])
                ub = np.concatenate([robot.q_upper - joint_limit_margin, np.full(model.nv, BIG)])
                cons.addConstraint("joint", crocoddyl.ConstraintModelResidual(
                    self.state, crocoddyl.ResidualModelState(self.state, np.zeros(self.nx), nu), lb, ub))
            if collision_pairs:
                # the Python residual (the soft-contact OCP's CollisionConstraint), or its C++ twin
                cres = (native_signed_distance(self.state, nu, model, collision_model, collision_pairs)
                        if native_collision else
                        CollisionResidual(self.state, nu, collision_model, collision_pairs, collision_eps))
                cons.addConstraint("collision", crocoddyl.ConstraintModelResidual(
                    self.state, cres, np.full(cres.nr, collision_eps), np.full(cres.nr, BIG)))
            has_cons = (torque_limits and not terminal) or joint_limits or bool(collision_pairs)
            if has_cons:
                dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(self.state, actuation, costs, cons)
            else:
                dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(self.state, actuation, costs)
            if terminal:
                self.terminal_model = crocoddyl.IntegratedActionModelEuler(dam, 0.0)
            else:
                running.append(crocoddyl.IntegratedActionModelEuler(dam, self.dt))
            self._pos.append(pos)
            self._rot.append(rot)
            self._state.append(xres)
            self._costs.append(costs)
        self.running_models = running
        self.problem = crocoddyl.ShootingProblem(x0, running, self.terminal_model)
        self.problem.nthreads = 1
        self.solver = make_csqp(self.problem, qp_kernels)  # the soft-contact controller's QP kernels (deburr.ocp)
        self.solver.with_callbacks = False
        self.set_weights([weights] * (self.N + 1))

    def configure_solver(self, max_qp_iters: int, termination_tolerance: float = 1e-4, eps_abs: float = 1e-4,
                         eps_rel: float = 0.0, max_solve_time: float = float("inf")) -> None:
        self.solver.max_qp_iters = int(max_qp_iters)
        self.solver.termination_tolerance = float(termination_tolerance)
        self.solver.eps_abs = float(eps_abs)
        self.solver.eps_rel = float(eps_rel)
        if np.isfinite(max_solve_time):
            self.solver.max_solve_time = float(max_solve_time)

    def set_weights(self, node_weights) -> None:
        """One PhaseWeights per node (N + 1): position, orientation, state and control weights (force weights have no
        term here)."""
        node_weights = list(node_weights)
        if len(node_weights) != self.N + 1:
            raise ConfigError(f"set_weights needs {self.N + 1} PhaseWeights, got {len(node_weights)}")
        nq = self.robot.model.nq
        for k, (costs, w) in enumerate(zip(self._costs, node_weights)):
            terminal = k == self.N
            items = costs.costs
            s = w.state_terminal_scale if terminal else 1.0
            r = 1.0 if terminal else self.running_scale
            items["position"].cost.activation.weights = np.full(3, w.position_terminal if terminal else r * w.position)
            items["orientation"].cost.activation.weights = np.full(
                3, w.orientation_terminal if terminal else r * w.orientation)
            items["state"].cost.activation.weights = r * np.concatenate(
                [np.full(nq, s * w.state_q), np.full(self.nx - nq, s * w.state_v)])
            if not terminal:
                items["control"].cost.activation.weights = np.full(self.nu, r * w.control)

    def set_references(self, p_ref: np.ndarray, R_ref: np.ndarray, x_ref: np.ndarray) -> None:
        """Per node: tip position p_ref (N+1, 3) [m], rotation R_ref (N+1, 3, 3), state x_ref (N+1, 14)."""
        for k in range(self.N + 1):
            self._pos[k].reference = np.asarray(p_ref[k], float)
            self._rot[k].reference = np.asarray(R_ref[k], float)
            self._state[k].reference = np.asarray(x_ref[k], float)

    def gravity_guess(self, x0: np.ndarray):
        data = self.robot.model.createData()
        g = pin.computeGeneralizedGravity(self.robot.model, data, x0[: self.robot.model.nq])
        return [x0.copy() for _ in range(self.N + 1)], [g.copy() for _ in range(self.N)]

    def solve(self, x0: np.ndarray, xs_init, us_init, max_sqp_iters: int) -> SolveResult:
        self.problem.x0 = x0
        xs_init = [np.asarray(x, float).copy() for x in xs_init]
        us_init = [np.asarray(u, float).copy() for u in us_init]
        xs_init[0] = x0.copy()
        t0 = time.perf_counter()
        converged = bool(self.solver.solve(xs_init, us_init, int(max_sqp_iters), False))
        ms = (time.perf_counter() - t0) * 1e3
        xs = np.array([np.array(x) for x in self.solver.xs])
        us = np.array([np.array(u) for u in self.solver.us])
        return SolveResult(xs=xs, us=us, iters=int(self.solver.iter), qp_iters=int(self.solver.qp_iters),
                           kkt=float(self.solver.KKT), cost=float(self.solver.cost),
                           ok=bool(np.all(np.isfinite(xs)) and np.all(np.isfinite(us))), converged=converged,
                           time_ms=ms)


# The K [N/m] of the reference offset f_ref / K, from a sweep in Scenario 1 (3D world, wall, ideal solve timing, one run
# each; the sweep ran when the soft-contact OCP did not yet integrate its running costs over dt, so "the soft-contact
# OCP's objective" below was running_scale 1 / dt then and is running_scale 1 with the weights as rates now).
# With Crocoddyl's dt-weighted running costs of the old per-node weights the rigid MPC pressed 8 to 17 N per cm of offset
# and slipped out of the seat near the end of the 15 deg pass in every setting tried (K = 3000, 1000, 1200 N/m; 1500
# with position weights x 1.5; 2400, 3600 with x 3; 600 with x 0.5; best RMSE 8.9 N). With the soft-contact OCP's
# objective (running_scale 1 / dt): K = 3000, 1500, 1200, 1000 N/m gave RMSE 16.6, 5.6, 4.3, 9.1 N, and only 1200 kept
# the tip seated through both passes.
CLASSICAL_STIFFNESS = 1200.0


class ClassicalMPC:
    """Rigid-model pose-tracking MPC with the force produced by the reference offset ``f_ref / K``.

    The same interface as :class:`~deburr.control.mpc.ForceFeedbackMPC` (``compute``, ``settings``,
    ``clipped_plans``), so the closed loop and the episode runner run it unchanged. ``assumed_stiffness`` [N/m]
    (default :data:`CLASSICAL_STIFFNESS`, the tuned one) is the K of the offset; ``position_scale`` scales the
    position weights of the phases; ``running_scale`` (default 1: the soft-contact OCP's objective) the weights
    of the running nodes against the terminal one (the knobs of the tuning sweep)."""

    def __init__(self, robot: RobotModel, collision_model, settings: MPCSettings, q0: np.ndarray,
                 assumed_stiffness: float | None = None, position_scale: float = 1.0,
                 phase_weights: dict | None = None, running_scale: float | None = None):
        self.robot = robot
        self.settings = settings
        s = settings
        self.K = float(assumed_stiffness if assumed_stiffness is not None else CLASSICAL_STIFFNESS)  # [N/m]
        if not (np.isfinite(self.K) and self.K > 0):
            raise ConfigError(f"assumed stiffness must be > 0 [N/m], got {assumed_stiffness!r}")
        if not (np.isfinite(position_scale) and position_scale > 0):
            raise ConfigError(f"position_scale must be > 0, got {position_scale!r}")
        self.position_scale = float(position_scale)
        if running_scale is not None and not (np.isfinite(running_scale) and running_scale > 0):
            raise ConfigError(f"running_scale must be > 0, got {running_scale!r}")
        # Default 1: the phase weights are cost rates [1/s] and Crocoddyl's Euler model weighs a running node by dt,
        # as the soft-contact OCP does, so "the same phase weights" means the same objective in both controllers.
        self.running_scale = float(1.0 if running_scale is None else running_scale)
        self.phase_weights = dict(phase_weights or PHASE_WEIGHTS)
        self.N = s.n_nodes
        self.ocp = RigidTrackingOCP(robot, s.n_nodes, s.dt, q0, self._w(self.phase_weights[min(self.phase_weights)]),
                                    joint_limits=True, collision_model=collision_model,
                                    collision_pairs=tuple(s.collision_pairs), collision_eps=s.collision_eps,
                                    running_scale=self.running_scale, qp_kernels=s.qp_kernels)
        self.ocp.configure_solver(s.max_qp_iters, max_solve_time=s.budget_s)
        self._last: tuple[float, SolveResult] | None = None  # the last accepted solve (the next warm start)
        self._last_duals: list | None = None  # its ADMM duals
        self._weights_key: tuple | None = None
        self.clipped_plans = 0
        self.cone_violations = 0  # no force prediction: nothing to count (interface of ForceFeedbackMPC)
        self.cone_margin_max = float("nan")
        self.n = np.array([0.0, 0.0, 1.0])

    def _w(self, w: PhaseWeights) -> PhaseWeights:
        if self.position_scale == 1.0:
            return w
        return replace(w, position=w.position * self.position_scale,
                       position_terminal=w.position_terminal * self.position_scale)

    def _set_references(self, t: float, task) -> list:
        dt, N = self.settings.dt, self.N
        refs = [task.at(t + k * dt) for k in range(N + 1)]
        n = np.asarray(task.n, float)
        self.n = n
        p_ref = np.empty((N + 1, 3))
        x_ref = np.zeros((N + 1, self.ocp.nx))
        for k, r in enumerate(refs):
            # no contact model: the force comes from a reference f_ref / K beyond the seat, into the hole
            p_ref[k] = r.p_ref - n * (r.f_ref / self.K) if r.in_contact else r.p_ref
            x_ref[k, :7] = r.q_ref
            x_ref[k, 7:] = r.v_ref
        self.ocp.set_references(p_ref, np.array([r.R_ref for r in refs]), x_ref)
        key = tuple((r.prev_phase, r.phase, r.blend) for r in refs)
        if key != self._weights_key:
            self.ocp.set_weights([self._w(blend(self.phase_weights[r.prev_phase], self.phase_weights[r.phase],
                                                r.blend)) for r in refs])
            self._weights_key = key
        return refs

    def compute(self, t: float, q: np.ndarray, v: np.ndarray, force_world: np.ndarray, task) -> StepOutput:
        """Solve from the measured joint state at time t (``force_world`` is ignored: no force feedback)."""
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            return StepOutput(None, None, "non-finite measurement")
        refs = self._set_references(t, task)
        x0 = np.concatenate([q, v])
        if self._last is None:
            xs, us = self.ocp.gravity_guess(x0)
        else:
            t_prev, res = self._last
            xs, us = shifted_warm_start(t, t_prev, res.xs, res.us, self.settings.dt, x0)
        return checked_plan(self, t, lambda: self.ocp.solve(x0, xs, us, self.settings.max_sqp_iters), refs,
                            self.ocp.solver)


CONTROLLERS = ("ffmpc", "classical")


def make_controller(kind: str, robot: RobotModel, collision_model, settings: MPCSettings, q0: np.ndarray,
                    **options):
    """The controller of name ``kind``: "ffmpc" (:class:`ForceFeedbackMPC`, the default) or "classical"
    (:class:`ClassicalMPC`, ``options`` go to it)."""
    if kind == "ffmpc":
        if options:
            raise ConfigError(f"the ffmpc controller takes no options, got {sorted(options)}")
        return ForceFeedbackMPC(robot, collision_model, settings, q0)
    if kind == "classical":
        return ClassicalMPC(robot, collision_model, settings, q0, **options)
    raise ConfigError(f"controller must be one of {', '.join(CONTROLLERS)}, got {kind!r}")
