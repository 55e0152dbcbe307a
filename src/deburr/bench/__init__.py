"""Benchmarks: realistic MPC steps replayed through the controller, timed against a rigid Crocoddyl baseline.

``deburr bench mpc`` (:mod:`deburr.bench.cli`) drives :class:`deburr.control.mpc.ForceFeedbackMPC` over the
states and references of a Scenario 1 deburring pass (:mod:`deburr.bench.replay`) and times each step beside a
horizon built from Crocoddyl's own rigid free-dynamics models (:mod:`deburr.bench.baseline`).
"""
