"""Scenario 1's comparison rows (1D, 3D, 3D + friction cone, classical) and their command-line flags."""

import pytest

from deburr.cli import main
from deburr.scenarios.scenario1 import ALL_CONDITIONS, Condition, comparison_conditions


def test_comparison_rows():
    rows = comparison_conditions(("ffmpc", "classical"), walls=(False, True))
    assert [c.name for c in rows] == ["1D no wall", "3D no wall", "3D no wall + cone", "classical no wall",
                                      "1D with wall", "3D with wall", "3D with wall + cone", "classical with wall"]
    assert len({c.slug for c in rows}) == len(rows)
    assert [c.name for c in comparison_conditions(("classical",), walls=(True,))] == ["classical with wall"]
    assert ALL_CONDITIONS[3] == Condition("3d", True)  # the four paper conditions are unchanged


@pytest.mark.parametrize("argv", [
    ["scenario", "1", "--contact", "1d", "--friction-cone"],
    ["scenario", "1", "--controllers", "ffmpc"],  # without --all
    ["scenario", "1", "--all", "--controllers", "ffmpc,pid"],
    ["scenario", "1", "--controller", "classical", "--assumed-stiffness", "-5", "--duration", "0.01"],
    ["scenario", "1", "--friction", "-0.2", "--duration", "0.01"],
])
def test_bad_flags_exit_2(argv, tmp_path, capsys):
    assert main(argv + ["--out", str(tmp_path), "--no-video"]) == 2
    assert "error" in capsys.readouterr().err


@pytest.mark.parametrize("extra", [[], ["--friction-cone"]])
def test_run_command_with_and_without_the_cone(extra, tmp_path):
    assert main(["run", "--duration", "0.02", "--no-video", "--solve-timing", "ideal", "--out", str(tmp_path)]
                + extra) == 0
