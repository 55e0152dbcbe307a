"""Scenario 2 of the paper: the five holes of the workpiece in turn, from the planner's motions.

The MPC runs at 500 Hz with a 30 ms horizon of 15 nodes, 3 SQP and 25 QP iterations, with the whole-body
collision constraint (every robot capsule against every scene solid, the nearest pairs in 8 slots chosen
each step; ``collision="paper"``: the paper's single pair, the forearm capsule against the plane at the
base of the part). For each
hole, the joint reference of the approach is a motion of the planner's dataset (IK from many seeds,
OMPL, OCP refinement): the return of the previous hole's motion to the rest configuration, then the
approach of this hole's motion; then pre-contact, insertion, the two passes and the retract.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from importlib import resources
from pathlib import Path

import numpy as np

from deburr.eval.metrics import run_metrics
from deburr.eval.report import report_from_runs
from deburr.eval.runlog import RunLog
from deburr.models.errors import ConfigError
from deburr.models.robot import FOREARM, Q_HOME, build_robot
from deburr.models.scene import Scene, load_scene
from deburr.planning.collision import CollisionChecker
from deburr.planning.passes import hole_passes, task_passes
from deburr.scenarios.config import RunConfig
from deburr.scenarios.perturb import WorldPerturbation
from deburr.scenarios.runner import run_episode
from deburr.task.timeline import HoleTask, TaskTiming, smoothstep

BASE_PLANE_TAG = "base_plane"


# [m] the passes are planned this much beyond the MPC's whole-body margin of the links, so that the reference does not
# lead the arm to the constraint's edge
PASS_BUFFER = 0.002


def planned_pass_margin(settings) -> float | None:
    """[m] The clearance the passes are planned with under the MPC settings ``settings``: the whole-body margin of the
    links + PASS_BUFFER; None (the nominal circles) without whole-body collision avoidance."""
    return settings.collision_eps_body + PASS_BUFFER if settings.collision == "wholebody" else None


def planned_passes(tasks: list[HoleTask], margin: float | None) -> dict:
    """The run meta's record of the truncated passes: per hole, the planned tilt of each pass at its evenly spaced
    azimuths (``planned_tilt_deg``), the holes left with the nominal circles because no seated posture was reached
    from their approach's end (``passes_not_planned``), and the margin (``pass_margin_m``); empty without a margin."""
    if margin is None:
        return {}
    return {"planned_tilt_deg": {t.hole.name: np.round(t.tilt_limit_deg, 2).tolist() for t in tasks
                                 if t.tilt_limit_deg is not None},
            "passes_not_planned": [t.hole.name for t in tasks if t.tilt_limit_deg is None], "pass_margin_m": margin}


def shipped_motions() -> Path:
    """The motion library shipped with the package: one planned motion per workpiece hole."""
    return Path(str(resources.files("deburr.data").joinpath("motions", "workpiece")))


def load_motions(path: str | Path, scene: Scene, q_start: np.ndarray) -> list[dict]:
    """For every hole of ``scene``, the dataset motion whose start is nearest to ``q_start`` (its arrays,
    and ``source``: the file it was read from)."""
    path = Path(path)
    files = sorted(path.glob("traj_*.npz")) if path.is_dir() else []
    if not files:
        raise ConfigError(f"motion dataset '{path}': no traj_*.npz files (make one with `deburr dataset`)")
    best: dict[int, tuple[float, dict]] = {}
    for f in files:
        try:
            with np.load(f) as d:
                rec = {k: d[k] for k in ("q", "t", "q0", "hole_id", "q_retract", "t_retract")}
            rec["source"] = str(f)
        except (OSError, KeyError, ValueError) as exc:
            raise ConfigError(f"motion file '{f}' is unreadable or lacks a key ({exc})") from None
        h = int(rec["hole_id"])
        dist = float(np.linalg.norm(rec["q0"] - q_start))
        if h not in best or dist < best[h][0]:
            best[h] = (dist, rec)
    missing = [scene.holes[i].name for i in range(len(scene.holes)) if i not in best]
    if missing:
        raise ConfigError(f"motion dataset '{path}' has no motion for hole(s) {missing}")
    return [best[i][1] for i in range(len(scene.holes))]


def write_library(dataset: str | Path, out: str | Path, scene: Scene | str = "workpiece") -> list[Path]:
    """The shipped library from a dataset: for every hole, the motion :func:`load_motions` picks (start
    nearest the scene's start configuration) copied to ``out/traj_<hole index>.npz``, with the dataset's
    ``meta.json`` (scene, seed, settings; ``deburr dataset validate`` reads it); returns the files."""
    scene = load_scene(scene) if isinstance(scene, str) else scene
    q_start = scene.start_q if scene.start_q is not None else Q_HOME
    dataset, out = Path(dataset), Path(out)
    motions = load_motions(dataset, scene, q_start)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("traj_*.npz"):
        old.unlink()
    files = []
    for i, m in enumerate(motions):
        files.append(out / f"traj_{i:06d}.npz")
        shutil.copyfile(m["source"], files[-1])
    if (dataset / "meta.json").is_file():
        shutil.copyfile(dataset / "meta.json", out / "meta.json")
    return files


def rest_transfer(checker, qa: np.ndarray, qb: np.ndarray, duration: float = 1.0, n: int = 8):
    """Joint-space segment between two rest configurations (both away from the part), checked
    for collisions; raises ConfigError when it is not free."""
    if not checker.segment_valid(qa, qb, resolution=0.01):
        raise ConfigError("the straight transfer between two rest configurations collides; "
                          "give motions that start closer to each other")
    s = np.array([smoothstep(x) for x in np.linspace(0.0, 1.0, n)])
    return qa + s[:, None] * (qb - qa), np.linspace(0.0, duration, n)


