"""Truncated deburring passes: the timeline's tilt follows a planned limit, and the planner's limit is what a posture
reaches with the arm clear of the scene (deburr.planning.passes)."""

import math
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from deburr.models.scene import load_scene
from deburr.planning.collision import CollisionChecker
from deburr.planning.ik import arm_pairs
from deburr.planning.passes import DEXTERITY_MIN, dexterity, hole_passes, plan_passes, seated_posture
from deburr.scenarios.scenario2 import load_motions, shipped_motions
from deburr.task.timeline import DEBURRING, HoleTask, TaskTiming


def _tilt_deg(task: HoleTask, R: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip(R[:, 2] @ task.R0[:, 2], -1.0, 1.0)))


def _task(limit=None):
    hole = load_scene("scenario1").holes[0]
    return HoleTask(hole, 0.005, np.zeros((2, 7)), np.array([0.0, 1.0]), TaskTiming(), tilt_limit_deg=limit)


def test_limit_above_nominal_changes_nothing():
    tm = TaskTiming()
    free, capped = _task(), _task(np.full((2, 12), 20.0))
    ts = free.bounds[DEBURRING] + np.linspace(0.0, tm.deburring - 1e-6, 97)
    assert np.allclose(free.at_many(ts).R_ref, capped.at_many(ts).R_ref, atol=1e-12)


