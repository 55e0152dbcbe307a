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


def reference_force(log: RunLog, hole: int) -> float:
    """The normal-force reference [N] of the hole's deburring phase (its median; 30 N if none)."""
    m = (log.hole_index == hole) & (log.phase == Phase.DEBURRING)
    f = log.f_ref[m]
    f = f[np.isfinite(f) & (f > 0)]
    return float(np.median(f)) if f.size else 30.0


def pass_windows(log: RunLog, hole: int) -> list[tuple[float, float, str]]:
    """(start, end, label) [s] of each circular pass of the hole, from the run's meta
    (``phase_bounds_s``, ``pass_duration_s``, ``tilts_deg``); empty when the meta lacks them."""
    m = log.meta
    bounds = m.get("phase_bounds_s")
    tilts = m.get("tilts_deg")
    dur = m.get("pass_duration_s")
    if not bounds or hole >= len(bounds) or not tilts or not dur:
        return []
    t0 = float(bounds[hole][int(Phase.DEBURRING)])
    return [(t0 + k * float(dur), t0 + (k + 1) * float(dur), f"pass {k + 1} ({float(a):g}\N{DEGREE SIGN})")
            for k, a in enumerate(tilts)]


def _segment_box_distance(seg: np.ndarray, lo: np.ndarray, hi: np.ndarray, n: int = 64) -> float:
    """Smallest distance [m] from a 2D segment (2, 2) to the box [lo, hi] (0 when it crosses it)."""
    pts = seg[0] + np.linspace(0.0, 1.0, n)[:, None] * (seg[1] - seg[0])
    d = np.maximum(np.maximum(lo - pts, pts - hi), 0.0)
    return float(np.min(np.linalg.norm(d, axis=1)))


