"""Dataset of planned deburring motions: generation (local processes or Ray) and validation.

A dataset PATH is a directory with one ``traj_XXXXXX.npz`` per successful task (written
atomically: temporary file + ``os.replace``), ``records/task_XXXXXX.json`` per finished task
(success or the stage that failed), ``meta.json`` (scene, seed, settings) and ``stats.json``.
Task ``i`` deburrs hole ``i mod n_holes``; its randomness (start configuration around one of a few
nominal starts, hole pose perturbation, IK seeds, planner choice) comes from
``numpy.random.default_rng([seed, i])`` only, so a task id names the same problem in every run
and a killed run resumes by skipping the task ids that are done.

Arrays of a trajectory file (the prior reads the first seven)::

    q (N_wp, 7), t (N_wp,)             approach: start -> pre-contact [rad], [s]
    q0 (7,), v0 (7,)                   start state [rad], [rad/s] (the start is at rest: v0 = 0)
    target_pos (3,), target_rot (3, 3) pre-contact tool-tip pose (world; tool z = -hole axis)
    hole_id ()                         index of the hole in the scene
    seed (), planner (str), timings (json str), task_id (), hole_name (str)
    hole_center (3,), hole_axis (3,)   the (perturbed) hole of this task
    q_contact (N_wp, 7), t_contact     insertion along -axis to the seated tip
    q_retract (N_wp, 7), t_retract     pull-out, then back to the start configuration (rest)
    ik_roll (), ik_q_seated (7,)       the chosen IK posture: its tool roll [rad], its seated configuration
    ik_mobility (), ik_w_f ()          its force authority (ik.seated_authority) [m/rad], [-]
    ik_clearance ()                    the links' smallest distance to the scene along its insertion [m]
"""

from __future__ import annotations

import json
import os
import re
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.interpolate import CubicHermiteSpline

from deburr.models.errors import ConfigError
from deburr.models.robot import Q_HOME, VELOCITY_LIMIT, build_robot
from deburr.models.scene import Scene, frame_from_axis, load_scene, shipped_scenes
from deburr.planning.collision import CollisionChecker
from deburr.planning.ik import (UnreachableHoleError, choose_solution, ik_many, insertion_poses, precontact_pose,
                                straight_line_ik)
from deburr.planning.pool import run_tasks
from deburr.planning.refine import RefinementError, refine_approach, resample, timed_path
from deburr.planning.rrt import PlanningError, plan

TRAJ_RE = re.compile(r"^traj_(\d+)\.npz$")
STAGES = ("start", "ik", "planning", "refinement", "validation")
# a few nominal start configurations [rad] (rest poses) around which the starts are sampled
NOMINAL_STARTS = (
    Q_HOME,
    np.array([0.6, -0.2, 0.0, -2.0, 0.0, 1.8, 0.785398]),
    np.array([-0.6, -0.2, 0.0, -2.0, 0.0, 1.8, 0.785398]),
    np.array([0.0, 0.2, 0.0, -1.8, 0.0, 2.0, 0.785398]),
)
IK_CHOICES = ("authority", "random")
REQUIRED_KEYS = {"q": 2, "t": 1, "q0": 1, "v0": 1, "target_pos": 1, "target_rot": 2, "hole_id": 0}


