"""Offline evaluation of the diffusion prior against the plain baseline reference (``deburr prior eval``).

Queries (start state + pre-contact target of one hole) come from two sources:

* ``val``: the checkpoint's validation split (its ``split["val"]`` file names) read from the
  dataset directory, when that directory is available and was generated for the evaluated scene:
  the stored ``q0``, ``v0``, ``target_pos``, ``target_rot`` and the task's perturbed hole;
* ``fresh``: start/target pairs sampled the way ``deburr dataset`` samples its tasks (hole
  ``i mod n_holes``, centre shifted uniformly by up to ``GenConfig.hole_shift``, axis tilted by up
  to ``GenConfig.hole_tilt_deg``, start around one of the nominal rest poses with
  ``GenConfig.start_sigma``, kept when valid with the planner's margin) from a random stream that
  is distinct from the generator's ``default_rng([seed, task_id])``, so they are not training tasks.
  The target orientation given to the prior is ``precontact_pose(hole).rotation`` (roll 0), as
  Scenario 3 queries it. They need no dataset, so the evaluation runs in a fresh clone.

For each query the prior draws ``N_SAMPLES`` candidates with ``STEPS`` DDIM steps; each candidate
is pinned to the start the way Scenario 3 uses it (the start offset blended out linearly along the
path). The baseline is the straight joint-space interpolation (``N_WP`` waypoints) from the start
to ``solve_ik`` of the pre-contact pose seeded at the start.

Per path: within the joint limits (every waypoint), collision-free (robot-scene collision of the
piecewise-linear path sampled every ``CHECK_RESOLUTION`` rad of the largest joint step, margin
``CHECK_MARGIN``, in the query's scene with its perturbed hole; limits are not part of this check),
tip position error of the last waypoint from the pre-contact position, and usable (all of these
plus the final pose within Scenario 3's candidate tolerances). Approach modes per hole are counted
over the usable paths by the average-linkage clustering of :func:`deburr.planning.dataset.approach_modes`
applied to the final configurations only (threshold ``MODE_THRESHOLD`` rad).

Time to the first usable reference, per query, for the prior and for the on-line planner the paper says it
replaces (both as a run-time query from the query's start, checked with the same :func:`check_path`):

* prior: draw ``N_SAMPLES`` candidates (``STEPS`` DDIM steps), then, in turn, make each exact at its ends as Scenario
  3 does (:func:`deburr.prior.sampler.refine_candidate`) and check it; the clock stops at the first usable one;
* planner: the dataset generator's pipeline at query time (:func:`deburr.planning.dataset.plan_approach`: IK of the
  pre-contact pose from ``GenConfig.n_ik_seeds`` seeds, the force-authority posture, OMPL, the OCP refinement), its
  refined approach resampled to ``N_WP`` waypoints and checked; failing at a stage is a failure.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deburr.eval.metrics import percentiles
from deburr.models.errors import ConfigError
from deburr.models.robot import build_robot
from deburr.models.scene import Scene, load_scene
from deburr.planning.collision import CollisionChecker
from deburr.planning.dataset import GenConfig, StageError, approach_modes, plan_approach, sample_task, task_scene
from deburr.planning.ik import precontact_pose, solve_ik
from deburr.planning.refine import resample
from deburr.prior.checkpoint import load_checkpoint, shipped_checkpoint
from deburr.prior.data import load_dataset
from deburr.prior.sampler import Prior, measure_latency, pin_start, refine_candidate

N_SAMPLES = 8
STEPS = 25
N_WP = 32  # waypoints of the baseline interpolation
CHECK_RESOLUTION = 0.005  # [rad] largest joint step between collision checks (the dataset's check)
CHECK_MARGIN = 0.0  # [m]
USABLE_POS_TOL = 0.03  # [m] final tip position tolerance (Scenario 3's check_candidate)
USABLE_AXIS_TOL_DEG = 8.0  # [deg] final tool-axis tolerance (Scenario 3's check_candidate)
MODE_THRESHOLD = 1.0  # [rad] as `deburr dataset validate`
EVAL_STREAM = 0x0E7A1  # random stream of the fresh queries, distinct from the dataset generator's
PLANNER_STREAM = 0x0E7A2  # random stream of the on-line planner's IK seeds and planner choice
METRIC_KEYS = ("n_paths", "collision_free_rate", "within_limits_rate", "usable_rate", "final_pose_error_m",
               "modes_per_hole", "latency_ms", "by_source")
SOURCE_KEYS = ("n_paths", "collision_free_rate", "within_limits_rate", "usable_rate", "final_pose_error_m")


class EvalError(ConfigError):
    """Bad input of the evaluation (missing checkpoint, scene or dataset, bad counts)."""


@dataclass
class Query:
    source: str  # "val" | "fresh"
    name: str
    hole_id: int
    q0: np.ndarray  # (7,) [rad]
    v0: np.ndarray  # (7,) [rad/s]
    target_pos: np.ndarray  # (3,) [m] pre-contact tip position
    target_rot: np.ndarray  # (3, 3) conditioning orientation of the prior
    scene: object  # Scene with this query's (perturbed) hole


# ---------------------------------------------------------------------------------------------
# queries


def fresh_queries(robot, scene, n: int, seed: int = 0) -> list:
    """``n`` start/target pairs sampled like the dataset generator's tasks (see the module doc)."""
    cfg = GenConfig()
    out = []
    for i in range(n):
        rng = np.random.default_rng([seed, EVAL_STREAM, i])
        hole_id = i % len(scene.holes)
        sc, _, q0 = sample_task(robot, scene, hole_id, rng, cfg)
        if q0 is None:
            continue  # as the generator: no valid start, no task
        target = precontact_pose(sc.holes[hole_id], cfg.standoff)
        out.append(Query("fresh", f"fresh_{i:04d}", hole_id, q0, np.zeros(7), target.translation.copy(),
                         target.rotation.copy(), sc))
    return out


