"""A short closed loop with the real MPC and world: plans reach the motors, a corrupted sensor
reading triggers the safe fallback (counted, never a non-finite torque) and the loop recovers."""

from dataclasses import replace

import numpy as np
import pytest

from deburr.control.loop import run_closed_loop
from deburr.control.mpc import ForceFeedbackMPC, MPCSettings
from deburr.eval.runlog import RunLogRecorder
from deburr.models.geometry import build_collision_model
from deburr.models.robot import Q_HOME, build_robot
from deburr.models.scene import load_scene
from deburr.sim.world import SensorNoise, World
from deburr.task.scenario1 import plan_hole
from deburr.task.timeline import TaskTiming


@pytest.mark.parametrize("timing", ["ideal", "measured"])
def test_fallback_on_nan_measurement_and_recovery(timing):
    robot = build_robot()
    scene = load_scene("scenario1").without_tag("wall")
    task = plan_hole(robot, scene, 0, Q_HOME, TaskTiming())
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    mpc = ForceFeedbackMPC(robot, build_collision_model(robot, scene), MPCSettings(solve_timing=timing), Q_HOME)
    real_measure = world.measure

    def faulty_measure():
        m = real_measure()
        if 0.05 <= m.t < 0.10:
            return replace(m, q=np.full(7, np.nan))
        return m

    world.measure = faulty_measure
    rec = RunLogRecorder()
    run_closed_loop(world, mpc, [task], rec, duration=0.3, progress=False)
    log = rec.finish()
    assert np.all(np.isfinite(log.tau))
    bad = (log.solve_t >= 0.05) & (log.solve_t < 0.10)
    assert bad.sum() >= 1 and np.all(log.fallback[bad])  # every solve in the faulty window fell back
    assert not np.any(log.fallback[log.solve_t >= 0.15])  # and the MPC took over again afterwards
    # the arm held still through the fault and followed the approach reference afterwards
    assert np.max(np.abs(log.q[-1] - Q_HOME)) < 0.05
    if timing == "measured":
        assert np.all(log.solve_ms[~log.fallback] > 0)
