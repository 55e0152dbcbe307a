"""Figures of run logs (matplotlib, Agg backend, PNG files).

Each ``plot_*`` function writes one PNG and returns its path. A *panel* is
``(title, log, hole_index)``; one figure holds one panel per condition or hole.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from deburr.eval.metrics import MU_DEFAULT, normal_tangential  # noqa: E402
from deburr.eval.runlog import Phase, RunLog  # noqa: E402

Panel = tuple[str, RunLog, int]

PHASE_COLOURS = {
    Phase.TRAJECTORY: "#dddddd",
    Phase.PRE_CONTACT: "#cfe2f3",
    Phase.INSERTION: "#fce5cd",
    Phase.DEBURRING: "#d9ead3",
    Phase.RETRACT: "#ead1dc",
}


def save_png(fig, path: str | Path, dpi: int = 110) -> Path:
    """Save ``fig`` as PNG without metadata (no software URL inside the file) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, format="png", metadata={"Software": None}, bbox_inches="tight")
    plt.close(fig)
    return path


def _grid(n: int, ncols: int | None = None, size=(4.2, 3.6)):
    ncols = ncols or (2 if n in (2, 4) else min(n, 3))
    nrows = int(np.ceil(n / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(size[0] * ncols, size[1] * nrows),
                             squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    fig.subplots_adjust(wspace=0.45, hspace=0.4)
    return fig, list(axes.flat[:n])


def _panel_mask(log: RunLog, hole: int, phases: Sequence[int] | None) -> np.ndarray:
    m = log.hole_index == hole
    if phases is not None:
        m &= np.isin(log.phase, np.asarray(phases))
    return m


def hole_plane_basis(n: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal rows spanning the plane orthogonal to the unit axis ``n``."""
    n = np.asarray(n, dtype=float) / np.linalg.norm(n)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = a - (a @ n) * n
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(n, e1)])


def plot_xy_force(panels: Sequence[Panel], path: str | Path,
                  phases: Sequence[int] | None = (Phase.INSERTION, Phase.DEBURRING),
                  use_true_force: bool = False, half_width_m: float | None = None,
                  suptitle: str | None = None, plane: str = "xy") -> Path:
    """Force-coloured tip x-y trajectory, one panel each (the paper's Scenario 1 figure).

    Colour = normal force n^T lambda [N] (measured, or true with ``use_true_force``), one colour
    scale and colourbar shared by all panels; hole centre marked; reference tip path of the
    deburring phase dashed; obstacle traces from ``meta["obstacle_segments_xy"]``
    (list of [[x0, y0], [x1, y1]] [m]) drawn as red lines.

    ``plane="xy"`` projects on world x-y (the paper's view); ``plane="hole"`` on the plane
    orthogonal to the hole axis, centred on the hole, in mm (for tilted holes; no obstacles).
    """
    if plane not in ("xy", "hole"):
        raise ValueError(f"plot_xy_force: plane must be 'xy' or 'hole', got {plane!r}")
    fig, axes = _grid(len(panels))
    data = []
    for title, log, hole in panels:
        m = _panel_mask(log, hole, phases)
        force = log.force_true if use_true_force else log.force_meas
        par, _ = normal_tangential(force[m], log.hole_axis(hole))
        data.append((m, par))
    allpar = np.concatenate([p for _, p in data]) if data else np.zeros(0)
    vmax = max(1.0, float(np.nanmax(allpar))) if allpar.size else 1.0
    vmin = min(0.0, float(np.nanmin(allpar))) if allpar.size else 0.0
    norm = Normalize(vmin=vmin, vmax=vmax)
    lc = None
    for ax, (title, log, hole), (m, par) in zip(axes, panels, data):
        c3 = log.hole_center(hole)
        if plane == "xy":
            proj = lambda p: np.asarray(p)[..., :2]  # noqa: E731
        else:
            basis = hole_plane_basis(log.hole_axis(hole))  # (2, 3)
            proj = lambda p: 1e3 * ((np.asarray(p) - c3) @ basis.T)  # noqa: E731  [mm]
        c = proj(c3)
        # the end effector (sensor frame on the tool axis) when recorded: it traces the circles of
        # the passes while the tip pivots in the seat; the tip otherwise
        use_ee = bool(np.all(np.isfinite(log.ee_pos[m]))) and m.any()
        xy = proj((log.ee_pos if use_ee else log.tip_pos)[m])
        if len(xy) >= 2:
            seg = np.stack([xy[:-1], xy[1:]], axis=1)  # (M-1, 2, 2)
            lc = LineCollection(seg, cmap="viridis", norm=norm, linewidths=2.0)
            lc.set_array(0.5 * (par[:-1] + par[1:]))
            ax.add_collection(lc)
        ref_all = log.ee_ref if use_ee else log.p_ref
        ref = proj(ref_all[(log.hole_index == hole) & (log.phase == Phase.DEBURRING)])
        if len(ref):
            ax.plot(ref[:, 0], ref[:, 1], "k--", lw=0.8, label="reference")
        ax.plot(c[0], c[1], "r+", ms=12, mew=2, label="hole centre")
        for s in (log.meta.get("obstacle_segments_xy", []) or []) if plane == "xy" else []:
            s = np.asarray(s, dtype=float)
            ax.plot(s[:, 0], s[:, 1], color="tab:red", lw=2.5, label="obstacle")
        pts = np.vstack([xy, ref, c[None, :2]]) if len(xy) or len(ref) else c[None, :2]
        scale = 1.0 if plane == "xy" else 1e3  # axis unit per metre
        hw = (half_width_m * scale if half_width_m else
              max(0.005 * scale, 1.15 * float(np.max(np.abs(pts - c[:2])))))
        ax.set_xlim(c[0] - hw, c[0] + hw)
        ax.set_ylim(c[1] - hw, c[1] + hw)
        ax.set_aspect("equal")
        ax.xaxis.set_major_locator(MaxNLocator(3))
        ax.yaxis.set_major_locator(MaxNLocator(5))
        ax.set_xlabel("x [m]" if plane == "xy" else "in hole plane, e1 [mm]")
        ax.set_ylabel("y [m]" if plane == "xy" else "in hole plane, e2 [mm]")
        ax.set_title(title, fontsize=10)
        h, lab = ax.get_legend_handles_labels()
        uniq = dict(zip(lab, h))
        ax.legend(uniq.values(), uniq.keys(), fontsize=7, loc="upper right")
    sm = plt.cm.ScalarMappable(norm=norm, cmap="viridis")
    fig.colorbar(sm, ax=axes, label="normal force [N]", shrink=0.9)
    if suptitle:
        fig.suptitle(suptitle)
    return save_png(fig, path)


def _shade_phases(ax, t: np.ndarray, phase: np.ndarray) -> None:
    if t.size == 0:
        return
    cuts = np.flatnonzero(np.diff(phase.astype(int))) + 1
    starts = np.r_[0, cuts]
    ends = np.r_[cuts, t.size]
    seen = set()
    for s, e in zip(starts, ends):
        p = Phase(int(phase[s]))
        t1 = t[e] if e < t.size else t[-1]
        ax.axvspan(t[s], t1, color=PHASE_COLOURS[p], alpha=0.6, lw=0,
                   label=None if p in seen else p.name.lower().replace("_", " "))
        seen.add(p)


def plot_force_timeseries(panels: Sequence[Panel], path: str | Path,
                          suptitle: str | None = None) -> Path:
    """Normal force (measured and true), |tangential| force, the cone bound mu*lambda_par and
    f_ref over the hole's steps, phases shaded, first slip marked; one row per panel."""
    n = len(panels)
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.8 * n), squeeze=False)
    fig.subplots_adjust(hspace=0.45)
    for ax, (title, log, hole) in zip(axes[:, 0], panels):
        m = log.hole_index == hole
        t = log.t[m]
        ax_n = log.hole_axis(hole)
        par, tan = normal_tangential(log.force_meas[m], ax_n)
        par_true, _ = normal_tangential(log.force_true[m], ax_n)
        mu = float(log.meta.get("mu", MU_DEFAULT))
        _shade_phases(ax, t, log.phase[m])
        ax.plot(t, par_true, color="tab:blue", lw=0.6, alpha=0.4, label="normal (true)")
        ax.plot(t, par, color="tab:blue", lw=1.2, label=r"normal $\lambda_\parallel$ (meas.)")
        ax.plot(t, tan, color="tab:orange", lw=1.2, label=r"$|\lambda_\perp|$ (meas.)")
        ax.plot(t, mu * np.maximum(par, 0.0), "--", color="tab:red", lw=1.0,
                label=rf"cone $\mu\lambda_\parallel$, $\mu$={mu:g}")
        ax.plot(t, log.f_ref[m], ":", color="k", lw=1.2, label=r"$f_{ref}$")
        slips = np.flatnonzero(log.slip[m])
        if slips.size:
            ax.axvline(t[slips[0]], color="tab:red", lw=1.5, label="first slip")
        ax.set_ylabel("force [N]")
        ax.set_title(title, fontsize=10)
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    axes[-1, 0].set_xlabel("t [s]")
    if suptitle:
        fig.suptitle(suptitle)
    return save_png(fig, path)


def plot_solve_times(runs: Sequence[tuple[str, RunLog]], path: str | Path) -> Path:
    """Histogram of MPC solve wall times [ms] per run, with the control period 1/mpc_rate_hz."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    all_ms = np.concatenate([log.solve_ms for _, log in runs]) if runs else np.zeros(0)
    bins = np.linspace(0.0, max(1.0, float(all_ms.max()) if all_ms.size else 1.0), 60)
    periods = set()
    for name, log in runs:
        if log.n_solves:
            ax.hist(log.solve_ms, bins=bins, histtype="step", lw=1.4, label=name)
        rate = log.meta.get("mpc_rate_hz")
        if rate:
            periods.add(1000.0 / float(rate))
    for p in sorted(periods):
        ax.axvline(p, color="k", ls="--", lw=1.0, label=f"control period {p:g} ms")
    ax.set_xlabel("solve time [ms]")
    ax.set_ylabel("solves")
    ax.legend(fontsize=8)
    return save_png(fig, path)


def pearson(x: Sequence[float], y: Sequence[float]) -> float:
    """Pearson correlation of finite pairs (nan with fewer than 3 or a constant series)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 3 or np.std(x) == 0 or np.std(y) == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


def plot_manipulability_rmse(labels: Sequence[str], w_f: Sequence[float],
                             rmse: Sequence[float], path: str | Path,
                             paper: tuple[Sequence[float], Sequence[float]] | None = None
                             ) -> tuple[Path, float]:
    """Scatter of force manipulability w_f vs normal-force RMSE [N] with the Pearson r.

    ``paper`` = (w_f, rmse) of the paper's Table I, drawn as hollow markers and labelled as the
    paper's. Returns (path, r of the simulated points)."""
    r = pearson(w_f, rmse)
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.scatter(w_f, rmse, color="tab:blue", label=f"simulation (Pearson r = {r:.2f})")
    for lab, x, y in zip(labels, w_f, rmse):
        if np.isfinite(x) and np.isfinite(y):
            ax.annotate(lab, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    if paper is not None:
        rp = pearson(*paper)
        ax.scatter(paper[0], paper[1], facecolors="none", edgecolors="tab:gray",
                   label=f"paper, Table I (Pearson r = {rp:.2f})")
    ax.set_xlabel(r"force manipulability $w_f$ [-]")
    ax.set_ylabel("normal force RMSE [N]")
    ax.legend(fontsize=8)
    return save_png(fig, path), r
