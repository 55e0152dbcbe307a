"""OCP builder: references and weights update in place; the predicted force reaches f_ref."""

import numpy as np
import pytest

from deburr.models.errors import ConfigError
from deburr.models.robot import Q_HOME
from deburr.ocp.builder import OCPConfig, build_ocp
from deburr.ocp.phases import DEBURRING_WEIGHTS, INSERTION_WEIGHTS, TRAJECTORY_WEIGHTS


def pressing_ocp(robot, contact, n_nodes, dt=0.02, **kw):
    cfg = OCPConfig(contact=contact, dt=dt, n_nodes=n_nodes, weights=INSERTION_WEIGHTS, max_qp_iters=100, **kw)
    m = 1 if contact == "1d" else 3
    x0 = np.concatenate([Q_HOME, np.zeros(7), np.zeros(m)])
    ocp = build_ocp(robot, None, cfg, x0)
    tip = robot.tip_pose(Q_HOME)
    ocp.set_references(p_ref=tip.translation, R_ref=tip.rotation, f_ref=30.0, n=[0.0, 0.0, 1.0])
    ocp.set_anchor(tip.translation)
    return ocp, x0


@pytest.mark.parametrize("contact", ["1d", "3d"])
def test_predicted_force_reaches_reference_within_one_second(robot, contact):
    ocp, x0 = pressing_ocp(robot, contact, n_nodes=50)  # 1 s horizon
    res = ocp.solve(x0, max_sqp_iters=10)
    assert res.ok
    fn = res.xs[:, 14:] @ (np.array([1.0]) if contact == "1d" else np.array([0.0, 0.0, 1.0]))
    assert fn[0] == 0.0
    assert abs(fn[-1] - 30.0) < 2.0, fn
    assert np.all(np.abs(res.us) <= robot.torque_limit + 1e-6)


def test_references_update_without_rebuilding(robot):
    ocp, x0 = pressing_ocp(robot, "3d", n_nodes=5)
    problem = ocp.problem
    ocp.set_references(f_ref=np.linspace(0.0, 20.0, 6))
    assert [t.normal_force.f_ref for t in ocp.nodes] == pytest.approx(list(np.linspace(0.0, 20.0, 6)))
    ocp.set_phase_weights([TRAJECTORY_WEIGHTS] * 3 + [DEBURRING_WEIGHTS] * 3)
    assert ocp.nodes[0].normal_force.weight[0] == 0.0
    assert ocp.nodes[4].normal_force.weight[0] == DEBURRING_WEIGHTS.normal_force
    assert ocp.nodes[5].normal_force.weight[0] == DEBURRING_WEIGHTS.normal_force_terminal
    assert ocp.problem is problem
    res = ocp.solve(x0)
    xs, us = ocp.shift_warm_start(res)
    assert len(xs) == 6 and len(us) == 5
    np.testing.assert_allclose(xs[0], res.xs[1])
    res2 = ocp.solve(res.xs[1], xs, us)
    assert res2.ok


def test_weight_changes_take_effect(robot):
    ocp, x0 = pressing_ocp(robot, "3d", n_nodes=5)
    res_force = ocp.solve(x0)
    ocp.set_phase_weights(TRAJECTORY_WEIGHTS)  # no force cost at all
    res_free = ocp.solve(x0)
    assert res_force.xs[-1, 16] > 20.0
    assert abs(res_free.xs[-1, 16]) < 5.0


def test_bad_config_and_input(robot):
    with pytest.raises(ConfigError, match="contact"):
        OCPConfig(contact="2d")
    with pytest.raises(ConfigError, match="dt"):
        OCPConfig(dt=0.0)
    ocp, x0 = pressing_ocp(robot, "1d", n_nodes=3)
    with pytest.raises(ConfigError, match="p_ref"):
        ocp.set_references(p_ref=np.zeros((2, 3)))
    with pytest.raises(ConfigError, match="x0"):
        ocp.solve(np.zeros(3))
    with pytest.raises(ConfigError, match="collision"):
        build_ocp(robot, None, OCPConfig(collision_pairs=(("link5", "wall"),)), np.zeros(17))
