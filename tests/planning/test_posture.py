"""Force authority of a seated posture and the choice of the IK solution by it."""

from dataclasses import asdict

import numpy as np
import pytest

from deburr.eval.metrics import axis_mobility, force_manipulability
from deburr.models.errors import ConfigError
from deburr.models.robot import Q_HOME
from deburr.planning import dataset as ds
from deburr.planning.dataset import GenConfig
from deburr.planning.ik import IKSolution, choose_solution, seated_authority
from deburr.planning.rrt import PlanningError

from .test_dataset import TINY, _cli


def test_axis_mobility_closed_form():
    s = np.array([0.8, 0.3, 0.05])
    J = np.hstack([np.diag(s), np.zeros((3, 4))])
    for i in range(3):
        assert axis_mobility(J, np.eye(3)[i]) == pytest.approx(s[i])
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    assert axis_mobility(J, 3.0 * n) == pytest.approx(1.0 / np.sqrt(np.sum(n**2 / s**2)))  # the axis is normalised
    # rotated: J = U diag(s) V^T, the mobility along U's columns is s
    rng = np.random.default_rng(0)
    u, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    v, _ = np.linalg.qr(rng.normal(size=(7, 7)))
    Jr = u @ J @ v.T
    assert axis_mobility(Jr, u[:, 2]) == pytest.approx(s[2])
    assert force_manipulability(Jr) == pytest.approx(1.0 / np.prod(s))
    # the minimum-norm joint velocity for a unit tip velocity along n has norm 1 / m_n
    m = rng.normal(size=(3, 7))
    assert axis_mobility(m, n) == pytest.approx(1.0 / np.linalg.norm(np.linalg.pinv(m) @ n))
    assert axis_mobility(np.zeros((3, 7)), n) == 0.0
    assert axis_mobility(J[:, [0, 1, 3]] @ np.diag([1.0, 1.0, 1.0]), np.eye(3)[2]) == 0.0  # singular along z
    with pytest.raises(ValueError):
        axis_mobility(J, np.ones(2))


def test_seated_authority_against_finite_differences(robot):
    q = Q_HOME + np.array([0.2, 0.3, -0.1, 0.4, 0.1, -0.2, 0.3])
    n = np.array([0.3, -0.4, 0.866])
    n /= np.linalg.norm(n)
    J = robot.tip_jacobian(q)
    h = 1e-6
    J_fd = np.column_stack([(robot.tip_pose(q + h * e).translation - robot.tip_pose(q - h * e).translation) / (2 * h)
                            for e in np.eye(7)])
    assert np.allclose(J, J_fd, atol=1e-6)
    mob, w_f, s_min = seated_authority(robot, q, n)
    # moving along the minimum-norm joint direction that carries the tip along n: tip step / joint step = m_n
    dq = np.linalg.pinv(J_fd) @ n
    eps = 1e-5
    dp = robot.tip_pose(q + eps * dq).translation - robot.tip_pose(q - eps * dq).translation
    assert np.allclose(dp / (2 * eps), n, atol=1e-5)
    assert mob == pytest.approx(1.0 / np.linalg.norm(dq), rel=1e-5)
    assert w_f == pytest.approx(1.0 / np.sqrt(np.linalg.det(J_fd @ J_fd.T)), rel=1e-5)
    assert s_min == pytest.approx(np.linalg.svd(J_fd, compute_uv=False).min(), rel=1e-5)
    assert s_min <= mob + 1e-12  # the mobility along any axis is at least the smallest singular value


def _sol(k, mobility, clearance):
    q = np.full(7, 0.1 * k)
    return IKSolution(q, q + 0.01, 0.05, 0.0, mobility=mobility, w_f=1.0, sigma_min=0.1,
                      insertion_clearance=clearance, insertion_pair=("link5", "rib_right"))


def test_choose_solution_best_admissible_and_rejects_below_clearance():
    sols = [_sol(0, 0.30, 0.010), _sol(1, 0.50, 0.001), _sol(2, 0.40, 0.004), _sol(3, 0.39, 0.020)]
    assert choose_solution(sols, min_clearance=0.003) is sols[2]  # sols[1] is better but 1 mm from a rib
    assert choose_solution(sols, min_clearance=0.0) is sols[1]
    assert choose_solution(sols, min_clearance=0.015) is sols[3]
    assert choose_solution(sols, min_clearance=0.05) is None
    assert choose_solution([], min_clearance=0.0) is None
    # with a tolerance: drawn among the admissible ones within 5 % of the best, never the others
    rng = np.random.default_rng(0)
    drawn = {id(choose_solution(sols, 0.003, tolerance=0.05, rng=rng)) for _ in range(50)}
    assert drawn == {id(sols[2]), id(sols[3])}
    assert choose_solution(sols, 0.003, tolerance=0.05) is sols[2]  # no generator: the best


