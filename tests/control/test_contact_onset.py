"""The controller's guarded contact onset and its collision-recovery bounds.

Guarded onset: in a contact phase the soft-contact model takes over only once the measured normal force reaches
``contact_onset_N``; before, the references are the pre-contact ones, going on past the seat at ``guard_speed``,
and the force ramp starts at the touch. Recovery: a collision pair already inside its margin at the measured q
gets per-node bounds the QP can meet, instead of the margin on the (fixed) first node. Anchoring: the joint reference
of a trajectory-following phase starts at the measured configuration and fades into the task's path.
Seat spring: from the first deburring step the controller regulates the measured force plus seat_stiffness times the
tip's in-plane displacement from the seat registered then, and the plan leans the tip back toward it.
"""

import numpy as np
import pytest

from deburr.control.mpc import COLLISION_RECOVERY_TOL, ForceFeedbackMPC, MPCSettings
from deburr.models.geometry import build_collision_model
from deburr.models.scene import load_scene
from deburr.ocp.phases import Phase
from deburr.models.errors import ConfigError
from deburr.planning.passes import seated_posture
from deburr.scenarios.scenario2 import load_motions, shipped_motions
from deburr.task.timeline import HoleTask, TaskTiming


@pytest.fixture(scope="module")
def workpiece(robot):
    scene = load_scene("workpiece")
    return scene, build_collision_model(robot, scene, tip_plates=True)


@pytest.fixture(scope="module")
def task(robot, workpiece):
    scene, _ = workpiece
    q = np.array(scene.start_q, dtype=float)
    return HoleTask(scene.holes[0], robot.tool.tip_radius, np.array([q, q]), np.array([0.0, 1.0]), TaskTiming())


def _mpc(robot, cm, q0, **kw):
    s = MPCSettings(rate_hz=500.0, horizon_s=0.03, max_qp_iters=25, **kw)
    return ForceFeedbackMPC(robot, cm, s, q0)


def test_insertion_waits_for_the_touch_then_ramps_from_it(robot, workpiece, task):
    scene, cm = workpiece
    q0 = np.asarray(scene.start_q, dtype=float)  # the tip far from the seat
    mpc = _mpc(robot, cm, scene.start_q)
    s = mpc.settings
    t_ins = task.t0 + task.bounds[Phase.INSERTION]
    n = task.n
    free = np.zeros(3)
    # before any contact phase: the task's references unchanged
    pre = mpc._refs_at(t_ins - 0.1, task)
    assert mpc._guarded(t_ins - 0.1, q0, free, task, pre) is pre
    # in the air at the start of the insertion: pre-contact weights, no contact model, no force reference, the
    # position reference going on at guard_speed from where the pre-contact descent ended (approach_clearance above
    # the seat) to guard_depth past the seat
    for dt_in in (0.0, 0.1, 0.3):
        t = t_ins + dt_in
        refs = mpc._guarded(t, q0, free, task, mpc._refs_at(t, task))
        assert np.all(refs.phase == Phase.PRE_CONTACT) and not refs.in_contact.any()
        assert np.all(refs.f_ref == 0.0)
        ts = t + np.arange(mpc.N + 1) * s.dt
        c = task.timing.approach_clearance
        depth = np.minimum(s.guard_speed * (ts - t_ins), c + s.guard_depth)
        np.testing.assert_allclose(refs.p_ref, task.seat[None, :] + (c - depth)[:, None] * n, atol=1e-12)
        if dt_in == 0.0:  # continuous with the pre-contact descent's end
            np.testing.assert_allclose(refs.p_ref[0], mpc._refs_at(t_ins - 1e-9, task).p_ref[0], atol=1e-6)
    assert mpc.guarded_steps == 3
    # a force below the onset changes nothing; at the onset the contact phase takes over, its ramp from the touch
    t = t_ins + 0.35
    assert not mpc._guarded(t, q0, 0.5 * s.contact_onset_N * n, task, mpc._refs_at(t, task)).in_contact.any()
    t_touch = t_ins + 0.4
    nominal = mpc._refs_at(t_touch, task)
    refs = mpc._guarded(t_touch, q0, s.contact_onset_N * n, task, nominal)
    assert refs.in_contact.all() and np.all(refs.phase == Phase.INSERTION)
    ts = t_touch + np.arange(mpc.N + 1) * s.dt
    np.testing.assert_allclose(refs.f_ref, task.timing.force_rate * (ts - t_touch), atol=1e-12)
    assert nominal.f_ref[0] == pytest.approx(task.timing.force_rate * 0.4)  # the timeline's ramp had gone on
    # latched: the force may drop (the tip bouncing) without going back to the guard
    t = t_touch + 0.1
    assert mpc._guarded(t, q0, free, task, mpc._refs_at(t, task)).in_contact.all()
    # the next contact phase is guarded again
    t_out = task.t0 + task.duration - 0.01
    assert not mpc._refs_at(t_out, task).in_contact[0]
    mpc._guarded(t_out, q0, free, task, mpc._refs_at(t_out, task))
    refs = mpc._guarded(t_ins, q0, free, task, mpc._refs_at(t_ins, task))
    assert not refs.in_contact.any()