def test_tilt_is_the_smaller_of_nominal_and_limit_and_continuous():
    tm = TaskTiming()
    m = 24
    phi = np.linspace(0.0, 2 * math.pi, m, endpoint=False)
    limit = np.vstack([np.full(m, 20.0), 10.0 + 4.0 * np.cos(phi)])  # pass 2: 6-14 deg against its nominal 15
    task = _task(limit)
    t_deb = task.bounds[DEBURRING]
    ts = t_deb + np.linspace(0.0, tm.deburring - 1e-6, 2001)
    refs = task.at_many(ts)
    tilt = np.array([_tilt_deg(task, R) for R in refs.R_ref])
    s = ts - t_deb
    k = np.minimum((s // tm.pass_duration).astype(int), 1)
    s_pass = s - k * tm.pass_duration
    az = 2 * math.pi * s_pass / tm.pass_duration
    settled = s_pass > tm.tilt_ramp
    want = np.where(k == 0, 7.5, np.minimum(15.0, 10.0 + 4.0 * np.cos(az)))
    # the limit is linear between its samples: within the interpolation error of a cosine sampled every 15 deg
    assert np.max(np.abs(tilt[settled] - want[settled])) < 0.15
    assert np.max(np.abs(np.diff(tilt))) < 0.2  # no jump, the pass boundary included
    # the single-instant path agrees with the vectorised one
    for j in (0, 700, 1500, 2000):
        assert np.allclose(task.at(float(ts[j])).R_ref, refs.R_ref[j], atol=1e-12)


def test_bad_limit_is_refused():
    with pytest.raises(ValueError, match="tilt_limit_deg"):
        _task(np.full((3, 12), 10.0))
    with pytest.raises(ValueError, match="tilt_limit_deg"):
        _task(np.array([[np.nan] * 4, [1.0] * 4]))


@pytest.fixture(scope="module")
def workpiece(robot):
    scene = load_scene("workpiece")
    motions = load_motions(shipped_motions(), scene, scene.start_q)
    return scene, motions


def _arm_clearance(checker, q):
    return float(checker.distances(q)[arm_pairs(checker)].min())


def test_planned_passes_keep_the_arm_clear_and_reach_their_poses(robot, workpiece):
    """Hole 5 of the workpiece: the 15 deg pass comes within the margin of the base plane over part of the circle.
    Every planned posture reaches its (truncated) pose with the links at least the margin clear; the 7.5 deg pass
    and most of the 15 deg one keep their nominal tilt."""
    scene, motions = workpiece
    h = 4
    tool_x = robot.tip_pose(motions[h]["q"][-1]).rotation[:, 0]
    checker = CollisionChecker(robot, scene, margin=0.0)
    margin = 0.007
    q_seated = seated_posture(robot, scene.holes[h], motions[h]["q"][-1], TaskTiming().standoff)
    seat = scene.holes[h].seated_tip_center(robot.tool.tip_radius)
    assert np.linalg.norm(robot.tip_pose(q_seated).translation - seat) < 1e-4
    plan = plan_passes(robot, checker, scene.holes[h], q_seated, margin=margin, n_azimuth=16,
                       tool_x=tool_x, smooth_deg=0.0)
    assert plan.tilt_deg.shape == (2, 16) and np.all(plan.tilt_deg <= plan.nominal_deg[:, None] + 1e-9)
    assert plan.truncated[0] == 0.0 and 0.0 < plan.truncated[1] < 0.6
    task = HoleTask(scene.holes[h], robot.tool.tip_radius, np.zeros((2, 7)), np.array([0.0, 1.0]), TaskTiming(),
                    tool_x=tool_x)
    for k in range(2):
        for j, phi in enumerate(plan.azimuth):
            q = plan.q[k, j]
            pose = robot.tip_pose(q)
            u = math.cos(phi) * task.e1 + math.sin(phi) * task.e2
            R = pin.exp3(math.radians(plan.tilt_deg[k, j]) * u) @ task.R0
            assert np.linalg.norm(pose.translation - task.seat) < 1e-3
            assert np.linalg.norm(pin.log3(pose.rotation.T @ R)) < math.radians(1.0)
            assert _arm_clearance(checker, q) >= plan.margin - 5e-4
            assert plan.clearance[k, j] == pytest.approx(_arm_clearance(checker, q))


def test_without_obstacles_nothing_is_truncated(robot, workpiece):
    """The same posture in the workpiece without its obstacles (planes, ribs, shelf): the full circles."""
    scene, motions = workpiece
    h = 4
    bare = replace(scene, obstacles=())
    checker = CollisionChecker(robot, bare, margin=0.0)
    tool_x = robot.tip_pose(motions[h]["q"][-1]).rotation[:, 0]
    tilts = hole_passes(robot, checker, bare.holes[h], motions[h]["q"][-1], TaskTiming(), 0.007, tool_x).tilt_deg
    assert np.allclose(tilts, np.array(TaskTiming().tilts_deg)[:, None], atol=0.1)
    assert hole_passes(robot, checker, bare.holes[h], motions[h]["q"][-1], TaskTiming(), None, tool_x) is None


def test_unreachable_seat_leaves_the_nominal_circles(robot, workpiece):
    """A reference that ends where no seated posture is reached (here a hole moved 3 m out): no plan, the nominal
    circles (the scenarios then list the hole under ``passes_not_planned``)."""
    scene, motions = workpiece
    far = replace(scene.holes[0], center=scene.holes[0].center + np.array([3.0, 0.0, 0.0]))
    assert seated_posture(robot, far, motions[0]["q"][-1], TaskTiming().standoff) is None
    checker = CollisionChecker(robot, scene, margin=0.0)
    tool_x = robot.tip_pose(motions[0]["q"][-1]).rotation[:, 0]
    assert hole_passes(robot, checker, far, motions[0]["q"][-1], TaskTiming(), 0.007, tool_x) is None


def test_retract_tilts_back_to_upright_without_a_jump():
    """The last pass ends tilted (at azimuth 0); the retract brings the tool upright over the tilt ramp instead of in
    one step, with and without a truncation plan; at_many equals at."""
    tm = TaskTiming()
    for limit in (None, np.vstack([np.full(12, 20.0), np.full(12, 9.0)])):
        task = _task(limit)
        t_ret = task.bounds[-2]
        ts = t_ret + np.linspace(-0.2, tm.retract - 1e-6, 801)
        refs = task.at_many(ts)
        tilt = np.array([_tilt_deg(task, R) for R in refs.R_ref])
        end = 15.0 if limit is None else 9.0
        assert tilt[np.searchsorted(ts, t_ret) - 1] == pytest.approx(end, abs=0.2)
        assert np.max(np.abs(np.diff(tilt))) < 0.2
        assert tilt[-1] == pytest.approx(0.0, abs=1e-6)
        for j in (0, 300, 500, 800):
            assert np.allclose(task.at(float(ts[j])).R_ref, refs.R_ref[j], atol=1e-12)


def test_planned_joint_path_stays_dexterous_and_closes(robot, workpiece):
    """Hole 3 of the workpiece: left to the IK continuation, its 15 deg pass went through a wrist near-singularity
    (smallest singular value of the tip Jacobian 0.014) and the path came back round in another null-space posture.
    Planned, every posture keeps DEXTERITY_MIN (within the solver's tolerance), and the step across the end of each
    circle is no larger than the steps along it."""
    scene, motions = workpiece
    h = 2
    tool_x = robot.tip_pose(motions[h]["q"][-1]).rotation[:, 0]
    checker = CollisionChecker(robot, scene, margin=0.0)
    q_seated = seated_posture(robot, scene.holes[h], motions[h]["q"][-1], TaskTiming().standoff)
    plan = plan_passes(robot, checker, scene.holes[h], q_seated, margin=0.008, n_azimuth=24, tool_x=tool_x)
    assert plan.dexterity.shape == (2, 24)
    assert plan.dexterity.min() >= DEXTERITY_MIN - 0.003
    for k in range(2):
        np.testing.assert_allclose(plan.dexterity[k], [dexterity(robot, q) for q in plan.q[k]], rtol=1e-9)
        steps = np.linalg.norm(np.diff(plan.q[k], axis=0), axis=1)
        wrap = np.linalg.norm(plan.q[k, 0] - plan.q[k, -1])
        assert wrap <= 1.2 * steps.max() + 1e-3
    # without the joint path (a controller that does not track it) the tilts are planned for clearance alone: more
    # tilt, through postures below the floor
    free = plan_passes(robot, checker, scene.holes[h], q_seated, margin=0.008, n_azimuth=24, tool_x=tool_x,
                       joint_path=False)
    assert free.dexterity.min() < DEXTERITY_MIN - 0.01
    assert free.tilt_deg.mean() > plan.tilt_deg.mean() + 0.5
