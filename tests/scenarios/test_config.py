"""The run configuration: presets, overrides from a scene or a run file (checked, one-line errors), and the
manifest every run writes with the resolved configuration."""

import json
from importlib import resources
from dataclasses import fields

import numpy as np
import pytest
import yaml

from deburr.cli import main
from deburr.control.mpc import MPCSettings
from deburr.models.errors import ConfigError
from deburr.models.mujoco_world import WorldParams
from deburr.models.robot import Q_HOME, build_robot
from deburr.models.scene import load_scene, parse_scene
from deburr.scenarios.config import (MPC_PRESETS, SCENARIO1_STIFFNESS, SCENARIO2_LATENCY, SCENARIO2_NODES,
                                     SCENARIO2_STIFFNESS, RunConfig)
from deburr.scenarios.manifest import MANIFEST
from deburr.scenarios.runner import run_episode
from deburr.scenarios.scenario1 import plan_hole
from deburr.sim.world import World

MANIFEST_KEYS = {"config", "package_version", "git_commit", "git_dirty", "command_line", "seed", "dependencies",
                 "machine", "started", "finished"}


def test_presets_are_the_papers_controllers():
    s1, s2 = MPC_PRESETS["scenario1"], MPC_PRESETS["scenario2"]
    assert (s1.rate_hz, s1.horizon_s, s1.n_nodes, s1.max_sqp_iters, s1.max_qp_iters) == (200.0, 0.3, 15, 3, 150)
    # the paper's Scenario 2 rate and horizon; its 30 ms over 10 nodes instead of 15 (SCENARIO2_NODES: measured, more
    # iterations fit the 2 ms period) and one SQP iteration with up to 150 QP iterations, never fewer than 25 under the
    # budget, instead of 3 x 25 (SCENARIO2_SQP_ITERS: measured, ideal and measured timing)
    assert (s2.rate_hz, s2.horizon_s, s2.n_nodes) == (500.0, 0.03, SCENARIO2_NODES) == (500.0, 0.03, 10)
    assert (s2.max_sqp_iters, s2.max_qp_iters, s2.min_qp_iters) == (1, 150, 25)
    assert s2.solver_threads == 0  # auto: two where the machine and the process allow it
    # the contact stiffnesses chosen by measurement (config.py): Scenario 1's by its campaign, Scenario 2's with the
    # latency compensation of one period
    assert s1.stiffness == SCENARIO1_STIFFNESS and s2.stiffness == SCENARIO2_STIFFNESS
    assert s2.latency_s == SCENARIO2_LATENCY == s2.period and s1.latency_s == 0.0


def test_force_rate_of_each_preset_reaches_the_contact_nodes(robot):
    """Scenario 1 keeps the published force-rate weight; Scenario 2's 2 ms nodes get a larger one (see config.py);
    the controller puts it on the contact phases' nodes only, blended like the other phase weights."""
    from dataclasses import replace

    from deburr.control.mpc import ForceFeedbackMPC
    from deburr.ocp.phases import FORCE_RATE, Phase
    from deburr.scenarios.config import SCENARIO2_FORCE_RATE
    from deburr.task.timeline import TaskRef

    assert MPC_PRESETS["scenario1"].force_rate == FORCE_RATE == pytest.approx(6e-7 / 0.02)
    assert MPC_PRESETS["scenario2"].force_rate == SCENARIO2_FORCE_RATE > FORCE_RATE
    with pytest.raises(ConfigError, match="force_rate"):
        MPCSettings(force_rate=-1.0)
    # node k: (previous phase, phase, blend)
    phases = [(Phase.TRAJECTORY, Phase.TRAJECTORY, 1.0), (Phase.PRE_CONTACT, Phase.INSERTION, 0.5),
              (Phase.INSERTION, Phase.DEBURRING, 1.0), (Phase.DEBURRING, Phase.RETRACT, 1.0)]
    tip = robot.tip_pose(Q_HOME)

    class Task:
        n = np.array([0.0, 0.0, 1.0])

        def __init__(self, dt):
            self.dt = dt

        def at(self, t):
            prev, ph, b = phases[min(int(round(t / self.dt)), 3)]
            return TaskRef(ph, prev, b, tip.translation, tip.rotation, 0.0, Q_HOME, np.zeros(7), False)

    for name in ("scenario1", "scenario2"):
        # the force-rate weights alone: no collision constraint (scenario2's preset is whole-body)
        s = replace(MPC_PRESETS[name], n_nodes=3, horizon_s=3 * MPC_PRESETS[name].dt, collision="paper")
        mpc = ForceFeedbackMPC(robot, None, s, Q_HOME)
        mpc._set_references(0.0, Q_HOME, np.zeros(7), np.zeros(3), Task(s.dt))
        got = [mpc.ocp.nodes[k].force_rate.weight[0] for k in range(3)]
        assert got == pytest.approx([0.0, 0.5 * s.force_rate, s.force_rate]), name  # smoothstep(0.5) = 0.5
        assert mpc.ocp.nodes[3].force_rate is None  # terminal node: no lambda_dot


def test_overrides_change_only_what_they_name():
    base = RunConfig.preset("scenario2")
    cfg = base.with_overrides({"world": {"contact_stiffness": 5.0e4, "joint_damping": [0.1] * 7},
                               "mpc": {"stiffness": 4000.0}, "seed": 3}, "test")
    assert cfg.world.contact_stiffness == 5.0e4 and cfg.world.joint_damping == (0.1,) * 7
    assert cfg.mpc.stiffness == 4000.0 and cfg.mpc.rate_hz == 500.0 and cfg.seed == 3
    assert cfg.world.friction == WorldParams().friction
    d = cfg.to_dict()
    assert d["world"]["contact_stiffness"] == 5.0e4 and d["mpc"]["rate_hz"] == 500.0
    json.dumps(d)  # plain data
    assert set(d) == {f.name for f in fields(RunConfig)}


