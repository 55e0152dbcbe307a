"""deburr prior eval: JSON keys and value ranges on a few queries of the shipped checkpoint; bad input."""

import json
from pathlib import Path

import numpy as np
import pytest

from deburr.cli import main
from deburr.prior.checkpoint import CheckpointError
from deburr.prior.evaluate import METRIC_KEYS, SOURCE_KEYS, EvalError, evaluate, final_config_modes
from deburr.prior.checkpoint import shipped_checkpoint

TOP_KEYS = {"checkpoint", "scene", "seed", "n_samples", "steps", "guidance", "threads", "cpu_load_1min", "queries",
            "check", "baseline", "baseline_ik_converged_rate", "prior_reference", "planner", *METRIC_KEYS}
HOLES = {"hole1", "hole2", "hole3", "hole4", "hole5"}

pytestmark = pytest.mark.skipif(not shipped_checkpoint().is_file(), reason="shipped prior checkpoint not present")


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "eval.json"
    # no validation dataset: the fresh queries alone (works in a fresh clone)
    rc = main(["prior", "eval", "--n-queries", "2", "--n-val", "0", "--repeats", "3", "--seed", "1",
               "--no-progress", "--json", str(out)])
    assert rc == 0
    return json.loads(out.read_text())


def _check_metrics(m, n_paths, max_p50_m):
    assert set(m) == set(METRIC_KEYS)
    assert m["n_paths"] == n_paths
    for k in ("collision_free_rate", "within_limits_rate", "usable_rate"):
        assert 0.0 <= m[k] <= 1.0, k
    assert m["usable_rate"] <= min(m["collision_free_rate"], m["within_limits_rate"])
    e = m["final_pose_error_m"]
    assert set(e) == {"p50", "p90"} and 0.0 <= e["p50"] <= e["p90"]
    assert e["p50"] < max_p50_m, e
    assert set(m["modes_per_hole"]) == HOLES
    assert all(isinstance(v, int) and 0 <= v <= n_paths for v in m["modes_per_hole"].values())
    assert set(m["latency_ms"]) == {"batch1", "batch8"}
    assert all(set(v) == {"p50", "p99"} for v in m["latency_ms"].values())
    assert set(m["by_source"]) == {"val", "fresh"} and m["by_source"]["val"] is None
    assert set(m["by_source"]["fresh"]) == set(SOURCE_KEYS)


def test_json_keys_and_ranges(result):
    r = result
    assert set(r) == TOP_KEYS
    assert r["scene"] == "workpiece" and r["n_samples"] == 8 and r["steps"] == 25
    assert r["queries"]["val"] == 0 and r["queries"]["fresh"] == 2
    # the prior's paths end near the hole (measured p50 55 mm on these queries; an untrained model's samples end
    # anywhere in the arm's 1 m reach), the baseline's exactly at its IK solution
    _check_metrics({k: r[k] for k in METRIC_KEYS}, 2 * 8, max_p50_m=0.25)
    _check_metrics(r["baseline"], 2, max_p50_m=1e-3)
    for b in ("batch1", "batch8"):
        lat = r["latency_ms"][b]
        assert 0.0 < lat["p50"] <= lat["p99"]
    b1 = r["baseline"]["latency_ms"]["batch1"]
    assert 0.0 < b1["p50"] <= b1["p99"]
    assert r["baseline"]["latency_ms"]["batch8"] == {"p50": None, "p99": None}
    assert 0.0 <= r["baseline_ik_converged_rate"] <= 1.0


def test_time_to_reference_prior_and_planner(result):
    """Both run-time reference sources ran on every query (the default), with their success and timing."""
    pr, pl = result["prior_reference"], result["planner"]
    for m in (pr, pl):
        assert m["n_queries"] == 2 and 0.0 <= m["success_rate"] <= 1.0
        t = m["time_to_reference_s"]
        if m["success_rate"] > 0:
            assert 0.0 < t["p50"] <= t["p90"]
        else:
            assert t == {"p50": None, "p90": None}
    assert set(pl["failed_stage"]) == {"ik", "planning", "refinement", "check"}
    assert sum(pl["failed_stage"].values()) == round(2 * (1 - pl["success_rate"]))
    assert pl["config"]["n_ik_seeds"] >= 1
    # the planner (IK from many seeds, OMPL, the OCP refinement) takes seconds; sampling 8 candidates milliseconds
    if pr["success_rate"] > 0 and pl["success_rate"] > 0:
        assert pl["time_to_reference_s"]["p50"] > pr["time_to_reference_s"]["p50"]


