"""Part localisation (deburr.control.localise): the workpiece's placement error fitted from the seats found, and the
controller moving later holes by it (MPCSettings.part_localisation)."""

import math

import numpy as np
import pinocchio as pin
import pytest

from deburr.control.localise import PartLocaliser, rigid_fit
from deburr.control.mpc import ForceFeedbackMPC, MPCSettings
from deburr.models.geometry import build_collision_model
from deburr.models.proximity import PairRanker
from deburr.models.scene import load_scene
from deburr.ocp.phases import Phase
from deburr.planning.passes import seated_posture
from deburr.scenarios.scenario2 import load_motions, shipped_motions
from deburr.task.timeline import HoleTask, TaskTiming

# the part's placement error: 1.5 deg about the vertical and a little about x and y, about the holes' centroid
# (CENTROID), then a shift; as x_real = R_TRUE x + P_TRUE
R_TRUE = pin.exp3(np.array([0.0, 0.0, math.radians(1.5)])) @ pin.exp3(np.array([0.003, -0.002, 0.0]))
CENTROID = np.mean([h.center for h in load_scene("workpiece").holes], axis=0)
P_TRUE = CENTROID - R_TRUE @ CENTROID + np.array([0.002, -0.0015, 0.001])


@pytest.fixture(scope="module")
def workpiece(robot):
    scene = load_scene("workpiece")
    return scene, build_collision_model(robot, scene, tip_plates=True)


def _seats(robot, scene):
    """(name, model's seated tip centre, where the moved part puts it) of every hole of the workpiece."""
    r = robot.tool.tip_radius
    return [(h.name, h.seated_tip_center(r), R_TRUE @ h.seated_tip_center(r) + P_TRUE) for h in scene.holes]


