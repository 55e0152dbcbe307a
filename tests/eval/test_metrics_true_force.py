"""Friction metrics on the simulator's true contact force, judged against the world's friction in the run meta."""

import numpy as np
import pytest

from deburr.eval.metrics import HOLE_METRIC_KEYS, hole_metrics
from deburr.eval.runlog import Phase, RunLog
from deburr.scenarios.scenario1 import Condition, run_condition

from .synthetic import DT, single_hole_log


def _tilt_true_force(log, seconds: float, ratio: float):
    """The first ``seconds`` of deburring: the true force gets a tangential part ``ratio`` times its normal part
    (the measured force is left as it is: inside the cone at 0.3)."""
    n = np.asarray(log.holes[0]["axis"], float)
    t = np.cross(n, [1.0, 0.0, 0.0])
    t /= np.linalg.norm(t)
    deb = np.flatnonzero(log.phase == Phase.DEBURRING)
    idx = deb[: int(round(seconds / DT))]
    fn = log.force_true[idx] @ n
    log.force_true[idx] = fn[:, None] * n[None, :] + ratio * fn[:, None] * t[None, :]
    return log


@pytest.mark.parametrize("axis", [(0.0, 0.0, 1.0), (0.0, 0.6, 0.8)])
def test_true_force_ratio_and_cone_time(axis):
    log = _tilt_true_force(single_hole_log(axis=axis), 0.2, 0.7)
    m = hole_metrics(log, 0)
    assert set(m) == set(HOLE_METRIC_KEYS)
    assert m["tangential_to_normal_max"] == pytest.approx(0.3, rel=1e-9)  # measured: unchanged
    assert m["friction_cone_violation_s"] == 0.0
    assert m["tangential_to_normal_max_true"] == pytest.approx(0.7, rel=1e-9)
    assert m["friction_cone_violation_true_s"] == pytest.approx(0.2, abs=DT + 1e-9)  # 0.7 > mu = 0.6


def test_cone_judged_against_the_world_friction_in_meta():
    log = _tilt_true_force(single_hole_log(), 0.2, 0.7)
    log.meta["mu"] = 0.8  # a world with more friction: 0.7 is inside its cone
    m = hole_metrics(log, 0)
    assert m["friction_cone_violation_true_s"] == 0.0
    log.meta["mu"] = 0.25  # less friction: the measured 0.3 is outside too, over the whole deburring phase
    m = hole_metrics(log, 0)
    assert m["friction_cone_violation_s"] == pytest.approx(2.0, abs=DT)
    assert m["friction_cone_violation_true_s"] == pytest.approx(2.0, abs=DT)


def test_plan_cone_violations_reported_when_recorded():
    log = single_hole_log()
    log.meta["plan_cone_violations"] = 3
    assert hole_metrics(log, 0)["plan_cone_violations"] == 3


def test_runner_records_the_world_friction(tmp_path):
    """The episode's meta carries the friction the world was built with, not a literal."""
    from deburr.scenarios.config import RunConfig

    cfg = RunConfig().with_overrides({"world": {"friction": 0.9}}, "test")
    run = run_condition(Condition("3d", False), tmp_path / "r", cfg, video=False, progress=False, duration=0.02)
    assert RunLog.load(run).meta["mu"] == pytest.approx(0.9)
