"""Self-contained HTML report (+ metrics.json) of one or several simulated conditions.

The report opens in a browser without network: figures are embedded as base64 PNG, there is no
external stylesheet or script, and a video is referenced by its file name relative to the report.

One table mechanism (:func:`html_table`) and one figure mechanism (:func:`embed_png`) serve every
scenario. A *unit* is one (condition, hole) pair: a single-hole condition is one unit, a
multi-hole condition gives one unit per hole. The paper's numbers sit beside the simulated ones in
columns marked "(paper)"; they are quoted from the paper, never measured here.
"""
from __future__ import annotations

import base64
import dataclasses
import html
import json
import re
import shutil
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from deburr.eval import plots
from deburr.eval.metrics import SOLVE_PERCENTILE_KEYS
from deburr.eval.runlog import RunLog, to_jsonable

# ---- the paper's numbers (quoted from the paper, Experiments section) --------------------------
# An entry is matched to a unit through "match" (keys of the run's meta, plus "hole" = index of
# the hole within the condition); string values compare case-insensitively.
PAPER_SCENARIO1: dict = {
    "source": "paper, Sec. Experiments, Scenario 1 (text and force figures)",
    "entries": {
        "1D, no wall": {"match": {"contact": "1d", "obstacle": False},
                        "normal_force_rmse_N": 5.35, "note": "tracks the reference circle"},
        "3D, no wall": {"match": {"contact": "3d", "obstacle": False},
                        "normal_force_rmse_N": 4.40, "note": "tracks the reference circle"},
        "1D, wall": {"match": {"contact": "1d", "obstacle": True}, "slip": True,
                     "note": "tool slides out of the hole; tangential force exceeds the cone"},
        "3D, wall": {"match": {"contact": "3d", "obstacle": True}, "slip": False,
                     "note": "contact held; path deflected by the collision constraint"},
    },
}

PAPER_SCENARIO2: dict = {
    "source": "paper, Table I (w_f and force RMSE per hole) and Sec. Scenario 2 (success rate)",
    "entries": {
        f"Hole {i + 1}": {"match": {"hole": i}, "force_manipulability": w, "normal_force_rmse_N": r,
                          "slip": False, "collision": False, "success": True}
        for i, (w, r) in enumerate([(10.6956, 11.30), (6.4821, 7.98), (6.9166, 17.20),
                                    (19.0211, 17.41), (12.3884, 15.34)])
    },
    "summary": {"success_rate": 1.0},
}

PAPER_SCENARIO3: dict = {
    "source": "paper, Sec. Scenario 3 (qualitative only: accompanying video, no numbers)",
    "entries": {},
    "notes": ["Holes are reached and machined within the accuracy range observed in Scenario 2.",
              "The paper reports no prior-vs-no-prior numbers; that comparison is ours."],
}

# (metric key, column header, format)
METRIC_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("normal_force_rmse_N", "normal force RMSE, measured [N]", "{:.2f}"),
    ("normal_force_rmse_true_N", "normal force RMSE, true [N]", "{:.2f}"),
    ("tangential_to_normal_max", "max |&lambda;<sub>&perp;</sub>|/&lambda;<sub>&par;</sub>",
     "{:.3f}"),
    ("friction_cone_violation_s", "outside friction cone [s]", "{:.3f}"),
    ("tangential_to_normal_max_true", "max |&lambda;<sub>&perp;</sub>|/&lambda;<sub>&par;</sub>, true",
     "{:.3f}"),
    ("friction_cone_violation_true_s", "outside friction cone, true [s]", "{:.3f}"),
    ("slip", "slip", "{}"),
    ("collision", "other collision", "{}"),
    ("min_clearance_m", "min clearance [mm]", "mm"),
    ("success", "success", "{}"),
    ("force_manipulability", "w<sub>f</sub> [-]", "{:.4f}"),
    ("time_to_reach_s", "time to reach [s]", "{:.2f}"),
)

