"""Headless, deterministic matplotlib figures of a run and of a trajectory comparison.

No pyplot and no global backend switch: figures are `matplotlib.figure.Figure` objects drawn
by the Agg canvas, under matplotlib's default style (a user's matplotlibrc does not change the
picture), saved at a fixed size and dpi without the `Software` metadata, so the same inputs
give the same PNG bytes with the same matplotlib version.
"""

from __future__ import annotations

import dataclasses
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib
import matplotlib.style
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon, Rectangle
from numpy.typing import ArrayLike

from dvnfc_cli import config
from dvnfc_cli.errors import InputError, TrajectoryError
from dvnfc_cli.io.atomic import replacing
from dvnfc_cli.io.paths import why_unwritable
from dvnfc_cli.records import FloatArray
from dvnfc_cli.score.run_data import RunData

DPI = 100
RUN_FIGSIZE_IN = (15.0, 12.0)
COMPARISON_FIGSIZE_IN = (15.0, 7.0)
UAV_COLORS = ("#1f77b4", "#2ca02c", "#9467bd", "#d62728", "#17becf", "#8c564b", "#e377c2", "#bcbd22")
"""The rerun sink's per-UAV colours (tab10 without orange, which is the worker's)."""
HUMAN_COLOR = "#ff7f0e"
TOWER_COLOR = "#7f7f7f"
EST_COLOR = "#1f77b4"
"""Comparison figure: the reference is black, the estimate this colour, the difference DIFF_COLOR."""
DIFF_COLOR = "#d62728"


def uav_color(index: int) -> str:
    return UAV_COLORS[index % len(UAV_COLORS)]


# -- helpers ---------------------------------------------------------------------------------


def _interp(t_q: FloatArray, t: FloatArray, p: FloatArray) -> FloatArray:
    return np.stack([np.interp(t_q, t, p[:, k]) for k in range(3)], axis=1)


def _runs(t_s: FloatArray, flag: np.ndarray, dt_s: float) -> list[tuple[float, float]]:
    """(start, width) of the runs of True in `flag`, each sample covering [t, t + dt)."""
    out: list[tuple[float, float]] = []
    if t_s.size == 0:
        return out
    f = np.concatenate([[False], np.asarray(flag, bool), [False]])
    edges = np.flatnonzero(np.diff(f.astype(np.int8)))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        out.append((float(t_s[a]), float(t_s[b - 1] - t_s[a] + dt_s)))
    return out


def _save(fig: Figure, out_png: Path) -> Path:
    out = Path(out_png)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with replacing(out) as tmp:
            fig.savefig(tmp, dpi=DPI, format="png", metadata={"Software": None})
    except OSError as err:
        raise InputError(f"cannot write plot: {why_unwritable(out, err)}", path=out) from err
    return out


