"""The controller step in one native call equals the Python path: the same solution (to 1e-8) on a few replayed
steps, in contact (with the wall pair, while the phase weights blend) and out of contact, for the 1D and 3D models,
with the force-rate weights, with the friction cone across the switch into and out of contact, and with whole-body
collision slots that change between steps; a rejected plan leaves no trace (the next step warm-starts from the last
accepted one, with its duals); and the vectorised weights equal the per-node blend."""

from dataclasses import replace

import numpy as np
import pytest

import deburr.control.mpc as mpc_module
from deburr.bench.replay import deburring_pass
from deburr.control.mpc import ForceFeedbackMPC, MPCSettings
from deburr.models.errors import ConfigError
from deburr.models.geometry import build_collision_model
from deburr.models.scene import load_scene
from deburr.ocp.constraints import BIG, FrictionConeConstraint
from deburr.ocp.phases import (FORCE_RATE, PHASE_WEIGHTS, WEIGHT_COLUMNS, Phase, blend, node_weight_matrix,
                               phase_weights)
from deburr.scenarios.config import MPC_PRESETS, SCENARIO2_FORCE_RATE
from deburr.task.timeline import INSERTION, PRE_CONTACT

native = pytest.importorskip("deburr.native._native")


@pytest.fixture(scope="module")
def dpass(robot):
    # 0.05 s into the deburring phase: the weights still blend from the insertion's
    return deburring_pass(robot, load_scene("scenario1"), window_s=0.1, offset_s=0.05)


@pytest.fixture(scope="module")
def cm(robot):
    return build_collision_model(robot, load_scene("scenario1"))


def _mpcs(robot, cm, dpass, contact, **kw):
    # Scenario 2's controller without the solve budget (the wall time must not cut either solve), the wall pair, and
    # the paper's 3 SQP x 25 QP iterations (several linearisations per solve: the preset runs one)
    kw = {"collision_pairs": dpass.wall_pairs, "collision": "paper", "force_rate": 0.0, "max_sqp_iters": 3,
          "max_qp_iters": 25, "solver_threads": 1, **kw}
    s = replace(MPC_PRESETS["scenario2"], contact=contact, solve_budget=0.0, native_step=True, **kw)
    q0 = dpass.spline(dpass.t_start)
    fast = ForceFeedbackMPC(robot, cm, s, q0)
    ref = ForceFeedbackMPC(robot, cm, replace(s, backend="python", native_step=False), q0)
    assert fast._native_step is not None and ref._native_step is None and ref.ocp.backend == "python"
    return fast, ref


def _steps(dpass):
    rep = dpass.replay(period=0.002, n=3, seed=0)
    out = [(float(rep.t[i]), rep.q[i], rep.v[i], rep.force_world[i]) for i in range(3)]
    # then out of contact: the pre-contact blend, the same measured arm
    t_pre = dpass.task.t0 + dpass.task.bounds[PRE_CONTACT] + 0.1
    out += [(t_pre, rep.q[2], rep.v[2], np.zeros(3)), (t_pre + 0.002, rep.q[2], rep.v[2], np.zeros(3))]
    return out


@pytest.mark.parametrize("contact", ["3d", "1d"])
def test_native_step_equals_the_python_path(robot, cm, dpass, contact):
    fast, ref = _mpcs(robot, cm, dpass, contact)
    for t, q, v, f in _steps(dpass):
        a = fast.compute(t, q, v, f, dpass.task)
        b = ref.compute(t, q, v, f, dpass.task)
        assert a.plan is not None and b.plan is not None, (a.reason, b.reason)
        assert a.result.iters == b.result.iters
        np.testing.assert_allclose(a.result.xs, b.result.xs, rtol=0, atol=1e-8)
        np.testing.assert_allclose(a.result.us, b.result.us, rtol=0, atol=1e-8)
        np.testing.assert_allclose(a.plan.us, b.plan.us, rtol=0, atol=1e-8)
    # the contact state and anchor reached the native dynamics
    step = fast._native_step
    assert np.allclose(step.n, dpass.task.n)