def _same_holes(a, b) -> bool:
    return [h.name for h in a.holes] == [h.name for h in b.holes] and all(
        np.allclose(x.center, y.center, atol=1e-6) and np.allclose(x.axis, y.axis, atol=1e-6)
        for x, y in zip(a.holes, b.holes))


def validation_queries(ck: dict, scene, data: str | Path | None = None, limit: int | None = None):
    """Queries of the checkpoint's validation split; returns (queries, note).

    ``data``: dataset directory (default: the checkpoint's ``data_path``). Given explicitly, a
    missing or mismatching dataset raises :class:`EvalError`; by default it only yields no queries
    and a note saying why."""
    explicit = data is not None
    names = [str(n) for n in ck.get("split", {}).get("val", [])]
    if limit is not None:
        names = names[:max(0, int(limit))]
    if not names:
        return [], "no validation trajectories requested" if limit == 0 else "checkpoint has no validation split"
    root = Path(data if explicit else ck.get("data_path", ""))

    def skip(msg):
        if explicit:
            raise EvalError(msg)
        return [], msg

    if not root.is_dir():
        return skip(f"dataset '{root}' of the validation split not found")
    try:
        meta = json.loads((root / "meta.json").read_text())
        ds_scene = load_scene(meta["scene"])
    except (OSError, ValueError, KeyError) as exc:
        return skip(f"dataset '{root}': no readable meta.json naming its scene ({exc})")
    if not _same_holes(ds_scene, scene):
        return skip(f"dataset '{root}' was generated for scene '{ds_scene.name}', not the evaluated '{scene.name}'")
    try:
        arr = load_dataset(root, names=names)
    except ConfigError as exc:
        return skip(str(exc))
    out = []
    for k, name in enumerate(names):
        hid = int(arr["hole_id"][k])
        with np.load(root / name, allow_pickle=False) as z:
            sc = task_scene(scene, hid, z["hole_center"], z["hole_axis"]) if "hole_center" in z.files else scene
        out.append(Query("val", name, hid, arr["q0"][k], arr["v0"][k], arr["target_pos"][k], arr["target_rot"][k], sc))
    return out, f"{len(out)} trajectories of the validation split of '{root}'"


# ---------------------------------------------------------------------------------------------
# checks


def path_collision_free(checker, qs: np.ndarray, resolution: float = CHECK_RESOLUTION) -> bool:
    """No robot-scene collision (within ``checker.margin``) on the piecewise-linear path, sampled
    every ``resolution`` [rad] of the largest joint step. Joint limits are not checked here."""
    qs = np.asarray(qs, float)
    if not np.all(np.isfinite(qs)) or checker.collides(qs[0]):
        return False
    for qa, qb in itertools.pairwise(qs):
        n = max(1, int(np.ceil(np.max(np.abs(qb - qa)) / resolution)))
        for s in np.linspace(0.0, 1.0, n + 1)[1:]:
            if checker.collides(qa + s * (qb - qa)):
                return False
    return True