def test_touch_at_the_phase_start_keeps_the_timeline_ramp(robot, workpiece, task):
    scene, cm = workpiece
    q0 = np.asarray(scene.start_q, dtype=float)  # the tip far from the seat
    mpc = _mpc(robot, cm, scene.start_q)
    t_ins = task.t0 + task.bounds[Phase.INSERTION]
    nominal = mpc._refs_at(t_ins, task)
    refs = mpc._guarded(t_ins, q0, 5.0 * task.n, task, nominal)
    assert refs is nominal


def test_onset_zero_switches_with_the_phase(robot, workpiece, task):
    scene, cm = workpiece
    q0 = np.asarray(scene.start_q, dtype=float)  # the tip far from the seat
    mpc = _mpc(robot, cm, scene.start_q, contact_onset_N=0.0)
    t_ins = task.t0 + task.bounds[Phase.INSERTION]
    nominal = mpc._refs_at(t_ins + 0.2, task)
    assert mpc._guarded(t_ins + 0.2, q0, np.zeros(3), task, nominal) is nominal


def test_a_touch_at_the_seat_counts_at_the_lower_onset(robot, workpiece, task):
    """Within contact_onset_seat_radius of the seat, contact_onset_seat_N is the touch; away from it, only
    contact_onset_N is (the tip resting on its countersink at 1-2 N, Scenario 2's hole 1)."""
    scene, cm = workpiece
    mpc = _mpc(robot, cm, scene.start_q)
    s = mpc.settings
    assert 0.0 < s.contact_onset_seat_N < s.contact_onset_N
    def tip_at(p, q):  # damped least squares on the tip position, from a seated configuration
        for _ in range(50):
            e = p - robot.tip_pose(q).translation
            J = robot.tip_jacobian(q)
            q = q + J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(3), e)
        assert np.linalg.norm(p - robot.tip_pose(q).translation) < 1e-6
        return q

    q_seat = tip_at(task.seat, _inside_configuration())
    q_above = tip_at(task.seat + 1.5 * s.contact_onset_seat_radius * task.n, q_seat)  # near, but outside the radius
    q_far = np.asarray(scene.start_q, dtype=float)
    t_ins = task.t0 + task.bounds[Phase.INSERTION]
    t = t_ins + 0.3
    f_low = 0.5 * (s.contact_onset_seat_N + s.contact_onset_N) * task.n  # between the two onsets
    assert not mpc._guarded(t, q_far, f_low, task, mpc._refs_at(t, task)).in_contact.any()
    assert not mpc._guarded(t, q_above, f_low, task, mpc._refs_at(t, task)).in_contact.any()
    below = 0.9 * s.contact_onset_seat_N * task.n
    assert not mpc._guarded(t, q_seat, below, task, mpc._refs_at(t, task)).in_contact.any()
    t2 = t + 0.01
    refs = mpc._guarded(t2, q_seat, f_low, task, mpc._refs_at(t2, task))
    assert refs.in_contact.all() and mpc._touch_t == t2
    # off: the seat does not lower the onset
    mpc0 = _mpc(robot, cm, scene.start_q, contact_onset_seat_N=0.0)
    assert not mpc0._guarded(t, q_seat, f_low, task, mpc0._refs_at(t, task)).in_contact.any()


