"""Whole-body collision avoidance: the pair ranking, the fixed slots, and the native twin of the slots."""

import numpy as np
import pytest

from deburr.models.geometry import build_collision_model
from deburr.models.proximity import PairRanker, assign_slots
from deburr.models.robot import Q_HOME, build_robot
from deburr.models.scene import load_scene, parse_scene
from deburr.ocp.builder import OCPConfig, build_ocp
from deburr.ocp.constraints import BIG
from deburr.ocp.phases import INSERTION_WEIGHTS
from deburr.ocp.verify import CHECK_PAIRS, CHECK_SCENE


@pytest.fixture(scope="module")
def robot():
    return build_robot()


@pytest.fixture(scope="module")
def workpiece(robot):
    scene = load_scene("workpiece")
    return scene, build_collision_model(robot, scene, tip_plates=True)


def test_ranker_picks_the_nearest_pairs(robot, workpiece):
    scene, cm = workpiece
    ranker = PairRanker(robot, cm, activation=0.10)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = scene.start_q + rng.normal(0, 0.4, 7)
        exact = ranker.exact(q)
        # the bound is a lower bound on every pair
        assert np.all(ranker.lower_bounds(q) <= exact + 1e-9)
        near = ranker.rank(q, hole="hole1", n=8)
        exempt = ranker.exempt_mask("hole1")
        allowed = np.flatnonzero(~exempt & (exact < 0.10))
        expect, groups = [], set()
        for k in allowed[np.argsort(exact[allowed])]:  # the nearest pair of each (body, part)
            if ranker.group[k] not in groups:
                groups.add(ranker.group[k])
                expect.append(int(k))
        assert [p.pair_index for p in near] == expect[:8]
        assert all(abs(p.distance - exact[p.pair_index]) < 1e-12 for p in near)
        assert ranker.last_exact <= ranker.n_pairs


def test_ranking_over_several_configurations_takes_the_smallest_distance(robot, workpiece):
    scene, cm = workpiece
    ranker = PairRanker(robot, cm, activation=0.10)
    q1, q2 = scene.start_q, scene.start_q + np.array([0.3, 0.4, 0.0, 0.3, 0.0, -0.3, 0.0])
    both = {p.pair_index: p.distance for p in ranker.rank(np.array([q1, q2]), "hole1")}
    e1, e2 = ranker.exact(q1), ranker.exact(q2)
    for k, d in both.items():
        assert d == pytest.approx(min(e1[k], e2[k]), abs=1e-12)
    assert both


def test_native_distance_pass_equals_the_python_ranking(robot, workpiece):
    """The ranking's distance pass in one native call (what the MPC uses) gives the Python loop's bounds, near pairs,
    distances at the measured configuration and number of coal queries, over one and over three configurations."""
    native = pytest.importorskip("deburr.native._native")
    scene, cm = workpiece
    ref, fast = PairRanker(robot, cm, activation=0.25), PairRanker(robot, cm, activation=0.25)
    fast.attach_native(native.PairDistancePass)
    rng = np.random.default_rng(5)
    ranked = 0
    for i in range(8):
        qs = scene.start_q + rng.normal(0, 0.6, (1 + 2 * (i % 2), 7))
        np.testing.assert_allclose(fast._pass.lower_bounds(qs[0]), ref.lower_bounds(qs[0]), rtol=0, atol=1e-12)
        hole = "hole1" if i < 3 else "hole4"
        a, b = fast.rank(qs, hole, n=8), ref.rank(qs, hole, n=8)
        assert [p.pair_index for p in a] == [p.pair_index for p in b]
        ranked += len(a)
        np.testing.assert_allclose([p.distance for p in a], [p.distance for p in b], rtol=0, atol=1e-9)
        assert fast.first_distances.keys() == ref.first_distances.keys()
        for k, d in ref.first_distances.items():
            assert fast.first_distances[k] == pytest.approx(d, abs=1e-9)
        assert fast.last_exact == ref.last_exact > 0
    assert ranked >= 12


def test_the_bound_leaves_coal_only_the_pairs_that_are_near(robot, workpiece):
    """Seated at the workpiece's first hole (the ribs and plates around the arm), the lower bound stays below every
    exact distance and lets at most 30 % more pairs through to coal than lie within the activation distance (the
    bounding spheres alone let 64 through where 20 were near)."""
    from deburr.bench.replay import deburring_pass

    scene, cm = workpiece
    ranker = PairRanker(robot, cm, activation=0.08)
    dp = deburring_pass(robot, scene, window_s=2.0)
    for q in dp.spline(np.linspace(dp.t_start, dp.t_end, 5)):
        lb, exact = ranker.lower_bounds(q), ranker.exact(q)
        assert np.all(lb <= exact + 1e-9)
        near = int(np.sum(exact < 0.08))
        assert near >= 20
        assert np.sum(lb < 0.08) <= 1.3 * near