@dataclass
class GenConfig:
    n_wp: int = 32  # waypoints per stored segment
    # 64 -> 128 for the posture choice: at the workpiece's hole1, 14 of 16 tasks instead of 11 have a posture
    # keeping the links 3 mm from the ribs (256 seeds: also 14); the best authority of the other holes is the
    # same from 64 or 256 seeds (8 tasks each)
    n_ik_seeds: int = 128
    standoff: float = 0.03  # [m] pre-contact tip distance from the surface along the axis
    plan_margin: float = 0.015  # [m] clearance required by the planner
    plan_resolution: float = 0.01  # [rad] motion-check resolution (largest joint step)
    rrtconnect_time: float = 3.0  # [s] budget of RRTConnect (stops at the first path)
    optimal_time: float = 2.0  # [s] budget of the asymptotically optimal planner (BITstar)
    simplify_time: float = 0.5  # [s]
    start_sigma: float = 0.15  # [rad] std of the start perturbation per joint
    hole_shift: float = 0.003  # [m] uniform half-range of the hole centre perturbation per axis
    hole_tilt_deg: float = 1.0  # [deg] largest tilt of the hole axis
    check_margin: float = 0.0  # [m] clearance required of the stored (piecewise-linear) waypoints
    check_resolution: float = 0.005  # [rad] resolution of the stored-trajectory collision check
    planners: tuple = ("RRTConnect", "BITstar")
    # choice of the IK posture (ik.choose_solution): "authority": the best force authority of the seated
    # posture (tip mobility along the hole axis) among those whose insertion keeps the arm's links
    # ik_min_clearance [m] from the scene, drawn among the admissible ones within ik_tolerance [-] of the
    # best (0: the best itself); "random": any solution (the choice before the authority score).
    # 3 mm: with the MPC's 5 mm link margin only 3 of 8 hole1 tasks of the workpiece keep a posture (256
    # seeds); 3 mm still rejects the postures within 0-3 mm of a rib (hole1's best mobility at 0.5 mm from
    # rib_left, hole3's link5 / rib_right ones). 5 %: a dataset keeps several postures per hole for the
    # prior (50 trajectories, seed 0: 5 / 7 / 7 / 8 / 8 approach modes per hole; the best only: 5 / 4 / 5 / 7
    # / 3; random: 5 / 8 / 7 / 7 / 9, with 8 of 10 hole1 motions under 3 mm); the shipped library uses 0
    ik_choice: str = "authority"
    ik_min_clearance: float = 0.003
    ik_tolerance: float = 0.05
    # [m] the links' clearance the deburring passes must keep from the seated posture (the MPC's 5 mm link margin and
    # 3 mm): among the postures that do, the best authority; when none does, the one coming closest
    ik_min_pass_clearance: float = 0.008

    def __post_init__(self) -> None:
        if self.ik_choice not in IK_CHOICES:
            raise ConfigError(f"ik_choice must be one of {IK_CHOICES}, got {self.ik_choice!r}")
        if not 0.0 <= self.ik_tolerance < 1.0:
            raise ConfigError(f"ik_tolerance must be in [0, 1), got {self.ik_tolerance!r}")
        if self.ik_min_clearance < 0.0:
            raise ConfigError(f"ik_min_clearance must be >= 0 m, got {self.ik_min_clearance!r}")


# ---------------------------------------------------------------------------------------------
# one task (runs in a worker process)

_CACHE: dict = {}


def _robot():
    if "robot" not in _CACHE:
        _CACHE["robot"] = build_robot()
    return _CACHE["robot"]


def _scene_from(source: str) -> Scene:
    key = ("scene", source)
    if key not in _CACHE:
        _CACHE[key] = load_scene(source)
    return _CACHE[key]


def _tilt(axis: np.ndarray, rng: np.random.Generator, max_deg: float) -> np.ndarray:
    r = frame_from_axis(axis)
    ang = np.radians(max_deg) * np.sqrt(rng.uniform())
    phi = rng.uniform(0, 2 * np.pi)
    a = r @ np.array([np.sin(ang) * np.cos(phi), np.sin(ang) * np.sin(phi), np.cos(ang)])
    return a / np.linalg.norm(a)


def task_scene(scene: Scene, hole_id: int, center: np.ndarray, axis: np.ndarray) -> Scene:
    holes = list(scene.holes)
    holes[hole_id] = replace(holes[hole_id], center=np.asarray(center, float), axis=np.asarray(axis, float))
    return replace(scene, holes=tuple(holes))


def _atomic_savez(path: Path, arrays: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _atomic_json(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=float))
    os.replace(tmp, path)