def _inside_configuration():
    """The seated configuration of the shipped hole-1 motion (its pull-out starts there): the wrist and the tool
    work a few mm from the ribs and the plate."""
    from deburr.scenarios.scenario2 import load_motions, shipped_motions

    scene = load_scene("workpiece")
    motions = load_motions(shipped_motions(), scene, scene.start_q)
    return motions[0]["q_retract"][0]


def _inside_mpc(robot, cm, q, gap=0.002, **kw):
    """An MPC whose collision margin is ``gap`` [m] more than the nearest pair's distance at q (so that pair is
    inside it), holding q (a task whose joint reference stays at q)."""
    from deburr.models.proximity import PairRanker

    ranker = PairRanker(robot, cm, 0.08)
    d_min = ranker.rank(q[None, :], "hole1", 1)[0].distance
    s = MPCSettings(rate_hz=500.0, horizon_s=0.03, max_qp_iters=25, collision="wholebody", collision_slots=4,
                    collision_eps_body=d_min + gap, collision_eps_tool=d_min + gap, collision_lookahead=False,
                    solve_budget=0.0, **kw)
    scene = load_scene("workpiece")
    task = HoleTask(scene.holes[0], robot.tool.tip_radius, np.array([q, q]), np.array([0.0, 1.0]), TaskTiming())
    return ForceFeedbackMPC(robot, cm, s, q), task, d_min + gap


def test_pair_inside_its_margin_gets_bounds_the_plan_can_meet(robot, workpiece):
    _, cm = workpiece
    q = _inside_configuration()
    mpc, task, eps = _inside_mpc(robot, cm, q)
    slots = mpc.select_pairs(q, "hole1")
    d0 = mpc.ranker.first_distances
    inside = [i for i, k in enumerate(slots) if k is not None and d0[k] < eps]
    assert inside and mpc.recovery_steps == 1
    exact = mpc.ranker.exact(q)
    lbs = _bounds(mpc)
    for i, k in enumerate(slots):
        if k is None:
            continue
        if i in inside:
            # met at node 0 (the measured state), flat at first, rising towards the margin
            assert lbs[0, i] == pytest.approx(exact[k] - COLLISION_RECOVERY_TOL, abs=1e-9)
            assert np.all(np.diff(lbs[:, i]) >= 0) and lbs[-1, i] < eps
            assert lbs[1, i] - lbs[0, i] < 0.01 * (eps - exact[k])
        else:
            assert np.all(lbs[:, i] == eps)
    # out of the margin again: the plain margin on every node
    far = mpc.select_pairs(load_scene("workpiece").start_q, "hole1")
    lbs = _bounds(mpc)
    for i, k in enumerate(far):
        if k is not None:
            assert np.all(lbs[:, i] == eps)
    assert mpc.recovery_steps == 1


def _bounds(mpc) -> np.ndarray:
    """(N+1, slots) lower bounds of the collision slots (handed to the native step, written to the Python
    constraints when the Python side next writes parameters: written here)."""
    mpc.ocp._flush_slots()
    return np.array([c.lb[c.n_fixed:] for c in mpc.ocp.collision_constraints])


def _worst_violation(mpc, res) -> float:
    """[m] the most a planned state's distance lies below its slot's bound, over nodes and slots."""
    slots = mpc.ocp.collision_slots()
    lbs = _bounds(mpc)
    d = np.array([mpc.ranker.exact(x[:7]) for x in res.xs])
    return max(float(np.max(lbs[:, i] - d[:, k])) for i, k in enumerate(slots) if k is not None)


def test_recovery_bounds_keep_the_qp_feasible(robot, workpiece):
    """Measured 2 mm inside the margin: with the margin on every node the QP is infeasible (the plan stays 2 mm
    below its bounds); with the recovery bounds the plan loses no ground on any node (at least the measured distance
    beyond node 1) and lags their rise by at most 0.25 mm (one cold-started solve, 25 ADMM iterations)."""
    pytest.importorskip("deburr.ocp.native_twin", reason="native extension not built")
    _, cm = workpiece
    q = _inside_configuration()
    out = {}
    for tau in (0.0, MPCSettings.collision_recovery_s):
        mpc, task, _ = _inside_mpc(robot, cm, q, collision_recovery_s=tau)
        res = mpc.compute(0.5, q, np.zeros(7), np.zeros(3), task).result
        out[tau] = _worst_violation(mpc, res)
    assert out[0.0] > 1e-3  # the margin on node 0 is out of reach: the plan stays below its bounds
    assert out[MPCSettings.collision_recovery_s] < 2.5e-4
    d0 = mpc.ranker.first_distances
    d = np.array([mpc.ranker.exact(x[:7]) for x in res.xs])
    for k in mpc.ocp.collision_slots():
        if k is not None and d0[k] < mpc.settings.collision_eps_body:
            assert np.all(d[2:, k] >= d0[k] - 2e-5)


