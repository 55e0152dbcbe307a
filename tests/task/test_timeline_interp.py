"""The deburring timeline, torque interpolation and the safe fallback."""

import math
from dataclasses import replace

import numpy as np
import pytest

from deburr.control.interp import SafeHold, TorquePlan
from deburr.models.robot import Q_HOME, build_robot
from deburr.models.scene import load_scene
from deburr.task.timeline import DEBURRING, INSERTION, PRE_CONTACT, RETRACT, TRAJECTORY, HoleTask, TaskTiming


@pytest.fixture(scope="module")
def task():
    hole = load_scene("scenario1").holes[0]
    q_path = np.linspace(Q_HOME, Q_HOME + 0.1, 8)
    t_path = np.linspace(0.0, 3.0, 8)
    return HoleTask(hole, 0.005, q_path, t_path, TaskTiming())


def test_phases_in_order(task):
    b = task.bounds
    assert [task.phase_at(b[k] + 1e-6) for k in range(5)] == [TRAJECTORY, PRE_CONTACT, INSERTION, DEBURRING, RETRACT]
    assert task.duration == pytest.approx(3.0 + 1.5 + 1.5 + 10.0 + 1.5)


def test_force_ramp_and_contact_flag(task):
    t_ins = task.bounds[INSERTION]
    assert task.at(t_ins + 0.1).f_ref == pytest.approx(6.0)  # 60 N/s
    assert task.at(t_ins + 1.0).f_ref == pytest.approx(30.0)
    assert not task.at(task.bounds[PRE_CONTACT] + 0.1).in_contact
    assert task.at(t_ins + 0.01).in_contact
    assert task.at(task.bounds[DEBURRING] + 2.0).f_ref == 30.0


def test_passes_tilt_the_tool_without_spin(task):
    t_deb = task.bounds[DEBURRING]
    for k, tilt in enumerate((7.5, 15.0)):
        for s in (1.6, 2.2, 3.7):  # after the tilt ramp (TaskTiming.tilt_ramp = 1.5 s)
            ref = task.at(t_deb + k * 5.0 + s)
            z = ref.R_ref[:, 2]
            angle = math.degrees(math.acos(np.clip(z @ -task.n, -1, 1)))
            assert angle == pytest.approx(tilt, abs=1e-9)
            np.testing.assert_allclose(ref.p_ref, task.seat)  # the tip pivots in the seat
            # no spin about the hole axis: the tool x axis stays within the tilt of its start
            assert ref.R_ref[:, 0] @ task.R0[:, 0] > math.cos(math.radians(tilt)) - 1e-9


@pytest.mark.parametrize("clearance", [0.0, 0.005])
def test_precontact_descends_to_its_clearance_above_the_seat(task, clearance):
    task = HoleTask(task.hole, task.tip_radius, task.q_path, task.t_path,
                    replace(task.timing, approach_clearance=clearance), t0=task.t0)
    t_pre = task.bounds[PRE_CONTACT]
    top = task.at(t_pre + 0.1).p_ref
    bottom = task.at(task.bounds[INSERTION] - 1e-6).p_ref
    np.testing.assert_allclose(top, task.seat + 0.03 * task.n, atol=1e-12)
    np.testing.assert_allclose(bottom, task.seat + clearance * task.n, atol=1e-6)
    np.testing.assert_allclose(task.at_many([task.bounds[INSERTION] - 1e-6]).p_ref[0], bottom, atol=1e-12)
    # the insertion's own reference is the seat (the controller's guard descends to it from the clearance)
    np.testing.assert_allclose(task.at(task.bounds[INSERTION] + 1e-6).p_ref, task.seat, atol=1e-12)


def test_torque_plan_interpolates_linearly():
    us = np.array([[0.0] * 7, [1.0] * 7, [3.0] * 7])
    plan = TorquePlan(1.0, 0.02, us)
    np.testing.assert_allclose(plan.torque(1.0), 0.0)
    np.testing.assert_allclose(plan.torque(1.01), 0.5)
    np.testing.assert_allclose(plan.torque(1.03), 2.0)
    np.testing.assert_allclose(plan.torque(5.0), 3.0)  # beyond the plan: hold the last
    with pytest.raises(ValueError):
        TorquePlan(0.0, 0.02, np.array([[np.nan] * 7]))