def test_native_step_equals_the_native_python_path(robot, cm, dpass):
    """The same native models driven per node from Python (the previous controller) give the same solution."""
    fast, _ = _mpcs(robot, cm, dpass, "3d")
    s = replace(fast.settings, native_step=False)
    slow = ForceFeedbackMPC(robot, cm, s, dpass.spline(dpass.t_start))
    assert slow._native_step is None and slow.ocp.backend == "native"
    for t, q, v, f in _steps(dpass):
        a, b = fast.compute(t, q, v, f, dpass.task), slow.compute(t, q, v, f, dpass.task)
        np.testing.assert_allclose(a.result.xs, b.result.xs, rtol=0, atol=1e-10)
        np.testing.assert_allclose(a.result.us, b.result.us, rtol=0, atol=1e-10)


@pytest.mark.parametrize("dual_warm_start", ["shift", "reset"])
def test_dual_warm_start_options_solve(robot, cm, dpass, dual_warm_start):
    fast, _ = _mpcs(robot, cm, dpass, "3d", dual_warm_start=dual_warm_start, rho_update_interval=5, max_qp_iters=10,
                    rho=0.05)
    assert fast.ocp.solver.rho_update_interval == 5
    assert native.get_csqp_rho_base(fast.ocp.solver) == pytest.approx(0.05)
    for t, q, v, f in _steps(dpass)[:3]:
        out = fast.compute(t, q, v, f, dpass.task)
        assert out.plan is not None and np.all(np.isfinite(out.result.us))


_THREADS_CHECK = """
import os
from dataclasses import replace
import numpy as np
from deburr.bench.replay import deburring_pass
from deburr.control.mpc import ForceFeedbackMPC
from deburr.models.geometry import build_collision_model
from deburr.models.robot import build_robot
from deburr.models.scene import load_scene
from deburr.scenarios.config import MPC_PRESETS
robot = build_robot()
scene = load_scene("scenario1")
dp = deburring_pass(robot, scene, window_s=0.1, offset_s=0.05)
cm = build_collision_model(robot, scene)
s = replace(MPC_PRESETS["scenario2"], contact="3d", solve_budget=0.0, collision="paper",
            collision_pairs=dp.wall_pairs, solver_threads=1)
q0 = dp.spline(dp.t_start)
one = ForceFeedbackMPC(robot, cm, s, q0)
two = ForceFeedbackMPC(robot, cm, replace(s, solver_threads=2, adaptive_rho_tolerance=10**9), q0)
same = ForceFeedbackMPC(robot, cm, replace(s, solver_threads=2), q0)
auto = ForceFeedbackMPC(robot, cm, replace(s, solver_threads=0), q0)
assert one.ocp.problem.nthreads == 1 and two.ocp.problem.nthreads == 2
assert auto.ocp.threads == min(2, os.cpu_count() or 1)
assert one.ocp.solver.adaptive_rho_tolerance == 5 and two.ocp.solver.adaptive_rho_tolerance == 10**9
rep = dp.replay(period=0.002, n=3, seed=0)
for i in range(3):
    a = one.compute(float(rep.t[i]), rep.q[i], rep.v[i], rep.force_world[i], dp.task)
    b = same.compute(float(rep.t[i]), rep.q[i], rep.v[i], rep.force_world[i], dp.task)
    assert a.plan is not None and b.plan is not None and a.result.iters == b.result.iters
    assert np.max(np.abs(a.result.us - b.result.us)) < 1e-8, np.max(np.abs(a.result.us - b.result.us))
# the fixed-size QP kernels run with the threads too (the linearisation is what runs in parallel)
assert same.ocp.solver.used_fixed_size
print("ok")
"""


