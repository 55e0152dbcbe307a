"""A short closed loop with the real MPC and world: plans reach the motors, a corrupted sensor
reading triggers the safe fallback (counted, never a non-finite torque) and the loop recovers."""

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from deburr.scenarios.loop import ComputeStall, run_closed_loop
from deburr.control.interp import TorquePlan
from deburr.control.mpc import ForceFeedbackMPC, MPCSettings, StepOutput
from deburr.eval.runlog import RunLogRecorder
from deburr.models.geometry import build_collision_model
from deburr.models.robot import Q_HOME, build_robot
from deburr.models.scene import load_scene
from deburr.sim.world import SensorNoise, World
from deburr.scenarios.scenario1 import plan_hole
from deburr.task.timeline import TaskTiming

FAULTY_SOLVES = (2, 3)  # the joint reading is NaN while the MPC makes its 3rd and 4th solve


@pytest.mark.parametrize("timing, duration", [("ideal", 0.1), ("measured", 1.0)])
def test_fallback_on_nan_measurement_and_recovery(timing, duration):
    robot = build_robot()
    scene = load_scene("scenario1").without_tag("wall")
    task = plan_hole(robot, scene, 0, Q_HOME, TaskTiming())
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    mpc = ForceFeedbackMPC(robot, build_collision_model(robot, scene), MPCSettings(solve_timing=timing), Q_HOME)
    solves = {"n": 0}
    real_measure, real_compute = world.measure, mpc.compute

    def faulty_measure():  # a sensor fault, timed by the MPC's solve count (machine-speed independent)
        m = real_measure()
        return replace(m, q=np.full(7, np.nan)) if solves["n"] in FAULTY_SOLVES else m

    def counting_compute(*args, **kwargs):
        out = real_compute(*args, **kwargs)
        solves["n"] += 1
        return out

    world.measure, mpc.compute = faulty_measure, counting_compute
    rec = RunLogRecorder()
    run_closed_loop(world, mpc, [task], rec, duration=duration, progress=False)
    log = rec.finish()
    assert log.n_solves >= 6, "the run is too short to see the recovery"
    assert np.all(np.isfinite(log.tau))
    assert np.all(log.fallback[list(FAULTY_SOLVES)])  # every solve on the faulty reading fell back
    assert not np.any(log.fallback[5:])  # and the MPC took over again afterwards
    assert not np.any(log.fallback[:2])
    if timing == "ideal":  # the arm held still through the fault (the approach barely started)
        assert np.max(np.abs(log.q[-1] - Q_HOME)) < 0.05


class SlowConstantController:
    """A stand-in controller for the loop's timing rule: each step takes ``sleep_s`` of wall time and returns
    a constant torque plan that differs from the safe hold by ``offset`` on the last joint."""

    def __init__(self, robot, settings: MPCSettings, sleep_s: float, offset: float = 0.5):
        self.robot, self.settings, self.sleep_s = robot, settings, sleep_s
        self.clipped_plans = 0
        self.offset = offset
        self.plans: list[np.ndarray] = []

    def compute(self, t, q, v, force, task):
        time.sleep(self.sleep_s)
        import pinocchio as pin

        u = pin.computeGeneralizedGravity(self.robot.model, self.robot.model.createData(), q)
        u[6] += self.offset
        self.plans.append(u)
        return StepOutput(TorquePlan(t, self.settings.dt, np.tile(u, (self.settings.n_nodes, 1))), None)


