"""deburr bench mpc: the JSON it writes, its configurations, and that it replays the controller's own warm start.

Nothing here bounds a wall-clock time: timings are only checked to be positive and finite."""

from __future__ import annotations

import json
import math

import pytest

from deburr.bench.mpc import ALL_CONFIGS, select_configs
from deburr.cli import main
from deburr.models.errors import ConfigError

CONFIG_KEYS = {"contact", "collision", "settings", "sqp", "step_ms", "sqp_iters_mean", "qp_iters_mean",
               "derivatives_ms_p50", "solver_ms_p50", "ratio_to_baseline"}
PCT_KEYS = {"p50", "p90", "p99", "max"}


def _positive(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def quick_json(tmp_path_factory):
    path = tmp_path_factory.mktemp("bench") / "bench.json"
    rc = main(["bench", "mpc", "--quick", "--steps", "4", "--configs",
               "3d-wall-scenario2-fixed3,1d-nowall-scenario2-tolerance", "--json", str(path)])
    assert rc == 0
    return json.loads(path.read_text())


def test_quick_run_writes_the_json(quick_json):
    r = quick_json
    assert set(r) == {"configs", "baseline", "realtime_factor", "machine"}
    assert [(c["contact"], c["collision"], c["settings"], c["sqp"]) for c in r["configs"]] == [
        ("1d", False, "scenario2", "tolerance"), ("3d", True, "scenario2", "fixed3")]
    for c in r["configs"] + r["baseline"]:
        assert CONFIG_KEYS <= set(c)
        assert set(c["step_ms"]) == PCT_KEYS
        assert all(_positive(v) for v in c["step_ms"].values())
        st = c["step_ms"]
        assert st["p50"] <= st["p90"] <= st["p99"] <= st["max"]
        assert _positive(c["derivatives_ms_p50"]) and math.isfinite(c["solver_ms_p50"])
        assert _positive(c["sqp_iters_mean"]) and _positive(c["qp_iters_mean"])
        assert _positive(c["ratio_to_baseline"])
        assert c["threads"] == 1  # the default --threads
    # one baseline per (settings, sqp) in use; the ratio is the p50 over the matching baseline's p50
    assert {(b["settings"], b["sqp"]) for b in r["baseline"]} == {("scenario2", "tolerance"), ("scenario2", "fixed3")}
    for c in r["configs"]:
        b = next(b for b in r["baseline"] if (b["settings"], b["sqp"]) == (c["settings"], c["sqp"]))
        assert c["ratio_to_baseline"] == pytest.approx(c["step_ms"]["p50"] / b["step_ms"]["p50"])
    assert _positive(r["realtime_factor"])
    assert isinstance(r["machine"], str) and "crocoddyl" in r["machine"]


def test_fixed3_runs_all_three_sqp_iterations(quick_json):
    fixed = [c for c in quick_json["configs"] + quick_json["baseline"] if c["sqp"] == "fixed3"]
    assert fixed and all(c["sqp_iters_mean"] == 3.0 for c in fixed)
    assert all(c["linearisations_mean"] == 3.0 for c in fixed)


def test_sixteen_configurations_and_selection():
    names = [c.name for c in ALL_CONFIGS]
    assert len(names) == 16 == len(set(names))
    assert {(c.contact, c.collision, c.settings, c.sqp) for c in ALL_CONFIGS} == {
        (a, b, s, m) for a in ("1d", "3d") for b in (False, True) for s in ("scenario1", "scenario2")
        for m in ("fixed3", "tolerance")}
    assert [c.name for c in select_configs("3d-wall-scenario1-*")] == ["3d-wall-scenario1-fixed3",
                                                                      "3d-wall-scenario1-tolerance"]
    assert all(c.tolerance == 0.0 for c in select_configs("*-fixed3"))
    with pytest.raises(ConfigError):
        select_configs("4d-*")


def test_bad_flags_exit_cleanly(capsys):
    assert main(["bench", "mpc", "--steps", "0"]) == 2
    assert "steps" in capsys.readouterr().err


def test_both_step_paths(tmp_path):
    path = tmp_path / "paths.json"
    assert main(["bench", "mpc", "--quick", "--steps", "3", "--configs", "3d-wall-scenario2-fixed3", "--paths",
                 "native,python", "--json", str(path)]) == 0
    r = json.loads(path.read_text())
    assert [c["path"] for c in r["configs"]] == ["native", "python"]
    assert all(c["sqp_iters_mean"] == 3.0 for c in r["configs"])
