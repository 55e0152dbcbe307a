"""deburr.native.FastCSQP (CSQP with its QP's ADMM iterations in fixed-size kernels) runs mim-solvers' CSQP: the
same iterates, duals, iteration counts and KKT residual, with torque, joint and collision constraints binding."""

from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("deburr.ocp.native_twin", reason="native extension not built")

from deburr.control.classical import RigidTrackingOCP  # noqa: E402
from deburr.models.geometry import build_collision_model  # noqa: E402
from deburr.models.robot import Q_HOME  # noqa: E402
from deburr.models.scene import parse_scene  # noqa: E402
from deburr.native import _native  # noqa: E402
from deburr.ocp.builder import OCPConfig, build_ocp  # noqa: E402
from deburr.ocp.phases import INSERTION_WEIGHTS  # noqa: E402
from deburr.ocp.verify import CHECK_PAIRS as PAIRS  # noqa: E402
from deburr.ocp.verify import CHECK_SCENE as SCENE  # noqa: E402

TOL = 1e-9


@pytest.fixture(scope="module")
def cm(robot):
    return build_collision_model(robot, parse_scene(SCENE))


def soft_solve(robot, cm, kind, kernels, qp_iters, interval, guess):
    m = 1 if kind == "1d" else 3
    q0 = Q_HOME.copy()
    q0[3] = robot.q_upper[3] - 0.03  # within the joint-limit margin's reach
    x0 = np.concatenate([q0, np.zeros(7), np.zeros(m)])
    cfg = OCPConfig(contact=kind, dt=0.02, n_nodes=10, weights=INSERTION_WEIGHTS, max_qp_iters=qp_iters,
                    rho_update_interval=interval, equality_qp_initial_guess=guess, termination_tolerance=0.0,
                    collision_pairs=PAIRS, collision_eps=0.05, qp_kernels=kernels)
    ocp = build_ocp(robot, cm, cfg, x0)
    tip = robot.tip_pose(q0)
    # a tip reference 0.25 m away and 60 N: the plan asks for the torque limits
    ocp.set_references(p_ref=tip.translation + np.array([0.25, -0.1, -0.1]), R_ref=tip.rotation, f_ref=60.0,
                       n=[0.0, 0.0, 1.0])
    ocp.set_anchor(tip.translation)
    ocp.dyn.set_contact_active(True)
    res = ocp.solve(x0, max_sqp_iters=3)
    return ocp, res


@pytest.mark.parametrize("kind", ["1d", "3d"])
@pytest.mark.parametrize("qp_iters,interval,guess", [(1, 25, True), (12, 5, False), (60, 25, True), (40, 1, False)])
def test_fast_csqp_equals_csqp_on_the_soft_contact_ocp(robot, cm, kind, qp_iters, interval, guess):
    ref_ocp, ref = soft_solve(robot, cm, kind, "csqp", qp_iters, interval, guess)
    fast_ocp, fast = soft_solve(robot, cm, kind, "fixed-size", qp_iters, interval, guess)
    assert type(ref_ocp.solver).__name__ == "SolverCSQP"
    assert isinstance(fast_ocp.solver, _native.FastCSQP) and fast_ocp.solver.used_fixed_size
    y_ref = np.concatenate([np.array(y) for y in ref_ocp.solver.y])
    y_fast = np.concatenate([np.array(y) for y in fast_ocp.solver.y])
    assert np.abs(y_ref).max() > 1e-3, "no constraint bound: the test would not exercise the projections"
    assert (fast.iters, fast.qp_iters) == (ref.iters, ref.qp_iters)
    scale = max(1.0, np.abs(ref.us).max())
    np.testing.assert_allclose(fast.us, ref.us, atol=TOL * scale, rtol=0)
    np.testing.assert_allclose(fast.xs, ref.xs, atol=TOL * max(1.0, np.abs(ref.xs).max()), rtol=0)
    np.testing.assert_allclose(y_fast, y_ref, atol=TOL * max(1.0, np.abs(y_ref).max()), rtol=0)
    assert abs(fast.kkt - ref.kkt) <= TOL * max(1.0, abs(ref.kkt))


