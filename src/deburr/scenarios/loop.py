"""The closed loop: the simulated world at 1 kHz, the MPC at its own rate, solve time accounted.

Per physics step (1 ms):

1. measure (q, v, F/T), filter the force with the 10 Hz Butterworth;
2. if no solve is in flight and the next solve is due, solve from this measurement. With
   ``solve_timing="measured"`` the plan reaches the motors only ``ceil(step time / 1 ms)`` steps
   later (the measured wall time of the whole controller step: references, weights, warm start and
   solve); if that exceeds the MPC period the deadline is
   missed and counted, and the next solve starts when this one is done;
3. apply the active plan, linearly interpolated at 1 kHz, through a torque-rate limiter (1000 N m/s,
   libfranka's limit; the steps it acted on are counted); a failed, non-finite or out-of-limit
   solve never reaches the motors: the safe hold (gravity compensation + damping) takes over,
   is counted, and the MPC retries at its next tick.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from deburr.control.interp import RateLimiter, SafeHold, TorquePlan
from deburr.control.mpc import ForceFeedbackMPC
from deburr.eval.runlog import RunLogRecorder
from deburr.models.robot import TORQUE_RATE_LIMIT
from deburr.sim.filters import Butterworth
from deburr.sim.world import World
from deburr.task.timeline import DEBURRING, INSERTION, HoleTask


SLIP_PERSIST_S = 0.05  # [s] how long the tip must stay out of its seat to count as a slip


@dataclass
class LoopStats:
    wall_s: float
    sim_s: float

    @property
    def realtime_factor(self) -> float:
        return self.wall_s / self.sim_s if self.sim_s > 0 else float("nan")


def _active_task(tasks: list[HoleTask], t: float) -> tuple[int, HoleTask]:
    for i, task in enumerate(tasks):
        if t < task.t0 + task.duration:
            return i, task
    return len(tasks) - 1, tasks[-1]


def run_closed_loop(world: World, mpc: ForceFeedbackMPC, tasks: list[HoleTask], recorder: RunLogRecorder,
                    duration: float | None = None, video=None, clearance_every: int = 10,
                    progress: bool = True, label: str = "closed loop") -> LoopStats:
    settings = mpc.settings
    dt_sim = world.dt
    period_steps = max(1, int(round(settings.period / dt_sim)))
    duration = duration if duration is not None else tasks[-1].t0 + tasks[-1].duration
    n_steps = int(round(duration / dt_sim))
    filt = Butterworth(cutoff_hz=10.0, rate_hz=1.0 / dt_sim, channels=3)
    hold = SafeHold(world.robot.model, torque_limit=world.robot.torque_limit)
    limiter = RateLimiter(TORQUE_RATE_LIMIT * 0.98, dt_sim)  # a margin under the Panda's 1000 N m/s
    plan: TorquePlan | None = None
    pending: tuple[int, TorquePlan | None] | None = None  # (step at which it applies, plan)
    next_solve = 0
    clearance = float("nan")
    tip_ok, slip_run = True, 0
    slipped = [False] * len(tasks)  # per hole: has the tip left this hole's seat
    seated_once = [False] * len(tasks)  # per hole: has the tip been seated in it
    passes_done = {i: set() for i in range(len(tasks))}
    bar = tqdm(total=n_steps, desc=label, unit="ms", disable=not progress, mininterval=1.0,
               bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} ms sim [{elapsed}<{remaining}, {rate_fmt}]")
    q_good, v_good = world.data.qpos.copy(), np.zeros(7)
    ft_site = world.model.site("ft_site").id
    lever = world.robot.tool.shaft_length  # [m] tip centre -> sensor frame, along the tool axis
    wall0 = time.perf_counter()
    for step in range(n_steps):
        t = step * dt_sim
        meas = world.measure()
        lam = filt(meas.lambda_raw)
        if np.all(np.isfinite(meas.q)) and np.all(np.isfinite(meas.v)):
            q_good, v_good = meas.q, meas.v  # the fallback acts on the last finite joint reading
        hi, task = _active_task(tasks, t)
        # -- MPC ------------------------------------------------------------------------------
        if pending is None and step >= next_solve:
            # the whole controller step counts (references, weights, warm start, solve), not only the solver
            c0 = time.perf_counter()
            out = mpc.compute(t, meas.q, meas.v, lam, task)
            ms = (time.perf_counter() - c0) * 1e3
            delay = 0 if settings.solve_timing == "ideal" else max(1, math.ceil(ms * 1e-3 / dt_sim - 1e-9))
            miss = settings.solve_timing == "measured" and delay > period_steps
            fallback = out.plan is None
            recorder.solve(t, ms, out.result.iters if out.result else 0, out.result.qp_iters if out.result else 0,
                           deadline_miss=miss, fallback=fallback)
            pending = (step + delay, out.plan)
            next_solve = step + max(period_steps, delay)
        if pending is not None and step >= pending[0]:
            plan = pending[1]
            pending = None
            if plan is None:
                hold.engage(q_good)
            else:
                hold.release()
        tau = limiter(plan.torque(t) if plan is not None else hold.torque(q_good, v_good))
        # -- record (state of this step, before it advances) ----------------------------------
        ref = task.at(t)
        if step % clearance_every == 0:
            clearance = world.min_clearance()[0]
            hc = world.hole_contact(task.hole)
            tip_ok = hc.in_hole
            seated_phase = ref.phase in (INSERTION, DEBURRING) and t - task.t0 - task.bounds[INSERTION] > 0.5
            # a slip is the tip leaving the seat for good: the contact classification must say
            # "slipped" for SLIP_PERSIST_S in a row (a single-sample bounce on the stiff seat is not)
            # and only once it had been seated (a tip still sliding into its seat has not slipped out)
            if seated_phase and hc.in_hole:
                seated_once[hi] = True
            slip_run = slip_run + 1 if (seated_phase and seated_once[hi] and hc.slipped) else 0
            if slip_run * clearance_every * dt_sim >= SLIP_PERSIST_S:
                slipped[hi] = True
            if ref.phase == DEBURRING and hc.in_hole:
                passes_done[hi].add(task.pass_index(t))
        recorder.step(
            t, meas.q, meas.v, tau, world.tip_center(), world.true_tip_force(), lam, ref.p_ref, ref.f_ref,
            ref.phase, hi, clearance, world.other_collision(), tip_ok,
            slipped[hi], ee_pos=world.data.site_xpos[ft_site], ee_ref=ref.p_ref - lever * ref.R_ref[:, 2],
        )
        if video is not None:
            video.capture(world.data)
        world.step(tau)
        if step % 100 == 0:
            bar.update(100 if step else 1)
    bar.update(n_steps - bar.n)
    bar.close()
    wall = time.perf_counter() - wall0
    lim = world.limits
    recorder.count("torque_clips", int(lim.torque_clipped.sum()))
    recorder.count("torque_rate_violations", int(lim.torque_rate.sum()))
    recorder.count("velocity_violations", int(lim.velocity.sum()))
    recorder.meta["passes_completed"] = [
        len(passes_done[i]) == len(tasks[i].timing.tilts_deg) for i in range(len(tasks))
    ]
    recorder.meta["rate_limited_steps"] = limiter.limited_steps
    recorder.meta["clipped_plans"] = mpc.clipped_plans
    if getattr(mpc, "settings", None) is not None and getattr(mpc.settings, "friction_cone", False):
        recorder.meta["friction_cone_mu_c"] = mpc.settings.friction_cone_mu
        recorder.meta["plan_cone_violations"] = int(mpc.cone_violations)
        recorder.meta["plan_cone_margin_max_N"] = float(mpc.cone_margin_max)
    recorder.meta["wall_time_s"] = wall
    recorder.meta["realtime_factor"] = wall / duration
    return LoopStats(wall, duration)
