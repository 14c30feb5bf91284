"""Audit of the visual outputs: rerun sink entities on sparse controller output and on a failed
UAV, and the run figure's time axis on runs shorter than the approach (fast, synthetic data)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from test_viz import MOUNT_P, MOUNT_R, SCENARIO, UAVS, _column, _feed, _run_data, _ticks

from dvnfc_cli.core.camera import camera_pose_world
from dvnfc_cli.records import DesiredPose, StackStep
from dvnfc_cli.score import plots
from dvnfc_cli.score.run_data import RunData
from dvnfc_cli.sim.sinks import CameraTick, UavTick
from dvnfc_cli.viz.rerun_sink import RerunSink


def _sparse_desired(ticks: list[tuple[str, Any]]) -> tuple[list[tuple[str, Any]], list[int]]:
    """uav1's controller output only on camera ticks that the image decimation skips (n % 3 == 1)."""
    out: list[tuple[str, Any]] = []
    n = 0
    stamps: list[int] = []
    for kind, rec in ticks:
        if kind == "camera" and rec.uav_id == "uav1":
            s = rec.step
            desired = None
            if n % 3 == 1 and s.fused is not None:
                desired = DesiredPose(rec.t_ns, "uav1", np.array([1.0, 2.0, 3.0]), 0.0, 1.0, 5)
                stamps.append(rec.t_ns)
            step = StackStep(s.t_ns, s.uav_id, s.detection, s.local, s.fused, desired, s.controller_ms)
            rec = CameraTick(
                rec.t_ns, rec.uav_id, rec.rgb, None, rec.intrinsics, rec.R_body_cam, rec.p_body_cam_m,
                step, rec.gt_visible, rec.dropped,
            )  # fmt: skip
            n += 1
        out.append((kind, rec))
    return out, stamps


def test_rrd_keeps_every_desired_pose_not_only_the_decimated_ticks(tmp_path: Path) -> None:
    ticks, stamps = _sparse_desired(_ticks())
    assert stamps
    path = tmp_path / "run.rrd"
    with RerunSink(path, SCENARIO, UAVS) as sink:
        _feed(sink, ticks)
    times, pos = _column(path, "/world/uav1/desired", "Points3D:positions")
    logged = [t for t, v in zip(times, pos, strict=True) if t is not None and v]
    assert logged == stamps


def test_rrd_failed_uav_frustum_follows_the_airframe_and_outputs_are_cleared(tmp_path: Path) -> None:
    """A failed UAV's camera stops ticking (as in the simulator): the frustum must not hang in the
    air where it was while the UAV lands, and its last estimate must not stay on screen."""
    fail_ns = 1_500_000_000
    ticks = [(k, r) for k, r in _ticks() if not (k == "camera" and r.uav_id == "uav2" and r.t_ns > fail_ns)]
    landed: list[tuple[str, Any]] = []
    for kind, rec in ticks:  # uav2 lands after the failure
        if kind == "uav" and rec.uav_id == "uav2" and not rec.active:
            p = rec.p_true_m.copy()
            p[2] = max(0.2, 3.0 - 4.0 * (rec.t_ns - fail_ns) * 1e-9)
            rec = UavTick(rec.t_ns, rec.uav_id, rec.odom, p, rec.q_true_xyzw, False)
        landed.append((kind, rec))
    path = tmp_path / "run.rrd"
    with RerunSink(path, SCENARIO, UAVS) as sink:
        _feed(sink, landed)
    last = next(r for k, r in reversed(landed) if k == "uav" and r.uav_id == "uav2")
    times, trans = _column(path, "/world/uav2/camera", "Transform3D:translation")
    t_last, p_cam = max((t, v) for t, v in zip(times, trans, strict=True) if t is not None)
    _, p_wc = camera_pose_world(last.p_true_m, last.q_true_xyzw, MOUNT_R, MOUNT_P)
    assert t_last > fail_ns + 400_000_000
    assert np.linalg.norm(np.array(p_cam[0]) - p_wc) < 0.05
    times, halves = _column(path, "/world/uav2/estimate", "Ellipsoids3D:half_sizes")
    final = max((t, h) for t, h in zip(times, halves, strict=True) if t is not None)
    assert final[0] > fail_ns and not final[1]  # hidden after the failure


def _short_run() -> RunData:
    """A 0.5 s run (approach 6 s, worker's first motion 10 s), one camera tick per UAV, no estimates."""
    d = RunData(
        uav_ids=["uav1", "uav2"], standoff_m=5.0, settle_tol_m=0.5, first_motion_s=10.0, approach_s=6.0
    )
    for i in range(51):
        t = i * 0.01
        d.ctrl_t_s.append(t)
        d.uav_p_m.append(np.array([[-4.0, -3.0, 0.2 + t], [-6.0, 4.0, 0.2 + t]]))
        d.uav_active.append(np.array([True, True]))
        d.human_t_s.append(t)
        d.human_p_m.append(np.array([0.0, 0.0, 1.0]))
    for k in (0, 1):
        d.cam_t_s.append(0.0)
        d.cam_uav.append(k)
        d.cam_detected.append(k == 0)
        d.cam_gt_visible.append(True)
    return d


def _axes() -> Any:
    fig = Figure()
    FigureCanvasAgg(fig)
    return fig.add_subplot(1, 1, 1)


def test_time_markers_after_the_run_do_not_stretch_the_time_axis() -> None:
    d = _short_run()
    ax = _axes()
    plots._plot_distance(ax, d)
    assert ax.get_xlim()[1] < 1.0
    ax = _axes()
    plots._plot_estimate_error(ax, d)  # no estimates at all: matplotlib's empty-axes default
    assert ax.get_xlim()[1] <= 1.0
    # inside the run they are drawn
    d2 = _run_data()
    ax = _axes()
    plots._plot_distance(ax, d2)
    xs = {round(float(line.get_xdata()[0]), 6) for line in ax.get_lines() if line.get_linestyle() == ":"}
    assert {0.5, 1.0} <= xs


def test_a_single_camera_tick_draws_a_visible_bar() -> None:
    d = _short_run()
    ax = _axes()
    plots._plot_visibility(ax, d)
    widths = [
        w
        for coll in ax.collections
        for _, w in [tuple(p.get_extents().bounds[2:4]) for p in coll.get_paths()]
    ]
    assert widths and min(widths) > 0.0


def test_plot_run_of_a_short_run_is_deterministic(tmp_path: Path) -> None:
    d = _short_run()
    a = plots.plot_run(d, SCENARIO, tmp_path / "a.png")
    b = plots.plot_run(d, SCENARIO, tmp_path / "b.png")
    assert a.read_bytes() == b.read_bytes()
