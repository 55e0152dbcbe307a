"""``deburr bench mpc``: step times of the force-feedback MPC on replayed deburring steps, against a rigid baseline.

Every configuration (contact 1d/3d x wall collision pair off/on x Scenario 1/2 solver settings x exactly three
SQP iterations / the solver's tolerance) drives :meth:`ForceFeedbackMPC.compute` itself over the same
synthesised measurements of a Scenario 1 deburring pass (:mod:`deburr.bench.replay`): per-node references of
the moving tilted target, the contact active with its anchor from the measurement, the warm start shifted by
the controller from its previous step. After each step the problem's calc + calcDiff is timed at the step's
first iterate (the shifted warm start) and at its solution; ``derivatives_ms`` of the step is the number of
linearisations the solver made (counted by a callback) times the mean of the two, ``solver_ms`` is the rest
of the step (QP iterations, line search rollouts, KKT checks).

Each configuration's steps are interleaved one by one with steps of the rigid baseline of the same solver
settings (:mod:`deburr.bench.baseline`), so that a change in the machine's load hits both; the baseline's
steps of the four configurations sharing its settings are pooled, and ``ratio_to_baseline`` is the
configuration's p50 over that pool's p50. The baseline carries no collision pair.

``paths`` names the controller step paths measured, each configuration once per path: ``native`` (the whole step
in one native call, the controller's default) and ``python`` (the per-node Python path, the reference).
"""

from __future__ import annotations

import fnmatch
import importlib.metadata as md
import os
import platform
import sys
import time
from dataclasses import dataclass, replace

import crocoddyl  # noqa: F401  (must be imported before mim_solvers: it loads the shared libraries)
import mim_solvers
import numpy as np

from deburr.bench.baseline import RigidBaselineMPC
from deburr.bench.replay import DeburringPass, Replay, deburring_pass
from deburr.control.mpc import ForceFeedbackMPC, MPCSettings, shifted_warm_start
from deburr.eval.metrics import percentiles
from deburr.eval.runlog import RunLogRecorder
from deburr.models.errors import ConfigError
from deburr.models.geometry import build_collision_model
from deburr.models.mujoco_world import WorldParams
from deburr.models.robot import FOREARM, Q_HOME, build_robot
from deburr.models.scene import load_scene
from deburr.scenarios.config import MPC_PRESETS
from deburr.scenarios.loop import run_closed_loop
from deburr.scenarios.scenario1 import WALL_TAG
from deburr.sim.world import SensorNoise, World

SETTINGS = tuple(MPC_PRESETS)  # "scenario1", "scenario2"
SQP_MODES = ("fixed3", "tolerance")
PATHS = ("native", "python")  # controller step paths: MPCSettings.native_step True / False
TOLERANCE = 1e-4  # KKT termination tolerance of the "tolerance" mode (OCPConfig's default)


# The paper's iterations per solve (SQP, QP): the benchmark's named settings run them ("fixed3": exactly three SQP
# iterations), also where the scenario's preset solves otherwise (Scenario 2's: one SQP iteration, up to 150 QP)
PAPER_ITERATIONS = {"scenario1": (3, 150), "scenario2": (3, 25)}


def mpc_settings(name: str) -> MPCSettings:
    """The scenario's settings with the paper's iterations (PAPER_ITERATIONS) on one thread, without the
    controller's solve-time budget or QP floor: the benchmark measures what the iterations cost (the budget would cut
    "exactly 3 SQP iterations" short)."""
    if name not in MPC_PRESETS:
        raise ConfigError(f"unknown settings '{name}', allowed: {list(SETTINGS)}")
    sqp, qp = PAPER_ITERATIONS[name]
    # the paper's fixed pair (the configurations name it)
    return replace(MPC_PRESETS[name], solve_budget=0.0, collision="paper", max_sqp_iters=sqp, max_qp_iters=qp,
                   min_qp_iters=0, solver_threads=1)