@pytest.mark.parametrize("timing", ["ideal", "measured"])
def test_a_plan_reaches_the_motors_after_its_measured_step_time(timing):
    """With measured timing the first plan is applied ceil(step time / 1 ms) physics steps after the
    measurement it was computed from (the safe hold acts until then); with ideal timing at once."""
    robot = build_robot()
    scene = load_scene("scenario1").without_tag("wall")
    task = plan_hole(robot, scene, 0, Q_HOME, TaskTiming())
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    ctrl = SlowConstantController(robot, MPCSettings(solve_timing=timing), sleep_s=0.0065)
    rec = RunLogRecorder()
    run_closed_loop(world, ctrl, [task], rec, duration=0.03, progress=False)
    log = rec.finish()
    expected = 0 if timing == "ideal" else math.ceil(log.solve_ms[0] - 1e-9)
    assert timing == "ideal" or expected >= 7  # the sleep alone is 6.5 ms
    # the command carries the plan's offset on joint 7 from step `expected` on, the hold before it
    applied = np.flatnonzero(np.abs(log.tau[:, 6] - ctrl.plans[0][6]) < 1e-6)
    assert applied.size and applied[0] == expected, (applied[:3], expected, log.solve_ms[:2])
    # a step longer than the 5 ms period is a counted deadline miss only with measured timing
    assert bool(log.deadline_miss[0]) == (timing == "measured")


def test_constrained_pair_distance_is_logged():
    import pinocchio as pin

    from deburr.models.robot import FOREARM

    robot = build_robot()
    scene = load_scene("scenario1")
    task = plan_hole(robot, scene, 0, Q_HOME, TaskTiming())
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    cm = build_collision_model(robot, scene)
    pairs = ((FOREARM, "wall"),)
    settings = MPCSettings(solve_timing="ideal", collision_pairs=pairs)
    mpc = ForceFeedbackMPC(robot, cm, settings, Q_HOME)
    rec = RunLogRecorder()
    run_closed_loop(world, mpc, [task], rec, duration=0.03, progress=False, collision_model=cm)
    log = rec.finish()
    assert log.pair_clearance.shape == (log.n_steps, 1) and np.all(np.isfinite(log.pair_clearance))
    # the first sample is the pair's distance at the start configuration, in the MPC's model
    data, gdata = robot.model.createData(), pin.GeometryData(cm.geom_model)
    pin.updateGeometryPlacements(robot.model, data, cm.geom_model, gdata, Q_HOME)
    d0 = pin.computeDistance(cm.geom_model, gdata, cm.pair_index(FOREARM, "wall")).min_distance
    assert log.pair_clearance[0, 0] == pytest.approx(d0, abs=1e-9) and 0.02 < d0 < 0.5
    assert log.meta["clearance_cutoff_m"] == 0.10
    assert log.meta["passes_completed"] == [False]  # stopped long before the passes


def test_scenario1_without_wall_watches_where_the_wall_would_be(tmp_path):
    from deburr.eval.runlog import RunLog
    from deburr.scenarios.config import RunConfig
    from deburr.scenarios.scenario1 import Condition, run_condition

    d = run_condition(Condition("3d", False), tmp_path / "run", RunConfig.preset("scenario1", solve_timing="ideal"),
                      duration=0.03, video=False, progress=False)
    log = RunLog.load(d)
    assert log.meta["collision_pairs"] == []
    assert log.clearance_pairs == [("link5", "wall", False)]
    assert np.all(np.isfinite(log.pair_clearance)) and log.pair_clearance.shape == (log.n_steps, 1)
    assert log.meta["truncated"] is True and log.meta["duration_full_s"] > 10


class RejectingController(SlowConstantController):
    """The constant plan on its first step, then every plan rejected (no plan, as a rejected solve gives)."""

    def compute(self, t, q, v, force, task):
        out = super().compute(t, q, v, force, task)
        return out if len(self.plans) == 1 else StepOutput(None, None, "torque plan at 2.00 x the limits")


