"""The closed loop: the simulated world at 1 kHz, the MPC at its own rate, solve time accounted.

Per physics step (1 ms) (besides the seat, checked every step by :class:`~deburr.eval.seating.SeatMonitor`):

1. measure (q, v, F/T), filter the force with the 10 Hz Butterworth;
2. if no solve is in flight and the next solve is due, solve from this measurement. With
   ``solve_timing="measured"`` the plan reaches the motors only ``ceil(step time / 1 ms)`` steps
   later (the measured wall time of the whole controller step: references, weights, warm start and
   solve); if that exceeds the MPC period the deadline is
   missed and counted, and the next solve starts when this one is done. A plan that starts later than its
   measurement (the MPC's ``latency_s``: solved from the predicted state) is applied from its start;
3. apply the active plan, linearly interpolated at 1 kHz, through a torque-rate limiter (1000 N m/s,
   libfranka's limit; the steps it acted on are counted); a failed, non-finite or out-of-limit
   solve never reaches the motors (it is counted as a fallback) and the MPC retries at its next tick:
   the last accepted plan runs on while its horizon lasts (as it would between two solves), for at most
   ``STALE_PLAN_MAX_S``, and only beyond that the safe hold takes over (gravity compensation + damping, starting from
   the last command and fading from it: :class:`~deburr.control.interp.SafeHold`). (Holding at once stopped the
   arm while its reference moved on, so the next plans asked for more than the torque limits and were
   rejected in turn.)

Every ``clearance_every`` steps (10 ms) the loop also measures the world's smallest robot-scene
clearance and, given a collision model, the signed distance of each of ``clearance_pairs`` (by
default the pairs the MPC constrains, ``settings.collision_pairs``) at the true configuration: the
quantity the collision constraint keeps above its margin. Both are logged (held between samples).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from tqdm import tqdm

from deburr.control.interp import RateLimiter, SafeHold, TorquePlan
from deburr.control.mpc import ForceFeedbackMPC
from deburr.eval.runlog import RunLogRecorder
from deburr.eval.seating import SeatMonitor, SeatSample, must_be_seated
from deburr.models.robot import TORQUE_RATE_LIMIT, VELOCITY_LIMIT
from deburr.sim.filters import Butterworth
from deburr.sim.world import World
from deburr.task.timeline import DEBURRING, INSERTION, RETRACT, HoleTask


class PairDistances:
    """Signed distances [m] of the given (robot capsule, scene solid) pairs of a collision model."""

    def __init__(self, robot_model, collision_model, pairs) -> None:
        self.model = robot_model
        self.gm = collision_model.geom_model
        self.data = robot_model.createData()
        self.gdata = pin.GeometryData(self.gm)
        self.index = [collision_model.pair_index(a, b) for a, b in pairs]

    def __call__(self, q: np.ndarray) -> np.ndarray:
        pin.updateGeometryPlacements(self.model, self.data, self.gm, self.gdata, q)
        return np.array([pin.computeDistance(self.gm, self.gdata, k).min_distance for k in self.index])


@dataclass
class LoopStats:
    wall_s: float
    sim_s: float

    @property
    def realtime_factor(self) -> float:
        return self.wall_s / self.sim_s if self.sim_s > 0 else float("nan")


# The Panda's velocity reflex: a measured joint speed beyond this share of its limit stops the arm (libfranka aborts
# the motion). Here the safe hold takes over, the MPC idle, until the hole's retract (below); the hole fails (meta
# "reflex_stop_s"). Without it a controller that lost the seat drove the arm at up to 20 x the limits into the next
# holes (Scenario 2, hole 2, ideal timing).
REFLEX_SPEED_RATIO = 1.0
# After a velocity reflex stop the controller takes over again in the hole's retract (a Panda is brought back from
# such a stop by libfranka's automatic error recovery): once the retract's force reference is down (the contact model
# off), at least REFLEX_RECOVERY_S [s] after the stop, and with every joint slower than REFLEX_REST_SPEED [rad/s]. It
# resumes cold (ForceFeedbackMPC.resume: no warm start, zero duals, every reference anchored at the stopped arm and
# tool), and the retract brings the arm to the hole's pre-contact posture, so the next hole starts where its motion
# expects the arm. The hole has failed all the same (meta "reflex_stop_s"; "reflex_resumed_s": when the controller
# took over); a second reflex in that hole holds the arm to the end of its task.
REFLEX_RECOVERY_S = 0.5
REFLEX_REST_SPEED = 0.05

# [s] the longest a plan's torques run on after its solve when the next solves fail (Scenario 1's plans span
# 300 ms: that long open loop is not a fallback)
STALE_PLAN_MAX_S = 0.05


@dataclass(frozen=True)
class ComputeStall:
    """The controller's computer stalls: the first controller step that starts at or after ``t`` [s] takes
    ``duration`` [s] longer, so its plan reaches the motors that much later (also with ideal solve timing). The host
    this project is measured on pauses now and then for 20-160 ms (README, "Host stalls"); a stall makes such a
    pause happen at a chosen moment, so its effect can be reproduced."""

    t: float
    duration: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t) and self.t >= 0 and math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"a compute stall needs t >= 0 and duration > 0 [s], got {self.t!r}, {self.duration!r}")


def _overlay(t: float, ref, task: HoleTask, f_normal: float) -> tuple[str, str]:
    """The video's text overlay: (labels, values), one line each."""
    phase = ref.phase.name.lower().replace("_", " ")
    k = task.pass_index(t) if ref.phase == DEBURRING else -1
    if 0 <= k < len(task.timing.tilts_deg):
        phase += f", pass {k + 1} ({task.timing.tilts_deg[k]:g} deg)"
    values = f"{t:5.2f} s\n{phase}\n{f_normal:5.1f} N (ref {ref.f_ref:.0f} N)"
    return "time\nphase\nnormal force", values


