"""Scenario 3 of the paper: a long sequence of holes guided by the diffusion prior.

For each hole of the sequence the prior is queried from the rest state the arm is in before that
hole (v0 = 0), for a batch of candidates (25 denoising steps); the first candidate that passes a
quick check (joint limits, collision with the scene at fine resolution, final tool pose near the
pre-contact pose) becomes the joint reference of the trajectory-following phase (after a local refinement that makes its ends exact:
see :func:`refine_candidate`), and the same path
reversed brings the arm back to rest after the retract. With no candidate left, or with
``--no-prior``, the reference is the baseline: straight joint interpolation to an IK solution (and
the report says so, per hole). The MPC (Scenario 2's controller, SCENARIO3_PRESET, with SCENARIO3_MPC_CHANGES) still
enforces dynamics, torque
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

from deburr.eval.report import PAPER_SCENARIO3, load_conditions, load_manifest, write_report
from deburr.models.errors import ConfigError
from deburr.models.robot import FOREARM, Q_HOME, RobotModel, build_robot
from deburr.models.scene import Scene, load_scene
from deburr.planning.collision import CollisionChecker
from deburr.planning.ik import pose_errors, precontact_pose
from deburr.planning.passes import hole_passes, task_passes
from deburr.planning.refine import RefineConfig, time_law
from deburr.planning.sequence import best_order, route_time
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
# On top of it, Scenario 3's own: the passes' joint path tracked in the contact phases (MPCSettings.contact_posture)
# and the part's placement learnt from the holes already deburred (MPCSettings.part_localisation), against the
# workpiece's pose error the controller is not told. The paper's order, one run each: ideal timing 4/5 (holes 1, 4, 5,
# 2) against 3/5 without them (twice: before and after the prior's references were timed by the planner's law),
# measured timing on a 2-core host that misses most 2 ms deadlines 1/5 against 0/5, in the same hour (README).
SCENARIO3_MPC_CHANGES = {"contact_posture": 50.0, "part_localisation": True}
POSE_ERROR_SHIFT = np.array([0.002, -0.0015, 0.001])  # [m] of the simulated workpiece
POSE_ERROR_YAW_DEG = 1.0  # [deg] about the vertical through the holes' centroid
PUSH = dict(body="panda_link5", force=np.array([0.0, 20.0, 0.0]), duration=0.3)  # [N], [s]


ORDERS = ("paper", "auto")  # --order: the paper's ad hoc sequence, or the one of least travel time (plan_route)


@dataclass
class Reference:
    q_path: np.ndarray  # (K, 7)
    t_path: np.ndarray  # (K,)
    source: str  # "prior" | "baseline"
    note: str
    query_ms: float = float("nan")
    candidate: int = -1
    via: str = "rest"  # where the motion starts: "rest", or the name of the hole the arm deburred before

    @property
    def duration(self) -> float:
        return float(self.t_path[-1]) if len(self.t_path) else float("inf")


def leg_duration(q_path: np.ndarray) -> float:
    """[s] the time the planner gives a joint path (deburr.planning.refine.time_law: a min-jerk timing whose peak
    joint speed is 0.4 of the Panda's limit, 1.5-8 s): the timing of the dataset the prior learnt, so a sampled
    path is followed at the speed its training motions had."""
    return time_law(np.asarray(q_path, dtype=float), RefineConfig())


def _timed(q_path: np.ndarray) -> np.ndarray:
    """Waypoint times [s] of a sampled path (the dataset stores its motions at uniform times)."""
    return np.linspace(0.0, leg_duration(q_path), len(q_path))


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
    """The prior queried from rest (v0 = 0) for a hole's pre-contact pose: its first usable candidate (ends made
    exact by :func:`refine_candidate`, checked by :func:`check_candidate`), or source "none" with the reasons."""
    return _sampled_reference(prior, robot, checker, scene, hole_index, q_rest, timing, n_candidates, seed)


def transition_reference(prior, robot, checker, scene: Scene, hole_index: int, q_from: np.ndarray,
                         q_to: np.ndarray, timing: TaskTiming, n_candidates: int = 8, seed: int = 0,
                         via: str = "") -> Reference:
    """A motion straight from the posture ``q_from`` the arm deburred a hole in (at rest there) to the posture
    ``q_to`` it deburrs ``hole_index`` in: the prior queried from ``q_from`` for that hole's pre-contact pose, each
    candidate's ends pinned to ``q_from`` and ``q_to`` (:func:`refine_candidate`), checked as :func:`prior_reference`
    checks; the shortest usable one (:func:`leg_duration`). Source "none" when no candidate is usable (the prior's
    motions start near rest poses: from a hole most candidates touch the part)."""
    return _sampled_reference(prior, robot, checker, scene, hole_index, q_from, timing, n_candidates, seed, q_to,
                              via)


def _sampled_reference(prior, robot, checker, scene: Scene, hole_index: int, q_from: np.ndarray, timing: TaskTiming,
                       n_candidates: int, seed: int, q_to: np.ndarray | None = None, via: str = "rest") -> Reference:
    """Sample, refine and check the prior's candidates from ``q_from``: the first usable one, or with ``q_to`` (the
    end posture given) the shortest."""
    hole = scene.holes[hole_index]
    target = precontact_pose(hole, timing.standoff)
    t0 = time.perf_counter()
    cands = prior.sample(q_from, np.zeros(7), target.translation, target.rotation, n_samples=n_candidates,
                         seed=seed, hole_id=hole_index)  # (n, T, 7)
    query_ms = (time.perf_counter() - t0) * 1e3
    best, reasons = None, []
    for k, q in enumerate(cands):
        q = refine_candidate(robot, q, q_from, target, q_end=q_to)
        why = check_candidate(robot, checker, q, hole, timing.standoff)
        if why:
            reasons.append(why)
            continue
        if q_to is None:
            return Reference(q, _timed(q), "prior", f"candidate {k + 1} of {n_candidates}", query_ms, k, via=via)
        if best is None or leg_duration(q) < leg_duration(best[1]):
            best = (k, q)
    if best is None:
        return Reference(np.empty((0, 7)), np.empty(0), "none", "; ".join(reasons), query_ms, via=via)
    k, q = best
    return Reference(q, _timed(q), "prior", f"shortest usable candidate ({k + 1}) of {n_candidates}", query_ms, k,
                     via=via)


def baseline_reference(robot, scene, hole_index, q_rest, timing) -> Reference:
    task = plan_hole(robot, scene, hole_index, q_rest, timing)
    return Reference(task.q_path, task.t_path, "baseline", "straight joint interpolation to an IK solution")


def rest_reference(use_prior: bool, prior, robot, checker, scene: Scene, hole_index: int, q_rest: np.ndarray,
                   timing: TaskTiming, seed: int) -> Reference:
    """The motion from rest to a hole: the prior's (:func:`prior_reference`), or the baseline's without the prior or
    when no candidate is usable (said on stdout and in the reference's note)."""
    if not use_prior:
        return baseline_reference(robot, scene, hole_index, q_rest, timing)
    ref = prior_reference(prior, robot, checker, scene, hole_index, q_rest, timing, seed=seed)
    if ref.source == "none":
        print(f"deburr: prior: no usable candidate for {scene.holes[hole_index].name} ({ref.note}); "
              "falling back to the baseline reference")
        fallback_note = ref.note
        ref = baseline_reference(robot, scene, hole_index, q_rest, timing)
        ref.note = f"prior fallback ({fallback_note})"
    return ref


@dataclass
class Route:
    """How a sequence visits its holes: ``order`` (hole indices), ``legs[k]`` the motion that reaches ``order[k]``
    (from rest, or straight from the hole before: ``leg.via``), ``rest[i]`` hole i's motion from rest (reversed, its
    way back to rest), ``summary`` what was chosen and the travel times (metrics.json ``route``)."""
    order: list[int]
    legs: list[Reference]
    rest: dict[int, Reference]
    summary: dict


def plan_route(robot, scene: Scene, order: list[int], use_prior: bool, prior, timing: TaskTiming,
               q_rest: np.ndarray, seed: int = 0, mode: str = "paper", visit: list[int] | None = None) -> Route:
    """The route of a sequence. Every hole has one motion from rest (seed + its position in ``order``), and the arm
    goes back to rest between two holes along the first one's, reversed. ``mode`` "paper": ``order`` so. "auto":
    also a straight motion between every two holes where the prior offers a usable one shorter than the way through
    rest (:func:`transition_reference`, ending in the posture the next hole's motion from rest ends in, so that its
    way back to rest stays the same), and the order of least travel time over those legs (from rest, through every
    hole, back to rest: :func:`deburr.planning.sequence.best_order`, exact up to 8 holes). ``visit`` given: the holes
    in that order instead (another run's choice), through rest. Travel times are the motions' durations
    (:func:`leg_duration` for the prior's, the baseline's ``timing.approach``)."""
    if mode not in ORDERS:
        raise ConfigError(f"unknown order '{mode}', allowed: {', '.join(ORDERS)}")
    t_start = time.perf_counter()
    checker = CollisionChecker(robot, scene, margin=0.005)
    rest = {i: rest_reference(use_prior, prior, robot, checker, scene, i, q_rest, timing, seed + k)
            for k, i in enumerate(order)}
    holes = sorted(rest)
    pos = {h: k for k, h in enumerate(holes)}
    first = np.array([rest[h].duration for h in holes])
    via_rest = first[:, None] + first[None, :]
    between, direct = via_rest.copy(), {}
    if mode == "auto" and use_prior:
        for a in holes:
            for b in holes:
                if a == b:
                    continue
                ref = transition_reference(prior, robot, checker, scene, b, rest[a].q_path[-1], rest[b].q_path[-1],
                                           timing, seed=seed + 1000 + len(holes) * a + b, via=scene.holes[a].name)
                if ref.source == "prior" and ref.duration < via_rest[pos[a], pos[b]]:
                    between[pos[a], pos[b]], direct[(a, b)] = ref.duration, ref
    paper = [pos[h] for h in order]
    if visit is not None:
        chosen, method = list(visit), "the prior's run"
    elif mode == "auto":
        chosen, method = best_order(first, between, first)
        chosen = [holes[k] for k in chosen]
    else:
        chosen, method = list(order), "given"
    legs = [rest[chosen[0]]] + [direct.get((a, b), rest[b]) for a, b in zip(chosen[:-1], chosen[1:])]
    name = [h.name for h in scene.holes]
    summary = {
        "mode": mode, "method": method, "order": [name[h] for h in chosen],
        "travel_time_s": route_time([pos[h] for h in chosen], first, between, first),
        "paper_order": [name[h] for h in order],
        "paper_travel_time_s": route_time(paper, first, via_rest, first),
        "paper_order_best_legs_s": route_time(paper, first, between, first),
        "direct_legs_usable": len(direct), "direct_legs_tried": len(holes) * (len(holes) - 1) if mode == "auto"
        and use_prior else 0,
        "planning_time_s": time.perf_counter() - t_start,
        "legs": [{"hole": name[h], "via": leg.via, "source": leg.source, "duration_s": leg.duration,
                  "query_ms": leg.query_ms} for h, leg in zip(chosen, legs)],
    }
    summary["saved_s"] = summary["paper_travel_time_s"] - summary["travel_time_s"]
    return Route(chosen, legs, rest, summary)


def build_sequence(robot, scene: Scene, route: Route, timing: TaskTiming, pass_margin: float | None = None,
                   pass_posture: bool = False) -> list[HoleTask]:
    """The holes of ``route`` in turn, each approached along its leg (from rest, the arm first going back to rest
    along the previous hole's motion from rest, reversed; or straight from the hole before); ``pass_margin`` [m],
    ``pass_posture``: each hole's passes planned as in Scenario 2 (:func:`deburr.scenarios.scenario2.sequence_tasks`)."""
    pass_checker = CollisionChecker(robot, scene, margin=0.0) if pass_margin is not None else None
    tasks, t0 = [], 0.0
    for k, (i, ref) in enumerate(zip(route.order, route.legs)):
        q_path, t_path = ref.q_path, ref.t_path
        if k > 0 and ref.via == "rest":  # back to rest along the previous hole's motion from rest, reversed
            back = route.rest[route.order[k - 1]]
            q_back, t_back = back.q_path[::-1], back.t_path[-1] - back.t_path[::-1]
            q_path = np.vstack([q_back, q_path[1:]])
            t_path = np.concatenate([t_back, t_back[-1] + t_path[1:]])
        tm = replace(timing, approach=float(t_path[-1]) + 0.5)
        tool_x = robot.tip_pose(q_path[-1]).rotation[:, 0]
        # the joint path (and its dexterity floor) only where the MPC tracks it (MPCSettings.contact_posture)
        plan = hole_passes(robot, pass_checker, scene.holes[i], q_path[-1], tm, pass_margin, tool_x, pass_posture)
        tasks.append(HoleTask(scene.holes[i], robot.tool.tip_radius, q_path, t_path, tm, t0=t0, tool_x=tool_x,
                              **task_passes(plan, pass_posture)))
        t0 += tasks[-1].duration
    return tasks


def run_one(out: Path, use_prior: bool, ckpt: str | Path | None, scene: Scene, order: list[int],
            config: RunConfig, video: bool, progress: bool, duration: float | None, order_mode: str = "paper",
            visit: list[int] | None = None) -> tuple[Path, Route]:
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
    route = plan_route(robot, scene, order, use_prior, prior, timing, q_rest, config.seed, order_mode, visit)
    if order_mode == "auto":
        r = route.summary
        print(f"deburr: order ({r['method']}): {', '.join(r['order'])}, travel {r['travel_time_s']:.1f} s against "
              f"{r['paper_travel_time_s']:.1f} s in the paper's order ({r['direct_legs_usable']} straight legs "
              f"between holes usable; planned in {r['planning_time_s']:.1f} s)")
    tasks = build_sequence(robot, scene, route, timing, margin, config.mpc.contact_posture > 0)
    centroid = np.mean([h.center for h in scene.holes], axis=0)
    world_scene = scene.transformed(pin.exp3(np.array([0.0, 0.0, math.radians(POSE_ERROR_YAW_DEG)])),
                                    POSE_ERROR_SHIFT, pivot=centroid)
    t_push = tasks[1].t0 + tasks[1].bounds[DEBURRING] + 2.0 if len(tasks) > 1 else tasks[0].bounds[DEBURRING] + 2.0
    push = Disturbance(PUSH["body"], np.concatenate([PUSH["force"], np.zeros(3)]), t_push, t_push + PUSH["duration"])
    pairs = tuple((FOREARM, o.name) for o in scene.obstacles if o.tag == "base_plane")
    config = replace(config, mpc=replace(config.mpc, collision_pairs=pairs))
    meta = {
        "scenario": 3, "condition": "prior" if use_prior else "no prior",
        "reference": [{"hole": t.hole.name, "source": r.source, "note": r.note, "query_ms": r.query_ms,
                       "via": r.via, "duration_s": r.duration} for t, r in zip(tasks, route.legs)],
        "route": route.summary,
        "pose_error": {"shift_m": POSE_ERROR_SHIFT.tolist(), "yaw_deg": POSE_ERROR_YAW_DEG},
        "checkpoint": str(ckpt) if use_prior else None,
        **planned_passes(tasks, margin),
    }
    run_dir = out / ("prior" if use_prior else "no_prior")
    run_episode(robot, scene, tasks, config, run_dir, meta, q_rest, disturbances=(push,),
                video=video, progress=progress, duration=duration, label="prior" if use_prior else "no prior",
                world_scene=world_scene)
    return run_dir, route


def route_tables(conditions) -> list[tuple[str, list[str], list[list]]]:
    """The report's tables of the sequence: the order and its travel time per run, and per hole the reference's
    source, where its motion starts, its query time and duration, and the measured time to reach the hole."""
    order_rows, ref_rows = [], []
    for name, log, m in conditions:
        r = log.meta.get("route")
        if not r:
            continue
        order_rows.append([name, r["mode"], r["method"], " > ".join(r["order"]), r["travel_time_s"],
                           " > ".join(r["paper_order"]), r["paper_travel_time_s"], r["saved_s"]])
        holes = m.get("holes", [m])
        for k, ref in enumerate(log.meta.get("reference", [])):
            reach = holes[k].get("time_to_reach_s", float("nan")) if k < len(holes) else float("nan")
            ref_rows.append([name, k + 1, ref["hole"], ref["source"], ref.get("via", "rest"), ref["query_ms"],
                             ref.get("duration_s", float("nan")), reach, ref["note"]])
    if not order_rows:
        return []
    return [("Order of the holes (travel time from rest, through every hole, back to rest)",
             ["run", "order", "chosen by", "holes", "travel [s]", "paper's order", "paper's travel [s]",
              "saved [s]"], order_rows),
            ("References per hole", ["run", "#", "hole", "source", "from", "query [ms]", "reference [s]",
                                     "time to reach [s]", "note"], ref_rows)]


def run_scenario3(out: Path, use_prior: bool = True, compare: bool = False, ckpt: str | Path | None = None,
                  scene: Scene | str = "workpiece", config: RunConfig | None = None, order: list[int] | None = None,
                  video: bool = True, progress: bool = True, duration: float | None = None,
                  order_mode: str = "paper") -> dict:
    """Scenario 3 into ``out``; ``order``: the holes in the paper's (ad hoc) order, ``order_mode`` "auto": visited
    in the order of least travel time instead (:func:`plan_route`; with ``compare`` the run without the prior visits
    the holes in the order chosen for the prior's run, so that the two compare like for like)."""
    scene = load_scene(scene) if isinstance(scene, str) else scene
    if order_mode not in ORDERS:
        raise ConfigError(f"unknown order '{order_mode}', allowed: {', '.join(ORDERS)}")
    order = order if order is not None else [i for i in SEQUENCE if i < len(scene.holes)]
    config = config or RunConfig.preset(SCENARIO3_PRESET, collision="wholebody", **SCENARIO3_MPC_CHANGES)
    modes = [True, False] if compare else [use_prior]
    runs, visit = {}, None
    for p in modes:
        d, route = run_one(out, p, ckpt, scene, order, config, video, progress, duration, order_mode, visit)
        visit = route.order if order_mode == "auto" else None
        runs["prior" if p else "no_prior"] = str(d)
    conditions = load_conditions(runs)
    routes = {name: log.meta["route"] for name, log, _ in conditions}
    video_file = Path(runs[next(iter(runs))]) / "run.mp4"
    write_report(out, "Scenario 3: long sequence guided by the diffusion prior (simulated)", conditions,
                 PAPER_SCENARIO3, video=video_file if video_file.exists() else None,
                 extra_tables=route_tables(conditions), manifest=load_manifest(out, *runs.values()),
                 extra_metrics={"route": routes if len(routes) > 1 else next(iter(routes.values()))})
    return json.loads((out / "metrics.json").read_text())