def test_missing_checkpoint_is_a_named_error(tmp_path, capsys):
    missing = tmp_path / "nope.pt"
    with pytest.raises(EvalError, match="nope.pt"):
        evaluate(ckpt=missing, n_queries=1, progress=False)
    assert main(["prior", "eval", "--ckpt", str(missing), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope.pt" in err[0] and "not found" in err[0]


def test_bad_checkpoint_and_scene_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError):
        evaluate(ckpt=bad, n_queries=1, progress=False)
    assert main(["prior", "eval", "--scene", str(tmp_path / "none.yaml"), "--no-progress"]) == 2
    assert main(["prior", "eval", "--n-queries", "-1", "--no-progress"]) == 2
    assert main(["prior", "eval", "--data", str(tmp_path / "no_dataset"), "--n-queries", "1", "--no-progress"]) == 2


def test_final_config_modes():
    q = np.zeros((4, 7))
    q[2:, 0] = 2.0  # two groups 2 rad apart
    assert final_config_modes(q) == 2
    assert final_config_modes(q[:1]) == 1
    assert final_config_modes(np.zeros((0, 7))) == 0


def test_validation_split_queries(tmp_path):
    """Queries from a checkpoint's validation split: a tiny prior trained here on a synthetic dataset (the
    shipped checkpoint's dataset is not shipped)."""
    from deburr.prior.train import train

    from .synthetic import make_dataset

    data, _ = make_dataset(tmp_path / "data", n=24, n_wp=16)
    (data / "meta.json").write_text(json.dumps({"scene": "workpiece"}))  # as `deburr dataset` writes it
    ck = tmp_path / "tiny.pt"
    train(data, ck, {"model": dict(d_model=32, n_heads=2, n_enc_layers=1, n_dec_layers=1, waypoints_per_token=4,
                                   ff_mult=2),
                     "diffusion": dict(n_levels=50),
                     "train": dict(steps=5, batch_size=8, lr=1e-3, warmup=2, val_every=5, ckpt_every=1000)},
          seed=0, progress=False)
    r = evaluate(ckpt=ck, n_queries=0, n_val=1, latency_repeats=1, progress=False, n_planner=0)
    assert r["queries"]["val"] == 1 and r["queries"]["fresh"] == 0
    assert r["planner"] is None and r["prior_reference"] is None
    assert r["by_source"]["fresh"] is None and r["by_source"]["val"]["n_paths"] == 8
    assert r["baseline"]["by_source"]["val"]["n_paths"] == 1

def test_a_refined_candidate_ends_exact_with_its_roll_inside_the_limits():
    """refine_candidate pins the start, makes the end the exact pre-contact pose, and moves the last joint (the
    tool's free roll: the tip lies on its axis) ROLL_MARGIN inside its limits, blended along the path; the tip's
    pose at the end is the target's whatever the roll (the IK, roll-free, may move that joint anywhere: from 0.3 it
    went to -2.40 here)."""
    from deburr.models.robot import Q_HOME, build_robot
    from deburr.models.scene import load_scene
    from deburr.planning.ik import pose_errors, precontact_pose, solve_ik
    from deburr.prior.sampler import ROLL_MARGIN, refine_candidate

    robot = build_robot()
    hole = load_scene("workpiece").holes[0]
    target = precontact_pose(hole, 0.03)
    q_goal, ok = solve_ik(robot, target, np.asarray(Q_HOME, float))
    assert ok
    q_rest = np.asarray(Q_HOME, float)
    for q7 in (robot.q_upper[6] - 0.01, robot.q_lower[6] + 0.2, 0.3):
        end = q_goal.copy()
        end[6] = q7  # the same tip pose: only the roll differs
        path = np.linspace(q_rest, end, 16) + 1e-3  # a sample slightly off at both ends
        q = refine_candidate(robot, path, q_rest, target)
        np.testing.assert_allclose(q[0], q_rest, atol=1e-12)
        e_pos, e_axis, _ = pose_errors(robot, q[-1], target)
        assert e_pos < 1e-4 and e_axis < 1e-3
        margin = min(q[-1, 6] - robot.q_lower[6], robot.q_upper[6] - q[-1, 6])
        assert margin >= ROLL_MARGIN - 1e-9
        assert np.all(np.abs(np.diff(q, axis=0)) < 0.5)  # blended, no jump


def test_a_candidate_refined_to_a_given_end_posture_ends_there():
    """refine_candidate with ``q_end`` (a transition between two holes ending in the next hole's posture): both ends
    exact, the blend without a jump."""
    from deburr.models.robot import Q_HOME, build_robot
    from deburr.models.scene import load_scene
    from deburr.planning.ik import pose_errors, precontact_pose, solve_ik
    from deburr.prior.sampler import refine_candidate

    robot = build_robot()
    target = precontact_pose(load_scene("workpiece").holes[1], 0.03)
    q_goal, ok = solve_ik(robot, target, np.asarray(Q_HOME, float))
    assert ok
    q_from = np.asarray(Q_HOME, float) + 0.1
    path = np.linspace(q_from, q_goal, 16) + 0.05  # a sample off at both ends
    q = refine_candidate(robot, path, q_from, target, q_end=q_goal)
    np.testing.assert_allclose(q[0], q_from, atol=1e-12)
    np.testing.assert_allclose(q[-1], q_goal, atol=1e-12)
    e_pos, e_axis, _ = pose_errors(robot, q[-1], target)
    assert e_pos < 1e-4 and e_axis < 1e-3
    assert np.all(np.abs(np.diff(q, axis=0)) < 0.5)


def test_pinning_the_start_keeps_a_sample_within_the_joint_limits():
    """A sample that runs along a joint limit (the training data reach the limits of joints 1, 3 and 7, and the
    sampler's clip keeps a sample inside that range) stays within the limits when its start is pinned: the blended
    start offset alone pushes it past (as it did for 3 % of the shipped prior's samples, by up to 4 mrad); the start is
    still exactly q0 and the rest of the path unchanged where it was inside."""
    from deburr.models.robot import build_robot
    from deburr.prior.sampler import pin_start

    robot = build_robot()
    lo, hi = robot.q_lower, robot.q_upper
    mid = 0.5 * (lo + hi)
    path = np.tile(mid, (32, 1))
    path[20:, 6] = hi[6]  # joint 7 on its upper limit late in the path
    q0 = mid.copy()
    q0[6] += 0.05  # the sampled start 0.05 rad below the measured one: the offset pushes joint 7 up
    free = pin_start(path, q0)
    assert np.max(free[:, 6] - hi[6]) > 1e-3  # without the limits it leaves them
    q = pin_start(path, q0, lo, hi)
    np.testing.assert_allclose(q[0], q0, atol=1e-15)
    assert np.all(q >= lo) and np.all(q <= hi)
    inside = np.all((free >= lo) & (free <= hi), axis=1)
    np.testing.assert_array_equal(q[inside], free[inside])
