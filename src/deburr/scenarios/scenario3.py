"""Scenario 3 of the paper: a long sequence of holes guided by the diffusion prior.

For each hole of the sequence the prior is queried from the rest state the arm is in before that
hole (v0 = 0), for a batch of candidates (25 denoising steps); the first candidate that passes a
quick check (joint limits, collision with the scene at fine resolution, final tool pose near the
pre-contact pose) becomes the joint reference of the trajectory-following phase (after a local refinement that makes its ends exact:
see :func:`refine_candidate`), and the same path
reversed brings the arm back to rest after the retract. With no candidate left, or with
``--no-prior``, the reference is the baseline: straight joint interpolation to an IK solution (and
the report says so, per hole). The MPC (Scenario 2's controller, SCENARIO3_PRESET) still enforces dynamics, torque
limits, the whole-body collision constraints and the force objectives.

The simulated workpiece is placed with a pose error the controller does not know (a few mm and a
degree or two), and a push on the forearm (a person bumping it) is scheduled during deburring.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pinocchio as pin

from deburr.eval.report import report_from_runs
from deburr.models.errors import ConfigError
from deburr.models.robot import FOREARM, Q_HOME, RobotModel, build_robot
from deburr.models.scene import Scene, load_scene
from deburr.planning.collision import CollisionChecker
from deburr.planning.ik import pose_errors, precontact_pose
from deburr.planning.passes import hole_passes, task_passes
from deburr.prior.checkpoint import shipped_checkpoint
from deburr.prior.sampler import Prior, refine_candidate
from deburr.scenarios.config import RunConfig
from deburr.scenarios.runner import run_episode
from deburr.scenarios.scenario1 import plan_hole
from deburr.scenarios.scenario2 import planned_pass_margin, planned_passes
from deburr.sim.world import Disturbance
from deburr.task.timeline import DEBURRING, HoleTask, TaskTiming

SEQUENCE = [0, 3, 4, 1, 2]  # hole indices of the workpiece, in the order they are deburred
# The paper gives no MPC settings for Scenario 3; it is Scenario 2's workpiece, so Scenario 2's controller (500 Hz,
# 30 ms, 15 nodes, 3 SQP, 25 QP, latency compensation, K = 4500, B = 300, whole-body collision avoidance). Ideal timing,
# the sequence with the prior: 2/5 (0/5 without the prior), and 0/5 with Scenario 1's preset (200 Hz, 300 ms, 150 QP),
# which the sequence used before, when the 30 ms horizon did not yet follow the long approach motions (README).
SCENARIO3_PRESET = "scenario2"
POSE_ERROR_SHIFT = np.array([0.002, -0.0015, 0.001])  # [m] of the simulated workpiece
POSE_ERROR_YAW_DEG = 1.0  # [deg] about the vertical through the holes' centroid
PUSH = dict(body="panda_link5", force=np.array([0.0, 20.0, 0.0]), duration=0.3)  # [N], [s]


@dataclass
class Reference:
    q_path: np.ndarray  # (K, 7)
    t_path: np.ndarray  # (K,)
    source: str  # "prior" | "baseline"
    note: str
    query_ms: float = float("nan")
    candidate: int = -1


def check_candidate(robot: RobotModel, checker: CollisionChecker, q: np.ndarray, hole, standoff: float,
                    pos_tol: float = 0.03, axis_tol_deg: float = 8.0) -> str:
    """'' when the candidate path is usable, else the reason it is not."""
    if not np.all(np.isfinite(q)):
        return "non-finite"
    if np.any(q < robot.q_lower) or np.any(q > robot.q_upper):
        return "joint limits"
    if not checker.path_valid(q, resolution=0.01):
        return "collision"
    e_pos, e_axis, _ = pose_errors(robot, q[-1], precontact_pose(hole, standoff))
    if e_pos > pos_tol or math.degrees(e_axis) > axis_tol_deg:
        return f"final pose off by {1e3 * e_pos:.0f} mm / {math.degrees(e_axis):.1f} deg"
    return ""


def prior_reference(prior, robot, checker, scene: Scene, hole_index: int, q_rest: np.ndarray, timing: TaskTiming,
                    n_candidates: int = 8, seed: int = 0) -> Reference:
    hole = scene.holes[hole_index]
    target = precontact_pose(hole, timing.standoff)
    t0 = time.perf_counter()
    cands = prior.sample(q_rest, np.zeros(7), target.translation, target.rotation, n_samples=n_candidates,
                         seed=seed, hole_id=hole_index)  # (n, T, 7)
    query_ms = (time.perf_counter() - t0) * 1e3
    reasons = []
    for k, q in enumerate(cands):
        q = refine_candidate(robot, q, q_rest, target)
        why = check_candidate(robot, checker, q, hole, timing.standoff)
        if not why:
            t_grid = prior.t_grid if prior.t_grid is not None else np.linspace(0.0, timing.approach, len(q))
            return Reference(q, np.asarray(t_grid, float) - float(t_grid[0]), "prior",
                             f"candidate {k + 1} of {n_candidates}", query_ms, k)
        reasons.append(why)
    return Reference(np.empty((0, 7)), np.empty(0), "none", "; ".join(reasons), query_ms)


def baseline_reference(robot, scene, hole_index, q_rest, timing) -> Reference:
    task = plan_hole(robot, scene, hole_index, q_rest, timing)
    return Reference(task.q_path, task.t_path, "baseline", "straight joint interpolation to an IK solution")


def build_sequence(robot, scene: Scene, order: list[int], use_prior: bool, prior, timing: TaskTiming,
                   q_rest: np.ndarray, seed: int = 0, pass_margin: float | None = None,
                   pass_posture: bool = False) -> tuple[list[HoleTask], list[Reference]]:
    """The holes of ``order`` in turn, each approached along the prior's reference (or the baseline's) and left along
    it reversed; ``pass_margin`` [m], ``pass_posture``: each hole's passes planned as in Scenario 2
    (:func:`deburr.scenarios.scenario2.sequence_tasks`)."""
    checker = CollisionChecker(robot, scene, margin=0.005)
    pass_checker = CollisionChecker(robot, scene, margin=0.0) if pass_margin is not None else None
    tasks, refs, t0, back = [], [], 0.0, None
    for j, i in enumerate(order):
        ref = None
        if use_prior:
            ref = prior_reference(prior, robot, checker, scene, i, q_rest, timing, seed=seed + j)
            if ref.source == "none":
                print(f"deburr: prior: no usable candidate for {scene.holes[i].name} ({ref.note}); "
                      "falling back to the baseline reference")
                fallback_note = ref.note
                ref = baseline_reference(robot, scene, i, q_rest, timing)
                ref.note = f"prior fallback ({fallback_note})"
        else:
            ref = baseline_reference(robot, scene, i, q_rest, timing)
        q_path, t_path = ref.q_path, ref.t_path
        if back is not None:  # return to rest along the previous approach, reversed
            q_path = np.vstack([back[0], q_path[1:]])
            t_path = np.concatenate([back[1], back[1][-1] + t_path[1:]])
        tm = replace(timing, approach=float(t_path[-1]) + 0.5)
        tool_x = robot.tip_pose(q_path[-1]).rotation[:, 0]
        # the joint path (and its dexterity floor) only where the MPC tracks it (MPCSettings.contact_posture)
        plan = hole_passes(robot, pass_checker, scene.holes[i], q_path[-1], tm, pass_margin, tool_x, pass_posture)
        tasks.append(HoleTask(scene.holes[i], robot.tool.tip_radius, q_path, t_path, tm, t0=t0, tool_x=tool_x,
                              **task_passes(plan, pass_posture)))
        t0 += tasks[-1].duration
        back = (ref.q_path[::-1].copy(), ref.t_path[-1] - ref.t_path[::-1])
        refs.append(ref)
    return tasks, refs


def run_one(out: Path, use_prior: bool, ckpt: str | Path | None, scene: Scene, order: list[int],
            config: RunConfig, video: bool, progress: bool, duration: float | None) -> Path:
    robot = build_robot()
    timing = config.timing
    q_rest = scene.start_q if scene.start_q is not None else Q_HOME
    prior = None
    if use_prior:
        ckpt = Path(ckpt) if ckpt else shipped_checkpoint()
        if not ckpt.is_file():
            raise ConfigError(f"prior checkpoint '{ckpt}' not found (train one with `deburr train`)")
        prior = Prior.load(ckpt)
    margin = planned_pass_margin(config.mpc)
    tasks, refs = build_sequence(robot, scene, order, use_prior, prior, timing, q_rest, config.seed, margin,
                                 config.mpc.contact_posture > 0)
    centroid = np.mean([h.center for h in scene.holes], axis=0)
    world_scene = scene.transformed(pin.exp3(np.array([0.0, 0.0, math.radians(POSE_ERROR_YAW_DEG)])),
                                    POSE_ERROR_SHIFT, pivot=centroid)
    t_push = tasks[1].t0 + tasks[1].bounds[DEBURRING] + 2.0 if len(tasks) > 1 else tasks[0].bounds[DEBURRING] + 2.0
    push = Disturbance(PUSH["body"], np.concatenate([PUSH["force"], np.zeros(3)]), t_push, t_push + PUSH["duration"])
    pairs = tuple((FOREARM, o.name) for o in scene.obstacles if o.tag == "base_plane")
    config = replace(config, mpc=replace(config.mpc, collision_pairs=pairs))
    meta = {
        "scenario": 3, "condition": "prior" if use_prior else "no prior",
        "reference": [{"hole": t.hole.name, "source": r.source, "note": r.note, "query_ms": r.query_ms}
                      for t, r in zip(tasks, refs)],
        "pose_error": {"shift_m": POSE_ERROR_SHIFT.tolist(), "yaw_deg": POSE_ERROR_YAW_DEG},
        "checkpoint": str(ckpt) if use_prior else None,
        **planned_passes(tasks, margin),
    }
    run_dir = out / ("prior" if use_prior else "no_prior")
    run_episode(robot, scene, tasks, config, run_dir, meta, q_rest, disturbances=(push,),
                video=video, progress=progress, duration=duration, label="prior" if use_prior else "no prior",
                world_scene=world_scene)
    return run_dir


def run_scenario3(out: Path, use_prior: bool = True, compare: bool = False, ckpt: str | Path | None = None,
                  scene: Scene | str = "workpiece", config: RunConfig | None = None, order: list[int] | None = None,
                  video: bool = True, progress: bool = True, duration: float | None = None) -> dict:
    scene = load_scene(scene) if isinstance(scene, str) else scene
    order = order if order is not None else [i for i in SEQUENCE if i < len(scene.holes)]
    config = config or RunConfig.preset(SCENARIO3_PRESET, collision="wholebody")
    modes = [True, False] if compare else [use_prior]
    runs = {}
    for p in modes:
        d = run_one(out, p, ckpt, scene, order, config, video, progress, duration)
        runs["prior" if p else "no_prior"] = str(d)
    video_file = Path(runs[next(iter(runs))]) / "run.mp4"
    report_from_runs(out, "Scenario 3: long sequence guided by the diffusion prior (simulated)", runs,
                     video=video_file if video_file.exists() else None)
    return json.loads((out / "metrics.json").read_text())
