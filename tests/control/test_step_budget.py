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


def test_solver_leaves_the_steps_measured_tail(robot):
    """The solver also leaves what the step's end took after it returned (the median over the last steps), so that
    the whole step fits the budget: measured through compute, then applied by the budget."""
    from deburr.bench.replay import deburring_pass
    from deburr.control.mpc import TAIL_WINDOW

    scene = load_scene("scenario1")
    dp = deburring_pass(robot, scene, window_s=0.1, offset_s=0.05)
    rep = dp.replay(period=0.002, n=3, seed=0)
    m = ForceFeedbackMPC(robot, None, MPCSettings(rate_hz=500.0, horizon_s=0.03, solve_budget=0.8),
                         dp.spline(dp.t_start))
    for i in range(3):
        assert m.compute(float(rep.t[i]), rep.q[i], rep.v[i], rep.force_world[i], dp.task).plan is not None
    assert len(m._tail_s) == 3 and all(0.0 < x < 0.05 for x in m._tail_s)
    m._tail_s = [0.3e-3, 0.2e-3, 5e-3] + [0.2e-3] * (TAIL_WINDOW - 3)  # one slow end among them: the median
    period = m.settings.period
    m._budget_solver(time.perf_counter() - 0.5e-3)
    assert m.ocp.solver.max_solve_time == pytest.approx(0.8 * period - 0.5e-3 - 0.2e-3, abs=5e-5)
    m.compute(float(rep.t[0]) + 0.002, rep.q[0], rep.v[0], rep.force_world[0], dp.task)
    assert len(m._tail_s) == TAIL_WINDOW  # a window: the oldest went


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


def test_iteration_fit_ends_a_solve_before_an_iteration_it_cannot_finish(robot):
    """The native step's rule (MPCSettings.iteration_fit): after each SQP iteration the solve goes on only if the
    time used plus iteration_fit x that iteration's duration stays within the budget. With a budget no iteration
    comes near (10 s) and a huge share, the first iteration's check ends the solve (1 SQP iteration instead of 3);
    with 0 the rule is off. The solver's own callbacks run either way and, with its budget, are put back after."""
    from dataclasses import replace

    from deburr.bench.mpc import _Counter
    from deburr.bench.replay import deburring_pass
    from deburr.scenarios.config import MPC_PRESETS

    pytest.importorskip("deburr.native._native")
    scene = load_scene("scenario1")
    dpass = deburring_pass(robot, scene, window_s=0.1, offset_s=0.05)
    cm = build_collision_model(robot, scene)
    rep = dpass.replay(period=0.002, n=1, seed=0)
    base = replace(MPC_PRESETS["scenario2"], collision="paper", collision_pairs=dpass.wall_pairs, solve_budget=0.0,
                   max_sqp_iters=3, max_qp_iters=25)  # the paper's iterations: the rule acts between SQP iterations
    iters = {}
    for fit in (0.0, 1e9):
        m = ForceFeedbackMPC(robot, cm, replace(base, iteration_fit=fit), dpass.spline(dpass.t_start))
        m.ocp.solver.termination_tolerance = 0.0  # every solve runs its 3 iterations unless stopped
        counter = _Counter(base.max_qp_iters)
        m.ocp.solver.setCallbacks([counter])
        m.ocp.solver.max_solve_time = 10.0
        m._budget_solver = lambda t_in: None  # keep the 10 s budget (budget_s is inf with solve_budget 0)
        out = m.compute(float(rep.t[0]), rep.q[0], rep.v[0], rep.force_world[0], dpass.task)
        assert out.plan is not None
        iters[fit] = (int(m._native_step.iters), bool(m._native_step.fit_stopped), counter.n)
        assert m.ocp.solver.max_solve_time == 10.0  # the budget is back
        assert len(m.ocp.solver.getCallbacks()) == 1  # the rule's callback is gone again
    assert iters[0.0] == (3, False, 3)
    assert iters[1e9][:2] == (1, True) and iters[1e9][2] == 1


def test_adaptive_latency_follows_the_median_step_time(robot):
    """MPCSettings.latency_adaptive: with measured timing the step predicts as far ahead as its recent steps took (the
    median of the last LATENCY_WINDOW, rounded up to PREDICT_STEP_S), never less than latency_s; off, or with ideal
    timing, latency_s. Each compute() adds its own wall time to the window."""
    from deburr.control.mpc import LATENCY_WINDOW, PREDICT_STEP_S

    scene = load_scene("workpiece")
    kw = dict(rate_hz=500.0, horizon_s=0.03, latency_s=0.002)
    m = ForceFeedbackMPC(robot, None, MPCSettings(latency_adaptive=True, **kw), scene.start_q)
    assert m.latency() == 0.002  # no step yet
    m._step_s = [0.0021] * 20 + [0.050] * 5  # mostly 2.1 ms, a few stalls: the median is not moved by them
    assert m.latency() == pytest.approx(3 * PREDICT_STEP_S)
    m._step_s = [0.0012] * LATENCY_WINDOW  # faster than latency_s: latency_s
    assert m.latency() == 0.002
    m._step_s = [0.0031] * LATENCY_WINDOW
    assert m.latency() == pytest.approx(4 * PREDICT_STEP_S)
    m._step_s = [1.0] * LATENCY_WINDOW  # never beyond the horizon's last node
    assert m.latency() == pytest.approx(0.03 - m.settings.dt)
    for s in (MPCSettings(**kw), MPCSettings(latency_adaptive=True, solve_timing="ideal", **kw)):
        other = ForceFeedbackMPC(robot, None, s, scene.start_q)
        other._step_s = [0.0031] * LATENCY_WINDOW
        assert other.latency() == 0.002
    # compute() keeps the window: a non-finite measurement returns at once, and still counts
    m._step_s = []
    for _ in range(LATENCY_WINDOW + 3):
        out = m.compute(0.0, np.full(7, np.nan), np.zeros(7), np.zeros(3), None)
        assert out.plan is None
    assert len(m._step_s) == LATENCY_WINDOW and max(m._step_s) < 0.01