@pytest.mark.parametrize("horizon_s", [0.05, 0.3])
def test_a_rejected_plan_lets_the_last_accepted_one_run_on_until_its_horizon_ends(horizon_s):
    """A rejected solve does not stop the arm at once: the last accepted plan keeps its torques while its horizon
    lasts (it would between two solves as well), at most STALE_PLAN_MAX_S (50 ms); beyond it the safe hold takes
    over."""
    robot = build_robot()
    scene = load_scene("scenario1").without_tag("wall")
    task = plan_hole(robot, scene, 0, Q_HOME, TaskTiming())
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    settings = replace(MPCSettings(solve_timing="ideal"), horizon_s=horizon_s, n_nodes=5)  # a 50 or 300 ms plan
    ctrl = RejectingController(robot, settings, sleep_s=0.0)
    rec = RunLogRecorder()
    run_closed_loop(world, ctrl, [task], rec, duration=0.08, progress=False)
    log = rec.finish()
    assert log.n_solves >= 10 and np.all(log.fallback[1:]) and not log.fallback[0]
    follows = np.abs(log.tau[:, 6] - ctrl.plans[0][6]) < 1e-6
    assert np.all(follows[:50])  # through the rejections, for 50 ms
    assert not np.any(follows[60:])  # then the hold (the rate limiter smooths the switch)


class LeadController(SlowConstantController):
    """Plans that start ``lead`` seconds after their measurement (the MPC's latency compensation), each with its
    own offset on the last joint (the k-th plan: 0.1 k)."""

    def __init__(self, robot, settings: MPCSettings, lead: float):
        super().__init__(robot, settings, sleep_s=0.0)
        self.lead = lead

    def compute(self, t, q, v, force, task):
        self.offset = 0.1 * (len(self.plans) + 1)
        out = super().compute(t, q, v, force, task)
        return StepOutput(replace(out.plan, t_solve=t + self.lead), None)


def test_a_plan_that_starts_later_is_applied_from_its_start_and_the_rate_is_kept():
    """A plan solved for a later start (t_solve = t + 2 ms) reaches the motors at that start, not when it is ready;
    with a 2 ms period the next solve still starts on time at the step the previous plan comes in (500 Hz, not a
    solve every 3 ms)."""
    robot = build_robot()
    scene = load_scene("scenario1").without_tag("wall")
    task = plan_hole(robot, scene, 0, Q_HOME, TaskTiming())
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    settings = replace(MPCSettings(solve_timing="ideal"), rate_hz=500.0, horizon_s=0.03)
    ctrl = LeadController(robot, settings, lead=0.002)
    rec = RunLogRecorder()
    run_closed_loop(world, ctrl, [task], rec, duration=0.02, progress=False)
    log = rec.finish()
    assert log.n_solves == 10
    np.testing.assert_allclose(log.solve_t, 0.002 * np.arange(10), atol=1e-12)
    for k in range(3):  # plan k runs from 2 (k + 1) ms to the next one's start
        on = np.flatnonzero(np.abs(log.tau[:, 6] - ctrl.plans[k][6]) < 1e-6)
        assert on.size and on[0] == 2 * (k + 1), (k, on[:3])


class FlailingController(SlowConstantController):
    """Plans that drive joint 1 hard (a controller that lost the arm): +40 N m over gravity compensation."""

    def compute(self, t, q, v, force, task):
        out = super().compute(t, q, v, force, task)
        us = out.plan.us.copy()
        us[:, 0] += 40.0
        return StepOutput(replace(out.plan, us=us), None)


