"""The force-feedback OCP: residuals, constraints, task-phase weights and the builder."""

from deburr.ocp.builder import OCP, OCPConfig, SolveResult, build_ocp
from deburr.ocp.phases import DEBURRING, INSERTION, PHASES, PRE_CONTACT, TRAJECTORY_FOLLOWING, PhaseWeights, blend

__all__ = ["OCP", "OCPConfig", "SolveResult", "build_ocp", "PhaseWeights", "blend", "PHASES",
           "TRAJECTORY_FOLLOWING", "PRE_CONTACT", "INSERTION", "DEBURRING"]