def test_solver_threads_and_fixed_rho_reach_the_solver():
    """MPCSettings.solver_threads sets the problem's threads (calc/calcDiff over the nodes in parallel: the same
    solution as one thread), adaptive_rho_tolerance the solver's. In a fresh process: Crocoddyl turns its
    multithreading off for good once a Python action model exists, as the other tests here build."""
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", _THREADS_CHECK], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]


def test_solver_threads_are_refused_where_they_cannot_run(robot, cm, dpass):
    for bad in ({"solver_threads": -1}, {"adaptive_rho_tolerance": 0}, {"solver_threads": 1.5}, {"min_qp_iters": -3},
                {"min_qp_iters": 2.5}):
        with pytest.raises(ConfigError):
            MPCSettings(**bad)
    s = replace(MPC_PRESETS["scenario2"], contact="3d", collision="paper", backend="python", native_step=False,
                solver_threads=2)
    with pytest.raises(ConfigError, match="one thread"):
        ForceFeedbackMPC(robot, cm, s, dpass.spline(dpass.t_start))
    # "auto" (0) falls back to one thread where the process cannot have more (a Python action model exists here)
    auto = ForceFeedbackMPC(robot, cm, replace(s, backend="native", native_step=True, solver_threads=0),
                            dpass.spline(dpass.t_start))
    assert auto.ocp.threads == 1


class _TiltedTask:
    """The deburring pass's task with another contact direction (the references unchanged)."""

    def __init__(self, task, n):
        self._task = task
        self.n = np.asarray(n, dtype=float) / np.linalg.norm(n)
        self.hole = task.hole
        self.t0, self.bounds = task.t0, task.bounds

    def at(self, t):
        return self._task.at(t)

    def at_many(self, ts):
        return self._task.at_many(ts)


def _switch_steps(dpass, tangential=0.0, task=None):
    """Steps across the switch into contact (pre-contact -> insertion, the weights blending from the pre-contact
    ones, whose force rate is 0) and back out (to pre-contact), the measured arm of the deburring pass; the
    measured force in contact has ``tangential`` x its normal part across the axis."""
    rep = dpass.replay(period=0.002, n=6, seed=1)
    task = task or dpass.task
    n = task.n
    t_perp = np.cross(n, [1.0, 0.0, 0.0])
    t_perp /= np.linalg.norm(t_perp)
    t_ins = task.t0 + task.bounds[INSERTION]
    times = [t_ins - 0.004, t_ins - 0.002, t_ins + 0.002, t_ins + 0.004, t_ins + 0.05, t_ins + 0.052,
             t_ins - 0.1, t_ins - 0.098]
    out = []
    for i, t in enumerate(times):
        ref = task.at(t)
        f_par = max(ref.f_ref, 5.0)
        f = (f_par * n + tangential * f_par * t_perp) if ref.in_contact else np.zeros(3)
        out.append((t, rep.q[i % 6], rep.v[i % 6], f))
    return out


def _assert_same_steps(fast, ref, steps, task, atol=1e-8):
    for t, q, v, f in steps:
        a, b = fast.compute(t, q, v, f, task), ref.compute(t, q, v, f, task)
        assert a.plan is not None and b.plan is not None, (t, a.reason, b.reason)
        assert a.result.iters == b.result.iters
        np.testing.assert_allclose(a.result.xs, b.result.xs, rtol=0, atol=atol)
        np.testing.assert_allclose(a.result.us, b.result.us, rtol=0, atol=atol)


