"""A short closed loop with the real MPC and world: plans reach the motors, a corrupted sensor
reading triggers the safe fallback (counted, never a non-finite torque) and the loop recovers."""

from dataclasses import replace

import numpy as np
import pytest

from deburr.scenarios.loop import run_closed_loop
from deburr.control.mpc import ForceFeedbackMPC, MPCSettings
from deburr.eval.runlog import RunLogRecorder
from deburr.models.geometry import build_collision_model
from deburr.models.robot import Q_HOME, build_robot
from deburr.models.scene import load_scene
from deburr.sim.world import SensorNoise, World
from deburr.scenarios.scenario1 import plan_hole
from deburr.task.timeline import TaskTiming

FAULTY_SOLVES = (2, 3)  # the joint reading is NaN while the MPC makes its 3rd and 4th solve


@pytest.mark.parametrize("timing, duration", [("ideal", 0.1), ("measured", 1.0)])
def test_fallback_on_nan_measurement_and_recovery(timing, duration):
    robot = build_robot()
    scene = load_scene("scenario1").without_tag("wall")
    task = plan_hole(robot, scene, 0, Q_HOME, TaskTiming())
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    mpc = ForceFeedbackMPC(robot, build_collision_model(robot, scene), MPCSettings(solve_timing=timing), Q_HOME)
    solves = {"n": 0}
    real_measure, real_compute = world.measure, mpc.compute

    def faulty_measure():  # a sensor fault, timed by the MPC's solve count (machine-speed independent)
        m = real_measure()
        return replace(m, q=np.full(7, np.nan)) if solves["n"] in FAULTY_SOLVES else m

    def counting_compute(*args, **kwargs):
        out = real_compute(*args, **kwargs)
        solves["n"] += 1
        return out

    world.measure, mpc.compute = faulty_measure, counting_compute
    rec = RunLogRecorder()
    run_closed_loop(world, mpc, [task], rec, duration=duration, progress=False)
    log = rec.finish()
    assert log.n_solves >= 6, "the run is too short to see the recovery"
    assert np.all(np.isfinite(log.tau))
    assert np.all(log.fallback[list(FAULTY_SOLVES)])  # every solve on the faulty reading fell back
    assert not np.any(log.fallback[5:])  # and the MPC took over again afterwards
    assert not np.any(log.fallback[:2])
    if timing == "ideal":  # the arm held still through the fault (the approach barely started)
        assert np.max(np.abs(log.q[-1] - Q_HOME)) < 0.05
    else:  # plans were delayed by their measured solve time
        assert np.all(log.solve_ms[~log.fallback] > 0)


def test_constrained_pair_distance_is_logged():
    import pinocchio as pin

    from deburr.models.robot import FOREARM

    robot = build_robot()
    scene = load_scene("scenario1")
    task = plan_hole(robot, scene, 0, Q_HOME, TaskTiming())
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    cm = build_collision_model(robot, scene)
    pairs = ((FOREARM, "wall"),)
    settings = MPCSettings(solve_timing="ideal", collision_pairs=pairs)
    mpc = ForceFeedbackMPC(robot, cm, settings, Q_HOME)
    rec = RunLogRecorder()
    run_closed_loop(world, mpc, [task], rec, duration=0.03, progress=False, collision_model=cm)
    log = rec.finish()
    assert log.pair_clearance.shape == (log.n_steps, 1) and np.all(np.isfinite(log.pair_clearance))
    # the first sample is the pair's distance at the start configuration, in the MPC's model
    data, gdata = robot.model.createData(), pin.GeometryData(cm.geom_model)
    pin.updateGeometryPlacements(robot.model, data, cm.geom_model, gdata, Q_HOME)
    d0 = pin.computeDistance(cm.geom_model, gdata, cm.pair_index(FOREARM, "wall")).min_distance
    assert log.pair_clearance[0, 0] == pytest.approx(d0, abs=1e-9) and 0.02 < d0 < 0.5
    assert log.meta["clearance_cutoff_m"] == 0.10
    assert log.meta["passes_completed"] == [False]  # stopped long before the passes


def test_scenario1_without_wall_watches_where_the_wall_would_be(tmp_path):
    from deburr.eval.runlog import RunLog
    from deburr.scenarios.scenario1 import Condition, run_condition

    d = run_condition(Condition("3d", False), tmp_path / "run", duration=0.03, video=False, progress=False,
                      settings=MPCSettings(solve_timing="ideal"))
    log = RunLog.load(d)
    assert log.meta["collision_pairs"] == []
    assert log.clearance_pairs == [("link5", "wall", False)]
    assert np.all(np.isfinite(log.pair_clearance)) and log.pair_clearance.shape == (log.n_steps, 1)
    assert log.meta["truncated"] is True and log.meta["duration_full_s"] > 10