def test_rigid_fit_recovers_a_placement_and_falls_back_to_the_mean_offset(robot, workpiece):
    scene, _ = workpiece
    seats = _seats(robot, scene)
    a, b = np.array([s[1] for s in seats]), np.array([s[2] for s in seats])
    R, p = rigid_fit(a[:3], b[:3])
    np.testing.assert_allclose(R, R_TRUE, atol=1e-9)
    np.testing.assert_allclose(p, P_TRUE, atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # one or two seats: the mean offset
    R2, p2 = rigid_fit(a[:2], b[:2])
    np.testing.assert_array_equal(R2, np.eye(3))
    np.testing.assert_allclose(p2, (b[:2] - a[:2]).mean(axis=0))
    # three seats on a line: no rotation is fitted
    line = a[0] + np.outer([0.0, 0.05, 0.1], [1.0, 0.0, 0.0])
    R3, p3 = rigid_fit(line, line + [0.001, 0.0, 0.0])
    np.testing.assert_array_equal(R3, np.eye(3))
    np.testing.assert_allclose(p3, [0.001, 0.0, 0.0], atol=1e-15)
    R0, p0 = rigid_fit(np.zeros((0, 3)), np.zeros((0, 3)))
    np.testing.assert_array_equal(R0, np.eye(3))
    with pytest.raises(ValueError):
        rigid_fit(a[:3], b[:2])


def test_the_localiser_leaves_out_a_seat_that_misses_the_fit_and_refuses_a_far_one(robot, workpiece):
    scene, _ = workpiece
    seats = _seats(robot, scene)
    loc = PartLocaliser()
    for name, a, b in seats[:4]:
        assert loc.observe(name, a, b)
    # the fifth "seat" is the tip on the plate 7 mm beside the countersink: within the offset gate, off the fit
    name, a, b = seats[4]
    assert loc.observe(name, a, b + np.array([0.007, 0.0, 0.0]))
    assert loc.used == [s[0] for s in seats[:4]]
    np.testing.assert_allclose(loc.R, R_TRUE, atol=1e-9)
    np.testing.assert_allclose(loc.p, P_TRUE, atol=1e-9)
    # farther than max_offset_m from its model: not taken
    assert not loc.observe("hole9", a, a + np.array([0.0, 0.02, 0.0]))
    assert not loc.log[-1]["taken"] and loc.log[-2]["taken"]
    # a hole seen again replaces its seat
    loc.observe(name, a, b)
    assert sorted(loc.used) == sorted(s[0] for s in seats)


def test_a_corrected_task_puts_its_seat_where_the_fit_puts_the_part(robot, workpiece):
    scene, _ = workpiece
    q = np.array(scene.start_q, dtype=float)
    task = HoleTask(scene.holes[2], robot.tool.tip_radius, np.array([q, q]), np.array([0.0, 1.0]), TaskTiming(),
                    tool_x=np.array([1.0, 0.0, 0.0]))
    loc = PartLocaliser()
    assert loc.corrected_task(task) is task  # nothing known yet
    for name, a, b in _seats(robot, scene)[:3]:
        loc.observe(name, a, b)
    moved = loc.corrected_task(task)
    np.testing.assert_allclose(moved.seat, R_TRUE @ task.seat + P_TRUE, atol=1e-12)
    np.testing.assert_allclose(moved.n, R_TRUE @ task.n, atol=1e-12)
    np.testing.assert_allclose(moved.R0, R_TRUE @ task.R0, atol=1e-9)
    assert moved.hole.name == task.hole.name and moved.t0 == task.t0
    np.testing.assert_array_equal(moved.q_path, task.q_path)


def _moved_pose(robot, q):
    T = robot.tip_pose(q)
    return R_TRUE @ T.translation + P_TRUE, R_TRUE @ T.rotation[:, 2]


def test_a_corrected_task_moves_its_joint_references_with_the_part(robot, workpiece):
    """With the robot, the corrected task's seated posture and every posture of its passes' joint path put the tip
    centre and the tool axis where the fit moves them (1e-8 m, 1e-8 rad), with a joint move of the order of the fit's
    (not a jump to another posture), and the approach ends at such a posture while its start stays where it was (the
    arm is there)."""
    scene, _ = workpiece
    motions = load_motions(shipped_motions(), scene, np.array(scene.start_q))
    hole = scene.holes[2]
    q_pre = motions[2]["q"][-1]
    qs = seated_posture(robot, hole, q_pre, TaskTiming().standoff)
    n_tilts = len(TaskTiming().tilts_deg)
    J = robot.tip_jacobian(qs, angular=True)
    pass_q = np.array([[qs + np.linalg.pinv(J) @ np.r_[0.0, 0.0, 0.0, 0.05 * k, 0.02 * j, 0.0] for k in range(3)]
                       for j in range(n_tilts)])
    q_path = np.array([scene.start_q, 0.5 * (np.array(scene.start_q) + q_pre), q_pre])
    task = HoleTask(hole, robot.tool.tip_radius, q_path, np.array([0.0, 1.0, 2.0]), TaskTiming(),
                    tilt_limit_deg=np.full((n_tilts, 3), 10.0), pass_q=pass_q, seated_q=qs)
    loc = PartLocaliser()
    for name, a, b in _seats(robot, scene)[:3]:
        loc.observe(name, a, b)
    moved = loc.corrected_task(task, robot)
    for q_old, q_new in [(qs, moved.seated_q), (q_pre, moved.q_path[-1])] + list(zip(pass_q.reshape(-1, 7),
                                                                                     moved.pass_q.reshape(-1, 7))):
        p, z = _moved_pose(robot, q_old)
        T = robot.tip_pose(q_new)
        assert np.linalg.norm(T.translation - p) < 1e-8
        assert np.linalg.norm(np.cross(T.rotation[:, 2], z)) < 1e-8 and T.rotation[:, 2] @ z > 0
        # this far hole's nearly stretched arm needs about 0.15 rad for its 6 mm and 2 deg: not another posture
        assert 0 < np.linalg.norm(q_new - q_old) < 0.3
    np.testing.assert_array_equal(moved.q_path[0], task.q_path[0])
    # the seat the moved seated posture reaches is the moved hole's (to the tip's standoff in the posture's own pose)
    np.testing.assert_allclose(moved.seat, R_TRUE @ task.seat + P_TRUE, atol=1e-12)


def test_the_controller_learns_the_part_from_a_seat_and_moves_the_next_task(robot, workpiece):
    """Seated at hole 1 with the part 2 mm off along e1 (the tip where the moved part puts the seat): the tip centre
    over the deburring steps is offered as the seat once the phase is over, and the localiser takes it; the next task's
    hole is moved by that offset from its first step on, while the task under way keeps its own."""
    from deburr.control.mpc import LOCATE_MIN_STEPS

    scene, cm = workpiece
    motions = load_motions(shipped_motions(), scene, np.array(scene.start_q))
    hole = scene.holes[0]
    qs = seated_posture(robot, hole, motions[0]["q"][-1], TaskTiming().standoff)
    task = HoleTask(hole, robot.tool.tip_radius, np.array([qs, qs]), np.array([0.0, 1.0]), TaskTiming())
    J = robot.tip_jacobian(qs)[:3]
    q1 = qs + np.linalg.pinv(J) @ (2e-3 * task.e1)
    tip = robot.tip_pose(q1).translation
    t_deb = task.t0 + task.bounds[Phase.DEBURRING]
    kw = dict(rate_hz=500.0, horizon_s=0.03, max_qp_iters=25, solve_timing="ideal", solve_budget=0.0)
    off = ForceFeedbackMPC(robot, cm, MPCSettings(**kw), qs)
    assert off.localiser is None and off.solved_task(task) is task
    mpc = ForceFeedbackMPC(robot, cm, MPCSettings(part_localisation=True, **kw), qs)
    mpc._touch_t = t_deb - 1.0
    f, v = 30.0 * task.n, np.zeros(7)
    for k in range(LOCATE_MIN_STEPS):
        mpc.compute(t_deb + 0.1 + k * mpc.settings.period, q1, v, f, task)
    assert mpc.localiser.log == []  # nothing offered while the passes go on
    mpc.compute(task.t0 + task.bounds[Phase.RETRACT] + 1.2, q1, v, np.zeros(3), task)  # the retract, force off
    assert [e["taken"] for e in mpc.localiser.log] == [True]
    np.testing.assert_allclose(mpc.localiser.p, tip - task.seat, atol=1e-12)
    assert mpc.solved_task(task) is task  # the task under way keeps the hole it started with
    nxt = HoleTask(scene.holes[3], robot.tool.tip_radius, np.array([qs, qs]), np.array([0.0, 1.0]), TaskTiming(),
                   t0=task.duration)
    moved = mpc.solved_task(nxt)
    np.testing.assert_allclose(moved.seat, nxt.seat + (tip - task.seat), atol=1e-12)
    assert mpc.solved_task(nxt) is moved  # fixed for the rest of that task
    # a deburring cut shorter than LOCATE_MIN_STEPS offers nothing
    short = ForceFeedbackMPC(robot, cm, MPCSettings(part_localisation=True, **kw), qs)
    short._touch_t = t_deb - 1.0
    for k in range(3):
        short.compute(t_deb + 0.1 + k * short.settings.period, q1, v, f, task)
    short.compute(task.t0 + task.bounds[Phase.RETRACT] + 1.2, q1, v, np.zeros(3), task)
    assert short.localiser.log == []


def test_moving_the_scene_moves_every_copy_of_the_collision_model(robot):
    """ForceFeedbackMPC.move_scene: after the move the pair ranking, the Python collision constraint and the native
    collision sets all see the solids where a collision model built from the moved scene has them (the table stays);
    the identity puts them back."""
    scene = load_scene("workpiece")
    cm = build_collision_model(robot, scene, tip_plates=True)
    motions = load_motions(shipped_motions(), scene, np.array(scene.start_q))
    q = np.asarray(motions[2]["q"][-1], dtype=float)  # hole 3's pre-contact posture, near its plates and the ribs
    hole = scene.holes[2].name
    kw = dict(rate_hz=500.0, horizon_s=0.03, n_nodes=10, max_qp_iters=25, collision="wholebody")
    mpc = ForceFeedbackMPC(robot, cm, MPCSettings(**kw), q)
    assert mpc.ocp.native_models is not None  # the native and the Python node models are both there
    # the expectation: a second model of the scene, every solid but the table moved rigidly
    ref = build_collision_model(robot, scene, tip_plates=True)
    T = pin.SE3(R_TRUE, P_TRUE)
    for go in ref.geom_model.geometryObjects:
        if go.parentJoint == 0 and go.name != "table":
            go.placement = T * go.placement
    moved = PairRanker(robot, ref, mpc.settings.collision_activation)
    before = {p.pair_index: p.distance for p in mpc.ranker.rank(q[None], hole, 8)}
    x, u = np.concatenate([q, np.zeros(7), np.zeros(3)]), np.zeros(7)

    def g(model):
        data = model.createData()
        model.calc(data, x, u)
        return np.array(data.g, dtype=float)

    mpc.move_scene(R_TRUE, P_TRUE)
    near = mpc.ranker.rank(q[None], hole, 8)
    expect = {p.pair_index: p.distance for p in moved.rank(q[None], hole, 8)}
    assert near and {p.pair_index: p.distance for p in near} == pytest.approx(expect, abs=1e-9)
    assert any(abs(before.get(k, np.inf) - d) > 1e-4 for k, d in expect.items())
    # the native collision sets: each slot's row is the pair's distance in the rigidly moved model
    mpc.select_pairs(q, hole, 0.0)
    slots = [k for k in mpc.ocp.collision_slots() if k is not None]
    data, gd = robot.model.createData(), pin.GeometryData(ref.geom_model)
    pin.updateGeometryPlacements(robot.model, data, ref.geom_model, gd, q)
    expect_g = [pin.computeDistance(ref.geom_model, gd, k).min_distance for k in slots]
    nat = g(mpc.ocp.native_models[0])
    np.testing.assert_allclose(nat[-len(slots):], expect_g, atol=1e-9)
    mpc.move_scene(np.eye(3), np.zeros(3))
    back = {p.pair_index: p.distance for p in mpc.ranker.rank(q[None], hole, 8)}
    assert back == pytest.approx(before, abs=1e-12)
    assert np.abs(g(mpc.ocp.native_models[0])[-len(slots):] - nat[-len(slots):]).max() > 1e-4
    table = [gid for gid, go in enumerate(cm.geom_model.geometryObjects) if go.name == "table"]
    assert all(gid not in mpc._scene_placements for gid in table)