def sample_task(robot, base: Scene, hole_id: int, rng: np.random.Generator, cfg: GenConfig):
    """One task's randomness: the hole perturbed (centre, axis) and a valid start configuration
    around a nominal rest pose. Returns (task scene, its CollisionChecker at the planning margin,
    q0 or None when no valid start was found in 50 draws)."""
    hole0 = base.holes[hole_id]
    center = hole0.center + rng.uniform(-cfg.hole_shift, cfg.hole_shift, 3)
    axis = _tilt(hole0.axis, rng, cfg.hole_tilt_deg)
    scene = task_scene(base, hole_id, center, axis)
    checker = CollisionChecker(robot, scene, margin=cfg.plan_margin)
    nominals = ([base.start_q] if base.start_q is not None else []) + list(NOMINAL_STARTS)
    for _ in range(50):
        nominal = nominals[int(rng.integers(len(nominals)))]
        cand = np.clip(nominal + rng.normal(0.0, cfg.start_sigma, 7), robot.q_lower + 0.05, robot.q_upper - 0.05)
        if checker.is_valid(cand):
            return scene, checker, cand
    return scene, checker, None


class StageError(Exception):
    """A stage of :func:`plan_approach` failed: ``stage`` (one of STAGES), ``message``, and what the stages before
    it found (``details``: the record entries ``n_ik_solutions``, ``ik``, ``planner``)."""

    def __init__(self, stage: str, message, details: dict | None = None):
        super().__init__(f"{stage}: {message}")
        self.stage, self.message, self.details = stage, str(message), dict(details or {})


@dataclass
class ApproachPlan:
    traj: object  # deburr.planning.refine's refined trajectory (t, q, v, ...): start -> pre-contact
    sol: object  # the chosen IK solution (deburr.planning.ik)
    planner: str  # the OMPL planner that found the path
    details: dict  # record entries: n_ik_solutions, ik, planner, ocp