def check_path(robot, checker, qs: np.ndarray, target_pos: np.ndarray, target_axis: np.ndarray, data=None) -> dict:
    """collision_free, within_limits, pos_err [m], axis_err [deg], usable of one path (K, 7)."""
    data = data or robot.model.createData()
    finite = bool(np.all(np.isfinite(qs)))
    limits = finite and bool(np.all(qs >= robot.q_lower) and np.all(qs <= robot.q_upper))
    free = path_collision_free(checker, qs)
    if finite:
        tip = robot.tip_pose(qs[-1], data)
        pos_err = float(np.linalg.norm(tip.translation - target_pos))
        axis_err = math.degrees(float(np.arccos(np.clip(tip.rotation[:, 2] @ target_axis, -1.0, 1.0))))
    else:
        pos_err, axis_err = float("inf"), 180.0
    usable = limits and free and pos_err <= USABLE_POS_TOL and axis_err <= USABLE_AXIS_TOL_DEG
    return {"collision_free": free, "within_limits": limits, "pos_err": pos_err, "axis_err": axis_err,
            "usable": usable}


def final_config_modes(q_final: np.ndarray, threshold: float = MODE_THRESHOLD) -> int:
    """Distinct modes of final configurations (M, 7): approach_modes' clustering on the final q only."""
    q_final = np.asarray(q_final, float).reshape(-1, 7)
    if len(q_final) == 0:
        return 0
    # approach_modes clusters [q_mid, q_final] / sqrt(2); with both set to q_final the distance is
    # the joint-space distance of the final configurations
    return len(set(approach_modes(np.stack([q_final, q_final], axis=1), threshold).tolist()))


def baseline_path(robot, q0: np.ndarray, target, data=None) -> tuple[np.ndarray, bool]:
    """Straight joint interpolation (N_WP waypoints) from q0 to solve_ik(target) seeded at q0."""
    q_goal, ok = solve_ik(robot, target, q0, data=data)
    s = np.linspace(0.0, 1.0, N_WP)[:, None]
    return q0[None, :] + s * (q_goal - q0)[None, :], ok


# ---------------------------------------------------------------------------------------------
# summaries


def prior_time_to_reference(prior, robot, checker, qr: Query, axis: np.ndarray, seed: int, data=None) -> dict:
    """The prior as a run-time reference source for query ``qr``: {ok, time_s, candidate} (see the module doc)."""
    target = precontact_pose(qr.scene.holes[qr.hole_id], GenConfig.standoff)
    t0 = time.perf_counter()
    cands = prior.sample(qr.q0, qr.v0, qr.target_pos, qr.target_rot, n_samples=N_SAMPLES, steps=STEPS, seed=seed,
                         hole_id=qr.hole_id, threads=None)  # the evaluation's --threads
    for k, c in enumerate(cands):
        q = refine_candidate(robot, c, qr.q0, target)
        if check_path(robot, checker, q, qr.target_pos, axis, data)["usable"]:
            return {"ok": True, "time_s": time.perf_counter() - t0, "candidate": k}
    return {"ok": False, "time_s": time.perf_counter() - t0, "candidate": -1}


def planner_time_to_reference(robot, checker, qr: Query, axis: np.ndarray, cfg: GenConfig, seed: int,
                              data=None) -> dict:
    """The on-line planner for query ``qr``: {ok, time_s, stage} (stage: where it failed, '' on success)."""
    t0 = time.perf_counter()
    rng = np.random.default_rng([seed, PLANNER_STREAM])
    plan_checker = CollisionChecker(robot, qr.scene, margin=cfg.plan_margin, cm=checker.cm)
    try:
        ap = plan_approach(robot, plan_checker, qr.scene.holes[qr.hole_id], qr.q0, qr.v0, cfg, rng, seed)
    except StageError as exc:
        return {"ok": False, "time_s": time.perf_counter() - t0, "stage": exc.stage}
    _, q = resample(ap.traj, N_WP)
    ok = check_path(robot, checker, q, qr.target_pos, axis, data)["usable"]
    return {"ok": bool(ok), "time_s": time.perf_counter() - t0, "stage": "" if ok else "check"}


