"""The robustness campaign: a 3-trial campaign end to end (campaign.json, report, the printed rerun command,
resume), its draws, the sensor dropout the trials carry, the Wilson interval."""

import json
import math
import shlex
from dataclasses import replace

import numpy as np
import pytest
import yaml

from deburr.cli import main
from deburr.control.mpc import ForceFeedbackMPC
from deburr.models.geometry import build_collision_model
from deburr.models.robot import Q_HOME
from deburr.models.scene import load_scene
from deburr.scenarios.campaign import RANGES, base_config, draw_trial, summarise, survived, trial_base, wilson
from deburr.scenarios.config import RunConfig
from deburr.scenarios.loop import ComputeStall
from deburr.scenarios.perturb import WorldPerturbation
from deburr.scenarios.runner import run_episode
from deburr.scenarios.scenario1 import plan_hole
from deburr.sim.world import SensorDropout, World

# ideal timing and no solver time budget: a trial is then a deterministic function of its files, so its rerun
# can be compared sample for sample
DETERMINISTIC = {"mpc": {"solve_timing": "ideal", "solve_budget": 0.0}}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    root = tmp_path_factory.mktemp("campaign")
    cfg = root / "base.yaml"
    cfg.write_text(yaml.safe_dump(DETERMINISTIC))
    out = root / "c"
    rc = main(["campaign", "--scenario", "1", "--n", "3", "--seed", "7", "--duration", "0.3", "--out", str(out),
               "--config", str(cfg)])
    assert rc == 0
    return out, cfg


def test_campaign_json_summarises_three_trials(campaign):
    out, _ = campaign
    doc = json.loads((out / "campaign.json").read_text())
    assert doc["n_trials"] == 3 and doc["n_errors"] == 0 and not doc["interrupted"]
    assert doc["nonfinite_torques"] == 0
    # a 0.3 s run cannot complete its passes: no success, and the interval says how little 3 trials show
    assert doc["success_rate"] == 0.0 and doc["success_rate_ci95"] == pytest.approx(wilson(0, 3))
    for key in ("normal_force_rmse_N", "slips", "collisions", "reflex_stops", "deadline_misses", "fallbacks",
                "commands_beyond_limits", "failures", "survival_rate_ci95"):
        assert key in doc
    assert [r["trial"] for r in doc["trials"]] == [0, 1, 2]
    assert len(doc["failures"]) == 3 and all(f["rerun"].startswith("deburr campaign --rerun ") for f in doc["failures"])
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "http://" not in html and "https://" not in html
    assert (out / "manifest.json").is_file()


def test_trials_are_drawn_from_their_seed_within_the_ranges(campaign):
    out, cfg = campaign
    base = base_config(1, config_file=str(cfg))
    for i in range(3):
        trial = json.loads((out / f"trial_{i:04d}" / "trial.json").read_text())
        again = draw_trial(base, 7, i)
        assert trial["params"] == again["params"] and trial["perturbation"] == again["perturbation"]
        for name, (lo, hi, _) in RANGES.items():
            assert lo <= trial["params"][name] <= hi
        pert = trial["perturbation"]
        assert np.linalg.norm(pert["shift_m"]) <= 3e-3 + 1e-12 and np.linalg.norm(pert["rotvec_deg"]) <= 2 + 1e-9
        assert 10 <= np.linalg.norm(pert["push_force_N"]) <= 40 and pert["push_duration_s"] == 0.3
        assert pert["dropout_s"] == 0.01
        # the trial's configuration is a file the CLI takes
        conf = RunConfig().with_file(out / f"trial_{i:04d}" / "config.yaml")
        assert conf.seed == trial["params"]["world_seed"]
        assert conf.world.friction == pytest.approx(trial["params"]["friction"])
    assert len({json.dumps(draw_trial(base, 7, i)["params"]) for i in range(3)}) == 3


def test_printed_rerun_command_reproduces_a_trial(campaign, capsys):
    out, _ = campaign
    doc = json.loads((out / "campaign.json").read_text())
    cmd = shlex.split(doc["failures"][0]["rerun"])
    assert cmd[:2] == ["deburr", "campaign"]
    trial = doc["failures"][0]["trial"]
    rc = main(cmd[1:] + ["--no-video"])
    assert rc == 0
    tdir = out / f"trial_{trial:04d}"
    a, b = np.load(tdir / "run" / "runlog.npz"), np.load(tdir / "rerun" / "runlog.npz")
    for key in ("q", "tau", "force_meas", "force_true"):
        np.testing.assert_array_equal(a[key], b[key])
    old = json.loads((tdir / "result.json").read_text())
    new = json.loads((tdir / "rerun" / "result.json").read_text())
    assert new["disturbances"] == old["disturbances"] and new["sensor_dropouts"] == old["sensor_dropouts"]
    # the trial's run configuration alone runs with the ordinary scenario command
    rc = main(["scenario", "1", "--config", str(tdir / "config.yaml"), "--duration", "0.02", "--no-video",
               "--out", str(out.parent / "plain")])
    assert rc == 0


