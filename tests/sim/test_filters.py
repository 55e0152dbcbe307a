"""The streaming Butterworth filter equals scipy's lfilter and has its -3 dB point at 10 Hz."""

import numpy as np
import pytest
from scipy import signal

from deburr.models.errors import ConfigError
from deburr.sim.filters import Butterworth


def test_matches_lfilter_with_steady_state_start():
    rng = np.random.default_rng(0)
    n = 3000
    t = np.arange(n) / 1000.0
    x = np.stack([30 + 5 * np.sin(2 * np.pi * 2 * t), rng.normal(0, 1, n), np.sign(np.sin(2 * np.pi * 0.7 * t))], 1)
    f = Butterworth(10.0, 1000.0, channels=3)
    y = np.array([f(xi) for xi in x])
    b, a = signal.butter(2, 10.0, fs=1000.0)
    ref = np.stack([signal.lfilter(b, a, x[:, c], zi=signal.lfilter_zi(b, a) * x[0, c])[0] for c in range(3)], 1)
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-10)
    # steady-state start: a constant input comes out unchanged from the first sample
    g = Butterworth(channels=1)
    assert np.allclose([g([30.0])[0] for _ in range(5)], 30.0, atol=1e-12)


@pytest.mark.parametrize("freq, gain_db", [(10.0, -3.0103), (1.0, 0.0), (100.0, -40.0)])
def test_gain(freq, gain_db):
    f = Butterworth(10.0, 1000.0, channels=1)
    n = 6000
    x = np.sin(2 * np.pi * freq * np.arange(n) / 1000.0)
    y = np.array([f([xi])[0] for xi in x])
    tail = slice(n // 2, n)
    gain = 20 * np.log10(np.sqrt(np.mean(y[tail] ** 2) / np.mean(x[tail] ** 2)))
    tol = 0.05 if freq <= 10 else 1.0  # the bilinear transform steepens the roll-off a little at 100 Hz
    assert abs(gain - gain_db) < tol, gain


def test_non_finite_samples_are_rejected():
    f = Butterworth(channels=3)
    for _ in range(100):
        f([1.0, 2.0, 3.0])
    held = f([np.nan, 2.0, np.inf])
    assert f.rejected == 2
    assert np.all(np.isfinite(held))
    assert held[0] == pytest.approx(1.0) and held[2] == pytest.approx(3.0)
    for _ in range(50):
        y = f([1.0, 2.0, 3.0])
    assert np.allclose(y, [1.0, 2.0, 3.0]) and np.all(np.isfinite(f.z))
    # a first sample that is NaN does not start the channel
    g = Butterworth(channels=1)
    assert g([np.nan])[0] == 0.0 and g.rejected == 1
    assert g([5.0])[0] == pytest.approx(5.0)


def test_bad_configuration():
    with pytest.raises(ConfigError, match="cut-off"):
        Butterworth(600.0, 1000.0)
    with pytest.raises(ConfigError, match="channels"):
        Butterworth(channels=0)
    with pytest.raises(ConfigError, match="3 channels"):
        Butterworth(channels=3)([1.0, 2.0])