def plot_xy_force(panels: Sequence[Panel], path: str | Path,
                  phases: Sequence[int] | None = (Phase.INSERTION, Phase.DEBURRING),
                  use_true_force: bool = False, half_width_m: float | None = None,
                  suptitle: str | None = None, plane: str = "xy",
                  force_span: float | None = None) -> Path | None:
    """Force-coloured tip x-y trajectory, one panel each (the paper's Scenario 1 figure).

    Colour = normal force n^T lambda [N] (measured, or true with ``use_true_force``) on a diverging
    scale centred on the force reference (reference +- ``force_span`` [N], by default the smallest
    of 2, 5, 10, 20 N holding 3/4 of the samples; beyond it the end colours), one scale for all
    panels, the path outlined so that a force on the reference (white) still shows; start and end of the path marked, each pass labelled with its tilt;
    hole centre marked; reference path of the deburring phase dashed; obstacle traces from
    ``meta["obstacle_segments_xy"]`` (list of [[x0, y0], [x1, y1]] [m]) drawn when they cross
    the view, otherwise their distance is written in the panel.

    ``plane="xy"`` projects on world x-y (the paper's view); ``plane="hole"`` on the plane
    orthogonal to the hole axis, centred on the hole, in mm (for tilted holes; no obstacles).
    Returns None (and writes nothing) when no panel has a sample in ``phases``.
    """
    if plane not in ("xy", "hole"):
        raise ValueError(f"plot_xy_force: plane must be 'xy' or 'hole', got {plane!r}")
    data = []
    for title, log, hole in panels:
        m = _panel_mask(log, hole, phases)
        force = log.force_true if use_true_force else log.force_meas
        par, _ = normal_tangential(force[m], log.hole_axis(hole))
        data.append((m, par))
    if not any(m.sum() >= 2 for m, _ in data):
        return None
    f_c = reference_force(panels[0][1], panels[0][2])
    if force_span is None:  # the smallest of 2, 5, 10, 20 N that holds 3/4 of the deviations
        dev = np.concatenate([np.abs(par - f_c) for _, par in data])
        dev = dev[np.isfinite(dev)]
        q = float(np.percentile(dev, 75)) if dev.size else 10.0
        force_span = next((v for v in (2.0, 5.0, 10.0) if q <= v), 20.0)
    norm = Normalize(vmin=f_c - force_span, vmax=f_c + force_span)
    cmap = "RdBu_r"
    fig, axes = _grid(len(panels), size=(4.6, 4.6))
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
        t_m = log.t[m]
        if len(xy) >= 2:
            seg = np.stack([xy[:-1], xy[1:]], axis=1)  # (M-1, 2, 2)
            ax.plot(xy[:, 0], xy[:, 1], color="0.35", lw=3.6, solid_capstyle="round", zorder=1)
            lc = LineCollection(seg, cmap=cmap, norm=norm, linewidths=2.4, zorder=2)
            lc.set_array(0.5 * (par[:-1] + par[1:]))
            ax.add_collection(lc)
        ref_all = log.ee_ref if use_ee else log.p_ref
        ref = proj(ref_all[(log.hole_index == hole) & (log.phase == Phase.DEBURRING)])
        if len(ref):
            ax.plot(ref[:, 0], ref[:, 1], "k--", lw=0.8, label="reference (deburring)")
        ax.plot(c[0], c[1], "+", color="k", ms=12, mew=1.5, label="hole centre")
        if len(xy):
            ax.plot(*xy[0], "o", mfc="none", mec="tab:green", mew=2.0, ms=9, label="start (insertion)", zorder=5)
            ax.plot(*xy[-1], "s", color="k", ms=6, label="end", zorder=5)
        pts = np.vstack([xy, ref, c[None, :2]]) if len(xy) or len(ref) else c[None, :2]
        scale = 1.0 if plane == "xy" else 1e3  # axis unit per metre
        hw = (half_width_m * scale if half_width_m else
              max(0.005 * scale, 1.15 * float(np.max(np.abs(pts - c[:2])))))
        lo, hi = c[:2] - hw, c[:2] + hw
        # each pass labelled on its own stretch of the path (a quarter, three quarters, ... through it)
        for j, (t0, t1, lab) in enumerate(pass_windows(log, hole)):
            k = np.flatnonzero((t_m >= t0) & (t_m < t1))
            if k.size < 10:
                continue
            p_lab = xy[k[min(k.size - 1, int(((0.25 + 0.5 * j) % 1.0) * k.size))]]
            w = hi - lo
            at = np.clip(p_lab + 0.12 * (p_lab - c[:2]), lo + [0.2 * w[0], 0.06 * w[1]],
                         hi - [0.2 * w[0], 0.06 * w[1]])  # the label stays inside the view
            ax.annotate(lab, p_lab, xytext=at, fontsize=8, ha="center", va="center",
                        arrowprops=dict(arrowstyle="-", color="0.3", lw=0.8, shrinkA=0, shrinkB=2),
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="0.6", alpha=0.85), zorder=6)
        notes = []
        for s in (log.meta.get("obstacle_segments_xy", []) or []) if plane == "xy" else []:
            s = np.asarray(s, dtype=float)
            dist = _segment_box_distance(s, lo, hi)
            if dist == 0.0:
                ax.plot(s[:, 0], s[:, 1], color="tab:purple", lw=3.0, label="obstacle (wall)")
            else:
                # distance from the hole to the obstacle's trace, for the note
                dh = _segment_box_distance(s, c[:2], c[:2])
                notes.append(f"wall {1e3 * dh:.0f} mm from the hole: outside this view")
        if notes:
            ax.text(0.02, 0.98, "\n".join(notes), transform=ax.transAxes, fontsize=7, va="top",
                    color="tab:purple", bbox=dict(fc="white", ec="none", alpha=0.8))
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.xaxis.set_major_locator(MaxNLocator(4))
        ax.yaxis.set_major_locator(MaxNLocator(5))
        ax.set_xlabel("x [m]" if plane == "xy" else "in hole plane, e1 [mm]")
        ax.set_ylabel("y [m]" if plane == "xy" else "in hole plane, e2 [mm]")
        ax.set_title(title, fontsize=10)
        h, lab = ax.get_legend_handles_labels()
        uniq = dict(zip(lab, h))
        ax.legend(uniq.values(), uniq.keys(), fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14),
                  ncol=2, frameon=False)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=axes, label=f"normal force [N] (reference {f_c:g} N)", shrink=0.8, extend="both")
    if suptitle:
        fig.suptitle(suptitle)
    return save_png(fig, path)


