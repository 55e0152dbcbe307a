"""``deburr bench mpc --scaling``: controller step time against the number of collision pairs and of nodes.

For Scenario 1 and Scenario 2 settings (3D contact, exactly three SQP iterations, no solve budget), every
configuration (k robot-scene pairs x N nodes over the preset's horizon) drives :meth:`ForceFeedbackMPC.compute`
over the same replayed deburring steps of the workpiece scene's first hole, interleaved step by step with the
rigid Crocoddyl baseline (:mod:`deburr.bench.baseline`) built with the same nodes, settings and the same k pairs
(signed-distance residual constraints). The pairs are the first k robot-scene pairs of the workpiece scene's
collision model, in its order.

``step_ms`` is the whole step (measurement in, torque plan out: references, weights, warm start, solve, checks;
for the baseline: its per-node references, warm start and solve), ``solve_ms`` the solver call alone. ``paths``
names the controller step paths measured (``native``: the whole step in one native call, the default;
``python``: the per-node Python path); with several, each configuration's paths and its baseline are interleaved
step by step.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from deburr.bench.baseline import RigidBaselineMPC
from deburr.bench.mpc import PATHS, machine_info, mpc_settings, set_threads
from deburr.bench.replay import deburring_pass
from deburr.control.mpc import ForceFeedbackMPC
from deburr.eval.metrics import percentiles
from deburr.models.errors import ConfigError
from deburr.models.geometry import build_collision_model
from deburr.models.robot import build_robot
from deburr.models.scene import load_scene
from deburr.ocp import QP_KERNELS
from deburr.scenarios.config import MPC_PRESETS

PAIRS = (0, 1, 4, 8, 16)
NODES = (10, 15, 30, 50)
SCENE = "workpiece"


def scene_pairs(cm, k: int) -> tuple[tuple[str, str], ...]:
    """The first k (robot geometry, scene solid) pairs of the collision model, by name."""
    gm = cm.geom_model
    names = [(gm.geometryObjects[p.first].name, gm.geometryObjects[p.second].name) for p in gm.collisionPairs]
    if k > len(names):
        raise ConfigError(f"the scene has {len(names)} robot-scene pairs, {k} asked")
    robot = set(cm.robot_geoms)
    return tuple((a, b) if a in robot else (b, a) for a, b in names[:k])


def _summary(step, solve, kkt) -> dict:
    return {"step_ms": percentiles(np.asarray(step)), "solve_ms": percentiles(np.asarray(solve)),
            "kkt_p50": float(np.percentile(kkt, 50)), "steps": int(len(step))}


def run_scaling(steps: int = 100, warmup: int = 10, pairs=PAIRS, nodes=NODES, settings=("scenario1", "scenario2"),
                seed: int = 0, paths=("native",), kernels=("fixed-size",), log=print) -> dict:
    """Run the scaling benchmark; returns the JSON-ready result (``configs``, ``machine``, ``note``). ``kernels``:
    the QP kernels of the controllers (MPCSettings.qp_kernels), each path with each interleaved step by step; the
    rigid baseline runs the first."""
    if steps < 1 or warmup < 0:
        raise ConfigError("--steps must be >= 1 (and the warm-up >= 0)")
    paths = tuple(paths)
    if not paths or any(p not in PATHS for p in paths):
        raise ConfigError(f"--paths must name some of {list(PATHS)}, got {list(paths)}")
    kernels = tuple(kernels)
    if not kernels or any(k not in QP_KERNELS for k in kernels):
        raise ConfigError(f"--qp-kernels must name some of {list(QP_KERNELS)}, got {list(kernels)}")
    combos = [(p, k) for p in paths for k in kernels]
    robot = build_robot()
    scene = load_scene(SCENE)
    cm = build_collision_model(robot, scene)
    n = warmup + steps
    period_max = max(mpc_settings(s).period for s in settings)
    dp = deburring_pass(robot, scene, window_s=n * period_max + 1e-6)
    out = []
    log(f"{'config':<36} {'step p50':>8} {'p99':>7} {'solve p50':>9} {'p99':>7} | {'rigid step p50':>14} {'p99':>7} "
        f"{'ratio p50':>9} {'p99':>6}")
    for sname in settings:
        base_settings = mpc_settings(sname)
        rep = dp.replay(base_settings.period, n, seed=seed)
        for nn in nodes:
            for k in pairs:
                kp = scene_pairs(cm, k)
                st = replace(base_settings, contact="3d", n_nodes=int(nn), collision_pairs=kp)
                mpcs = {}
                for path, kern in combos:
                    mpc = ForceFeedbackMPC(robot, cm if k else None,
                                           replace(st, native_step=path == "native", qp_kernels=kern), rep.q[0])
                    if (mpc._native_step is not None) != (path == "native"):
                        raise RuntimeError(f"the {path} step path is not available (native extension missing?)")
                    mpc.ocp.solver.termination_tolerance = 0.0  # exactly max_sqp_iters
                    set_threads(mpc.ocp.problem, 1)
                    mpcs[(path, kern)] = mpc
                base = RigidBaselineMPC(robot, st.n_nodes, st.dt, st.max_qp_iters, 0.0, max_sqp_iters=st.max_sqp_iters,
                                        q0=rep.q[0], collision_model=cm if k else None, collision_pairs=kp,
                                        qp_kernels=kernels[0])
                base.solver.rho_update_interval = st.rho_update_interval  # the same CSQP settings as the controller
                base.solver.equality_qp_initial_guess = st.equality_qp_initial_guess
                set_threads(base.problem, 1)
                soft_t = {c: ([], [], []) for c in combos}  # step, solve, kkt
                b_step, b_solve, b_kkt = [], [], []
                for i in range(n):
                    t, q, v, f = float(rep.t[i]), rep.q[i], rep.v[i], rep.force_world[i]
                    for path, mpc in mpcs.items():
                        c0 = time.perf_counter()
                        o = mpc.compute(t, q, v, f, dp.task)
                        c1 = time.perf_counter()
                        if o.result is None:
                            raise RuntimeError(f"{sname} N={nn} k={k} {path}: step failed: {o.reason}")
                        if i >= warmup:
                            s_step, s_solve, s_kkt = soft_t[path]
                            s_step.append((c1 - c0) * 1e3)
                            s_solve.append(o.result.time_ms)
                            s_kkt.append(o.result.kkt)
                    x0 = np.concatenate([q, v])
                    c2 = time.perf_counter()
                    base.set_references(t, dp.task)
                    xs_ws, us_ws = base.warm_start(t, x0)
                    b = base.solve(t, x0, xs_ws, us_ws)
                    c3 = time.perf_counter()
                    if i >= warmup:
                        b_step.append((c3 - c2) * 1e3)
                        b_solve.append(b["time_ms"])
                        b_kkt.append(b["kkt"])
                common = {"pairs": int(k), "nodes": int(nn), "settings": sname, "sqp": "fixed3",
                          "max_qp_iters": int(st.max_qp_iters), "rho_update_interval": int(st.rho_update_interval)}
                rigid = {"contact": "rigid", "qp_kernels": kernels[0], **common, **_summary(b_step, b_solve, b_kkt)}
                for path, kern in combos:
                    soft = {"contact": "3d", "path": path, "qp_kernels": kern, **common, **_summary(*soft_t[(path, kern)])}
                    soft["ratio_to_baseline"] = {p: soft["step_ms"][p] / rigid["step_ms"][p] for p in ("p50", "p99")}
                    out.append(soft)
                    label = path if len(kernels) == 1 else f"{path}/{kern}"
                    log(f"{sname}-N{nn}-k{k:<2} {label:<18} {soft['step_ms']['p50']:8.2f} "
                        f"{soft['step_ms']['p99']:7.2f} {soft['solve_ms']['p50']:9.2f} {soft['solve_ms']['p99']:7.2f} | "
                        f"{rigid['step_ms']['p50']:14.2f} {rigid['step_ms']['p99']:7.2f} "
                        f"{soft['ratio_to_baseline']['p50']:9.2f} {soft['ratio_to_baseline']['p99']:6.2f}")
                out.append(rigid)
    return {"configs": out, "machine": machine_info()["text"], "scene": SCENE,
            "paths": list(paths), "qp_kernels": list(kernels),
            "note": "pairs: the first k robot-scene pairs of the scene's collision model; the rigid baseline carries "
                    "the same pairs as signed-distance residual constraints; one thread; exactly 3 SQP iterations; "
                    "each configuration's steps (of every step path) interleaved with its baseline's"}


def plot_scaling(result: dict, path) -> None:
    """Step p50/p99 against pairs (preset nodes) and against nodes (0 pairs), soft-contact vs rigid, as a PNG."""
    import matplotlib  # only the figure needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfgs = result["configs"]
    settings = sorted({c["settings"] for c in cfgs})
    fig, axes = plt.subplots(len(settings), 2, figsize=(10, 3.6 * len(settings)), squeeze=False)
    for r, sname in enumerate(settings):
        preset_n = MPC_PRESETS[sname].n_nodes
        for col, (xkey, fixed_key, fixed) in enumerate((("pairs", "nodes", preset_n), ("nodes", "pairs", 0))):
            ax = axes[r][col]
            kerns = result.get("qp_kernels", ["fixed-size"])
            lines = [("3d", p, kern, ("-" if p == "native" else "-.") if kern == kerns[0] else ":")
                     for p in result.get("paths", ["native"]) for kern in kerns]
            for contact, step_path, kern, style in lines + [("rigid", None, kerns[0], "--")]:
                rows = sorted((c for c in cfgs if c["settings"] == sname and c["contact"] == contact
                               and c.get("path", "native") == (step_path or "native")
                               and c.get("qp_kernels", "fixed-size") == kern and c[fixed_key] == fixed),
                              key=lambda c: c[xkey])
                if not rows:
                    continue
                xs = [c[xkey] for c in rows]
                name = "rigid" if contact == "rigid" else f"soft 3D ({step_path} step)"
                if len(kerns) > 1:
                    name += f", {kern} QP"
                for pct, marker in (("p50", "o"), ("p99", "^")):
                    ax.plot(xs, [c["step_ms"][pct] for c in rows], style, marker=marker, label=f"{name} {pct}")
            ax.axhline(MPC_PRESETS[sname].period * 1e3, color="k", lw=0.8, ls=":", label="MPC period")
            ax.set_xlabel("collision pairs" if xkey == "pairs" else "nodes")
            ax.set_ylabel("whole step [ms]")
            ax.set_title(f"{sname}: {'N = %d' % fixed if xkey == 'pairs' else '0 pairs'}")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
