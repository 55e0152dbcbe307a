"""Scenario 3's route: the holes in the paper's order or in the order of least travel time, with the prior's
straight motions between holes where it offers them; the tasks built from it continuous in time and space."""

import numpy as np
import pytest

from deburr.models.errors import ConfigError
from deburr.models.scene import load_scene
from deburr.prior.checkpoint import shipped_checkpoint
from deburr.prior.sampler import Prior
from deburr.scenarios.scenario3 import SEQUENCE, build_sequence, leg_duration, plan_route
from deburr.task.timeline import TaskTiming


@pytest.fixture(scope="module")
def setup(robot):
    scene = load_scene("workpiece")
    prior = Prior.load(shipped_checkpoint())
    timing = TaskTiming()
    auto = plan_route(robot, scene, SEQUENCE, True, prior, timing, scene.start_q, 0, "auto")
    paper = plan_route(robot, scene, SEQUENCE, True, prior, timing, scene.start_q, 0, "paper")
    return scene, timing, auto, paper


def test_the_paper_route_is_the_papers_order_through_rest(setup):
    scene, _, _, paper = setup
    assert paper.order == SEQUENCE
    assert all(leg.via == "rest" for leg in paper.legs)
    s = paper.summary
    assert s["mode"] == "paper" and s["saved_s"] == 0.0 and s["direct_legs_tried"] == 0
    assert s["order"] == [scene.holes[i].name for i in SEQUENCE]
    # a hole's motion from rest takes the planner's time for its path, and the route twice that per hole
    assert s["travel_time_s"] == pytest.approx(2 * sum(leg.duration for leg in paper.legs))
    for leg in paper.legs:
        assert leg.duration == pytest.approx(leg_duration(leg.q_path))


def test_the_auto_route_is_no_longer_and_its_straight_legs_join_the_rest_postures(setup):
    _, _, auto, paper = setup
    s = auto.summary
    assert sorted(auto.order) == sorted(SEQUENCE) and s["method"] == "exact"
    # the paper's order is one of the orders searched, over the same legs
    assert s["travel_time_s"] <= s["paper_order_best_legs_s"] + 1e-9 <= s["paper_travel_time_s"] + 2e-9
    assert s["paper_travel_time_s"] == pytest.approx(paper.summary["travel_time_s"])
    assert s["direct_legs_tried"] == 20
    direct = [(k, leg) for k, leg in enumerate(auto.legs) if leg.via != "rest"]
    assert len(direct) >= 1  # the shipped prior offers some (6 of the 20 when this test was written)
    for k, leg in direct:
        a, b = auto.order[k - 1], auto.order[k]
        np.testing.assert_allclose(leg.q_path[0], auto.rest[a].q_path[-1], atol=1e-12)
        np.testing.assert_allclose(leg.q_path[-1], auto.rest[b].q_path[-1], atol=1e-12)
        assert leg.duration < auto.rest[a].duration + auto.rest[b].duration  # shorter than the way through rest


def test_the_tasks_of_a_route_are_continuous(robot, setup):
    scene, timing, auto, _ = setup
    tasks = build_sequence(robot, scene, auto, timing)
    assert [t.hole.name for t in tasks] == auto.summary["order"]
    for k, (task, leg) in enumerate(zip(tasks, auto.legs)):
        assert np.all(np.diff(task.t_path) > 0)
        np.testing.assert_allclose(task.q_path[-1], leg.q_path[-1], atol=1e-12)
        if k == 0:
            np.testing.assert_allclose(task.q_path[0], scene.start_q, atol=1e-12)
            continue
        assert task.t0 == pytest.approx(tasks[k - 1].t0 + tasks[k - 1].duration)
        np.testing.assert_allclose(task.q_path[0], tasks[k - 1].q_path[-1], atol=1e-12)  # from the hole before
        through_rest = np.any(np.all(np.abs(task.q_path - scene.start_q) < 1e-12, axis=1))
        assert through_rest == (leg.via == "rest")
        assert task.t_path[-1] == pytest.approx(leg.duration + (auto.rest[auto.order[k - 1]].duration
                                                                if leg.via == "rest" else 0.0))


def test_a_given_visit_and_a_bad_mode(robot, setup):
    scene, timing, auto, _ = setup
    r = plan_route(robot, scene, SEQUENCE, False, None, timing, scene.start_q, 0, "auto", visit=auto.order)
    assert r.order == auto.order and all(leg.via == "rest" and leg.source == "baseline" for leg in r.legs)
    with pytest.raises(ConfigError, match="unknown order"):
        plan_route(robot, scene, SEQUENCE, False, None, timing, scene.start_q, 0, "shortest")
