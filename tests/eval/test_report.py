import base64
import json
import re

import numpy as np

from deburr.eval.metrics import HOLE_METRIC_KEYS, METRICS_SCHEMA_VERSION, run_metrics
from deburr.eval.plots import pearson
from deburr.eval.report import PAPER_SCENARIO1, PAPER_SCENARIO2, write_report

from .synthetic import multi_hole_log, single_hole_log


def _scenario1_conditions():
    out = []
    for c in ("1d", "3d"):
        for wall in (False, True):
            log = single_hole_log(contact=c, obstacle=wall, t_deburr=1.0, t_other=0.2,
                                  slip_at=1.2 if (c == "1d" and wall) else None)
            if wall:
                log.meta["obstacle_segments_xy"] = [[[0.51, 0.004], [0.53, 0.004]]]
            out.append((f"{c.upper()}, {'wall' if wall else 'no wall'}", log, run_metrics(log)))
    return out


def _no_network(page: str) -> None:
    assert not re.search(r"https?:", page)
    assert "<script" not in page and "<link" not in page


def test_report_scenario1(tmp_path):
    conds = _scenario1_conditions()
    (tmp_path / "run.mp4").write_bytes(b"\x00")
    path = write_report(tmp_path, "Scenario 1", conds, PAPER_SCENARIO1, video=tmp_path / "run.mp4")
    page = path.read_text()
    _no_network(page)
    assert "<table" in page and "5.35" in page and "4.40" in page
    assert "physics simulation" in page
    assert re.search(r'<video [^>]*src="run.mp4"', page)
    imgs = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert len(imgs) == 5  # path, force, conditions overlay, clearance, solve times
    for b in imgs:
        assert base64.b64decode(b)[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc.pop("schema_version") == METRICS_SCHEMA_VERSION
    assert set(doc) == {n for n, _, _ in conds}
    for m in doc.values():
        assert set(m) == set(HOLE_METRIC_KEYS)
    assert doc["1D, wall"]["slip"] is True and doc["3D, wall"]["slip"] is False
    # the paper's RMSE sits in the row of the matching condition (1D no wall), not elsewhere
    row = re.search(r"<tr><td[^>]*>1D, no wall</td>.*?</tr>", page.split("Metrics (")[1]).group(0)
    assert "5.35" in row and "4.40" not in row


def test_report_single_condition_metrics_json(tmp_path):
    log = single_hole_log(t_deburr=1.0, t_other=0.2)
    m = run_metrics(log)
    write_report(tmp_path, "one", [("3D, no wall", log, m)], None)
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert set(doc) == set(HOLE_METRIC_KEYS) | {"schema_version"}
    assert doc["normal_force_rmse_N"] == m["normal_force_rmse_N"]


def test_report_scenario2_scatter_and_extra_table(tmp_path):
    log = multi_hole_log(amps=(1, 2, 3, 4, 5), w_f=(10.0, 6.0, 7.0, 19.0, 12.0),
                         passes=(True,) * 5)
    m = run_metrics(log)
    page = write_report(tmp_path, "Scenario 2", [("multi-hole", log, m)], PAPER_SCENARIO2,
                        extra_tables=[("Extra", ["a", "b"], [["x", 1.5]])]).read_text()
    _no_network(page)
    assert len(re.findall(r"data:image/png;base64,", page)) == 5  # path, force, clearance, solve, w_f scatter
    for v in ("10.70", "19.02", "17.41", "100%", "Extra"):  # w_f to 2 decimals
        assert v in page
    r = pearson([10.0, 6.0, 7.0, 19.0, 12.0], [h["normal_force_rmse_N"] for h in m["holes"]])
    assert f"Pearson r = {r:.2f}" in page
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["success_rate"] == 1.0 and len(doc["holes"]) == 5


def test_report_scenario3_prior_vs_no_prior(tmp_path):
    a = multi_hole_log(scenario=3, passes=(True, True, True))
    b = multi_hole_log(scenario=3, amps=(4.0, 5.0, 6.0), passes=(True, False, True))
    write_report(tmp_path, "Scenario 3", [("prior", a, run_metrics(a)),
                                          ("no_prior", b, run_metrics(b))], None)
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert set(doc) == {"prior", "no_prior", "schema_version"}
    assert doc["prior"]["success_rate"] == 1.0
    assert np.isclose(doc["no_prior"]["success_rate"], 2 / 3)
    assert "time_to_reach_s" in doc["prior"]["holes"][0]


def test_report_from_saved_runs_uses_scenario_paper_numbers(tmp_path):
    from deburr.eval.report import report_from_runs

    runs = {}
    for name, log, _ in _scenario1_conditions():
        d = tmp_path / "runs" / name.replace(", ", "_").replace(" ", "")
        log.save(d)
        runs[name] = d
    page = report_from_runs(tmp_path / "rep", "Scenario 1", runs).read_text()
    _no_network(page)
    assert "5.35" in page and "tool slides out" in page
    doc = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert set(doc) == set(runs) | {"schema_version"}
