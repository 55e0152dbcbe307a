"""Streaming low-pass filter for the force measurement (the paper: second-order Butterworth, 10 Hz
cut-off, run at the 1 kHz control rate)."""

from __future__ import annotations

import numpy as np
from scipy import signal

from deburr.models.errors import ConfigError


class Butterworth:
    """Second-order Butterworth low-pass, one direct-form II transposed biquad per channel.

    The first sample initialises the state at steady state for that sample (no start-up transient).
    A sample with a non-finite entry is rejected channel-wise: that channel's state is left untouched,
    its last good output is returned, and ``rejected`` counts it; a NaN never enters the state."""

    def __init__(self, cutoff_hz: float = 10.0, rate_hz: float = 1000.0, channels: int = 3):
        if not (np.isfinite(cutoff_hz) and np.isfinite(rate_hz) and 0 < cutoff_hz < rate_hz / 2):
            raise ConfigError(
                f"Butterworth: cut-off must be in (0, rate/2) = (0, {rate_hz / 2}) Hz, got {cutoff_hz} Hz"
            )
        if int(channels) != channels or channels < 1:
            raise ConfigError(f"Butterworth: channels must be a positive integer, got {channels!r}")
        self.cutoff_hz = float(cutoff_hz)  # [Hz]
        self.rate_hz = float(rate_hz)  # [Hz]
        self.channels = int(channels)
        b, a = signal.butter(2, self.cutoff_hz, btype="low", fs=self.rate_hz)
        self.b = b / a[0]
        self.a = a / a[0]
        self._zi_unit = signal.lfilter_zi(self.b, self.a)  # (2,) steady state for a unit input
        self.z = np.zeros((self.channels, 2))
        self.y = np.zeros(self.channels)
        self.rejected = 0  # number of channel samples rejected as non-finite
        self._started = np.zeros(self.channels, dtype=bool)

    def reset(self) -> None:
        self.z[:] = 0.0
        self.y[:] = 0.0
        self.rejected = 0
        self._started[:] = False

    def __call__(self, x) -> np.ndarray:
        """Filter one sample (channels,); returns the filtered sample (a copy)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (self.channels,):
            raise ConfigError(f"Butterworth: expected a sample of {self.channels} channels, got shape {x.shape}")
        ok = np.isfinite(x)
        self.rejected += int(np.count_nonzero(~ok))
        first = ok & ~self._started
        if np.any(first):
            self.z[first] = np.outer(x[first], self._zi_unit)
            self._started |= first
        b0, b1, b2 = self.b
        _, a1, a2 = self.a
        xs = np.where(ok, x, 0.0)
        y = b0 * xs + self.z[:, 0]
        z0 = b1 * xs - a1 * y + self.z[:, 1]
        z1 = b2 * xs - a2 * y
        self.z[ok, 0] = z0[ok]
        self.z[ok, 1] = z1[ok]
        self.y[ok] = y[ok]
        return self.y.copy()
