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
from deburr.eval.metrics import METRICS_SCHEMA_VERSION, SOLVE_PERCENTILE_KEYS, run_metrics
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
    ("force_manipulability", "w<sub>f</sub> [-]", "{:.2f}"),
    ("time_to_reach_s", "time to reach [s]", "{:.2f}"),
)

SIMULATION_NOTE = (
    "Every number and figure in this report comes from a physics simulation (a MuJoCo model of a "
    "torque-controlled Panda with a force-torque sensor and a spherical tool), not from a real "
    "robot. Solve times are wall-clock times of this machine."
)
PAPER_NOTE = (" Columns marked <em>(paper)</em> quote the paper's reported values for comparison; "
              "they were not measured here.")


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


def run_status(log: RunLog) -> dict:
    """Whether the run covered its whole task: ``truncated`` (asked to stop before the task's end,
    ``meta["truncated"]`` or requested < full duration), ``interrupted`` (``meta["interrupted"]``),
    the simulated, requested and full durations [s] (None where unknown)."""
    m = log.meta
    full, req = m.get("duration_full_s"), m.get("duration_requested_s")
    sim = float(log.t[-1] - log.t[0] + log.dt) if log.n_steps >= 2 else 0.0
    truncated = bool(m.get("truncated", False)) or (
        full is not None and req is not None and float(req) < float(full) - 1e-9)
    return {"truncated": truncated, "interrupted": bool(m.get("interrupted", False)),
            "simulated_s": sim, "requested_s": req, "full_s": full}


def incomplete(conditions) -> list[tuple[str, dict]]:
    """(name, :func:`run_status`) of every condition that did not run its whole task."""
    out = []
    for name, log, _ in conditions:
        st = run_status(log)
        if st["truncated"] or st["interrupted"]:
            out.append((name, st))
    return out


def status_banner(conditions) -> str:
    """The warning at the top of a report whose runs stopped before the end of their task."""
    items = []
    for name, st in incomplete(conditions):
        full = f" of the task's {st['full_s']:.1f} s" if st["full_s"] else ""
        how = "was interrupted" if st["interrupted"] else "was asked to stop early (--duration)"
        items.append(f"<li><b>{html.escape(name)}</b> {how}: {st['simulated_s']:.1f} s simulated{full}.</li>")
    if not items:
        return ""
    return ('<div class="banner"><b>This run did not complete its task.</b><ul>' + "".join(items)
            + "</ul>The metrics cover only what was simulated (&ndash;: no deburring sample), the passes "
            "were not completed, and the paper's numbers are not shown beside them.</div>")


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
            v = u.metrics.get(key)
            cap = float(u.log.meta.get("clearance_cutoff_m", 0.10))
            if key == "min_clearance_m" and v is not None and np.isfinite(v) and v >= cap - 1e-9:
                r.append(f"&ge; {1e3 * cap:.0f}")  # the world measures clearance only up to the cap
            else:
                r.append(fmt(v, spec))
            if key in paper_keys:
                r.append(fmt(m[1].get(key), spec) if m else "&ndash;")
        if has_note:
            r.append(html.escape(f"{m[0]}: {m[1].get('note', '')}") if m else "&ndash;")
        rows.append(r)
    note = ("Force metrics over the deburring phase of each hole; normal force "
            "&lambda;<sub>&par;</sub> = n<sup>T</sup>&lambda; on the hole axis n, tangential "
            "&lambda;<sub>&perp;</sub> = (I - nn<sup>T</sup>)&lambda;, cone "
            "|&lambda;<sub>&perp;</sub>| &le; &mu;&lambda;<sub>&par;</sub>. Min clearance: smallest "
            "robot-scene distance in the simulated world (tip excluded), measured up to 100 mm "
            "(&ge; 100: farther). &ndash;: not defined (no deburring sample).")
    if paper:
        note += " Paper values: " + html.escape(paper.get("source", "the paper")) + "."
    title = "Metrics (simulation beside the paper)" if paper_keys or has_note else "Metrics (simulation)"
    return html_table(title, headers, rows, paper_cols, note)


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