def test_gen_config_refuses_an_unknown_choice(tmp_path):
    with pytest.raises(ConfigError, match="ik_choice"):
        GenConfig(ik_choice="best")
    with pytest.raises(ConfigError, match="ik_tolerance"):
        GenConfig(ik_tolerance=1.0)
    assert _cli(["dataset", "--scene", "workpiece", "--n", "1", "--out", str(tmp_path / "x"),
                 "--ik-tolerance", "1.5"]) == 2


@pytest.fixture
def tiny_scene(tmp_path):
    p = tmp_path / "tiny.yaml"
    p.write_text(TINY)
    return str(p)


def test_run_task_plans_to_the_chosen_posture(monkeypatch, tiny_scene, tmp_path):
    """run_task hands the planner the solution choose_solution picks (not a random one)."""
    sols = [_sol(0, 0.30, 0.010), _sol(1, 0.50, 0.001), _sol(2, 0.40, 0.004), _sol(3, 0.20, 0.020)]
    goals = []

    def fake_plan(checker, q0, q_goal, *args, **kwargs):
        goals.append(np.array(q_goal))
        raise PlanningError("stop after the choice")

    monkeypatch.setattr(ds, "ik_many", lambda *a, **k: (sols, None))
    monkeypatch.setattr(ds, "plan", fake_plan)

    def run(tid, **choice):
        cfg = asdict(GenConfig(**choice))
        rec = ds.run_task({"task_id": tid, "seed": 0, "scene": tiny_scene, "out": str(tmp_path), "config": cfg})
        assert rec["stage"] == "planning"
        return rec

    for tid in range(6):
        rec = run(tid, ik_tolerance=0.0)
        assert np.array_equal(goals[-1], sols[2].q)
        assert rec["ik"]["mobility"] == 0.40 and rec["ik"]["insertion_pair"] == ["link5", "rib_right"]
    picked = set()
    for tid in range(6):
        run(tid, ik_choice="random")
        picked.add(int(np.argmin([np.linalg.norm(goals[-1] - s.q) for s in sols])))
    assert len(picked) > 1  # the old behaviour: any solution
    rec = ds.run_task({"task_id": 0, "seed": 0, "scene": tiny_scene, "out": str(tmp_path),
                       "config": asdict(GenConfig(ik_min_clearance=0.05))})
    assert rec["stage"] == "ik" and "0.02" in rec["error"]


def test_choose_solution_prefers_postures_whose_passes_keep_clear():
    from dataclasses import replace

    sols = [replace(_sol(0, 0.50, 0.020), pass_clearance=-0.030), replace(_sol(1, 0.40, 0.020), pass_clearance=0.010),
            replace(_sol(2, 0.45, 0.020), pass_clearance=0.002), replace(_sol(3, 0.30, 0.020), pass_clearance=0.012)]
    # the best authority among those whose passes keep 8 mm: sols[1] (sols[0] is better, its passes collide)
    assert choose_solution(sols, 0.003, min_pass_clearance=0.008) is sols[1]
    # no posture's passes keep 20 mm: the one coming closest
    assert choose_solution(sols, 0.003, min_pass_clearance=0.020) is sols[3]
    assert choose_solution(sols, 0.003) is sols[0]  # no pass rule: authority alone


def test_pass_poses_follow_the_timeline_tilts(robot):
    from deburr.models.scene import load_scene
    from deburr.planning.ik import pass_poses
    from deburr.task.timeline import TaskTiming

    hole = load_scene("workpiece").holes[3]
    rot = np.eye(3)
    poses = pass_poses(hole, robot.tool.tip_radius, rot, TaskTiming(), n=40)
    seat = hole.seated_tip_center(robot.tool.tip_radius)
    assert len(poses) == 40 and all(np.allclose(p.translation, seat) for p in poses)
    tilt = [np.degrees(np.arccos(np.clip(-p.rotation[:, 2] @ hole.axis, -1, 1))) for p in poses]
    assert tilt[0] == pytest.approx(0.0, abs=1e-6)
    assert max(tilt[:20]) == pytest.approx(7.5, abs=0.01) and max(tilt[20:]) == pytest.approx(15.0, abs=0.01)
