"""The force-feedback MPC controller: measurement in, torque plan out.

:class:`ForceFeedbackMPC` wraps the soft-contact OCP of :mod:`deburr.ocp` with what a control loop
needs: the state ``x0 = (q, v, lambda)`` from a measurement (lambda = filtered F/T force), the
task's references on every node, the phase weights blended in time, the warm start shifted by the
time elapsed since the last solve, and a verdict on the solution (finite, within torque limits).
It knows nothing about the simulator, so the same object can be wrapped for a real robot.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from deburr.contact.soft import ContactParams
from deburr.control.interp import TorquePlan
from deburr.control.localise import PartLocaliser
from deburr.control.observer import MomentumObserver
from deburr.models.errors import ConfigError
from deburr.models.proximity import NearPair, PairRanker, assign_slots
from deburr.models.robot import RobotModel
from deburr.ocp import QP_KERNELS, OCPConfig, SolveResult, blend, build_ocp
from deburr.ocp.phases import (DEBURRING_WEIGHTS, FORCE_RATE, WEIGHT_COLUMNS, Phase, node_weight_matrix,
                               phase_weights)
from deburr.task.timeline import TaskRef, TaskRefs


def stack_refs(refs: list[TaskRef]) -> TaskRefs:
    """Per-instant references stacked into arrays (for a task without ``at_many``)."""
    return TaskRefs(np.array([int(r.phase) for r in refs]), np.array([int(r.prev_phase) for r in refs]),
                    np.array([r.blend for r in refs], float), np.array([r.p_ref for r in refs], float),
                    np.array([r.R_ref for r in refs], float), np.array([r.f_ref for r in refs], float),
                    np.array([r.q_ref for r in refs], float), np.array([r.v_ref for r in refs], float),
                    np.array([r.in_contact for r in refs], bool))


def _interp_rows(values: np.ndarray, ks: np.ndarray) -> np.ndarray:
    """Rows of ``values`` (M, n) linearly interpolated at fractional indices ``ks`` >= 0 (held at the end)."""
    last = values.shape[0] - 1
    k0 = np.minimum(np.floor(ks).astype(int), last)
    k1 = np.minimum(k0 + 1, last)
    a = (ks - np.floor(ks))[:, None]
    return (1.0 - a) * values[k0] + a * values[k1]


def shifted_warm_start(t: float, t_prev: float, xs_prev: np.ndarray, us_prev: np.ndarray, dt: float,
                       x0: np.ndarray):
    """The solution of time ``t_prev`` moved on by (t - t_prev) / dt nodes (linear interpolation along
    the nodes, the last node held), its first state replaced by the measured ``x0``."""
    ks = np.arange(xs_prev.shape[0]) + max(t - t_prev, 0.0) / dt  # new nodes in the old solution's index
    xs = _interp_rows(xs_prev, ks)
    us = _interp_rows(us_prev, ks[:-1])
    xs[0] = x0
    return list(xs), list(us)


# A plan asking for more than this multiple of a joint's torque limit is garbage and never reaches the
# motors (fallback); below it, an unconverged iterate is saturated at the limits (counted).
TORQUE_REJECT_RATIO = 1.5
# [N] a predicted force farther than this outside the friction cone of mu_c counts as a violated plan
CONE_TOL_N = 1e-3
# [-] the solver's time is at least this share of the MPC period, whatever the step spent before it
MIN_SOLVE_SHARE = 0.2
DISTURBANCE_LIMIT_SHARE = 0.5  # [-] MPCSettings.disturbance_observer: the estimate within this share of each torque limit
# [m] a pair inside its margin may come this much closer at nodes 0 and 1 than measured (see _recovery_bounds)
COLLISION_RECOVERY_TOL = 5e-4
# [m/s^2] deceleration of the distance a pair inside its margin that is still closing in is allowed (see _recovery_bounds)
COLLISION_BRAKE_ACC = 1.0
# The phases whose joint reference starts at the measured configuration and fades into the task's (_anchored): the
# trajectory following, and the retract, whose posture weight brings the arm back to the pre-contact configuration
# (switched on at once, it swung joint 1 up to its speed limit 0.14 s into Scenario 1's retract: 0.83-1.00 of it)
ANCHORED_PHASES = (Phase.TRAJECTORY, Phase.RETRACT)
DESCENT_DAMPING = 0.05  # [m] damping of the tip Jacobian's least-squares inverse (MPCSettings.descent_velocity)
# [-] the largest share of a joint's speed limit the fading offset of an anchored reference may ask
ANCHOR_SPEED_SHARE = 0.5
# [m/s], [rad/s] the largest tip speed and tool rotation rate the fading offset of the tool's references may ask, when
# they are anchored too (ForceFeedbackMPC.resume)
ANCHOR_TIP_SPEED = 0.1
ANCHOR_TIP_RATE = 0.5
# [s] step of the latency prediction: the loop commands one torque per millisecond (1 kHz interpolation)
PREDICT_STEP_S = 1e-3
LOCATE_MIN_STEPS = 50  # MPCSettings.part_localisation: deburring steps a seat's mean needs to be offered
LATENCY_WINDOW = 25  # [steps] MPCSettings.latency_adaptive: the steps whose median wall time sets the latency
# [steps] the solve budget: the steps whose median tail (from the solver's return to the step's end: the plan's checks
# and wrapping, ~0.1-0.2 ms) the solver leaves to the step's end (MPCSettings.solve_budget)
TAIL_WINDOW = 25
# mu_c of the friction cone = this factor times the friction coefficient the controller is told (the paper's 0.6)
CONE_SAFETY_FACTOR = 0.8


@dataclass
class MPCSettings:
    contact: str = "3d"  # "1d" | "3d"
    rate_hz: float = 200.0  # [Hz] solve rate
    horizon_s: float = 0.3  # [s]
    n_nodes: int = 15
    max_sqp_iters: int = 3
    max_qp_iters: int = 150
    stiffness: float = ContactParams.stiffness[0]  # [N/m] K of the soft-contact model, every axis
    damping: float = ContactParams.damping[0]  # [N s/m] B
    collision_pairs: tuple[tuple[str, str], ...] = ()  # "paper": the fixed (robot capsule, scene solid) pairs
    collision_eps: float = 0.01  # [m]
    # "paper": only ``collision_pairs``; "wholebody": every robot capsule against every scene solid, the
    # nearest ``collision_slots`` pairs within ``collision_activation`` chosen each step from the measured q
    collision: str = "paper"
    collision_slots: int = 8
    collision_activation: float = 0.08  # [m]
    collision_lookahead: bool = True  # also rank at the middle and last states of the previous plan
    # rank every robot-scene pair at every k-th step only; the steps between keep the slots' pairs and refresh only
    # their distances at the measured q (which the recovery bounds need). A pair outside the slots then joins them up
    # to k - 1 periods late, at the activation distance, far outside any margin (README, "Ranking every k-th step")
    collision_rank_every: int = 1
    collision_eps_body: float = 0.005  # [m] "wholebody" margin of the links and the sensor (the wrist works
    # in a channel about 2 cm wider than itself on each side; seated there, IK postures keep 5-7 mm)
    collision_eps_tool: float = 0.003  # [m] "wholebody" margin of the tool shaft and tip (seated: 7-9 mm)
    # [s] "wholebody": a pair inside its margin at the measured q is bounded by a margin recovered with this time
    # constant instead of the full margin on every node (an infeasible QP; ForceFeedbackMPC._recovery_bounds); 0: off
    collision_recovery_s: float = 0.1
    # "wholebody": while a pair stays inside its margin, the bounds of nodes 2.. never go below the lowest they have
    # been since it came inside (a floor), instead of following each step's measured distance down; nodes 0 and 1
    # keep the measured one (they can hardly move). Re-based at every step, bounds that an unconverged QP misses by a
    # few tenths of a millimetre let the arm creep on into the scene at that rate (Scenario 2, hole 1, link 5
    # against rib_left: 11 mm past its margin over 0.35 s, ideal timing; _recovery_bounds)
    collision_floor: bool = True
    # Guarded contact onset: in a contact phase the soft-contact model (and the force references) take over only once
    # the measured normal force reaches contact_onset_N [N]; until then the tip keeps the pre-contact weights and a
    # reference that goes on past the phase's own, along -n, at guard_speed [m/s] up to guard_depth [m], and the force
    # ramp starts at the touch. (Switched on with the phase, a spring anchored at a tip still in the air is pressed by
    # moving: the damping term B v gives the wanted force at v = f / B, and the tip met the seat at 53 mm/s and
    # bounced: hole 2 of the workpiece.) 0: the contact model switches on with the phase.
    # [s] the joint reference of a trajectory-following phase starts at the measured configuration and blends into
    # the task's path over this time (see ForceFeedbackMPC._anchored); 0: the path as it is
    reference_blend_s: float = 1.0
    # While the tip reference moves in the pre-contact phase (the descent to the seat, and the guarded move after
    # it), the joint velocity reference of those nodes is the velocity that moves the tip along it at the measured
    # configuration (the damped least-squares inverse of the tip Jacobian applied to the reference's rate, with no
    # rotation), instead of zero: the velocity term of the pre-contact weights otherwise brakes the descent (Scenario 3,
    # far holes: the tip 6 mm behind and 3.8 mm beside its reference at the touch). False: zero (the task's own).
    descent_velocity: bool = False
    # [1/(rad^2 s)] posture weight of the insertion and the deburring towards the joint path of a task's planned passes
    # (HoleTask.pass_q: the postures of the planned tilts, kept dexterous and clear, deburr.planning.passes), with the
    # path's rate as the velocity reference; the insertion's reference starts at the measured configuration and fades
    # into the seated posture (as ANCHORED_PHASES). Without it the contact phases leave the arm's redundant degree of
    # freedom free: in Scenario 2 it drifted up to 0.9 rad from the seated posture over the passes, into a wrist
    # near-singularity where the tool lagged its tilted reference by 14 deg and caught up at 1.6 rad/s, bouncing the
    # tip off its seat (README, "The passes' joint path"). 0: off; tasks without a pass plan are not affected.
    contact_posture: float = 0.0
    contact_onset_N: float = 2.0
    # [N], [m] A touch at the seat counts at a lower force: once the tip (forward kinematics of the measured q) is
    # within contact_onset_seat_radius of the task's seat, a measured normal force of contact_onset_seat_N is the
    # touch. On the workpiece the guarded descent can rest on its countersink at 1-2 N, the links' collision margins
    # holding the arm back from pressing harder, below contact_onset_N: the model then never gets its contact and
    # plans the guard's free descent, which the margins block, until the tip walks off the seat (Scenario 2, hole 1,
    # measured timing: 4 of 9 runs; README, "The touch at the seat"). Away from the seat the onset stays
    # contact_onset_N (lowered everywhere, a 1 N reading pressed hole 2 beside its hole). 0: off.
    contact_onset_seat_N: float = 1.0
    contact_onset_seat_radius: float = 0.0015
    guard_speed: float = 0.01
    guard_depth: float = 0.01
    # [N/m] Seat spring: at the first deburring step the tip's position (forward kinematics of the measured q) is
    # registered as the seat of that hole, and from then on, while the contact model is on, the controller regulates
    # the measured force plus seat_stiffness x the tip's in-plane displacement from that seat. Leaning against that
    # added tangential force as against a real one, the plan pushes a tip that creeps off the seat back with it. The
    # model's own anchor is re-estimated from each measurement, so it keeps no memory of where the seat was: a tip
    # climbing its countersink under a steady tangential force (high joint friction in the robustness campaign) went
    # unopposed until it slipped (README, "Seat spring"). 0: off. Acts on the 3D model (the 1D one has no tangential
    # force).
    seat_stiffness: float = 5000.0
    seat_deadband: float = 5e-4  # [m] the seat spring acts only beyond this in-plane distance from the seat
    # [1/s] Disturbance observer (deburr.control.observer.MomentumObserver): the bandwidth of the generalized-momentum
    # estimate of the external joint torque beyond the measured contact force (a push on a link, unmodelled friction),
    # fed every physics step by the closed loop (ForceFeedbackMPC.observe) and added to the model's controls in every
    # step's solve (SoftContactDynamics.tau_ext), within DISTURBANCE_LIMIT_SHARE of the torque limits. 0: off (README,
    # "Disturbance observer").
    disturbance_observer: float = 0.0
    # [N m s/rad] joint damping about the plan at the motors' rate: each 1 kHz command is the plan's torque plus this
    # gain times (planned - measured joint velocity) (TorquePlan.command). 0: the interpolated torques alone (the paper)
    velocity_feedback: float = 0.0
    # Part localisation (deburr.control.localise): the tip centre averaged over each hole's deburring phase (forward
    # kinematics of the measured joints; the tip pivots in its seat there) is offered, when that phase ends, to a fit
    # of the workpiece's placement error (a rigid transform, from the model's seated tip centres to the measured ones),
    # and each later task's hole, and every solid of the controller's collision model but the table, is moved by the
    # fit when that task starts (ForceFeedbackMPC.move_scene), so the tip goes where the part is (README, "Part
    # localisation"). False: the model's holes.
    part_localisation: bool = False
    # [s] latency compensation: the step solves from the state its model predicts this far after the measurement
    # under the torques already committed (the plan running), and its plan starts there (the loop applies it then, or
    # when it is ready if later). 0: off, the plan starts at the measurement. Scenario 2 (one period): README, "Latency"
    latency_s: float = 0.0
    # measured timing: the latency compensation predicts to where the plan will start, the median wall time of the
    # last LATENCY_WINDOW controller steps rounded up to PREDICT_STEP_S (at least latency_s), instead of latency_s
    # alone: on a host where most steps take 2-3 ms a plan predicted 2 ms ahead reached the motors 1 ms later than its
    # prediction (README, "Latency that follows the step time"). False: latency_s
    latency_adaptive: bool = False
    solve_timing: str = "measured"  # "measured": a plan reaches the motors after its solve time; "ideal": at once
    # [-] share of the MPC period the whole controller step may use: the solver stops at what the step has left of it
    # when it starts, less what the step's end (after the solver returns) took in the last TAIL_WINDOW steps (median),
    # and at least MIN_SOLVE_SHARE of the period; 0: no budget. Measured timing only (budget_s)
    solve_budget: float = 0.6
    # [-] with a budget, the native step does not start an SQP iteration that would not finish in it: it stops after
    # an iteration when the time used plus iteration_fit x that iteration's duration passes the budget
    # (deburr::ControllerStep::iteration_fit); 0: off, mim-solvers' budget alone
    iteration_fit: float = 0.0
    # [QP iterations] the first SQP iteration of every solve runs at least this many QP iterations whatever the
    # budget (deburr::FastCSQP::min_qp_iters), so that a step whose first linearisation spent the budget still
    # answers its measurement instead of replaying the last plan; 0: the budget alone (then such a step returns
    # the shifted warm start unchanged)
    min_qp_iters: int = 0
    friction_cone: bool = False  # friction pyramid on the predicted force (3D model only)
    friction_cone_mu: float = CONE_SAFETY_FACTOR * 0.6  # [-] mu_c: the friction 0.6 times the safety factor 0.8
    # [s/N^2] force-rate weight of the contact phases (deburr.ocp.phases.FORCE_RATE, the published value,
    # unless a preset sets its own: it sets how fast the planned force loop is, see MPC_PRESETS)
    force_rate: float = FORCE_RATE
    # CSQP settings (see deburr.ocp.OCPConfig), chosen by measurement (README, "Solver settings"). The QP is checked
    # for convergence (and rho adapted) every rho_update_interval iterations; the warm-started QPs of Scenario 1
    # mostly run to their cap, where checking every 5 instead of 25 doubled the step (5x the rho updates), so 25
    # stays (a small QP cap checked at the cap is cheaper, but see the Scenario 2 preset). The initial guess of each QP is
    # an extra backward pass per SQP iteration that changed neither the KKT residual nor the tracking; shifting the
    # duals changed nothing (the constraints are inactive while deburring); rho and eps_abs: mim-solvers' defaults
    rho_update_interval: int = 25  # [QP iterations] between QP convergence checks / rho updates
    # [-] a check changes rho only when CSQP's estimate is this factor off (mim-solvers' default 5); very large:
    # rho stays fixed and the checks only end converged QPs
    adaptive_rho_tolerance: int = 5
    rho: float = 0.1  # [-] initial ADMM penalty of every solve
    eps_abs: float = 1e-4  # QP absolute tolerance
    equality_qp_initial_guess: bool = False  # start each QP from the unconstrained solution (an extra pass)
    dual_warm_start: str = "keep"  # "keep" | "shift" | "reset": the ADMM duals at the start of a step
    backend: str = "native"  # "native": C++ models | "python": the Python reference models
    # threads of the OCP's calc/calcDiff over the nodes and of CSQP's parallel loops (Crocoddyl's OpenMP, see
    # deburr.ocp.OCPConfig.threads). 1: one thread; 0: "auto", two where the machine has them and the process allows
    # Crocoddyl's multithreading, else one (the Scenario 2 preset). More only where the cores are the controller's: on
    # shared cores OpenMP's threads stalled solves for seconds (README, "Solver threads")
    solver_threads: int = 1
    # with the native backend: the whole step in one native call (the default; False: the Python path, the tested
    # reference, which sets every node's references and weights from Python). Both carry the force-rate weights,
    # the friction cone's switching and the whole-body slots (tests/control/test_native_step.py holds them equal);
    # with backend="python" (or without the compiled extension) the Python path serves
    native_step: bool = True
    # with the native backend: "fixed-size" runs each QP's ADMM iterations in fixed-size kernels
    # (deburr.native.FastCSQP, the same iterates as mim-solvers' CSQP up to rounding), "csqp" mim-solvers' own
    qp_kernels: str = "fixed-size"

    def __post_init__(self) -> None:
        if self.contact not in ("1d", "3d"):
            raise ConfigError(f"MPC contact must be '1d' or '3d', got {self.contact!r}")
        if self.qp_kernels not in QP_KERNELS:
            raise ConfigError(f"MPC qp_kernels must be one of {list(QP_KERNELS)}, got {self.qp_kernels!r}")
        if self.backend not in ("native", "python"):
            raise ConfigError(f"MPC backend must be 'native' or 'python', got {self.backend!r}")
        if self.solve_timing not in ("measured", "ideal"):
            raise ConfigError(f"solve_timing must be 'measured' or 'ideal', got {self.solve_timing!r}")
        if self.collision not in ("paper", "wholebody"):
            raise ConfigError(f"MPC collision must be 'paper' or 'wholebody', got {self.collision!r}")
        if self.collision == "wholebody" and not (isinstance(self.collision_slots, int) and self.collision_slots >= 1):
            raise ConfigError(f"MPC collision_slots must be an integer >= 1, got {self.collision_slots!r}")
        if not (isinstance(self.collision_rank_every, int) and not isinstance(self.collision_rank_every, bool)
                and self.collision_rank_every >= 1):
            raise ConfigError(f"MPC collision_rank_every must be an integer >= 1, got {self.collision_rank_every!r}")
        if self.dual_warm_start not in ("keep", "shift", "reset"):
            raise ConfigError(f"dual_warm_start must be 'keep', 'shift' or 'reset', got {self.dual_warm_start!r}")
        if not (isinstance(self.solver_threads, int) and 0 <= self.solver_threads <= 64):
            raise ConfigError(f"solver_threads must be an integer in [0, 64] (0: auto), got {self.solver_threads!r}")
        if not (isinstance(self.adaptive_rho_tolerance, int) and self.adaptive_rho_tolerance >= 1):
            raise ConfigError(f"adaptive_rho_tolerance must be an integer >= 1, got {self.adaptive_rho_tolerance!r}")
        if isinstance(self.min_qp_iters, bool) or not (isinstance(self.min_qp_iters, int) and self.min_qp_iters >= 0):
            raise ConfigError(f"min_qp_iters must be an integer >= 0, got {self.min_qp_iters!r}")
        if not (isinstance(self.rho_update_interval, int) and self.rho_update_interval >= 1):
            raise ConfigError(f"rho_update_interval must be an integer >= 1, got {self.rho_update_interval!r}")
        if not (self.rho > 0 and self.eps_abs >= 0):
            raise ConfigError(f"rho must be > 0 and eps_abs >= 0, got {self.rho!r}, {self.eps_abs!r}")
        if not (self.rate_hz > 0 and self.horizon_s > 0 and self.n_nodes >= 1):
            raise ConfigError("MPC rate_hz, horizon_s and n_nodes must be positive")
        if self.friction_cone and self.contact != "3d":
            raise ConfigError("the friction cone needs the 3D contact model (contact='3d')")
        if not (np.isfinite(self.velocity_feedback) and self.velocity_feedback >= 0):
            raise ConfigError(f"MPC velocity_feedback must be a number >= 0 [N m s/rad], got {self.velocity_feedback!r}")
        if not (np.isfinite(self.disturbance_observer) and self.disturbance_observer >= 0):
            raise ConfigError(f"MPC disturbance_observer must be a number >= 0 [1/s], got {self.disturbance_observer!r}")
        if not (np.isfinite(self.contact_posture) and self.contact_posture >= 0):
            raise ConfigError(f"MPC contact_posture must be a number >= 0 [1/(rad^2 s)], got {self.contact_posture!r}")
        if not (np.isfinite(self.reference_blend_s) and self.reference_blend_s >= 0):
            raise ConfigError(f"MPC reference_blend_s must be a number >= 0 [s], got {self.reference_blend_s!r}")
        if not all(np.isfinite(x) and x >= 0 for x in (self.contact_onset_N, self.guard_speed, self.guard_depth)):
            raise ConfigError("MPC contact_onset_N, guard_speed and guard_depth must be numbers >= 0, got "
                              f"{self.contact_onset_N!r}, {self.guard_speed!r}, {self.guard_depth!r}")
        if not all(np.isfinite(x) and x >= 0 for x in (self.contact_onset_seat_N, self.contact_onset_seat_radius)):
            raise ConfigError("MPC contact_onset_seat_N and contact_onset_seat_radius must be numbers >= 0, got "
                              f"{self.contact_onset_seat_N!r}, {self.contact_onset_seat_radius!r}")
        if not (np.isfinite(self.seat_stiffness) and self.seat_stiffness >= 0):
            raise ConfigError(f"MPC seat_stiffness must be a number >= 0 [N/m], got {self.seat_stiffness!r}")
        if not (np.isfinite(self.seat_deadband) and self.seat_deadband >= 0):
            raise ConfigError(f"MPC seat_deadband must be a number >= 0 [m], got {self.seat_deadband!r}")
        if not (np.isfinite(self.collision_recovery_s) and self.collision_recovery_s >= 0):
            raise ConfigError(f"MPC collision_recovery_s must be a number >= 0 [s], got {self.collision_recovery_s!r}")
        if not (np.isfinite(self.latency_s) and 0 <= self.latency_s < self.horizon_s):
            raise ConfigError(f"MPC latency_s must be a number >= 0 [s] and below the horizon, got {self.latency_s!r}")
        if not (np.isfinite(self.iteration_fit) and self.iteration_fit >= 0):
            raise ConfigError(f"MPC iteration_fit must be a number >= 0, got {self.iteration_fit!r}")
        if not (np.isfinite(self.force_rate) and self.force_rate >= 0):
            raise ConfigError(f"MPC force_rate must be a number >= 0 [s/N^2], got {self.force_rate!r}")

    @property
    def dt(self) -> float:
        """[s] node spacing of the OCP."""
        return self.horizon_s / self.n_nodes

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def budget_s(self) -> float:
        """[s] The whole step's time budget: solve_budget x the period with measured solve timing; none (inf) with
        ideal timing or solve_budget 0. With ideal timing a plan reaches the motors at once whatever it cost, so a
        budget only made the solver's iterations, and the run, depend on the machine's load."""
        if self.solve_timing == "ideal" or self.solve_budget <= 0:
            return float("inf")
        return self.solve_budget * self.period


@dataclass
class StepOutput:
    plan: TorquePlan | None  # None: the solve failed; the caller must fall back
    result: SolveResult | None
    reason: str = ""  # why the plan was rejected
    refs: list = field(default_factory=list)


def checked_plan(ctrl, t: float, solve, refs, solver=None) -> StepOutput:
    """The verdict on a solve, shared by the controllers: ``solve()`` (-> SolveResult) raising, a non-finite
    solution or a plan beyond :data:`TORQUE_REJECT_RATIO` x the torque limits gives no plan; otherwise
    ``ctrl._last = (t, result)`` and the plan, saturated at the limits (an iterate stopped by the time budget may
    overshoot them a little; counted in ``ctrl.clipped_plans``).

    A rejected solve leaves no trace: ``ctrl._last`` keeps the last accepted (t, result), so the next step
    warm-starts from that solution shifted by the time since it (not from a cold start, from which a small QP cap
    did not recover: one rejection cascaded into thousands), and the ADMM duals of ``solver`` (a CSQP, when given)
    go back to those of the accepted solve (zero before the first), where mim-solvers would keep the rejected
    solve's."""
    try:
        res = solve()
    except (RuntimeError, ValueError, ArithmeticError) as exc:
        _restore_duals(ctrl, solver)
        return StepOutput(None, None, f"solver error: {exc}", refs)
    if not res.ok:
        _restore_duals(ctrl, solver)
        return StepOutput(None, res, "non-finite solution", refs)
    lim = ctrl.robot.torque_limit
    excess = float(np.max(np.abs(res.us) / lim))
    if excess > TORQUE_REJECT_RATIO:
        _restore_duals(ctrl, solver)
        return StepOutput(None, res, f"torque plan at {excess:.2f} x the limits", refs)
    ctrl._last = (t, res)
    if solver is not None:
        ctrl._last_duals = [np.array(y) for y in solver.y]
    ctrl.clipped_plans += int(excess > 1.0)
    return StepOutput(TorquePlan(t, ctrl.settings.dt, np.clip(res.us, -lim, lim), vs=np.asarray(res.xs)[:, 7:14],
                                 kd=getattr(ctrl.settings, "velocity_feedback", 0.0)), res, "", refs)


