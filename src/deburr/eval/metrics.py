"""Metrics of a :class:`~deburr.eval.runlog.RunLog`: force tracking, friction cone, slip,
clearance, MPC timing, actuator limits.

Sign convention (see :mod:`deburr.eval.runlog`): ``lambda`` is the force of the environment on the
robot, world frame; with the hole axis ``n`` the normal force is ``lambda_par = n @ lambda``
(positive when pressing) and the tangential force is ``lambda_perp = (I - n n^T) lambda``. The
friction-cone condition is ``|lambda_perp| <= mu * lambda_par``, mu the world's friction coefficient
recorded in the run meta (``meta["mu"]``). The force metrics come twice: on the measured force (F/T
sensor, filtered, what the controller sees) and on the simulator's true contact force (``*_true``).

Every value returned is a plain ``float``/``int``/``bool`` (or a dict of them); an undefined value
(no deburring sample, no clearance computed) is ``nan`` and is written as ``null`` in JSON.
"""
from __future__ import annotations

import numpy as np

from deburr.eval.runlog import NO_HOLE, Phase, RunLog
from deburr.models.robot import TORQUE_LIMIT, TORQUE_RATE_LIMIT, VELOCITY_LIMIT

# keys of hole_metrics(), always present
HOLE_METRIC_KEYS = (
    "normal_force_rmse_N",
    "normal_force_rmse_true_N",
    "tangential_to_normal_max",
    "friction_cone_violation_s",
    "tangential_to_normal_max_true",
    "friction_cone_violation_true_s",
    "slip",
    "collision",
    "min_clearance_m",
    "seated_fraction",
    "success",
    "reflex_stop_s",
    "mpc_solve_ms",
    "deadline_misses",
    "fallbacks",
    "limit_violations",
    "approach_tracking_error_rad",
    "joint_speed_max_ratio",
)
SOLVE_PERCENTILE_KEYS = ("p50", "p90", "p99", "max")
# extra keys by scenario
SCENARIO_EXTRA_KEYS = {2: ("force_manipulability",), 3: ("time_to_reach_s",)}

# Version of the layout of metrics.json (top-level key ``schema_version``); raised when a key changes meaning.
METRICS_SCHEMA_VERSION = 1
MU_DEFAULT = 0.6  # friction coefficient of the paper [-], used only when the run meta records none
MIN_NORMAL_FOR_RATIO_N = 1.0  # [N] tangential/normal ratio only where lambda_par exceeds this


def force_manipulability(J: np.ndarray) -> float:
    """Force manipulability w_f = 1 / sqrt(det(J J^T)) of a (linear) Jacobian ``J`` (m, n)."""
    J = np.asarray(J, dtype=float)
    if J.ndim != 2 or J.shape[0] > J.shape[1]:
        raise ValueError(f"force_manipulability: J must be (m, n) with m <= n, got {J.shape}")
    det = float(np.linalg.det(J @ J.T))
    if det <= 0.0:
        return float("inf")
    return float(1.0 / np.sqrt(det))


def axis_mobility(J: np.ndarray, n: np.ndarray) -> float:
    """Tip mobility along the unit axis ``n`` of a linear Jacobian ``J`` (3, n):
    m_n = 1 / sqrt(n^T (J J^T)^-1 n) [m/rad], larger = better (0 when J J^T is singular).

    The radius along ``n`` of the velocity ellipsoid {J qdot : |qdot| <= 1}: the tip speed along the
    axis per unit joint speed when the tip moves along the axis only (the minimum-norm joint velocity
    for a tip velocity v n is J^+ n v, of norm |v| / m_n). Seated in a countersink, the tip may move
    only along the hole axis, and the normal force is regulated by that motion into the compliant
    contact, so m_n is the posture's force authority along the axis. It is the directional
    counterpart of :func:`force_manipulability`, which is the volume of the whole force ellipsoid
    (w_f = 1 / (s1 s2 s3) over the singular values of J) and says nothing about which direction is
    poor: near the reach limit the poor direction is the arm's extension, about the hole axis of a
    far hole facing the robot."""
    J = np.asarray(J, dtype=float)
    n = np.asarray(n, dtype=float)
    if J.ndim != 2 or J.shape[0] > J.shape[1] or n.shape != (J.shape[0],):
        raise ValueError(f"axis_mobility: J must be (m, n) with m <= n and the axis (m,), got {J.shape}, {n.shape}")
    n = n / np.linalg.norm(n)
    try:
        x = np.linalg.solve(J @ J.T, n)
    except np.linalg.LinAlgError:
        return 0.0
    nx = float(n @ x)
    return float(1.0 / np.sqrt(nx)) if np.isfinite(nx) and nx > 0.0 else 0.0