def test_the_velocity_reflex_stops_the_arm_for_the_rest_of_the_hole():
    """A joint speed beyond the Panda's limit stops the arm (the safe hold, no more solves) for the rest of that
    hole's task; the hole is marked (reflex_stop_s) and fails; the speed then falls back under the limit."""
    from deburr.eval.metrics import hole_metrics
    from deburr.models.robot import VELOCITY_LIMIT

    robot = build_robot()
    scene = load_scene("scenario1").without_tag("wall")
    task = plan_hole(robot, scene, 0, Q_HOME, TaskTiming())
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    ctrl = FlailingController(robot, MPCSettings(solve_timing="ideal"), sleep_s=0.0, offset=0.0)
    rec = RunLogRecorder()
    rec.meta["holes"] = [{"name": task.hole.name, "axis": list(task.n)}]
    run_closed_loop(world, ctrl, [task], rec, duration=0.6, progress=False)
    log = rec.finish()
    t_stop = log.meta["reflex_stop_s"][0]
    assert t_stop is not None and 0.0 < t_stop < 0.4
    k = int(round(t_stop / log.dt))
    ratio = np.abs(log.v) / VELOCITY_LIMIT
    assert ratio[:k].max() <= 1.0 < ratio[k].max()  # stopped at the first step beyond the limit
    assert np.all(log.solve_t < t_stop) and ratio[-50:].max() < 0.2  # no solve after it, the arm held
    m = hole_metrics(log, 0, include_unassigned=True)
    assert m["reflex_stop_s"] == t_stop and not m["success"]


class FlailingWhile(SlowConstantController):
    """Flails (as FlailingController) while ``flail(t)``, else holds gravity compensation; counts resume() calls."""

    def __init__(self, robot, settings, flail):
        super().__init__(robot, settings, sleep_s=0.0, offset=0.0)
        self.flail = flail
        self.resumes = 0

    def resume(self):
        self.resumes += 1

    def compute(self, t, q, v, force, task):
        out = super().compute(t, q, v, force, task)
        if not self.flail(t):
            return out
        us = out.plan.us.copy()
        us[:, 0] += 40.0
        return StepOutput(replace(out.plan, us=us), None)


SHORT = TaskTiming(approach=0.2, precontact=0.1, insertion=0.1, pass_duration=0.1, retract=1.5)


def _reflex_run(flail):
    robot = build_robot()
    scene = load_scene("scenario1").without_tag("wall")
    task = plan_hole(robot, scene, 0, Q_HOME, SHORT)
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    ctrl = FlailingWhile(robot, MPCSettings(solve_timing="ideal"), flail)
    rec = RunLogRecorder()
    rec.meta["holes"] = [{"name": task.hole.name, "axis": list(task.n)}]
    run_closed_loop(world, ctrl, [task], rec, progress=False)
    return task, rec.finish(), ctrl


def test_after_a_reflex_stop_the_controller_takes_over_at_the_retract():
    """After a reflex stop the arm is held through the hole's contact phases; in the retract, at least
    REFLEX_RECOVERY_S after the stop, its force reference down and the arm at rest, the controller is resumed and
    solves again (so the retract brings the arm to the posture the next hole's motion starts from); the hole has
    failed all the same."""
    from deburr.eval.metrics import hole_metrics
    from deburr.scenarios.loop import REFLEX_RECOVERY_S, REFLEX_REST_SPEED

    task, log, ctrl = _reflex_run(lambda t: t < 0.15)
    t_stop, t_back = log.meta["reflex_stop_s"][0], log.meta["reflex_resumed_s"][0]
    assert t_stop is not None and t_back is not None and ctrl.resumes == 1
    assert t_back >= max(task.bounds[-2], t_stop + REFLEX_RECOVERY_S) - 1e-9
    assert not task.at(task.t0 + t_back).in_contact  # the retract's force reference is down
    assert np.abs(log.v[int(round(t_back / log.dt))]).max() < REFLEX_REST_SPEED
    assert not np.any((log.solve_t > t_stop) & (log.solve_t < t_back - 1e-9))  # held in between
    assert np.sum(log.solve_t >= t_back - 1e-9) > 10  # solving again
    assert not hole_metrics(log, 0, include_unassigned=True)["success"]