def test_recovery_bounds_never_let_the_arm_creep_in(robot, workpiece):
    """Re-based on the measured distance at every step, bounds below it anywhere but the first nodes would let each
    plan end closer than measured, and the arm crept into the scene at that much per horizon (Scenario 2, hole 1:
    link 5 13 mm into its margin from rib_left in 1.8 s). Beyond node 1 the bounds are at least the measured distance
    (rising towards the margin); nodes 0 and 1 have the tolerance below it. Without the floor (collision_floor=False)
    that holds whatever the distance did before; with it (the default) the bounds of nodes 2.. also never go below
    the lowest they have been since the pair came inside its margin, so an arm that a plan let slip closer is pushed
    back instead of bounded from its new distance (ideal timing, unconverged QPs: link 5 went 11 mm past its margin
    in 0.35 s); out of the margin the floor is forgotten."""
    scene, cm = workpiece
    eps, tol = [0.005, 0.005], COLLISION_RECOVERY_TOL
    slots = [7, None]
    for floor in (False, True):
        mpc = _mpc(robot, cm, scene.start_q, collision="wholebody", collision_slots=2, collision_floor=floor)
        tk = np.arange(mpc.N + 1) * mpc.settings.dt
        lowest = np.inf
        for d in (0.003, 0.0031, 0.0024, 0.004, -0.002, 0.006, 0.002):
            mpc.ranker.first_distances = {7: d}
            b = mpc._recovery_bounds(slots, eps)
            if d >= 0.005:  # out of the margin: plain bounds, and the floor is forgotten
                assert b is None
                lowest = np.inf
                continue
            b = b[:, 0]
            recovery = 0.005 - (0.005 - d) * np.exp(-((tk / mpc.settings.collision_recovery_s) ** 2))
            np.testing.assert_allclose(b[:2], recovery[:2] - tol, atol=1e-12)
            expect = np.maximum(recovery[2:], min(lowest, 0.005)) if floor and np.isfinite(lowest) else recovery[2:]
            np.testing.assert_allclose(b[2:], expect, atol=1e-12)
            assert np.all(b[2:] >= d) and np.all(np.diff(b[2:]) >= 0) and b[-1] <= 0.005
            lowest = max(lowest if np.isfinite(lowest) else -np.inf, float(b[2:].min()))
        if floor:  # the drop from 3.1 to 2.4 mm and to -2 mm kept the earlier floor
            mpc.ranker.first_distances = {7: 0.004}
            mpc._recovery_bounds(slots, eps)
            mpc.ranker.first_distances = {7: 0.001}
            assert mpc._recovery_bounds(slots, eps)[2, 0] >= 0.004


def test_a_far_offset_fades_within_the_joint_speed_limits(robot, workpiece):
    """An arm far from its path (stopped by the reflex elsewhere) gets a longer fade: the reference's added rate
    stays within ANCHOR_SPEED_SHARE of every joint's speed limit, where 1 s would ask for several times them; the
    retract is anchored like the approach."""
    from deburr.control.mpc import ANCHOR_SPEED_SHARE

    scene, cm = workpiece
    mpc = _mpc(robot, cm, scene.start_q)
    qa = np.array(scene.start_q, dtype=float)
    task = HoleTask(scene.holes[0], robot.tool.tip_radius, np.array([qa, qa]), np.array([0.0, 20.0]), TaskTiming())
    q_far = qa + np.array([2.0, -1.5, 1.0, 0.5, -2.0, 1.0, 2.5])  # up to 2.5 rad away
    vlim = np.asarray(robot.model.velocityLimit)
    peak = 0.0
    for t in np.arange(0.0, 8.0, 0.05):
        refs = mpc._anchored(t, q_far, task, mpc._refs_at(t, task))
        if t == 0.0:
            np.testing.assert_allclose(refs.q_ref[0], q_far, atol=1e-12)
        peak = max(peak, float(np.max(np.abs(refs.v_ref) / vlim)))
    assert 0.3 * ANCHOR_SPEED_SHARE < peak <= ANCHOR_SPEED_SHARE + 1e-9
    # the retract: its reference starts at the arm as well
    t_ret = task.t0 + task.bounds[Phase.RETRACT] + 0.01
    refs = mpc._anchored(t_ret, q_far, task, mpc._refs_at(t_ret, task))
    np.testing.assert_allclose(refs.q_ref[0], q_far, atol=1e-12)