@pytest.mark.parametrize("qp_iters", [3, 50])
def test_fast_csqp_equals_csqp_on_the_rigid_problem(robot, cm, qp_iters):
    """The classical controller's rigid problem (state tangent 14), joint limits and collision pairs on."""
    out = {}
    for kernels in ("csqp", "fixed-size"):
        q0 = Q_HOME.copy()
        q0[3] = robot.q_upper[3] - 0.03  # within the joint-limit margin's reach
        # a tip reference 0.3 m away, heavily weighted: the plan asks for the torque limits
        w = replace(INSERTION_WEIGHTS, position=1e6, position_terminal=1e4)
        ocp = RigidTrackingOCP(robot, 10, 0.02, q0, w, joint_limits=True, collision_model=cm,
                               collision_pairs=PAIRS, collision_eps=0.05, native_collision=True, qp_kernels=kernels)
        ocp.configure_solver(qp_iters, termination_tolerance=0.0)
        tip = robot.tip_pose(q0)
        n = ocp.N + 1
        x0 = np.concatenate([q0, np.zeros(7)])
        ocp.set_references(np.tile(tip.translation + np.array([0.3, 0.0, -0.2]), (n, 1)), np.tile(tip.rotation, (n, 1, 1)),
                           np.tile(x0, (n, 1)))
        res = ocp.solve(x0, *ocp.gravity_guess(x0), 3)
        y = np.concatenate([np.array(v) for v in ocp.solver.y])
        out[kernels] = (res.us, res.xs, res.qp_iters, res.kkt, getattr(ocp.solver, "used_fixed_size", None), y)
    (u0, x0_, n0, k0, _, y0), (u1, x1, n1, k1, used, y1) = out["csqp"], out["fixed-size"]
    assert np.abs(y0).max() > 1e-3, "no constraint bound"
    assert used is True and n0 == n1
    np.testing.assert_allclose(u1, u0, atol=TOL * max(1.0, np.abs(u0).max()), rtol=0)
    np.testing.assert_allclose(x1, x0_, atol=TOL * max(1.0, np.abs(x0_).max()), rtol=0)
    assert abs(k1 - k0) <= TOL * max(1.0, abs(k0))


def test_fast_csqp_sizes():
    assert _native.FastCSQP.supports(14, 7) and _native.FastCSQP.supports(15, 7) and _native.FastCSQP.supports(17, 7)
    assert not _native.FastCSQP.supports(16, 7) and not _native.FastCSQP.supports(17, 6)


def test_the_native_extension_imports_alone():
    """A fresh process importing the extension first (as setup.sh's check does): FastCSQP's base class,
    mim-solvers' SolverCSQP, must be registered before the extension loads."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", "import deburr.native._native as n; print(n.FastCSQP.__name__)"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "FastCSQP"


def _budget_solve(robot, cm, floor, budget_s=5e-5):
    """The soft-contact problem of soft_solve under a time budget the first linearisation alone spends."""
    q0 = Q_HOME.copy()
    x0 = np.concatenate([q0, np.zeros(7), np.zeros(3)])
    cfg = OCPConfig(contact="3d", dt=0.02, n_nodes=10, weights=INSERTION_WEIGHTS, max_qp_iters=25,
                    termination_tolerance=0.0, collision_pairs=PAIRS, collision_eps=0.05, max_solve_time=budget_s,
                    min_qp_iters=floor)
    ocp = build_ocp(robot, cm, cfg, x0)
    tip = robot.tip_pose(q0)
    ocp.set_references(p_ref=tip.translation + np.array([0.2, 0.0, -0.1]), R_ref=tip.rotation, f_ref=0.0,
                       n=[0.0, 0.0, 1.0])
    xs, us = ocp.default_guess(x0)
    return ocp.solve(x0, xs, us, max_sqp_iters=3), np.array([np.array(u) for u in us])


def test_min_qp_iters_gives_a_step_when_the_budget_is_spent_by_the_linearisation(robot, cm):
    """CSQP's rule: a budget spent before the first QP iteration ends the solve with the warm start unchanged; the
    floor runs its QP iterations and one line search, and no second SQP iteration."""
    bare, us0 = _budget_solve(robot, cm, 0)
    assert bare.qp_iters == 0
    np.testing.assert_array_equal(bare.us, us0)  # nothing answered the problem
    floored, _ = _budget_solve(robot, cm, 8)
    assert floored.qp_iters == 8 and floored.iters == 1
    assert np.abs(floored.us - us0).max() > 1e-3  # a step was taken towards the new tip reference
    # without a budget the floor changes nothing
    free0, _ = _budget_solve(robot, cm, 0, budget_s=float("inf"))
    free8, _ = _budget_solve(robot, cm, 8, budget_s=float("inf"))
    np.testing.assert_array_equal(free0.us, free8.us)
    assert free0.qp_iters == free8.qp_iters == 25


def test_min_qp_iters_is_checked():
    from deburr.models.errors import ConfigError

    for bad in (-1, 2.5):
        with pytest.raises(ConfigError, match="min_qp_iters"):
            OCPConfig(min_qp_iters=bad)