LIMIT_HEADERS = {
    "torque_clips": "torque clipped at the limit (loop)",
    "torque_rate_violations": "torque rate over 1000 N m/s (loop)",
    "velocity_violations": "joint velocity over the limit (loop)",
    "tau_over_limit_samples": "logged |&tau;| over the limit [steps]",
    "v_over_limit_samples": "logged |v| over the limit [steps]",
    "tau_rate_over_limit_samples": "logged |d&tau;/dt| over 1000 N m/s [steps]",
}


def limits_table(units: Sequence[Unit]) -> str:
    keys: list[str] = []
    for u in units:
        for k in u.metrics.get("limit_violations", {}):
            if k not in keys:
                keys.append(k)
    rows = [[html.escape(u.label), *[fmt(u.metrics.get("limit_violations", {}).get(k)) for k in keys]]
            for u in units]
    note = ("The loop's counters are totals over the whole run (joint samples); the [steps] columns "
            "are recounted here from the logged torques and velocities against the Panda's limits "
            "(87/12 N m, 1000 N m/s, 2.175/2.61 rad/s). The loop sends every command through a "
            "torque-rate limiter at 980 N m/s.")
    headers = [LIMIT_HEADERS.get(k, html.escape(k.replace("_", " "))) for k in keys]
    return html_table("Actuator limits", ["condition / hole", *headers], rows, note=note)


def _unit_window(u: Unit) -> np.ndarray:
    """Steps of the unit's hole (a single-hole run: every step)."""
    if len(u.log.holes) <= 1:
        return np.ones(u.log.n_steps, dtype=bool)
    return u.log.hole_index == u.hole


def constraint_table(units: Sequence[Unit]) -> str:
    """Per unit and logged robot-obstacle pair: constrained or not, margin, smallest distance,
    time inside the margin and time penetrating (empty string when no unit has a pair)."""
    rows = []
    for u in units:
        pc = u.log.pair_clearance
        if pc.shape[1] == 0:
            continue
        w = _unit_window(u)
        eps = u.log.meta.get("collision_eps")
        dt = u.log.dt
        for k, (a, b, constrained) in enumerate(u.log.clearance_pairs):
            d = pc[w, k]
            d = d[np.isfinite(d)]
            rows.append([html.escape(u.label), html.escape(f"{a} / {b}" if b else a),
                         "yes" if constrained else "no (obstacle not in this condition)",
                         fmt(eps, "mm"), fmt(float(d.min()) if d.size else None, "mm"),
                         fmt(float((d < eps).sum() * dt) if d.size and eps is not None else None, "{:.2f}"),
                         fmt(float((d < 0).sum() * dt) if d.size else None, "{:.2f}")])
    if not rows:
        return ""
    note = ("Signed distance of robot-obstacle pairs in the controller's own collision model "
            "(capsules, planes), at the simulated configuration, every 10 ms: the pairs the MPC "
            "constrains (to at least the margin over its horizon) and, in a condition without the "
            "obstacle, the same pair as a witness of where the obstacle would be (negative: the body "
            "is beyond the obstacle's surface). See the clearance figure.")
    return html_table("Robot-obstacle distance (pairs of the collision constraint)",
                      ["condition / hole", "pair", "constrained", "margin [mm]", "min distance [mm]",
                       "time inside the margin [s]", "time beyond the surface [s]"], rows, note=note)


