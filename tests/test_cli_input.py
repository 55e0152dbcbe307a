"""Bad input on every command ends with one line ``deburr: error: ...`` naming the cause and exit status 2,
before any work and without a traceback; an interrupted run keeps what it recorded."""

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from deburr.cli import main
from deburr.sim.world import World


def _one_line_error(capsys, *words):
    cap = capsys.readouterr()
    err = cap.err
    assert err.count("\n") == 1 and err.startswith("deburr: error: "), err
    assert "Traceback" not in err + cap.out
    for w in words:
        assert w in err, (w, err)
    return err


NUMBERS = [
    (["scenario", "1", "--duration", "nan"], "--duration"),
    (["scenario", "1", "--duration", "inf"], "--duration"),
    (["scenario", "1", "--duration", "-5"], "--duration"),
    (["scenario", "1", "--duration", "0"], "--duration"),
    (["run", "--duration", "nan"], "--duration"),
    (["scenario", "1", "--repetitions", "0"], "--repetitions"),
    (["scenario", "1", "--seed", "-1"], "--seed"),
    (["campaign", "--scenario", "1", "--n", "0", "--out", "x"], "--n"),
    (["campaign", "--scenario", "1", "--n", "2", "--workers", "0", "--out", "x"], "--workers"),
    (["campaign", "--scenario", "1", "--n", "2", "--duration", "inf", "--out", "x"], "--duration"),
    (["campaign", "--scenario", "3", "--n", "2", "--out", "x"], "--scenario"),
    (["dataset", "--scene", "workpiece", "--n", "0", "--out", "x"], "--n"),
    (["dataset", "--scene", "workpiece", "--n", "2", "--workers", "0", "--out", "x"], "--workers"),
    (["train", "--data", "x", "--out", "y.pt", "--steps", "0"], "--steps"),
    (["prior", "sample", "--ckpt", "c", "--q0", *["0"] * 6, "nan", "--pos", "0", "0", "0", "--out", "o.npz"], "--q0"),
    (["prior", "eval", "--n-queries", "-1"], "--n-queries"),
    (["prior", "bench", "--repeats", "0"], "--repeats"),
    (["bench", "mpc", "--steps", "0"], "--steps"),
    (["bench", "mpc", "--loop-duration", "nan"], "--loop-duration"),
    (["verify", "--seed", "x"], "--seed"),
]