def test_trajectory_reference_starts_at_the_measured_configuration(robot, workpiece):
    scene, cm = workpiece
    mpc = _mpc(robot, cm, scene.start_q)
    qa = np.array(scene.start_q, dtype=float)
    qb = qa + 0.3
    task = HoleTask(scene.holes[0], robot.tool.tip_radius, np.array([qa, qb]), np.array([0.0, 2.0]), TaskTiming())
    T = mpc.settings.reference_blend_s
    q_meas = qa + np.linspace(-0.05, 0.05, 7)
    refs = mpc._anchored(0.0, q_meas, task, mpc._refs_at(0.0, task))
    np.testing.assert_allclose(refs.q_ref[0], q_meas, atol=1e-12)  # node 0: where the arm is
    # later steps: the offset measured at the start fades (smoothstep over T), whatever the arm does meanwhile
    t = 0.5 * T
    nominal = mpc._refs_at(t, task)
    refs = mpc._anchored(t, qb, task, nominal)
    np.testing.assert_allclose(refs.q_ref[0] - nominal.q_ref[0], 0.5 * (q_meas - qa), atol=1e-12)
    # v_ref carries the fade's rate: the difference of consecutive nodes over dt
    dt = mpc.settings.dt
    fd = (refs.q_ref[2] - refs.q_ref[0]) / (2 * dt)
    np.testing.assert_allclose(refs.v_ref[1], fd, atol=1e-6)
    assert mpc._anchored(T + 0.01, qb, task, nominal) is nominal  # faded out
    # leaving the phase forgets the anchor; a new task is anchored again
    t_pre = task.t0 + task.bounds[Phase.PRE_CONTACT]
    mpc._anchored(t_pre, qb, task, mpc._refs_at(t_pre, task))
    assert mpc._anchor is None
    task2 = HoleTask(scene.holes[1], robot.tool.tip_radius, np.array([qb, qa]), np.array([0.0, 2.0]), TaskTiming())
    refs = mpc._anchored(0.0, q_meas, task2, mpc._refs_at(0.0, task2))
    np.testing.assert_allclose(refs.q_ref[0], q_meas, atol=1e-12)
    # off: the path as it is
    mpc0 = _mpc(robot, cm, scene.start_q, reference_blend_s=0.0)
    nominal = mpc0._refs_at(0.0, task)
    assert mpc0._anchored(0.0, q_meas, task, nominal) is nominal


