"""``deburr bench host``: how often the machine pauses a running program, and for how long.

A thread that does nothing but read the monotonic clock sees every moment it was not running as a gap between two
consecutive readings. On an idle machine with a real-time kernel the gaps stay in microseconds; a shared or virtual
machine pauses its programs now and then for milliseconds. A controller whose step is paused that long delivers
its plan that much later: in a measured-timing run such a pause is indistinguishable from a slow solve (README,
"Host stalls"). This measures the pauses themselves, with no controller code involved, so that a run's deadline
misses can be put beside what the host did in the same hour.
"""

from __future__ import annotations

import platform
import time

import numpy as np

GAP_THRESHOLDS_MS = (1.0, 5.0, 10.0, 20.0, 30.0, 50.0, 100.0)  # [ms] counted gaps, per second of the measurement


def measure_host(seconds: float = 20.0, record_ms: float = 1.0, log=print) -> dict:
    """Read the monotonic clock in a tight loop for ``seconds``; every gap between two readings longer than
    ``record_ms`` is recorded. Returns {seconds, readings, gaps_ms (the recorded gaps, sorted down), counts (gaps
    over each of GAP_THRESHOLDS_MS), per_s (the same per second), max_ms}."""
    if not (np.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be a number > 0, got {seconds!r}")
    clock = time.perf_counter
    gaps: list[float] = []
    n = 0
    limit = record_ms * 1e-3
    t0 = last = clock()
    end = t0 + seconds
    while True:
        t = clock()
        n += 1
        if t - last > limit:
            gaps.append(t - last)
        last = t
        if t >= end:
            break
    total = last - t0
    g = np.sort(np.array(gaps) * 1e3)[::-1]
    counts = {f">{th:g}ms": int(np.sum(g > th)) for th in GAP_THRESHOLDS_MS}
    result = {
        "seconds": total, "readings": n, "record_ms": record_ms,
        "counts": counts, "per_s": {k_: v / total for k_, v in counts.items()},
        "max_ms": float(g[0]) if len(g) else 0.0,
        "gaps_ms": [round(float(x), 3) for x in g[:200]],
        "machine": f"{platform.processor() or platform.machine()}, Python {platform.python_version()}",
    }
    log(f"deburr bench host: {total:.1f} s of clock readings ({n / total / 1e6:.1f} M/s), gaps between readings:")
    log("  " + "  ".join(f"{k_} {v} ({v / total:.2f}/s)" for k_, v in counts.items()))
    log(f"  longest {result['max_ms']:.1f} ms; a 500 Hz controller's 2 ms period and Scenario 2's 30 ms horizon "
        "are the thresholds that matter")
    return result
