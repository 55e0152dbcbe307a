"""The controller step in one native call equals the Python path: the same solution (to 1e-8) on a few replayed
steps, in contact (with the wall pair, while the phase weights blend) and out of contact, for the 1D and 3D models;
and the vectorised weights equal the per-node blend."""

from dataclasses import replace

import numpy as np
import pytest

from deburr.bench.replay import deburring_pass
from deburr.control.mpc import ForceFeedbackMPC
from deburr.models.geometry import build_collision_model
from deburr.models.scene import load_scene
from deburr.ocp.phases import PHASE_WEIGHTS, Phase, blend, node_weight_matrix
from deburr.scenarios.config import MPC_PRESETS
from deburr.task.timeline import PRE_CONTACT

native = pytest.importorskip("deburr.native._native")


@pytest.fixture(scope="module")
def dpass(robot):
    # 0.05 s into the deburring phase: the weights still blend from the insertion's
    return deburring_pass(robot, load_scene("scenario1"), window_s=0.1, offset_s=0.05)


@pytest.fixture(scope="module")
def cm(robot):
    return build_collision_model(robot, load_scene("scenario1"))


def _mpcs(robot, cm, dpass, contact, **kw):
    # the native step covers the costs and constraints it was built with: no force-rate weight, the paper's pair
    s = replace(MPC_PRESETS["scenario2"], contact=contact, solve_budget=0.0, collision_pairs=dpass.wall_pairs,
                collision="paper", force_rate=0.0, native_step=True, **kw)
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


def test_node_weight_matrix_equals_the_blend():
    rng = np.random.default_rng(0)
    prev = rng.integers(0, 5, 9)
    phase = np.minimum(prev + rng.integers(0, 2, 9), 4)
    s = rng.uniform(0, 1, 9)
    W = node_weight_matrix(prev, phase, s)
    for k in range(9):
        w = blend(PHASE_WEIGHTS[Phase(prev[k])], PHASE_WEIGHTS[Phase(phase[k])], s[k])
        if k < 8:
            row = [w.position, w.orientation, w.normal_force, w.tangential_force, w.state_q, w.state_v,
                   w.state_lambda, w.control]
        else:
            c = w.state_terminal_scale
            row = [w.position_terminal, w.orientation_terminal, w.normal_force_terminal, w.tangential_force_terminal,
                   c * w.state_q, c * w.state_v, c * w.state_lambda, 0.0]
        np.testing.assert_allclose(W[k], row, rtol=1e-15, atol=0)
