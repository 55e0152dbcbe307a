import numpy as np

from deburr.ocp.demo import run_demo


def test_demo_presses_thirty_newtons_into_hole1():
    out = run_demo("3d", verbose=False)
    assert out["force_profile"][0] == 0.0
    assert abs(out["final_force"] - 30.0) < 1.0
    assert out["iters"] == 3 and np.isfinite(out["kkt"])
    assert out["max_abs_torque"] <= 87.0 + 1e-6