@pytest.mark.parametrize("raw, words", [
    ({"wrld": {}}, ["unknown section", "wrld"]),
    ({"world": {"stiffnes": 1.0}}, ["world", "stiffnes", "allowed"]),
    ({"world": {"friction": -0.1}}, ["world", "friction"]),
    ({"world": {"friction": "high"}}, ["world.friction", "number"]),
    ({"world": {"joint_damping": [0.1, 0.2]}}, ["world.joint_damping", "7"]),
    ({"mpc": {"contact": "2d"}}, ["mpc", "contact"]),
    ({"mpc": {"n_nodes": 2.5}}, ["mpc.n_nodes", "integer"]),
    ({"seed": -1}, ["seed"]),
    ([1, 2], ["mapping"]),
])
def test_bad_overrides_name_the_field(raw, words):
    with pytest.raises(ConfigError) as exc:
        RunConfig().with_overrides(raw, "run configuration 'x.yaml'")
    msg = str(exc.value)
    assert "\n" not in msg and "x.yaml" in msg
    for w in words:
        assert w in msg


def test_bad_run_file_is_one_line(tmp_path):
    f = tmp_path / "run.yaml"
    f.write_text("world: {friction: [\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        RunConfig().with_file(f)
    with pytest.raises(ConfigError, match="cannot be read"):
        RunConfig().with_file(tmp_path / "missing.yaml")


def _shipped_raw(name: str) -> dict:
    return yaml.safe_load(resources.files("deburr.data").joinpath("scenes", f"{name}.yaml").read_text())


def _scene_with_world(tmp_path, world: dict):
    raw = _shipped_raw("scenario1")
    raw["world"] = world
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_scene_world_section_changes_the_simulated_contact(tmp_path):
    scene = load_scene(str(_scene_with_world(tmp_path, {"contact_stiffness": 7.5e4})))
    assert scene.run_config == {"world": {"contact_stiffness": 7.5e4}}
    cfg = RunConfig.preset("scenario1").with_overrides(scene.run_config, scene.source)
    world = World(build_robot(), scene, cfg.world)
    solrefs = {float(world.model.geom_solref[g][0]) for g in range(world.model.ngeom)}
    assert -7.5e4 in solrefs and -WorldParams().contact_stiffness not in solrefs


def test_scene_section_must_be_a_mapping(tmp_path):
    raw = _shipped_raw("scenario1")
    raw["world"] = [1, 2]
    with pytest.raises(ConfigError, match="world"):
        parse_scene(raw, "bad.yaml")


def test_episode_writes_manifest_with_the_resolved_config(tmp_path):
    robot = build_robot()
    scene = load_scene(str(_scene_with_world(tmp_path, {"contact_stiffness": 3.0e4}))).without_tag("wall")
    cfg = RunConfig.preset("scenario1").with_overrides(scene.run_config, scene.source)
    cfg = cfg.with_overrides({"mpc": {"solve_timing": "ideal"}, "seed": 5}, "test")
    task = plan_hole(robot, scene, 0, Q_HOME, cfg.timing)
    out = run_episode(robot, scene, [task], cfg, tmp_path / "run", {"scenario": 1}, Q_HOME, video=False,
                      progress=False, duration=0.02)
    man = json.loads((out / MANIFEST).read_text())
    assert MANIFEST_KEYS <= set(man)
    assert man["config"]["world"]["contact_stiffness"] == 3.0e4 and man["seed"] == 5
    assert man["dependencies"]["pin"] == "4.0.0" and man["dependencies"]["crocoddyl"] == "3.2.1"
    assert man["started"] <= man["finished"]
    meta = json.loads((out / "meta.json").read_text())["meta"]
    assert meta["mu"] == cfg.world.friction and meta["seed"] == 5


def test_cli_config_file_and_scene_section_reach_the_manifest(tmp_path):
    scene = _scene_with_world(tmp_path, {"contact_stiffness": 3.0e4, "friction": 0.5})
    run = tmp_path / "run.yaml"
    run.write_text(yaml.safe_dump({"world": {"friction": 0.55}, "mpc": {"solve_timing": "ideal"}}))
    out = tmp_path / "out"
    rc = main(["scenario", "1", "--no-obstacle", "--scene", str(scene), "--config", str(run), "--seed", "2",
               "--duration", "0.02", "--no-video", "--out", str(out)])
    assert rc == 0
    man = json.loads((out / MANIFEST).read_text())
    assert man["config"]["world"]["contact_stiffness"] == 3.0e4  # from the scene
    assert np.isclose(man["config"]["world"]["friction"], 0.55)  # the run file wins over the scene
    assert man["config"]["mpc"]["solve_timing"] == "ideal" and man["seed"] == 2
    assert json.loads((out / "metrics.json").read_text())["schema_version"] >= 1
    assert (out / "3d_nowall" / "rep1" / MANIFEST).is_file()


def test_cli_bad_config_file_exits_2(tmp_path, capsys):
    run = tmp_path / "run.yaml"
    run.write_text("world: {frction: 0.5}\n")
    rc = main(["scenario", "1", "--config", str(run), "--duration", "0.02", "--no-video",
               "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "frction" in err