def test_tip_exempt_only_against_its_own_plate(robot, workpiece):
    _, cm = workpiece
    ranker = PairRanker(robot, cm)
    ex = ranker.exempt_mask("hole2")
    names = [(ranker.robot_names[k], ranker.scene_names[k]) for k in np.flatnonzero(ex)]
    assert names and all((r == "tool_tip" and s.startswith("hole2_plate")) or r == "link1" for r, s in names)
    assert any(r == "tool_tip" for r, _ in names)
    # the shaft against its own plate and the tip against the other plates stay candidates
    pairs = set(zip(ranker.robot_names, ranker.scene_names))
    assert ("tool_shaft", "hole2_plate0") in pairs and ("tool_tip", "hole1_plate0") in pairs
    assert ("link6", "rib_left") in pairs and ("tool_sensor", "base_plane") in pairs


def test_assign_slots_keeps_pairs_in_place():
    assert assign_slots([None] * 4, [7, 3]) == [7, 3, None, None]
    assert assign_slots([7, 3, None, None], [3, 9, 7]) == [7, 3, 9, None]
    assert assign_slots([7, 3, 9, None], [9]) == [None, None, 9, None]
    with pytest.raises(Exception):
        assign_slots([None], [1, 2])


def _ocp(robot, cm, backend, slots=4):
    x0 = np.concatenate([Q_HOME, np.zeros(7), np.zeros(3)])
    cfg = OCPConfig(contact="3d", dt=0.02, n_nodes=6, weights=INSERTION_WEIGHTS, max_qp_iters=100,
                    collision_slots=slots, backend=backend)
    ocp = build_ocp(robot, cm, cfg, x0)
    tip = robot.tip_pose(Q_HOME)
    ocp.set_references(p_ref=tip.translation + np.array([0.05, 0.0, -0.05]), R_ref=tip.rotation, f_ref=0.0)
    return ocp, x0


def test_slots_change_without_rebuilding(robot):
    pytest.importorskip("deburr.ocp.native_twin", reason="native extension not built")
    cm = build_collision_model(robot, parse_scene(CHECK_SCENE))
    ocp, x0 = _ocp(robot, cm, "native")
    problem, models, solver = ocp.problem, list(ocp.native_models), ocp.solver
    ng = [m.ng for m in models]
    idx = [cm.pair_index(a, b) for a, b in CHECK_PAIRS]
    ocp.set_collision_slots([idx[0], None, idx[2], None])
    assert ocp.collision_slots() == [idx[0], None, idx[2], None]
    res = ocp.solve(x0)
    ocp.set_collision_slots([None, idx[1], idx[2], idx[3]], eps=[0.01, 0.02, 0.01, 0.005])
    res2 = ocp.solve(x0, *ocp.shift_warm_start(res))
    assert ocp.problem is problem and ocp.solver is solver and list(ocp.native_models) == models
    assert [m.ng for m in models] == ng  # the constraint dimension never changes
    lb = np.array(models[0].g_lb)
    k0 = 7 + 7  # torque and joint rows come first on a running node
    np.testing.assert_array_equal(lb[k0:k0 + 4], [-BIG, 0.02, 0.01, 0.005])
    assert res.ok and res2.ok


def test_native_equals_python_with_slots(robot):
    pytest.importorskip("deburr.ocp.native_twin", reason="native extension not built")
    cm = build_collision_model(robot, parse_scene(CHECK_SCENE))
    idx = [cm.pair_index(a, b) for a, b in CHECK_PAIRS]
    res = {}
    for backend in ("python", "native"):
        ocp, x0 = _ocp(robot, cm, backend)
        ocp.set_collision_slots([idx[3], None, idx[0], idx[1]])
        x = np.concatenate([Q_HOME + 0.1, np.zeros(7), np.zeros(3)])
        models = ocp.native_models or ocp.models()
        vals = []
        for m in models:
            d = m.createData()
            if m is models[-1]:
                m.calc(d, x)
                m.calcDiff(d, x)
            else:
                m.calc(d, x, np.zeros(7))
                m.calcDiff(d, x, np.zeros(7))
            vals.append((np.array(d.g).copy(), np.array(d.Gx).copy(), np.array(m.g_lb).copy()))
        res[backend] = (vals, ocp.solve(x0, max_sqp_iters=2))
    for (gp, Gp, lp), (gn, Gn, ln) in zip(res["python"][0], res["native"][0]):
        np.testing.assert_allclose(gn, gp, atol=1e-10, rtol=0)
        np.testing.assert_allclose(Gn, Gp, atol=1e-9, rtol=0)
        np.testing.assert_array_equal(ln, lp)
    py, nat = res["python"][1], res["native"][1]
    np.testing.assert_allclose(nat.us, py.us, atol=1e-6, rtol=0)


def test_empty_slots_are_invisible_to_the_qp(robot):
    """An OCP with only empty slots solves exactly like one without a collision constraint."""
    pytest.importorskip("deburr.ocp.native_twin", reason="native extension not built")
    cm = build_collision_model(robot, parse_scene(CHECK_SCENE))
    a, x0 = _ocp(robot, cm, "native", slots=8)
    b, _ = _ocp(robot, cm, "native", slots=0)
    ra, rb = a.solve(x0), b.solve(x0)
    np.testing.assert_allclose(ra.us, rb.us, atol=1e-8, rtol=0)
    assert ra.qp_iters == rb.qp_iters