PASS_COLOURS = ("#b6d7a8", "#d9ead3", "#a2c4c9", "#d0e0e3")


def _shade_phases(ax, t: np.ndarray, phase: np.ndarray, passes: Sequence[tuple[float, float, str]] = (),
                  ) -> None:
    """Background bands of the phases; the deburring phase split into its passes (labelled)."""
    if t.size == 0:
        return
    cuts = np.flatnonzero(np.diff(phase.astype(int))) + 1
    starts = np.r_[0, cuts]
    ends = np.r_[cuts, t.size]
    seen = set()
    for s, e in zip(starts, ends):
        p = Phase(int(phase[s]))
        t1 = t[e] if e < t.size else t[-1]
        if p == Phase.DEBURRING and passes:
            continue
        ax.axvspan(t[s], t1, color=PHASE_COLOURS[p], alpha=0.6, lw=0,
                   label=None if p in seen else p.name.lower().replace("_", " "))
        seen.add(p)
    for k, (a, b, lab) in enumerate(passes):
        a, b = max(a, t[0]), min(b, t[-1])
        if b <= a:
            continue
        ax.axvspan(a, b, color=PASS_COLOURS[k % len(PASS_COLOURS)], alpha=0.8, lw=0)
        ax.axvline(a, color="0.35", lw=0.8, ls="-")
        ax.text(0.5 * (a + b), 1.0, lab, transform=ax.get_xaxis_transform(), ha="center", va="bottom",
                fontsize=8)


def plot_force_timeseries(panels: Sequence[Panel], path: str | Path,
                          suptitle: str | None = None) -> Path | None:
    """Normal force (measured and true), |tangential| force, the cone bound mu*lambda_par and
    f_ref over the hole's steps, phases shaded and each pass marked, first slip marked; one row
    per panel. Returns None when no panel reached the contact phases (insertion onwards) of its
    hole: before them the forces are zero."""
    contact = (Phase.INSERTION, Phase.DEBURRING, Phase.RETRACT)
    panels = [pn for pn in panels if np.any((pn[1].hole_index == pn[2]) & np.isin(pn[1].phase, contact))]
    if not panels:
        return None
    n = len(panels)
    fig, axes = plt.subplots(n, 1, figsize=(10, 3.0 * n), squeeze=False)
    fig.subplots_adjust(hspace=0.6)
    for ax, (title, log, hole) in zip(axes[:, 0], panels):
        m = log.hole_index == hole
        t = log.t[m]
        ax_n = log.hole_axis(hole)
        par, tan = normal_tangential(log.force_meas[m], ax_n)
        par_true, _ = normal_tangential(log.force_true[m], ax_n)
        mu = float(log.meta.get("mu", MU_DEFAULT))
        _shade_phases(ax, t, log.phase[m], pass_windows(log, hole))
        ax.plot(t, par_true, color="tab:blue", lw=0.6, alpha=0.4, label="normal (true)")
        ax.plot(t, par, color="tab:blue", lw=1.2, label=r"normal $\lambda_\parallel$ (meas.)")
        ax.plot(t, tan, color="tab:orange", lw=1.2, label=r"$|\lambda_\perp|$ (meas.)")
        ax.plot(t, mu * np.maximum(par, 0.0), "--", color="tab:red", lw=1.0,
                label=rf"cone $\mu\lambda_\parallel$, $\mu$={mu:g}")
        ax.plot(t, log.f_ref[m], ":", color="k", lw=1.2, label=r"$f_{ref}$")
        slips = np.flatnonzero(log.slip[m])
        if slips.size:
            ax.axvline(t[slips[0]], color="tab:red", lw=1.5, label="first slip")
        # keep the axis on the forces that matter: a spike of the stiff seat does not flatten the rest
        hi = np.nanpercentile(np.r_[par, par_true, tan], 99.5) if t.size else 1.0
        f_ref_max = float(np.nanmax(log.f_ref[m])) if t.size else 0.0
        ax.set_ylim(min(-2.0, float(np.nanmin(par)) if t.size else 0.0), 1.15 * max(hi, f_ref_max, 1.0))
        ax.set_ylabel("force [N]")
        ax.set_title(title, fontsize=10, pad=14)
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    axes[-1, 0].set_xlabel("t [s]")
    if suptitle:
        fig.suptitle(suptitle)
    return save_png(fig, path)


