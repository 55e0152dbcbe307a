"""Task-phase weight sets (paper, "Task-phase weighting") and their smooth blend.

Cost convention (Crocoddyl's, for integrated action models; :mod:`deburr.contact.action`): a running
node of duration dt costs ``dt * 0.5 * w * ||r||^2``, the terminal node ``0.5 * w_T * ||r||^2``. A
running weight is therefore a cost RATE (units below carry the 1/s), the running part of the cost
approximates ``integral over the horizon of 0.5 w ||r||^2 dt`` whatever the number of nodes, and a
terminal weight is a one-off penalty on the state at the end of the horizon. The same weights mean
the same thing at 20 ms nodes (Scenario 1) and at 2 ms nodes (Scenario 2); before this convention
the running terms were summed unscaled, so with 2 ms nodes they weighed 10x more against the
terminal terms than with 20 ms nodes (the controller of Scenario 2 then diverged on contact).

Starting values: the authors' public polishing OCP, in this convention (force 0.01 / terminal 0.05,
force rate 6e-7, translation 65 / terminal 100, rotation 20, gravity-compensated control 1e-4, state
0.02). The
running values below are those numbers divided by 0.02 s, the node duration at which they were
tuned here (Scenario 1); terminal values unchanged, except those of trajectory following and
pre-contact, which stand for the cost-to-go that Scenario 2's 30 ms horizon lacks (see there).

* trajectory following: state reference active, no force, no pose;
* pre-contact: pose tracking up, less state reference;
* contact phases (insertion, deburring, retract): the force-rate cost, which sets how fast the
  planned force loop is (see FORCE_RATE);
* insertion: normal force up, tangential force weight large (twice the deburring value),
  orientation kept, Q_q = 0, position held laterally with half the pre-contact weight;
* deburring: circular p_ref tracked, normal force, tangential force suppressed, orientation kept.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from enum import IntEnum

import numpy as np

from deburr.models.errors import ConfigError


class Phase(IntEnum):
    """The task phases: the paper's four, plus the retract. The one vocabulary of the timeline, the weights,
    the run log (stored as int8) and the reports."""

    TRAJECTORY = 0  # trajectory following: the joint reference carries the arm towards the hole
    PRE_CONTACT = 1  # the tip to the stand-off point, then down to the seat
    INSERTION = 2  # the normal force ramps up
    DEBURRING = 3  # circular passes at the reference force
    RETRACT = 4  # the force ramps down, the tip lifts

    @property
    def label(self) -> str:
        """Human name (``"pre-contact"``)."""
        return self.name.lower().replace("_", "-").replace("trajectory", "trajectory following")


@dataclass(frozen=True)
class PhaseWeights:
    """Weights of one node's cost terms: running cost rates (per second of horizon, multiplied by the
    node duration) and ``*_terminal`` one-off weights on the terminal node. The cost itself is
    dimensionless; e.g. ``position`` = 3250 [1/(m^2 s)] means 1 mm of tip error held for 1 s costs
    0.5 * 3250 * 1e-6 = 1.6e-3."""

    position: float = 0.0  # [1/(m^2 s)] tool-tip translation e_p
    position_terminal: float = 0.0  # [1/m^2]
    orientation: float = 0.0  # [1/(rad^2 s)] e_R
    orientation_terminal: float = 0.0  # [1/rad^2]
    normal_force: float = 0.0  # [1/(N^2 s)] e_par
    normal_force_terminal: float = 0.0  # [1/N^2]
    tangential_force: float = 0.0  # [1/(N^2 s)] e_perp (3D only)
    tangential_force_terminal: float = 0.0  # [1/N^2]
    state_q: float = 0.0  # [1/(rad^2 s)] q - q_ref
    state_v: float = 0.0  # [s/rad^2] v - v_ref
    state_lambda: float = 0.0  # [1/(N^2 s)] lambda - lambda_ref
    # [s] terminal state weights = state_terminal_scale * the running rates (state_q, state_v,
    # state_lambda): the terminal node weighs the state like this long a stretch of running cost
    state_terminal_scale: float = 0.02
    control: float = 5e-3  # [1/((N m)^2 s)] u - tau_ref(q, lambda), tau_ref = g(q) - J^T f
    # [s/N^2] lambda_dot, the model's force rate (running nodes only: it depends on the torque); with
    # the force weight w_f it sets the time scale sqrt(force_rate / w_f) below which the plan does not
    # change the force
    force_rate: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ConfigError(f"PhaseWeights.{f.name} must be a finite number >= 0, got {v!r}")

    def as_dict(self) -> dict:
        return asdict(self)


# The node duration [s] at which the running weights were tuned (Scenario 1: 300 ms / 15 nodes).
# Running rates are written as "value at that node duration / _TUNED_DT": the cost of one 20 ms node
# is then the tuned value, exactly as before the running cost was integrated over the node.
_TUNED_DT = 0.02

# Trajectory following tracks a moving joint reference (the prior or the baseline path), so its
# state weight is a tracking weight, not the posture regularisation (0.02 per 20 ms node) of the
# published polishing OCP: with that the closed loop lagged the reference by more than 20 cm over 2 s
# (measured in Scenario 1); 10 per 20 ms node (500 per second) on q follows it.
# Velocity weight and terminal scale: with the 30 ms horizon of Scenario 2 a q error can only be
# corrected by a velocity error held over the horizon, which state_v penalises, and the terminal
# weight (state_terminal_scale x the rates) stands for the cost-to-go beyond the horizon. With 25
# [s/rad^2] and a terminal scale of 0.02 s the MPC's feedback about the reference was a damper: first
# torque against a 0.01 rad / 0.01 rad/s offset at Q_HOME, Kp 0-45 N m/rad and Kd 41-63 N m s/rad on
# joints 1-4 (Kp/Kd < 1 /s), and the approach of hole 1 lagged by p99 0.16-0.17 rad. With 5 [s/rad^2]
# (velocity errors weighed like a 0.1 s lag, sqrt(5 / 500)) and a terminal scale of 0.3 s (the terminal
# node weighs the state like Scenario 1's whole horizon): Kp 300-500, Kd 34-53 on joints 1-4, and the
# approach p99 0.013 rad (Scenario 2, hole 1, ideal timing); Scenario 1 (300 ms) follows too (p99 0.15
# rad instead of 0.34) with an unchanged force RMSE.
TRAJECTORY_WEIGHTS = PhaseWeights(
    state_q=10.0 / _TUNED_DT, state_v=5.0, state_lambda=0.0, state_terminal_scale=0.3, control=1e-4 / _TUNED_DT,
)
# Pre-contact terminal pose weights: the running rates over 0.3 s (a Scenario 1 horizon), the cost-to-go a
# 30 ms horizon lacks, as for trajectory following. With the published 100 / 20 the tip ran 5-15 mm
# behind its reference at Scenario 2 settings and hole 5 (run alone) was pressed 8 mm off its seat, on
# the plate; with 975 / 300 it stayed within 0.3-2.7 mm and seated (in the hole 94 % of the insertion).
PRE_CONTACT_WEIGHTS = PhaseWeights(
    position=65.0 / _TUNED_DT, position_terminal=0.3 * 65.0 / _TUNED_DT, orientation=20.0 / _TUNED_DT,
    orientation_terminal=0.3 * 20.0 / _TUNED_DT,
    state_q=0.002 / _TUNED_DT, state_v=0.02 / _TUNED_DT, control=1e-4 / _TUNED_DT,
)
# Force weights: the published values (0.01 / 0.05 normal, 0.1 or 0.05 tangential per 20 ms node).
# With the soft-contact model the OCP changes lambda through the tip acceleration (lambda_dot = -K J v
# - B J a), so without a force-rate cost the force loop it plans is as fast as the force weight against
# the control weight allows: from a 10 N error, 2900 N/s at the first 2 ms node (time constant 3.5 ms;
# 20.6 ms at 20 ms nodes, where the node grid caps it). Its first torque pushes the real, stiff seat
# and the measured force comes back through the 10 Hz Butterworth 20-30 ms later: at 2 ms nodes that
# loop oscillated and diverged (Scenario 2, first pass). The force-rate cost sets the loop's speed
# instead (see FORCE_RATE).
#
# FORCE_RATE [s/N^2]: weight of 0.5 |lambda_dot|^2 per second (running nodes, contact phases only).
# The published 6e-7 per 20 ms node is the rate 6e-7 / 0.02 s = 3e-5 s/N^2 (the time scale
# sqrt(3e-5 / 0.5) = 7.7 ms against the normal-force rate 0.5). Planned first-node force rate from
# a 10 N error (10 N / rate = time constant), 2 ms nodes / 20 ms nodes: 3e-5: 9.1 / 23 ms; 3e-4:
# 23 / 37 ms; 1e-3: 37 / 56 ms; 3e-3: 70 / 88 ms. Closed loop (ideal solve timing, full force
# weights, normal-force RMSE): Scenario 1, 3D, wall: 0: 0.96 N, 3e-5: 1.03, 3e-4: 1.61, 1e-3: 2.34 (a
# slower loop follows the force worse where nothing destabilises it); Scenario 2, hole 1: 3e-5: 1.73
# N, 1e-3: 1.68, both stable through insertion and both passes (the 100x smaller force weights without
# a force-rate cost: 3.83 N); hole 5 (run alone, its tip then landing on the plate 8 mm off the seat)
# diverged at insertion with 3e-5 (joint speed 1.8x the limit) and held 30 N with 1e-3 (1.18 N). The published value here costs Scenario 1 least; each
# controller scales it to its own (MPCSettings.force_rate, the presets in deburr.scenarios.config).
FORCE_RATE = 6e-7 / _TUNED_DT  # the published value: 3e-5 s/N^2
INSERTION_WEIGHTS = PhaseWeights(
    position=30.0 / _TUNED_DT, position_terminal=30.0, orientation=20.0 / _TUNED_DT, orientation_terminal=20.0,
    normal_force=0.01 / _TUNED_DT, normal_force_terminal=0.05,
    tangential_force=0.1 / _TUNED_DT, tangential_force_terminal=0.1,
    state_q=0.0, state_v=0.02 / _TUNED_DT, control=1e-4 / _TUNED_DT, force_rate=FORCE_RATE,
)
DEBURRING_WEIGHTS = PhaseWeights(
    position=65.0 / _TUNED_DT, position_terminal=100.0, orientation=20.0 / _TUNED_DT, orientation_terminal=20.0,
    normal_force=0.01 / _TUNED_DT, normal_force_terminal=0.05,
    tangential_force=0.05 / _TUNED_DT, tangential_force_terminal=0.05,
    state_q=0.0, state_v=0.02 / _TUNED_DT, control=1e-4 / _TUNED_DT, force_rate=FORCE_RATE,
)

# The retract: the insertion weights (the force ramping down), with the pre-contact terminal pose weights for the
# lift that follows (free motion). With the insertion's terminal weights (30 / 20) the 30 ms horizon of Scenario 2
# had no cost-to-go for the lift: the arm stood still while the reference rose (hole 2 run alone: 26 mm behind
# after 1 s, joint speeds 0.01 rad/s). Its posture weight (200 1/(rad^2 s), towards the task's joint reference, the
# pre-contact configuration where the lift ends) brings back the redundant degree of freedom that drifts over the
# passes, so that the next approach starts on its path: Scenario 2 (ideal timing), approach tracking p99 of holes
# 2-5 0.027 / 0.039 / 0.017 / 0.014 rad; with 50: 0.089 / 0.096 / 0.061 / 0.017; without: 0.60 / 0.69 / 0.43 / 0.040;
# the rest unchanged but hole 2's fastest joint (0.98 of its speed limit with 200, 0.47 without).
RETRACT_WEIGHTS = replace(INSERTION_WEIGHTS, position_terminal=PRE_CONTACT_WEIGHTS.position_terminal,
                          orientation_terminal=PRE_CONTACT_WEIGHTS.orientation_terminal, state_q=200.0)

# The weights of each phase.
PHASE_WEIGHTS: dict[Phase, PhaseWeights] = {
    Phase.TRAJECTORY: TRAJECTORY_WEIGHTS,
    Phase.PRE_CONTACT: PRE_CONTACT_WEIGHTS,
    Phase.INSERTION: INSERTION_WEIGHTS,
    Phase.DEBURRING: DEBURRING_WEIGHTS,
    Phase.RETRACT: RETRACT_WEIGHTS,
}


def blend(a: PhaseWeights, b: PhaseWeights, s: float) -> PhaseWeights:
    """Weights moving smoothly from ``a`` (s=0) to ``b`` (s=1): a smoothstep of s in [0, 1]."""
    if not np.isfinite(s) or not 0.0 <= s <= 1.0:
        raise ConfigError(f"blend parameter s must be in [0, 1], got {s!r}")
    t = s * s * (3.0 - 2.0 * s)  # C1 smoothstep
    return replace(a, **{f.name: (1.0 - t) * getattr(a, f.name) + t * getattr(b, f.name) for f in fields(a)})


# Columns of the per-node weight matrix (:func:`node_weight_matrix`), the order the native controller step reads
# (csrc/native_step.hpp, WeightColumn): position, orientation, normal force, tangential force, state q, state v,
# state lambda, control, force rate.
WEIGHT_COLUMNS = ("position", "orientation", "normal_force", "tangential_force", "state_q", "state_v",
                  "state_lambda", "control", "force_rate")
_FIELD_NAMES = tuple(f.name for f in fields(PhaseWeights))
# (5 phases, fields) table of PHASE_WEIGHTS, in Phase order
_PHASE_TABLE = np.array([[getattr(PHASE_WEIGHTS[p], name) for name in _FIELD_NAMES] for p in Phase])
_COL = {name: i for i, name in enumerate(_FIELD_NAMES)}


# The phases whose posture weight MPCSettings.contact_posture raises, towards a task's joint path of its passes
CONTACT_POSTURE_PHASES = (Phase.INSERTION, Phase.DEBURRING)


def phase_weights(contact_posture: float = 0.0) -> dict[Phase, PhaseWeights]:
    """:data:`PHASE_WEIGHTS`, with ``contact_posture`` [1/(rad^2 s)] added to the posture weight (``state_q``) of the
    insertion and the deburring (the phases whose joint reference a task's pass plan gives)."""
    if contact_posture == 0.0:
        return PHASE_WEIGHTS
    if not np.isfinite(contact_posture) or contact_posture < 0.0:
        raise ConfigError(f"contact_posture must be a finite number >= 0, got {contact_posture!r}")
    return {p: replace(w, state_q=w.state_q + contact_posture) if p in CONTACT_POSTURE_PHASES else w
            for p, w in PHASE_WEIGHTS.items()}


def node_weight_matrix(prev_phase, phase, s, force_rate_scale: float = 1.0,
                       contact_posture: float = 0.0) -> np.ndarray:
    """The weights of N+1 nodes as an (N+1, 9) matrix (columns :data:`WEIGHT_COLUMNS`), vectorised.

    Node k uses ``blend(PHASE_WEIGHTS[prev_phase[k]], PHASE_WEIGHTS[phase[k]], s[k])`` as
    :meth:`deburr.ocp.builder.NodeTerms.apply` applies it: the running rates on rows 0..N-1, the terminal
    weights on row N (state: ``state_terminal_scale`` x the rates; no control and no force-rate term). The
    force-rate column is multiplied by ``force_rate_scale`` (a controller's force rate / :data:`FORCE_RATE`, as
    :class:`deburr.control.mpc.ForceFeedbackMPC` scales the blended weights); the phases are those of
    :func:`phase_weights` (``contact_posture``)."""
    prev_phase, phase = np.asarray(prev_phase, dtype=int), np.asarray(phase, dtype=int)
    s = np.asarray(s, dtype=float)
    if np.any(~np.isfinite(s)) or np.any(s < 0.0) or np.any(s > 1.0):
        raise ConfigError("blend parameters must be in [0, 1]")
    t = (s * s * (3.0 - 2.0 * s))[:, None]  # the smoothstep of blend()
    table = _PHASE_TABLE
    if contact_posture != 0.0:
        weights = phase_weights(contact_posture)
        table = np.array([[getattr(weights[p], name) for name in _FIELD_NAMES] for p in Phase])
    w = (1.0 - t) * table[prev_phase] + t * table[phase]  # (N+1, fields)
    W = np.empty((w.shape[0], len(WEIGHT_COLUMNS)))
    for j, name in enumerate(WEIGHT_COLUMNS):
        W[:-1, j] = w[:-1, _COL[name]]
    last = w[-1]
    scale = last[_COL["state_terminal_scale"]]
    W[-1] = [last[_COL["position_terminal"]], last[_COL["orientation_terminal"]], last[_COL["normal_force_terminal"]],
             last[_COL["tangential_force_terminal"]], scale * last[_COL["state_q"]], scale * last[_COL["state_v"]],
             scale * last[_COL["state_lambda"]], 0.0, 0.0]
    if force_rate_scale != 1.0:
        W[:-1, -1] *= force_rate_scale
    return W
