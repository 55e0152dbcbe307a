"""The force-feedback OCP: residuals, constraints, task-phase weights and the builder."""

from deburr.ocp.builder import OCP, OCPConfig, SolveResult, build_ocp
from deburr.ocp.phases import PHASE_WEIGHTS, Phase, PhaseWeights, blend

__all__ = ["OCP", "OCPConfig", "SolveResult", "build_ocp", "Phase", "PhaseWeights", "PHASE_WEIGHTS", "blend"]