def test_safe_hold_compensates_gravity_and_damps():
    robot = build_robot()
    hold = SafeHold(robot.model, torque_limit=robot.torque_limit)
    import pinocchio as pin

    g = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), Q_HOME)
    np.testing.assert_allclose(hold.torque(Q_HOME, np.zeros(7)), g, atol=1e-12)
    v = np.full(7, 0.1)
    assert np.all((hold.torque(Q_HOME, v) - g) < 0)  # opposes the motion


def test_safe_hold_starts_from_the_last_command_and_fades_to_gravity():
    """Engaged with the last torque the motors got, the hold gives exactly that torque at the latched posture and
    fades linearly to gravity compensation over fade_s; the posture and damping terms act throughout."""
    import pinocchio as pin

    robot = build_robot()
    hold = SafeHold(robot.model, torque_limit=robot.torque_limit, fade_s=0.2)
    g = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), Q_HOME)
    tau_last = g + np.array([3.0, -2.0, 1.0, 4.0, -1.0, 0.5, 0.2])
    hold.engage(Q_HOME, t=1.0, tau_last=tau_last)
    np.testing.assert_allclose(hold.torque(Q_HOME, np.zeros(7), t=1.0), tau_last, atol=1e-12)
    np.testing.assert_allclose(hold.torque(Q_HOME, np.zeros(7), t=1.1), 0.5 * (g + tau_last), atol=1e-12)
    np.testing.assert_allclose(hold.torque(Q_HOME, np.zeros(7), t=1.2), g, atol=1e-12)
    np.testing.assert_allclose(hold.torque(Q_HOME, np.zeros(7), t=5.0), g, atol=1e-12)
    dq = np.full(7, 0.01)
    np.testing.assert_allclose(hold.torque(Q_HOME + dq, np.zeros(7), t=1.2),
                               pin.computeGeneralizedGravity(robot.model, robot.model.createData(), Q_HOME + dq)
                               - hold.stiffness * dq, atol=1e-12)
    hold.engage(Q_HOME, t=2.0, tau_last=np.full(7, np.nan))  # a non-finite command is not held
    np.testing.assert_allclose(hold.torque(Q_HOME, np.zeros(7), t=2.0), g, atol=1e-12)
    with pytest.raises(ValueError):
        SafeHold(robot.model, fade_s=0.0)


def test_shifted_warm_start_matches_per_column_interpolation():
    """The vectorised shift equals a slow, obvious reference (np.interp column by column)."""
    from deburr.control.mpc import shifted_warm_start

    rng = np.random.default_rng(3)
    n, nx, nu, dt = 15, 17, 7, 0.02
    xs_prev, us_prev = rng.normal(size=(n + 1, nx)), rng.normal(size=(n, nu))
    x0 = rng.normal(size=nx)
    for t in (1.0, 1.005, 1.02, 1.037, 1.31, 2.0):
        ks = np.arange(n + 1) + (t - 1.0) / dt
        ref_x = np.array([np.interp(ks, np.arange(n + 1), xs_prev[:, j]) for j in range(nx)]).T
        ref_u = np.array([np.interp(ks[:-1], np.arange(n), us_prev[:, j]) for j in range(nu)]).T
        ref_x[0] = x0
        xs, us = shifted_warm_start(t, 1.0, xs_prev, us_prev, dt, x0)
        np.testing.assert_allclose(np.array(xs), ref_x, atol=1e-12)
        np.testing.assert_allclose(np.array(us), ref_u, atol=1e-12)


def test_joint_reference_matches_np_interp(task):
    for s in (-1.0, 0.0, 0.4, 1.234, 2.999, 3.0, 7.0):
        ref = np.array([np.interp(s, task.t_path, task.q_path[:, j]) for j in range(7)])
        q, v = task._q_ref(s)
        np.testing.assert_allclose(q, ref, atol=1e-12)
        if s in (0.0, 3.0):
            continue  # on the end points themselves the reference is at rest
        h = 1e-6  # the velocity is the slope of the interpolation (zero beyond the ends)
        fd = (np.array([np.interp(s + h, task.t_path, task.q_path[:, j]) for j in range(7)]) - ref) / h
        np.testing.assert_allclose(v, fd, atol=1e-6)