@dataclass(frozen=True)
class BenchConfig:
    contact: str  # "1d" | "3d"
    collision: bool
    settings: str  # "scenario1" | "scenario2"
    sqp: str  # "fixed3" | "tolerance"

    @property
    def name(self) -> str:
        return f"{self.contact}-{'wall' if self.collision else 'nowall'}-{self.settings}-{self.sqp}"

    @property
    def tolerance(self) -> float:
        return 0.0 if self.sqp == "fixed3" else TOLERANCE


ALL_CONFIGS = tuple(BenchConfig(c, w, s, m) for c in ("1d", "3d") for w in (False, True) for s in SETTINGS
                    for m in SQP_MODES)


def select_configs(patterns: str | None) -> list[BenchConfig]:
    """Configurations whose name (e.g. ``3d-wall-scenario1-fixed3``) matches one of the comma-separated globs."""
    if not patterns:
        return list(ALL_CONFIGS)
    pats = [p.strip() for p in patterns.split(",") if p.strip()]
    out = [c for c in ALL_CONFIGS if any(fnmatch.fnmatchcase(c.name, p) for p in pats)]
    if not out:
        raise ConfigError(f"--configs {patterns!r} matches none of {[c.name for c in ALL_CONFIGS]}")
    return out


class _Counter(mim_solvers.CallbackAbstract):
    """Counts the solver's linearisations and QP iterations: CSQP calls its callbacks once after each
    calc + calcDiff + QP, when ``qp_iters`` holds that QP's count (one past the cap when the QP hit it)."""

    def __init__(self, max_qp_iters: int):
        super().__init__()
        self.max_qp_iters = int(max_qp_iters)
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self.qp = 0

    def __call__(self, solver, *args):
        self.n += 1
        self.qp += min(int(solver.qp_iters), self.max_qp_iters)


def time_calc_diff(problem, xs, us, repeats: int = 2) -> float:
    """Mean wall time [ms] of one problem.calc + problem.calcDiff at (xs, us)."""
    xs = [np.asarray(x, dtype=float) for x in xs]
    us = [np.asarray(u, dtype=float) for u in us]
    t0 = time.perf_counter()
    for _ in range(repeats):
        problem.calc(xs, us)
        problem.calcDiff(xs, us)
    return (time.perf_counter() - t0) * 1e3 / repeats


@dataclass
class _Steps:
    step_ms: list
    deriv_ms: list
    iters: list
    qp_iters: list
    lin: list
    kkt: list
    compute_ms: list
    rejected: int = 0

    @classmethod
    def empty(cls) -> "_Steps":
        return cls([], [], [], [], [], [], [])

    def add(self, step_ms, deriv_ms, iters, qp_iters, lin, kkt, compute_ms=None):
        self.step_ms.append(step_ms)
        self.deriv_ms.append(deriv_ms)
        self.iters.append(iters)
        self.qp_iters.append(qp_iters)
        self.lin.append(lin)
        self.kkt.append(kkt)
        if compute_ms is not None:
            self.compute_ms.append(compute_ms)

    def summary(self) -> dict:
        step = np.asarray(self.step_ms)
        deriv = np.asarray(self.deriv_ms)
        out = {
            "step_ms": percentiles(step),
            "sqp_iters_mean": float(np.mean(self.iters)),
            "qp_iters_mean": float(np.mean(self.qp_iters)),  # QP iterations of the whole step (all its QPs)
            "qp_iters_per_sqp_mean": float(np.sum(self.qp_iters) / max(np.sum(self.lin), 1)),
            "derivatives_ms_p50": float(np.percentile(deriv, 50)),
            "solver_ms_p50": float(np.percentile(step - deriv, 50)),
            "linearisations_mean": float(np.mean(self.lin)),
            "kkt_p50": float(np.percentile(self.kkt, 50)),
            "steps": int(len(step)),
        }
        if self.compute_ms:
            # the whole ForceFeedbackMPC.compute: references and weights of every node, warm start, solve, checks
            out["mpc_compute_ms"] = percentiles(self.compute_ms)
            out["rejected_steps"] = int(self.rejected)
        return out