def _take(pending: tuple, plan: TorquePlan | None, hold: SafeHold) -> TorquePlan | None:
    """The plan in force once ``pending`` (step, plan) is due: its plan, or, for a rejected solve (None), the last
    accepted plan, which runs on while its horizon lasts."""
    if pending[1] is None:
        return plan
    hold.release()
    return pending[1]


def _active_task(tasks: list[HoleTask], t: float) -> tuple[int, HoleTask]:
    for i, task in enumerate(tasks):
        if t < task.t0 + task.duration:
            return i, task
    return len(tasks) - 1, tasks[-1]


def run_closed_loop(world: World, mpc: ForceFeedbackMPC, tasks: list[HoleTask], recorder: RunLogRecorder,
                    duration: float | None = None, video=None, clearance_every: int = 10,
                    progress: bool = True, label: str = "closed loop", collision_model=None,
                    clearance_cutoff: float = 0.10, clearance_pairs=None,
                    stalls: tuple[ComputeStall, ...] = ()) -> LoopStats:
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
    clearance, clearance_pair = float("nan"), ("", "")
    pair_dist = None
    watched = tuple(settings.collision_pairs if clearance_pairs is None else clearance_pairs)
    if collision_model is not None and watched:
        pair_distances = PairDistances(world.robot.model, collision_model, watched)
        pair_dist = np.full(len(watched), np.nan)
    # the disturbance observer, only when the controller has one (no call per physics step otherwise)
    observe = mpc.observe if getattr(mpc, "observer", None) is not None else None
    for task in tasks:  # a controller's node times fall on the physics step's grid: its references by one indexing
        if hasattr(task, "tabulate"):
            task.tabulate(dt_sim)
    # per hole: the slip / pass-completion rule, fed every physics step
    seat = [SeatMonitor(dt_sim, len(t.timing.tilts_deg)) for t in tasks]
    collided: list[dict] = [{} for _ in tasks]  # per hole: (robot geom, other geom) -> deepest penetration [m]
    min_clear: list[tuple[float, str, str]] = [(float("inf"), "", "") for _ in tasks]
    bar = tqdm(total=n_steps, desc=label, unit="ms", disable=not progress, mininterval=1.0,
               bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} ms sim [{elapsed}<{remaining}, {rate_fmt}]")
    q_good, v_good = world.data.qpos.copy(), np.zeros(7)
    reflex: list[float | None] = [None for _ in tasks]  # per hole: when the velocity reflex stopped the arm [s]
    resumed: list[float | None] = [None for _ in tasks]  # per hole: when the controller took over again [s]
    held: list[bool] = [False for _ in tasks]  # per hole: held by a reflex stop now
    touched: list[float | None] = [None for _ in tasks]  # per hole: the tip's first touch of its countersink [s]
    ft_site = world.model.site("ft_site").id
    lever = world.robot.tool.shaft_length  # [m] tip centre -> sensor frame, along the tool axis
    stalls = sorted(stalls, key=lambda x: x.t)
    wall0 = time.perf_counter()
    for step in range(n_steps):
        t = step * dt_sim
        meas = world.measure()
        lam = filt(meas.lambda_raw)
        if observe is not None and step > 0:  # the disturbance observer at the sensor rate: the torque of the last
            observe(meas.q, meas.v, tau, lam, dt_sim)  # step and the force the controller reads (filtered)
        if np.all(np.isfinite(meas.q)) and np.all(np.isfinite(meas.v)):
            q_good, v_good = meas.q, meas.v  # the fallback acts on the last finite joint reading
        hi, task = _active_task(tasks, t)
        if not held[hi] and np.any(np.abs(v_good) > REFLEX_SPEED_RATIO * VELOCITY_LIMIT):
            # the velocity reflex: the hold, no plan pending (to the retract; after a second stop, to the task's end)
            reflex[hi] = t if reflex[hi] is None else reflex[hi]
            held[hi] = True
            plan = pending = None
            hold.engage(q_good)
        if (held[hi] and resumed[hi] is None and t - reflex[hi] >= REFLEX_RECOVERY_S
                and task.phase_at(t) == RETRACT and not task.at(t).in_contact
                and np.all(np.abs(v_good) < REFLEX_REST_SPEED)):
            resumed[hi], held[hi] = t, False  # recovered: the controller solves the retract from here
            next_solve = step
            if hasattr(mpc, "resume"):
                mpc.resume()
        stopped = held[hi]
        # -- MPC ------------------------------------------------------------------------------
        # a plan due now reaches the motors before the next solve starts (that solve then runs while it applies)
        if pending is not None and step >= pending[0]:
            plan, pending = _take(pending, plan, hold), None
        if pending is None and step >= next_solve and not stopped:
            # the whole controller step counts (references, weights, warm start, solve), not only the solver
            c0 = time.perf_counter()
            out = mpc.compute(t, meas.q, meas.v, lam, task)
            ms = (time.perf_counter() - c0) * 1e3
            delay = 0 if settings.solve_timing == "ideal" else max(1, math.ceil(ms * 1e-3 / dt_sim - 1e-9))
            stalled = bool(stalls) and t >= stalls[0].t - 1e-12
            if stalled:
                extra = stalls.pop(0).duration
                ms += 1e3 * extra
                delay += max(1, math.ceil(extra / dt_sim - 1e-9))
            miss = (settings.solve_timing == "measured" or stalled) and delay > period_steps
            fallback = out.plan is None
            recorder.solve(t, ms, out.result.iters if out.result else 0, out.result.qp_iters if out.result else 0,
                           deadline_miss=miss, fallback=fallback)
            # a plan starts at its t_solve (later than t with the MPC's latency compensation): applied from then, or
            # from when it is ready if later
            start = step + delay if out.plan is None else max(step + delay, int(round(out.plan.t_solve / dt_sim)))
            pending = (start, out.plan)
            next_solve = step + max(period_steps, delay)
        if pending is not None and step >= pending[0]:  # a plan ready at once (ideal timing)
            plan, pending = _take(pending, plan, hold), None
        if plan is not None and t >= min(plan.t_end, plan.t_solve + STALE_PLAN_MAX_S) - 1e-12:
            plan = None  # no accepted plan covers t: hold where the arm is, from the last command (faded)
            hold.engage(q_good, t, limiter.prev)
        tau = limiter(plan.command(t, meas.v) if plan is not None else hold.torque(q_good, v_good, t))
        # -- record (state of this step, before it advances) ----------------------------------
        # the references the controller tracks (with MPCSettings.part_localisation, of the hole where it found the part)
        ref = (mpc.solved_task(task) if hasattr(mpc, "solved_task") else task).at(t)
        if step % clearance_every == 0:
            clearance, *clearance_pair = world.min_clearance(clearance_cutoff)
            if clearance < min_clear[hi][0]:
                min_clear[hi] = (clearance, *clearance_pair)
            if pair_dist is not None:
                pair_dist = pair_distances(world.data.qpos[:7])
        # the seat, every physics step (the contact list of this step and the tip centre: cheap)
        hc = world.hole_contact(task.hole)
        tip_ok = hc.in_hole
        contact_phase = ref.phase in (INSERTION, DEBURRING)
        if touched[hi] is None and contact_phase and hc.cone_contacts > 0:
            touched[hi] = t
        must_seat = must_be_seated(contact_phase, t, task.t0 + task.bounds[INSERTION], touched[hi])
        p = task.pass_index(t) if ref.phase == DEBURRING else -1
        seat[hi].update(SeatSample(must_seat, hc.in_hole, hc.slipped, p if p >= 0 else None))
        hits = world.other_collisions(task.hole)
        for c in hits:
            key = (c.robot_geom, c.scene_geom)
            collided[hi][key] = min(collided[hi].get(key, 0.0), c.dist)
        recorder.step(
            t, meas.q, meas.v, tau, world.tip_center(), world.true_tip_force(), lam, ref.p_ref, ref.f_ref,
            ref.phase, hi, clearance, bool(hits), tip_ok,
            seat[hi].slipped, ee_pos=world.data.site_xpos[ft_site], ee_ref=ref.p_ref - lever * ref.R_ref[:, 2],
            q_ref=ref.q_ref, pair_clearance=pair_dist,
        )
        if video is not None and video.due(world.data.time):
            video.capture(world.data, text=_overlay(t, ref, task, float(task.n @ lam)), inset_at=task.hole.center)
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
    # a pass counts once the run reached its end (a run stopped during a pass did not complete it)
    t_end = n_steps * dt_sim
    recorder.meta["passes_completed"] = [
        m.all_passes_complete and t_end >= task.t0 + task.bounds[DEBURRING] + task.timing.deburring - 1e-9
        for m, task in zip(seat, tasks)
    ]
    recorder.meta["clearance_cutoff_m"] = clearance_cutoff  # a clearance of this value means "at least this"
    recorder.meta["seated_fraction"] = [m.seated_fraction for m in seat]
    recorder.meta["slip_episodes_s"] = [[(a * dt_sim, n * dt_sim) for a, n in m.episodes] for m in seat]
    recorder.meta["reflex_stop_s"] = [None if r is None else r - task.t0 for r, task in zip(reflex, tasks)]
    recorder.meta["reflex_resumed_s"] = [None if r is None else r - task.t0 for r, task in zip(resumed, tasks)]
    recorder.meta["collision_bodies"] = [
        [{"robot": a, "other": b, "penetration_m": -d} for (a, b), d in sorted(c.items())] for c in collided
    ]
    recorder.meta["min_clearance_pair"] = [
        {"clearance_m": d if np.isfinite(d) else None, "robot": a, "scene": b} for d, a, b in min_clear
    ]
    recorder.meta["collision_slot_changes"] = getattr(mpc, "slot_changes", 0)
    recorder.meta["latency_predicted_steps"] = getattr(mpc, "predicted_steps", 0)
    # MPCSettings.latency_adaptive: how many steps predicted how far ahead ("3 ms": 4120, ...)
    recorder.meta["latency_steps"] = {f"{k * 1e3:g} ms": n for k, n in sorted(getattr(mpc, "latency_used", {}).items())}
    recorder.meta["seat_offsets_m"] = list(getattr(mpc, "seat_offsets", []))  # per task (MPCSettings.seat_stiffness)
    loc = getattr(mpc, "localiser", None)  # MPCSettings.part_localisation: each seat offered, and the fit after it
    recorder.meta["part_localisation"] = [dict(e) for e in loc.log] if loc is not None else []
    recorder.meta["rate_limited_steps"] = limiter.limited_steps
    recorder.meta["clipped_plans"] = mpc.clipped_plans
    if getattr(mpc, "settings", None) is not None and getattr(mpc.settings, "friction_cone", False):
        recorder.meta["friction_cone_mu_c"] = mpc.settings.friction_cone_mu
        recorder.meta["plan_cone_violations"] = int(mpc.cone_violations)
        recorder.meta["plan_cone_margin_max_N"] = float(mpc.cone_margin_max)
    recorder.meta["wall_time_s"] = wall
    recorder.meta["realtime_factor"] = wall / duration
    return LoopStats(wall, duration)