@pytest.mark.parametrize("force_rate", [FORCE_RATE, SCENARIO2_FORCE_RATE])
def test_native_step_equals_the_python_path_with_the_force_rate(robot, cm, dpass, force_rate):
    """The force-rate column of the weights (scaled to the controller's force rate) reaches the native models:
    into contact the weights blend from the pre-contact ones (no force rate) to the insertion's."""
    fast, ref = _mpcs(robot, cm, dpass, "3d", force_rate=force_rate)
    steps = _switch_steps(dpass) + _steps(dpass)
    _assert_same_steps(fast, ref, steps, dpass.task)
    # the term is not idle where it is tested: without it the first blended contact step plans otherwise
    t, q, v, f = steps[2]
    assert dpass.task.at(t).in_contact and 0.0 < dpass.task.at(t).blend < 1.0
    other, _ = _mpcs(robot, cm, dpass, "3d", force_rate=0.0)
    with_rate, _ = _mpcs(robot, cm, dpass, "3d", force_rate=force_rate)
    a, b = with_rate.compute(t, q, v, f, dpass.task), other.compute(t, q, v, f, dpass.task)
    assert np.max(np.abs(a.result.us - b.result.us)) > 1e-4


def test_native_step_equals_the_python_path_with_the_friction_cone(robot, cm, dpass):
    """The cone's rows about the task's normal, switched on into contact and off again out of it. The measured
    force leans 0.5 x its normal part across the axis and mu_c is 0.2, so the cone binds in contact."""
    fast, ref = _mpcs(robot, cm, dpass, "3d", force_rate=SCENARIO2_FORCE_RATE, friction_cone=True,
                      friction_cone_mu=0.2)
    step = fast._native_step
    assert step.cone_mu == pytest.approx(0.2)
    # the hole's axis, then another one (the pyramid follows the normal)
    tilted = _TiltedTask(dpass.task, [0.2, -0.1, 1.0])
    steps = [(s, dpass.task) for s in _switch_steps(dpass, tangential=0.5)]
    steps += [(s, tilted) for s in _switch_steps(dpass, tangential=0.5, task=tilted)[2:6]]
    cone_rows = [(k, m.constraints.index(c), c) for k, m in enumerate(fast.ocp.models()) for c in m.constraints
                 if isinstance(c, FrictionConeConstraint)]
    assert [k for k, _, _ in cone_rows] == list(range(1, fast.N + 1))
    for (t, q, v, f), task in steps:
        a, b = fast.compute(t, q, v, f, task), ref.compute(t, q, v, f, task)
        assert a.plan is not None and b.plan is not None, (t, a.reason, b.reason)
        np.testing.assert_allclose(a.result.xs, b.result.xs, rtol=0, atol=1e-8)
        np.testing.assert_allclose(a.result.us, b.result.us, rtol=0, atol=1e-8)
        # the native bounds of the cone rows: ub 0 in contact, BIG in free motion
        in_contact = dpass.task.at(t).in_contact
        for k, _, con in cone_rows:
            start = sum(c.ng for c in fast.ocp.models()[k].constraints[: fast.ocp.models()[k].constraints.index(con)])
            ub = np.asarray(fast.ocp.native_models[k].g_ub)[start:start + con.ng]
            np.testing.assert_array_equal(ub, 0.0 if in_contact else BIG)
    assert fast.cone_violations == ref.cone_violations
    assert fast.cone_margin_max == pytest.approx(ref.cone_margin_max, abs=1e-8)
    # the cone binds: the same contact step without it plans otherwise
    free, _ = _mpcs(robot, cm, dpass, "3d", force_rate=SCENARIO2_FORCE_RATE)
    coned, _ = _mpcs(robot, cm, dpass, "3d", force_rate=SCENARIO2_FORCE_RATE, friction_cone=True,
                     friction_cone_mu=0.2)
    (t, q, v, f), _ = steps[2]
    a, b = coned.compute(t, q, v, f, dpass.task), free.compute(t, q, v, f, dpass.task)
    assert np.max(np.abs(a.result.xs[:, 14:] - b.result.xs[:, 14:])) > 1e-3