def _new_figure(figsize: tuple[float, float]) -> Figure:
    # fixed margins: matplotlib's constrained layout solver is not bit-reproducible from call to call
    fig = Figure(figsize=figsize, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _draw_world(ax_top: Axes, ax_side: Axes, world: config.WorldConfig) -> None:
    """Tower outline (tapering square, walkways), obstacles and distractors: top (x-y), side (x-z)."""
    tw = world.tower
    if tw is not None:
        px, py, pz = tw.position_m
        b, t, h = tw.base_half_width_m, tw.top_half_width_m, tw.height_m
        ax_top.add_patch(
            Rectangle(
                (px - b, py - b), 2 * b, 2 * b, fill=True, fc="#d9d9d9", ec=TOWER_COLOR, lw=1.5, label="tower"
            )
        )
        ax_top.add_patch(Rectangle((px - t, py - t), 2 * t, 2 * t, fill=False, ec=TOWER_COLOR, lw=1.0))
        for corner in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
            ax_top.plot(
                [px + corner[0] * b, px + corner[0] * t],
                [py + corner[1] * b, py + corner[1] * t],
                color=TOWER_COLOR,
                lw=0.8,
            )
        ax_side.add_patch(
            Polygon(
                [(px - b, pz), (px + b, pz), (px + t, pz + h), (px - t, pz + h)],
                closed=True,
                fc="#d9d9d9",
                ec=TOWER_COLOR,
                lw=1.5,
                label="tower",
            )
        )
        for ph in tw.platform_heights_m:
            s = min(max(ph / h, 0.0), 1.0) if h > 0 else 0.0
            hw = b + (t - b) * s + tw.platform_overhang_m
            ax_top.add_patch(
                Rectangle((px - hw, py - hw), 2 * hw, 2 * hw, fill=False, ec=TOWER_COLOR, ls="--", lw=1.0)
            )
            ax_side.plot(
                [px - hw, px + hw], [pz + ph, pz + ph], color=TOWER_COLOR, lw=3.0, solid_capstyle="butt"
            )
    for o in world.obstacles:
        (cx, cy, cz), (hx, hy, hz) = o.center_m, o.half_size_m
        ax_top.add_patch(Rectangle((cx - hx, cy - hy), 2 * hx, 2 * hy, fc="#bcbcd0", ec="#6e6e82"))
        ax_side.add_patch(Rectangle((cx - hx, cz - hz), 2 * hx, 2 * hz, fc="#bcbcd0", ec="#6e6e82"))
    for d in world.distractors:
        (cx, cy, _), (hx, hy, _) = d.center_m, d.half_size_m
        ax_top.add_patch(
            Rectangle(
                (cx - hx, cy - hy), 2 * hx, 2 * hy, fc=d.color if d.color != "gray" else "#808080", alpha=0.5
            )
        )


def _as_traj(t: ArrayLike, p: ArrayLike, what: str) -> tuple[FloatArray, FloatArray]:
    tt = np.asarray(t, dtype=np.float64).reshape(-1)
    pp = np.asarray(p, dtype=np.float64)
    if pp.size == 0:
        pp = pp.reshape(0, 3)
    if pp.ndim != 2 or pp.shape[1] != 3 or pp.shape[0] != tt.size:
        raise TrajectoryError(f"{what}: expected t (N,) and positions (N, 3), got {tt.shape} and {pp.shape}")
    return tt, pp


def _no_data(ax: Axes) -> None:
    ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center", color="0.5")


# -- the run figure --------------------------------------------------------------------------


def plot_run(data: RunData, scenario: config.Scenario, out_png: Path) -> Path:
    """One figure of a run: top (x-y) and side (x-z) views of the worker's and UAVs' paths with
    the tower (the paper's Fig. 6), distance to the worker per UAV with the standoff band
    (Fig. 7-like), fused-estimate error per UAV, and a detected / gt-visible timeline per camera.
    Returns the path written."""
    with matplotlib.style.context("default"):
        fig = _new_figure(RUN_FIGSIZE_IN)
        gs = fig.add_gridspec(
            3,
            2,
            height_ratios=[1.25, 1.0, 0.6],
            left=0.08,
            right=0.985,
            bottom=0.05,
            top=0.91,
            wspace=0.16,
            hspace=0.3,
        )
        ax_top = fig.add_subplot(gs[0, 0])
        ax_side = fig.add_subplot(gs[0, 1])
        ax_dist = fig.add_subplot(gs[1, 0])
        ax_err = fig.add_subplot(gs[1, 1], sharex=ax_dist)
        ax_vis = fig.add_subplot(gs[2, :], sharex=ax_dist)
        t0 = None if data.worker_truth else _run_start_s(data)
        shown = data if t0 is None else _shifted(data, -t0)
        _plot_paths(ax_top, ax_side, shown, scenario)
        _plot_distance(ax_dist, shown)
        _plot_estimate_error(ax_err, shown)
        _plot_visibility(ax_vis, shown)
        if t0 is not None:  # another project's bag: its own clock (epoch stamps), from its first stamp
            ax_vis.set_xlabel(f"time (s after {t0:.3f} s)")
        title = f"{scenario.name}  (seed {scenario.seed}, controller {scenario.controller.variant.value})"
        if scenario.description:
            title += "\n" + textwrap.shorten(" ".join(scenario.description.split()), width=180)
        fig.suptitle(title, fontsize=11)
        return _save(fig, out_png)


def missing_from_run_plot(d: RunData) -> list[str]:
    """What the run figure cannot draw for lack of data (empty: everything is there)."""
    missing = []
    if not len(d.human_t_s):
        missing.append("worker ground truth (distance to worker, fused estimate error)")
    if not len(d.ctrl_t_s):
        missing.append("UAV true poses (UAV paths)")
    if not len(d.cam_t_s):
        missing.append("camera ticks (visibility)")
    return missing


def run_plot_is_empty(d: RunData) -> bool:
    """True when the run holds no sample at all to draw."""
    return _run_end_s(d) is None


def _plot_paths(ax_top: Axes, ax_side: Axes, d: RunData, sc: config.Scenario) -> None:
    _draw_world(ax_top, ax_side, sc.world)
    hp = np.asarray(d.human_p_m, dtype=np.float64).reshape(-1, 3)
    up = np.asarray(d.uav_p_m, dtype=np.float64).reshape(-1, len(d.uav_ids), 3)
    # without the worker's truth (another project's bag) his path is what the UAVs estimated
    eu = np.asarray(d.est_uav, dtype=np.int64)
    ep = np.asarray(d.est_p_m, dtype=np.float64).reshape(-1, 3)
    estimated = (
        [] if hp.shape[0] else [(k, u, ep[eu == k]) for k, u in enumerate(d.uav_ids) if (eu == k).any()]
    )
    for ax, (i, j), (xl, yl) in ((ax_top, (0, 1), ("x (m)", "y (m)")), (ax_side, (0, 2), ("x (m)", "z (m)"))):
        if hp.shape[0]:
            ax.plot(hp[:, i], hp[:, j], color=HUMAN_COLOR, lw=2.0, label="worker")
            ax.plot(hp[0, i], hp[0, j], "o", color=HUMAN_COLOR, ms=6)
            ax.plot(hp[-1, i], hp[-1, j], "s", color=HUMAN_COLOR, ms=6)
        for k, u, pk in estimated:
            ax.plot(pk[:, i], pk[:, j], ".", color=uav_color(k), ms=2.5, label=f"worker as {u} estimated")
        if not hp.shape[0] and not up.shape[0] and not estimated:
            _no_data(ax)
        for k, u in enumerate(d.uav_ids):
            if up.shape[0] == 0:
                break
            c = uav_color(k)
            ax.plot(up[:, k, i], up[:, k, j], color=c, lw=1.2, label=u)
            ax.plot(up[0, k, i], up[0, k, j], "o", color=c, ms=5)
            ax.plot(up[-1, k, i], up[-1, k, j], "s", color=c, ms=5)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    ax_top.set_title("top view (o start, \u25a1 end)")
    ax_side.set_title("side view")
    _legend(ax_top)


def _legend(ax: Axes, **kw: object) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8, **kw)