# ---- figures ------------------------------------------------------------------------------------
def standard_figures(units: Sequence[Unit], conditions, fig_dir: Path,
                     paper: dict | None, plane: str = "xy") -> list[tuple[str, Path]]:
    """The report's figures for the data present: a figure without data is left out."""
    panels = [(u.label, u.log, u.hole) for u in units]
    figs: list[tuple[str, Path | None]] = [
        (f"Path of the end effector ({'world x-y' if plane == 'xy' else 'hole plane'}; insertion and "
         "deburring) coloured by the measured normal force on a scale centred on the force reference "
         "(white: on the reference, red: pressing harder, blue: lighter); circle: start, square: end, "
         "each pass labelled with its tilt; dashed: reference path; +: hole centre; an obstacle is drawn "
         "where it crosses the view, otherwise its distance is written in the panel.",
         plots.plot_xy_force(panels, fig_dir / "xy_force.png", plane=plane)),
        ("Normal and tangential force with the friction-cone bound and the force reference; "
         "background: task phase, the deburring phase split into its passes.",
         plots.plot_force_timeseries(panels, fig_dir / "force_timeseries.png")),
    ]
    if len(conditions) >= 2 and all(len(log.holes) == 1 for _, log, _ in conditions):
        figs.append(("The conditions compared over the deburring phase (the paper's comparison figure): "
                     "true normal force (top) and tangential-to-normal ratio against the friction "
                     "cone (bottom), without and with the wall.",
                     plots.plot_conditions_overlay(panels, fig_dir / "conditions_overlay.png")))
    figs.append(("Clearance over time: the distance of each pair the MPC constrains (in its collision "
                 "model; dashed: the same pair where the condition has no such obstacle, unconstrained) "
                 "against the constraint margin, and the simulated world's smallest robot-scene "
                 "clearance (tip excluded; dotted where it is 100 mm or more, not measured beyond).",
                 plots.plot_clearance([(n, log, 0) for n, log, _ in conditions], fig_dir / "clearance.png")))
    figs.append(("MPC solve-time histogram; dashed: control period.",
                 plots.plot_solve_times([(n, log) for n, log, _ in conditions], fig_dir / "solve_ms.png")))
    wf = [u.metrics.get("force_manipulability") for u in units]
    rmse = [u.metrics.get("normal_force_rmse_N") for u in units]
    finite = [w is not None and r is not None and np.isfinite(w) and np.isfinite(r) for w, r in zip(wf, rmse)]
    holes = {u.hole_name for u, ok in zip(units, finite) if ok}
    if len(holes) >= 3:  # a correlation across holes needs three of them (Scenario 1 has one hole)
        ref = None
        if paper:
            es = [e for e in paper.get("entries", {}).values()
                  if "force_manipulability" in e and "normal_force_rmse_N" in e]
            if es:
                ref = ([e["force_manipulability"] for e in es],
                       [e["normal_force_rmse_N"] for e in es])
        wf = [np.nan if w is None else w for w in wf]
        rmse = [np.nan if r is None else r for r in rmse]
        p, r = plots.plot_manipulability_rmse([u.hole_name for u in units], wf, rmse,
                                              fig_dir / "manipulability_rmse.png", paper=ref)
        figs.append((f"Force manipulability vs normal-force RMSE (simulation Pearson r = {r:.2f}"
                     + (f"; paper Table I r = {plots.pearson(*ref):.2f}" if ref else "") + ").", p))
    return [(c, p) for c, p in figs if p is not None]


# ---- the report ---------------------------------------------------------------------------------
CSS = """body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1em 0;font-size:.9em}
th,td{border:1px solid #bbb;padding:.25em .5em;text-align:right}
th:first-child,td:first-child{text-align:left}th{background:#eee}
td.paper,th.paper{background:#fff6dd}.note{font-size:.85em;color:#555}
figure{margin:1em 0}img{max-width:100%}figcaption{font-size:.85em;color:#444}
.sim{background:#eef5ff;border-left:4px solid #47c;padding:.5em 1em}
.banner{background:#fde8e8;border-left:6px solid #c33;padding:.5em 1em;margin:1em 0}
.banner ul{margin:.3em 0}
footer{margin-top:2em;border-top:1px solid #bbb;padding-top:.5em;font-size:.8em;color:#555}
footer td,footer th{border:none;padding:.1em .6em .1em 0;text-align:left;vertical-align:top}
footer code{word-break:break-all}"""


def _describe(conditions) -> str:
    items = []
    for name, log, _ in conditions:
        m = log.meta
        st = run_status(log)
        rate = m.get("mpc_rate_hz")
        bits = [f"scenario {m.get('scenario', '?')}", f"contact model {m.get('contact', '?')}",
                "obstacle" if m.get("obstacle") else "no obstacle",
                f"MPC {rate:g} Hz" if isinstance(rate, (int, float)) else "MPC ? Hz",
                f"solve timing {m.get('solve_timing', '?')}", f"&mu; = {m.get('mu', '?')}",
                f"{len(log.holes)} hole(s)", f"{log.n_steps} physics steps "
                f"({st['simulated_s']:.1f} s simulated"
                + (f" of {st['full_s']:.1f} s" if st["full_s"] else "") + ")" if log.n_steps else "no steps",
                f"{log.n_solves} MPC solves"]
        if st["truncated"] or st["interrupted"]:
            bits.append("<b>stopped before the end of the task</b>")
        items.append(f"<li><b>{html.escape(name)}</b>: " + ", ".join(bits) + "</li>")
    return "<ul>" + "".join(items) + "</ul>"