def test_a_second_reflex_stop_holds_the_arm_to_the_end_of_the_task():
    from deburr.models.robot import VELOCITY_LIMIT

    state = {"last": None, "back": None}

    def flail(t):  # before the first stop, and again from 50 ms after the controller took over
        if state["last"] is not None and t - state["last"] > 0.2:
            state["back"] = t
        state["last"] = t
        return t < 0.15 or (state["back"] is not None and t > state["back"] + 0.05)

    task, log, ctrl = _reflex_run(flail)
    t_stop, t_back = log.meta["reflex_stop_s"][0], log.meta["reflex_resumed_s"][0]
    assert t_back is not None and ctrl.resumes == 1
    later = np.abs(log.v[int(round(t_back / log.dt)):]) / VELOCITY_LIMIT
    t2 = int(np.flatnonzero(later.max(axis=1) > 1.0)[0]) * log.dt + t_back  # the second stop
    assert log.meta["reflex_stop_s"][0] == t_stop  # the first stop stays the hole's
    assert not np.any(log.solve_t > t2 + 1e-9)  # no solve after the second stop
    assert later[-50:].max() < 0.2  # held


def test_a_resumed_controller_anchors_the_tools_references_at_the_stopped_tool(robot):
    """ForceFeedbackMPC.resume: the next anchored phase's tip position and orientation references start at the
    measured tool (the joint reference at the measured q, as always) and fade into the task's; without resume only
    the joint reference is anchored."""
    from deburr.task.timeline import RETRACT

    scene = load_scene("scenario1").without_tag("wall")
    task = plan_hole(robot, scene, 0, Q_HOME, SHORT)
    mpc = ForceFeedbackMPC(robot, build_collision_model(robot, scene), MPCSettings(solve_timing="ideal"), Q_HOME)
    t = task.t0 + task.bounds[-2] + 0.6  # in the retract, its force down
    assert task.phase_at(t) == RETRACT and not task.at(t).in_contact
    q = np.asarray(Q_HOME, float) + 0.05  # a stopped arm, off the task's posture and its tool off the references
    plain = mpc._refs_at(t, task)
    before = mpc._anchored(t, q, task, plain)
    np.testing.assert_allclose(before.q_ref[0], q, atol=1e-12)
    np.testing.assert_allclose(before.p_ref, plain.p_ref, atol=1e-15)  # the tool's references untouched
    mpc.resume()
    after = mpc._anchored(t, q, task, mpc._refs_at(t, task))
    M = robot.tip_pose(q)
    np.testing.assert_allclose(after.q_ref[0], q, atol=1e-12)
    np.testing.assert_allclose(after.p_ref[0], M.translation, atol=1e-12)
    np.testing.assert_allclose(after.R_ref[0], M.rotation, atol=1e-9)
    assert np.linalg.norm(M.translation - plain.p_ref[0]) > 0.01  # a real offset, fading along the horizon
    d = np.linalg.norm(after.p_ref - plain.p_ref, axis=1)
    assert np.all(np.diff(d) <= 1e-12) and d[-1] < d[0]
    for R in after.R_ref:
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    T = mpc._anchor[4]
    late = mpc._anchored(t + T + 0.01, q, task, mpc._refs_at(t + T + 0.01, task))  # faded out
    np.testing.assert_allclose(late.p_ref, mpc._refs_at(t + T + 0.01, task).p_ref, atol=1e-15)


