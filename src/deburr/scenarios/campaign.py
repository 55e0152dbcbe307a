"""Robustness campaign: N closed-loop trials of Scenario 1 or 2, each in a world drawn at random from
documented ranges, their results gathered in ``campaign.json`` and ``report.html``.

Per trial (``RANGES``; factors apply to the campaign's base configuration, by default the preset):

- contact stiffness of the tip-hole contact (``WorldParams.contact_stiffness``) x0.3-x3, log-uniform;
- Coulomb friction at the tip 0.4-0.8;
- joint viscous damping and dry friction, each one factor x0.5-x2 (log-uniform) for all seven joints;
- workpiece pose error: a shift of up to 3 mm in a random direction and a rotation of up to 2 deg about a
  random axis through the hole centre (Scenario 2: the centroid of the holes); the controller keeps the
  nominal scene;
- F/T sensor: a bias of up to 1 N in a random direction of the sensor frame, noise x1-x3;
- a push of 10-40 N in a random direction on a random link (panda_link1-7) for 0.3 s, at a random time
  of the deburring phase (Scenario 2: of a random hole);
- a 10 ms F/T dropout (the reading is NaN) at a random time of the same deburring phase.

Trial ``i`` draws everything from ``numpy.random.default_rng([seed, i])`` only: a trial id names the same
world in every run, and a campaign resumes by skipping the trials that have a ``result.json``. Each trial
folder holds ``trial.json`` (the drawn parameters, the world perturbation, the command that reruns it),
``config.yaml`` (its resolved run configuration, which ``--config`` takes), the run (``run/``) and
``result.json``. ``deburr campaign --rerun DIR/trial_0007`` runs one trial again from those files.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
import traceback
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from deburr.eval.metrics import run_metrics
from deburr.eval.runlog import RunLog, to_jsonable
from deburr.models.errors import ConfigError
from deburr.planning.pool import run_tasks
from deburr.scenarios.config import RunConfig
from deburr.scenarios.manifest import utc_now, write_manifest
from deburr.scenarios.perturb import WorldPerturbation

CAMPAIGN_META = "campaign_meta.json"
TRIAL_FMT = "trial_{:04d}"
PUSH_BODIES = tuple(f"panda_link{i}" for i in range(1, 8))
# name: (low, high, how it is drawn)
RANGES = {
    "contact_stiffness_factor": (0.3, 3.0, "log-uniform, x WorldParams.contact_stiffness"),
    "friction": (0.4, 0.8, "uniform"),
    "joint_damping_factor": (0.5, 2.0, "log-uniform, x WorldParams.joint_damping (all joints)"),
    "joint_friction_factor": (0.5, 2.0, "log-uniform, x WorldParams.joint_frictionloss (all joints)"),
    "pose_shift_mm": (0.0, 3.0, "uniform magnitude, random direction"),
    "pose_rot_deg": (0.0, 2.0, "uniform angle, random axis through the pivot"),
    "force_bias_N": (0.0, 1.0, "uniform magnitude, random direction of the sensor frame"),
    "force_noise_factor": (1.0, 3.0, "uniform, x SensorNoise.force_std and torque_std"),
    "push_N": (10.0, 40.0, "uniform magnitude, random direction, random link, 0.3 s in the deburring phase"),
    "push_at": (0.0, 1.0, "uniform fraction of the deburring phase"),
    "dropout_at": (0.0, 1.0, "uniform fraction of the deburring phase, 10 ms of NaN F/T readings"),
}
VARIED = ("contact_stiffness_factor", "friction", "joint_damping_factor", "joint_friction_factor", "pose_shift_mm",
          "pose_rot_deg", "force_bias_N", "force_noise_factor", "push_N")
PUSH_DURATION_S = 0.3
DROPOUT_S = 0.01


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def _draw(rng, name: str) -> float:
    lo, hi, how = RANGES[name]
    if how.startswith("log-uniform"):
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    return float(rng.uniform(lo, hi))


def draw_trial(base: RunConfig, seed: int, index: int, n_holes: int = 1) -> dict:
    """The drawn world of trial ``index``: ``params`` (the scalars varied), ``config`` (its resolved
    RunConfig as plain data) and ``perturbation`` (a :class:`WorldPerturbation` as plain data)."""
    rng = np.random.default_rng([seed, index])
    p = {name: _draw(rng, name) for name in RANGES}
    shift = 1e-3 * p["pose_shift_mm"] * _unit(rng)
    rotvec = p["pose_rot_deg"] * _unit(rng)
    bias = p["force_bias_N"] * _unit(rng)
    push_dir = _unit(rng)
    body = PUSH_BODIES[int(rng.integers(len(PUSH_BODIES)))]
    hole = int(rng.integers(n_holes))
    world_seed = int(rng.integers(2 ** 31))
    w, s = base.world, base.sensor
    overrides = {
        "world": {"contact_stiffness": w.contact_stiffness * p["contact_stiffness_factor"], "friction": p["friction"],
                  "joint_damping": [x * p["joint_damping_factor"] for x in w.joint_damping],
                  "joint_frictionloss": [x * p["joint_friction_factor"] for x in w.joint_frictionloss]},
        "sensor": {"force_bias": [float(b) + float(x) for b, x in zip(s.force_bias, bias)],
                   "force_std": [x * p["force_noise_factor"] for x in s.force_std],
                   "torque_std": [x * p["force_noise_factor"] for x in s.torque_std]},
        "seed": world_seed,
    }
    config = base.with_overrides(overrides, f"campaign trial {index}")
    pert = WorldPerturbation(shift_m=tuple(shift), rotvec_deg=tuple(rotvec), push_body=body,
                             push_force_N=tuple(p["push_N"] * push_dir), push_at=p["push_at"],
                             push_duration_s=PUSH_DURATION_S, dropout_at=p["dropout_at"], dropout_s=DROPOUT_S,
                             hole=hole)
    params = {**p, "push_body": body, "push_hole": hole, "world_seed": world_seed}
    return {"params": params, "config": config.to_dict(), "perturbation": pert.to_dict()}


def base_config(scenario: int, mpc: str | None = None, config_file: str | None = None,
                solve_timing: str | None = None) -> RunConfig:
    """The configuration the trials vary: the scenario's preset (Scenario 2: ``mpc`` "paper" or "scenario1"),
    then ``config_file``, then ``solve_timing``."""
    preset = "scenario1" if scenario == 1 or mpc == "scenario1" else "scenario2"
    cfg = RunConfig.preset(preset)
    if config_file:
        cfg = cfg.with_file(config_file)
    if solve_timing is not None:
        cfg = replace(cfg, mpc=replace(cfg.mpc, solve_timing=solve_timing))
    return cfg


def rerun_command(trial_dir: str | Path) -> str:
    return f"deburr campaign --rerun {trial_dir}"


# ---------------------------------------------------------------------------------------------
# one trial (runs in a worker process)


def _config_from(d: dict) -> RunConfig:
    return RunConfig().with_overrides(d, "trial configuration")


def trial_metrics(scenario: int, m: dict) -> dict:
    """The row of one trial from its run's metrics (Scenario 2: all holes together)."""
    holes = m["holes"] if "holes" in m else [m]
    rmse = [h["normal_force_rmse_N"] for h in holes]
    finite = [x for x in rmse if x is not None and np.isfinite(x)]
    lim = {}
    for h in holes:
        for k, v in h["limit_violations"].items():
            lim[k] = lim.get(k, 0) + int(v)
    clear = [h["min_clearance_m"] for h in holes if h["min_clearance_m"] is not None
             and np.isfinite(h["min_clearance_m"])]
    ratio = [h["tangential_to_normal_max"] for h in holes if h["tangential_to_normal_max"] is not None
             and np.isfinite(h["tangential_to_normal_max"])]
    return {
        "success": all(bool(h["success"]) for h in holes),
        "holes_succeeded": int(sum(bool(h["success"]) for h in holes)),
        "normal_force_rmse_N": float(np.sqrt(np.mean(np.square(finite)))) if finite else None,
        "normal_force_rmse_true_N": _rms_or_none([h["normal_force_rmse_true_N"] for h in holes]),
        "tangential_to_normal_max": max(ratio) if ratio else None,
        "slip": any(bool(h["slip"]) for h in holes),
        "collision": any(bool(h["collision"]) for h in holes),
        "reflex_stop": any(h.get("reflex_stop_s") is not None for h in holes),  # the velocity reflex stopped the arm
        "min_clearance_m": min(clear) if clear else None,
        "deadline_misses": int(sum(h["deadline_misses"] for h in holes)),
        "fallbacks": int(sum(h["fallbacks"] for h in holes)),
        "limit_violations": lim,
        "commands_beyond_limits": int(lim.get("tau_over_limit_samples", 0) + lim.get("tau_rate_over_limit_samples", 0)
                                      + lim.get("v_over_limit_samples", 0)),
        "solve_ms_p50": holes[0]["mpc_solve_ms"]["p50"],
        "solve_ms_p99": max((h["mpc_solve_ms"]["p99"] or 0.0) for h in holes),
    }