def _wholebody_steps(dpass):
    # the measured arm moved between steps so that the nearest pairs change (some slots are taken, some freed)
    rep = dpass.replay(period=0.002, n=6, seed=2)
    offsets = [np.zeros(7), np.array([0.0, 0.3, 0, 0, 0, 0, 0]), np.array([0.4, 0.0, 0, -0.3, 0, 0, 0]), np.zeros(7),
               np.array([0, 0, 0, 0, 0, 0.5, 0]), np.zeros(7)]
    return [(float(rep.t[i]), rep.q[i] + offsets[i], rep.v[i], rep.force_world[i]) for i in range(6)]


def test_native_step_equals_the_python_path_with_wholebody_slots(robot, cm, dpass):
    fast, ref = _mpcs(robot, cm, dpass, "3d", force_rate=SCENARIO2_FORCE_RATE, collision="wholebody",
                      collision_pairs=(), collision_slots=3, collision_activation=0.3, collision_eps_body=0.01,
                      collision_eps_tool=0.004, collision_rank_every=1)  # a ranking, and new slots, every step
    # the repeated-point calc skipped (calc_cache) changes coal's warm-started distance queries at the 1e-6 level
    # (test_calc_cache_changes_no_iterate_beyond_the_distance_tolerance): the step logic is compared without it
    fast._native_step.calc_cache = False
    seen = []
    for t, q, v, f in _wholebody_steps(dpass):
        a, b = fast.compute(t, q, v, f, dpass.task), ref.compute(t, q, v, f, dpass.task)
        assert a.plan is not None and b.plan is not None, (t, a.reason, b.reason)
        assert fast.ocp.collision_slots() == ref.ocp.collision_slots()
        np.testing.assert_allclose(a.result.xs, b.result.xs, rtol=0, atol=1e-8)
        np.testing.assert_allclose(a.result.us, b.result.us, rtol=0, atol=1e-8)
        seen.append(tuple(fast.ocp.collision_slots()))
    assert fast.slot_changes == ref.slot_changes >= 3 and len(set(seen)) >= 3
    # the native sets and bounds are those the Python constraints give once they catch up
    con = fast.ocp.collision_constraints[0]
    cs = fast.ocp._collision_sets[0]
    native_slots = [cs.slot(k) for k in range(len(cs))]
    lb_native = [np.asarray(m.g_lb).copy() for m in fast.ocp.native_models]
    fast.ocp._flush_slots()
    assert native_slots == [None if e is None else (e[2], e[3], e[5]) for e in con.slots]
    for m, lb in zip(fast.ocp.models(), lb_native):
        np.testing.assert_array_equal(np.concatenate([c.lb for c in m.constraints]), lb)


