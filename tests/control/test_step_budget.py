"""The step budget: the solver gets what the whole controller step has left of its share of the period."""

import time

import numpy as np
import pytest

from deburr.control.mpc import MIN_SOLVE_SHARE, ForceFeedbackMPC, MPCSettings
from deburr.models.geometry import build_collision_model
from deburr.models.scene import load_scene


@pytest.fixture(scope="module")
def mpc(robot):
    scene = load_scene("workpiece")
    cm = build_collision_model(robot, scene, tip_plates=True)
    return ForceFeedbackMPC(robot, cm, MPCSettings(rate_hz=500.0, horizon_s=0.03, solve_budget=0.8), scene.start_q)


def test_solver_gets_what_the_step_has_left(mpc):
    period = mpc.settings.period
    mpc._budget_solver(time.perf_counter() - 0.5e-3)  # the step spent 0.5 ms before the solve
    assert mpc.ocp.solver.max_solve_time == pytest.approx(0.8 * period - 0.5e-3, abs=5e-5)
    mpc._budget_solver(time.perf_counter() - 10e-3)  # overrun before the solve: the floor
    assert mpc.ocp.solver.max_solve_time == pytest.approx(MIN_SOLVE_SHARE * period)


def test_no_budget_leaves_the_solver_alone(robot):
    scene = load_scene("workpiece")
    m = ForceFeedbackMPC(robot, None, MPCSettings(solve_budget=0.0), scene.start_q)
    m._budget_solver(time.perf_counter() - 1.0)
    assert not np.isfinite(m.ocp.solver.max_solve_time)


def test_ideal_timing_has_no_budget_so_the_run_does_not_depend_on_the_load(robot):
    """With ideal timing a plan reaches the motors at once: a budget would only make the solver's iterations depend
    on how busy the machine is (a campaign trial and its rerun then differed)."""
    scene = load_scene("workpiece")
    assert MPCSettings(solve_timing="ideal", solve_budget=0.6).budget_s == float("inf")
    assert MPCSettings(solve_timing="measured", solve_budget=0.6, rate_hz=200.0).budget_s == pytest.approx(0.003)
    m = ForceFeedbackMPC(robot, None, MPCSettings(solve_timing="ideal", solve_budget=0.6), scene.start_q)
    assert not np.isfinite(m.ocp.solver.max_solve_time)
    m._budget_solver(time.perf_counter() - 1.0)
    assert not np.isfinite(m.ocp.solver.max_solve_time)