def _rms_or_none(xs):
    f = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.sqrt(np.mean(np.square(f)))) if f else None


def run_trial(spec: dict) -> dict:
    """Run one trial into ``spec["dir"]``; returns its result row (also written as ``result.json`` unless
    ``spec["write_result"]`` is false). Never raises for a failed run: the row says ``status: error``."""
    from deburr.scenarios.scenario1 import Condition, run_condition
    from deburr.scenarios.scenario2 import run_scenario2

    tdir = Path(spec["dir"])
    run_dir = Path(spec.get("run_dir") or tdir / "run")
    t0 = time.perf_counter()
    row = {"trial": spec["trial"], "params": spec["params"], "rerun": rerun_command(tdir)}
    try:
        config = _config_from(spec["config"])
        pert = WorldPerturbation.from_dict(spec["perturbation"])
        if spec["scenario"] == 1:
            run_condition(Condition("3d", True), run_dir, config=config, scene=spec.get("scene") or "scenario1",
                          video=spec.get("video", False), progress=spec.get("progress", False),
                          duration=spec.get("duration"), perturbation=pert)
        else:
            run_scenario2(run_dir.parent, scene=spec.get("scene") or "workpiece", config=config,
                          video=spec.get("video", False), progress=spec.get("progress", False),
                          duration=spec.get("duration"), perturbation=pert, report=False,
                          holes=spec.get("holes"))
        log = RunLog.load(run_dir if spec["scenario"] == 1 else run_dir.parent / "run")
        row.update(status="ok", error=None, **trial_metrics(spec["scenario"], run_metrics(log)))
        row["nonfinite_torques"] = int(np.count_nonzero(~np.isfinite(log.tau)))
        row["ft_dropped_readings"] = int(log.meta.get("ft_dropped_readings", 0))
        row["disturbances"] = log.meta.get("disturbances", [])
        row["sensor_dropouts"] = log.meta.get("sensor_dropouts", [])
        row["simulated_s"] = float(log.t[-1] + log.dt) if log.n_steps else 0.0
        # a run shortened with --duration may stop before the push or the dropout
        row["push_applied"] = any(d["t_start"] < row["simulated_s"] for d in row["disturbances"])
        row["dropout_applied"] = row["ft_dropped_readings"] > 0
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # noqa: BLE001 - a trial that breaks is a result of the campaign, not its end
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        row.update(status="error", error=f"{type(exc).__name__}: {msg}", success=False,
                   nonfinite_torques=int("non-finite torque" in msg))
        (tdir / "error.txt").write_text(traceback.format_exc())
    row["wall_s"] = time.perf_counter() - t0
    row = to_jsonable(row)
    if spec.get("write_result", True):
        _atomic_json(tdir / "result.json", row)
    return row