def test_controller_selects_the_nearest_pairs_each_step(robot, workpiece):
    pytest.importorskip("deburr.ocp.native_twin", reason="native extension not built")
    from deburr.control.mpc import ForceFeedbackMPC, MPCSettings

    scene, cm = workpiece
    s = MPCSettings(collision="wholebody", collision_slots=4, collision_activation=0.10, collision_lookahead=False)
    mpc = ForceFeedbackMPC(robot, cm, s, scene.start_q)
    problem, models = mpc.ocp.problem, list(mpc.ocp.native_models)
    ng = [m.ng for m in models]
    ranker = PairRanker(robot, cm, activation=0.10)
    from deburr.scenarios.scenario2 import load_motions, shipped_motions

    motions = load_motions(shipped_motions(), scene, scene.start_q)
    prev, seen = [None] * 4, 0
    for m in motions[:2]:  # along the approaches of two holes, near the part at the end
        q = m["q"][-1]
        slots = mpc.select_pairs(q, "hole1")
        expect = [p.pair_index for p in ranker.rank(q, "hole1", 4)]
        assert sorted(k for k in slots if k is not None) == sorted(expect)
        # a pair chosen again keeps its slot
        assert all(slots[i] == prev[i] for i in range(4) if prev[i] is not None and prev[i] in expect)
        assert mpc.ocp.collision_slots() == slots
        prev, seen = slots, seen + len(expect)
    assert seen > 4  # the configurations do bring pairs within reach
    assert mpc.ocp.problem is problem and list(mpc.ocp.native_models) == models
    assert [m.ng for m in models] == ng


@pytest.mark.parametrize("native", [False, True])
def test_distances_of_given_pairs_equal_coal(robot, workpiece, native):
    """What a step between two rankings reads: the slots' exact distances at q (and nothing else computed)."""
    scene, cm = workpiece
    ranker = PairRanker(robot, cm, activation=0.10)
    if native:
        ranker.attach_native(pytest.importorskip("deburr.native._native").PairDistancePass)
    rng = np.random.default_rng(11)
    for _ in range(4):
        q = scene.start_q + rng.normal(0, 0.4, 7)
        exact = ranker.exact(q)
        pairs = sorted(rng.choice(ranker.n_pairs, 5, replace=False).tolist())
        d = ranker.distances(q, pairs)
        assert list(d) == pairs and ranker.first_distances == d
        np.testing.assert_allclose([d[k] for k in pairs], exact[pairs], rtol=0, atol=1e-9)
        assert ranker.last_exact == len(pairs)


def test_ranking_every_kth_step_keeps_the_slots_between(robot, workpiece):
    """collision_rank_every = 3: steps 0, 3, 6 rank every pair (the slots follow the nearest ones); the steps between
    keep the slots and refresh their distances at the measured q; a new hole ranks at once."""
    pytest.importorskip("deburr.ocp.native_twin", reason="native extension not built")
    from deburr.control.mpc import ForceFeedbackMPC, MPCSettings
    from deburr.scenarios.scenario2 import load_motions, shipped_motions

    scene, cm = workpiece
    s = MPCSettings(collision="wholebody", collision_slots=4, collision_activation=0.10, collision_lookahead=False,
                    collision_rank_every=3)
    mpc = ForceFeedbackMPC(robot, cm, s, scene.start_q)
    ranker = PairRanker(robot, cm, activation=0.10)
    q_path = load_motions(shipped_motions(), scene, scene.start_q)[0]["q"]
    qs = q_path[np.linspace(len(q_path) // 2, len(q_path) - 1, 7).astype(int)]  # towards the part
    ranked_slots = None
    for i, q in enumerate(qs):
        slots = mpc.select_pairs(q, "hole1")
        if i % 3 == 0:
            expect = sorted(p.pair_index for p in ranker.rank(q, "hole1", 4))
            assert sorted(k for k in slots if k is not None) == expect
            ranked_slots = slots
        else:
            assert slots == ranked_slots  # kept
            exact = ranker.exact(q)
            live = [k for k in slots if k is not None]
            assert set(mpc.ranker.first_distances) == set(live)
            for k in live:
                assert mpc.ranker.first_distances[k] == pytest.approx(exact[k], abs=1e-9)
    assert any(k is not None for k in ranked_slots)
    # another hole: ranked at once (its own plate exempt, the others' not)
    q = qs[-1]
    mpc.select_pairs(q, "hole1")  # step 7: between rankings
    assert mpc._rank_age == 1
    slots = mpc.select_pairs(q, "hole4")
    assert mpc._rank_age == 0
    assert sorted(k for k in slots if k is not None) == sorted(p.pair_index for p in ranker.rank(q, "hole4", 4))


def test_rank_every_must_be_a_positive_integer():
    from deburr.control.mpc import MPCSettings
    from deburr.models.errors import ConfigError

    for bad in (0, -1, 2.5, True):
        with pytest.raises(ConfigError, match="collision_rank_every"):
            MPCSettings(collision_rank_every=bad)