def load_manifest(*dirs: str | Path) -> dict | None:
    """The first readable ``manifest.json`` (a JSON object) in ``dirs``, else None."""
    for d in dirs:
        f = Path(d) / "manifest.json"
        try:
            doc = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(doc, dict):
            return doc
    return None


def _package_version() -> str:
    try:
        from importlib.metadata import version

        return version("deburr")
    except Exception:
        return "unknown"


def provenance_footer(manifest: dict | None) -> str:
    """Date, version, commit and command line of the run, from its manifest (what is present)."""
    import datetime as _dt
    import shlex

    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    rows = [("report written", html.escape(now))]
    if not manifest:
        rows.append(("deburr version", html.escape(_package_version())))
        rows.append(("run manifest", "none found (manifest.json beside the report or in the run directories)"))
    else:
        g = manifest.get
        if g("started") or g("finished"):
            rows.append(("run", html.escape(f"started {g('started', '?')}, finished {g('finished', '?')}")))
        rows.append(("deburr version", html.escape(str(g("package_version") or _package_version()))))
        if g("git_commit"):
            dirty = " (with uncommitted changes)" if g("git_dirty") else ""
            rows.append(("commit", f"<code>{html.escape(str(g('git_commit')))}</code>{dirty}"))
        cmd = g("command_line")
        if cmd:
            cmd = shlex.join(str(c) for c in cmd) if isinstance(cmd, (list, tuple)) else str(cmd)
            rows.append(("command line", f"<code>{html.escape(cmd)}</code>"))
        if g("seed") is not None:
            rows.append(("seed", html.escape(str(g("seed")))))
        mach = g("machine")
        if mach:
            text = ", ".join(f"{k}: {v}" for k, v in mach.items()) if isinstance(mach, dict) else str(mach)
            rows.append(("machine", html.escape(text)))
        deps = g("dependencies")
        if isinstance(deps, dict) and deps:
            rows.append(("dependencies", html.escape(", ".join(f"{k} {v}" for k, v in deps.items()))))
    body = "".join(f"<tr><th>{k}</th><td>{v}</td></tr>" for k, v in rows)
    return f"<footer><b>Provenance</b><table>{body}</table></footer>"


def _video_html(out: Path, video: str | Path) -> str:
    """The video element (with its poster frame, a PNG of the same name, when there is one)."""
    v = Path(video)
    src_dir = v.parent if v.is_absolute() or (v.exists() and not (out / v).exists()) else None
    if src_dir is not None:
        for f in (v, v.with_suffix(".png")):
            if f.exists() and f.resolve().parent != out.resolve():
                shutil.copy2(f, out / f.name)
        v = Path(v.name)
    parts = ["<h2>Video</h2>"]
    if not (out / v).exists():
        return parts[0] + f"<p>Video file {html.escape(v.as_posix())} not found.</p>"
    poster = v.with_suffix(".png")
    pa = f' poster="{html.escape(poster.as_posix())}"' if (out / poster).exists() else ""
    parts.append(f'<video controls preload="metadata" width="960"{pa} src="{html.escape(v.as_posix())}"></video>')
    parts.append('<p class="note">Simulated world, rendered off-screen: time, phase and the measured normal '
                 "force in the top-left corner; close-up of the active hole in a bottom corner.</p>")
    return "\n".join(parts)