def _atomic_json(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(to_jsonable(obj), indent=1))
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------------
# the campaign


def wilson(k: int, n: int, z: float = 1.959964) -> list[float | None]:
    """Wilson score interval of a proportion k / n (95 % by default)."""
    if n == 0:
        return [None, None]
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return [max(0.0, centre - half), min(1.0, centre + half)]


def survived(row: dict) -> bool:
    """No error, no slip, no collision, no reflex stop within the simulated time (a shortened run cannot complete its
    passes, so its ``success`` is false whatever happened; this is what it can show)."""
    return (row.get("status") == "ok" and not row.get("slip") and not row.get("collision")
            and not row.get("reflex_stop"))


def failure_rank(row: dict) -> tuple:
    """Sort key of a failed trial, worst first: errors, collisions, slips, then the force RMSE."""
    rmse = row.get("normal_force_rmse_N")
    return (row.get("status") != "error", not row.get("collision"), not row.get("slip"),
            -(rmse if rmse is not None else float("inf")))


def summarise(rows: list[dict], meta: dict, interrupted: bool = False) -> dict:
    rows = sorted(rows, key=lambda r: r["trial"])
    n = len(rows)
    ok = [r for r in rows if r.get("status") == "ok"]
    k_success = sum(bool(r.get("success")) for r in rows)
    k_surv = sum(survived(r) for r in rows)
    rmse = [r["normal_force_rmse_N"] for r in ok if r.get("normal_force_rmse_N") is not None]
    lim_total: dict[str, int] = {}
    for r in ok:
        for key, v in (r.get("limit_violations") or {}).items():
            lim_total[key] = lim_total.get(key, 0) + int(v)
    failures = sorted([r for r in rows if not r.get("success")], key=failure_rank)
    return to_jsonable({
        "schema_version": 1,
        **meta,
        "interrupted": interrupted,
        "n_requested": meta.get("n"),
        "n_trials": n,
        "n_errors": n - len(ok),
        "success_rate": k_success / n if n else None,
        "success_rate_ci95": wilson(k_success, n),
        "successes": k_success,
        "survival_rate": k_surv / n if n else None,
        "survival_rate_ci95": wilson(k_surv, n),
        "survivals": k_surv,
        "normal_force_rmse_N": _pct(rmse),
        "normal_force_rmse_true_N": _pct([r["normal_force_rmse_true_N"] for r in ok
                                          if r.get("normal_force_rmse_true_N") is not None]),
        "slips": sum(bool(r.get("slip")) for r in ok),
        "collisions": sum(bool(r.get("collision")) for r in ok),
        "reflex_stops": sum(bool(r.get("reflex_stop")) for r in ok),
        "deadline_misses": {"total": sum(r.get("deadline_misses", 0) for r in ok),
                            "trials_with_any": sum(r.get("deadline_misses", 0) > 0 for r in ok)},
        "fallbacks": {"total": sum(r.get("fallbacks", 0) for r in ok),
                      "trials_with_any": sum(r.get("fallbacks", 0) > 0 for r in ok)},
        "nonfinite_torques": sum(r.get("nonfinite_torques", 0) for r in rows),
        "commands_beyond_limits": {"total": sum(r.get("commands_beyond_limits", 0) for r in ok),
                                   "trials_with_any": sum(r.get("commands_beyond_limits", 0) > 0 for r in ok),
                                   "by_kind": lim_total},
        "ft_dropped_readings": sum(r.get("ft_dropped_readings", 0) for r in ok),
        "trial_wall_s": _pct([r["wall_s"] for r in rows if r.get("wall_s") is not None]),
        "failures": [{"trial": r["trial"], "status": r.get("status"), "error": r.get("error"),
                      "slip": r.get("slip"), "collision": r.get("collision"), "reflex_stop": r.get("reflex_stop"),
                      "normal_force_rmse_N": r.get("normal_force_rmse_N"), "params": r["params"], "rerun": r["rerun"]}
                     for r in failures],
        "trials": rows,
    })