def _mpc(dp: DeburringPass, cm, cfg: BenchConfig, q0: np.ndarray, backend: str,
         threads: int, path: str = "native") -> ForceFeedbackMPC:
    """ForceFeedbackMPC of the configuration, its OCP on the requested backend and step path, tolerance per SQP
    mode."""
    settings = replace(mpc_settings(cfg.settings), contact=cfg.contact,
                       collision_pairs=dp.wall_pairs if cfg.collision else (), native_step=path == "native")
    mpc = ForceFeedbackMPC(dp.robot, cm if cfg.collision else None, replace(settings, backend=backend), q0)
    mpc.ocp.solver.termination_tolerance = cfg.tolerance
    set_threads(mpc.ocp.problem, threads)
    return mpc


def set_threads(problem, threads: int) -> int:
    """Threads of the problem's calc/calcDiff and of CSQP's backward pass (``threads`` 0: leave Crocoddyl's
    default); returns the number in use."""
    if threads > 0:
        problem.nthreads = int(threads)
    return int(problem.nthreads)


def _drive(mpc: ForceFeedbackMPC, cfg: BenchConfig, replay: Replay, warmup: int, task,
           baseline: RigidBaselineMPC, base_steps: _Steps) -> _Steps:
    steps = _Steps.empty()
    ocp = mpc.ocp
    counter, bcounter = _Counter(ocp.solver.max_qp_iters), _Counter(baseline.solver.max_qp_iters)
    ocp.solver.setCallbacks([counter])
    baseline.solver.setCallbacks([bcounter])
    baseline.reset()
    dt = mpc.settings.dt
    for i in range(len(replay)):
        t, q, v, f = float(replay.t[i]), replay.q[i], replay.v[i], replay.force_world[i]
        timed = i >= warmup
        # -- the configuration: one controller step ------------------------------------------------
        prev = mpc._last
        counter.reset()
        c0 = time.perf_counter()
        out = mpc.compute(t, q, v, f, task)
        compute_ms = (time.perf_counter() - c0) * 1e3
        res = out.result
        if res is None:
            raise RuntimeError(f"{cfg.name}: step at t = {t:.3f} s failed without a solve: {out.reason}")
        if timed:
            cd = [time_calc_diff(ocp.problem, res.xs, res.us)]
            if prev is not None:
                xs_ws, us_ws = shifted_warm_start(t, prev[0], prev[1].xs, prev[1].us, dt, res.xs[0])
                cd.append(time_calc_diff(ocp.problem, xs_ws, us_ws))
            steps.add(res.time_ms, counter.n * float(np.mean(cd)), res.iters, counter.qp, counter.n, res.kkt,
                      compute_ms)
            steps.rejected += int(out.plan is None)
        # -- the rigid baseline: the same instant, the same solver settings --------------------------
        x0 = np.concatenate([q, v])
        baseline.set_references(t, task)
        xs_ws, us_ws = baseline.warm_start(t, x0)
        bcounter.reset()
        b = baseline.solve(t, x0, xs_ws, us_ws)
        if timed:
            cd = [time_calc_diff(baseline.problem, b["xs"], b["us"]), time_calc_diff(baseline.problem, xs_ws, us_ws)]
            base_steps.add(b["time_ms"], bcounter.n * float(np.mean(cd)), b["iters"], bcounter.qp, bcounter.n,
                           b["kkt"])
    ocp.solver.setCallbacks([])
    baseline.solver.setCallbacks([])
    return steps