def reference_summary(recs: list) -> dict | None:
    """success_rate and time_to_reference_s {p50, p90} (over the successful queries) of per-query records."""
    if not recs:
        return None
    return {"n_queries": len(recs), "success_rate": sum(r["ok"] for r in recs) / len(recs),
            "time_to_reference_s": _pct([r["time_s"] for r in recs if r["ok"]]),
            "time_per_query_s": _pct([r["time_s"] for r in recs])}


def _pct(xs, qs=(50, 90)) -> dict:
    """Percentiles ``qs`` of the finite values, None (JSON null) when there is none."""
    return {k: (v if np.isfinite(v) else None) for k, v in percentiles(xs, qs, with_max=False).items()}


def _source_summary(recs: list) -> dict | None:
    if not recs:
        return None
    n = len(recs)
    return {
        "n_paths": n,
        "collision_free_rate": sum(r["collision_free"] for r in recs) / n,
        "within_limits_rate": sum(r["within_limits"] for r in recs) / n,
        "usable_rate": sum(r["usable"] for r in recs) / n,
        "final_pose_error_m": _pct([r["pos_err"] for r in recs]),
    }


def summarize(recs: list, hole_names: list, latency_ms: dict) -> dict:
    """Metrics of one method from per-path records (keys of check_path + source, hole, q_final)."""
    out = _source_summary(recs) or {k: None for k in SOURCE_KEYS}
    out["modes_per_hole"] = {
        h: final_config_modes(np.array([r["q_final"] for r in recs if r["hole"] == h and r["usable"]]))
        for h in hole_names}
    out["latency_ms"] = latency_ms
    out["by_source"] = {s: _source_summary([r for r in recs if r["source"] == s]) for s in ("val", "fresh")}
    return {k: out[k] for k in METRIC_KEYS}


# ---------------------------------------------------------------------------------------------
# the evaluation