def test_rate_limiter_bounds_the_torque_step():
    from deburr.control.interp import RateLimiter

    lim = RateLimiter(1000.0, 0.001)  # at most 1 N m per step
    np.testing.assert_allclose(lim(np.zeros(7)), 0.0)
    out = lim(np.array([5.0, -5.0, 0.5, 0, 0, 0, 0]))
    np.testing.assert_allclose(out, [1.0, -1.0, 0.5, 0, 0, 0, 0])
    assert lim.limited_steps == 1
    for _ in range(4):
        out = lim(np.array([5.0, -5.0, 0.5, 0, 0, 0, 0]))
    np.testing.assert_allclose(out, [5.0, -5.0, 0.5, 0, 0, 0, 0])  # reaches the command, 1 N m per step


def test_at_many_equals_at(task):
    """The vectorised references equal the per-instant ones across every phase and both passes."""
    ts = np.concatenate([np.linspace(-0.5, task.duration + 0.5, 997), task.bounds, task.bounds + 1e-9,
                         task.t_path[[0, -1]]])
    refs = task.at_many(ts)
    assert len(refs) == ts.size
    for k, t in enumerate(ts):
        r = task.at(float(t))
        assert refs.phase[k] == r.phase and refs.prev_phase[k] == r.prev_phase
        assert refs.blend[k] == pytest.approx(r.blend, abs=1e-12)
        assert refs.f_ref[k] == pytest.approx(r.f_ref, abs=1e-12)
        assert bool(refs.in_contact[k]) == r.in_contact
        np.testing.assert_allclose(refs.p_ref[k], r.p_ref, atol=1e-12)
        np.testing.assert_allclose(refs.R_ref[k], r.R_ref, atol=1e-12)
        np.testing.assert_allclose(refs.q_ref[k], r.q_ref, atol=1e-12)
        np.testing.assert_allclose(refs.v_ref[k], r.v_ref, atol=1e-12)
        assert refs.row(k).phase == r.phase


def _posture_task(task):
    """``task`` with a made-up joint path of its passes: 12 azimuths per pass, smooth and periodic."""
    phi = np.linspace(0.0, 2 * math.pi, 12, endpoint=False)
    ring = 0.05 * np.stack([np.cos(phi + j) for j in range(7)], axis=1)
    pass_q = np.stack([Q_HOME + 0.3 + ring, Q_HOME + 0.35 + 2.0 * ring])
    return replace(task, tilt_limit_deg=np.full((2, 12), 20.0), pass_q=pass_q, seated_q=Q_HOME + 0.3)


def test_contact_phases_follow_the_joint_path_of_the_passes(task):
    """With a pass plan's joint path, the insertion's joint reference is the seated posture at rest and the
    deburring's the path at its azimuth (from the seated posture over the first tilt ramp): continuous, its velocity
    the rate of its position, the single-instant path equal to the vectorised one; without one, the pre-contact
    configuration at rest."""
    tp = _posture_task(task)
    tm = tp.timing
    ins = tp.bounds[INSERTION] + np.array([0.01, 0.7, tm.insertion - 1e-6])
    r = tp.at_many(ins)
    np.testing.assert_array_equal(r.q_ref, np.tile(tp.seated_q, (3, 1)))
    np.testing.assert_array_equal(r.v_ref, 0.0)
    ts = tp.bounds[DEBURRING] + np.linspace(0.0, tm.deburring - 1e-6, 4001)
    r = tp.at_many(ts)
    assert np.max(np.abs(np.diff(r.q_ref, axis=0))) < 5e-3  # no jump, the pass boundary and the wrap included
    np.testing.assert_allclose(r.q_ref[0], tp.seated_q, atol=1e-12)
    # the exact path: its velocity is the rate of its position (central differences off the samples' kinks), and
    # past the tilt ramp of pass 1 it is the path sample at its azimuth
    deb = np.full(len(ts), int(DEBURRING))
    h = 1e-6
    tc = (ts - tp.bounds[DEBURRING])[1:-1:7] + 1.3e-4
    one = deb[: len(tc)]
    fd = (tp.contact_posture_exact(one, tc + h)[0] - tp.contact_posture_exact(one, tc - h)[0]) / (2 * h)
    np.testing.assert_allclose(tp.contact_posture_exact(one, tc)[1], fd, atol=1e-5)
    assert np.abs(fd).max() > 0.05
    j = 5
    s_j = np.array([tm.pass_duration + tm.pass_duration * j / 12])
    np.testing.assert_allclose(tp.contact_posture_exact(deb[:1], s_j)[0][0], tp.pass_q[1, j], atol=1e-12)
    # the references read the tabulated path: within the table's interpolation error of the exact one
    q_x, v_x = tp.contact_posture_exact(deb, ts - tp.bounds[DEBURRING])
    assert np.abs(r.q_ref - q_x).max() < 1e-4
    assert np.median(np.abs(r.v_ref - v_x)) < 1e-6
    for k in (0, 900, 2000, 3999):
        np.testing.assert_allclose(tp.at(float(ts[k])).q_ref, r.q_ref[k], atol=1e-12)
        np.testing.assert_allclose(tp.at(float(ts[k])).v_ref, r.v_ref[k], atol=1e-12)
    plain = task.at_many(ts)
    np.testing.assert_array_equal(plain.q_ref, np.tile(task.q_path[-1], (len(ts), 1)))
    assert not task.has_contact_posture and tp.has_contact_posture