def closed_loop_realtime_factor(robot, scene, task, duration: float, contact: str = "3d",
                                collision: bool = True, seed: int = 0, threads: int = 1) -> dict:
    """Wall time / simulated time of a closed-loop Scenario 1 run from the start (MuJoCo world at 1 kHz,
    the MPC at 200 Hz with Scenario 1 settings and measured solve timing, no video)."""
    q_start = scene.start_q if scene.start_q is not None else Q_HOME
    pairs = tuple((FOREARM, o.name) for o in scene.obstacles if o.tag == WALL_TAG) if collision else ()
    settings = replace(MPC_PRESETS["scenario1"], contact=contact, collision_pairs=pairs, solve_timing="measured")
    cm = build_collision_model(robot, scene)
    world = World(robot, scene, WorldParams(), SensorNoise(), seed=seed)
    world.reset(q_start)
    mpc = ForceFeedbackMPC(robot, cm, settings, q_start)
    set_threads(mpc.ocp.problem, threads)
    rec = RunLogRecorder(capacity_steps=int(duration * 1000) + 10,
                         capacity_solves=int(duration * settings.rate_hz) + 10, meta={})
    stats = run_closed_loop(world, mpc, [task], rec, duration=duration, progress=False, label="bench")
    log = rec.finish()
    solve = np.asarray(log.solve_ms, dtype=float)
    out = {"realtime_factor": float(stats.realtime_factor), "wall_s": float(stats.wall_s), "sim_s": float(stats.sim_s),
           "contact": contact, "collision": collision, "from": "start of the task (trajectory following)",
           "solves": int(solve.size), "deadline_misses": int(np.sum(log.deadline_miss))}
    if solve.size:
        out["solve_ms_p50"] = float(np.percentile(solve, 50))
    return out


def machine_info() -> dict:
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    vers = {}
    for pkg in ("pin", "crocoddyl", "mim-solvers", "numpy", "mujoco"):
        try:
            vers[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            vers[pkg] = "unknown"
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": cpu or "unknown", "cores": int(cores or 0), "python": platform.python_version(),
            "platform": platform.platform(), **vers,
            "text": f"{cpu or 'unknown CPU'}, {cores} cores, Python {platform.python_version()}, pin {vers['pin']}, "
                    f"crocoddyl {vers['crocoddyl']}, mim-solvers {vers['mim-solvers']}"}


def _row(label: str, s: dict) -> str:
    st = s["step_ms"]
    ratio = s.get("ratio_to_baseline")
    comp = s.get("mpc_compute_ms", {}).get("p50")
    return (f"{label:<40} {st['p50']:7.2f} {st['p90']:7.2f} {st['p99']:7.2f} {st['max']:7.2f}  "
            f"{s['sqp_iters_mean']:4.2f} {s['qp_iters_mean']:6.1f}  {s['derivatives_ms_p50']:6.2f} "
            f"{s['solver_ms_p50']:6.2f}  {'' if comp is None else f'{comp:7.2f}':>7}  "
            f"{'' if ratio is None else f'{ratio:5.2f}':>5}")


HEADER = (f"{'config':<40} {'p50':>7} {'p90':>7} {'p99':>7} {'max':>7}  {'sqp':>4} {'qp':>6}  {'deriv':>6} "
          f"{'solver':>6}  {'compute':>7}  {'ratio':>5}\n"
          f"{'':<40} {'step [ms]':>31}  {'iters (mean)':>11}  {'p50 [ms]':>13}  {'p50 [ms]':>7}")


