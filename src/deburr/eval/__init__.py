"""Evaluation: run logs (:mod:`.runlog`), metrics (:mod:`.metrics`), figures (:mod:`.plots`,
matplotlib Agg) and self-contained HTML reports (:mod:`.report`).

Only the light modules are imported here; import ``deburr.eval.plots`` / ``deburr.eval.report``
explicitly (they load matplotlib).
"""
from deburr.eval.metrics import force_manipulability, hole_metrics, run_metrics
from deburr.eval.runlog import Phase, RunLog, RunLogRecorder

__all__ = ["Phase", "RunLog", "RunLogRecorder", "force_manipulability", "hole_metrics",
           "run_metrics"]