def evaluate(ckpt: str | Path | None = None, scene=None, n_queries: int = 40, seed: int = 0,
             data: str | Path | None = None, n_val: int | None = None, latency_repeats: int = 50,
             threads: int = 1, progress: bool = True, n_planner: int | None = None) -> dict:
    """Evaluate a prior checkpoint (default: the shipped one) on a scene (default: ``workpiece``).

    ``n_queries`` fresh queries plus up to ``n_val`` (default: all) of the checkpoint's validation
    split; ``latency_repeats`` timed calls per batch size of :func:`measure_latency`; ``threads``
    torch intra-op threads for sampling and timing (default 1: on 2 shared cores, 2 threads made a
    batch-1 call take seconds instead of milliseconds in our measurements); ``n_planner``: the on-line planner and
    the prior's time to reference on the first this many queries (default all; 0: neither, ``planner`` is None).
    Returns the result dictionary written by ``deburr prior eval --json``."""
    import torch
    from tqdm import tqdm


    if n_queries < 0:
        raise EvalError(f"--n-queries must be >= 0, got {n_queries}")
    if n_val is not None and n_val < 0:
        raise EvalError(f"--n-val must be >= 0, got {n_val}")
    if n_planner is not None and n_planner < 0:
        raise EvalError(f"--planner-queries must be >= 0, got {n_planner}")
    if threads < 1:
        raise EvalError(f"--threads must be >= 1, got {threads}")
    if latency_repeats < 1:
        raise EvalError(f"latency repeats must be >= 1, got {latency_repeats}")
    if ckpt is None:
        ckpt = shipped_checkpoint()
    ckpt = Path(ckpt)
    if not ckpt.is_file():
        raise EvalError(f"prior checkpoint '{ckpt}' not found (train one with `deburr train`)")
    scene = scene if isinstance(scene, Scene) else load_scene(scene or "workpiece")
    ck = load_checkpoint(ckpt)  # CheckpointError (a ConfigError) on a bad file
    prior = Prior.load(ckpt)
    torch.set_num_threads(threads)
    robot = build_robot()
    standoff = GenConfig.standoff  # the pre-contact pose the dataset's approaches end at

    val, val_note = validation_queries(ck, scene, data, n_val)
    queries = val + fresh_queries(robot, scene, n_queries, seed)
    if not queries:
        raise EvalError(f"no queries to evaluate ({val_note}; --n-queries {n_queries})")
    hole_names = [h.name for h in scene.holes]
    fk_data = robot.model.createData()
    prior_recs, base_recs, base_ms, base_ok = [], [], [], 0
    n_planner = len(queries) if n_planner is None else min(n_planner, len(queries))
    gen_cfg, prior_ttr, planner_ttr = GenConfig(), [], []
    bar = tqdm(queries, desc="prior eval", disable=not progress, dynamic_ncols=True)
    for k, qr in enumerate(bar):
        checker = CollisionChecker(robot, qr.scene, margin=CHECK_MARGIN)
        axis = precontact_pose(qr.scene.holes[qr.hole_id], standoff).rotation[:, 2]
        tag = {"source": qr.source, "hole": hole_names[qr.hole_id]}
        cands = prior.sample(qr.q0, qr.v0, qr.target_pos, qr.target_rot, n_samples=N_SAMPLES, steps=STEPS,
                             seed=seed * 100003 + k, hole_id=qr.hole_id, threads=None)  # (n, T, 7), --threads
        for c in cands:
            q = pin_start(c, qr.q0, robot.q_lower, robot.q_upper)
            prior_recs.append({**check_path(robot, checker, q, qr.target_pos, axis, fk_data), **tag, "q_final": q[-1]})
        target = precontact_pose(qr.scene.holes[qr.hole_id], standoff)
        t0 = time.perf_counter()
        qb, ok = baseline_path(robot, qr.q0, target, fk_data)
        base_ms.append((time.perf_counter() - t0) * 1e3)
        base_ok += ok
        base_recs.append({**check_path(robot, checker, qb, qr.target_pos, axis, fk_data), **tag, "q_final": qb[-1]})
        if k < n_planner:
            prior_ttr.append(prior_time_to_reference(prior, robot, checker, qr, axis, seed * 100003 + k, fk_data))
            planner_ttr.append(planner_time_to_reference(robot, checker, qr, axis, gen_cfg, seed * 100003 + k,
                                                         fk_data))
        n = len(prior_recs)
        bar.set_postfix(free=f"{sum(r['collision_free'] for r in prior_recs) / n:.2f}",
                        usable=f"{sum(r['usable'] for r in prior_recs) / n:.2f}")
    bar.close()

    lat = {}
    load_1min = os.getloadavg()[0] if hasattr(os, "getloadavg") else None  # timings are taken under this load
    for b in (1, N_SAMPLES):
        if progress:
            print(f"prior eval: timing batch {b}, {STEPS} steps, {latency_repeats} calls", flush=True)
        r = measure_latency(prior, b, steps=STEPS, repeats=latency_repeats, warmup=min(5, latency_repeats),
                            threads=threads)
        lat[f"batch{b}"] = {"p50": r["p50_ms"], "p99": r["p99_ms"]}
    base_lat = {"batch1": _pct(base_ms, (50, 99)),
                f"batch{N_SAMPLES}": {"p50": None, "p99": None}}  # one deterministic candidate per query
    return {
        "checkpoint": str(ckpt),
        "scene": scene.name,
        "seed": int(seed),
        "n_samples": N_SAMPLES,
        "steps": STEPS,
        "guidance": float(prior.diffusion.cfg.guidance),
        "threads": int(threads),
        "cpu_load_1min": load_1min,
        "queries": {"val": len(val), "fresh": len(queries) - len(val), "val_note": val_note},
        "check": {"resolution_rad": CHECK_RESOLUTION, "margin_m": CHECK_MARGIN, "usable_pos_tol_m": USABLE_POS_TOL,
                  "usable_axis_tol_deg": USABLE_AXIS_TOL_DEG, "mode_threshold_rad": MODE_THRESHOLD,
                  "modes_over": "usable paths, final configurations", "prior_start_pinned": True},
        **summarize(prior_recs, hole_names, lat),
        "baseline": summarize(base_recs, hole_names, base_lat),
        "baseline_ik_converged_rate": base_ok / len(queries),
        # run-time reference sources on the first n_planner queries: the prior (sample, refine, check) and the
        # on-line planner (IK + OMPL + OCP refinement, check); see the module doc
        "prior_reference": reference_summary(prior_ttr),
        "planner": None if not planner_ttr else {
            **reference_summary(planner_ttr),
            "failed_stage": {st: sum(r["stage"] == st for r in planner_ttr)
                             for st in ("ik", "planning", "refinement", "check")},
            "config": {"n_ik_seeds": gen_cfg.n_ik_seeds, "planners": list(gen_cfg.planners),
                       "rrtconnect_time_s": gen_cfg.rrtconnect_time, "optimal_time_s": gen_cfg.optimal_time,
                       "plan_margin_m": gen_cfg.plan_margin}},
    }