def _pct(x) -> dict:
    x = np.asarray([v for v in x if v is not None and np.isfinite(v)], float)
    if not x.size:
        return {"n": 0}
    return {"n": int(x.size), "min": float(x.min()), "p10": float(np.percentile(x, 10)),
            "p50": float(np.percentile(x, 50)), "p90": float(np.percentile(x, 90)), "max": float(x.max()),
            "mean": float(x.mean())}


def _load_rows(out: Path) -> dict[int, dict]:
    rows = {}
    for p in sorted(out.glob("trial_*/result.json")):
        try:
            r = json.loads(p.read_text())
            rows[int(r["trial"])] = r
        except (OSError, ValueError, KeyError):
            continue  # an unreadable result is run again
    return rows


def _check_meta(out: Path, meta: dict) -> None:
    path = out / CAMPAIGN_META
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError):
            raise ConfigError(f"{path} is unreadable; give a new --out or --overwrite") from None
        for key in ("scenario", "seed", "duration", "base_config", "holes"):
            if old.get(key) != meta.get(key):
                raise ConfigError(f"--out '{out}' holds a campaign with {key}={old.get(key)!r}, this one has "
                                  f"{meta.get(key)!r}; give a new --out (or --overwrite) to change it")
    else:
        _atomic_json(path, meta)


def prepare_trial(out: Path, meta: dict, base: RunConfig, index: int, n_holes: int) -> dict:
    """Write the trial's folder (``trial.json``, ``config.yaml``) and return the spec a worker runs."""
    tdir = out / TRIAL_FMT.format(index)
    if tdir.exists():  # an unfinished trial of an interrupted campaign: start it afresh
        shutil.rmtree(tdir)
    tdir.mkdir(parents=True)
    drawn = draw_trial(base, meta["seed"], index, n_holes)
    spec = {"trial": index, "dir": str(tdir), "scenario": meta["scenario"], "duration": meta["duration"],
            "holes": meta.get("holes"), "campaign_seed": meta["seed"], **drawn}
    doc = {**spec, "rerun": rerun_command(tdir), "ranges": {k: list(v) for k, v in RANGES.items()}}
    _atomic_json(tdir / "trial.json", doc)
    (tdir / "config.yaml").write_text(
        f"# run configuration of campaign trial {index} (seed {meta['seed']}); the pose error, push and dropout are\n"
        f"# in trial.json; rerun all of it with: {rerun_command(tdir)}\n" + yaml.safe_dump(drawn["config"],
                                                                                            sort_keys=False))
    return spec


