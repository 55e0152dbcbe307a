"""``report.html`` of a robustness campaign: the summary, histograms of the per-trial metrics and the outcome
against each varied parameter (figures embedded as base64 PNG, no network needed), the failures ranked."""

from __future__ import annotations

import html
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from deburr.eval.report import embed_png, fmt, html_table  # noqa: E402
from deburr.scenarios.campaign import RANGES, VARIED  # noqa: E402

CSS = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
       "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;font-size:13px}"
       "th{background:#f2f2f2}.note{color:#555;font-size:13px}figure{margin:1em 0}img{max-width:100%}")


def _values(rows, key):
    return np.array([r[key] if r.get(key) is not None else np.nan for r in rows], float)


def _figures(doc: dict, fig_dir: Path) -> list[tuple[str, Path]]:
    rows = [r for r in doc["trials"]]
    ok = [r for r in rows if r.get("status") == "ok"]
    figs = []
    hists = [("normal_force_rmse_N", "normal-force RMSE [N]"), ("tangential_to_normal_max", "max |F_t| / F_n"),
             ("min_clearance_m", "min clearance [m]"), ("deadline_misses", "deadline misses per trial"),
             ("fallbacks", "fallbacks per trial"), ("wall_s", "wall time per trial [s]")]
    fig, axes = plt.subplots(2, 3, figsize=(12, 6))
    for ax, (key, label) in zip(axes.ravel(), hists):
        x = _values(ok if key != "wall_s" else rows, key)
        x = x[np.isfinite(x)]
        if x.size:
            ax.hist(x, bins=min(20, max(5, x.size // 2)), color="#4477aa")
        ax.set_xlabel(label)
        ax.set_ylabel("trials")
    fig.tight_layout()
    p = fig_dir / "histograms.png"
    fig.savefig(p, dpi=80)
    plt.close(fig)
    figs.append(("Distributions over the trials that ran (simulated)", p))

    varied = [k for k in doc.get("varied", []) if any(k in r["params"] for r in rows)]
    if varied:
        cols = 3
        nrow = int(np.ceil(len(varied) / cols))
        fig, axes = plt.subplots(nrow, cols, figsize=(12, 3.2 * nrow), squeeze=False)
        success = np.array([bool(r.get("success")) for r in rows], float)
        surv = np.array([r.get("status") == "ok" and not r.get("slip") and not r.get("collision") for r in rows],
                        float)
        rng = np.random.default_rng(0)
        for ax, key in zip(axes.ravel(), varied):
            x = np.array([r["params"].get(key, np.nan) for r in rows], float)
            jitter = rng.uniform(-0.04, 0.04, x.size)
            ax.scatter(x, success + jitter, s=12, color="#228833", label="success", alpha=0.7)
            ax.scatter(x, surv - 0.1 + jitter, s=12, marker="x", color="#cc6677",
                       label="no slip / collision / error", alpha=0.7)
            if x.size >= 4:
                edges = np.quantile(x, np.linspace(0, 1, min(5, x.size // 2) + 1))
                idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
                mids = [(edges[b] + edges[b + 1]) / 2 for b in range(len(edges) - 1)]
                ax.plot(mids, [success[idx == b].mean() if np.any(idx == b) else np.nan for b in range(len(mids))],
                        "-o", color="#228833")
                ax.plot(mids, [surv[idx == b].mean() if np.any(idx == b) else np.nan for b in range(len(mids))],
                        "--x", color="#cc6677")
            ax.set_xlabel(key)
            lo, hi, _ = RANGES[key]
            ax.set_xlim(lo - 0.03 * (hi - lo), hi + 0.03 * (hi - lo))  # the whole range drawn from
            ax.set_ylim(-0.2, 1.1)
            ax.set_ylabel("rate / outcome")
        for ax in axes.ravel()[len(varied):]:
            ax.axis("off")
        axes.ravel()[0].legend(fontsize=7, loc="center left")
        fig.tight_layout()
        p = fig_dir / "outcome_vs_parameters.png"
        fig.savefig(p, dpi=80)
        plt.close(fig)
        figs.append(("Outcome of each trial against each varied parameter (dots: trials, 1 = yes; lines: rate per "
                     "quantile bin)", p))
    return figs


def write_campaign_report(out: str | Path, doc: dict) -> Path:
    out = Path(out)
    doc = {**doc, "varied": list(VARIED)}
    ci = doc["success_rate_ci95"]
    sci = doc["survival_rate_ci95"]
    rm = doc["normal_force_rmse_N"]
    summary = [
        ["trials", f"{doc['n_trials']} of {doc['n_requested']}" + (" (interrupted)" if doc["interrupted"] else "")],
        ["scenario / seed / duration", f"{doc['scenario']} / {doc['seed']} / "
                                       f"{'full' if doc['duration'] is None else str(doc['duration']) + ' s'}"],
        ["success rate (Wilson 95 %)", f"{fmt(doc['success_rate'])} [{fmt(ci[0])}, {fmt(ci[1])}]"],
        ["no slip, collision, reflex stop or error (Wilson 95 %)",
         f"{fmt(doc['survival_rate'])} [{fmt(sci[0])}, {fmt(sci[1])}]"],
        ["normal-force RMSE p10 / p50 / p90 [N]",
         " / ".join(fmt(rm.get(k)) for k in ("p10", "p50", "p90")) if rm.get("n") else "n/a"],
        ["slips / collisions / reflex stops", f"{doc['slips']} / {doc['collisions']} / {doc.get('reflex_stops', 0)}"],
        ["errors (trials that did not run through)", str(doc["n_errors"])],
        ["deadline misses (total, trials with any)",
         f"{doc['deadline_misses']['total']}, {doc['deadline_misses']['trials_with_any']}"],
        ["fallbacks (total, trials with any)", f"{doc['fallbacks']['total']}, {doc['fallbacks']['trials_with_any']}"],
        ["non-finite torque commands", str(doc["nonfinite_torques"])],
        ["commands beyond the Panda's limits (samples, trials with any)",
         f"{doc['commands_beyond_limits']['total']}, {doc['commands_beyond_limits']['trials_with_any']}"],
        ["F/T readings lost to dropouts", str(doc["ft_dropped_readings"])],
    ]
    ranges = [[k, fmt(lo), fmt(hi), html.escape(how)] for k, (lo, hi, how) in RANGES.items()]
    fails = [[str(f["trial"]), html.escape(str(f["status"])),
              html.escape(f["error"] or ("collision" if f["collision"] else "slip" if f["slip"] else
                                         "passes not completed")),
              fmt(f["normal_force_rmse_N"]),
              html.escape(", ".join(f"{k}={fmt(v) if isinstance(v, float) else v}" for k, v in f["params"].items()
                                    if k in VARIED or k == "push_body")),
              f"<code>{html.escape(f['rerun'])}</code>"] for f in doc["failures"][:50]]
    with tempfile.TemporaryDirectory() as tmp:
        figs = "".join(embed_png(p, c) for c, p in _figures(doc, Path(tmp))) if doc["trials"] else ""
    body = (f"<h1>Robustness campaign, Scenario {doc['scenario']} (simulated)</h1>"
            "<p class='note'>Every number comes from a physics simulation on the machine that ran it. A run "
            "shortened with --duration cannot complete its passes: its success is false, the second rate says "
            "whether it slipped, collided or broke within the simulated time.</p>"
            + html_table("Summary", ["", "value"], summary)
            + html_table("Ranges the trials are drawn from", ["parameter", "low", "high", "how"], ranges)
            + figs
            + html_table("Trials that did not succeed, worst first (at most 50)",
                         ["trial", "status", "why", "RMSE [N]", "parameters", "rerun"], fails))
    path = out / "report.html"
    path.write_text(f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>deburr campaign</title>"
                    f"<style>{CSS}</style></head><body>{body}</body></html>")
    return path