def test_a_compute_stall_delays_its_plan():
    """A stall of the controller's computer (ComputeStall) holds back the plan of the first step at or after its
    time by its duration, also with ideal timing, counted as a deadline miss; the previous plan runs on while its
    horizon lasts, then the safe hold (which starts from the last command: test_timeline_interp)."""
    robot = build_robot()
    scene = load_scene("scenario1").without_tag("wall")
    task = plan_hole(robot, scene, 0, Q_HOME, TaskTiming())
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    settings = replace(MPCSettings(solve_timing="ideal"), rate_hz=500.0, horizon_s=0.01, n_nodes=5)  # 10 ms plans
    ctrl = LeadController(robot, settings, lead=0.0)
    rec = RunLogRecorder()
    run_closed_loop(world, ctrl, [task], rec, duration=0.08, progress=False, stalls=(ComputeStall(0.0099, 0.04),))
    log = rec.finish()
    k = int(np.flatnonzero(log.solve_t >= 0.0099)[0])  # the stalled step: t = 10 ms
    assert log.solve_t[k] == pytest.approx(0.010) and log.deadline_miss[k] and not np.any(log.deadline_miss[:k])
    assert log.solve_ms[k] >= 40.0 and log.solve_t[k + 1] == pytest.approx(0.050)  # the next step after the stall
    tau6 = log.tau[:, 6]
    end = int(round(1e3 * (log.solve_t[k - 1] + settings.horizon_s)))  # the previous plan's horizon ends (18 ms)
    assert np.all(np.abs(tau6[10:end] - ctrl.plans[k - 1][6]) < 1e-9)  # it runs on through the stall till then
    assert np.all(np.abs(tau6[end:50] - ctrl.plans[k - 1][6]) > 1e-6)  # then the safe hold
    # the stalled plan reaches the motors at 10 + 40 ms, with the step made then (applied at once, ideal timing)
    assert abs(tau6[50] - ctrl.plans[k + 1][6]) < 1e-9


def test_the_loop_feeds_the_disturbance_observer_every_physics_step():
    """MPCSettings.disturbance_observer: the closed loop gives the observer every physics step's reading and the
    torque of the step before, and each solve's model carries its estimate (SoftContactDynamics.tau_ext)."""
    robot = build_robot()
    scene = load_scene("scenario1").without_tag("wall")
    task = plan_hole(robot, scene, 0, Q_HOME, TaskTiming())
    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    mpc = ForceFeedbackMPC(robot, build_collision_model(robot, scene),
                           MPCSettings(solve_timing="ideal", disturbance_observer=50.0), Q_HOME)
    seen = []
    real_compute = mpc.compute

    def compute(*args, **kwargs):
        out = real_compute(*args, **kwargs)
        seen.append((np.asarray(mpc.ocp.dyn.tau_ext).copy(), mpc.observer.estimate.copy()))
        return out

    mpc.compute = compute
    rec = RunLogRecorder()
    run_closed_loop(world, mpc, [task], rec, duration=0.1, progress=False)
    assert mpc.observer.samples == 99  # physics steps 1..99 (step 0 has no torque before it), the first sets p(0)
    assert len(seen) >= 10
    for used, est in seen[1:]:
        np.testing.assert_array_equal(used, est)
    # the world's friction and rotor inertia that the model lacks: a non-zero estimate, well within the limits
    assert 0.0 < np.abs(seen[-1][1]).max() < 0.5 * np.max(robot.torque_limit)
    np.testing.assert_array_equal(np.asarray(mpc.ocp.dyn.native.tau_ext), seen[-1][0])  # the native solve's copy


@pytest.mark.parametrize("native_step", [True, False])
def test_a_plan_carries_its_velocities_for_the_joint_damping(native_step):
    """MPCSettings.velocity_feedback: each accepted plan carries the solution's joint velocities and the gain, so
    the 1 kHz command damps about them (TorquePlan.command); 0 (the default) leaves the torques alone."""
    robot = build_robot()
    scene = load_scene("scenario1").without_tag("wall")
    task = plan_hole(robot, scene, 0, Q_HOME, TaskTiming())
    cm = build_collision_model(robot, scene)
    for kd in (0.0, 1.5):
        mpc = ForceFeedbackMPC(robot, cm, MPCSettings(solve_timing="ideal", velocity_feedback=kd,
                                                      native_step=native_step), Q_HOME)
        out = mpc.compute(0.0, Q_HOME, np.zeros(7), np.zeros(3), task)
        assert out.plan is not None and out.plan.kd == kd
        np.testing.assert_array_equal(out.plan.vs, np.asarray(out.result.xs)[:, 7:14])
        v = np.full(7, 0.1)
        expected = out.plan.torque(0.001) + kd * (out.plan.velocity(0.001) - v)
        np.testing.assert_allclose(out.plan.command(0.001, v), expected)