def plot_conditions_overlay(panels: Sequence[Panel], path: str | Path,
                            group_key: str = "obstacle") -> Path | None:
    """The conditions side by side, like the paper's comparison figure: one column per value of
    ``meta[group_key]`` (without / with the wall), the conditions of that column overlaid; top
    row the normal force (true contact force) and its reference, bottom row |lambda_perp| /
    lambda_par with the cone bound mu; time from the start of each run's deburring phase, passes
    marked. Returns None with fewer than two panels that reached the deburring phase."""
    panels = [pn for pn in panels if np.any((pn[1].hole_index == pn[2]) & (pn[1].phase == Phase.DEBURRING))]
    if len(panels) < 2:
        return None
    groups: dict = {}
    for pn in panels:
        groups.setdefault(pn[1].meta.get(group_key), []).append(pn)
    keys = sorted(groups, key=lambda k: (k is None, str(k)))
    fig, axes = plt.subplots(2, len(keys), figsize=(6.2 * len(keys), 6.4), squeeze=False, sharex=True)
    fig.subplots_adjust(hspace=0.25, wspace=0.25)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, key in enumerate(keys):
        ax_f, ax_r = axes[0, j], axes[1, j]
        mu = MU_DEFAULT
        passes = []
        for i, (title, log, hole) in enumerate(groups[key]):
            m = (log.hole_index == hole) & (log.phase == Phase.DEBURRING)
            t0 = float(log.t[m][0])
            t = log.t[m] - t0
            par, tan = normal_tangential(log.force_true[m], log.hole_axis(hole))
            par_meas, tan_meas = normal_tangential(log.force_meas[m], log.hole_axis(hole))
            col = colours[i % len(colours)]
            ax_f.plot(t, par, color=col, lw=0.9, alpha=0.9, label=f"{title}")
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(par_meas > 1.0, tan_meas / par_meas, np.nan)
            ax_r.plot(t, ratio, color=col, lw=1.0, label=title)
            mu = float(log.meta.get("mu", mu))
            if not passes:
                passes = [(a - t0, b - t0, lab) for a, b, lab in pass_windows(log, hole)]
                ax_f.plot(t, log.f_ref[m], ":", color="k", lw=1.2, label=r"$f_{ref}$")
        for a, b, lab in passes:
            for ax in (ax_f, ax_r):
                ax.axvline(a, color="0.4", lw=0.8)
            ax_f.text(0.5 * (a + b), 1.0, lab, transform=ax_f.get_xaxis_transform(), ha="center",
                      va="bottom", fontsize=8)
        ax_r.axhline(mu, color="tab:red", ls="--", lw=1.0, label=rf"cone bound $\mu$={mu:g}")
        name = {True: "with wall", False: "without wall", None: "all conditions"}.get(key, f"{group_key} = {key}")
        ax_f.set_title(name, fontsize=10, pad=14)
        ax_f.set_ylabel("normal force, true [N]")
        ax_r.set_ylabel(r"$|\lambda_\perp| / \lambda_\parallel$ (meas.)")
        ax_r.set_xlabel("time since the start of deburring [s]")
        ax_r.set_ylim(0.0, max(1.2 * mu, min(2.0, float(np.nanmax(ax_r.get_ylim())))))
        ax_f.legend(fontsize=7, loc="lower right")
        ax_r.legend(fontsize=7, loc="upper left")
    return save_png(fig, path)