def sequence_tasks(robot, scene: Scene, motions: list[dict], order: list[int], timing: TaskTiming,
                   pass_margin: float | None = None, pass_posture: bool = False) -> list[HoleTask]:
    """Chain the holes. The first approach is the first motion; each later approach is the previous
    motion's return (from its pre-contact configuration) to its rest configuration, a checked transfer to the next motion's rest
    configuration, and the next motion's approach. ``pass_margin`` [m]: each hole's passes are truncated to the tilt
    its seated posture reaches with the arm's links that far from the scene (:func:`deburr.planning.passes.plan_passes`;
    the task's ``tilt_limit_deg``); None: the nominal circles. ``pass_posture``: the tasks also carry the passes' joint
    path (``pass_q``, the joint reference of the contact phases; MPCSettings.contact_posture)."""
    checker = CollisionChecker(robot, scene, margin=0.01)
    pass_checker = CollisionChecker(robot, scene, margin=0.0) if pass_margin is not None else None
    tasks, t0, prev = [], 0.0, None
    for i in order:
        m = motions[i]
        pieces = [(m["q"], m["t"] - m["t"][0])]
        if prev is not None:
            # the retract phase already lifted the tip out along the axis (in Cartesian space): the joint path back
            # starts where the motion's pull-out ends, at its pre-contact configuration (from the seated one, the
            # joint reference would push the tip back into the hole it just left)
            k = int(np.argmin(np.linalg.norm(prev["q_retract"] - prev["q"][-1], axis=1)))
            back = (prev["q_retract"][k:], prev["t_retract"][k:] - prev["t_retract"][k])
            pieces = [back, rest_transfer(checker, prev["q_retract"][-1], m["q"][0])] + pieces
        q_path, t_path = pieces[0]
        for q_p, t_p in pieces[1:]:
            q_path = np.vstack([q_path, q_p[1:]])
            t_path = np.concatenate([t_path, t_path[-1] + t_p[1:]])
        tm = replace(timing, approach=float(t_path[-1]) + 0.5)
        tool_x = robot.tip_pose(q_path[-1]).rotation[:, 0]
        # the joint path (and its dexterity floor) only where the MPC tracks it (MPCSettings.contact_posture)
        plan = hole_passes(robot, pass_checker, scene.holes[i], q_path[-1], tm, pass_margin, tool_x, pass_posture)
        task = HoleTask(scene.holes[i], robot.tool.tip_radius, q_path, t_path, tm, t0=t0, tool_x=tool_x,
                        **task_passes(plan, pass_posture))
        tasks.append(task)
        t0 += task.duration
        prev = m
    return tasks


def run_scenario2(out: Path, dataset: str | Path | None = None, scene: Scene | str = "workpiece",
                  config: RunConfig | None = None, holes: list[int] | None = None, video: bool = True,
                  progress: bool = True, duration: float | None = None,
                  perturbation: WorldPerturbation | None = None, report: bool = True) -> dict:
    """The holes of ``scene`` in turn (all, or the indices ``holes``), under ``config`` (default: the paper's
    Scenario 2 preset). ``perturbation``: the world's workpiece pose error (about the centroid of the holes;
    the controller keeps the nominal scene), a push and an F/T dropout in the deburring phase of the
    ``perturbation.hole``-th hole of the sequence. ``report=False``: the run directory only (``out/run``),
    its metrics returned without a report."""
    robot = build_robot()
    scene = load_scene(scene) if isinstance(scene, str) else scene
    q_start = scene.start_q if scene.start_q is not None else Q_HOME
    motions = load_motions(dataset or shipped_motions(), scene, q_start)
    order = list(holes) if holes is not None else list(range(len(scene.holes)))
    bad = [h for h in order if not 0 <= h < len(scene.holes)]
    if not order or bad:
        raise ConfigError(f"scene '{scene.name}' has holes 1-{len(scene.holes)}; asked for {[h + 1 for h in bad] or 'none'}")
    config = config or RunConfig.preset("scenario2")
    margin = planned_pass_margin(config.mpc)
    tasks = sequence_tasks(robot, scene, motions, order, config.timing, margin, config.mpc.contact_posture > 0)
    q_start = motions[order[0]]["q0"]  # the robot starts at rest where the first motion starts
    pairs = tuple((FOREARM, o.name) for o in scene.obstacles if o.tag == BASE_PLANE_TAG)
    config = replace(config, mpc=replace(config.mpc, collision_pairs=pairs))
    settings = config.mpc
    meta = {"scenario": 2, "condition": f"workpiece, five holes, MPC {settings.rate_hz:.0f} Hz / {1e3 * settings.horizon_s:.0f} ms",
            "reference": f"planner motions ({dataset or 'shipped library'})"}
    meta.update(planned_passes(tasks, margin))
    world_scene, dist, drop, stalls = scene, (), (), ()
    if perturbation is not None:
        world_scene = perturbation.world_scene(scene, np.mean([h.center for h in scene.holes], axis=0))
        dist, drop = perturbation.events(tasks, duration)
        stalls = perturbation.stalls(tasks, duration)
        meta["perturbation"] = perturbation.to_dict()
    run_dir = out / "run"
    run_episode(robot, scene, tasks, config, run_dir, meta, q_start, video=video, progress=progress,
                duration=duration, label="scenario 2", world_scene=world_scene, disturbances=dist, dropouts=drop,
                stalls=stalls)
    if not report:
        return run_metrics(RunLog.load(run_dir))
    report_from_runs(out, "Scenario 2: five holes of the workpiece (simulated)", {"scenario 2": str(run_dir)},
                     video=run_dir / "run.mp4" if (run_dir / "run.mp4").exists() else None)
    return json.loads((out / "metrics.json").read_text())