def _restore_duals(ctrl, solver) -> None:
    """The ADMM duals of ``solver`` back to those of ``ctrl``'s last accepted solve (zero before the first)."""
    if solver is None:
        return
    kept = getattr(ctrl, "_last_duals", None) if ctrl._last is not None else None
    current = [np.asarray(y) for y in solver.y]
    if kept is None or [y.shape for y in kept] != [y.shape for y in current]:
        kept = [np.zeros_like(y) for y in current]
    solver.y = kept


class ForceFeedbackMPC:
    # outcomes of the native step (deburr::StepStatus)
    _step_ok, _step_non_finite = 0, 1

    def __init__(self, robot: RobotModel, collision_model, settings: MPCSettings, q0: np.ndarray):
        self.robot = robot
        self.settings = settings
        s = settings
        self.m = 1 if s.contact == "1d" else 3
        wholebody = s.collision == "wholebody"
        cfg = OCPConfig(
            contact=s.contact, dt=s.dt, n_nodes=s.n_nodes, stiffness=(s.stiffness,) * 3, damping=(s.damping,) * 3,
            collision_pairs=() if wholebody else tuple(s.collision_pairs), collision_eps=s.collision_eps,
            collision_slots=s.collision_slots if wholebody else 0,
            max_sqp_iters=s.max_sqp_iters, max_qp_iters=s.max_qp_iters,
            max_solve_time=s.budget_s, min_qp_iters=s.min_qp_iters,
            friction_cone=s.friction_cone, friction_cone_mu=s.friction_cone_mu,
            rho_update_interval=s.rho_update_interval, adaptive_rho_tolerance=s.adaptive_rho_tolerance, rho=s.rho,
            eps_abs=s.eps_abs,
            equality_qp_initial_guess=s.equality_qp_initial_guess, dual_warm_start=s.dual_warm_start,
            backend=s.backend, threads=s.solver_threads, qp_kernels=s.qp_kernels,
            # the build-time weights carry this controller's force rate (the per-step weights scale it the same way)
            weights=replace(DEBURRING_WEIGHTS, force_rate=s.force_rate),
        )
        x0 = np.concatenate([q0, np.zeros(7), np.zeros(self.m)])
        self.ocp = build_ocp(robot, collision_model, cfg, x0)
        self._collision_model = collision_model
        self._scene_placements: dict | None = None  # scene solid -> its placement as built (move_scene)
        self.N = s.n_nodes
        self._last: tuple[float, SolveResult] | None = None  # the last accepted solve (the next warm start)
        self._last_duals: list | None = None  # its ADMM duals (Python path)
        self._weights_key: tuple | None = None  # (prev_phase, phase, blend) per node of the weights in place
        self.clipped_plans = 0  # plans saturated at the torque limits
        # friction cone: in-contact plans whose predicted force (nodes 1..N) leaves the round cone of mu_c by more
        # than CONE_TOL_N, and the largest |lambda_perp| - mu_c lambda_par seen [N]
        self.cone_violations = 0
        self.cone_margin_max = float("-inf")
        self.n = np.array([0.0, 0.0, 1.0])
        # whole-body collision avoidance: the pairs of the slots, chosen every step
        self.ranker = PairRanker(robot, collision_model, s.collision_activation) if wholebody else None
        self.near: list[NearPair] = []  # the pairs of the last ranking's selection, nearest first
        # steps since the last ranking, and its hole (MPCSettings.collision_rank_every): a new hole ranks at once
        self._rank_age, self._rank_hole = 0, object()
        self.slot_changes = 0  # steps whose selection changed the slots
        # (task, t, q - q_ref, phase, fade time, tool offset or None) at the start of an anchored phase (_anchored)
        self._anchor: tuple | None = None
        self._anchor_tip = False  # resume(): the next anchored phase anchors the tool's references too
        self.guarded_steps = 0  # contact-phase steps before the touch (guarded onset)
        self._contact_t0: float | None = None  # start of the current contact phase [s] (None: not in one)
        self._touch_t: float | None = None  # when the measured normal force reached contact_onset_N [s]
        self._seat: tuple | None = None  # (task, tip position [m] registered as its seat), see MPCSettings.seat_stiffness
        self.seat_offsets: list[list[float]] = []  # per registered seat: its in-plane offset from the nominal one [m]
        # MPCSettings.part_localisation: the fit, and (task given, the task solved for) of the task under way
        self.localiser = PartLocaliser() if s.part_localisation else None
        self.observer = None if s.disturbance_observer <= 0 else MomentumObserver(
            robot.model, self.ocp.dyn.frame_id, s.disturbance_observer,
            limit=DISTURBANCE_LIMIT_SHARE * np.asarray(robot.torque_limit, dtype=float))
        self._localised_task: tuple | None = None
        self._seat_sum: list | None = None  # [task, sum of tip centres [m], steps] of the deburring under way
        self._fk_data = robot.model.createData()
        self._tip_cache: tuple | None = None  # (q, tip centre) of the last _tip_position
        self.recovery_steps = 0  # steps with a pair inside its margin at the measured q (recovery bounds)
        self._recovering = False
        self._pair_d_prev: dict[int, tuple] = {}  # pair index -> (t, measured distance) of the last step, every slot pair
        self._pair_floor: dict[int, float] = {}  # pair index -> lowest bound of nodes 2.. so far, while inside [m]
        if self.ranker is not None:
            names = self.ranker.robot_names
            self._pair_eps = np.array([s.collision_eps_tool if names[k] in ("tool_shaft", "tool_tip")
                                       else s.collision_eps_body for k in range(self.ranker.n_pairs)])
        ext = self.ocp.native_extension()
        if self.ranker is not None and ext is not None and hasattr(ext, "PairDistancePass"):
            self.ranker.attach_native(ext.PairDistancePass)  # the ranking's distance pass in one native call
        # the whole step in one native call (None: the Python path below, the tested reference)
        self._native_step = self.ocp.controller_step(TORQUE_REJECT_RATIO) if s.native_step else None
        if self._native_step is not None:
            self._native_step.iteration_fit = float(s.iteration_fit)
        self._node_offsets = np.arange(self.N + 1) * s.dt  # [s] node k at t + k dt
        self._no_weights = np.zeros((0, len(WEIGHT_COLUMNS)))
        self._predict_ctx = None  # Python path: the node context of predict
        self.predicted_steps = 0  # steps solved from the predicted state (latency_s)
        self._step_s: list[float] = []  # wall time [s] of the last LATENCY_WINDOW steps (latency_adaptive)
        self._tail_s: list[float] = []  # [s] from the solver's return to the step's end, the last TAIL_WINDOW steps
        self._t_solved: float | None = None  # perf_counter when this step's solver call returned
        self.latency_used: dict[float, int] = {}  # latency [s] -> steps predicted that far (latency_adaptive)
        self._committed_plan = None  # (the last accepted SolveResult, its time, its saturated TorquePlan): _committed
        self._torque_limit = robot.torque_limit  # [N m] (the property copies it)

    # ------------------------------------------------------------------------------------------
    def select_pairs(self, q: np.ndarray, hole: str | None, t: float | None = None) -> list[int | None]:
        """Rank every robot-scene pair at the measured q (and, with ``collision_lookahead``, at the middle and
        last states of the previous plan: the arm may be fast) and put the nearest ones (within the
        activation distance, the tip against ``hole``'s plate exempt) into the OCP's collision slots;
        returns the slots. ``t`` [s], the measurement's time: with it, a pair inside its margin also gets the
        distance rate since the last step (see :meth:`_recovery_bounds`). With ``collision_rank_every`` = k > 1 the
        ranking runs at every k-th step (and at once for a new hole, after a cold start or a moved scene); the steps
        between keep the slots and refresh only their pairs' distances at q."""
        n = self.settings.collision_slots
        q = np.asarray(q, dtype=float)
        if self._rank_age < self.settings.collision_rank_every - 1 and hole == self._rank_hole:
            # between two rankings (collision_rank_every): the slots' pairs, their distances at q
            self._rank_age += 1
            slots = self.ocp.collision_slots()
            self.ranker.distances(q, [k for k in slots if k is not None])
            changed = False
        else:
            qs = [q]
            if self.settings.collision_lookahead and self._last is not None:
                xs = self._last[1].xs
                qs += [xs[len(xs) // 2, :7], xs[-1, :7]]
            self.near = self.ranker.rank(np.array(qs), hole, n)
            self._rank_age, self._rank_hole = 0, hole
            slots = assign_slots(self.ocp.collision_slots(), [p.pair_index for p in self.near])
            changed = slots != self.ocp.collision_slots()
        eps = [self.settings.collision_eps_body if k is None else float(self._pair_eps[k]) for k in slots]
        bounds = self._recovery_bounds(slots, eps, t)
        if bounds is not None or changed or self._recovering:
            self.ocp.set_collision_slots(slots, eps if bounds is None else bounds)
            self.slot_changes += int(changed)
        self._recovering = bounds is not None
        self.recovery_steps += int(self._recovering)
        return slots

    def _recovery_bounds(self, slots: list[int | None], eps: list[float], t: float | None = None) -> np.ndarray | None:
        """Per-node lower bounds (N+1, slots) when a slot's pair is already inside its margin at the measured q
        (None otherwise). The node-0 state is the measurement and the next few nodes barely depend on the torques
        (2 ms nodes), so a bound eps on every node makes the QP infeasible there (measured: ADMM stops converging,
        with 25 or 100 iterations, as soon as the distance crosses the margin, and the unconverged plans shook the
        arm off its seat). Such a pair gets eps - (eps - d0) exp(-(t_k / tau)^2), d0 its measured distance: flat over
        the first nodes (which the torques can hardly move), reaching the margin over about tau =
        ``collision_recovery_s``; nodes 0 and 1 are allowed COLLISION_RECOVERY_TOL below it. A pair still closing in
        (its rate from the last step's distance) may brake at COLLISION_BRAKE_ACC (a flat bound against a closing
        speed is infeasible again).
        Measured at a seated hole-1 posture (the library before the pass-aware IK choice), 2 mm inside the margin,
        Scenario 2 settings: tau = 0 (the margin on every node): not converged, the plan 1.9 mm below its bounds;
        0.02 s: 1.7 mm; 0.05 s: 0.24 mm; 0.1 s: converged, the bounds met (a 30 ms horizon then asks for 9 % of the gap
        back: the next steps go on from there). No bound beyond node 1 lies below d0 but the braking allowance: with
        the tolerance on every node (and in the braking allowance), each plan could end the horizon that much closer
        than measured, and re-based at every step the arm crept on into the scene at tol / horizon (measured: Scenario
        2, hole 1, link 5 from 3.1 mm to -10 mm of rib_left over the first 1.8 s of the 7.5 deg pass, converged QPs,
        then a contact in the simulator). With ``collision_floor`` the bounds of nodes 2.. also never go below the
        lowest they had since the pair came inside (MPCSettings.collision_floor). tests/control/test_contact_onset.py
        holds the bounds met."""
        tau = self.settings.collision_recovery_s
        if tau <= 0:
            return None
        d0 = self.ranker.first_distances
        inside = [(i, k, d0[k]) for i, k in enumerate(slots) if k is not None and d0.get(k, np.inf) < eps[i]]
        # every slot pair's distance is kept (not only those inside), so a pair coming inside while it closes in has
        # its rate, and its braking allowance, at that first step
        prev = self._pair_d_prev
        self._pair_d_prev = {k: (t, d0[k]) for k in slots if k is not None and k in d0} if t is not None else {}
        floors, self._pair_floor = self._pair_floor, {}
        if not inside:
            return None
        bounds = np.tile(np.asarray(eps, dtype=float), (self.N + 1, 1))
        tk = self._node_offsets
        decay = np.exp(-((tk / tau) ** 2))
        for i, k, d in inside:
            bounds[:, i] = eps[i] - (eps[i] - d) * decay
            if t is not None and k in prev and 0.0 < t - prev[k][0] <= 3.0 * self.settings.period:
                rate = (d - prev[k][1]) / (t - prev[k][0])
                if rate < 0.0:
                    t_stop = -rate / COLLISION_BRAKE_ACC
                    tb = np.minimum(tk, t_stop)
                    bounds[:, i] = np.minimum(bounds[:, i], d + rate * tb + 0.5 * COLLISION_BRAKE_ACC * tb * tb)
            if self.settings.collision_floor:
                # nodes 2.. never below where this pair's bounds have been since it came inside its margin (the
                # braking allowance of that first step included)
                if k in floors:
                    bounds[2:, i] = np.maximum(bounds[2:, i], min(floors[k], eps[i]))
                self._pair_floor[k] = float(bounds[2:, i].min()) if self.N >= 2 else float(bounds[-1, i])
            bounds[:2, i] -= COLLISION_RECOVERY_TOL
        return bounds

    # ------------------------------------------------------------------------------------------
    def x0(self, q: np.ndarray, v: np.ndarray, force_world: np.ndarray) -> np.ndarray:
        lam = np.array([self.n @ force_world]) if self.m == 1 else np.asarray(force_world, float)
        return np.concatenate([q, v, lam])

    def _anchored(self, t: float, q: np.ndarray, task, refs: TaskRefs) -> TaskRefs:
        """The task's joint reference in a trajectory-following phase and in the retract (ANCHORED_PHASES), starting at
        the measured configuration: the offset q - q_ref measured at the phase's first step fades out over
        ``reference_blend_s``, or longer for a far offset (ANCHOR_SPEED_SHARE) (a smoothstep, its rate added to v_ref).
        A hole's approach starts where the previous hole left the arm, which the path only approximates (the contact
        phases do not hold the posture): from the path as it was, the posture weight switched on at once pulled the arm
        at 4-18 x the joint speed limits (Scenario 2, the starts of holes 3 and 5)."""
        T = self.settings.reference_blend_s
        phase = int(refs.phase[0])  # a numpy int8 against the IntEnum members: 20-45 us a comparison
        if phase not in ANCHORED_PHASES and not (phase == Phase.INSERTION and self._contact_posture(task) > 0):
            self._anchor = None
            return refs
        if self._anchor is None or self._anchor[0] is not task or self._anchor[3] != phase:
            dq = np.asarray(q, dtype=float) - refs.q_ref[0]
            # a far offset fades slower: the smoothstep's peak rate 1.5 |dq| / T at most ANCHOR_SPEED_SHARE of each
            # joint's speed limit (from an arm stopped 4.6 rad from its path, 1 s asked for 3 x the limits)
            vlim = np.asarray(self.robot.model.velocityLimit, dtype=float)
            T = max(T, float(np.max(1.5 * np.abs(dq) / (ANCHOR_SPEED_SHARE * vlim)))) if T > 0 else T
            tip = None
            if self._anchor_tip and T > 0:  # after resume(): the tool's references start at the stopped tool too
                M = self.robot.tip_pose(q, self._fk_data)
                tip = (M.translation - refs.p_ref[0], pin.log3(M.rotation @ refs.R_ref[0].T))
                T = max(T, 1.5 * float(np.linalg.norm(tip[0])) / ANCHOR_TIP_SPEED,
                        1.5 * float(np.linalg.norm(tip[1])) / ANCHOR_TIP_RATE)
            self._anchor_tip = False
            self._anchor = (task, t, dq, phase, T, tip)
        _, t_a, dq, _, T, tip = self._anchor
        if T <= 0 or t - t_a >= T:
            return refs
        s = np.clip((t + self._node_offsets - t_a) / T, 0.0, 1.0)
        w = 1.0 - s * s * (3.0 - 2.0 * s)
        dw = -6.0 * s * (1.0 - s) / T
        on = (refs.phase == phase)[:, None]
        out = refs.replaced(q_ref=refs.q_ref + on * w[:, None] * dq, v_ref=refs.v_ref + on * dw[:, None] * dq)
        if tip is not None:
            wk = on[:, 0] * w
            R = np.array([pin.exp3(wk[k] * tip[1]) @ refs.R_ref[k] for k in range(len(wk))])
            out = out.replaced(p_ref=refs.p_ref + wk[:, None] * tip[0], R_ref=R)
        return out

    def resume(self) -> None:
        """The arm was stopped (the velocity reflex: the safe hold held it) and the controller takes over again: the
        next step starts cold (no warm start, zero duals, no collision floors: :meth:`_cold_start`), and the
        next phase whose joint reference is anchored at the measured configuration (ANCHORED_PHASES) anchors the
        tool's position and orientation references at the stopped tool as well, so that every reference starts where
        the arm is and fades into the task's."""
        self._cold_start()
        self._anchor = None
        self._anchor_tip = True

    def _contact_posture(self, task) -> float:
        """The posture weight MPCSettings.contact_posture adds to the contact phases for ``task``: 0 for a task without
        a joint path of its passes."""
        return self.settings.contact_posture if getattr(task, "has_contact_posture", False) else 0.0

    def _descent_velocity(self, q: np.ndarray, refs: TaskRefs) -> TaskRefs:
        """MPCSettings.descent_velocity: v_ref of the pre-contact nodes from the rate of their tip reference."""
        pre = refs.phase == int(Phase.PRE_CONTACT)
        if not self.settings.descent_velocity or not pre.any():
            return refs
        dp = np.gradient(refs.p_ref, self.settings.dt, axis=0)  # (N+1, 3) [m/s]
        if float(np.max(np.abs(dp[pre]))) < 1e-6:
            return refs
        J = self.robot.tip_jacobian(q, self._fk_data, angular=True)  # (6, 7)
        # damped least squares (the far holes' arm is near a singularity): v = J^T (J J^T + mu^2 I)^-1 [dp; 0]
        A = J @ J.T + DESCENT_DAMPING ** 2 * np.eye(6)
        twist = np.zeros((len(dp), 6))
        twist[:, :3] = dp
        v = np.linalg.solve(A, twist.T).T @ J  # (N+1, 7)
        return refs.replaced(v_ref=np.where(pre[:, None], refs.v_ref + v, refs.v_ref))

    def _guarded(self, t: float, q: np.ndarray, force_world: np.ndarray, task, refs: TaskRefs) -> TaskRefs:
        """The task's references with the guarded contact onset applied (see MPCSettings.contact_onset_N and
        contact_onset_seat_N; q, the measured configuration, places the tip against the seat)."""
        s = self.settings
        if not refs.in_contact[0]:
            self._contact_t0 = self._touch_t = None
            return refs
        n = np.asarray(task.n, dtype=float)
        if self._contact_t0 is None:
            self._contact_t0 = t
        if s.contact_onset_N <= 0 and self._touch_t is None:
            self._touch_t = t
        if self._touch_t is None:
            fn = float(n @ force_world)
            if fn >= s.contact_onset_N or (0.0 < s.contact_onset_seat_N <= fn and self._at_seat(q, task)):
                self._touch_t = t
        ts = t + self._node_offsets
        if self._touch_t is not None:
            timing = getattr(task, "timing", None)
            if timing is None or self._touch_t <= self._contact_t0:
                return refs
            # from the touch: the force ramp, and the weights blending from the pre-contact ones (as the timeline
            # blends them at the phase start; switched at once, they kicked the tip: Scenario 1, 3D, wall, ideal
            # timing, true |Ft|/Fn up to 1.36 against 0.27 without the guard)
            since = ts - self._touch_t
            f_ref = np.minimum(refs.f_ref, timing.force_rate * np.maximum(since, 0.0))
            blending = refs.in_contact & (since < timing.blend)
            if not blending.any():
                return refs.replaced(f_ref=f_ref)
            x = np.clip(since / timing.blend, 0.0, 1.0)
            return refs.replaced(f_ref=f_ref,
                                prev_phase=np.where(blending, int(Phase.PRE_CONTACT), refs.prev_phase),
                                blend=np.where(blending, x * x * (3.0 - 2.0 * x), refs.blend))
        self.guarded_steps += 1
        # from where the pre-contact descent ended (approach_clearance above the seat) to guard_depth past the seat
        c = float(getattr(getattr(task, "timing", None), "approach_clearance", 0.0))
        depth = np.minimum(s.guard_speed * (ts - self._contact_t0), c + s.guard_depth) - c
        pre = np.full_like(refs.phase, int(Phase.PRE_CONTACT))
        return refs.replaced(phase=pre, prev_phase=pre, blend=np.ones_like(refs.blend),
                            p_ref=refs.p_ref - depth[:, None] * n, f_ref=np.zeros_like(refs.f_ref),
                            in_contact=np.zeros_like(refs.in_contact))

    def _at_seat(self, q: np.ndarray, task) -> bool:
        """Whether the tip at q is within contact_onset_seat_radius of the task's seat (a task without one: no)."""
        seat = getattr(task, "seat", None)
        if seat is None:
            return False
        d = self._tip_position(q) - np.asarray(seat, dtype=float)
        return float(d @ d) <= self.settings.contact_onset_seat_radius ** 2

    def _tip_position(self, q: np.ndarray) -> np.ndarray:
        """The tip centre [m] at q (forward kinematics), kept for the next call at the same q: the seat spring and the
        part localisation both read it in a deburring step."""
        c = self._tip_cache
        if c is None or not np.array_equal(c[0], q):
            c = self._tip_cache = (np.array(q, dtype=float), self.robot.tip_pose(q, self._fk_data).translation)
        return c[1]

    def _seat_spring(self, q: np.ndarray, force_world: np.ndarray, task, refs: TaskRefs) -> np.ndarray:
        """The force the step regulates: the measured one, plus, while the contact model is on and once the task's
        seat is registered (its first deburring step after the touch), seat_stiffness x the tip's in-plane
        displacement from that seat (see MPCSettings.seat_stiffness)."""
        k = self.settings.seat_stiffness
        if k <= 0 or not refs.in_contact[0]:
            return force_world
        if self._seat is not None and self._seat[0] is not task:
            self._seat = None
        if self._seat is None and (int(refs.phase[0]) != Phase.DEBURRING or self._touch_t is None):
            return force_world  # nothing registered yet: no forward kinematics needed
        n = np.asarray(task.n, dtype=float)
        p = self._tip_position(q)
        if self._seat is None:
            self._seat = (task, p)
            off = p - np.asarray(getattr(task, "seat", p), dtype=float)
            self.seat_offsets.append([float(x) for x in off - n * (n @ off)])
        d = p - self._seat[1]
        d = d - n * (n @ d)
        r = float(np.linalg.norm(d))
        free = self.settings.seat_deadband
        if r <= free:
            return force_world
        return force_world + k * (1.0 - free / r) * d

    def _drop_stale_warm_start(self, t: float) -> None:
        """What the steps carry from one to the next is dropped once the last accepted solution's horizon is over (the
        arm was held in the meantime: a velocity reflex stop, a run of failed solves): the step then starts cold, as
        the first step does, from the measured state, the torque reference and zero ADMM duals, and the collision
        floors of pairs that were inside their margins (MPCSettings.collision_floor) are forgotten. The solver keeps
        its last QP's duals from one solve to the next: after a reflex stop on Scenario 3's hole 1 (no prior), those of
        the last plan before the stop started the next hole's first QPs 11.6 s later, from the stopped arm, and their
        25 iterations ended at the full torque of joints 1, 3, 5 and 6 (the same state solved by a fresh controller: a
        calm plan, joint speeds under 0.1 rad/s over its horizon); the reflex stopped the arm again within 14 ms, at
        that hole and at every one after it. With zero duals the plan there is calm as well. (Shifted past
        its end, the old solution would also put its last state, that of an arm in motion, on every node.)"""
        if self._last is not None and t - self._last[0] > self.settings.horizon_s + 1e-12:
            self._cold_start()

    def _cold_start(self) -> None:
        """The next step starts as the first one does: no warm start, zero duals, no collision floors."""
        self._last = None
        self._last_duals = None
        if self._native_step is not None:
            self._native_step.reset()  # its next step also starts the duals at zero
        else:
            _restore_duals(self, self.ocp.solver)  # zero, as before the first step
        self._pair_floor = {}
        self._pair_d_prev = {}
        self._rank_hole = object()  # the next step ranks every pair

    def _warm_start(self, t: float, x0: np.ndarray):
        if self._last is None:
            return None, None
        t_prev, res = self._last
        return shifted_warm_start(t, t_prev, res.xs, res.us, self.settings.dt, x0)

    def _task_refs(self, t: float, q: np.ndarray, force_world: np.ndarray, task) -> TaskRefs:
        """The task's references at the N+1 nodes from t, anchored, guarded and with the descent's velocity (the
        references a step solves for)."""
        return self._descent_velocity(q, self._guarded(t, q, force_world, task,
                                                       self._anchored(t, q, task, self._refs_at(t, task))))

    def _set_references(self, t: float, q: np.ndarray, v: np.ndarray, force_world: np.ndarray, task,
                        arr: TaskRefs | None = None) -> list[TaskRef]:
        N = self.N
        arr = self._task_refs(t, q, force_world, task) if arr is None else arr
        refs = [arr.row(k) for k in range(N + 1)]
        n = task.n
        self.n = n
        in_contact = refs[0].in_contact
        dyn = self.ocp.dyn
        # the contact model is active only while the tip is meant to be in the hole
        dyn.set_contact_active(in_contact)
        if in_contact:
            p_c = dyn.anchor_from_measurement(q, v, self.x0(q, v, force_world)[14:])
            dyn.set_anchor(p_c)
            k_n = float(n @ dyn.K_active @ n)
        p_ref = np.empty((N + 1, 3))
        for k, r in enumerate(refs):
            p = r.p_ref
            if in_contact:
                # along the axis, the spring model needs the tip f_ref / K beyond its anchor to press
                # with f_ref: put the reference there (in-plane reference unchanged)
                p = p - n * (n @ p) + n * (n @ p_c - r.f_ref / k_n)
            p_ref[k] = p
        x_ref = np.zeros((N + 1, 14 + self.m))
        for k, r in enumerate(refs):
            x_ref[k, :7] = r.q_ref
            x_ref[k, 7:14] = r.v_ref
            if self.m == 1:
                x_ref[k, 14] = r.f_ref
            else:
                x_ref[k, 14:] = n * r.f_ref
        self.ocp.set_references(
            p_ref=p_ref, R_ref=np.array([r.R_ref for r in refs]), f_ref=np.array([r.f_ref for r in refs]), n=n,
            x_ref=x_ref,
        )
        posture = self._contact_posture(task)
        key = (posture, tuple((r.prev_phase, r.phase, r.blend) for r in refs))
        if key != self._weights_key:  # weights change only while phases blend: skip the update otherwise
            table = phase_weights(posture)
            weights = [blend(table[r.prev_phase], table[r.phase], r.blend) for r in refs]
            if self.settings.force_rate != FORCE_RATE:  # the blend is linear: scaling it blends the preset's value
                k = self.settings.force_rate / FORCE_RATE
                weights = [replace(w, force_rate=k * w.force_rate) for w in weights]
            self.ocp.set_phase_weights(weights)
            self._weights_key = key
        return refs

    def _refs_at(self, t: float, task):
        """The task's references at the N+1 nodes from t, as arrays (``TaskRefs``)."""
        if hasattr(task, "at_grid"):
            return task.at_grid(t, self.settings.dt, self.N + 1)
        ts = t + self._node_offsets
        if hasattr(task, "at_many"):
            return task.at_many(ts)
        return stack_refs([task.at(float(tk)) for tk in ts])

    def _compute_native(self, t: float, q: np.ndarray, v: np.ndarray, force_world: np.ndarray, task,
                        t_in: float | None = None, refs: TaskRefs | None = None) -> StepOutput:
        """The step of :meth:`compute` in one native call: same references, weights, warm start and verdict."""
        refs = self._task_refs(t, q, force_world, task) if refs is None else refs
        n = np.asarray(task.n, dtype=float)
        self.n = n
        x_ref = np.empty((self.N + 1, 14 + self.m))
        x_ref[:, :7] = refs.q_ref
        x_ref[:, 7:14] = refs.v_ref
        x_ref[:, 14:] = refs.f_ref[:, None] if self.m == 1 else refs.f_ref[:, None] * n
        posture = self._contact_posture(task)
        key = (posture, refs.prev_phase.tobytes(), refs.phase.tobytes(), refs.blend.tobytes())
        W = self._no_weights
        if key != self._weights_key:  # weights change only while phases blend: skip the update otherwise
            # the force-rate column scaled to this controller's force rate, as _set_references scales the blend
            W = node_weight_matrix(refs.prev_phase, refs.phase, refs.blend, self.settings.force_rate / FORCE_RATE,
                                   posture)
            self._weights_key = key
        step = self._native_step
        self._budget_solver(time.perf_counter() if t_in is None else t_in)
        try:
            # out of contact (the guarded onset included) the force state starts at zero, as on the Python path
            x0 = self.x0(q, v, force_world if refs.in_contact[0] else np.zeros(3))
            status = step.step(t, x0, bool(refs.in_contact[0]), refs.p_ref,
                               refs.R_ref.reshape(self.N + 1, 9), refs.f_ref, x_ref, n, W,
                               int(self.settings.max_sqp_iters))
            self._t_solved = time.perf_counter()
        except (RuntimeError, ValueError, ArithmeticError) as exc:
            # as checked_plan: the last accepted solution and its duals stay the next warm start (the native step
            # restored them); the weights are written again
            self._weights_key = None
            return StepOutput(None, None, f"solver error: {exc}", refs)
        xs, us = step.xs, step.us
        res = SolveResult(xs=xs, us=us, iters=int(step.iters), qp_iters=int(step.qp_iters), kkt=float(step.kkt),
                          cost=float(step.cost), ok=status != self._step_non_finite, converged=bool(step.converged),
                          time_ms=float(step.time_ms))
        self.ocp.last = res
        # a rejected solution: self._last (and, in the native step, the warm start and the duals) stay those of the
        # last accepted one, as in checked_plan
        if status == self._step_non_finite:
            return StepOutput(None, res, "non-finite solution", refs)
        excess = float(step.excess)
        if status != self._step_ok:
            return StepOutput(None, res, f"torque plan at {excess:.2f} x the limits", refs)
        self._last = (t, res)
        self.clipped_plans += int(excess > 1.0)
        if self.ocp.cone_constraints and refs.in_contact[0]:
            self._count_cone(xs, n / np.linalg.norm(n))
        # the native step checked the solution finite and its excess over the limits: saturate only where it exceeds
        lim = self._torque_limit
        sat = us if excess <= 1.0 else np.minimum(np.maximum(us, -lim), lim)
        plan = TorquePlan.unchecked(t, self.settings.dt, sat, vs=xs[:, 7:14], kd=float(self.settings.velocity_feedback))
        self._committed_plan = (res, t, plan)  # the latency prediction's torques are this plan's (_committed)
        return StepOutput(plan, res, "", refs)

    def _solve_python(self, x0: np.ndarray, xs, us):
        """The Python path's solve, its return time noted for the solve budget's tail (compute)."""
        try:
            return self.ocp.solve(x0, xs, us)
        finally:
            self._t_solved = time.perf_counter()

    def _count_cone(self, xs: np.ndarray, n: np.ndarray | None = None) -> None:
        """The friction cone's statistics of an accepted in-contact plan (its predicted forces, nodes 1..N)."""
        margin = self.ocp.predicted_cone_margin(xs, n)
        self.cone_margin_max = max(self.cone_margin_max, margin)
        self.cone_violations += int(margin > CONE_TOL_N)

    def _budget_solver(self, t_in: float) -> None:
        """Give the solver what the step started at ``t_in`` (perf_counter) has left of its budget."""
        s = self.settings
        if math.isfinite(s.budget_s):
            tail = sorted(self._tail_s)[len(self._tail_s) // 2] if self._tail_s else 0.0  # (upper) median
            left = s.budget_s - (time.perf_counter() - t_in) - tail
            self.ocp.solver.max_solve_time = max(left, MIN_SOLVE_SHARE * s.period)

    def _committed(self, t: float, t_plan: float) -> np.ndarray | None:
        """The torques the motors get from t to t_plan while this step computes, one row per PREDICT_STEP_S (or
        less): the last accepted plan, sampled as the loop interpolates it; None where that plan does not cover
        the interval (no plan yet, or its horizon ends first: the loop then holds the arm)."""
        if self._last is None:
            return None
        t_last, res = self._last
        if t_plan > t_last + self.settings.horizon_s + 1e-12:
            return None
        cached = self._committed_plan
        if cached is None or cached[0] is not res or cached[1] != t_last:  # one saturated plan per accepted solution
            lim = self._torque_limit
            plan = TorquePlan(t_last, self.settings.dt, np.clip(res.us, -lim, lim))
            cached = self._committed_plan = (res, t_last, plan)
        plan = cached[2]
        k = max(1, math.ceil((t_plan - t) / PREDICT_STEP_S - 1e-9))
        return np.array([plan.torque(t + i * (t_plan - t) / k) for i in range(k)])

    def predict(self, x: np.ndarray, contact: bool, n: np.ndarray, U: np.ndarray, h: float) -> np.ndarray:
        """The state the controller's model predicts from x (q, v, lambda) under the torques U, each held for h [s],
        with the contact on or off (off: lambda zero), as the step sets the model (the anchor from x)."""
        if self._native_step is not None:
            return np.asarray(self._native_step.predict(np.asarray(x, float), bool(contact), np.asarray(n, float),
                                                        np.atleast_2d(np.asarray(U, float)), float(h)))
        dyn = self.ocp.dyn
        x = np.array(x, dtype=float)
        dyn.set_normal(n)
        dyn.set_contact_active(contact)
        if contact:
            dyn.set_anchor(dyn.anchor_from_measurement(x[:7], x[7:14], x[14:]))
        else:
            x[14:] = 0.0
        if self._predict_ctx is None:
            self._predict_ctx = dyn.create_context()
        for u in np.atleast_2d(U):
            x = dyn.integrate(self._predict_ctx, x, u, h)
        return x

    def compute(self, t: float, q: np.ndarray, v: np.ndarray, force_world: np.ndarray, task) -> StepOutput:
        """Solve from the state measured at time t; return the torque plan, or None with a reason.

        With ``latency_s`` > 0 (and a plan running that covers it) the step solves from the state the model
        predicts at t + latency_s under the torques committed meanwhile (:meth:`_committed`), and the plan starts
        there (``TorquePlan.t_solve``): the loop applies it from that instant, or when it is ready if later. Without
        it, a plan that reaches the motors a node late never applies its first control, which carries the feedback
        of the measurement (README, "Latency")."""
        t_in = time.perf_counter()
        self._t_solved = None
        try:
            return self._compute(t_in, t, q, v, force_world, task)
        finally:
            t_out = time.perf_counter()
            if self.settings.latency_adaptive:
                self._step_s = self._step_s[-(LATENCY_WINDOW - 1):] + [t_out - t_in]
            if self._t_solved is not None:
                self._tail_s = self._tail_s[-(TAIL_WINDOW - 1):] + [t_out - self._t_solved]

    def observe(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, force_world: np.ndarray, dt: float) -> None:
        """Feed the disturbance observer (MPCSettings.disturbance_observer; nothing without it) one sensor sample: the
        measured q, v and the contact force the controller reads (world, on the tool; the closed loop gives the
        filtered one), and tau, the torque commanded since the last sample, ``dt`` [s] before."""
        if self.observer is not None:
            self.observer.update(q, v, tau, force_world, dt)

    def latency(self) -> float:
        """[s] How far ahead of its measurement the next step solves: ``latency_s``, or with ``latency_adaptive`` (and
        measured timing) the median wall time of the last LATENCY_WINDOW steps rounded up to PREDICT_STEP_S if that is
        longer (kept below the horizon)."""
        s = self.settings
        if not s.latency_adaptive or s.solve_timing != "measured" or not self._step_s:
            return s.latency_s
        k = math.ceil(float(np.median(self._step_s)) / PREDICT_STEP_S - 1e-9)
        return min(max(s.latency_s, k * PREDICT_STEP_S), s.horizon_s - s.dt)

    def solved_task(self, task):
        """The task the controller solves for: ``task`` with its hole moved by the part localisation's fit as it
        stood at the task's first step (MPCSettings.part_localisation; ``task`` itself without)."""
        if self.localiser is None or not hasattr(task, "hole"):
            return task
        if self._localised_task is None or self._localised_task[0] is not task:
            self._localised_task = (task, self.localiser.corrected_task(task, self.robot))
            if self.localiser.used:  # the collision model's solids go with the holes
                self.move_scene(self.localiser.R, self.localiser.p)
        return self._localised_task[1]

    def move_scene(self, R: np.ndarray, p: np.ndarray) -> None:
        """Place every scene solid of the controller's collision model but the table at x -> R x + p of where it
        was built (the part localisation's fit; the table stays, as in Scene.transformed): in the model the pair
        ranking and the Python constraints read, and in the native collision sets' copies. The identity puts them
        back."""
        cm = self._collision_model
        if cm is None:
            return
        gm = cm.geom_model
        if self._scene_placements is None:
            solids = getattr(cm, "solids", {})
            self._scene_placements = {gid: pin.SE3(go.placement) for gid, go in enumerate(gm.geometryObjects)
                                      if go.parentJoint == 0 and getattr(solids.get(go.name), "role", "") != "table"}
        T = pin.SE3(np.asarray(R, dtype=float), np.asarray(p, dtype=float))
        for gid, M0 in self._scene_placements.items():
            M = T * M0
            gm.geometryObjects[gid].placement = M
            self.ocp.set_scene_placement(gid, M)
        if self.ranker is not None:
            self.ranker.refresh_scene()
            self._rank_hole = object()  # the next step ranks every pair against the moved solids

    def _locate(self, task, q: np.ndarray, refs: TaskRefs) -> None:
        """MPCSettings.part_localisation: sum the tip centre over ``task``'s deburring phase (after the touch) and
        offer the mean as that hole's seat once the phase is over (after at least LOCATE_MIN_STEPS steps)."""
        acc = self._seat_sum
        deburring = int(refs.phase[0]) == Phase.DEBURRING and bool(refs.in_contact[0]) and self._touch_t is not None
        if acc is not None and (acc[0] is not task or not deburring):
            if acc[2] >= LOCATE_MIN_STEPS:
                self.localiser.observe(acc[0].hole.name, acc[0].seat, acc[1] / acc[2])
            acc = self._seat_sum = None
        if deburring:
            if acc is None:
                acc = self._seat_sum = [task, np.zeros(3), 0]
            acc[1] = acc[1] + self._tip_position(q)
            acc[2] += 1

    def _compute(self, t_in: float, t: float, q: np.ndarray, v: np.ndarray, force_world: np.ndarray,
                 task) -> StepOutput:
        given, task = task, self.solved_task(task)
        if not (np.isfinite(q).all() and np.isfinite(v).all() and np.isfinite(force_world).all()):
            return StepOutput(None, None, "non-finite measurement")
        self._drop_stale_warm_start(t)
        lat = self.latency()
        U = self._committed(t, t + lat) if lat > 0 else None
        t_meas = t
        if U is not None:
            t = t + lat
            if self.settings.latency_adaptive:
                self.latency_used[lat] = self.latency_used.get(lat, 0) + 1
        refs = self._task_refs(t, q, force_world, task)
        if self.observer is not None:  # the plan and the latency prediction see the estimated disturbance
            self.ocp.dyn.set_tau_ext(self.observer.estimate)
        if U is not None:
            contact = bool(refs.in_contact[0])
            x = self.predict(self.x0(q, v, force_world), contact, task.n, U, (t - t_meas) / len(U))
            q, v = x[:7], x[7:14]
            force_world = (x[14:] * np.asarray(task.n, float) if self.m == 1 else x[14:]) if contact else np.zeros(3)
            self.predicted_steps += 1
        force_world = self._seat_spring(q, force_world, task, refs)  # at the state the step solves from
        if self.localiser is not None:
            self._locate(given, q, refs)
        if self.ranker is not None:
            self.select_pairs(q, task.hole.name, t)
        if self._native_step is not None:
            return self._compute_native(t, q, v, force_world, task, t_in, refs)
        refs = self._set_references(t, q, v, force_world, task, refs)
        x0 = self.x0(q, v, force_world if refs[0].in_contact else np.zeros(3))
        xs, us = self._warm_start(t, x0)
        self._budget_solver(t_in)
        out = checked_plan(self, t, lambda: self._solve_python(x0, xs, us), refs, self.ocp.solver)
        if out.plan is not None and self.ocp.cone_constraints and refs[0].in_contact:
            self._count_cone(out.result.xs)
        return out