def plot_clearance(panels: Sequence[Panel], path: str | Path) -> Path | None:
    """Clearance over time, one row per panel (a whole run: every hole's passes marked): the
    distance of each logged robot-obstacle pair (``log.pair_clearance``, in the controller's
    collision model; solid: constrained by the MPC, dashed: watched only, e.g. the forearm and a
    wall that this condition leaves out) against the constraint margin (``meta["collision_eps"]``),
    and the world's smallest robot-scene clearance (``log.clearance``, capped at
    ``meta["clearance_cutoff_m"]``). Phases shaded. Returns None when no panel has a finite
    clearance sample."""
    keep = [pn for pn in panels if pn[1].n_steps and (np.any(np.isfinite(pn[1].clearance))
                                                     or np.any(np.isfinite(pn[1].pair_clearance)))]
    if not keep:
        return None
    fig, axes = plt.subplots(len(keep), 1, figsize=(10, 2.9 * len(keep)), squeeze=False, sharex=True)
    fig.subplots_adjust(hspace=0.45)
    for ax, (title, log, hole) in zip(axes[:, 0], keep):
        t = log.t
        cap = float(log.meta.get("clearance_cutoff_m", 0.10))
        passes = [w for h in range(len(log.holes)) for w in pass_windows(log, h)]
        _shade_phases(ax, t, log.phase, passes)
        c = 1e3 * log.clearance
        capped = np.isfinite(c) & (c >= 1e3 * cap - 1e-6)
        ax.plot(t, np.where(capped, np.nan, c), color="0.3", lw=1.0,
                label="world: min robot-scene clearance")
        if capped.any():
            ax.plot(t, np.where(capped, c, np.nan), color="0.3", lw=1.0, ls=":",
                    label=f"(at least {1e3 * cap:.0f} mm: not measured beyond)")
        pc = log.pair_clearance
        any_constrained = False
        for k, (a, b, constrained) in enumerate(log.clearance_pairs):
            name = f"{a} / {b}" if b else a
            if constrained:
                any_constrained = True
                ax.plot(t, 1e3 * pc[:, k], lw=1.8, color="tab:blue", label=f"{name}: constrained (MPC's model)")
            else:
                ax.plot(t, 1e3 * pc[:, k], lw=1.6, ls="--", color="tab:purple",
                        label=f"{name}: not in this condition, not constrained")
        eps = log.meta.get("collision_eps")
        if pc.shape[1] and eps is not None:
            ax.axhline(1e3 * float(eps), color="tab:red", ls="--", lw=1.0,
                       label=f"constraint margin {1e3 * float(eps):g} mm" + ("" if any_constrained else " (not active)"))
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_ylabel("distance [mm]")
        ax.set_title(title, fontsize=10, pad=14)
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    axes[-1, 0].set_xlabel("t [s]")
    return save_png(fig, path)


def plot_solve_times(runs: Sequence[tuple[str, RunLog]], path: str | Path) -> Path | None:
    """Histogram of MPC solve wall times [ms] per run, with the control period 1/mpc_rate_hz.
    The axis ends at 1.2 x the 99.5th percentile (at least 2 periods); the solves beyond it are
    counted in the legend. None when no run has a solve."""
    if not any(log.n_solves for _, log in runs):
        return None
    fig, ax = plt.subplots(figsize=(7, 3.5))
    all_ms = np.concatenate([log.solve_ms for _, log in runs])
    rates = [float(log.meta["mpc_rate_hz"]) for _, log in runs if log.meta.get("mpc_rate_hz")]
    top = max(1.0, 1.2 * float(np.percentile(all_ms, 99.5)), *(2000.0 / r for r in rates))
    top = min(top, max(1.0, float(all_ms.max())))
    bins = np.linspace(0.0, top, 60)
    periods = set()
    for name, log in runs:
        if log.n_solves:
            beyond = int((log.solve_ms > top).sum())
            extra = f" ({beyond} beyond {top:.0f} ms, max {log.solve_ms.max():.0f} ms)" if beyond else ""
            ax.hist(np.minimum(log.solve_ms, top), bins=bins, histtype="step", lw=1.4, label=name + extra)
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
