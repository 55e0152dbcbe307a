"""Scenario 1 of the paper: one accessible hole, 1D vs 3D contact, without and with a wall.

One condition = one closed-loop run in the simulated world: approach (joint-space reference from
the start configuration to an IK solution of the pre-contact pose), pre-contact, insertion to
30 N, two circular passes (7.5 deg and 15 deg, 5 s each), retract. With the wall, the MPC carries
the paper's collision constraint between the forearm capsule and the wall plane.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from deburr.eval.report import report_from_runs
from deburr.models.errors import ConfigError
from deburr.models.robot import FOREARM, Q_HOME, RobotModel, build_robot
from deburr.models.scene import Scene, load_scene
from deburr.planning.ik import UnreachableHoleError, precontact_pose, solve_ik
from deburr.scenarios.config import RunConfig
from deburr.scenarios.perturb import WorldPerturbation
from deburr.scenarios.runner import run_episode
from deburr.task.timeline import HoleTask, TaskTiming, smoothstep

WALL_TAG = "wall"


@dataclass(frozen=True)
class Condition:
    contact: str  # "1d" | "3d"
    obstacle: bool
    controller: str = "ffmpc"  # "ffmpc" | "classical" (deburr.control.classical)
    friction_cone: bool = False  # ffmpc, 3D: the friction pyramid on the predicted force

    @property
    def name(self) -> str:
        wall = "with wall" if self.obstacle else "no wall"
        if self.controller == "classical":
            return f"classical {wall}"
        return f"{self.contact.upper()} {wall}{' + cone' if self.friction_cone else ''}"

    @property
    def slug(self) -> str:
        wall = "wall" if self.obstacle else "nowall"
        if self.controller == "classical":
            return f"classical_{wall}"
        return f"{self.contact}_{wall}{'_cone' if self.friction_cone else ''}"


ALL_CONDITIONS = [Condition("1d", False), Condition("1d", True), Condition("3d", False), Condition("3d", True)]


def comparison_conditions(controllers=("ffmpc", "classical"), walls=(False, True)) -> list[Condition]:
    """Per wall setting: the force-feedback MPC with the 1D model, the 3D model, the 3D model with the friction cone
    (when "ffmpc" is listed), and the classical rigid MPC (when "classical" is)."""
    out = []
    for wall in walls:
        if "ffmpc" in controllers:
            out += [Condition("1d", wall), Condition("3d", wall), Condition("3d", wall, friction_cone=True)]
        if "classical" in controllers:
            out.append(Condition("3d", wall, controller="classical"))
    return out


def approach_path(q_start: np.ndarray, q_goal: np.ndarray, duration: float, n: int = 32):
    """Baseline joint reference: straight joint-space interpolation with a smooth time law."""
    t = np.linspace(0.0, duration, n)
    s = np.array([smoothstep(ti / duration) for ti in t])
    return q_start + s[:, None] * (q_goal - q_start), t


def plan_hole(robot: RobotModel, scene: Scene, hole_index: int, q_start: np.ndarray, timing: TaskTiming,
              q_path: np.ndarray | None = None, t_path: np.ndarray | None = None, t0: float = 0.0) -> HoleTask:
    """The task of one hole; without a given joint path, the baseline interpolation to an IK solution."""
    hole = scene.holes[hole_index]
    hole.check_tip(robot.tool.tip_radius)
    if q_path is None:
        target = precontact_pose(hole, standoff=timing.standoff)
        best = None
        for seed in (q_start, Q_HOME):
            q_pre, ok = solve_ik(robot, target, seed)
            if ok and (best is None or np.linalg.norm(q_pre - q_start) < np.linalg.norm(best - q_start)):
                best = q_pre
        if best is None:
            raise UnreachableHoleError(hole.name, "no IK solution for the pre-contact pose from the start configuration")
        q_path, t_path = approach_path(q_start, best, timing.approach)
    tool_x = robot.tip_pose(q_path[-1]).rotation[:, 0]
    return HoleTask(hole, robot.tool.tip_radius, q_path, t_path, timing, t0=t0, tool_x=tool_x)


def run_condition(cond: Condition, out: Path, config: RunConfig | None = None, scene: Scene | str = "scenario1",
                  repetition: int = 0, video: bool = True, progress: bool = True,
                  duration: float | None = None, controller_options: dict | None = None,
                  perturbation: WorldPerturbation | None = None) -> Path:
    """Run one condition into ``out`` (run log, manifest, video); returns the run directory.

    ``config`` defaults to the Scenario 1 preset; the condition sets its contact model, controller, friction cone
    and collision pair, and repetition r runs with seed ``config.seed + r``. ``perturbation``: the world's workpiece
    pose error (about the hole centre; the controller keeps the nominal scene), a push and an F/T dropout in the
    deburring phase."""
    robot = build_robot()
    scene = load_scene(scene) if isinstance(scene, str) else scene
    has_wall = any(o.tag == WALL_TAG for o in scene.obstacles)
    if cond.obstacle and not has_wall:
        raise ConfigError(f"scene '{scene.name}' has no obstacle tagged '{WALL_TAG}' for --obstacle")
    full_scene = scene
    if not cond.obstacle:
        scene = scene.without_tag(WALL_TAG)
    config = config or RunConfig.preset("scenario1")
    q_start = scene.start_q if scene.start_q is not None else Q_HOME
    task = plan_hole(robot, scene, 0, q_start, config.timing)
    pairs = tuple((FOREARM, o.name) for o in scene.obstacles if o.tag == WALL_TAG) if cond.obstacle else ()
    cone = cond.friction_cone and cond.controller == "ffmpc"
    if cone and cond.contact != "3d":
        raise ConfigError("the friction cone needs the 3D contact model")
    config = replace(config, mpc=replace(config.mpc, contact=cond.contact, collision_pairs=pairs, friction_cone=cone),
                     seed=config.seed + repetition)
    meta = {"scenario": 1, "condition": cond.name, "obstacle": cond.obstacle, "repetition": repetition,
            "reference": "baseline joint interpolation to an IK solution"}
    # without the wall, its distance to the forearm is still logged (where the wall would stand)
    watch = tuple((FOREARM, o.name) for o in full_scene.obstacles if o.tag == WALL_TAG) if not cond.obstacle else ()
    world_scene, dist, drop, stalls = scene, (), (), ()
    if perturbation is not None:
        world_scene = perturbation.world_scene(scene, scene.holes[0].center)
        dist, drop = perturbation.events([task], duration)
        stalls = perturbation.stalls([task], duration)
        meta["perturbation"] = perturbation.to_dict()
    return run_episode(robot, scene, [task], config, out, meta, q_start, video=video, progress=progress,
                       duration=duration, label=cond.name, watch_pairs=watch,
                       watch_scene=full_scene if watch else None, controller=cond.controller,
                       controller_options=controller_options, world_scene=world_scene, disturbances=dist,
                       dropouts=drop, stalls=stalls)


def write_scenario1_report(out: Path, runs: dict[str, Path], video: Path | None = None) -> dict:
    report_from_runs(out, "Scenario 1: accessible single hole (simulated)", {k: str(v) for k, v in runs.items()},
                     video=video)
    return json.loads((out / "metrics.json").read_text())