@pytest.mark.parametrize("native_step", [True, False])
def test_a_rejected_plan_leaves_no_trace(robot, cm, dpass, native_step, monkeypatch):
    """After a rejected plan the next step warm-starts from the last accepted one, shifted, with its duals (the
    cone binds, so they are not zero): it solves exactly as if the rejected step had not happened, not from a
    cold start (which used to cascade into rejections with a small QP cap)."""
    kw = {"force_rate": SCENARIO2_FORCE_RATE, "friction_cone": True, "friction_cone_mu": 0.2}
    steps = _switch_steps(dpass, tangential=0.5)[2:5]  # three contact steps, the cone binding
    rejecting, _ = _mpcs(robot, cm, dpass, "3d", **kw)
    clean, _ = _mpcs(robot, cm, dpass, "3d", **kw)
    cold, _ = _mpcs(robot, cm, dpass, "3d", **kw)
    if not native_step:
        rejecting, clean, cold = (ForceFeedbackMPC(robot, cm, replace(m.settings, native_step=False),
                                                   dpass.spline(dpass.t_start)) for m in (rejecting, clean, cold))
    (t0, q0, v0, f0), (t1, q1, v1, f1), (t2, q2, v2, f2) = steps
    t2 = t1 + 0.002  # within the horizon of the plan of t0 (beyond it a step starts cold)
    assert rejecting.compute(t0, q0, v0, f0, dpass.task).plan is not None
    duals = [np.array(y) for y in rejecting.ocp.solver.y]
    assert max(np.max(np.abs(y)) for y in duals if y.size) > 1e-6
    # a rejection of step 1 (every plan counts as beyond the torque limits)
    if native_step:
        rejecting._native_step.reject_ratio = 0.0
    else:
        monkeypatch.setattr(mpc_module, "TORQUE_REJECT_RATIO", 0.0)
    out = rejecting.compute(t1, q1, v1, f1, dpass.task)
    assert out.plan is None and "torque plan" in out.reason
    if native_step:
        rejecting._native_step.reject_ratio = mpc_module.TORQUE_REJECT_RATIO
    else:
        monkeypatch.undo()
    assert rejecting._last[0] == t0  # the last accepted plan is kept
    a = rejecting.compute(t2, q2, v2, f2, dpass.task)
    assert clean.compute(t0, q0, v0, f0, dpass.task).plan is not None
    b = clean.compute(t2, q2, v2, f2, dpass.task)
    assert a.plan is not None and b.plan is not None
    np.testing.assert_allclose(a.result.xs, b.result.xs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.result.us, b.result.us, rtol=0, atol=1e-12)
    # which is not what a cold start gives
    c = cold.compute(t2, q2, v2, f2, dpass.task)
    assert np.max(np.abs(c.result.us - b.result.us)) > 1e-6


@pytest.mark.parametrize("native_step", [True, False])
def test_after_a_gap_longer_than_the_horizon_a_step_starts_cold(robot, cm, dpass, native_step):
    """Once the last accepted plan's horizon is over (the arm held meanwhile: a reflex stop), a step solves as a fresh
    controller does from the same state: no warm start, zero duals (the cone binds, so the kept ones are not)."""
    kw = {"force_rate": SCENARIO2_FORCE_RATE, "friction_cone": True, "friction_cone_mu": 0.2}
    (t0, q0, v0, f0), _, (t2, q2, v2, f2) = _switch_steps(dpass, tangential=0.5)[2:5]
    stale, _ = _mpcs(robot, cm, dpass, "3d", **kw)
    fresh, _ = _mpcs(robot, cm, dpass, "3d", **kw)
    if not native_step:
        stale, fresh = (ForceFeedbackMPC(robot, cm, replace(m.settings, native_step=False), dpass.spline(dpass.t_start))
                        for m in (stale, fresh))
    assert stale.compute(t0, q0, v0, f0, dpass.task).plan is not None
    assert max(np.max(np.abs(y)) for y in stale.ocp.solver.y if y.size) > 1e-6
    t_late = t2 + stale.settings.horizon_s + 0.01  # the plan of t0 no longer covers it
    a = stale.compute(t_late, q2, v2, f2, dpass.task)
    b = fresh.compute(t_late, q2, v2, f2, dpass.task)
    assert a.plan is not None and b.plan is not None
    np.testing.assert_allclose(a.result.xs, b.result.xs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.result.us, b.result.us, rtol=0, atol=1e-12)


def test_native_step_is_the_default_and_takes_every_feature():
    s = MPCSettings()
    assert s.native_step
    assert all(p.native_step for p in MPC_PRESETS.values())
    # nothing refused any more: the force rate, the cone and the whole-body slots together
    replace(s, force_rate=1e-3, friction_cone=True, collision="wholebody")