def test_a_pair_still_closing_in_may_brake(robot, workpiece):
    """Coming inside the margin while closing in at 20 mm/s (from the last step's distance, taken outside the margin),
    the bounds let the distance brake at COLLISION_BRAKE_ACC from that speed: a flat bound would be infeasible on
    the next nodes. With the floor (the default) the braking allowance of that first step is as deep as the pair may
    ever go while it stays inside: a later step closing in again is bounded by it, not by its own allowance."""
    from deburr.control.mpc import COLLISION_BRAKE_ACC

    scene, cm = workpiece
    for floor in (False, True):
        mpc = _mpc(robot, cm, scene.start_q, collision="wholebody", collision_slots=2, collision_floor=floor)
        eps, tol, slots = [0.005, 0.005], COLLISION_RECOVERY_TOL, [7, None]
        dt = mpc.settings.period
        d_out = 0.005 + 0.01 * dt  # just outside the margin
        mpc.ranker.first_distances = {7: d_out}
        assert mpc._recovery_bounds(slots, eps, 0.0) is None
        d = d_out - 0.02 * dt  # inside, 20 mm/s closer
        mpc.ranker.first_distances = {7: d}
        b = mpc._recovery_bounds(slots, eps, dt)[:, 0]
        tk = np.arange(mpc.N + 1) * mpc.settings.dt
        t_stop = 0.02 / COLLISION_BRAKE_ACC
        tb = np.minimum(tk, t_stop)
        brake = d - 0.02 * tb + 0.5 * COLLISION_BRAKE_ACC * tb**2
        recovery = 0.005 - (0.005 - d) * np.exp(-((tk / mpc.settings.collision_recovery_s) ** 2))
        want = np.minimum(recovery, brake)
        want[:2] -= tol
        np.testing.assert_allclose(b, want, atol=1e-12)
        assert np.all(b[2:] >= d - 0.02**2 / (2 * COLLISION_BRAKE_ACC) - 1e-12)  # at most the braking distance closer
        assert b[0] == pytest.approx(d - tol)  # met at node 0 by the measured distance
        assert np.all(np.diff(b[(tk <= t_stop) & (tk > tk[1])]) < 0)  # going on closing in while it brakes
        lowest = float(b[2:].min())
        # a plan that missed: 1 mm closer one step later, still closing in
        d2 = d - 0.001
        mpc.ranker.first_distances = {7: d2}
        b2 = mpc._recovery_bounds(slots, eps, 2 * dt)[:, 0]
        assert b2[0] == pytest.approx(d2 - tol)
        if floor:
            assert np.all(b2[2:] >= lowest - 1e-12)  # pushed back up to the first step's allowance
        else:
            assert b2[-1] < d2  # re-based: its own braking allowance below the new distance
        # moving away: no braking allowance
        mpc.ranker.first_distances = {7: d2 + 0.0005}
        b = mpc._recovery_bounds(slots, eps, 3 * dt)[:, 0]
        assert np.all(np.diff(b) >= 0)
        # no time given: no rate
        mpc.ranker.first_distances = {7: 0.0030}
        assert np.all(np.diff(mpc._recovery_bounds(slots, eps)[:, 0]) >= 0)


def test_the_seat_is_registered_at_the_first_deburring_step_and_each_task_has_its_own(robot, workpiece, task):
    scene, cm = workpiece
    k = 5000.0
    mpc = _mpc(robot, cm, scene.start_q, seat_stiffness=k)
    n = task.n
    f = 30.0 * n + np.array([0.3, -0.2, 0.0])
    q0 = np.array(scene.start_q, dtype=float)
    t_ins = task.t0 + task.bounds[Phase.INSERTION] + 0.5
    t_deb = task.t0 + task.bounds[Phase.DEBURRING] + 0.1
    mpc._touch_t = t_ins - 0.3
    # before the deburring phase (and without a touch) nothing is registered and the force is the measured one
    assert mpc._seat_spring(q0, f, task, mpc._refs_at(t_ins, task)) is f
    mpc._touch_t = None
    assert mpc._seat_spring(q0, f, task, mpc._refs_at(t_deb, task)) is f and mpc._seat is None
    mpc._touch_t = t_ins - 0.3
    # the first deburring step registers the tip as the seat: no displacement yet
    np.testing.assert_array_equal(mpc._seat_spring(q0, f, task, mpc._refs_at(t_deb, task)), f)
    p0 = robot.tip_pose(q0).translation
    off = p0 - task.seat
    np.testing.assert_allclose(mpc.seat_offsets, [off - n * (n @ off)], atol=1e-12)
    # a tip displaced from it: k times the in-plane displacement beyond the dead band added, the axial component
    # unchanged; within the dead band nothing
    q1 = q0 + np.array([0.004, -0.003, 0.002, 0.003, -0.002, 0.004, 0.001])
    d = robot.tip_pose(q1).translation - p0
    d = d - n * (n @ d)
    r, free = np.linalg.norm(d), mpc.settings.seat_deadband
    assert r > 2.0 * free > 0
    expected = f + k * (r - free) * d / r
    got = mpc._seat_spring(q1, f, task, mpc._refs_at(t_deb + 0.5, task))
    np.testing.assert_allclose(got, expected, atol=1e-9)
    assert n @ got == pytest.approx(n @ f)
    q_near = q0 + 0.5 * free / r * (q1 - q0)
    assert mpc._seat_spring(q_near, f, task, mpc._refs_at(t_deb + 0.5, task)) is f
    # the seat stays through the passes; another task registers its own
    got = mpc._seat_spring(q1, f, task, mpc._refs_at(t_deb + 5.0, task))
    np.testing.assert_allclose(got, expected, atol=1e-9)
    other = HoleTask(scene.holes[1], robot.tool.tip_radius, task.q_path, task.t_path, TaskTiming())
    np.testing.assert_array_equal(mpc._seat_spring(q1, f, other, mpc._refs_at(t_deb, other)), f)
    assert len(mpc.seat_offsets) == 2
    # off: the measured force whatever the displacement
    off_mpc = _mpc(robot, cm, scene.start_q, seat_stiffness=0.0)
    off_mpc._touch_t = t_ins - 0.3
    off_mpc._seat_spring(q0, f, task, off_mpc._refs_at(t_deb, task))
    assert off_mpc._seat_spring(q1, f, task, off_mpc._refs_at(t_deb + 0.5, task)) is f
    with pytest.raises(ConfigError, match="seat_stiffness"):
        MPCSettings(seat_stiffness=-1.0)
    with pytest.raises(ConfigError, match="seat_deadband"):
        MPCSettings(seat_deadband=float("nan"))