def test_references_on_a_controller_grid_equal_at_many(task):
    """HoleTask.at_grid(t, dt, m) (what a controller asks: its nodes t + k dt) gives at_many's rows, from the table by
    one strided slice where t and dt fall on its grid (within REF_TABLE_SNAP), computed otherwise; copies either way."""
    from deburr.task.timeline import REF_TABLE_SNAP

    tp = _posture_task(replace(task, t0=1.25))
    tp.tabulate(1e-3)
    names = ("phase", "prev_phase", "blend", "p_ref", "R_ref", "f_ref", "q_ref", "v_ref", "in_contact")
    cases = [(1.25 + 0.003 * j, 0.003, 11) for j in range(0, 6000, 97)]  # on the grid, 3 ms nodes
    cases += [(2.0 + 0.4 * REF_TABLE_SNAP, 0.002, 16), (3.0004, 0.003, 11), (2.0, 0.0025, 11),  # snapped, off, off
              (1.25 - 0.01, 0.003, 11), (1.25 + tp.duration + 0.99, 0.003, 11)]  # before t0, past the table
    for t, dt, m in cases:
        got, ref = tp.at_grid(t, dt, m), tp.at_many(t + dt * np.arange(m))
        for name in names:
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=f"{name} at {t}, {dt}")
    before = tp.at_grid(2.0, 0.003, 3).p_ref.copy()
    got = tp.at_grid(2.0, 0.003, 3)
    got.p_ref[:] = 0.0
    np.testing.assert_array_equal(tp.at_grid(2.0, 0.003, 3).p_ref, before)


def test_task_refs_replaced_copies_only_the_changed_fields(task):
    refs = task.at_many(task.t0 + 0.003 * np.arange(11))
    f = np.ones(11)
    out = refs.replaced(f_ref=f)
    assert out.f_ref is f and out.p_ref is refs.p_ref and refs.f_ref is not f
    slow = replace(refs, f_ref=f)
    assert type(out) is type(refs)
    assert all(getattr(out, k) is getattr(slow, k) for k in refs.__dataclass_fields__)
    with pytest.raises(TypeError, match="no field"):
        refs.replaced(force=f)


def test_a_bad_joint_path_of_the_passes_is_refused(task):
    tp = _posture_task(task)
    with pytest.raises(ValueError, match="come together"):
        replace(task, tilt_limit_deg=tp.tilt_limit_deg, pass_q=tp.pass_q)
    with pytest.raises(ValueError, match="pass_q"):
        replace(tp, pass_q=tp.pass_q[:, :6])
    bad = tp.pass_q.copy()
    bad[0, 3, 2] = np.nan
    with pytest.raises(ValueError, match="pass_q"):
        replace(tp, pass_q=bad)