def test_node_weight_matrix_equals_the_blend():
    rng = np.random.default_rng(0)
    prev = rng.integers(0, 5, 9)
    phase = np.minimum(prev + rng.integers(0, 2, 9), 4)
    s = rng.uniform(0, 1, 9)
    W = node_weight_matrix(prev, phase, s)
    W3 = node_weight_matrix(prev, phase, s, force_rate_scale=3.0)
    assert W.shape == (9, len(WEIGHT_COLUMNS)) == (9, native.WEIGHT_COLUMNS)
    for k in range(9):
        w = blend(PHASE_WEIGHTS[Phase(prev[k])], PHASE_WEIGHTS[Phase(phase[k])], s[k])
        if k < 8:
            row = [w.position, w.orientation, w.normal_force, w.tangential_force, w.state_q, w.state_v,
                   w.state_lambda, w.control, w.force_rate]
        else:
            c = w.state_terminal_scale
            row = [w.position_terminal, w.orientation_terminal, w.normal_force_terminal, w.tangential_force_terminal,
                   c * w.state_q, c * w.state_v, c * w.state_lambda, 0.0, 0.0]
        np.testing.assert_allclose(W[k], row, rtol=1e-15, atol=0)
        np.testing.assert_allclose(W3[k], row[:-1] + [3.0 * row[-1]], rtol=1e-15, atol=0)
    assert np.any(W[:-1, -1] > 0)
    # the contact posture weight (MPCSettings.contact_posture) raises state_q of the insertion and the deburring only
    Wp = node_weight_matrix(prev, phase, s, contact_posture=40.0)
    table = phase_weights(40.0)
    for k in range(9):
        w = blend(table[Phase(prev[k])], table[Phase(phase[k])], s[k])
        c = w.state_terminal_scale if k == 8 else 1.0
        np.testing.assert_allclose(Wp[k, WEIGHT_COLUMNS.index("state_q")], c * w.state_q, rtol=1e-15, atol=0)
    other = [j for j, name in enumerate(WEIGHT_COLUMNS) if name != "state_q"]
    np.testing.assert_array_equal(Wp[:, other], W[:, other])
    assert table[Phase.DEBURRING].state_q == PHASE_WEIGHTS[Phase.DEBURRING].state_q + 40.0
    assert table[Phase.RETRACT] == PHASE_WEIGHTS[Phase.RETRACT] and table[Phase.TRAJECTORY] == PHASE_WEIGHTS[Phase.TRAJECTORY]
    with pytest.raises(ConfigError, match="contact_posture"):
        phase_weights(-1.0)


def test_the_native_no_bound_is_the_python_one():
    assert native.NO_BOUND == BIG


def _predict_cases(dpass):
    rep = dpass.replay(period=0.002, n=1, seed=1)
    U = np.array([[1.0, -2.0, 0.5, 3.0, -1.0, 0.2, 0.7], [0.0, 1.0, -0.5, 2.0, 0.5, -0.2, 0.1]]) + 20.0
    for contact in (True, False):
        yield rep.q[0], rep.v[0], rep.force_world[0], contact, U


@pytest.mark.parametrize("contact_model", ["3d", "1d"])
def test_latency_prediction_native_equals_python(robot, cm, dpass, contact_model):
    """The predicted state (MPCSettings.latency_s) of the native step equals the Python reference's, in contact and
    in free motion (the force state zero there), and it is the model's own semi-implicit Euler: with h = 0 the
    state is the measured one."""
    fast, ref = _mpcs(robot, cm, dpass, contact_model)
    n = dpass.task.n
    for q, v, f, contact, U in _predict_cases(dpass):
        x = fast.x0(q, v, f)
        a, b = fast.predict(x, contact, n, U, 1e-3), ref.predict(x, contact, n, U, 1e-3)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)
        assert np.abs(a[7:14] - v).max() > 1e-4  # the torques moved the arm
        x_free = x.copy()
        if not contact:
            x_free[14:] = 0.0
            assert np.all(b[14:] == 0.0)
        np.testing.assert_allclose(fast.predict(x, contact, n, U, 0.0), x_free, rtol=0, atol=1e-15)
        # one step of h with torque u is the Python dynamics' integrate (a = aba(q, v, u + J^T f))
        dyn = ref.ocp.dyn
        dyn.set_contact_active(contact)
        step1 = dyn.integrate(dyn.create_context(), x_free, U[0], 1e-3)
        np.testing.assert_allclose(ref.predict(x, contact, n, U[:1], 1e-3), step1, rtol=0, atol=1e-12)