def test_a_tip_off_its_registered_seat_is_pushed_back_by_the_plan(robot, workpiece):
    """Seated at hole 1 (3D model, Scenario 2 settings), the tip 1 mm off the registered seat along e1: the first
    torque differs from the one without the seat spring by a generalised force whose work along the displacement is
    negative (the plan pushes the tip back), of the order of -k |J^T d|^2."""
    scene, cm = workpiece
    motions = load_motions(shipped_motions(), scene, np.array(scene.start_q))
    qs = seated_posture(robot, scene.holes[0], motions[0]["q"][-1], TaskTiming().standoff)
    task = HoleTask(scene.holes[0], robot.tool.tip_radius, np.array([qs, qs]), np.array([0.0, 1.0]), TaskTiming())
    t = task.t0 + task.bounds[Phase.DEBURRING] + 0.5
    f, v, k = 30.0 * task.n, np.zeros(7), 5000.0
    J = robot.tip_jacobian(qs)[:3]
    q1 = qs + np.linalg.pinv(J) @ (1e-3 * task.e1)
    u0 = {}
    for kk in (0.0, k):
        mpc = _mpc(robot, cm, qs, seat_stiffness=kk, solve_timing="ideal", solve_budget=0.0)
        mpc._touch_t = t - 1.0
        assert mpc.compute(t, qs, v, f, task).plan is not None  # registers the seat at qs
        for i in range(1, 4):
            out = mpc.compute(t + i * mpc.settings.dt, q1, v, f, task)
        u0[kk] = out.plan.us[0]
    work = (J.T @ task.e1) @ (u0[k] - u0[0.0])  # [N m per m of tip displacement along e1] x 1 m
    expected = -k * (1e-3 - mpc.settings.seat_deadband) * np.linalg.norm(J.T @ task.e1) ** 2
    assert 0.3 * expected > work > 2.0 * expected


def test_the_guard_goes_on_from_the_approach_clearance_to_guard_depth_past_the_seat(robot, workpiece, task):
    scene, cm = workpiece
    q0 = np.asarray(scene.start_q, dtype=float)  # the tip far from the seat
    c = 0.005
    t5 = HoleTask(task.hole, task.tip_radius, task.q_path, task.t_path, TaskTiming(approach_clearance=c))
    mpc = _mpc(robot, cm, scene.start_q)
    s = mpc.settings
    t_ins = t5.t0 + t5.bounds[Phase.INSERTION]
    for dt_in in (0.0, 0.3, 2.0):
        t = t_ins + dt_in
        refs = mpc._guarded(t, q0, np.zeros(3), t5, mpc._refs_at(t, t5))
        ts = t + np.arange(mpc.N + 1) * s.dt
        depth = np.minimum(s.guard_speed * (ts - t_ins), c + s.guard_depth)
        np.testing.assert_allclose(refs.p_ref, t5.seat[None, :] + (c - depth)[:, None] * t5.n, atol=1e-12)
    # continuous with the pre-contact descent's end, and at most guard_depth past the seat
    first = mpc._guarded(t_ins, q0, np.zeros(3), t5, mpc._refs_at(t_ins, t5)).p_ref[0]
    np.testing.assert_allclose(first, mpc._refs_at(t_ins - 1e-9, t5).p_ref[0], atol=1e-6)
    assert t5.n @ (refs.p_ref[-1] - t5.seat) == pytest.approx(-s.guard_depth)


