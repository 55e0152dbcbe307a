"""What the native-against-Python tests compare: a model's calc/calcDiff outputs, equal to a relative tolerance."""

import numpy as np

TOL = 1e-9
KEYS = ("xnext", "Fx", "Fu", "Lx", "Lu", "Lxx", "Lxu", "Luu", "g", "Gx", "Gu")


def evaluate(model, x, u):
    """The outputs of ``model`` at (x, u) (terminal: u None) as arrays, the cost included."""
    data = model.createData()
    if u is None:
        model.calc(data, x)
        model.calcDiff(data, x)
    else:
        model.calc(data, x, u)
        model.calcDiff(data, x, u)
    out = {k: np.array(getattr(data, k), dtype=float).copy() for k in KEYS}
    out["cost"] = np.array([data.cost])
    return out


def assert_equal(py, nat, label):
    """Every output of ``nat`` equals that of ``py`` within TOL times max(1, |py|)."""
    for key in py:
        ref, val = py[key], nat[key]
        assert ref.shape == val.shape, (label, key, ref.shape, val.shape)
        scale = max(1.0, float(np.abs(ref).max(initial=0.0)))
        err = float(np.abs(ref - val).max(initial=0.0))
        assert err <= TOL * scale, (label, key, err)
