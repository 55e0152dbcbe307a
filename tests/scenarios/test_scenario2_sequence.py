"""Scenario 2's sequencing of the shipped planner motions: holes in turn, continuous in time and space, every
transfer between rest configurations checked."""

import numpy as np
import pytest

from deburr.models.errors import ConfigError
from deburr.models.scene import load_scene
from deburr.planning.collision import CollisionChecker
from deburr.scenarios.scenario2 import load_motions, rest_transfer, sequence_tasks, shipped_motions
from deburr.task.timeline import TaskTiming


@pytest.fixture(scope="module")
def setup(robot):
    scene = load_scene("workpiece")
    motions = load_motions(shipped_motions(), scene, scene.start_q)
    return scene, motions


def test_one_motion_per_hole(setup):
    scene, motions = setup
    assert len(motions) == len(scene.holes)
    assert [int(m["hole_id"]) for m in motions] == list(range(len(scene.holes)))


def test_sequence_is_continuous_and_chained(robot, setup):
    scene, motions = setup
    order = [0, 3, 4]
    tasks = sequence_tasks(robot, scene, motions, order, TaskTiming())
    assert [t.hole.name for t in tasks] == [scene.holes[i].name for i in order]
    # back to back in time
    for a, b in zip(tasks, tasks[1:]):
        assert b.t0 == pytest.approx(a.t0 + a.duration)
    # each approach ends at its motion's pre-contact configuration; a later one starts at the previous hole's
    # pre-contact configuration (the retract phase lifted the tip out), not at its seated one, and goes on along
    # that motion's return to rest
    for k, (task, i) in enumerate(zip(tasks, order)):
        assert np.allclose(task.q_path[-1], motions[i]["q"][-1])
        assert np.all(np.diff(task.t_path) > 0)
        assert task.timing.approach >= task.t_path[-1]
        if k:
            prev = motions[order[k - 1]]
            assert np.allclose(task.q_path[0], prev["q"][-1], atol=1e-6)
            assert not np.allclose(task.q_path[0], prev["q_retract"][0], atol=1e-3)
            assert any(np.allclose(row, prev["q_retract"][-1]) for row in task.q_path)  # through the rest pose
        speed = np.abs(np.diff(task.q_path, axis=0)) / np.diff(task.t_path)[:, None]
        assert np.all(speed < 2.175), "the joint reference asks for more than the Panda's joint speed"


def test_rest_transfer_is_checked(robot, setup):
    scene, motions = setup
    checker = CollisionChecker(robot, scene, margin=0.01)
    q, t = rest_transfer(checker, motions[0]["q_retract"][-1], motions[1]["q"][0])
    assert np.allclose(q[0], motions[0]["q_retract"][-1]) and np.allclose(q[-1], motions[1]["q"][0])
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    # through the part: refused with a message
    inside = motions[1]["q"][-1].copy()
    far = inside.copy()
    far[0] += 3.0
    with pytest.raises(ConfigError, match="collides"):
        rest_transfer(checker, inside, far)


def test_dataset_without_a_hole_is_refused(tmp_path, setup):
    scene, motions = setup
    with pytest.raises(ConfigError, match="no traj"):
        load_motions(tmp_path, scene, scene.start_q)
    m = motions[0]
    np.savez(tmp_path / "traj_000000.npz", **m)
    with pytest.raises(ConfigError, match="no motion for hole"):
        load_motions(tmp_path, scene, scene.start_q)


def test_write_library_keeps_one_motion_per_hole_nearest_the_start(tmp_path, setup):
    from deburr.scenarios.scenario2 import write_library

    scene, motions = setup
    src = tmp_path / "ds"
    src.mkdir()
    for k, m in enumerate(motions):  # each hole twice: as shipped, and with a start farther from start_q
        arrays = {key: v for key, v in m.items() if key != "source"}
        np.savez(src / f"traj_{2 * k:06d}.npz", **arrays)
        np.savez(src / f"traj_{2 * k + 1:06d}.npz", **{**arrays, "q0": arrays["q0"] + 0.5})
    (src / "meta.json").write_text('{"scene": "workpiece"}')
    out = tmp_path / "lib"
    out.mkdir()
    (out / "traj_000009.npz").write_bytes(b"stale")
    files = write_library(src, out, scene)
    assert [f.name for f in files] == [f"traj_{i:06d}.npz" for i in range(len(scene.holes))]
    assert sorted(p.name for p in out.iterdir()) == sorted([f.name for f in files] + ["meta.json"])
    for i, m in enumerate(load_motions(out, scene, scene.start_q)):
        assert int(m["hole_id"]) == i and np.allclose(m["q0"], motions[i]["q0"])


def test_whole_body_runs_truncate_the_passes(robot, setup):
    """With whole-body collision avoidance the sequence plans each hole's passes (the tilt limit the timeline takes,
    recorded in the run meta); without it the nominal circles."""
    from deburr.control.mpc import MPCSettings
    from deburr.scenarios.config import MPC_PRESETS
    from deburr.scenarios.scenario2 import planned_pass_margin, planned_passes

    scene, motions = setup
    margin = planned_pass_margin(MPC_PRESETS["scenario2"])
    assert margin == pytest.approx(MPC_PRESETS["scenario2"].collision_eps_body + 0.002)
    assert planned_pass_margin(MPCSettings(collision="paper")) is None
    tasks = sequence_tasks(robot, scene, motions, [4], TaskTiming(), margin)
    lim = tasks[0].tilt_limit_deg
    assert lim.shape == (2, 48) and np.all(lim <= np.array([[7.5], [15.0]]) + 1e-9) and lim[1].min() < 15.0
    meta = planned_passes(tasks, margin)
    assert meta["planned_tilt_deg"]["hole5"] == np.round(lim, 2).tolist() and meta["passes_not_planned"] == []
    assert sequence_tasks(robot, scene, motions, [4], TaskTiming())[0].tilt_limit_deg is None
    assert planned_passes(tasks, None) == {}