def plan_approach(robot, checker: CollisionChecker, hole, q0: np.ndarray, v0: np.ndarray, cfg: GenConfig,
                  rng: np.random.Generator, plan_seed: int, timings: dict | None = None) -> ApproachPlan:
    """The planner of the memory of motion, for one start and one hole: IK of the pre-contact pose from
    ``cfg.n_ik_seeds`` seeds (and q0), the posture chosen by ``cfg.ik_choice``, a collision-free path from an OMPL
    planner drawn from ``cfg.planners`` (seeded with ``plan_seed``), and the OCP refinement of that path into a
    dynamically feasible, time-parametrised approach from (q0, v0). ``timings`` (if given) gets the wall time of
    each stage [s]. Raises :class:`StageError` naming the stage that failed. The dataset generator runs it per
    task; ``deburr prior eval`` runs it at query time as the on-line planner the prior is measured against."""
    tm = timings if timings is not None else {}
    details: dict = {}
    t0 = time.perf_counter()
    try:
        sols, _ = ik_many(robot, checker, hole, n_seeds=cfg.n_ik_seeds, standoff=cfg.standoff, rng=rng,
                          extra_seeds=[q0])
    except UnreachableHoleError as exc:
        tm["ik"] = time.perf_counter() - t0
        raise StageError("ik", exc, details) from None
    tm["ik"] = time.perf_counter() - t0
    details["n_ik_solutions"] = len(sols)
    if cfg.ik_choice == "random":
        sol = sols[int(rng.integers(len(sols)))]
    else:
        sol = choose_solution(sols, cfg.ik_min_clearance, cfg.ik_tolerance, rng, cfg.ik_min_pass_clearance)
        if sol is None:
            near = max(sols, key=lambda s: s.insertion_clearance)
            raise StageError("ik", f"none of the {len(sols)} IK postures keeps the links {cfg.ik_min_clearance} m "
                                   f"from the scene along the insertion (best {near.insertion_clearance:.4f} m, "
                                   f"{'/'.join(near.insertion_pair)})", details)
    details["ik"] = {"mobility": sol.mobility, "w_f": sol.w_f, "sigma_min": sol.sigma_min,
                     "insertion_clearance": sol.insertion_clearance, "insertion_pair": list(sol.insertion_pair),
                     "pass_clearance": sol.pass_clearance,
                     "mobility_max_all": max(s.mobility for s in sols)}
    planner = cfg.planners[int(rng.integers(len(cfg.planners)))]
    details["planner"] = planner
    t0 = time.perf_counter()
    try:
        budget = cfg.rrtconnect_time if planner == "RRTConnect" else cfg.optimal_time
        pr = plan(checker, q0, sol.q, planner, time_limit=budget, simplify_time=cfg.simplify_time,
                  resolution=cfg.plan_resolution, seed=plan_seed)
    except PlanningError as exc:
        tm["planning"] = time.perf_counter() - t0
        raise StageError("planning", exc, details) from None
    tm["planning"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    try:
        traj, info = refine_approach(robot, checker, pr.path, v0)
    except RefinementError as exc:
        tm["refinement"] = time.perf_counter() - t0
        raise StageError("refinement", exc, details) from None
    tm["refinement"] = time.perf_counter() - t0
    details["ocp"] = info
    return ApproachPlan(traj, sol, planner, details)


def run_task(spec: dict) -> dict:
    """Plan one trajectory; writes ``traj_<id>.npz`` on success and returns the task record.

    ``spec``: task_id, seed, scene (shipped name or file path), out (directory), config (dict of
    GenConfig fields). Never raises for a planning failure: the record names the failed stage."""
    cfg = GenConfig(**{**spec.get("config", {}), "planners": tuple(spec.get("config", {}).get("planners", GenConfig.planners))})
    tid, seed = int(spec["task_id"]), int(spec["seed"])
    out = Path(spec["out"])
    robot = _robot()
    base = _scene_from(spec["scene"])
    rng = np.random.default_rng([seed, tid])
    hole_id = tid % len(base.holes)
    hole0 = base.holes[hole_id]
    rec = {"task_id": tid, "hole_id": hole_id, "hole": hole0.name, "status": "failed", "stage": None,
           "error": "", "timings": {}}
    tm = rec["timings"]
    t_all = time.perf_counter()

    def fail(stage, msg):
        rec["stage"], rec["error"] = stage, str(msg)[:500]
        tm["total"] = time.perf_counter() - t_all
        return rec

    # -- task sampling: hole perturbation and start configuration
    scene, checker, q0 = sample_task(robot, base, hole_id, rng, cfg)
    hole = scene.holes[hole_id]
    strict = CollisionChecker(robot, scene, margin=cfg.check_margin, cm=checker.cm)
    if q0 is None:
        return fail("start", "no valid start configuration in 50 samples")
    v0 = np.zeros(7)

    # -- IK, planning, refinement
    try:
        ap = plan_approach(robot, checker, hole, q0, v0, cfg, rng, seed * 1000003 + tid, tm)
    except StageError as exc:
        rec.update(exc.details)
        return fail(exc.stage, exc.message)
    rec.update(ap.details)
    traj, sol, planner = ap.traj, ap.sol, ap.planner

    # -- contact, retract, resampling and validation of what is stored
    t0 = time.perf_counter()
    n_wp = cfg.n_wp
    t_app, q_app = resample(traj, n_wp)
    q_pre = traj.q[-1]
    data = robot.model.createData()
    rot = robot.tip_pose(q_pre, data).rotation
    ins = straight_line_ik(robot, q_pre, insertion_poses(hole, robot.tool.tip_radius, cfg.standoff, rot), False, data)
    if ins is None:
        tm["validation"] = time.perf_counter() - t0
        return fail("validation", "insertion to the seated tip not reachable from the refined pre-contact state")
    ins = np.vstack([q_pre, ins])
    depth = float(np.linalg.norm(hole.center + cfg.standoff * hole.axis - hole.seated_tip_center(robot.tool.tip_radius)))
    t_ins = max(0.5, depth / 0.02)  # [s] at about 2 cm/s
    t_con, q_con = timed_path(ins, t_ins, n_wp)
    n_out = max(4, n_wp // 5)
    t_out, q_out = timed_path(ins[::-1], t_ins, n_out)
    t_back = np.linspace(0.0, traj.t[-1], n_wp - n_out + 1)[1:]
    q_back = CubicHermiteSpline(traj.t, traj.q[::-1], -traj.v[::-1])(t_back)  # the approach reversed in time
    q_back[-1] = q0
    t_ret = np.concatenate([t_out, t_out[-1] + t_back])
    q_ret = np.vstack([q_out, q_back])
    target = precontact_pose(hole, cfg.standoff)
    arrays = {
        "q": q_app, "t": t_app, "q0": q0, "v0": v0,
        "target_pos": target.translation.copy(), "target_rot": rot.copy(),
        "hole_id": np.int64(hole_id), "seed": np.int64(seed), "planner": np.str_(planner),
        "task_id": np.int64(tid), "hole_name": np.str_(hole.name),
        "hole_center": hole.center.copy(), "hole_axis": hole.axis.copy(),
        "q_contact": q_con, "t_contact": t_con, "q_retract": q_ret, "t_retract": t_ret,
        "ik_roll": np.float64(sol.roll), "ik_q_seated": sol.q_seated.copy(),
        "ik_mobility": np.float64(sol.mobility), "ik_w_f": np.float64(sol.w_f),
        "ik_clearance": np.float64(sol.insertion_clearance),
        "ik_pass_clearance": np.float64(sol.pass_clearance),
    }
    problems = check_arrays(robot, strict, arrays, cfg.check_resolution)
    tm["validation"] = time.perf_counter() - t0
    if problems:
        return fail("validation", "; ".join(problems))
    tm["total"] = time.perf_counter() - t_all
    arrays["timings"] = np.str_(json.dumps(tm))
    _atomic_savez(out / f"traj_{tid:06d}.npz", arrays)
    rec["status"] = "ok"
    return rec


# ---------------------------------------------------------------------------------------------
# checks shared by the generator and validate()


def check_arrays(robot, checker, a: dict, resolution: float = 0.005, tol_pos: float = 0.002,
                 tol_axis_deg: float = 1.0) -> list[str]:
    """Problems of one stored trajectory (empty list = valid)."""
    out = []
    for k, ndim in REQUIRED_KEYS.items():
        if k not in a:
            out.append(f"missing key '{k}'")
        elif np.ndim(a[k]) != ndim:
            out.append(f"key '{k}' has {np.ndim(a[k])} dimensions, expected {ndim}")
    if out:
        return out
    q, t = np.asarray(a["q"], float), np.asarray(a["t"], float)
    if q.shape[1:] != (7,) or t.shape != (q.shape[0],) or q.shape[0] < 2:
        return [f"bad shapes q {q.shape}, t {t.shape}"]
    if np.asarray(a["q0"]).shape != (7,) or np.asarray(a["target_rot"]).shape != (3, 3):
        return ["bad shapes of q0 / target_rot"]
    segs = [("approach", q, t)]
    for name in ("contact", "retract"):
        if f"q_{name}" in a:
            segs.append((name, np.asarray(a[f"q_{name}"], float), np.asarray(a[f"t_{name}"], float)))
    for name, qs, ts in segs:
        if not (np.all(np.isfinite(qs)) and np.all(np.isfinite(ts))):
            out.append(f"{name}: non-finite values")
            continue
        if qs.shape != (len(ts), 7):
            out.append(f"{name}: shape {qs.shape} does not match its times {ts.shape}")
            continue
        if np.any(np.diff(ts) <= 0):
            out.append(f"{name}: times not strictly increasing")
            continue
        if np.any(qs < robot.q_lower - 1e-6) or np.any(qs > robot.q_upper + 1e-6):
            out.append(f"{name}: joint limits violated")
        vel = np.abs(np.diff(qs, axis=0)) / np.diff(ts)[:, None]
        if np.any(vel > VELOCITY_LIMIT):
            out.append(f"{name}: waypoint velocity over the limit (ratio {np.max(vel / VELOCITY_LIMIT):.2f})")
        d, seg, pair = checker.path_min_distance(qs, resolution)
        if d < checker.margin:
            out.append(f"{name}: collision {pair} at {d:.4f} m near waypoint {seg}")
    if out:
        return out
    if np.max(np.abs(q[0] - a["q0"])) > 1e-6:
        out.append("approach does not start at q0")
    for (n1, q1, _), (n2, q2, _) in zip(segs[:-1], segs[1:]):
        if np.max(np.abs(q1[-1] - q2[0])) > 1e-4:
            out.append(f"{n2} does not start where {n1} ends (jump {np.max(np.abs(q1[-1] - q2[0])):.2e} rad)")
    if len(segs) == 3 and np.max(np.abs(segs[2][1][-1] - a["q0"])) > 1e-4:
        out.append("retract does not end at the start configuration")
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q[-1])
    tip = data.oMf[robot.tip_frame]
    e_pos = float(np.linalg.norm(tip.translation - a["target_pos"]))
    cosang = float(np.clip(tip.rotation[:, 2] @ np.asarray(a["target_rot"])[:, 2], -1, 1))
    if e_pos > tol_pos:
        out.append(f"approach ends {e_pos * 1000:.1f} mm from target_pos")
    if np.degrees(np.arccos(cosang)) > tol_axis_deg:
        out.append(f"approach ends with the tool axis {np.degrees(np.arccos(cosang)):.2f} deg off target_rot")
    if "hole_axis" in a:
        cos2 = float(np.clip(-np.asarray(a["hole_axis"]) @ np.asarray(a["target_rot"])[:, 2], -1, 1))
        if np.degrees(np.arccos(cos2)) > tol_axis_deg:
            out.append("target_rot's z axis is not -hole_axis")
    return out


# ---------------------------------------------------------------------------------------------
# generation


def _scene_source(scene: Scene | str | Path) -> str:
    """A string a worker can pass to load_scene (shipped name or file path)."""
    if isinstance(scene, Scene):
        src = scene.source
        name = src.split(" (shipped scene)")[0]

        if name in shipped_scenes():
            return name
        if Path(src).is_file():
            return str(Path(src).resolve())
        raise ConfigError(f"scene '{scene.name}' has no loadable source ({src!r}); pass a shipped name or a file")
    s = str(scene)
    load_scene(s)  # raises ConfigError naming the problem

    return s if s in shipped_scenes() else str(Path(s).resolve())


def _done(out: Path) -> tuple[set[int], set[int]]:
    """(ids with a trajectory file, ids recorded as failed)."""
    ok = {int(m.group(1)) for p in out.iterdir() if (m := TRAJ_RE.match(p.name))}
    failed = set()
    rdir = out / "records"
    if rdir.is_dir():
        for p in rdir.glob("task_*.json"):
            try:
                r = json.loads(p.read_text())
            except (OSError, ValueError):
                continue
            if r.get("status") == "failed":
                failed.add(int(r["task_id"]))
    return ok, failed - ok


def stage_stats(records: list[dict]) -> dict:
    """Per-stage attempts / successes / rate and timing percentiles [s] over task records."""
    stats = {"n_tasks": len(records), "n_ok": sum(r["status"] == "ok" for r in records), "stages": {},
             "per_hole": {}, "planners": {}}
    reached = len(records)
    for st in STAGES:
        failed = sum(r["status"] == "failed" and r.get("stage") == st for r in records)
        times = [r["timings"][st] for r in records if st in r.get("timings", {})]
        stats["stages"][st] = {
            "attempts": reached, "successes": reached - failed,
            "rate": (reached - failed) / reached if reached else None,
            "time_p50": float(np.median(times)) if times else None,
            "time_p90": float(np.percentile(times, 90)) if times else None,
        }
        reached -= failed
    for r in records:
        h = stats["per_hole"].setdefault(r["hole"], {"tasks": 0, "ok": 0})
        h["tasks"] += 1
        h["ok"] += r["status"] == "ok"
        if "planner" in r:
            p = stats["planners"].setdefault(r["planner"], {"tasks": 0, "ok": 0})
            p["tasks"] += 1
            p["ok"] += r["status"] == "ok"
    tot = [r["timings"]["total"] for r in records if "total" in r.get("timings", {})]
    stats["task_time_mean"] = float(np.mean(tot)) if tot else None
    return stats


def _load_records(out: Path) -> list[dict]:
    recs = []
    for p in sorted((out / "records").glob("task_*.json")):
        try:
            recs.append(json.loads(p.read_text()))
        except (OSError, ValueError):
            continue
    return recs


def generate(scene: Scene | str | Path, n: int, out: str | Path, workers: int = 1, seed: int = 0,
             backend: str = "local", config: GenConfig | None = None, max_tasks: int | None = None,
             ray_address: str | None = None, progress: bool = True) -> dict:
    """Generate ``n`` trajectories into directory ``out``; resumable; returns the statistics.

    Task ids 0, 1, 2, ... are run (skipping those already done: a trajectory file or a failure
    record) until ``n`` trajectory files exist or ``max_tasks`` (default 3 n + 10) ids are used.
    ``backend``: "local" (spawned processes) or "ray" (``ray.init(num_cpus=workers)`` locally, or
    the cluster at ``ray_address``; the output directory must then be shared by the nodes)."""
    if not isinstance(n, int) or n < 1:
        raise ConfigError(f"n must be a positive integer, got {n!r}")
    if not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers must be a positive integer, got {workers!r}")
    if backend not in ("local", "ray"):
        raise ConfigError(f"backend must be 'local' or 'ray', got {backend!r}")
    cfg = config or GenConfig()
    src = _scene_source(scene)
    base = load_scene(src)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "records").mkdir(exist_ok=True)
    meta = {"scene": src, "scene_name": base.name, "holes": [h.name for h in base.holes], "seed": int(seed),
            "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}}
    meta_path = out / "meta.json"
    if meta_path.exists():
        old = json.loads(meta_path.read_text())
        for k in ("scene_name", "seed", "config"):
            if old.get(k) != meta[k]:
                raise ConfigError(f"{out}: existing dataset has {k}={old.get(k)!r}, this run {meta[k]!r}; "
                                  "use another directory to change it")
    else:
        _atomic_json(meta_path, meta)
    max_tasks = max_tasks or 3 * n + 10
    ok, failed = _done(out)
    todo = (i for i in range(max_tasks) if i not in ok and i not in failed)
    spec = {"seed": int(seed), "scene": src, "out": str(out), "config": meta["config"]}
    n_ok0 = len([i for i in ok if i < max_tasks])

    from tqdm import tqdm

    bar = tqdm(total=n, initial=min(n_ok0, n), desc="trajectories", unit="traj", disable=not progress,
               dynamic_ncols=True, file=sys.stderr)
    n_ok, n_fail = n_ok0, 0
    t_start = time.perf_counter()

    def on_record(rec: dict) -> None:
        nonlocal n_ok, n_fail
        _atomic_json(out / "records" / f"task_{rec['task_id']:06d}.json", rec)
        if rec["status"] == "ok":
            n_ok += 1
            bar.update(1)
        else:
            n_fail += 1
        bar.set_postfix(failed=n_fail, last=rec["hole"])

    def need() -> int:
        return n - n_ok

    if need() > 0:
        run_tasks(run_task, todo, lambda tid: {**spec, "task_id": tid}, workers, need, on_record, backend,
                  ray_address)
    bar.close()
    stats = stage_stats(_load_records(out))
    stats["n_trajectories"] = len(_done(out)[0])
    stats["this_run"] = {"wall_time": time.perf_counter() - t_start, "new_ok": n_ok - n_ok0, "new_failed": n_fail,
                         "workers": workers, "backend": backend}
    wt = stats["this_run"]["wall_time"]
    stats["this_run"]["trajectories_per_minute"] = 60.0 * (n_ok - n_ok0) / wt if wt > 0 else None
    _atomic_json(out / "stats.json", stats)
    if progress:
        print(format_stats(stats), file=sys.stderr)
    return stats


def format_stats(stats: dict) -> str:
    lines = [f"{stats['n_trajectories']} trajectories, {stats['n_tasks']} tasks recorded"]
    for st, s in stats["stages"].items():
        if s["attempts"]:
            lines.append(f"  {st:<11} {s['successes']:>5}/{s['attempts']:<5} ({100 * s['rate']:.1f} %)"
                         + (f"  p50 {s['time_p50']:.2f} s" if s["time_p50"] is not None else ""))
    r = stats.get("this_run", {})
    if r.get("trajectories_per_minute") is not None:
        lines.append(f"  this run: {r['new_ok']} new in {r['wall_time']:.1f} s on {r['workers']} worker(s) "
                     f"({r['backend']}): {r['trajectories_per_minute']:.1f} trajectories/min")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# validation


@dataclass
class ValidationReport:
    path: str
    n_files: int = 0
    n_valid: int = 0
    bad: list = field(default_factory=list)  # [{"file": name, "problems": [...]}]
    per_hole: dict = field(default_factory=dict)  # hole name -> {"n": count, "modes": distinct approach modes}
    mode_threshold: float = 1.0

    @property
    def ok(self) -> bool:
        return not self.bad and self.n_files > 0

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        lines = [f"{self.path}: {self.n_valid}/{self.n_files} trajectories valid"]
        for b in self.bad:
            lines.append(f"  BAD {b['file']}: {'; '.join(b['problems'])}")
        for h, s in sorted(self.per_hole.items()):
            lines.append(f"  {h}: {s['n']} trajectories, {s['modes']} approach modes "
                         f"(agglomerative, {self.mode_threshold} rad)")
        return "\n".join(lines)


def approach_modes(qs: np.ndarray, threshold: float = 1.0) -> np.ndarray:
    """Cluster labels of approach motions (M, N_wp, 7): average-linkage agglomerative clustering of
    [q at mid-path, final q] with a joint-space distance threshold [rad]."""
    if len(qs) == 0:
        return np.zeros(0, int)
    if len(qs) == 1:
        return np.ones(1, int)

    mid = qs.shape[1] // 2
    feats = np.hstack([qs[:, mid], qs[:, -1]]) / np.sqrt(2.0)
    return fcluster(linkage(feats, method="average"), t=threshold, criterion="distance")


def validate(path: str | Path, resolution: float = 0.005, mode_threshold: float = 1.0) -> ValidationReport:
    """Re-check every ``traj_*.npz`` of a dataset independently of the generator's bookkeeping.

    Checks (each file against its own perturbed hole): keys and shapes, finiteness, joint limits,
    waypoint velocities against the libfranka limits, continuity of approach -> contact -> retract
    and retract -> start, the approach's end against target_pos/target_rot, and collisions of the
    piecewise-linear waypoint paths at ``resolution`` [rad] (no clearance margin). Counts the
    distinct approach modes per hole (:func:`approach_modes`). Raises ConfigError when ``path`` is
    not a dataset directory."""
    path = Path(path)
    if not path.is_dir():
        raise ConfigError(f"dataset path '{path}' is not a directory")
    meta_path = path / "meta.json"
    if not meta_path.is_file():
        raise ConfigError(f"dataset path '{path}' has no meta.json (not written by deburr dataset)")
    try:
        meta = json.loads(meta_path.read_text())
        base = load_scene(meta["scene"])
    except (ValueError, KeyError) as exc:
        raise ConfigError(f"{meta_path}: unreadable ({exc})") from None
    robot = build_robot()
    rep = ValidationReport(str(path), mode_threshold=mode_threshold)
    by_hole: dict[str, list] = {}
    files = sorted(p for p in path.iterdir() if TRAJ_RE.match(p.name))
    rep.n_files = len(files)
    n_wp = None
    for p in files:
        try:
            with np.load(p, allow_pickle=False) as z:
                a = {k: z[k] for k in z.files}
        except Exception as exc:  # noqa: BLE001 - any unreadable file is reported, not raised
            rep.bad.append({"file": p.name, "problems": [f"unreadable ({type(exc).__name__}: {exc})"]})
            continue
        problems = []
        try:
            hid = int(a["hole_id"])
            if not 0 <= hid < len(base.holes):
                raise ValueError(f"hole_id {hid} out of range")
            scene = base
            if "hole_center" in a and "hole_axis" in a:
                scene = task_scene(base, hid, a["hole_center"], a["hole_axis"])
            checker = CollisionChecker(robot, scene, margin=0.0)
            problems = check_arrays(robot, checker, a, resolution)
            if not problems:
                if n_wp is None:
                    n_wp = a["q"].shape[0]
                elif a["q"].shape[0] != n_wp:
                    problems.append(f"N_wp {a['q'].shape[0]} differs from the dataset's {n_wp}")
        except (KeyError, ValueError, TypeError) as exc:
            problems = [f"malformed ({type(exc).__name__}: {exc})"]
        if problems:
            rep.bad.append({"file": p.name, "problems": problems})
        else:
            rep.n_valid += 1
            by_hole.setdefault(base.holes[hid].name, []).append(a["q"])
    for h, qs in by_hole.items():
        labels = approach_modes(np.array(qs), mode_threshold)
        rep.per_hole[h] = {"n": len(qs), "modes": int(len(set(labels.tolist())))}
    return rep
