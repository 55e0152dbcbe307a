"""deburr bench mpc --scaling: the JSON it writes (every configuration names contact, pairs, nodes, settings, sqp,
step_ms and solve_ms), the figure, and the rigid baseline's collision pairs (signed distances equal coal's, their
Jacobian equal to finite differences). No wall-clock time is bounded."""

from __future__ import annotations

import json
import math

import numpy as np
import pinocchio as pin
import pytest

from deburr.bench.baseline import RigidBaselineMPC
from deburr.bench.scaling import SCENE, scene_pairs
from deburr.cli import main
from deburr.models.geometry import build_collision_model
from deburr.models.robot import Q_HOME
from deburr.models.scene import load_scene

pytest.importorskip("deburr.native._native")


def test_quick_scaling_writes_json_and_figure(tmp_path):
    path = tmp_path / "scaling.json"
    assert main(["bench", "mpc", "--scaling", "--quick", "--json", str(path)]) == 0
    r = json.loads(path.read_text())
    assert (tmp_path / "scaling.png").stat().st_size > 1000
    assert {(c["contact"], c["pairs"]) for c in r["configs"]} == {("3d", 0), ("3d", 1), ("rigid", 0), ("rigid", 1)}
    for c in r["configs"]:
        assert {"contact", "pairs", "nodes", "settings", "sqp", "step_ms", "solve_ms"} <= set(c)
        assert isinstance(c["pairs"], int) and c["nodes"] == 10 and c["settings"] == "scenario2" and c["sqp"] == "fixed3"
        for key in ("step_ms", "solve_ms"):
            assert set(c[key]) == {"p50", "p90", "p99", "max"}
            assert all(math.isfinite(v) and v > 0 for v in c[key].values())
        assert c["solve_ms"]["p50"] <= c["step_ms"]["max"]
        assert c["qp_kernels"] == "fixed-size"


def test_scaling_interleaves_both_qp_kernels(tmp_path):
    path = tmp_path / "scaling.json"
    assert main(["bench", "mpc", "--scaling", "--quick", "--pairs", "1", "--qp-kernels", "fixed-size,csqp",
                 "--json", str(path)]) == 0
    r = json.loads(path.read_text())
    assert r["qp_kernels"] == ["fixed-size", "csqp"]
    rows = {(c["contact"], c["qp_kernels"]) for c in r["configs"]}
    assert rows == {("3d", "fixed-size"), ("3d", "csqp"), ("rigid", "fixed-size")}
    assert main(["bench", "mpc", "--qp-kernels", "csqp", "--quick"]) == 2  # --scaling only


def test_baseline_collision_residual_is_the_signed_distance(robot):
    cm = build_collision_model(robot, load_scene(SCENE))
    pairs = scene_pairs(cm, 4)
    base = RigidBaselineMPC(robot, 3, 0.01, 10, 0.0, q0=Q_HOME, collision_model=cm, collision_pairs=pairs)
    rng = np.random.default_rng(0)
    gm = cm.geom_model
    gd = pin.GeometryData(gm)
    pd = robot.model.createData()

    def residual(q):
        x = np.concatenate([q, np.zeros(7)])
        m, d = base.terminal_model, base.problem.terminalData
        m.calc(d, x)
        m.calcDiff(d, x)
        return np.array(d.differential.constraints.constraints["collision"].residual.r), \
            np.array(d.differential.constraints.constraints["collision"].residual.Rx)

    for _ in range(3):
        q = Q_HOME + rng.normal(0, 0.2, 7)
        r, Rx = residual(q)
        pin.updateGeometryPlacements(robot.model, pd, gm, gd, q)
        for j, (a, b) in enumerate(pairs):
            assert r[j] == pytest.approx(pin.computeDistance(gm, gd, cm.pair_index(a, b)).min_distance, abs=1e-12)
        h = 1e-6
        fd = np.column_stack([(residual(q + h * e)[0] - residual(q - h * e)[0]) / (2 * h) for e in np.eye(7)])
        np.testing.assert_allclose(Rx[:, :7], fd, atol=1e-5)
        assert np.all(Rx[:, 7:] == 0)


def test_scaling_measures_both_step_paths_interleaved(tmp_path):
    path = tmp_path / "paths.json"
    assert main(["bench", "mpc", "--scaling", "--quick", "--paths", "native,python", "--pairs", "1", "--nodes", "5",
                 "--json", str(path)]) == 0
    r = json.loads(path.read_text())
    assert r["paths"] == ["native", "python"]
    soft = [c for c in r["configs"] if c["contact"] == "3d"]
    assert sorted(c["path"] for c in soft) == ["native", "python"]
    assert all(c["pairs"] == 1 and c["nodes"] == 5 for c in r["configs"])
    assert len([c for c in r["configs"] if c["contact"] == "rigid"]) == 1


@pytest.mark.parametrize("flags", [["--paths", "cuda"], ["--pairs", "a,b"], ["--settings", "scenario9"],
                                   ["--nodes", "0"]])
def test_scaling_flags_are_checked(flags, capsys):
    assert main(["bench", "mpc", "--scaling", "--quick", *flags]) == 2
    assert flags[0] in capsys.readouterr().err
