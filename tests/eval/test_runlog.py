import json

import numpy as np
import pytest

from deburr.eval.runlog import RunLog, RunLogRecorder, STEP_FIELDS, SOLVE_FIELDS

from .synthetic import single_hole_log


def test_recorder_grows_and_trims():
    rec = RunLogRecorder(capacity_steps=3, capacity_solves=1)
    z7, z3 = np.zeros(7), np.zeros(3)
    for i in range(10):
        rec.step(i * 1e-3, z7 + i, z7, z7, z3, z3, z3, z3, 30.0, 3, 0, clearance=0.01 * i)
    rec.solve(0.0, 1.5, 3, 25)
    rec.solve(0.005, 2.5, 3, 25, deadline_miss=True)
    rec.count("torque_clips", 4)
    log = rec.finish({"holes": []})
    assert log.n_steps == 10 and log.n_solves == 2
    assert log.q[9, 0] == 9.0 and log.clearance[4] == pytest.approx(0.04)
    assert log.deadline_miss.tolist() == [False, True]
    assert log.limit_counters["torque_clips"] == 4
    assert log.limit_counters["velocity_violations"] == 0
    assert log.phase.dtype == np.int8 and log.hole_index.dtype == np.int8


def test_default_flags():
    rec = RunLogRecorder()
    rec.step(0.0, np.zeros(7), np.zeros(7), np.zeros(7), *[np.zeros(3)] * 4, 0.0, 0)
    log = rec.finish()
    assert np.isnan(log.clearance[0]) and log.hole_index[0] == -1
    assert not log.slip[0] and not log.other_collision[0] and not log.tip_in_hole[0]


def test_save_load_round_trip(tmp_path):
    log = single_hole_log(cone_violation_s=0.1, slip_at=2.5)
    log.meta["extra"] = {"array": np.arange(3), "nan": float("nan")}
    log.limit_counters["torque_clips"] = 7
    log.save(tmp_path / "run")
    back = RunLog.load(tmp_path / "run")
    for k in (*STEP_FIELDS, *SOLVE_FIELDS):
        a, b = getattr(log, k), getattr(back, k)
        assert a.dtype == b.dtype, k
        np.testing.assert_array_equal(a, b, err_msg=k)
    assert back.limit_counters["torque_clips"] == 7
    assert back.meta["holes"][0]["axis"] == [0.0, 0.0, 1.0]
    assert back.meta["extra"] == {"array": [0, 1, 2], "nan": None}
    json.loads((tmp_path / "run" / "meta.json").read_text())  # strict JSON


def test_shape_validation_names_field():
    log = single_hole_log()
    arrays = {k: getattr(log, k) for k in (*STEP_FIELDS, *SOLVE_FIELDS)}
    arrays["tau"] = arrays["tau"][:, :6]
    with pytest.raises(ValueError, match="tau"):
        RunLog(**arrays)
    arrays = {k: getattr(log, k) for k in (*STEP_FIELDS, *SOLVE_FIELDS)}
    arrays["slip"] = arrays["slip"][:-1]
    with pytest.raises(ValueError, match="slip"):
        RunLog(**arrays)


def test_pair_clearance_recorded_saved_and_optional(tmp_path):
    rec = RunLogRecorder(capacity_steps=2)
    z7, z3 = np.zeros(7), np.zeros(3)
    for i in range(5):  # grows past its capacity with the extra column
        rec.step(i * 1e-3, z7, z7, z7, z3, z3, z3, z3, 0.0, 0, pair_clearance=[0.01 * i, 0.02])
    log = rec.finish({"collision_pairs": [["link5", "wall"], ["link6", "wall"]]})
    assert log.pair_clearance.shape == (5, 2) and log.pair_clearance[4, 0] == pytest.approx(0.04)
    log.save(tmp_path / "a")
    np.testing.assert_array_equal(RunLog.load(tmp_path / "a").pair_clearance, log.pair_clearance)
    # a log without constrained pairs (or written before the column existed) loads with none
    old = single_hole_log()
    old.save(tmp_path / "b")
    with np.load(tmp_path / "b" / "runlog.npz") as z:
        assert "pair_clearance" not in z.files
    back = RunLog.load(tmp_path / "b")
    assert back.pair_clearance.shape == (back.n_steps, 0)
