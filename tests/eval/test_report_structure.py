"""The report as a reader sees it: figures for the data present (and none drawn empty), no external
URL, a banner and no paper comparison for a run stopped early, human headers, provenance footer."""
import base64
import io
import json
import re

import numpy as np
from matplotlib import image as mpimg

from deburr.eval.metrics import run_metrics
from deburr.eval.report import PAPER_SCENARIO1, report_from_runs, write_report
from deburr.eval.runlog import Phase, RunLog

from .synthetic import single_hole_log


def _figures(page: str) -> dict[str, np.ndarray]:
    """{caption: decoded image} of every embedded figure."""
    out = {}
    for alt, b64 in re.findall(r'<img alt="([^"]*)" src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page):
        raw = base64.b64decode(b64)
        assert raw[:8] == b"\x89PNG\r\n\x1a\n"
        out[alt] = mpimg.imread(io.BytesIO(raw), format="png")
    return out


def _no_external(page: str) -> None:
    assert not re.search(r"(https?:)?//[a-z0-9.-]+\.[a-z]{2,}", page, re.I)
    assert "<script" not in page and "<link" not in page and "@import" not in page


def _wall_run():
    log = single_hole_log(contact="3d", obstacle=True, t_deburr=2.0, t_other=0.3, wall_pair=True)
    # the wall 235 mm from the hole: outside the path's view
    log.meta["obstacle_segments_xy"] = [[[0.22, 0.235], [0.82, 0.235]]]
    return log


def test_full_run_report_has_the_figures_of_its_data(tmp_path):
    log = _wall_run()
    page = write_report(tmp_path, "Scenario 1", [("3D, wall", log, run_metrics(log))],
                        PAPER_SCENARIO1).read_text()
    _no_external(page)
    figs = _figures(page)
    kinds = {"Path of the end effector": 0, "Normal and tangential force": 0, "Clearance over time": 0,
             "MPC solve-time histogram": 0}
    for cap in figs:
        for k in kinds:
            kinds[k] += cap.startswith(k)
    assert all(n == 1 for n in kinds.values()), kinds
    assert len(figs) == 4  # one condition: no overlay; one hole: no w_f scatter
    text = re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", page)
    assert "Pearson" not in text and not re.search(r"\bnan\b", text, re.I)
    for img in figs.values():  # nothing drawn empty: every figure has ink on it
        assert img.shape[0] > 100 and img.shape[1] > 100
        assert float(np.std(img[..., :3])) > 0.05
    assert "did not complete" not in page
    assert "<em>(paper)</em>" in page and "contact held" in page
    # the constrained pair: its margin and smallest distance in a table
    row = re.search(r"<tr><td[^>]*>3D, wall</td><td[^>]*>link5 / wall</td><td[^>]*>yes</td>.*?</tr>", page).group(0)
    assert ">10.0<" in row and ">6.0<" in row
    # human headers, units; no raw counter keys as headers
    assert "torque_clips" not in page.split("Actuator limits")[1].split("</tr>")[0]
    assert "torque rate over 1000 N m/s" in page
    assert "Provenance" in page and "report written" in page


def test_truncated_run_says_so_and_hides_the_paper(tmp_path):
    full = single_hole_log(t_deburr=2.0, t_other=0.3)
    # stopped during the approach: no insertion or deburring sample
    keep = full.t < 0.1995
    arrays = {k: getattr(full, k)[keep] for k in ("t", "q", "v", "tau", "tip_pos", "force_true", "force_meas",
                                                 "p_ref", "f_ref", "phase", "hole_index", "clearance",
                                                 "other_collision", "tip_in_hole", "slip", "ee_pos", "ee_ref")}
    ks = full.solve_t < 0.1995
    solves = {k: getattr(full, k)[ks] for k in ("solve_t", "solve_ms", "sqp_iters", "qp_iters",
                                                "deadline_miss", "fallback")}
    meta = dict(full.meta, truncated=True, duration_requested_s=0.2, passes_completed=[False])
    meta["clearance_cutoff_m"] = 0.05  # the synthetic clearance (50 mm) is then the cap
    log = RunLog(**arrays, **solves, meta=meta)
    assert not np.any(log.phase == Phase.DEBURRING)
    m = run_metrics(log)
    page = write_report(tmp_path, "Scenario 1", [("3D, wall", log, m)], PAPER_SCENARIO1).read_text()
    _no_external(page)
    banner = page.split('<div class="banner">')[1].split("</div>")[0]
    assert "did not complete" in banner and "0.2 s simulated of the task's 2.9 s" in banner
    assert page.index('class="banner"') < page.index("<h2>")  # at the top
    assert "(paper)" not in page and "contact held" not in page and "paper reports" not in page
    assert "&ge; 50" in page and ">50.0<" not in page  # a cap is a bound, not a measurement
    caps = list(_figures(page))
    assert not any(c.startswith("Path of the end effector") for c in caps)  # no insertion/deburring data
    assert not any(c.startswith("Normal and tangential force") for c in caps)  # zero before contact
    assert any(c.startswith("Clearance over time") for c in caps)
    assert not any(c.startswith("Force manipulability") for c in caps)


def test_interrupted_run_banner(tmp_path):
    log = single_hole_log(t_deburr=1.0, t_other=0.2)
    log.meta["interrupted"] = True
    page = write_report(tmp_path, "x", [("run", log, run_metrics(log))], PAPER_SCENARIO1).read_text()
    assert "was interrupted" in page and "(paper)" not in page


def test_several_conditions_get_the_overlay(tmp_path):
    conds = []
    for c in ("1d", "3d"):
        for wall in (False, True):
            log = single_hole_log(contact=c, obstacle=wall, t_deburr=1.0, t_other=0.2, wall_pair=True,
                                  amp_err=3.0 if c == "1d" else 1.0)
            if not wall:  # the pair watched where the wall would be, not constrained
                log.meta["clearance_pairs"] = [["link5", "wall", False]]
            conds.append((f"{c.upper()}, {'wall' if wall else 'no wall'}", log, run_metrics(log)))
    page = write_report(tmp_path, "Scenario 1", conds, PAPER_SCENARIO1).read_text()
    caps = list(_figures(page))
    assert sum(c.startswith("The conditions compared") for c in caps) == 1
    assert len(caps) == 5
    assert re.search(r"<tr><td[^>]*>1D, no wall</td><td[^>]*>link5 / wall</td><td[^>]*>no \(obstacle", page)
    assert re.search(r"<tr><td[^>]*>1D, wall</td><td[^>]*>link5 / wall</td><td[^>]*>yes<", page)


def test_provenance_footer_from_the_manifest(tmp_path):
    log = single_hole_log(t_deburr=1.0, t_other=0.2)
    run_dir = tmp_path / "run"
    log.save(run_dir)
    manifest = {"config": {}, "package_version": "0.1.0", "git_commit": "0123456789abcdef", "git_dirty": True,
                "command_line": ["deburr", "run", "--duration", "14"], "seed": 0,
                "dependencies": {"pin": "4.0.0", "mujoco": "4.0.1"}, "machine": {"cpus": 2},
                "started": "2026-12-12T03:00:00Z", "finished": "2026-12-12T03:01:00Z"}
    (run_dir / "manifest.json").write_text(json.dumps(manifest))
    page = report_from_runs(tmp_path / "rep", "x", {"run": run_dir}).read_text()
    foot = page.split("<footer>")[1]
    for s in ("0123456789abcdef", "uncommitted", "deburr run --duration 14", "2026-12-12T03:00:00Z",
              "pin 4.0.0", "0.1.0"):
        assert s in foot, s
    # absent or unreadable: the footer says so, nothing breaks
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "manifest.json").write_text("{not json")
    page = write_report(tmp_path / "bad", "x", [("run", log, run_metrics(log))]).read_text()
    assert "none found" in page.split("<footer>")[1]


def test_video_with_poster(tmp_path):
    log = single_hole_log(t_deburr=1.0, t_other=0.2)
    src = tmp_path / "runs"
    src.mkdir()
    (src / "run.mp4").write_bytes(b"\x00")
    (src / "run.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    page = write_report(tmp_path / "rep", "x", [("run", log, run_metrics(log))], video=src / "run.mp4").read_text()
    assert re.search(r'<video [^>]*poster="run.png"[^>]*src="run.mp4"', page)
    assert (tmp_path / "rep" / "run.png").exists() and (tmp_path / "rep" / "run.mp4").exists()
