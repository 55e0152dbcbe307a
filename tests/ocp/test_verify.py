from deburr.ocp.verify import print_table, run_checks


def test_all_checks_pass_and_cover_every_model(capsys):
    rows = run_checks(seed=0)
    names = [r["name"] for r in rows]
    for must in ("dynamics 1d kappa=5", "action 3d kappa=5 terminal", "action 1d kappa=0 running",
                 "residual tangential_force 3d", "collision distance gradient", "friction cone rows",
                 "friction pyramid inside", "pinocchio vs mujoco: mass"):
        assert any(n.startswith(must) for n in names), must
    bad = [r for r in rows if not r["ok"]]
    assert not bad, bad
    print_table(rows)
    assert "checks passed" in capsys.readouterr().out