def write_report(out_dir: str | Path, title: str,
                 conditions: Sequence[tuple[str, RunLog, dict]],
                 paper_reference: dict | None = None, video: str | Path | None = None,
                 extra_tables: Sequence[tuple[str, Sequence[str], Sequence[Sequence[Any]]]] = (),
                 figures: Sequence[tuple[str, str | Path]] = (),
                 description: str | None = None, trajectory_plane: str = "xy",
                 manifest: dict | None = None, extra_metrics: dict | None = None) -> Path:
    """Write ``out_dir/metrics.json``, ``out_dir/figures/*.png`` and ``out_dir/report.html``.

    conditions: ``(name, log, metrics)`` with ``metrics`` from :func:`run_metrics` (or any dict
    of the same shape). metrics.json holds ``schema_version`` and the metrics dict for one condition, or
    ``{name: metrics}`` for several (Scenario 3: name the conditions "prior" and "no_prior").
    paper_reference: e.g. :data:`PAPER_SCENARIO1`, not shown when a run stopped before the end of
    its task (a banner says so at the top); extra_tables: ``(title, headers, rows)``;
    figures: extra ``(caption, png_path)``; video: an MP4, referenced by its name relative to
    ``out_dir`` (copied there with its poster PNG if it lies elsewhere); trajectory_plane: "xy"
    (world x-y, the paper's view) or "hole" (plane orthogonal to each hole's axis); manifest: the
    run manifest for the provenance footer (default: ``out_dir/manifest.json`` if present); extra_metrics: top-level
    keys added to metrics.json (Scenario 3: ``route``).
    Returns the report path.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not conditions:
        raise ValueError("write_report: no conditions")
    doc = conditions[0][2] if len(conditions) == 1 else {n: m for n, _, m in conditions}
    doc = {"schema_version": METRICS_SCHEMA_VERSION, **doc, **(extra_metrics or {})}
    (out / "metrics.json").write_text(json.dumps(to_jsonable(doc), indent=2))
    if manifest is None:
        manifest = load_manifest(out)

    units = units_of(conditions)
    banner = status_banner(conditions)
    paper = None if banner else paper_reference  # a partial run is not compared with the paper
    parts = [f"<h1>{html.escape(title)}</h1>"]
    if banner:
        parts.append(banner)
    parts.append(f'<p class="sim">{SIMULATION_NOTE}{PAPER_NOTE if paper else ""}</p>')
    if description:
        parts.append(f"<p>{html.escape(description)}</p>")
    parts.append("<h2>What was simulated</h2>" + _describe(conditions))
    parts.append(summary_table(conditions, paper))
    parts.append(metrics_table(units, paper))
    for note in (paper or {}).get("notes", []):
        parts.append(f'<p class="note">Paper: {html.escape(note)}</p>')
    parts.append(constraint_table(units))
    parts.append(timing_table(units))
    parts.append(limits_table(units))
    for t_title, headers, rows in extra_tables:
        parts.append(html_table(t_title, [html.escape(str(h)) for h in headers],
                                [[fmt(c) for c in r] for r in rows]))
    figs = [*standard_figures(units, conditions, out / "figures", paper, trajectory_plane), *figures]
    if figs:
        parts.append("<h2>Figures</h2>")
    for caption, p in figs:
        parts.append(embed_png(p, caption))
    if video is not None:
        parts.append(_video_html(out, video))
    parts.append(provenance_footer(manifest))
    page = ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{CSS}</style></head><body>\n"
            + "\n".join(p for p in parts if p) + "\n</body></html>\n")
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path


PAPER_REFERENCE: dict[int, dict] = {1: PAPER_SCENARIO1, 2: PAPER_SCENARIO2, 3: PAPER_SCENARIO3}


def load_conditions(runs: dict[str, str | Path]) -> list[tuple[str, RunLog, dict]]:
    """``(name, log, metrics)`` of each saved run (``{condition name: run directory}``), as :func:`write_report`
    takes them."""
    out = []
    for name, d in runs.items():
        log = RunLog.load(d)
        out.append((name, log, run_metrics(log)))
    return out


def report_from_runs(out_dir: str | Path, title: str, runs: dict[str, str | Path],
                     paper_reference: dict | None = None, video: str | Path | None = None,
                     **kwargs) -> Path:
    """Load each saved run (``{condition name: run directory}``), compute :func:`run_metrics`
    and call :func:`write_report`. Without ``paper_reference`` the paper's numbers of the first
    run's ``meta["scenario"]`` are used (see :data:`PAPER_REFERENCE`)."""
    conditions = load_conditions(runs)
    if paper_reference is None and conditions:
        paper_reference = PAPER_REFERENCE.get(conditions[0][1].meta.get("scenario"))
    if kwargs.get("manifest") is None:
        kwargs["manifest"] = load_manifest(out_dir, *runs.values())
    return write_report(out_dir, title, conditions, paper_reference, video, **kwargs)