def trial_base(base: RunConfig) -> RunConfig:
    """The campaign's base configuration as its trials run it: "auto" solver threads (Scenario 2's preset) become one
    thread per trial, since trials run side by side on the workers and OpenMP threads on shared cores stalled solves
    for seconds (README, "Solver threads"); each trial's config.yaml and its rerun carry the one thread, whatever the
    number of workers."""
    if base.mpc.solver_threads == 0:
        return replace(base, mpc=replace(base.mpc, solver_threads=1))
    return base


def run_campaign(out: str | Path, scenario: int, n: int, seed: int = 0, workers: int = 1, backend: str = "local",
                 duration: float | None = None, base: RunConfig | None = None, holes: list[int] | None = None,
                 progress: bool = True, ray_address: str | None = None) -> dict:
    """Run (or resume) a campaign of ``n`` trials into ``out``; returns the ``campaign.json`` document."""
    if scenario not in (1, 2):
        raise ConfigError(f"campaign: --scenario must be 1 or 2, got {scenario!r}")
    if not isinstance(n, int) or n < 1:
        raise ConfigError(f"campaign: --n must be an integer >= 1, got {n!r}")
    out = Path(out)
    base = trial_base(base or base_config(scenario))
    started = utc_now()
    n_holes = len(holes) if holes else (1 if scenario == 1 else 5)
    meta = {"scenario": scenario, "seed": int(seed), "duration": duration, "holes": holes,
            "base_config": base.to_dict(), "ranges": {k: list(v) for k, v in RANGES.items()}}
    _check_meta(out, meta)
    rows = {i: r for i, r in _load_rows(out).items() if i < n}
    todo = iter([i for i in range(n) if i not in rows])
    from tqdm import tqdm

    bar = tqdm(total=n, initial=len(rows), desc=f"campaign (scenario {scenario})", unit="trial",
               disable=not progress, dynamic_ncols=True, file=sys.stderr, smoothing=0.0,
               bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} trials [{elapsed}<{remaining}, {rate_fmt}{postfix}]")
    n_fail = sum(not r.get("success") for r in rows.values())

    def on_result(row: dict) -> None:
        nonlocal n_fail
        rows[row["trial"]] = row
        n_fail += not row.get("success")
        bar.update(1)
        bar.set_postfix_str(f"not successful {n_fail}", refresh=False)

    def need() -> int:
        return n - len(rows)

    interrupted = False
    try:
        run_tasks(run_trial, todo, lambda i: prepare_trial(out, meta, base, i, n_holes), workers, need, on_result,
                  backend, ray_address)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    doc = summarise(list(rows.values()), {**meta, "n": n, "workers": workers, "backend": backend}, interrupted)
    _atomic_json(out / "campaign.json", doc)
    write_manifest(out, base, started, extra={"campaign": {"scenario": scenario, "n": n, "seed": seed,
                                                             "duration": duration}, "interrupted": interrupted})
    from deburr.scenarios.campaign_report import write_campaign_report  # it imports this module

    write_campaign_report(out, doc)
    if interrupted:
        raise KeyboardInterrupt
    return doc


def rerun_trial(trial_dir: str | Path, out: str | Path | None = None, video: bool = True,
                progress: bool = True) -> tuple[dict, dict | None]:
    """Run one trial again from its ``trial.json`` (same world, same seed, same push and dropout) into ``out``
    (default ``trial_dir/rerun``); returns (the new row, the recorded row or None)."""
    tdir = Path(trial_dir)
    path = tdir / "trial.json"
    try:
        spec = json.loads(path.read_text())
    except OSError:
        raise ConfigError(f"--rerun '{tdir}': no trial.json there (give a trial folder of a campaign)") from None
    except ValueError:
        raise ConfigError(f"--rerun '{tdir}': trial.json is not valid JSON") from None
    missing = [k for k in ("trial", "scenario", "config", "perturbation", "params") if k not in spec]
    if missing:
        raise ConfigError(f"--rerun '{tdir}': trial.json lacks {missing}")
    out = Path(out) if out is not None else tdir / "rerun"
    spec.update(dir=str(tdir), run_dir=str(out if spec["scenario"] == 1 else out / "run"), video=video,
                progress=progress, write_result=False)
    row = run_trial(spec)
    (out / "result.json").write_text(json.dumps(row, indent=1))
    old = None
    if (tdir / "result.json").is_file():
        old = json.loads((tdir / "result.json").read_text())
    return row, old
