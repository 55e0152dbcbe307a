"""The classical rigid MPC baseline: it builds with every constraint, one step returns a finite plan within the
limits, the force comes only from the reference offset f_ref / K (the measured force is not used), its collision
residual's gradient is right, and the episode runner runs it unchanged."""

import numpy as np
import pytest

from deburr.control.classical import ClassicalMPC, CollisionResidual, make_controller
from deburr.control.mpc import ForceFeedbackMPC, MPCSettings
from deburr.eval.runlog import RunLog
from deburr.models.errors import ConfigError
from deburr.models.geometry import build_collision_model
from deburr.models.robot import FOREARM, Q_HOME, build_robot
from deburr.models.scene import load_scene
from deburr.scenarios.scenario1 import Condition, plan_hole, run_condition
from deburr.task.timeline import DEBURRING, TaskTiming


@pytest.fixture(scope="module")
def setup():
    robot = build_robot()
    scene = load_scene("scenario1")
    cm = build_collision_model(robot, scene)
    pairs = tuple((FOREARM, o.name) for o in scene.obstacles if o.tag == "wall")
    task = plan_hole(robot, scene, 0, Q_HOME, TaskTiming())
    return robot, cm, pairs, task


def test_one_step_gives_a_finite_plan_within_limits(setup):
    robot, cm, pairs, task = setup
    mpc = ClassicalMPC(robot, cm, MPCSettings(collision_pairs=pairs, solve_budget=0.0), Q_HOME)
    running = mpc.ocp.running_models[0]
    assert running.ng == 7 + 14 + 1  # torque, joint (q and unbounded v), the wall pair
    assert mpc.ocp.terminal_model.ng == 14 + 1
    for t in (0.0, 0.005):
        out = mpc.compute(t, Q_HOME, np.zeros(7), np.zeros(3), task)
        assert out.plan is not None, out.reason
        assert out.result.ok and out.result.us.shape == (mpc.N, 7) and out.result.xs.shape == (mpc.N + 1, 14)
        tau = out.plan.torque(t)
        assert np.all(np.isfinite(tau)) and np.all(np.abs(out.plan.us) <= robot.torque_limit + 1e-12)
        q = out.result.xs[:, :7]
        assert np.all(q >= robot.q_lower + 0.02 - 1e-3) and np.all(q <= robot.q_upper - 0.02 + 1e-3)
    assert mpc.clipped_plans >= 0


def test_force_only_from_the_reference_offset(setup):
    robot, cm, pairs, task = setup
    K = 2000.0
    mpc = ClassicalMPC(robot, cm, MPCSettings(solve_budget=0.0), Q_HOME, assumed_stiffness=K)
    t = task.t0 + task.bounds[DEBURRING] + 1.0
    q = Q_HOME
    a = mpc.compute(t, q, np.zeros(7), np.zeros(3), task)
    refs = a.refs
    assert refs[0].in_contact and refs[0].f_ref > 0
    for k, r in enumerate(refs):
        np.testing.assert_allclose(np.asarray(mpc.ocp._pos[k].reference), r.p_ref - task.n * r.f_ref / K, atol=1e-12)
    # a different measured force changes nothing: no force feedback
    mpc2 = ClassicalMPC(robot, cm, MPCSettings(solve_budget=0.0), Q_HOME, assumed_stiffness=K)
    b = mpc2.compute(t, q, np.zeros(7), np.array([5.0, -3.0, 40.0]), task)
    np.testing.assert_allclose(a.result.us, b.result.us, atol=1e-9)


def test_collision_residual_gradient(setup):
    import crocoddyl

    robot, cm, pairs, _ = setup
    mpc = ClassicalMPC(robot, cm, MPCSettings(collision_pairs=pairs, solve_budget=0.0), Q_HOME)
    model = mpc.ocp.running_models[0]
    data = model.createData()
    rng = np.random.default_rng(0)
    x = np.concatenate([Q_HOME + rng.normal(0, 0.1, 7), rng.normal(0, 0.1, 7)])
    u = rng.normal(0, 1, 7)
    model.calc(data, x, u)
    model.calcDiff(data, x, u)
    Gx = np.array(data.Gx).copy()
    num = np.zeros_like(Gx)
    for i in range(14):
        e = np.zeros(14)
        e[i] = 1e-6
        model.calc(data, x + e, u)
        gp = np.array(data.g).copy()
        model.calc(data, x - e, u)
        num[:, i] = (gp - np.array(data.g)) / 2e-6
    assert np.abs(num - Gx).max() < 1e-6
    assert isinstance(CollisionResidual(crocoddyl.StateMultibody(robot.model), 7, cm, pairs), CollisionResidual)


def test_make_controller(setup):
    robot, cm, _, _ = setup
    assert isinstance(make_controller("ffmpc", robot, cm, MPCSettings(), Q_HOME), ForceFeedbackMPC)
    assert isinstance(make_controller("classical", robot, cm, MPCSettings(), Q_HOME, position_scale=2.0),
                      ClassicalMPC)
    with pytest.raises(ConfigError):
        make_controller("pid", robot, cm, MPCSettings(), Q_HOME)
    with pytest.raises(ConfigError):
        ClassicalMPC(robot, cm, MPCSettings(), Q_HOME, assumed_stiffness=-1.0)


def test_episode_runner_runs_the_classical_controller(tmp_path):
    from deburr.scenarios.config import RunConfig

    run = run_condition(Condition("3d", True, controller="classical"), tmp_path / "c",
                        RunConfig.preset("scenario1", solve_timing="ideal"), video=False, progress=False,
                        duration=0.05)
    log = RunLog.load(run)
    assert log.meta["controller"] == "classical" and log.meta["contact"] == "rigid"
    assert log.n_solves >= 5 and not np.any(log.fallback)
    assert np.all(np.isfinite(log.tau))


def test_weights_reach_the_costs_and_running_scale(setup):
    """0.5 w ||r||^2 per term, Crocoddyl's dt on the running nodes, times running_scale."""
    from dataclasses import replace

    from deburr.control.classical import RigidTrackingOCP
    from deburr.ocp.phases import DEBURRING_WEIGHTS

    robot = setup[0]
    w = replace(DEBURRING_WEIGHTS, orientation=0.0, state_v=0.0, control=0.0)
    x = np.concatenate([Q_HOME, np.zeros(7)])
    e = robot.tip_pose(Q_HOME).translation - np.array([0.5, 0.0, 0.3])
    for scale in (1.0, 50.0):
        ocp = RigidTrackingOCP(robot, 3, 0.02, Q_HOME, w, running_scale=scale)
        ocp.set_references(np.tile([0.5, 0.0, 0.3], (4, 1)), np.tile(robot.tip_pose(Q_HOME).rotation, (4, 1, 1)),
                           np.tile(x, (4, 1)))
        model = ocp.running_models[0]
        data = model.createData()
        model.calc(data, x, np.zeros(7))
        assert data.cost == pytest.approx(0.02 * scale * 0.5 * w.position * e @ e, rel=1e-9)