def _plot_distance(ax: Axes, d: RunData) -> None:
    ct = np.asarray(d.ctrl_t_s, dtype=np.float64)
    ht = np.asarray(d.human_t_s, dtype=np.float64)
    ax.axhspan(
        d.standoff_m - d.settle_tol_m,
        d.standoff_m + d.settle_tol_m,
        color="0.85",
        label=f"standoff {d.standoff_m:g} \u00b1 {d.settle_tol_m:g} m",
    )
    ax.axhline(d.standoff_m, color="0.5", lw=0.8, ls="--")
    if ct.size and ht.size:
        up = np.asarray(d.uav_p_m, dtype=np.float64).reshape(ct.size, len(d.uav_ids), 3)
        act = np.asarray(d.uav_active, bool).reshape(ct.size, len(d.uav_ids))
        worker = _interp(ct, ht, np.asarray(d.human_p_m, dtype=np.float64).reshape(-1, 3))
        dist = np.linalg.norm(up - worker[:, None, :], axis=2)
        for k, u in enumerate(d.uav_ids):
            shown = np.where(act[:, k], dist[:, k], np.nan)
            ax.plot(ct, shown, color=uav_color(k), lw=1.2, label=u)
            if not act[:, k].all():
                ax.plot(ct, np.where(act[:, k], np.nan, dist[:, k]), color=uav_color(k), lw=0.8, ls=":")
    else:
        _no_data(ax)
    _time_markers(ax, d)
    ax.set_ylabel("distance to worker (m)")
    ax.set_title("distance to worker")
    ax.grid(True, alpha=0.3)
    _legend(ax)


def _run_span_s(d: RunData) -> tuple[float, float] | None:
    """(first, last) stamp of any of the run's series (None: the run holds no sample at all)."""
    series = [
        np.asarray(t, dtype=np.float64) for t in (d.ctrl_t_s, d.human_t_s, d.cam_t_s, d.est_t_s) if len(t)
    ]
    if not series:
        return None
    return min(float(t.min()) for t in series), max(float(t.max()) for t in series)


def _run_end_s(d: RunData) -> float | None:
    span = _run_span_s(d)
    return None if span is None else span[1]


def _run_start_s(d: RunData) -> float | None:
    span = _run_span_s(d)
    return None if span is None else span[0]


def _shifted(d: RunData, dt_s: float) -> RunData:
    """The run with every stamp moved by `dt_s` (for a figure on a clock from the log's start)."""
    return dataclasses.replace(
        d,
        ctrl_t_s=[t + dt_s for t in d.ctrl_t_s],
        human_t_s=[t + dt_s for t in d.human_t_s],
        cam_t_s=[t + dt_s for t in d.cam_t_s],
        est_t_s=[t + dt_s for t in d.est_t_s],
    )