def test_campaign_resumes_and_refuses_another_seed(campaign, capsys):
    out, cfg = campaign
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("trial_*/result.json")}
    rc = main(["campaign", "--scenario", "1", "--n", "4", "--seed", "7", "--duration", "0.3", "--out", str(out),
               "--config", str(cfg)])
    assert rc == 0
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # the three done trials were skipped
    assert json.loads((out / "campaign.json").read_text())["n_trials"] == 4
    capsys.readouterr()
    rc = main(["campaign", "--scenario", "1", "--n", "4", "--seed", "8", "--duration", "0.3", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and err.startswith("deburr: error:") and "seed" in err


def test_a_reflex_stop_is_counted_and_is_no_survival():
    """A trial whose arm the velocity reflex stopped counts in reflex_stops and neither survives nor succeeds."""
    base = {"status": "ok", "slip": False, "collision": False, "reflex_stop": False, "success": True,
            "normal_force_rmse_N": 1.0, "normal_force_rmse_true_N": 1.0, "params": {}, "rerun": "deburr campaign"}
    rows = [dict(base, trial=0), dict(base, trial=1, reflex_stop=True, success=False)]
    assert survived(rows[0]) and not survived(rows[1])
    doc = summarise(rows, {"n": 2})
    assert doc["reflex_stops"] == 1 and doc["survivals"] == 1 and doc["successes"] == 1
    assert [f["trial"] for f in doc["failures"]] == [1] and doc["failures"][0]["reflex_stop"]


def test_wilson_interval():
    lo, hi = wilson(0, 3)
    assert lo == 0.0 and hi == pytest.approx(0.5615, abs=1e-4)
    lo, hi = wilson(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-4) and hi == pytest.approx(0.5962, abs=1e-4)
    assert wilson(0, 0) == [None, None]


def test_sensor_dropout_reads_nan_and_the_loop_holds_safely(robot, tmp_path):
    scene = load_scene("scenario1").without_tag("wall")
    world = World(robot, scene, dropouts=(SensorDropout(0.002, 0.004),))
    world.reset(Q_HOME)
    readings = []
    for _ in range(6):
        readings.append(world.measure().lambda_raw)
        world.step(np.zeros(7))
    assert [bool(np.all(np.isnan(r))) for r in readings] == [False, False, True, True, False, False]
    assert world.dropped_readings == 2
    # the controller refuses a non-finite force outright ...
    mpc = ForceFeedbackMPC(robot, build_collision_model(robot, scene), RunConfig().mpc, Q_HOME)
    task = plan_hole(robot, scene, 0, Q_HOME, RunConfig().timing)
    out = mpc.compute(0.0, Q_HOME, np.zeros(7), np.full(3, np.nan), task)
    assert out.plan is None and "non-finite" in out.reason
    # ... and in the closed loop the filter holds its last good value through a 10 ms dropout
    cfg = RunConfig().with_overrides({"mpc": {"solve_timing": "ideal"}}, "test")
    run = run_episode(robot, scene, [task], cfg, tmp_path / "run", {}, Q_HOME, video=False, progress=False,
                      duration=0.08, dropouts=(SensorDropout(0.03, 0.04),))
    log = np.load(run / "runlog.npz")
    meta = json.loads((run / "meta.json").read_text())["meta"]
    assert meta["ft_dropped_readings"] == 10 and meta["sensor_dropouts"] == [[0.03, 0.04]]
    assert np.all(np.isfinite(log["tau"])) and np.all(np.isfinite(log["force_meas"]))
    assert not meta["interrupted"]
    assert math.isfinite(float(log["q"][-1][0]))


def test_a_perturbation_places_its_compute_stall_in_the_deburring_phase(robot):
    """stall_at (a fraction of the room left in the deburring phase of the chosen hole, < 0: none) becomes one
    ComputeStall of stall_s there; it travels through the trial's JSON and is refused out of range."""
    from deburr.task.timeline import DEBURRING

    scene = load_scene("scenario1").without_tag("wall")
    task = plan_hole(robot, scene, 0, Q_HOME, RunConfig().timing)
    assert WorldPerturbation().stalls([task]) == ()
    pert = WorldPerturbation(stall_at=0.5, stall_s=0.1)
    (stall,) = pert.stalls([task])
    start = task.t0 + float(task.bounds[DEBURRING])
    assert isinstance(stall, ComputeStall) and stall.duration == 0.1
    assert stall.t == pytest.approx(start + 0.5 * (task.timing.deburring - 0.1))
    assert WorldPerturbation.from_dict(json.loads(json.dumps(pert.to_dict()))) == pert
    for bad in ({"stall_at": 1.5}, {"stall_s": 0.0}):
        with pytest.raises(Exception, match="perturbation"):
            WorldPerturbation(**bad)
    with pytest.raises(ValueError, match="compute stall"):
        ComputeStall(1.0, float("nan"))


def test_trials_run_on_one_solver_thread_where_the_preset_says_auto():
    """Scenario 2's preset asks for "auto" threads; trials side by side on the workers get one each (and keep an
    explicit number)."""
    base = base_config(2)
    assert base.mpc.solver_threads == 0
    assert trial_base(base).mpc.solver_threads == 1
    explicit = replace(base, mpc=replace(base.mpc, solver_threads=2))
    assert trial_base(explicit).mpc.solver_threads == 2
