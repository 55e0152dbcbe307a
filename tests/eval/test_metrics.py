import json

import numpy as np
import pytest

from deburr.eval.metrics import (HOLE_METRIC_KEYS, SOLVE_PERCENTILE_KEYS, approach_tracking_error,
                                 force_manipulability, hole_metrics, normal_tangential, run_metrics)
from deburr.eval.runlog import Phase, RunLog, RunLogRecorder

from .synthetic import DT, multi_hole_log, single_hole_log


def test_keys_exact_and_json_plain():
    m = run_metrics(single_hole_log())
    assert set(m) == set(HOLE_METRIC_KEYS)
    assert set(m["mpc_solve_ms"]) == set(SOLVE_PERCENTILE_KEYS)
    assert {"torque_clips", "torque_rate_violations", "velocity_violations"} <= set(
        m["limit_violations"])
    for k in ("slip", "collision", "success"):
        assert type(m[k]) is bool
    for k in ("deadline_misses", "fallbacks"):
        assert type(m[k]) is int
    assert type(m["normal_force_rmse_N"]) is float
    json.dumps(m, allow_nan=False)


@pytest.mark.parametrize("amp", [0.5, 2.0, 7.0])
def test_sinusoidal_error_rmse(amp):
    # whole periods of a sine of amplitude a: RMS = a / sqrt(2)
    m = run_metrics(single_hole_log(amp_err=amp, freq_hz=1.0, t_deburr=2.0))
    assert m["normal_force_rmse_N"] == pytest.approx(amp / np.sqrt(2), rel=1e-6)


def test_true_force_rmse_separate():
    # measured = true + 1 N along n, error sine of amplitude 2: true error = sine - 1
    m = run_metrics(single_hole_log(amp_err=2.0, meas_minus_true=1.0))
    assert m["normal_force_rmse_N"] == pytest.approx(np.sqrt(2.0), rel=1e-6)
    assert m["normal_force_rmse_true_N"] == pytest.approx(np.sqrt(2.0 + 1.0), rel=1e-6)


@pytest.mark.parametrize("axis", [(0, 0, 1), (1, 0, 1), (0.2, -0.7, 0.3)])
def test_friction_cone_violation_time(axis):
    m = run_metrics(single_hole_log(cone_violation_s=0.25, axis=axis))
    assert abs(m["friction_cone_violation_s"] - 0.25) <= DT + 1e-9
    assert m["tangential_to_normal_max"] == pytest.approx(0.9, rel=1e-9)
    m0 = run_metrics(single_hole_log(cone_violation_s=0.0, axis=axis))
    assert m0["friction_cone_violation_s"] == 0.0
    assert m0["tangential_to_normal_max"] == pytest.approx(0.3, rel=1e-9)


def test_mu_from_meta():
    log = single_hole_log()  # tangential = 0.3 normal
    log.meta["mu"] = 0.2
    m = run_metrics(log)
    assert m["friction_cone_violation_s"] == pytest.approx(2.0, abs=DT)


def test_normal_tangential_sign_convention():
    n = np.array([0.0, 0.0, 1.0])
    par, tan = normal_tangential(np.array([[3.0, 4.0, 30.0], [0.0, 0.0, -5.0]]), n)
    np.testing.assert_allclose(par, [30.0, -5.0])
    np.testing.assert_allclose(tan, [5.0, 0.0])


def test_slip_collision_success():
    assert run_metrics(single_hole_log())["success"] is True
    m = run_metrics(single_hole_log(slip_at=2.0))
    assert m["slip"] is True and m["success"] is False
    m = run_metrics(single_hole_log(collision_at=0.2))
    assert m["collision"] is True and m["slip"] is False and m["success"] is False
    log = single_hole_log()
    log.meta["passes_completed"] = [False]
    assert run_metrics(log)["success"] is False


def test_clearance_and_no_clearance():
    log = single_hole_log()
    assert run_metrics(log)["min_clearance_m"] == pytest.approx(0.04)
    log.clearance[:] = np.nan
    assert np.isnan(run_metrics(log)["min_clearance_m"])


def test_solve_percentiles_and_misses():
    ms = np.arange(1, 101, dtype=float)  # 1..100 ms at 200 Hz: > 5 ms is a deadline miss
    log = single_hole_log(solve_ms=ms, t_deburr=2.0, t_other=0.5)  # 3.5 s -> 700 solves
    m = run_metrics(log)
    assert log.n_solves == 700
    assert m["mpc_solve_ms"]["p50"] == pytest.approx(np.percentile(log.solve_ms, 50))
    assert m["mpc_solve_ms"]["max"] == 100.0
    assert m["deadline_misses"] == 7 * 95