def _time_markers(ax: Axes, d: RunData) -> None:
    """The approach end and the worker's first motion, where they fall inside the run: a marker
    after the run's end (a run shorter than the approach) would stretch the time axis past the data.
    None for a log without the worker's truth (another project's bag: the scenario's times are not
    its clock's)."""
    if not d.worker_truth:
        return
    end = _run_end_s(d)
    if end is None or d.approach_s <= end:
        ax.axvline(d.approach_s, color="k", lw=0.8, ls=":", label=f"formation starts ({d.approach_s:g} s)")
    if d.first_motion_s is not None and (end is None or d.first_motion_s <= end):
        ax.axvline(
            d.first_motion_s,
            color=HUMAN_COLOR,
            lw=0.8,
            ls=":",
            label=f"worker walks ({d.first_motion_s:g} s)",
        )
    for k, u, t_fail in _failures(d):  # a failed UAV's line turns dotted from here on
        ax.axvline(t_fail, color=uav_color(k), lw=0.8, ls="-.", label=f"{u} fails ({t_fail:g} s)")


def _failures(d: RunData) -> list[tuple[int, str, float]]:
    """(index, UAV, time) of each UAV that failed: its first control tick not active."""
    ct = np.asarray(d.ctrl_t_s, dtype=np.float64)
    if not ct.size:
        return []
    act = np.asarray(d.uav_active, bool).reshape(ct.size, len(d.uav_ids))
    out = []
    for k, u in enumerate(d.uav_ids):
        off = np.flatnonzero(~act[:, k])
        if off.size:
            out.append((k, u, float(ct[off[0]])))
    return out


def _plot_estimate_error(ax: Axes, d: RunData) -> None:
    et = np.asarray(d.est_t_s, dtype=np.float64)
    ht = np.asarray(d.human_t_s, dtype=np.float64)
    if et.size and ht.size:
        eu = np.asarray(d.est_uav, dtype=np.int64)
        ep = np.asarray(d.est_p_m, dtype=np.float64).reshape(-1, 3)
        err = np.linalg.norm(
            ep - _interp(et, ht, np.asarray(d.human_p_m, dtype=np.float64).reshape(-1, 3)), axis=1
        )
        for k, u in enumerate(d.uav_ids):
            sel = eu == k
            if sel.any():
                rmse = float(np.sqrt(np.mean(err[sel] ** 2)))
                ax.plot(et[sel], err[sel], ".", color=uav_color(k), ms=2.0, label=f"{u} (RMSE {rmse:.3f} m)")
        ax.set_ylim(bottom=0.0)
    else:
        _no_data(ax)
    _time_markers(ax, d)
    ax.set_ylabel("fused estimate error (m)")
    ax.set_title("fused estimate error")
    ax.grid(True, alpha=0.3)
    _legend(ax, markerscale=4)


def _plot_visibility(ax: Axes, d: RunData) -> None:
    t = np.asarray(d.cam_t_s, dtype=np.float64)
    cu = np.asarray(d.cam_uav, dtype=np.int64)
    det = np.asarray(d.cam_detected, bool)
    gtv = np.asarray(d.cam_gt_visible, bool)
    n = len(d.uav_ids)
    labels = []
    # a camera with a single tick has no period of its own: its bar takes the other cameras' (or
    # a hundredth of the run), not a zero width that draws nothing
    periods = [float(np.median(np.diff(t[cu == k]))) for k in range(n) if np.count_nonzero(cu == k) > 1]
    end = _run_end_s(d)
    dt_default = float(np.median(periods)) if periods else max((end or 0.0) / 100.0, 0.01)
    for k, u in enumerate(d.uav_ids):
        sel = cu == k
        tk = t[sel]
        dt = float(np.median(np.diff(tk))) if tk.size > 1 else dt_default
        y = n - 1 - k
        ax.broken_barh(
            _runs(tk, gtv[sel], dt), (y - 0.4, 0.8), facecolors="0.8", label="gt visible" if k == 0 else None
        )
        ax.broken_barh(
            _runs(tk, det[sel], dt),
            (y - 0.25, 0.5),
            facecolors=uav_color(k),
            label="detected" if k == 0 else None,
        )
        frac = f"{det[sel].mean():.0%}" if tk.size else "-"
        labels.append(f"{u} ({frac})")
    ax.set_yticks(list(range(n - 1, -1, -1)), labels)
    ax.set_ylim(-0.6, n - 0.4)
    if not t.size:
        _no_data(ax)
    _time_markers(ax, d)
    ax.set_xlabel("time (s)")
    ax.set_title("visibility per camera (bar: detected, grey: worker geometrically visible)")
    ax.grid(True, axis="x", alpha=0.3)