def test_descent_velocity_moves_the_tip_along_its_reference(robot, workpiece, task):
    """MPCSettings.descent_velocity: during the pre-contact descent the joint velocity reference is the velocity that
    moves the tip at its reference's rate (J v = dp/dt to the damping's few per cent, no rotation), zero without; the
    trajectory phase's reference (the path's own velocity) is left alone."""
    import pinocchio as pin

    scene, cm = workpiece
    tm = task.timing
    t_mid = task.t0 + task.bounds[Phase.PRE_CONTACT] + 0.75 * tm.precontact  # the descent's fastest instant
    q = np.array(scene.start_q, dtype=float)
    off = _mpc(robot, cm, q)
    on = _mpc(robot, cm, q, descent_velocity=True)
    free = np.zeros(3)
    r0 = off._task_refs(t_mid, q, free, task)
    r1 = on._task_refs(t_mid, q, free, task)
    assert np.all(r0.phase == Phase.PRE_CONTACT) and np.allclose(r0.v_ref, 0.0)
    dp = np.gradient(r1.p_ref, on.settings.dt, axis=0)
    assert np.linalg.norm(dp[0]) > 0.03  # moving at a few cm/s
    data = robot.model.createData()
    pin.computeJointJacobians(robot.model, data, q)
    pin.framesForwardKinematics(robot.model, data, q)
    J = pin.getFrameJacobian(robot.model, data, robot.tip_frame, pin.LOCAL_WORLD_ALIGNED)
    for k in range(len(dp)):
        twist = J @ r1.v_ref[k]
        assert np.linalg.norm(twist[:3] - dp[k]) < 0.1 * np.linalg.norm(dp[k])
        assert np.linalg.norm(twist[3:]) < 0.05  # [rad/s] next to no rotation
    # in trajectory following the task's own (path) velocity stays
    t_traj = task.t0 + 0.5 * task.bounds[Phase.PRE_CONTACT]
    a, b = off._task_refs(t_traj, q, free, task), on._task_refs(t_traj, q, free, task)
    assert np.array_equal(a.v_ref, b.v_ref)


def test_contact_posture_weighs_the_pass_path_from_the_measured_configuration(robot, workpiece, task):
    """MPCSettings.contact_posture: only for a task with a joint path of its passes; its insertion reference starts
    at the measured configuration and fades into the seated posture; without the setting the task's own reference."""
    from dataclasses import replace as dc_replace

    scene, cm = workpiece
    q = np.array(scene.start_q, dtype=float)
    seated = q + 0.2
    path = dc_replace(task, tilt_limit_deg=np.full((2, 12), 20.0), pass_q=np.tile(seated, (2, 12, 1)),
                      seated_q=seated)
    on, off = _mpc(robot, cm, q, contact_posture=50.0), _mpc(robot, cm, q)
    assert on._contact_posture(path) == 50.0 and on._contact_posture(task) == 0.0 and off._contact_posture(path) == 0.0
    t_ins = path.t0 + path.bounds[Phase.INSERTION] + 0.01
    free = np.zeros(3)
    r_on = on._task_refs(t_ins, q, free, path)
    np.testing.assert_allclose(r_on.q_ref[0], q, atol=1e-6)  # anchored: from where the arm is
    assert np.all(np.abs(r_on.v_ref[1:] @ (seated - q)) > 0)  # ... moving towards the seated posture
    later = on._task_refs(t_ins + 1.2, q + 0.2, free, path)  # past the fade
    np.testing.assert_allclose(later.q_ref[0], seated, atol=1e-9)
    r_off = off._task_refs(t_ins, q, free, path)  # not anchored without the setting: the task's own reference
    np.testing.assert_allclose(r_off.q_ref[0], seated, atol=1e-12)