def test_limit_recount_from_samples():
    log = single_hole_log()
    i = np.flatnonzero(log.phase == Phase.DEBURRING)[10]
    log.tau[i, 4] = 12.5  # above 12 Nm, and a jump of 12.5 Nm in 1 ms twice (up, down)
    log.v[i + 3, 0] = 2.2  # above 2.175 rad/s
    lv = run_metrics(log)["limit_violations"]
    assert lv["tau_over_limit_samples"] == 1
    assert lv["tau_rate_over_limit_samples"] == 2
    assert lv["v_over_limit_samples"] == 1
    log.tau[i, 4] = 12.0  # exactly at the limit: a clip, not a violation; rate still too high
    lv = run_metrics(log)["limit_violations"]
    assert lv["tau_over_limit_samples"] == 0 and lv["tau_rate_over_limit_samples"] == 2


def test_multi_hole_and_manipulability():
    log = multi_hole_log(amps=(1.0, 2.0, 3.0), w_f=(10.0, 6.0, 19.0),
                         passes=(True, True, False))
    m = run_metrics(log)
    assert set(m) == {"holes", "hole_names", "success_rate", "collision_unassigned"}
    assert m["success_rate"] == pytest.approx(2 / 3)
    for h, a, w in zip(m["holes"], (1.0, 2.0, 3.0), (10.0, 6.0, 19.0)):
        assert set(h) == set(HOLE_METRIC_KEYS) | {"force_manipulability"}
        assert h["normal_force_rmse_N"] == pytest.approx(a / np.sqrt(2), rel=1e-6)
        assert h["force_manipulability"] == w
    json.dumps(m, allow_nan=False)


def test_time_to_reach_scenario3():
    log = multi_hole_log(scenario=3)
    h = hole_metrics(log, 1)
    assert set(h) == set(HOLE_METRIC_KEYS) | {"force_manipulability", "time_to_reach_s"}
    assert h["time_to_reach_s"] == pytest.approx(0.3, abs=DT)  # trajectory phase lasts 0.3 s


def test_force_manipulability_formula():
    J = np.diag([2.0, 0.5, 4.0])
    assert force_manipulability(J) == pytest.approx(1.0 / 4.0)
    rng = np.random.default_rng(0)
    J = rng.normal(size=(3, 7))
    s = np.linalg.svd(J, compute_uv=False)
    assert force_manipulability(J) == pytest.approx(1.0 / np.prod(s))
    assert force_manipulability(np.zeros((3, 7))) == float("inf")
    with pytest.raises(ValueError):
        force_manipulability(np.zeros((7, 3)))


def _approach_log(errors, phases, q_ref_given=True):
    """One hole; step i has joint error vector of norm errors[i] (spread over joints 1 and 3)."""
    rec = RunLogRecorder(capacity_steps=8, capacity_solves=2)
    z3, z7 = np.zeros(3), np.zeros(7)
    q_ref = np.linspace(-0.5, 0.5, 7)
    for i, (e, ph) in enumerate(zip(errors, phases)):
        q = q_ref.copy()
        q[0] += 0.6 * e
        q[2] -= 0.8 * e
        rec.step(i * 1e-3, q, z7, z7, z3, z3, z3, z3, 0.0, int(ph), 0, q_ref=q_ref if q_ref_given else None)
    return rec.finish({"holes": [{"name": "hole1", "center": [0.5, 0, 0], "axis": [0, 0, 1]}],
                       "passes_completed": [True]})


def test_approach_tracking_error_percentiles_on_trajectory_steps_only():
    errs = np.arange(101) * 1e-3  # 0 .. 0.1 rad over the approach
    phases = [Phase.TRAJECTORY] * 101 + [Phase.INSERTION] * 20
    log = _approach_log(np.concatenate([errs, np.full(20, 5.0)]), phases)  # large errors outside the approach
    m = run_metrics(log)["approach_tracking_error_rad"]
    assert m["p50"] == pytest.approx(0.05, rel=1e-9)
    assert m["p99"] == pytest.approx(0.099, rel=1e-9)
    # saved and loaded: q_ref travels with the log
    assert approach_tracking_error(log, log.hole_index == 0) == m


def test_approach_tracking_error_round_trip_and_missing(tmp_path):
    log = _approach_log([0.02] * 10, [Phase.TRAJECTORY] * 10)
    log.save(tmp_path)
    back = RunLog.load(tmp_path)
    assert run_metrics(back)["approach_tracking_error_rad"]["p99"] == pytest.approx(0.02, rel=1e-9)
    m = run_metrics(_approach_log([0.02] * 10, [Phase.TRAJECTORY] * 10, q_ref_given=False))
    assert np.isnan(m["approach_tracking_error_rad"]["p99"])  # an old log without q_ref: undefined, not 0