def test_tabulated_references_equal_the_computed_ones(task):
    """After HoleTask.tabulate, times on its grid read the table: exactly the references of the grid time (a time
    within REF_TABLE_SNAP of it, as a controller's t + k dt comes out of floating point); any other time, or one
    beyond the table, is computed as before. A task copied with a moved hole has no table."""
    from deburr.task.timeline import REF_TABLE_SNAP

    tp = _posture_task(replace(task, t0=1.25))
    step = 1e-3
    k = np.arange(1250, int((1.25 + tp.duration) / step) + 5, 7)
    grid = k * step
    before = tp.at_many(grid)
    tp.tabulate(step)
    jitter = grid + np.where(k % 2 == 0, 0.4, -0.4) * REF_TABLE_SNAP  # within the snap of the grid
    for ts in (grid, jitter):
        got = tp.at_many(ts)
        for name in ("phase", "prev_phase", "blend", "p_ref", "R_ref", "f_ref", "q_ref", "v_ref", "in_contact"):
            np.testing.assert_array_equal(getattr(got, name), getattr(before, name), err_msg=name)
    # the table's rows come as copies
    got = tp.at_many(grid[:3])
    got.p_ref[:] = 0.0
    np.testing.assert_array_equal(tp.at_many(grid[:3]).p_ref, before.p_ref[:3])
    # off the grid, before t0 or past the margin: computed
    for ts in (grid[:50] + 3e-4, grid[:5] - 0.01, np.array([1.25 + tp.duration + 1.5])):
        ref = _posture_task(replace(task, t0=1.25)).at_many(ts)
        got = tp.at_many(ts)
        np.testing.assert_array_equal(got.q_ref, ref.q_ref)
        np.testing.assert_array_equal(got.R_ref, ref.R_ref)
    assert getattr(replace(tp, t0=1.25), "_ref_table", None) is None
    with pytest.raises(ValueError):
        tp.tabulate(0.0)


def test_torque_plan_command_damps_about_the_planned_velocity():
    """TorquePlan.command: the interpolated torque plus kd (v_plan(t) - v); without velocities or gain, or with a
    non-finite reading, the torque alone; malformed velocities are refused."""
    us = np.array([[0.0] * 7, [1.0] * 7, [3.0] * 7])
    vs = np.array([[0.0] * 7, [0.2] * 7, [0.4] * 7, [0.4] * 7])
    plan = TorquePlan(1.0, 0.02, us, vs=vs, kd=2.0)
    v = np.full(7, 0.05)
    np.testing.assert_allclose(plan.velocity(1.01), 0.1)
    np.testing.assert_allclose(plan.command(1.01, v), 0.5 + 2.0 * (0.1 - 0.05))
    np.testing.assert_allclose(plan.velocity(9.0), 0.4)  # beyond the horizon: the last node's
    np.testing.assert_allclose(plan.command(1.01, np.full(7, np.nan)), plan.torque(1.01))
    np.testing.assert_allclose(TorquePlan(1.0, 0.02, us, vs=vs).command(1.01, v), plan.torque(1.01))
    np.testing.assert_allclose(TorquePlan(1.0, 0.02, us).command(1.01, v), plan.torque(1.01))
    with pytest.raises(ValueError):
        TorquePlan(1.0, 0.02, us, vs=vs[:3])
    with pytest.raises(ValueError):
        TorquePlan(1.0, 0.02, us, vs=vs, kd=-1.0)


def test_an_unchecked_torque_plan_commands_what_a_checked_one_does():
    """TorquePlan.unchecked (for arrays the native step has checked) is the same plan without the constructor's
    checks: equal fields, equal torques and commands."""
    us = np.array([[0.0] * 7, [1.0] * 7, [3.0] * 7])
    vs = np.array([[0.0] * 7, [0.2] * 7, [0.4] * 7, [0.4] * 7])
    a, b = TorquePlan(1.0, 0.02, us, vs=vs, kd=2.0), TorquePlan.unchecked(1.0, 0.02, us, vs=vs, kd=2.0)
    assert type(b) is TorquePlan and b.t_end == a.t_end
    for t in (0.9, 1.0, 1.013, 1.05, 2.0):
        np.testing.assert_array_equal(b.torque(t), a.torque(t))
        np.testing.assert_array_equal(b.command(t, np.full(7, 0.05)), a.command(t, np.full(7, 0.05)))
    assert TorquePlan.unchecked(1.0, 0.02, us).vs is None
