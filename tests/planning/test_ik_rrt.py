import numpy as np
import pinocchio as pin
import pytest

from deburr.models.robot import Q_HOME
from deburr.models.scene import load_scene, parse_scene
from deburr.planning.collision import CollisionChecker
from deburr.planning.ik import UnreachableHoleError, ik_many, pose_errors, precontact_pose, seated_authority, solve_ik
from deburr.planning.refine import ResidualCollision
from deburr.planning.rrt import plan


def test_workpiece_loads_with_five_holes_and_base_plane():
    sc = load_scene("workpiece")
    assert [h.name for h in sc.holes] == ["hole1", "hole2", "hole3", "hole4", "hole5"]
    assert any(o.type == "plane" and o.tag == "base_plane" for o in sc.obstacles)
    r = {h.name: np.linalg.norm(h.center[:2]) for h in sc.holes}
    assert abs(r["hole3"] - 0.92) < 0.005 and abs(np.linalg.norm(sc.hole("hole2").center) - 1.0) < 0.005
    assert max(r["hole1"], r["hole4"], r["hole5"]) < min(r["hole2"], r["hole3"])


def test_ik_reaches_pose_within_limits(robot):
    hole = load_scene("scenario1").holes[0]
    target = precontact_pose(hole, 0.03)
    rng = np.random.default_rng(3)
    n_ok = 0
    for _ in range(8):
        q, ok = solve_ik(robot, target, rng.uniform(robot.q_lower, robot.q_upper))
        assert np.all(q >= robot.q_lower) and np.all(q <= robot.q_upper)
        if ok:
            n_ok += 1
            e_pos, e_axis, _ = pose_errors(robot, q, target)
            assert e_pos < 1e-4 and e_axis < 1e-3
            tip = robot.tip_pose(q)
            assert np.allclose(tip.rotation[:, 2], -hole.axis, atol=1e-3)
    assert n_ok >= 2


def test_ik_many_far_hole_collision_free_and_distinct(robot):
    sc = load_scene("workpiece")
    checker = CollisionChecker(robot, sc, margin=0.01)
    sols, rep = ik_many(robot, checker, sc.hole("hole3"), n_seeds=24, rng=np.random.default_rng(0))
    assert rep.n_distinct == len(sols) >= 1
    for s in sols:
        assert checker.is_valid(s.q)
        seated = robot.tip_pose(s.q_seated).translation
        assert np.linalg.norm(seated - sc.hole("hole3").seated_tip_center(robot.tool.tip_radius)) < 1e-4
        # the force authority is that of the seated posture, the clearance that of the links along the insertion
        assert (s.mobility, s.w_f, s.sigma_min) == pytest.approx(seated_authority(robot, s.q_seated, sc.hole("hole3").axis))
        assert s.insertion_clearance >= 0.0 and s.insertion_pair[0].startswith("link")
    for a in range(len(sols)):
        for b in range(a):
            assert np.linalg.norm(sols[a].q - sols[b].q) >= 0.3


def test_unreachable_hole_names_the_hole(robot):
    sc = parse_scene({"name": "far", "holes": [{"name": "too_far", "center": [1.6, 0.0, 0.2], "axis": [-1, 0, 0]}]})
    checker = CollisionChecker(robot, sc, margin=0.01)
    with pytest.raises(UnreachableHoleError, match="too_far"):
        ik_many(robot, checker, sc.holes[0], n_seeds=8, rng=np.random.default_rng(0))


def test_rrt_path_is_collision_free_through_wall_scene(robot, wall_scene):
    checker = CollisionChecker(robot, wall_scene, margin=0.01)
    sols, _ = ik_many(robot, checker, wall_scene.holes[0], n_seeds=16, rng=np.random.default_rng(1))
    q_start = np.array([-0.6, 0.3, 0.0, -2.0, 0.0, 2.3, 0.785])
    assert checker.is_valid(q_start)
    # a goal whose straight joint-space segment from the start crosses the wall: planning is needed
    blocked = [s.q for s in sols if not checker.segment_valid(q_start, s.q, 0.01)]
    assert blocked
    goal = blocked[0]
    res = plan(checker, q_start, goal, "RRTConnect", time_limit=5.0, seed=1)
    assert np.allclose(res.path[0], q_start) and np.allclose(res.path[-1], goal)
    assert len(res.path) > 2
    exact = CollisionChecker(robot, wall_scene, margin=0.0)
    d, _, pair = exact.path_min_distance(res.path, 0.005)
    assert d > 0.0, pair


def test_collision_residual_gradient_matches_finite_differences(robot, wall_scene):
    import crocoddyl

    checker = CollisionChecker(robot, wall_scene, margin=0.0)
    state = crocoddyl.StateMultibody(robot.model)
    pairs = [checker.cm.pair_index("link5", "wall"), checker.cm.pair_index("link7", "floor"),
             checker.cm.pair_index("tool_shaft", "wall")]
    res = ResidualCollision(state, 7, checker, pairs)
    collector = crocoddyl.DataCollectorMultibody(robot.model.createData())
    data = res.createData(collector)
    rng = np.random.default_rng(5)
    for _ in range(4):
        q = np.clip(Q_HOME + rng.normal(0, 0.3, 7), robot.q_lower, robot.q_upper)
        x = np.concatenate([q, np.zeros(7)])
        res.calc(data, x)
        r0 = np.array(data.r).copy()
        assert np.allclose(r0, checker.distances(q)[pairs])
        res.calcDiff(data, x)
        jac = np.array(data.Rx)[:, :7].copy()
        fd = np.zeros_like(jac)
        h = 1e-6
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = h
            res.calc(data, np.concatenate([q + dq, np.zeros(7)]))
            rp = np.array(data.r).copy()
            res.calc(data, np.concatenate([q - dq, np.zeros(7)]))
            fd[:, j] = (rp - np.array(data.r)) / (2 * h)
        assert np.allclose(jac, fd, atol=1e-4), (jac, fd)