def test_a_step_with_latency_plans_from_the_predicted_state(robot, cm, dpass):
    """With latency_s the plan starts latency_s after its measurement (t_solve), once a plan runs to commit the
    torques in between; the first step (none yet) plans from the measurement. Its node 0 is the state predicted under
    the last plan's torques."""
    fast, _ = _mpcs(robot, cm, dpass, "3d", latency_s=0.002)
    steps = _steps(dpass)[:2]
    (t0, q0, v0, f0), (t1, q1, v1, f1) = steps
    first = fast.compute(t0, q0, v0, f0, dpass.task)
    assert first.plan.t_solve == t0 and fast.predicted_steps == 0
    committed = fast._committed(t1, t1 + 0.002)
    np.testing.assert_allclose(committed[0], first.plan.torque(t1))
    np.testing.assert_allclose(committed[1], first.plan.torque(t1 + 1e-3))
    x_pred = fast.predict(fast.x0(q1, v1, f1), True, dpass.task.n, committed, 1e-3)
    second = fast.compute(t1, q1, v1, f1, dpass.task)
    assert second.plan.t_solve == pytest.approx(t1 + 0.002) and fast.predicted_steps == 1
    # the force it regulates there carries the seat spring at the predicted tip (the seat registered at q0)
    assert fast._seat is not None
    n, x_exp = dpass.task.n, x_pred.copy()
    d = robot.tip_pose(x_pred[:7]).translation - fast._seat[1]
    d = d - n * (n @ d)
    r = np.linalg.norm(d)
    x_exp[14:] += fast.settings.seat_stiffness * max(0.0, 1.0 - fast.settings.seat_deadband / r) * d
    np.testing.assert_allclose(second.result.xs[0], x_exp, rtol=0, atol=1e-12)
    assert np.abs(x_pred[:14] - np.concatenate([q1, v1])).max() > 1e-5
    # beyond the running plan's horizon nothing is committed: no prediction
    assert fast._committed(t1, t1 + fast.settings.horizon_s + 0.01) is None


def test_calc_cache_changes_no_iterate_beyond_the_distance_tolerance(robot, cm, dpass):
    """Skipping a node's calc at the point of its last calc within a solve (CSQP evaluates the accepted line-search
    point again at the next SQP iteration) gives the very same solution with fixed collision pairs, and the same to
    coal's distance tolerance with whole-body slots (its distance queries are warm-started from the last one)."""
    wholebody = dict(collision="wholebody", collision_pairs=(), collision_slots=3, collision_activation=0.3,
                     collision_eps_body=0.01, collision_eps_tool=0.004)
    for kw, tol in (({}, 0.0), (wholebody, 2e-5)):
        on, _ = _mpcs(robot, cm, dpass, "3d", force_rate=SCENARIO2_FORCE_RATE, **kw)
        off, _ = _mpcs(robot, cm, dpass, "3d", force_rate=SCENARIO2_FORCE_RATE, **kw)
        off._native_step.calc_cache = False
        assert on._native_step.calc_cache
        for m in (on, off):  # every solve runs its three SQP iterations (a KKT residual near the tolerance may end
            m.ocp.solver.termination_tolerance = 0.0  # one after two on some hosts, which would compare nothing)
        steps = _wholebody_steps(dpass) if kw else _steps(dpass)
        for t, q, v, f in steps:
            a, b = on.compute(t, q, v, f, dpass.task), off.compute(t, q, v, f, dpass.task)
            assert a.result.iters == b.result.iters == 3
            np.testing.assert_allclose(a.result.xs, b.result.xs, rtol=0, atol=tol)
            np.testing.assert_allclose(a.result.us, b.result.us, rtol=0, atol=100 * tol)