@pytest.mark.parametrize("argv,flag", NUMBERS, ids=[" ".join(a) for a, _ in NUMBERS])
def test_numbers_out_of_range_exit_2(argv, flag, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    _one_line_error(capsys, flag)
    assert list(tmp_path.iterdir()) == []  # nothing written


FLAGS = [
    (["scenario", "1", "--dataset", "d"], "--dataset"),
    (["scenario", "1", "--holes", "1"], "--holes"),
    (["scenario", "2", "--ckpt", "c"], "--ckpt"),
    (["scenario", "2", "--all"], "--all"),
    (["scenario", "2", "--contact", "1d"], "--contact"),
    (["scenario", "3", "--repetitions", "2"], "--repetitions"),
    (["scenario", "3", "--mpc", "paper"], "--mpc"),
    (["scenario", "1", "--compare"], "--compare"),
    (["scenario", "2", "--order", "auto"], "--order"),
    (["campaign", "--scenario", "1", "--n", "2", "--mpc", "paper", "--out", "x"], "--mpc"),
    (["campaign", "--rerun", "somewhere", "--n", "3"], "--n"),
]


@pytest.mark.parametrize("argv,flag", FLAGS, ids=[" ".join(a) for a, _ in FLAGS])
def test_flags_of_another_scenario_are_refused(argv, flag, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    _one_line_error(capsys, flag)


def test_unknown_flag_is_one_line(capsys):
    assert main(["scenario", "1", "--frobnicate"]) == 2
    _one_line_error(capsys, "--frobnicate")


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("deburr ")


def test_unwritable_outputs_are_refused_before_work(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for argv in (["scenario", "1", "--out", str(blocker / "sub")],
                 ["campaign", "--scenario", "1", "--n", "1", "--out", str(blocker)],
                 ["verify", "--json", str(blocker / "v.json")],
                 ["bench", "mpc", "--json", str(blocker / "b.json")],
                 ["dataset", "--scene", "workpiece", "--n", "1", "--out", str(blocker)],
                 ["train", "--data", str(tmp_path), "--out", str(blocker / "c.pt")],
                 ["prior", "eval", "--json", str(blocker / "e.json")]):
        assert main(argv) == 2, argv
        _one_line_error(capsys, str(blocker))


def test_non_empty_out_is_refused_unless_overwrite(capsys, tmp_path):
    out = tmp_path / "old"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["scenario", "1", "--duration", "0.02", "--no-video", "--out", str(out)]) == 2
    _one_line_error(capsys, "not empty", "--overwrite")
    # a folder that is not a deburr run is never emptied, even with --overwrite
    assert main(["scenario", "1", "--duration", "0.02", "--no-video", "--out", str(out), "--overwrite"]) == 2
    _one_line_error(capsys, "manifest.json")
    assert (out / "notes.txt").read_text() == "mine"
    assert main(["campaign", "--scenario", "1", "--n", "1", "--out", str(out)]) == 2
    _one_line_error(capsys, "not empty")


def test_overwrite_replaces_an_old_run_and_its_video(capsys, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "manifest.json").write_text("{}")
    (out / "run.mp4").write_bytes(b"old video")
    (out / "3d_wall").mkdir()
    (out / "3d_wall" / "run.mp4").write_bytes(b"old video")
    rc = main(["scenario", "1", "--duration", "0.02", "--no-video", "--solve-timing", "ideal", "--out", str(out),
               "--overwrite"])
    assert rc == 0
    assert not list(out.rglob("*.mp4"))
    assert ".mp4" not in (out / "report.html").read_text()


def _scene(tmp_path, center):
    raw = yaml.safe_load(open(__import__("deburr.models.scene", fromlist=["x"]).__file__.replace(
        "models/scene.py", "data/scenes/scenario1.yaml")))
    raw["holes"][0]["center"] = center
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(raw))
    return str(p)


def test_scene_out_of_reach_and_inside_the_base(capsys, tmp_path):
    assert main(["scene", _scene(tmp_path, [1.3, 0.0, 0.2])]) == 2
    _one_line_error(capsys, "hole1", "reach")
    assert main(["scene", _scene(tmp_path, [0.05, 0.05, 0.0])]) == 2
    _one_line_error(capsys, "hole1", "base")
    assert main(["scenario", "1", "--scene", _scene(tmp_path, [1.3, 0.0, 0.2]), "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "reach")
    assert main(["scene", "scenario1"]) == 0 and main(["scene", "workpiece"]) == 0


def test_corrupt_checkpoint_is_named_corrupt(capsys, tmp_path):
    ck = tmp_path / "broken.pt"
    ck.write_bytes(b"\x80\x04not a checkpoint at all")
    assert main(["prior", "sample", "--ckpt", str(ck), "--q0", *["0"] * 7, "--pos", "0.5", "0", "0.3",
                 "--out", str(tmp_path / "o.npz")]) == 2
    err = _one_line_error(capsys, "corrupt", str(ck))
    assert "weights_only" not in err


def test_ray_backend_without_ray_is_one_line(capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    assert main(["campaign", "--scenario", "1", "--n", "1", "--backend", "ray", "--out", str(tmp_path / "c")]) == 2
    _one_line_error(capsys, "ray")


def test_rerun_of_a_folder_that_is_no_trial(capsys, tmp_path):
    assert main(["campaign", "--rerun", str(tmp_path)]) == 2
    _one_line_error(capsys, "trial.json")


def test_interrupted_run_keeps_its_partial_log_and_metrics(capsys, tmp_path, monkeypatch):
    real_step = World.step

    def step(self, tau):
        if self.t >= 0.05:
            raise KeyboardInterrupt
        real_step(self, tau)

    monkeypatch.setattr(World, "step", step)
    out = tmp_path / "o"
    rc = main(["scenario", "1", "--duration", "0.5", "--no-video", "--solve-timing", "ideal", "--out", str(out)])
    assert rc == 130
    run = out / "3d_wall" / "rep1"
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["interrupted"] is True and 0.04 <= metrics["simulated_s"] < 0.06
    meta = json.loads((run / "meta.json").read_text())["meta"]
    assert meta["interrupted"] is True
    assert json.loads((run / "manifest.json").read_text())["interrupted"] is True
    log = np.load(run / "runlog.npz")
    assert 40 <= len(log["t"]) <= 60


@pytest.mark.parametrize("argv", [["scenario", "1", "--duration", "nan"], ["prior", "sample", "--ckpt", "BROKEN", "--q0",
                                   *["0"] * 7, "--pos", "0.5", "0", "0.3", "--out", "o.npz"]])
def test_a_real_process_prints_one_line(argv, tmp_path):
    (tmp_path / "BROKEN").write_bytes(b"\x80\x04garbage")
    res = subprocess.run([sys.executable, "-m", "deburr.cli", *argv], cwd=tmp_path, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and res.stderr.startswith("deburr: error: "), res.stderr


def test_run_replaces_its_default_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for _ in range(2):
        assert main(["run", "--duration", "0.02", "--no-video", "--solve-timing", "ideal"]) == 0
    assert (tmp_path / "runs" / "latest" / "manifest.json").is_file()


def test_scenario3_runs_its_own_controller_changes_which_a_run_file_overrides(tmp_path):
    """Scenario 3 is Scenario 2's preset with SCENARIO3_MPC_CHANGES (the passes' posture, part localisation), applied
    before the scene's and the run file's sections, so a --config file still sets them."""
    from deburr.scenarios.scenario3 import SCENARIO3_MPC_CHANGES

    assert SCENARIO3_MPC_CHANGES == {"contact_posture": 50.0, "part_localisation": True}
    cfg = tmp_path / "run.yaml"
    cfg.write_text("mpc: {contact_posture: 0.0, solve_timing: ideal, solve_budget: 0.0}\n")
    out = tmp_path / "s3"
    assert main(["scenario", "3", "--no-video", "--no-prior", "--duration", "0.01", "--config", str(cfg),
                 "--out", str(out)]) == 0
    mpc = json.loads((out / "manifest.json").read_text())["config"]["mpc"]
    assert mpc["part_localisation"] is True and mpc["contact_posture"] == 0.0 and mpc["rate_hz"] == 500.0
