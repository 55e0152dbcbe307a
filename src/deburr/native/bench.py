"""Benchmark: one MPC-like solve (3D soft contact, 15 nodes, dt 0.02 s, 3 SQP iterations, contact active,
pressing at 30 N with the deburring weights) with the native and the Python backend, and one problem
calc + calcDiff. Prints p50 / p99 of each. Run: ``python -m deburr.native.bench [--python-solves N]``."""

from __future__ import annotations

import argparse
import time

import numpy as np

from deburr.models.robot import Q_HOME, build_robot
from deburr.ocp.builder import OCPConfig, build_ocp
from deburr.ocp.phases import DEBURRING


def _ocp(robot, backend: str, max_qp_iters: int):
    cfg = OCPConfig(contact="3d", dt=0.02, n_nodes=15, weights=DEBURRING, max_sqp_iters=3,
                    max_qp_iters=max_qp_iters, backend=backend)
    x0 = np.concatenate([Q_HOME, np.zeros(7), np.zeros(3)])
    ocp = build_ocp(robot, None, cfg, x0)
    tip = robot.tip_pose(Q_HOME)
    ocp.dyn.set_contact_active(True)
    ocp.set_anchor(tip.translation + np.array([0.0, 0.0, -0.01]))
    ocp.set_references(p_ref=tip.translation, R_ref=tip.rotation, f_ref=30.0, n=[0.0, 0.0, 1.0])
    return ocp, x0


def run(robot, backend: str, max_qp_iters: int, solves: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    ocp, x0 = _ocp(robot, backend, max_qp_iters)
    res = ocp.solve(x0)  # cold start once, then time warm-started solves from perturbed states
    times, cd = [], []
    for _ in range(solves):
        x = res.xs[1].copy()
        x[:7] += rng.normal(0, 1e-4, 7)
        xs, us = ocp.shift_warm_start(res)
        res = ocp.solve(x, xs, us)
        times.append(res.time_ms)
    for _ in range(max(10, solves // 5)):
        cd.append(ocp.calc_diff_time_ms(res.xs, res.us, repeats=1))
    t, c = np.array(times), np.array(cd)
    return {"backend": ocp.backend, "max_qp_iters": max_qp_iters, "solves": solves,
            "solve_p50_ms": float(np.percentile(t, 50)), "solve_p99_ms": float(np.percentile(t, 99)),
            "calc_diff_p50_ms": float(np.percentile(c, 50)), "qp_iters_last": res.qp_iters, "kkt_last": res.kkt}


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--native-solves", type=int, default=400)
    ap.add_argument("--python-solves", type=int, default=40)
    args = ap.parse_args(argv)
    robot = build_robot()
    rows = []
    for qp in (150, 25):
        for backend, n in (("native", args.native_solves), ("python", args.python_solves)):
            row = run(robot, backend, qp, n)
            rows.append(row)
            print(f"{row['backend']:>6}  max_qp_iters={qp:<3}  solve p50 {row['solve_p50_ms']:7.2f} ms  "
                  f"p99 {row['solve_p99_ms']:7.2f} ms  calc+calcDiff p50 {row['calc_diff_p50_ms']:6.3f} ms  "
                  f"(qp_iters {row['qp_iters_last']}, KKT {row['kkt_last']:.1e}, n={n})")
        py = [r for r in rows if r["max_qp_iters"] == qp]
        if len(py) == 2 and py[0]["solve_p50_ms"] > 0:
            print(f"        python / native solve p50 ratio: {py[1]['solve_p50_ms'] / py[0]['solve_p50_ms']:.1f}x")
    return rows


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"benchmark took {time.perf_counter() - t0:.1f} s")
