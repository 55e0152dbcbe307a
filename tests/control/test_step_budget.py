"""The step budget: the solver gets what the whole controller step has left of its share of the period."""

import time
from dataclasses import replace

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


def test_no_iteration_starts_that_would_end_past_the_budget(robot):
    """After solves of 0.4 ms per SQP iteration the solver stops starting iterations 0.4 ms before the budget's end
    (CSQP checks its time only between iterations); the running mean follows the iterations' times."""
    from deburr.control.mpc import ITER_TIME_WEIGHT
    from deburr.ocp import SolveResult

    scene = load_scene("workpiece")
    m = ForceFeedbackMPC(robot, None, MPCSettings(rate_hz=500.0, horizon_s=0.03, solve_budget=0.8), scene.start_q)
    res = SolveResult(xs=np.zeros((16, 17)), us=np.zeros((15, 7)), iters=3, qp_iters=25, kkt=0.0, cost=0.0, ok=True,
                      converged=False, time_ms=1.2)
    m._note_iteration_time(res)
    assert m._iter_s == pytest.approx(0.4e-3)
    m._budget_solver(time.perf_counter() - 0.5e-3)
    assert m.ocp.solver.max_solve_time == pytest.approx(0.8 * m.settings.period - 0.5e-3 - 0.4e-3, abs=5e-5)
    m._note_iteration_time(replace(res, time_ms=0.6))  # 0.2 ms per iteration
    assert m._iter_s == pytest.approx((1 - ITER_TIME_WEIGHT) * 0.4e-3 + ITER_TIME_WEIGHT * 0.2e-3)
    # with the native clock: the last iteration's time; a one-iteration solve changes nothing; at most a period
    m._iter_s = 0.0
    m._note_iteration_time(res, np.array([0.8, 0.3, 0.25]))
    assert m._iter_s == pytest.approx(0.25e-3)
    m._note_iteration_time(replace(res, iters=1, time_ms=0.8), np.array([0.8]))
    assert m._iter_s == pytest.approx(0.25e-3)
    m._note_iteration_time(res, np.array([0.8, 0.3, 50.0]))
    assert m._iter_s == pytest.approx((1 - ITER_TIME_WEIGHT) * 0.25e-3 + ITER_TIME_WEIGHT * m.settings.period)


def test_the_native_clock_times_each_sqp_iteration(robot):
    """The native step stamps every SQP iteration: as many entries as iterations, summing to about the solve."""
    pytest.importorskip("deburr.native._native")
    from deburr.models.robot import Q_HOME
    from deburr.scenarios.scenario1 import plan_hole
    from deburr.task.timeline import TaskTiming

    task = plan_hole(robot, load_scene("scenario1"), 0, Q_HOME, TaskTiming())
    m = ForceFeedbackMPC(robot, None, MPCSettings(rate_hz=500.0, horizon_s=0.03, solve_budget=0.0), Q_HOME)
    m.ocp.solver.termination_tolerance = 0.0
    for t in (0.0, 0.002):
        m.compute(t, Q_HOME, np.zeros(7), np.zeros(3), task)
        step = m._native_step
        it = np.asarray(step.iter_ms)
        assert len(it) == step.iters == 3 and np.all(it > 0)
        assert it.sum() <= step.time_ms + 1e-9 and it.sum() > 0.5 * step.time_ms


def test_no_budget_leaves_the_solver_alone(robot):
    scene = load_scene("workpiece")
    m = ForceFeedbackMPC(robot, None, MPCSettings(solve_budget=0.0), scene.start_q)
    m._budget_solver(time.perf_counter() - 1.0)
    assert not np.isfinite(m.ocp.solver.max_solve_time)