def run_benchmark(steps: int = 300, warmup: int = 10, backend: str = "native", configs: list | None = None,
                  rtf_duration: float = 2.0, seed: int = 0, threads: int = 1, paths=("native",), log=print) -> dict:
    """Run the benchmark; returns the JSON-ready result (see the module docstring)."""
    paths = tuple(paths)
    if not paths or any(p not in PATHS for p in paths):
        raise ConfigError(f"--paths must name some of {list(PATHS)}, got {list(paths)}")
    if steps < 1 or warmup < 0:
        raise ConfigError("--steps must be >= 1 (and the warm-up >= 0)")
    if backend not in ("native", "python"):
        raise ConfigError(f"--backend must be 'native' or 'python', got {backend!r}")
    if threads < 0:
        raise ConfigError("--threads must be >= 0 (0: Crocoddyl's default)")
    if not rtf_duration > 0:
        raise ConfigError("the closed-loop duration must be > 0 s")
    configs = list(configs) if configs is not None else list(ALL_CONFIGS)
    wall0 = time.perf_counter()
    robot = build_robot()
    scene = load_scene("scenario1")
    n = warmup + steps
    period_max = max(mpc_settings(c.settings).period for c in configs)
    log(f"deburr bench mpc: {len(configs)} configurations x {steps} steps (+{warmup} warm-up), backend {backend}, "
        f"{'Crocoddyl default' if threads == 0 else threads} thread(s) per problem; "
        f"synthesising {n * period_max:.2f} s of the Scenario 1 deburring pass (IK along the reference) ...")
    dp = deburring_pass(robot, scene, window_s=n * period_max)
    cm = build_collision_model(robot, scene)
    replays = {}
    baselines: dict[tuple[str, str], tuple[RigidBaselineMPC, _Steps]] = {}
    results = []
    n_threads: dict[str, int] = {}
    log(HEADER)
    runs = [(cfg, path) for cfg in configs for path in paths]
    for k, (cfg, path) in enumerate(runs):
        st = mpc_settings(cfg.settings)
        if cfg.settings not in replays:
            replays[cfg.settings] = dp.replay(st.period, n, seed=seed)
        key = (cfg.settings, cfg.sqp)
        if key not in baselines:
            baselines[key] = (RigidBaselineMPC(robot, st.n_nodes, st.dt, st.max_qp_iters, cfg.tolerance,
                                               max_sqp_iters=st.max_sqp_iters, q0=replays[cfg.settings].q[0]),
                              _Steps.empty())
            set_threads(baselines[key][0].problem, threads)
        base, base_steps = baselines[key]
        mpc = _mpc(dp, cm, cfg, replays[cfg.settings].q[0], backend, threads, path)
        s = _drive(mpc, cfg, replays[cfg.settings], warmup, dp.task, base, base_steps).summary()
        s["path"] = "native" if mpc._native_step is not None else "python"
        results.append((cfg, s, key))
        n_threads[cfg.name] = int(mpc.ocp.problem.nthreads)
        label = cfg.name if len(paths) == 1 else f"{cfg.name} {s['path']}"
        log(_row(f"[{k + 1:2d}/{len(runs)}] {label}", s))
        sys.stdout.flush()
    base_out = {}
    for (sname, sqp), (_, bs) in baselines.items():
        b = bs.summary()
        b.update({"contact": "rigid", "collision": False, "settings": sname, "sqp": sqp, "ratio_to_baseline": 1.0,
                  "threads": int(baselines[(sname, sqp)][0].problem.nthreads)})
        base_out[(sname, sqp)] = b
    cfg_out = []
    for cfg, s, key in results:
        entry = {"contact": cfg.contact, "collision": cfg.collision, "settings": cfg.settings, "sqp": cfg.sqp}
        entry.update(s)
        entry["ratio_to_baseline"] = s["step_ms"]["p50"] / base_out[key]["step_ms"]["p50"]
        entry["backend"] = backend
        entry["threads"] = n_threads[cfg.name]
        cfg_out.append(entry)
    log("\nsummary (ratio = step p50 / p50 of the rigid baseline with the same settings and SQP mode):")
    log(HEADER)
    for entry in cfg_out:
        name = f"{entry['contact']}-{'wall' if entry['collision'] else 'nowall'}-{entry['settings']}-{entry['sqp']}"
        log(_row(name if len(paths) == 1 else f"{name} {entry['path']}", entry))
    log("baseline (Crocoddyl rigid free dynamics, torque limits only, no collision pair; steps pooled over the "
        "configurations it was interleaved with):")
    for (sname, sqp), b in base_out.items():
        log(_row(f"rigid-{sname}-{sqp}", b))
    log(f"closed loop: Scenario 1 (3D, wall), {rtf_duration:.2f} s simulated from the start, measured solve timing ...")
    rtf = closed_loop_realtime_factor(robot, scene, dp.task, rtf_duration, threads=threads)
    log(f"realtime factor (wall / simulated): {rtf['realtime_factor']:.2f}  ({rtf['wall_s']:.1f} s for "
        f"{rtf['sim_s']:.2f} s; {rtf['solves']} solves, p50 {rtf.get('solve_ms_p50', float('nan')):.2f} ms, "
        f"{rtf['deadline_misses']} deadline misses)")
    machine = machine_info()
    total = time.perf_counter() - wall0
    log(f"machine: {machine['text']}; benchmark took {total:.0f} s")
    return {"configs": cfg_out, "baseline": list(base_out.values()), "realtime_factor": rtf["realtime_factor"],
            "machine": machine["text"]}
