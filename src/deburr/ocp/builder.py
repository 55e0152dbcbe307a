"""The force-feedback OCP: built once (:func:`build_ocp`), then updated and solved every MPC cycle.

Build separate from solve: references (``set_references``), weights (``set_phase_weights``) and the
contact anchor (``set_anchor``) change in place, per node, without rebuilding the problem.
"""

from __future__ import annotations

import os
import time
import warnings
from dataclasses import dataclass, field

import crocoddyl  # noqa: F401  (must be imported before mim_solvers: it loads the shared libraries)
import mim_solvers
import numpy as np

from deburr.contact.action import SoftContactActionModel
from deburr.contact.soft import ContactParams, SoftContactDynamics
from deburr.models.errors import ConfigError
from deburr.models.robot import RobotModel
from deburr.ocp.constraints import (CollisionConstraint, FrictionConeConstraint, JointLimitConstraint,
                                    TorqueLimitConstraint)
from deburr.ocp.phases import DEBURRING_WEIGHTS, PhaseWeights
from deburr.ocp.residuals import COST_TERMS


QP_KERNELS = ("fixed-size", "csqp")


def make_csqp(problem, qp_kernels: str = "fixed-size"):
    """A CSQP solver of ``problem``: deburr.native.FastCSQP for "fixed-size" where the native extension is built,
    else mim-solvers' SolverCSQP."""
    native_ext = _native_ext()
    if qp_kernels == "fixed-size" and native_ext is not None and hasattr(native_ext, "FastCSQP"):
        return native_ext.FastCSQP(problem)
    return mim_solvers.SolverCSQP(problem)


# threads of OCPConfig.threads = 0 ("auto"): the linearisation of a short horizon gains little beyond two
AUTO_THREADS = 2