SIMULATION_NOTE = (
    "Every number and figure in this report comes from a physics simulation (a MuJoCo model of a "
    "torque-controlled Panda with a force-torque sensor and a spherical tool), not from a real "
    "robot. Columns marked <em>(paper)</em> quote the paper's reported values for comparison; "
    "they were not measured here. Solve times are wall-clock times of this machine."
)


@dataclasses.dataclass
class Unit:
    label: str
    condition: str
    log: RunLog
    hole: int
    hole_name: str
    metrics: dict


def units_of(conditions: Sequence[tuple[str, RunLog, dict]]) -> list[Unit]:
    """Flatten conditions into (condition, hole) units."""
    out = []
    for name, log, m in conditions:
        if "holes" in m:
            names = m.get("hole_names") or [h.get("name", f"hole{i + 1}")
                                            for i, h in enumerate(log.holes)]
            for i, hm in enumerate(m["holes"]):
                out.append(Unit(f"{name} / {names[i]}", name, log, i, str(names[i]), hm))
        else:
            hn = str(log.holes[0].get("name", "hole1")) if log.holes else "hole1"
            out.append(Unit(name, name, log, 0, hn, m))
    return out


def _norm(v: Any) -> Any:
    return v.lower() if isinstance(v, str) else v


def paper_entry(paper: dict | None, unit: Unit) -> tuple[str, dict] | None:
    """The paper entry matched to ``unit`` (by its ``match`` dict, else by label/hole name)."""
    if not paper:
        return None
    for key, e in paper.get("entries", {}).items():
        match = e.get("match")
        if match is not None:
            vals = {k: unit.hole if k == "hole" else unit.log.meta.get(k) for k in match}
            if all(_norm(vals[k]) == _norm(v) for k, v in match.items()):
                return key, e
        else:
            slug = lambda s: re.sub(r"[^a-z0-9]", "", str(s).lower())  # noqa: E731
            if slug(key) in (slug(unit.label), slug(unit.hole_name), slug(unit.condition)):
                return key, e
    return None


# ---- generic table and figure mechanism ---------------------------------------------------------
def fmt(v: Any, spec: str = "{:.3g}") -> str:
    """Cell text: '-' for missing/NaN, yes/no for bools, ``spec`` for numbers ('mm': m -> mm)."""
    if v is None:
        return "&ndash;"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)) and spec in ("{}", "{:.3g}"):
        return str(int(v))
    if isinstance(v, (float, np.floating, int, np.integer)):
        if not np.isfinite(v):
            return "&ndash;"
        if spec == "mm":
            return f"{1e3 * float(v):.1f}"
        return spec.format(float(v)) if spec != "{}" else f"{float(v):.3g}"
    return html.escape(str(v))


def html_table(title: str, headers: Sequence[str], rows: Sequence[Sequence[str]],
               paper_cols: Sequence[int] = (), note: str | None = None) -> str:
    """HTML table; ``headers`` may hold entities/markup, cells are already formatted strings.
    Column indices in ``paper_cols`` get the paper style."""
    pc = set(paper_cols)
    th = "".join(f'<th class="{"paper" if j in pc else ""}">{h}</th>'
                 for j, h in enumerate(headers))
    body = "".join(
        "<tr>" + "".join(f'<td class="{"paper" if j in pc else ""}">{c}</td>'
                         for j, c in enumerate(r)) + "</tr>" for r in rows)
    n = f'<p class="note">{note}</p>' if note else ""
    return f"<h2>{html.escape(title)}</h2>\n<table><tr>{th}</tr>{body}</table>{n}\n"


