"""The force-feedback OCP: residuals, constraints, task-phase weights and the builder."""

from deburr.ocp.builder import OCP, QP_KERNELS, OCPConfig, SolveResult, build_ocp, make_csqp
from deburr.ocp.phases import PHASE_WEIGHTS, Phase, PhaseWeights, blend

__all__ = ["OCP", "OCPConfig", "QP_KERNELS", "SolveResult", "build_ocp", "make_csqp", "Phase", "PhaseWeights", "PHASE_WEIGHTS", "blend"]