def normal_tangential(force: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split forces (N, 3) on axis ``n`` (3,): returns (lambda_par (N,), |lambda_perp| (N,))."""
    force = np.asarray(force, dtype=float)
    n = np.asarray(n, dtype=float)
    n = n / np.linalg.norm(n)
    par = force @ n  # (N,)
    perp = force - par[:, None] * n[None, :]  # (N, 3)
    return par, np.linalg.norm(perp, axis=1)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def _limits(log: RunLog) -> tuple[np.ndarray, float, np.ndarray]:
    """Torque [Nm], torque-rate [Nm/s] and velocity [rad/s] limits: meta overrides, else Panda."""
    m = log.meta
    tau = np.asarray(m.get("torque_limit", TORQUE_LIMIT), dtype=float)
    rate = float(m.get("torque_rate_limit", TORQUE_RATE_LIMIT))
    vel = np.asarray(m.get("velocity_limit", VELOCITY_LIMIT), dtype=float)
    return tau, rate, vel


def limit_violations(log: RunLog, mask: np.ndarray | None = None) -> dict:
    """The loop's own counters (run totals) beside a recount from the logged samples in ``mask``.

    ``*_samples`` keys count physics steps whose logged value breaks a Panda limit: |tau| above
    the torque limit (1e-9 tolerance, so a command clipped exactly to the limit is not counted),
    |dtau/dt| between consecutive steps above the torque-rate limit, |v| above the velocity limit.
    """
    tau_lim, rate_lim, vel_lim = _limits(log)
    if mask is None:
        mask = np.ones(log.n_steps, dtype=bool)
    out = {k: int(v) for k, v in log.limit_counters.items()}
    tol = 1e-9
    out["tau_over_limit_samples"] = int(np.any(np.abs(log.tau[mask]) > tau_lim + tol, axis=1).sum())
    out["v_over_limit_samples"] = int(np.any(np.abs(log.v[mask]) > vel_lim + tol, axis=1).sum())
    if log.n_steps >= 2:
        dt = np.diff(log.t)[:, None]  # (N-1, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            rate = np.abs(np.diff(log.tau, axis=0)) / dt  # (N-1, 7)
        over = np.any(rate > rate_lim * (1 + 1e-9), axis=1)
        out["tau_rate_over_limit_samples"] = int((over & mask[1:]).sum())
    else:
        out["tau_rate_over_limit_samples"] = 0
    return out


def _solve_mask(log: RunLog, step_mask: np.ndarray) -> np.ndarray:
    """Solves whose time falls on a step inside ``step_mask`` (the last step at or before it)."""
    if log.n_solves == 0 or log.n_steps == 0:
        return np.zeros(log.n_solves, dtype=bool)
    idx = np.searchsorted(log.t, log.solve_t, side="right") - 1
    idx = np.clip(idx, 0, log.n_steps - 1)
    return step_mask[idx]


def percentiles(x, qs: tuple[int, ...] = (50, 90, 99), with_max: bool = True) -> dict:
    """``{"p50": ..., "p90": ..., "p99": ..., "max": ...}`` of the finite values of ``x`` (nan when there is none).
    The one percentile summary of the project (metrics, benchmarks, the prior's evaluation)."""
    a = np.asarray(x, dtype=float).reshape(-1)
    a = a[np.isfinite(a)]
    keys = [f"p{q}" for q in qs] + (["max"] if with_max else [])
    if a.size == 0:
        return {k: float("nan") for k in keys}
    vals = list(np.percentile(a, qs)) + ([a.max()] if with_max else [])
    return {k: float(v) for k, v in zip(keys, vals)}


def solve_percentiles(solve_ms: np.ndarray) -> dict:
    """{p50, p90, p99, max} of solve times [ms] (nan when there is none)."""
    return percentiles(solve_ms)


def _first_time(log: RunLog, mask: np.ndarray) -> float:
    i = np.flatnonzero(mask)
    return float(log.t[i[0]]) if i.size else float("nan")


def time_to_reach(log: RunLog, hole_index: int) -> float:
    """Time [s] from the first trajectory-following step of the hole to its first insertion step.

    ``meta["holes"][i]["time_to_reach_s"]`` wins when the loop wrote it."""
    hole = log.holes[hole_index] if hole_index < len(log.holes) else {}
    if "time_to_reach_s" in hole and hole["time_to_reach_s"] is not None:
        return float(hole["time_to_reach_s"])
    h = log.hole_index == hole_index
    t0 = _first_time(log, h & (log.phase == Phase.TRAJECTORY))
    t1 = _first_time(log, h & (log.phase == Phase.INSERTION))
    return t1 - t0


def approach_tracking_error(log: RunLog, mask: np.ndarray) -> dict:
    """{p50, p99} [rad] of the joint-space distance ||q - q_ref|| over the TRAJECTORY-phase steps in
    ``mask`` (the approach, where the MPC follows the joint reference); nan when the log carries
    no q_ref or there is no such step."""
    m = mask & (log.phase == Phase.TRAJECTORY)
    m &= np.all(np.isfinite(log.q_ref), axis=1)
    if not m.any():
        return {"p50": float("nan"), "p99": float("nan")}
    e = np.linalg.norm(log.q[m] - log.q_ref[m], axis=1)
    p = np.percentile(e, [50, 99])
    return {"p50": float(p[0]), "p99": float(p[1])}


def joint_speed_max_ratio(log: RunLog, mask: np.ndarray) -> float:
    """max over the steps in ``mask`` and the joints of |v| / velocity limit [-] (> 1: over a limit)."""
    if not mask.any():
        return float("nan")
    _, _, vel = _limits(log)
    return float(np.max(np.abs(log.v[mask]) / vel))


def hole_metrics(log: RunLog, hole_index: int, include_unassigned: bool = False) -> dict:
    """Metrics of one hole (keys: :data:`HOLE_METRIC_KEYS`, plus scenario extras).

    Force metrics use the DEBURRING-phase steps of that hole. Slip, collision, clearance, timing
    and limit recounts use every step of that hole (``hole_index == hole_index``), and also the
    steps with no hole (``-1``) when ``include_unassigned`` (used for single-hole runs, so that a
    collision on the way in or out is not missed). ``success`` = the hole's passes completed
    (``meta["passes_completed"][hole_index]``) and no slip, no collision and no velocity-reflex stop
    (``reflex_stop_s``: when the loop's reflex stopped the arm, seconds into the hole's task, or None).
    """
    if not 0 <= hole_index < len(log.holes):
        raise IndexError(f"hole_index {hole_index} outside meta['holes'] ({len(log.holes)} holes)")
    mu = float(log.meta.get("mu", MU_DEFAULT))
    n = log.hole_axis(hole_index)
    in_hole = log.hole_index == hole_index
    window = in_hole | (log.hole_index == NO_HOLE) if include_unassigned else in_hole
    deb = in_hole & (log.phase == Phase.DEBURRING)

    par, tan = normal_tangential(log.force_meas[deb], n)
    par_true, tan_true = normal_tangential(log.force_true[deb], n)
    f_ref = log.f_ref[deb]
    pressing = par > MIN_NORMAL_FOR_RATIO_N
    ratio_max = float(np.max(tan[pressing] / par[pressing])) if pressing.any() else float("nan")
    pressing_true = par_true > MIN_NORMAL_FOR_RATIO_N
    ratio_max_true = (float(np.max(tan_true[pressing_true] / par_true[pressing_true])) if pressing_true.any()
                      else float("nan"))
    cone_violation = tan > mu * par
    cone_violation_true = tan_true > mu * par_true
    dt = log.dt

    clearance = log.clearance[window]
    finite = np.isfinite(clearance)
    slip = bool(np.any(log.slip[window]))
    collision = bool(np.any(log.other_collision[window]))
    passes = log.meta.get("passes_completed", [])
    passes_ok = bool(passes[hole_index]) if hole_index < len(passes) else False
    fractions = log.meta.get("seated_fraction", [])
    # per pass; None for a pass the run never reached (stopped early)
    seated_fraction = ([None if x is None else float(x) for x in fractions[hole_index]]
                       if hole_index < len(fractions) else [])

    reflexes = log.meta.get("reflex_stop_s", [])
    reflex = reflexes[hole_index] if hole_index < len(reflexes) else None  # [s] into the hole's task, or None
    smask = _solve_mask(log, window)
    out = {
        "normal_force_rmse_N": _rms(par - f_ref),
        "normal_force_rmse_true_N": _rms(par_true - f_ref),
        "tangential_to_normal_max": ratio_max,
        "friction_cone_violation_s": float(cone_violation.sum() * dt) if deb.any() else 0.0,
        "tangential_to_normal_max_true": ratio_max_true,
        "friction_cone_violation_true_s": float(cone_violation_true.sum() * dt) if deb.any() else 0.0,
        "slip": slip,
        "collision": collision,
        "min_clearance_m": float(np.min(clearance[finite])) if finite.any() else float("nan"),
        "seated_fraction": seated_fraction,
        "success": bool(passes_ok and not slip and not collision and reflex is None),
        "reflex_stop_s": reflex,
        "mpc_solve_ms": solve_percentiles(log.solve_ms[smask]),
        "deadline_misses": int(log.deadline_miss[smask].sum()),
        "fallbacks": int(log.fallback[smask].sum()),
        "limit_violations": limit_violations(log, window),
        "approach_tracking_error_rad": approach_tracking_error(log, in_hole),
        "joint_speed_max_ratio": joint_speed_max_ratio(log, window),
    }
    if "plan_cone_violations" in log.meta:  # a controller with the friction cone: its plans outside mu_c
        out["plan_cone_violations"] = int(log.meta["plan_cone_violations"])
    scenario = log.meta.get("scenario")
    hole = log.holes[hole_index]
    if scenario == 2 or "force_manipulability" in hole:
        w = hole.get("force_manipulability")
        out["force_manipulability"] = float(w) if w is not None else float("nan")
    if scenario == 3:
        out["time_to_reach_s"] = time_to_reach(log, hole_index)
    for key in ("collision_bodies", "min_clearance_pair", "slip_episodes_s"):  # what the loop recorded
        per_hole = log.meta.get(key, [])
        if hole_index < len(per_hole):
            out[key] = per_hole[hole_index]
    return out


def run_metrics(log: RunLog) -> dict:
    """One hole: :func:`hole_metrics` of it (steps without a hole included).
    Several: ``{"holes": [per-hole dicts], "hole_names": [...], "success_rate": float,
    "collision_unassigned": bool}`` where the last flags a collision on steps with no hole."""
    holes = log.holes
    if len(holes) == 0:
        raise ValueError("run_metrics: meta['holes'] is empty")
    if len(holes) == 1:
        return hole_metrics(log, 0, include_unassigned=True)
    per = [hole_metrics(log, i) for i in range(len(holes))]
    return {
        "holes": per,
        "hole_names": [str(h.get("name", f"hole{i + 1}")) for i, h in enumerate(holes)],
        "success_rate": float(np.mean([m["success"] for m in per])),
        "collision_unassigned": bool(np.any(log.other_collision[log.hole_index == NO_HOLE])),
    }
