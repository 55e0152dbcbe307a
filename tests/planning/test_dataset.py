import argparse
import json
import shutil

import numpy as np
import pytest

from deburr.models.errors import ConfigError
from deburr.models.robot import build_robot
from deburr.models.scene import load_scene
from deburr.planning.collision import CollisionChecker
from deburr.planning.cli import add_dataset_parser
from deburr.planning.dataset import GenConfig, generate, validate

FAST = GenConfig(n_ik_seeds=16, optimal_time=0.5, rrtconnect_time=2.0, simplify_time=0.2)


def _cli(argv):
    parser = argparse.ArgumentParser(prog="deburr")
    add_dataset_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.handler(args)


TINY = """
name: tiny
table: {height: -0.01, center: [0.55, 0.0], size: [0.8, 1.0], thickness: 0.05}
holes:
  - {name: hole1, center: [0.52, 0.0, 0.0], axis: [0.0, 0.0, 1.0]}
obstacles:
  - {type: box, name: post, center: [0.35, -0.25, 0.2], size: [0.05, 0.05, 0.4]}
"""


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("scene") / "tiny.yaml"
    p.write_text(TINY)
    return str(p)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, scene_file):
    out = tmp_path_factory.mktemp("ds")
    stats = generate(scene_file, 3, out, workers=1, seed=7, config=FAST, progress=False)
    return out, stats


def test_generate_writes_the_dataset_contract(dataset):
    out, stats = dataset
    files = sorted(out.glob("traj_*.npz"))
    assert stats["n_trajectories"] == len(files) == 3
    for f in files:
        with np.load(f) as z:
            assert z["q"].shape == (32, 7) and z["t"].shape == (32,)
            assert z["q0"].shape == (7,) and z["v0"].shape == (7,)
            assert z["target_pos"].shape == (3,) and z["target_rot"].shape == (3, 3)
            assert z["hole_id"].shape == () and int(z["hole_id"]) == 0
            assert np.allclose(z["q"][0], z["q0"])
            assert z["q_contact"].shape == (32, 7) and z["q_retract"].shape == (32, 7)
            assert str(z["planner"]) in FAST.planners
            assert "ik" in json.loads(str(z["timings"]))
    saved = json.loads((out / "stats.json").read_text())
    assert set(saved["stages"]) == {"start", "ik", "planning", "refinement", "validation"}
    assert saved["stages"]["ik"]["attempts"] >= 3
    assert not list(out.glob(".*tmp"))


def test_validate_accepts_generated_and_counts_modes(dataset):
    rep = validate(dataset[0])
    assert rep.ok, rep.summary()
    assert rep.n_valid == 3 and rep.per_hole["hole1"]["n"] == 3
    assert 1 <= rep.per_hole["hole1"]["modes"] <= 3
    assert _cli(["dataset", "validate", str(dataset[0])]) == 0


def test_resume_reruns_only_the_missing_task(dataset, scene_file, tmp_path):
    out = tmp_path / "ds"
    shutil.copytree(dataset[0], out)
    kept = {f.name: f.stat().st_mtime_ns for f in out.glob("traj_*.npz")}
    (out / "traj_000001.npz").unlink()
    stats = generate(scene_file, 3, out, workers=2, seed=7, config=FAST, progress=False)
    assert stats["this_run"]["new_ok"] == 1
    assert sorted(f.name for f in out.glob("traj_*.npz")) == sorted(kept)
    for name, mtime in kept.items():
        if name != "traj_000001.npz":
            assert (out / name).stat().st_mtime_ns == mtime
    # a different seed in the same directory is refused, not mixed in
    with pytest.raises(ConfigError, match="seed"):
        generate(scene_file, 3, out, workers=1, seed=8, config=FAST, progress=False)


def test_validate_reports_malformed_and_bad_files(dataset, tmp_path):
    out = tmp_path / "bad"
    shutil.copytree(dataset[0], out)
    f0, f1, f2 = sorted(out.glob("traj_*.npz"))
    f0.write_bytes(f0.read_bytes()[:200])  # truncated file
    with np.load(f1) as z:
        a = {k: z[k] for k in z.files}
    a["q"] = a["q"].copy()
    a["q"][10, 3] = 0.5  # beyond joint 4's upper limit (-0.07 rad)
    np.savez(f1, **a)
    with np.load(f2) as z:
        a = {k: z[k] for k in z.files if k != "target_rot"}
    np.savez(f2, **a)
    rep = validate(out)
    bad = {b["file"]: " ".join(b["problems"]) for b in rep.bad}
    assert set(bad) == {f0.name, f1.name, f2.name}
    assert "unreadable" in bad[f0.name]
    assert "joint limits" in bad[f1.name]
    assert "target_rot" in bad[f2.name]
    assert _cli(["dataset", "validate", str(out)]) == 1


def test_collision_in_stored_waypoints_is_detected(dataset, scene_file, tmp_path):
    out = tmp_path / "coll"
    shutil.copytree(dataset[0], out)
    f = sorted(out.glob("traj_*.npz"))[0]
    with np.load(f) as z:
        a = {k: z[k] for k in z.files}
    robot = build_robot()
    checker = CollisionChecker(robot, load_scene(scene_file), margin=0.0)
    q_bad = np.array([0.0, 1.7, 0.0, -0.3, 0.0, 1.0, 0.785])  # the arm down through the table
    assert checker.collides(q_bad)
    a["q"] = a["q"].copy()
    a["q"][15] = q_bad
    for k in ("t", "t_contact", "t_retract"):
        a[k] = a[k] * 50.0  # slow enough that only the collision is wrong
    np.savez(f, **a)
    rep = validate(out)
    assert [b["file"] for b in rep.bad] == [f.name]
    assert "collision" in " ".join(rep.bad[0]["problems"])


def test_bad_input_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="n must be"):
        generate("scenario1", 0, tmp_path / "x")
    with pytest.raises(ConfigError, match="no_such_scene"):
        generate("no_such_scene", 2, tmp_path / "x")
    assert _cli(["dataset", "--scene", "no_such_scene", "--n", "2", "--out", str(tmp_path / "y")]) == 2
    assert _cli(["dataset", "validate", str(tmp_path / "missing")]) == 2


def test_ray_backend_runs_the_same_tasks(scene_file, tmp_path):
    pytest.importorskip("ray", reason="ray is not installed")
    out = tmp_path / "ray"
    stats = generate(scene_file, 2, out, workers=2, seed=3, config=FAST, backend="ray", progress=False)
    assert stats["n_trajectories"] == 2 and stats["this_run"]["backend"] == "ray"
    assert validate(out).ok
