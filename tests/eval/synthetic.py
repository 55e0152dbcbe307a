"""Synthetic run logs built numerically (no simulator) with known metric values."""
from __future__ import annotations

import numpy as np

from deburr.eval.runlog import NO_HOLE, Phase, RunLogRecorder

F_REF = 30.0  # [N]
DT = 1e-3  # [s]


def single_hole_log(amp_err: float = 2.0, freq_hz: float = 1.0, t_deburr: float = 2.0,
                    t_other: float = 0.5, cone_violation_s: float = 0.0,
                    axis=(0.0, 0.0, 1.0), center=(0.52, 0.0, 0.0), mpc_rate_hz: float = 200.0,
                    solve_ms: float | np.ndarray = 1.0, slip_at: float | None = None,
                    collision_at: float | None = None, contact: str = "3d",
                    obstacle: bool = False, scenario: int = 1, hole_index: int = 0,
                    rec: RunLogRecorder | None = None, t0: float = 0.0,
                    meas_minus_true: float = 0.0, wall_pair: bool = False):
    """Phases: trajectory (t_other), insertion (t_other), deburring (t_deburr: two passes of
    half of it, 7.5 and 15 deg, as the run meta says), retract.

    With ``wall_pair`` the MPC constrains one pair ("link5", "wall"), margin 10 mm, whose logged
    distance is 20 mm, 6 mm during deburring.

    In the deburring phase the measured normal force is F_REF + amp_err*sin(2 pi f t) (RMSE
    amp_err/sqrt(2) over whole periods), the true one is the measured one minus
    ``meas_minus_true``. The tangential force is 0.3*normal (inside the cone, mu = 0.6) except for
    the first ``cone_violation_s`` seconds of deburring, where it is 0.9*normal (outside).
    """
    n = np.asarray(axis, float) / np.linalg.norm(axis)
    tang = np.cross(n, [1.0, 0.0, 0.0])
    if np.linalg.norm(tang) < 1e-6:
        tang = np.cross(n, [0.0, 1.0, 0.0])
    tang /= np.linalg.norm(tang)
    c = np.asarray(center, float)
    segments = [(Phase.TRAJECTORY, t_other), (Phase.INSERTION, t_other),
                (Phase.DEBURRING, t_deburr), (Phase.RETRACT, t_other)]
    own = rec is None
    rec = rec or RunLogRecorder(capacity_steps=64, capacity_solves=8)
    t = t0
    z7 = np.zeros(7)
    period = 1.0 / mpc_rate_hz
    next_solve = t0
    k = 0
    for phase, dur in segments:
        for i in range(int(round(dur / DT))):
            tl = i * DT  # time in phase
            if phase == Phase.DEBURRING:
                fn = F_REF + amp_err * np.sin(2 * np.pi * freq_hz * tl)
                ratio = 0.9 if tl < cone_violation_s - 1e-12 else 0.3
                ang = 2 * np.pi * 0.2 * tl
                r = 0.003
                u = tang * np.cos(ang) + np.cross(n, tang) * np.sin(ang)
                p = c + r * u
                f_ref = F_REF
            else:
                fn, ratio, p, f_ref = 0.0, 0.0, c + 0.05 * n, 0.0
            f = fn * n + ratio * fn * tang
            rec.step(t, z7, z7, z7, p, f - meas_minus_true * n, f, p, f_ref, int(phase),
                     hole_index, clearance=0.05 - 0.01 * (phase == Phase.DEBURRING),
                     other_collision=collision_at is not None and abs(t - collision_at) < DT / 2,
                     tip_in_hole=phase in (Phase.INSERTION, Phase.DEBURRING),
                     slip=slip_at is not None and t >= slip_at, q_ref=z7,
                     pair_clearance=[0.02 - 0.014 * (phase == Phase.DEBURRING)] if wall_pair else None)
            if t >= next_solve - 1e-12:
                ms = solve_ms if np.isscalar(solve_ms) else solve_ms[k % len(solve_ms)]
                rec.solve(t, float(ms), 3, 25, deadline_miss=float(ms) > 1000 * period,
                          fallback=False)
                k += 1
                next_solve += period
            t += DT
    holes = [{"name": f"hole{hole_index + 1}", "center": c.tolist(), "axis": n.tolist()}]
    b = np.cumsum([t0, t_other, 0.0, t_other, t_deburr, t_other])  # phase starts (no pre-contact), end
    meta = {"scenario": scenario, "condition": f"{contact}-{'wall' if obstacle else 'free'}",
            "contact": contact, "obstacle": obstacle, "holes": holes, "mu": 0.6,
            "mpc_rate_hz": mpc_rate_hz, "passes_completed": [True],
            "phase_bounds_s": [b.tolist()], "tilts_deg": [7.5, 15.0], "pass_duration_s": t_deburr / 2,
            "duration_full_s": float(b[-1]), "duration_requested_s": float(b[-1]), "truncated": False}
    if wall_pair:
        meta.update(collision_pairs=[["link5", "wall"]], collision_eps=0.01)
    if own:
        return rec.finish(meta)
    return rec, t, meta


def multi_hole_log(amps=(1.0, 2.0, 3.0), w_f=(10.0, 6.0, 19.0), passes=(True, True, False),
                   scenario: int = 2):
    """Several holes in one run, hole i with sine error amplitude amps[i]; a 0.2 s gap with no
    hole between holes. meta holes carry force_manipulability = w_f[i]."""
    rec = RunLogRecorder(capacity_steps=64, capacity_solves=8)
    t = 0.0
    holes, bounds = [], []
    z7 = np.zeros(7)
    for i, a in enumerate(amps):
        rec, t, meta = single_hole_log(amp_err=a, rec=rec, t0=t, hole_index=i,
                                       center=(0.5 + 0.1 * i, 0.1, 0.0), t_deburr=1.0,
                                       t_other=0.3)
        h = meta["holes"][0]
        h["force_manipulability"] = w_f[i]
        holes.append(h)
        bounds.append(meta["phase_bounds_s"][0])
        for _ in range(200):
            rec.step(t, z7, z7, z7, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), 0.0,
                     int(Phase.TRAJECTORY), NO_HOLE)
            t += DT
    meta.update(holes=holes, passes_completed=list(passes), scenario=scenario, phase_bounds_s=bounds,
                duration_full_s=t, duration_requested_s=t)
    return rec.finish(meta)