def _f(x, spec: str) -> str:
    return "n/a" if x is None else format(x, spec)


def _ms(x):
    return None if x is None else 1e3 * x


def format_table(res: dict) -> str:
    """Prior vs baseline, one row per metric."""
    p, b = res, res["baseline"]
    rows = [
        ("paths", _f(p["n_paths"], "d"), _f(b["n_paths"], "d")),
        ("collision-free rate", _f(p["collision_free_rate"], ".3f"), _f(b["collision_free_rate"], ".3f")),
        ("within-limits rate", _f(p["within_limits_rate"], ".3f"), _f(b["within_limits_rate"], ".3f")),
        ("usable rate", _f(p["usable_rate"], ".3f"), _f(b["usable_rate"], ".3f")),
    ]
    for q in ("p50", "p90"):
        x, y = p["final_pose_error_m"][q], b["final_pose_error_m"][q]
        rows.append((f"final tip error {q} [mm]", _f(None if x is None else 1e3 * x, ".1f"),
                     _f(None if y is None else 1e3 * y, ".1f")))
    for h in p["modes_per_hole"]:
        rows.append((f"modes {h}", str(p["modes_per_hole"][h]), str(b["modes_per_hole"][h])))
    for bk in p["latency_ms"]:
        for q in ("p50", "p99"):
            rows.append((f"latency {bk} {q} [ms]", _f(p["latency_ms"][bk][q], ".2f"), _f(b["latency_ms"][bk][q], ".2f")))
    for s in ("val", "fresh"):
        ps, bs = p["by_source"][s], b["by_source"][s]
        if ps is not None:
            rows.append((f"{s}: collision-free", _f(ps["collision_free_rate"], ".3f"), _f(bs["collision_free_rate"], ".3f")))
            rows.append((f"{s}: usable", _f(ps["usable_rate"], ".3f"), _f(bs["usable_rate"], ".3f")))
    pr, pl = res.get("prior_reference"), res.get("planner")
    if pr is not None and pl is not None:
        rows.append(("time to reference: success", _f(pr["success_rate"], ".3f"), _f(pl["success_rate"], ".3f")))
        for qk in ("p50", "p90"):
            rows.append((f"time to reference {qk} [ms]", _f(_ms(pr["time_to_reference_s"][qk]), ".1f"),
                         _f(_ms(pl["time_to_reference_s"][qk]), ".1f")))
    q = res["queries"]
    head = (f"prior eval: {res['checkpoint']} on scene '{res['scene']}': {q['val']} validation + {q['fresh']} fresh "
            f"queries, {res['n_samples']} samples x {res['steps']} DDIM steps (guidance {res['guidance']:g}); "
            f"validation: {q['val_note']}")
    w = max(len(r[0]) for r in rows)
    lines = [head, f"{'metric':<{w}}  {'prior':>10}  {'baseline':>10}", "-" * (w + 24)]
    lines += [f"{a:<{w}}  {x:>10}  {y:>10}" for a, x, y in rows]
    if res.get("cpu_load_1min") is not None:
        lines.append(f"latencies measured at a 1-minute CPU load average of {res['cpu_load_1min']:.2f}")
    if pl is not None:
        lines.append(f"time to reference: on {pl['n_queries']} queries, the prior (sample, refine, check) in the prior "
                     "column, the on-line planner (IK + OMPL + OCP refinement, check) in the baseline column; "
                     f"planner failures by stage {pl['failed_stage']}")
    lines.append(f"baseline: straight joint interpolation to solve_ik from the start "
                 f"(converged on {res['baseline_ik_converged_rate']:.0%} of the queries); its batch-8 latency is n/a "
                 "(one deterministic candidate per query)")
    return "\n".join(lines)