# -- trajectory comparison -------------------------------------------------------------------


def plot_trajectory_comparison(
    t_ref: ArrayLike,
    p_ref: ArrayLike,
    t_est: ArrayLike,
    p_est: ArrayLike,
    out_png: Path,
    title: str = "",
    *,
    labels: Sequence[str] = ("reference", "estimate"),
    errors: tuple[ArrayLike, ArrayLike] | None = None,
    bounds_m: Mapping[str, float] | None = None,
) -> Path:
    """Reference vs estimate (seconds, (N, 3) metres): paths in top view, x/y/z against time for
    both, and the error norm against time: `errors` (stamps in s, errors in m) when given (the
    APE's matched pairs, so the legend's RMSE and max are the printed ones), else
    ||p_est - p_ref(t_est)|| with the reference linearly interpolated at the estimate's stamps
    inside its time range. `labels` names the two (e.g. `("expected", "actual")` for a golden
    check); `bounds_m` (a golden's `rmse_m`, `max_m`) are drawn on the difference, whose scale then
    reaches them (a difference of 1e-15 m does not fill the panel). Returns the path written."""
    tr, pr = _as_traj(t_ref, p_ref, "reference trajectory")
    te, pe = _as_traj(t_est, p_est, "estimated trajectory")
    lr, le = labels[0], labels[1]
    with matplotlib.style.context("default"):
        fig = _new_figure(COMPARISON_FIGSIZE_IN)
        gs = fig.add_gridspec(
            3,
            3,
            width_ratios=[1.2, 1.0, 1.0],
            left=0.05,
            right=0.985,
            bottom=0.08,
            top=0.9,
            wspace=0.22,
            hspace=0.25,
        )
        ax_top = fig.add_subplot(gs[:, 0])
        ax_axes = [fig.add_subplot(gs[0, 1])]
        ax_axes += [fig.add_subplot(gs[i, 1], sharex=ax_axes[0]) for i in (1, 2)]
        ax_err = fig.add_subplot(gs[:, 2], sharex=ax_axes[0])

        if tr.size:
            ax_top.plot(pr[:, 0], pr[:, 1], color="k", lw=1.5, label=lr)
        if te.size:
            ax_top.plot(pe[:, 0], pe[:, 1], color=EST_COLOR, lw=1.2, ls="--", label=le)
        if not tr.size and not te.size:
            _no_data(ax_top)
        ax_top.set_xlabel("x (m)")
        ax_top.set_ylabel("y (m)")
        ax_top.set_aspect("equal", adjustable="datalim")
        ax_top.set_title("top view")
        ax_top.grid(True, alpha=0.3)
        _legend(ax_top)

        for k, (ax, name) in enumerate(zip(ax_axes, "xyz", strict=True)):
            if tr.size:
                ax.plot(tr, pr[:, k], color="k", lw=1.5, label=lr)
            if te.size:
                ax.plot(te, pe[:, k], color=EST_COLOR, lw=1.2, ls="--", label=le)
            ax.set_ylabel(f"{name} (m)")
            ax.grid(True, alpha=0.3)
        ax_axes[0].set_title("position per axis")
        _legend(ax_axes[0])
        ax_axes[2].set_xlabel("time (s)")

        if errors is not None:
            t_err, err = np.asarray(errors[0], dtype=np.float64), np.asarray(errors[1], dtype=np.float64)
        else:
            inside = (te >= tr[0]) & (te <= tr[-1]) if tr.size and te.size else np.zeros(te.size, bool)
            t_err = te[inside]
            err = np.linalg.norm(pe[inside] - _interp(t_err, tr, pr), axis=1)
        if err.size:
            rmse = float(np.sqrt(np.mean(err**2)))
            ax_err.plot(
                t_err, err, color=DIFF_COLOR, lw=1.2, label=f"RMSE {rmse:.4f} m, max {err.max():.4f} m"
            )
            for (name, bound), style in zip(sorted((bounds_m or {}).items()), ("--", ":"), strict=False):
                ax_err.axhline(bound, color="k", lw=0.8, ls=style, label=f"tolerance {name} {bound:g} m")
            top = max([float(err.max()), *(bounds_m or {}).values(), 1e-3])  # at least 1 mm of scale
            ax_err.set_ylim(0.0, 1.05 * top)
            _legend(ax_err)
        else:
            _no_data(ax_err)
        ax_err.set_xlabel("time (s)")
        ax_err.set_ylabel(f"||{le} - {lr}|| (m)")
        ax_err.set_title("difference")
        ax_err.grid(True, alpha=0.3)
        if title:
            fig.suptitle(title, fontsize=12)
        return _save(fig, out_png)
