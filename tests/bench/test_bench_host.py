"""``deburr bench host``: the clock-gap measurement of the machine's pauses."""

import json

import pytest

from deburr.bench.host import GAP_THRESHOLDS_MS, measure_host
from deburr.cli import main


def test_bench_host_counts_the_gaps_between_clock_readings(tmp_path, capsys):
    out = tmp_path / "host.json"
    assert main(["bench", "host", "--seconds", "0.2", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["seconds"] >= 0.2 and doc["readings"] > 1000
    counts = [doc["counts"][f">{th:g}ms"] for th in GAP_THRESHOLDS_MS]
    assert counts == sorted(counts, reverse=True)  # a longer threshold never counts more gaps
    assert doc["gaps_ms"] == sorted(doc["gaps_ms"], reverse=True)
    assert all(g > doc["record_ms"] for g in doc["gaps_ms"]) and counts[0] >= len(doc["gaps_ms"])
    assert doc["max_ms"] == pytest.approx(doc["gaps_ms"][0] if doc["gaps_ms"] else 0.0, abs=1e-3)
    assert "gaps between readings" in capsys.readouterr().out


def test_a_gap_made_on_purpose_is_seen(monkeypatch):
    """A clock that jumps 40 ms once (as a paused program sees it) shows as one gap of 40 ms."""
    import deburr.bench.host as host

    ticks = iter([0.0] + [1e-6 * k for k in range(1, 1000)] + [0.04 + 1e-6 * k for k in range(1000, 3000)] + [10.0])
    monkeypatch.setattr(host.time, "perf_counter", lambda: next(ticks))
    doc = measure_host(seconds=0.041, log=lambda *_: None)
    assert doc["counts"][">30ms"] == 1 and doc["counts"][">50ms"] == 0
    assert doc["max_ms"] == pytest.approx(40.0, abs=0.01)
    with pytest.raises(ValueError):
        measure_host(seconds=0.0)