def embed_png(path: str | Path, caption: str) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return (f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>\n")


# ---- tables -------------------------------------------------------------------------------------
def metrics_table(units: Sequence[Unit], paper: dict | None) -> str:
    present = [c for c in METRIC_COLUMNS if any(c[0] in u.metrics for u in units)]
    matched = [paper_entry(paper, u) for u in units]
    paper_keys = {k for m in matched if m for k in m[1] if k not in ("match", "note")}
    headers, paper_cols = ["condition / hole"], []
    for key, head, _ in present:
        headers.append(head)
        if key in paper_keys:
            paper_cols.append(len(headers))
            headers.append(head.replace(", measured", "") + " <em>(paper)</em>")
    has_note = any(m and "note" in m[1] for m in matched)
    if has_note:
        paper_cols.append(len(headers))
        headers.append("paper reports")
    rows = []
    for u, m in zip(units, matched):
        r = [html.escape(u.label)]
        for key, _, spec in present:
            r.append(fmt(u.metrics.get(key), spec))
            if key in paper_keys:
                r.append(fmt(m[1].get(key), spec) if m else "&ndash;")
        if has_note:
            r.append(html.escape(f"{m[0]}: {m[1].get('note', '')}") if m else "&ndash;")
        rows.append(r)
    note = ("Force metrics over the deburring phase of each hole; normal force "
            "&lambda;<sub>&par;</sub> = n<sup>T</sup>&lambda; on the hole axis n, tangential "
            "&lambda;<sub>&perp;</sub> = (I - nn<sup>T</sup>)&lambda;, cone "
            "|&lambda;<sub>&perp;</sub>| &le; &mu;&lambda;<sub>&par;</sub>.")
    if paper:
        note += " Paper values: " + html.escape(paper.get("source", "the paper")) + "."
    return html_table("Metrics (simulation beside the paper)", headers, rows, paper_cols, note)


def summary_table(conditions: Sequence[tuple[str, RunLog, dict]], paper: dict | None) -> str:
    psr = (paper or {}).get("summary", {}).get("success_rate")
    headers = ["condition", "scenario", "contact", "obstacle", "holes", "success rate",
               "mean normal RMSE [N]"]
    if psr is not None:
        headers.append("success rate <em>(paper)</em>")
    rows = []
    for name, log, m in conditions:
        per = m["holes"] if "holes" in m else [m]
        sr = m.get("success_rate", float(np.mean([bool(h.get("success")) for h in per])))
        rmse = [h.get("normal_force_rmse_N") for h in per]
        rmse = [x for x in rmse if x is not None and np.isfinite(x)]
        r = [html.escape(name), fmt(log.meta.get("scenario")), fmt(log.meta.get("contact")),
             fmt(log.meta.get("obstacle")), str(len(per)), f"{100 * sr:.0f}%",
             fmt(float(np.mean(rmse)) if rmse else None, "{:.2f}")]
        if psr is not None:
            r.append(f"{100 * psr:.0f}%")
        rows.append(r)
    return html_table("Conditions", headers, rows, [len(headers) - 1] if psr is not None else [])


def timing_table(units: Sequence[Unit]) -> str:
    headers = ["condition / hole", *[f"solve {k} [ms]" for k in SOLVE_PERCENTILE_KEYS],
               "control period [ms]", "deadline misses", "fallbacks"]
    rows = []
    for u in units:
        t = u.metrics.get("mpc_solve_ms", {})
        rate = u.log.meta.get("mpc_rate_hz")
        rows.append([html.escape(u.label), *[fmt(t.get(k), "{:.2f}") for k in SOLVE_PERCENTILE_KEYS],
                     fmt(1000.0 / rate if rate else None, "{:.2f}"),
                     fmt(u.metrics.get("deadline_misses")), fmt(u.metrics.get("fallbacks"))])
    return html_table("MPC timing (wall clock of this machine)", headers, rows)


def limits_table(units: Sequence[Unit]) -> str:
    keys: list[str] = []
    for u in units:
        for k in u.metrics.get("limit_violations", {}):
            if k not in keys:
                keys.append(k)
    rows = [[html.escape(u.label), *[fmt(u.metrics.get("limit_violations", {}).get(k)) for k in keys]]
            for u in units]
    note = ("torque_clips, torque_rate_violations, velocity_violations: the loop's counters over "
            "the whole run; *_samples: recounted here from the logged torques and velocities "
            "against the Panda's limits (87/12 Nm, 1000 Nm/s, 2.175/2.61 rad/s).")
    return html_table("Actuator limits", ["condition / hole", *keys], rows, note=note)


# ---- figures ------------------------------------------------------------------------------------
def standard_figures(units: Sequence[Unit], conditions, fig_dir: Path,
                     paper: dict | None, plane: str = "xy") -> list[tuple[str, Path]]:
    panels = [(u.label, u.log, u.hole) for u in units]
    figs = [
        (f"Tip trajectory ({'world x-y' if plane == 'xy' else 'hole plane'}; insertion and deburring) coloured by the measured normal force; "
         "dashed: reference path; red +: hole centre; red lines: obstacle trace.",
         plots.plot_xy_force(panels, fig_dir / "xy_force.png", plane=plane)),
        ("Normal and tangential force with the friction-cone bound and the force reference; "
         "background: task phase.",
         plots.plot_force_timeseries(panels, fig_dir / "force_timeseries.png")),
        ("MPC solve-time histogram; dashed: control period.",
         plots.plot_solve_times([(n, log) for n, log, _ in conditions], fig_dir / "solve_ms.png")),
    ]
    wf = [u.metrics.get("force_manipulability") for u in units]
    if any(w is not None and np.isfinite(w) for w in wf):
        ref = None
        if paper:
            es = [e for e in paper.get("entries", {}).values()
                  if "force_manipulability" in e and "normal_force_rmse_N" in e]
            if es:
                ref = ([e["force_manipulability"] for e in es],
                       [e["normal_force_rmse_N"] for e in es])
        wf = [np.nan if w is None else w for w in wf]
        rmse = [u.metrics.get("normal_force_rmse_N", np.nan) for u in units]
        p, r = plots.plot_manipulability_rmse([u.hole_name for u in units], wf, rmse,
                                              fig_dir / "manipulability_rmse.png", paper=ref)
        figs.append((f"Force manipulability vs normal-force RMSE (simulation Pearson r = {r:.2f}"
                     + (f"; paper Table I r = {plots.pearson(*ref):.2f}" if ref else "") + ").", p))
    return figs


# ---- the report ---------------------------------------------------------------------------------
CSS = """body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1em 0;font-size:.9em}
th,td{border:1px solid #bbb;padding:.25em .5em;text-align:right}
th:first-child,td:first-child{text-align:left}th{background:#eee}
td.paper,th.paper{background:#fff6dd}.note{font-size:.85em;color:#555}
figure{margin:1em 0}img{max-width:100%}figcaption{font-size:.85em;color:#444}
.sim{background:#eef5ff;border-left:4px solid #47c;padding:.5em 1em}"""


def _describe(conditions) -> str:
    items = []
    for name, log, _ in conditions:
        m = log.meta
        bits = [f"scenario {m.get('scenario', '?')}", f"contact model {m.get('contact', '?')}",
                "obstacle" if m.get("obstacle") else "no obstacle",
                f"MPC {m.get('mpc_rate_hz', '?')} Hz", f"&mu; = {m.get('mu', '?')}",
                f"{len(log.holes)} hole(s)", f"{log.n_steps} physics steps "
                f"({log.t[-1] - log.t[0]:.1f} s simulated)" if log.n_steps else "no steps",
                f"{log.n_solves} MPC solves"]
        items.append(f"<li><b>{html.escape(name)}</b>: " + ", ".join(bits) + "</li>")
    return "<ul>" + "".join(items) + "</ul>"


def write_report(out_dir: str | Path, title: str,
                 conditions: Sequence[tuple[str, RunLog, dict]],
                 paper_reference: dict | None = None, video: str | Path | None = None,
                 extra_tables: Sequence[tuple[str, Sequence[str], Sequence[Sequence[Any]]]] = (),
                 figures: Sequence[tuple[str, str | Path]] = (),
                 description: str | None = None, trajectory_plane: str = "xy") -> Path:
    """Write ``out_dir/metrics.json``, ``out_dir/figures/*.png`` and ``out_dir/report.html``.

    conditions: ``(name, log, metrics)`` with ``metrics`` from :func:`run_metrics` (or any dict
    of the same shape). metrics.json holds the metrics dict for one condition, ``{name: metrics}``
    for several (Scenario 3: name the conditions "prior" and "no_prior").
    paper_reference: e.g. :data:`PAPER_SCENARIO1`; extra_tables: ``(title, headers, rows)``;
    figures: extra ``(caption, png_path)``; video: an MP4, referenced by its name relative to
    ``out_dir`` (copied there if it lies elsewhere); trajectory_plane: "xy" (world x-y, the
    paper's view) or "hole" (plane orthogonal to each hole's axis). Returns the report path.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not conditions:
        raise ValueError("write_report: no conditions")
    doc = conditions[0][2] if len(conditions) == 1 else {n: m for n, _, m in conditions}
    (out / "metrics.json").write_text(json.dumps(to_jsonable(doc), indent=2))

    units = units_of(conditions)
    parts = [f"<h1>{html.escape(title)}</h1>",
             f'<p class="sim">{SIMULATION_NOTE}</p>']
    if description:
        parts.append(f"<p>{html.escape(description)}</p>")
    parts.append("<h2>What was simulated</h2>" + _describe(conditions))
    parts.append(summary_table(conditions, paper_reference))
    parts.append(metrics_table(units, paper_reference))
    for note in (paper_reference or {}).get("notes", []):
        parts.append(f'<p class="note">Paper: {html.escape(note)}</p>')
    parts.append(timing_table(units))
    parts.append(limits_table(units))
    for t_title, headers, rows in extra_tables:
        parts.append(html_table(t_title, [html.escape(str(h)) for h in headers],
                                [[fmt(c) for c in r] for r in rows]))
    parts.append("<h2>Figures</h2>")
    for caption, p in [*standard_figures(units, conditions, out / "figures", paper_reference,
                                        trajectory_plane),
                       *figures]:
        parts.append(embed_png(p, caption))
    if video is not None:
        v = Path(video)
        if v.is_absolute() or not (out / v).exists():
            if v.exists() and v.resolve().parent != out.resolve():
                shutil.copy2(v, out / v.name)
            v = Path(v.name)
        parts.append("<h2>Video</h2>")
        if (out / v).exists():
            parts.append(f'<video controls width="800" src="{html.escape(v.as_posix())}"></video>')
        else:
            parts.append(f"<p>Video file {html.escape(v.as_posix())} not found.</p>")
    page = ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{CSS}</style></head><body>\n"
            + "\n".join(parts) + "\n</body></html>\n")
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path


PAPER_REFERENCE: dict[int, dict] = {1: PAPER_SCENARIO1, 2: PAPER_SCENARIO2, 3: PAPER_SCENARIO3}


def report_from_runs(out_dir: str | Path, title: str, runs: dict[str, str | Path],
                     paper_reference: dict | None = None, video: str | Path | None = None,
                     **kwargs) -> Path:
    """Load each saved run (``{condition name: run directory}``), compute :func:`run_metrics`
    and call :func:`write_report`. Without ``paper_reference`` the paper's numbers of the first
    run's ``meta["scenario"]`` are used (see :data:`PAPER_REFERENCE`)."""
    from deburr.eval.metrics import run_metrics

    conditions = []
    for name, d in runs.items():
        log = RunLog.load(d)
        conditions.append((name, log, run_metrics(log)))
    if paper_reference is None and conditions:
        paper_reference = PAPER_REFERENCE.get(conditions[0][1].meta.get("scenario"))
    return write_report(out_dir, title, conditions, paper_reference, video, **kwargs)