@dataclass
class OCPConfig:
    contact: str = "3d"  # "1d" | "3d"
    dt: float = 0.02  # [s] node spacing
    n_nodes: int = 15  # number of running nodes N (N + 1 states)
    stiffness: tuple[float, float, float] = ContactParams.stiffness  # [N/m] K, world axes (default: ContactParams's)
    damping: tuple[float, float, float] = ContactParams.damping  # [N s/m] B, world axes
    kappa: float = 0.0  # [1/s] pull of lambda towards the anchored spring law
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)  # contact direction n (hole axis), world
    contact_frame: str = "tool_tip"
    weights: PhaseWeights = field(default_factory=lambda: DEBURRING_WEIGHTS)
    collision_pairs: tuple[tuple[str, str], ...] = ()  # (robot capsule, scene solid) names
    collision_eps: float = 0.01  # [m] signed-distance margin
    collision_slots: int = 0  # assignable collision slots on every node (pairs set by OCP.set_collision_slots)
    torque_limits: bool = True
    joint_limits: bool = True
    joint_limit_margin: float = 0.02  # [rad]
    max_sqp_iters: int = 3
    max_qp_iters: int = 25
    termination_tolerance: float = 1e-4  # KKT residual
    eps_abs: float = 1e-4  # QP absolute tolerance
    eps_rel: float = 0.0  # QP relative tolerance
    max_solve_time: float = float("inf")  # [s] wall-time budget of one solve (the solver stops when reached)
    # QP iterations the first SQP iteration of a solve runs whatever max_solve_time (at most max_qp_iters;
    # "fixed-size" kernels only; 0: CSQP's rule, under which a budget spent by the first linearisation ends the solve
    # with no step at all)
    min_qp_iters: int = 0
    # CSQP's ADMM: it checks QP convergence (and may update rho) every rho_update_interval QP iterations
    rho_update_interval: int = 25
    # CSQP changes rho at such a check only when its estimate differs from rho by more than this factor
    # (mim-solvers' default 5); a very large value keeps rho fixed, so that the checks only end converged QPs
    adaptive_rho_tolerance: int = 5
    rho: float = 0.1  # [-] ADMM penalty every solve starts from (mim-solvers' default 0.1)
    equality_qp_initial_guess: bool = True  # start each QP from the unconstrained LQR solution (an extra pass)
    # ADMM duals at the start of a controller step: "keep" (the solver's default: the last QP's, unshifted),
    # "shift" (moved on with the primal warm start; native step only), "reset" (zero)
    dual_warm_start: str = "keep"
    backend: str = "native"  # "native": C++ action models (deburr.native) | "python": the Python reference
    # friction pyramid on the predicted force (3D model), nodes 1..N while the contact model is on
    friction_cone: bool = False
    friction_cone_mu: float = 0.48  # [-] mu_c: the world's 0.6 times a safety factor 0.8
    friction_cone_faces: int = 8
    # threads of the problem's calc/calcDiff and of CSQP's parallel loops (Crocoddyl's OpenMP; 1: none). 0: "auto",
    # AUTO_THREADS (at most the machine's cores) where this process allows Crocoddyl's multithreading, else one
    # thread without complaint (OCP.threads says which); a number asked for explicitly is refused where it cannot be had
    threads: int = 1
    # the native backend's solver: "fixed-size" (deburr.native.FastCSQP: CSQP with its QP's ADMM iterations in
    # fixed-size kernels, the same iterates up to rounding) or "csqp" (mim-solvers' SolverCSQP as it is). The
    # Python backend, the reference, always runs mim-solvers' own.
    qp_kernels: str = "fixed-size"

    def __post_init__(self) -> None:
        if self.contact not in ("1d", "3d"):
            raise ConfigError(f"OCPConfig.contact must be '1d' or '3d', got {self.contact!r}")
        if self.qp_kernels not in QP_KERNELS:
            raise ConfigError(f"OCPConfig.qp_kernels must be one of {list(QP_KERNELS)}, got {self.qp_kernels!r}")
        if not (isinstance(self.dt, (int, float)) and 0 < self.dt <= 1.0):
            raise ConfigError(f"OCPConfig.dt must be in (0, 1] [s], got {self.dt!r}")
        if not (isinstance(self.n_nodes, int) and 1 <= self.n_nodes <= 1000):
            raise ConfigError(f"OCPConfig.n_nodes must be an integer in [1, 1000], got {self.n_nodes!r}")
        if not (isinstance(self.threads, int) and 0 <= self.threads <= 64):
            raise ConfigError(f"OCPConfig.threads must be an integer in [0, 64] (0: auto), got {self.threads!r}")
        for name in ("max_sqp_iters", "max_qp_iters", "rho_update_interval", "adaptive_rho_tolerance"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(f"OCPConfig.{name} must be an integer >= 1, got {v!r}")
        if not (isinstance(self.min_qp_iters, int) and self.min_qp_iters >= 0):
            raise ConfigError(f"OCPConfig.min_qp_iters must be an integer >= 0, got {self.min_qp_iters!r}")
        if not (isinstance(self.max_solve_time, (int, float)) and self.max_solve_time > 0):
            raise ConfigError(f"OCPConfig.max_solve_time must be > 0 [s] (inf: no budget), got {self.max_solve_time!r}")
        for name in ("termination_tolerance", "eps_abs", "eps_rel", "collision_eps", "joint_limit_margin"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ConfigError(f"OCPConfig.{name} must be a number >= 0, got {v!r}")
        if not (isinstance(self.collision_slots, int) and 0 <= self.collision_slots <= 64):
            raise ConfigError(f"OCPConfig.collision_slots must be an integer in [0, 64], got {self.collision_slots!r}")
        if not (isinstance(self.rho, (int, float)) and np.isfinite(self.rho) and self.rho > 0):
            raise ConfigError(f"OCPConfig.rho must be a number > 0, got {self.rho!r}")
        if self.dual_warm_start not in ("keep", "shift", "reset"):
            raise ConfigError(f"OCPConfig.dual_warm_start must be 'keep', 'shift' or 'reset', got {self.dual_warm_start!r}")
        if self.backend not in ("native", "python"):
            raise ConfigError(f"OCPConfig.backend must be 'native' or 'python', got {self.backend!r}")
        if self.friction_cone and self.contact != "3d":
            raise ConfigError("OCPConfig.friction_cone needs contact='3d' (the 1D force has no tangential part)")
        if not (isinstance(self.friction_cone_mu, (int, float)) and np.isfinite(self.friction_cone_mu)
                and self.friction_cone_mu > 0):
            raise ConfigError(f"OCPConfig.friction_cone_mu must be > 0, got {self.friction_cone_mu!r}")
        if not isinstance(self.weights, PhaseWeights):
            raise ConfigError("OCPConfig.weights must be a PhaseWeights")
        self.collision_pairs = tuple(tuple(p) for p in self.collision_pairs)

    def contact_params(self) -> ContactParams:
        return ContactParams(kind=self.contact, stiffness=tuple(self.stiffness), damping=tuple(self.damping),
                             kappa=self.kappa, normal=tuple(self.normal), frame=self.contact_frame)


@dataclass
class SolveResult:
    xs: np.ndarray  # (N+1, nx)
    us: np.ndarray  # (N, nu)
    iters: int
    qp_iters: int
    kkt: float
    cost: float
    ok: bool  # finite solution (usable)
    converged: bool  # the solver's own convergence flag
    time_ms: float  # wall time of the solve call [ms]

    def force(self) -> np.ndarray:
        """Predicted lambda along the horizon (N+1, m)."""
        return self.xs[:, 14:]


def _native_module():
    """:mod:`deburr.ocp.native_twin`, or None (with a one-line warning) when the compiled extension cannot be
    imported (the only import kept inside a function: the extension is optional)."""
    try:
        from deburr.ocp import native_twin
    except ImportError as exc:
        warnings.warn(f"deburr: native extension unavailable ({exc}); using the Python backend", stacklevel=3)
        return None
    return native_twin


def _native_ext():
    """The compiled extension module, or None when it cannot be imported (no warning: optional here)."""
    try:
        from deburr.native import _native
    except ImportError:
        return None
    return _native


_TERM_NAMES = frozenset(cls.name for cls in COST_TERMS)


class NodeTerms:
    """The cost terms of one node, one of each class of :data:`deburr.ocp.residuals.COST_TERMS` that applies
    (control terms on running nodes, the tangential force with the 3D model), by name (``terms.position``, ...;
    None for a term this node does not carry). References and weights are updated in place."""

    def __init__(self, dyn: SoftContactDynamics, terminal: bool):
        self.terminal = terminal
        self.terms = {cls.name: cls(dyn) for cls in COST_TERMS
                      if not (terminal and cls.uses_control) and not (cls.needs_3d and dyn.m != 3)}

    def __getattr__(self, name: str):
        if name in _TERM_NAMES:
            return self.__dict__["terms"].get(name)
        raise AttributeError(name)

    def costs(self) -> list:
        return list(self.terms.values())

    def apply(self, w: PhaseWeights) -> None:
        for term in self.terms.values():
            term.apply_phase_weights(w, self.terminal)


class OCP:
    """The shooting problem, its CSQP solver and per-node handles on references and weights."""

    def __init__(self, robot: RobotModel, collision_model, config: OCPConfig, x0: np.ndarray):
        self.robot = robot
        self.config = config
        native = _native_module() if config.backend == "native" else None
        self._native = native
        self.backend = "native" if native is not None else "python"
        # the Python dynamics and node terms are the source of every parameter; the native models copy them
        dyn_cls = native.LinkedDynamics if native is not None else SoftContactDynamics
        self.dyn = dyn_cls(robot.model, config.contact_params())
        dyn = self.dyn
        self.nx, self.nu, self.m, self.N = dyn.nx, dyn.nv, dyn.m, config.n_nodes
        x0 = self._check_x(x0, "x0")
        if (config.collision_pairs or config.collision_slots) and collision_model is None:
            raise ConfigError("OCPConfig.collision_pairs / collision_slots is set but no collision model was given")
        self.collision_constraints: list[CollisionConstraint] = []  # one per node
        self.nodes: list[NodeTerms] = []
        self.cone_constraints: list[tuple[int, FrictionConeConstraint]] = []  # (node, constraint)
        running = []
        for k in range(self.N + 1):
            terminal = k == self.N
            terms = NodeTerms(dyn, terminal)
            terms.apply(config.weights)
            cons = []
            if config.torque_limits and not terminal:
                cons.append(TorqueLimitConstraint(dyn, robot.torque_limit))
            if config.joint_limits:
                cons.append(JointLimitConstraint(dyn, robot.q_lower, robot.q_upper, config.joint_limit_margin))
            if config.collision_pairs or config.collision_slots:
                con = CollisionConstraint(dyn, collision_model, config.collision_pairs, config.collision_eps,
                                          n_slots=config.collision_slots)
                cons.append(con)
                self.collision_constraints.append(con)
            if config.friction_cone and k >= 1:
                # not on node 0: its force is the measured one, which the solver cannot change
                cone = FrictionConeConstraint(dyn, config.friction_cone_mu, config.friction_cone_faces,
                                              active=dyn.contact_active)
                cons.append(cone)
                self.cone_constraints.append((k, cone))
            model = SoftContactActionModel(dyn, config.dt, terms.costs(), cons, terminal=terminal)
            self.nodes.append(terms)
            if terminal:
                self.terminal_model = model
            else:
                running.append(model)
        self.running_models = running
        self.native_models = None
        self._collision_sets: list = []
        if native is not None:
            cache: dict = {}
            self.native_models = [native.native_twin(m, self.dyn.native, cache) for m in running + [self.terminal_model]]
            self._collision_sets = list(cache.values())
            self.problem = crocoddyl.ShootingProblem(x0, self.native_models[:-1], self.native_models[-1])
        else:
            self.problem = crocoddyl.ShootingProblem(x0, running, self.terminal_model)
        # One thread by default for calc/calcDiff and CSQP's backward pass: Crocoddyl's default (2 here) runs OpenMP
        # regions whose threads stalled solves for seconds when the cores were shared (measured). MPCSettings'
        # solver_threads sets more where the cores are the controller's.
        want = config.threads
        if want == 0:  # auto: Python action models run on one thread whatever Crocoddyl is told
            want = 1 if native is None else max(1, min(AUTO_THREADS, os.cpu_count() or 1))
        self.problem.nthreads = want
        if self.problem.nthreads != want and config.threads > 0:
            raise ConfigError(f"OCPConfig.threads = {config.threads}: Crocoddyl runs this problem on one thread (its "
                              "multithreading is off for good in a process once a Python action model exists in "
                              "it: the Python backend, or any Python-backend OCP built before)")
        self.threads = int(self.problem.nthreads)  # the threads the problem runs on
        self.solver = make_csqp(self.problem, config.qp_kernels if native is not None else "csqp")
        self.solver.max_qp_iters = config.max_qp_iters
        self.solver.termination_tolerance = config.termination_tolerance
        self.solver.eps_abs = config.eps_abs
        self.solver.eps_rel = config.eps_rel
        self.solver.max_solve_time = config.max_solve_time
        if config.min_qp_iters:
            if hasattr(self.solver, "min_qp_iters"):
                self.solver.min_qp_iters = config.min_qp_iters
            elif np.isfinite(config.max_solve_time):  # without a budget the floor changes nothing
                raise ConfigError("OCPConfig.min_qp_iters under a time budget needs the native extension's "
                                  "fixed-size QP kernels (backend='native', qp_kernels='fixed-size')")
        self.solver.rho_update_interval = config.rho_update_interval
        self.solver.adaptive_rho_tolerance = config.adaptive_rho_tolerance
        self.solver.equality_qp_initial_guess = config.equality_qp_initial_guess
        self._set_rho(config.rho)
        self.solver.with_callbacks = False
        self._step = None  # the native controller step, built on first use (controller_step())
        # whole-body slots handed to the native step and not yet written into the Python constraints: (slots, eps)
        self._pending_slots: tuple | None = None
        self.last: SolveResult | None = None
        x_ref = np.tile(x0, (self.N + 1, 1))
        self.set_references(x_ref=x_ref)

    def _set_rho(self, rho: float) -> None:
        """CSQP's initial ADMM penalty: only the native extension reaches it (mim-solvers' Python API resets it)."""
        native_ext = _native_ext()
        if native_ext is not None and hasattr(native_ext, "set_csqp_rho_base"):
            native_ext.set_csqp_rho_base(self.solver, float(rho))
        elif rho != 0.1:
            raise ConfigError("OCPConfig.rho other than 0.1 needs the native extension")

    def native_extension(self):
        """The compiled extension module this problem's native models come from (None with the Python backend)."""
        return None if self.native_models is None else self._native._native

    def controller_step(self, reject_ratio: float = float("inf")):
        """The native :class:`ControllerStep` of this problem (native backend only; None otherwise): one call per
        controller step sets the contact, references, weights and the friction cone's rows in the native models and
        solves; :meth:`set_collision_slots` then hands the whole-body slots to it as arrays. It owns the parameters:
        the Python node terms keep the values they had (use set_references / set_phase_weights to write all
        parameters from Python again). A solution whose torque exceeds ``reject_ratio`` x the limits is rejected:
        the next step warm-starts from the last accepted one."""
        if self.native_models is None:
            return None
        if self._step is None:
            native_ext = self._native._native
            self._step = native_ext.ControllerStep(self.native_models, self.solver, np.asarray(self.dyn.K_active, float),
                                                   np.asarray(self.dyn.B_active, float),
                                                   np.asarray(self.robot.torque_limit, float), float(reject_ratio))
            self._step.dual_warm_start = {"keep": native_ext.DUALS_KEEP, "shift": native_ext.DUALS_SHIFT,
                                          "reset": native_ext.DUALS_RESET}[self.config.dual_warm_start]
            if self.cone_constraints:
                self._step.set_friction_cone(float(self.config.friction_cone_mu))
        return self._step

    # ---------------------------------------------------------------------------------------------
    def _check_x(self, x, name):
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (self.nx,) or not np.all(np.isfinite(x)):
            raise ConfigError(f"{name} must be {self.nx} finite numbers (q, v, lambda), got shape {x.shape}")
        return x

    def _per_node(self, arr, name, shape):
        a = np.asarray(arr, dtype=float)
        if a.shape == shape:
            a = np.broadcast_to(a, (self.N + 1,) + shape)
        if a.shape != (self.N + 1,) + shape or not np.all(np.isfinite(a)):
            raise ConfigError(f"{name} must have shape {(self.N + 1,) + shape} (or {shape}), got {np.shape(arr)}")
        return a

    def models(self) -> list[SoftContactActionModel]:
        return self.running_models + [self.terminal_model]

    def set_phase_weights(self, node_weights) -> None:
        """One PhaseWeights for every node, or a list of N+1 of them."""
        if isinstance(node_weights, PhaseWeights):
            node_weights = [node_weights] * (self.N + 1)
        node_weights = list(node_weights)
        if len(node_weights) != self.N + 1 or not all(isinstance(w, PhaseWeights) for w in node_weights):
            raise ConfigError(f"set_phase_weights needs {self.N + 1} PhaseWeights, got {len(node_weights)}")
        for terms, w in zip(self.nodes, node_weights):
            terms.apply(w)
        self._sync_native()

    def set_references(self, p_ref=None, R_ref=None, f_ref=None, n=None, x_ref=None) -> None:
        """Per-node references: p_ref (N+1, 3) [m], R_ref (N+1, 3, 3) tip_to_world, f_ref (N+1,) [N]
        normal force (environment on robot, along n), n (3,) contact direction, x_ref (N+1, nx)."""
        if n is not None:
            n = np.asarray(n, dtype=float).reshape(3)
            self.dyn.set_normal(n)
            for terms in self.nodes:
                terms.normal_force.n = self.dyn.n.copy()
                if terms.tangential_force is not None:
                    terms.tangential_force.n = self.dyn.n.copy()
        if p_ref is not None:
            p = self._per_node(p_ref, "p_ref", (3,))
            for terms, pk in zip(self.nodes, p):
                terms.position.p_ref = pk.copy()
        if R_ref is not None:
            R = self._per_node(R_ref, "R_ref", (3, 3))
            for terms, Rk in zip(self.nodes, R):
                terms.orientation.R_ref = Rk.copy()
        if f_ref is not None:
            f = np.asarray(f_ref, dtype=float)
            f = np.broadcast_to(f, (self.N + 1,)) if f.ndim == 0 else f
            if f.shape != (self.N + 1,) or not np.all(np.isfinite(f)):
                raise ConfigError(f"f_ref must be a number or have shape ({self.N + 1},), got {np.shape(f_ref)}")
            for terms, fk in zip(self.nodes, f):
                terms.normal_force.f_ref = float(fk)
        if x_ref is not None:
            x = self._per_node(x_ref, "x_ref", (self.nx,))
            for terms, xk in zip(self.nodes, x):
                terms.state.x_ref = xk.copy()
        self._sync_cone()
        self._sync_native()

    def _sync_cone(self) -> None:
        """Friction-cone rows on while the contact model is on, off (upper bound +BIG) in free motion."""
        active = bool(self.dyn.contact_active)
        models = self.models()
        for k, con in self.cone_constraints:
            if con.active != active:
                con.set_active(active)
                models[k].refresh_bounds()
                if self.native_models is not None:
                    self._native.push_params(models[k], self.native_models[k])

    def predicted_cone_margin(self, xs: np.ndarray | None = None, n: np.ndarray | None = None) -> float:
        """max over nodes 1..N of |lambda_perp| - mu_c lambda_par [N] of the predicted forces (``xs``, default the
        last solve) about the unit contact direction ``n`` (default the dynamics' normal): <= 0 when every predicted
        force is inside the round cone of mu_c; nan without a cone."""
        if not self.cone_constraints:
            return float("nan")
        xs = self.last.xs if xs is None else np.asarray(xs)
        lam = xs[1:, self.nx - self.m:]
        n = self.dyn.n if n is None else np.asarray(n, dtype=float)
        par = lam @ n
        perp = np.linalg.norm(lam - par[:, None] * n[None, :], axis=1)
        return float(np.max(perp - self.config.friction_cone_mu * par))

    def _sync_native(self) -> None:
        """Copy the Python terms' weights, references and bounds, and the dynamics' parameters, into the native
        models (no-op for the Python backend)."""
        if self.native_models is None:
            return
        self._flush_slots()
        self._native.push_dynamics(self.dyn, self.dyn.native)
        for model, nmodel in zip(self.models(), self.native_models):
            self._native.push_params(model, nmodel)

    def collision_slots(self) -> list[int | None]:
        """Pair index (in the collision model's collisionPairs) held by each assignable collision slot."""
        if self._pending_slots is not None:
            return list(self._pending_slots[0])
        return self.collision_constraints[0].slot_pairs() if self.collision_constraints else []

    def set_scene_placement(self, gid: int, placement) -> None:
        """Scene solid ``gid`` of the collision model is now at ``placement`` (pin.SE3): the native collision sets'
        copies follow (the Python constraints read the collision model itself)."""
        for cs in self._collision_sets:
            cs.set_placement(gid, placement)

    def set_collision_slots(self, slots, eps=None) -> None:
        """Put pairs into the assignable collision slots of every node: ``slots`` has one entry per slot, a
        pair index or None (an empty slot: a zero row with infinite bounds); ``eps`` [m] per slot (None: the
        configured margin), or one row per node (N+1, slots): a lower bound per node and slot (see
        ``ForceFeedbackMPC.select_pairs``: a pair already inside its margin gets bounds the plan can meet). Nothing is
        rebuilt: the constraint dimension stays the same. Once the native controller step exists
        (:meth:`controller_step`) the slots go to it in one call (pair indices and margins as arrays: its collision
        sets and the rows' bounds on every node); the Python constraints catch up only when the Python side writes
        the parameters again (set_references, set_phase_weights, solve)."""
        if not self.collision_constraints or self.collision_constraints[0].n_slots == 0:
            raise ConfigError("set_collision_slots: this OCP has no assignable collision slots (collision_slots=0)")
        slots = list(slots)
        con0 = self.collision_constraints[0]
        if len(slots) != con0.n_slots:
            raise ConfigError(f"set_collision_slots needs {con0.n_slots} entries (pair index or None), got {len(slots)}")
        n_nodes = len(self.collision_constraints)
        eps_arr = np.full((1, len(slots)), con0.eps) if eps is None else np.atleast_2d(np.asarray(eps, dtype=float))
        if eps_arr.shape not in ((1, len(slots)), (n_nodes, len(slots))):
            raise ConfigError(f"set_collision_slots: eps needs {len(slots)} margins, or {n_nodes} rows of them "
                              f"(one per node), got shape {eps_arr.shape}")
        if self._step is not None:
            n_pairs = len(con0.gm.collisionPairs)
            idx = np.array([-1 if p is None else int(p) for p in slots], dtype=np.int32)
            if np.any(idx >= n_pairs):
                raise ConfigError(f"set_collision_slots: pair indices below {n_pairs} needed")
            self._step.set_collision_slots(idx, eps_arr)
            self._pending_slots = (slots, eps_arr)
            return
        self._pending_slots = None
        self._write_slots(slots, eps_arr)

    def _flush_slots(self) -> None:
        """Write slots handed only to the native step into the Python constraints (and the native bounds again)."""
        if self._pending_slots is not None:
            slots, eps = self._pending_slots
            self._pending_slots = None
            self._write_slots(slots, eps)

    def _write_slots(self, slots, eps: np.ndarray) -> None:
        """``eps``: (1, slots) the same margins on every node, or (N+1, slots) one row per node."""
        for k, con in enumerate(self.collision_constraints):
            con.set_slots(slots, eps[k if eps.shape[0] > 1 else 0])
        for model in self.models():
            model.refresh_bounds()
        if self.native_models is None:
            return
        con = self.collision_constraints[0]
        for cs in self._collision_sets:
            self._native.push_slots(con, cs)
        for model, nmodel in zip(self.models(), self.native_models):
            self._native.push_bounds(model, nmodel)

    def set_anchor(self, p_c) -> None:
        """Anchor p_c [m] (world) of the spring law (used by the kappa consistency term)."""
        self.dyn.set_anchor(p_c)

    # ---------------------------------------------------------------------------------------------
    def tau_ref(self, x: np.ndarray) -> np.ndarray:
        """Gravity compensation of state x: g(q) - J^T f - tau_ext [N m] (the controls that hold it still)."""
        ctx = self.dyn.create_context()
        self.dyn.kinematics(ctx, self._check_x(x, "x"))
        return self.nodes[0].control.tau_ref(ctx) - self.dyn.tau_ext

    def default_guess(self, x0: np.ndarray):
        u0 = self.tau_ref(x0)
        return [x0.copy() for _ in range(self.N + 1)], [u0.copy() for _ in range(self.N)]

    def solve(self, x0, xs_init=None, us_init=None, max_sqp_iters: int | None = None) -> SolveResult:
        x0 = self._check_x(x0, "x0")
        self.problem.x0 = x0
        if xs_init is None or us_init is None:
            xs_g, us_g = self.default_guess(x0)
            xs_init = xs_g if xs_init is None else xs_init
            us_init = us_g if us_init is None else us_init
        xs_init = [np.asarray(x, dtype=float).copy() for x in xs_init]
        us_init = [np.asarray(u, dtype=float).copy() for u in us_init]
        if len(xs_init) != self.N + 1 or len(us_init) != self.N:
            raise ConfigError(f"warm start needs {self.N + 1} states and {self.N} controls, "
                              f"got {len(xs_init)} and {len(us_init)}")
        xs_init[0] = x0.copy()
        self._flush_slots()
        self._sync_cone()
        if self.native_models is not None:
            self._native.push_dynamics(self.dyn, self.dyn.native)  # also catches parameters written directly on self.dyn
        iters = max_sqp_iters or self.config.max_sqp_iters
        t0 = time.perf_counter()
        converged = bool(self.solver.solve(xs_init, us_init, iters, False))
        elapsed = (time.perf_counter() - t0) * 1e3
        xs = np.array([np.array(x) for x in self.solver.xs])
        us = np.array([np.array(u) for u in self.solver.us])
        res = SolveResult(xs=xs, us=us, iters=int(self.solver.iter), qp_iters=int(self.solver.qp_iters),
                          kkt=float(self.solver.KKT), cost=float(self.solver.cost),
                          ok=bool(np.all(np.isfinite(xs)) and np.all(np.isfinite(us))), converged=converged,
                          time_ms=elapsed)
        self.last = res
        return res

    def shift_warm_start(self, result: SolveResult | None = None):
        """Warm start for the next cycle: drop the first node, repeat the last (lists of arrays)."""
        res = result or self.last
        if res is None:
            raise RuntimeError("shift_warm_start needs a previous solve")
        xs = [x.copy() for x in res.xs[1:]] + [res.xs[-1].copy()]
        us = [u.copy() for u in res.us[1:]] + [res.us[-1].copy()]
        return xs, us

    def calc_diff_time_ms(self, xs, us, repeats: int = 20) -> float:
        """Mean time [ms] of one problem calc + calcDiff at (xs, us)."""
        xs = [np.asarray(x, dtype=float) for x in xs]
        us = [np.asarray(u, dtype=float) for u in us]
        t0 = time.perf_counter()
        for _ in range(repeats):
            self.problem.calc(xs, us)
            self.problem.calcDiff(xs, us)
        return (time.perf_counter() - t0) * 1e3 / repeats


def build_ocp(robot: RobotModel, collision_model, config: OCPConfig, x0: np.ndarray) -> OCP:
    """Build the soft-contact OCP (weights from ``config.weights`` on every node)."""
    return OCP(robot, collision_model, config, x0)
