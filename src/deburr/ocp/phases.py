"""Task-phase weight sets (paper, "Task-phase weighting") and their smooth blend.

Costs are ``0.5 * w * ||r||^2`` (Crocoddyl's convention). Starting values: the authors' public
polishing OCP (force 0.01 / terminal 0.05, translation 65 / terminal 100, rotation 20,
gravity-compensated control 1e-4, state 0.02).

* trajectory following: state reference active, no force, no pose;
* pre-contact: pose tracking up, less state reference;
* insertion: normal force up, tangential force weight large (0.1, twice the deburring value),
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
    """Weights of one node's cost terms (running values; ``*_terminal`` on the terminal node)."""

    position: float = 0.0  # [1/m^2] tool-tip translation e_p
    position_terminal: float = 0.0  # [1/m^2]
    orientation: float = 0.0  # [1/rad^2] e_R
    orientation_terminal: float = 0.0  # [1/rad^2]
    normal_force: float = 0.0  # [1/N^2] e_par
    normal_force_terminal: float = 0.0  # [1/N^2]
    tangential_force: float = 0.0  # [1/N^2] e_perp (3D only)
    tangential_force_terminal: float = 0.0  # [1/N^2]
    state_q: float = 0.0  # [1/rad^2] q - q_ref
    state_v: float = 0.0  # [s^2/rad^2] v - v_ref
    state_lambda: float = 0.0  # [1/N^2] lambda - lambda_ref (force-rate-like regularisation)
    state_terminal_scale: float = 1.0  # [-] terminal state weight = scale * running
    control: float = 1e-4  # [1/(N m)^2] u - tau_ref(q, lambda)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ConfigError(f"PhaseWeights.{f.name} must be a finite number >= 0, got {v!r}")

    def as_dict(self) -> dict:
        return asdict(self)


# Trajectory following tracks a moving joint reference (the prior or the baseline path), so its
# state weight is a tracking weight, not the posture regularisation (0.02) of the published
# polishing OCP: with 0.02 the closed loop lagged the reference by more than 20 cm over 2 s
# (measured in Scenario 1); 10 / 0.5 follow it to within a few mm.
TRAJECTORY_WEIGHTS = PhaseWeights(
    state_q=10.0, state_v=0.5, state_lambda=0.0, control=1e-4,
)
PRE_CONTACT_WEIGHTS = PhaseWeights(
    position=65.0, position_terminal=100.0, orientation=20.0, orientation_terminal=20.0,
    state_q=0.002, state_v=0.02, control=1e-4,
)
INSERTION_WEIGHTS = PhaseWeights(
    position=30.0, position_terminal=30.0, orientation=20.0, orientation_terminal=20.0,
    normal_force=0.01, normal_force_terminal=0.05, tangential_force=0.1, tangential_force_terminal=0.1,
    state_q=0.0, state_v=0.02, control=1e-4,
)
DEBURRING_WEIGHTS = PhaseWeights(
    position=65.0, position_terminal=100.0, orientation=20.0, orientation_terminal=20.0,
    normal_force=0.01, normal_force_terminal=0.05, tangential_force=0.05, tangential_force_terminal=0.05,
    state_q=0.0, state_v=0.02, control=1e-4,
)

# The weights of each phase (the retract reuses the insertion weights: the force ramping down).
PHASE_WEIGHTS: dict[Phase, PhaseWeights] = {
    Phase.TRAJECTORY: TRAJECTORY_WEIGHTS,
    Phase.PRE_CONTACT: PRE_CONTACT_WEIGHTS,
    Phase.INSERTION: INSERTION_WEIGHTS,
    Phase.DEBURRING: DEBURRING_WEIGHTS,
    Phase.RETRACT: INSERTION_WEIGHTS,
}


def blend(a: PhaseWeights, b: PhaseWeights, s: float) -> PhaseWeights:
    """Weights moving smoothly from ``a`` (s=0) to ``b`` (s=1): a smoothstep of s in [0, 1]."""
    if not np.isfinite(s) or not 0.0 <= s <= 1.0:
        raise ConfigError(f"blend parameter s must be in [0, 1], got {s!r}")
    t = s * s * (3.0 - 2.0 * s)  # C1 smoothstep
    return replace(a, **{f.name: (1.0 - t) * getattr(a, f.name) + t * getattr(b, f.name) for f in fields(a)})
