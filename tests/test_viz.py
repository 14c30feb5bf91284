"""Visual outputs: the rerun recording sink (viz.rerun_sink) and the run / comparison plots (score.plots)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from dvnfc_cli import config
from dvnfc_cli.core.camera import camera_pose_world
from dvnfc_cli.core.geometry import R_body_cam, quat_to_rot, rot_x, rot_z, yaw_to_quat
from dvnfc_cli.core.obstacles import platform_boxes, tower_boxes
from dvnfc_cli.errors import InputError, TrajectoryError
from dvnfc_cli.records import Blob, DesiredPose, Detection, Estimate, Intrinsics, Odometry, StackStep
from dvnfc_cli.score.plots import plot_run, plot_trajectory_comparison
from dvnfc_cli.score.run_data import RunData, RunRecorder
from dvnfc_cli.sim.sinks import CameraTick, UavTick
from dvnfc_cli.viz.rerun_sink import RerunSink, covariance_ellipsoid

UAVS = ["uav1", "uav2"]
SCENARIO = config.Scenario(
    name="viz_test",
    uavs=(config.UavSpec("uav1", (-4.0, -3.0, 0.2)), config.UavSpec("uav2", (-4.0, 3.0, 0.2))),
    world=config.WorldConfig(
        tower=config.TowerConfig(),
        obstacles=(config.BoxConfig((0.0, 8.0, 1.0), (1.0, 1.0, 1.0)),),
        distractors=(config.DistractorConfig((3.0, -5.0, 0.01), (0.3, 0.3, 0.01)),),
    ),
    human=config.HumanConfig(
        path=(
            config.Keyframe(0.0, (0.0, 0.0, 0.0)),
            config.Keyframe(1.0, (0.0, 0.0, 0.0)),
            config.Keyframe(3.0, (4.0, 0.0, 0.0)),
        )
    ),
)
K = Intrinsics.from_vfov(64, 48, 60.0)
MOUNT_R = R_body_cam(np.deg2rad(20.0))
MOUNT_P = np.array([0.1, 0.0, -0.05])
CTRL_HZ = 100
CAM_EVERY_CTRL = 3  # camera ticks at ~33 Hz on the control clock
DURATION_S = 2.0
# a covariance with distinct eigenvalues along rotated axes
R_COV = rot_z(0.7) @ rot_x(0.3)
SIG_COV = np.array([0.1, 0.2, 0.4])
P_POS = R_COV @ np.diag(SIG_COV**2) @ R_COV.T


def _human(t_s: float) -> np.ndarray:
    return np.array([min(max(t_s - 1.0, 0.0), 2.0) * 2.0, 0.0, 1.0])


def _uav_pose(k: int, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    a = 0.3 * t_s + k * math.pi
    p = np.array([5.0 * math.cos(a), 5.0 * math.sin(a), 3.0])
    return p, yaw_to_quat(a + math.pi)


def _image(t_s: float) -> np.ndarray:
    img = np.full((K.height_px, K.width_px, 3), 60, np.uint8)
    x = 10 + int(20 * t_s) % 30
    img[10:30, x : x + 12] = (255, 120, 0)
    return img


def _ticks() -> list[tuple[str, Any]]:
    """A time-ordered list of ('human'|'uav'|'camera'|'event', record) as the closed loop sends them."""
    out: list[tuple[str, Any]] = []
    n_ctrl = round(DURATION_S * CTRL_HZ)
    for i in range(n_ctrl + 1):
        t_ns = i * 10_000_000
        t_s = t_ns * 1e-9
        out.append(("human", (t_ns, _human(t_s), np.array([0.0, 0.0, 0.0, 1.0]))))
        poses = {}
        for k, u in enumerate(UAVS):
            p, q = _uav_pose(k, t_s)
            poses[u] = (p, q)
            odom = Odometry(t_ns, p + 0.01, q, np.zeros(3), np.eye(3) * 1e-4)
            out.append(("uav", UavTick(t_ns, u, odom, p, q, active=not (u == "uav2" and t_s > 1.5))))
        if i == 120:
            out.append(("event", (t_ns, "uav_failure", {"uav": "uav2", "mode": "hold"})))
        if i % CAM_EVERY_CTRL:
            continue
        for k, u in enumerate(UAVS):
            found = k == 0 or t_s < 1.0
            contour = np.array([[[10, 10]], [[30, 10]], [[30, 30]], [[10, 30]]], np.int32)
            blob = Blob((20.0, 20.0), (10, 10, 20, 20), 400.0, contour, 5.0) if found else None
            det = Detection(
                t_ns, u, blob, _human(t_s) + 0.1 if found else None, np.eye(3) * 0.01 if found else None
            )
            P = np.eye(6) * 0.04
            P[:3, :3] = P_POS
            fused = (
                Estimate(t_ns, u, np.concatenate([_human(t_s) + 0.1, np.zeros(3)]), P) if t_s > 0.2 else None
            )
            desired = DesiredPose(t_ns, u, poses[u][0] + 0.5, 0.0, 1.0, 5) if fused is not None else None
            step = StackStep(t_ns, u, det, fused, fused, desired, 0.5 if desired is not None else None)
            rgb = _image(t_s) if k == 0 else None  # uav2: geometric camera (no image)
            out.append(("camera", CameraTick(t_ns, u, rgb, None, K, MOUNT_R, MOUNT_P, step, found, False)))
    return out


def _feed(sink: Any, ticks: list[tuple[str, Any]]) -> None:
    for kind, rec in ticks:
        if kind == "human":
            sink.on_human(*rec)
        elif kind == "uav":
            sink.on_uav(rec)
        elif kind == "camera":
            sink.on_camera(rec)
        else:
            sink.on_event(*rec)


def _column(rrd: Path, entity: str, column: str) -> tuple[list[int | None], list[Any]]:
    """(sim_time in ns, column values) of an entity's component, in time order; static rows have time None."""
    times: list[int | None] = []
    values: list[Any] = []
    for chunk in RrdReader(rrd).store().stream():
        if chunk.entity_path != entity:
            continue
        rb = chunk.to_record_batch()
        if column not in rb.schema.names:
            continue
        if "sim_time" in rb.schema.names:
            ts = rb.column("sim_time").cast(pa.int64()).to_pylist()
        else:
            ts = [None] * rb.num_rows
        times.extend(ts)
        values.extend(rb.column(column).to_pylist())
    order = sorted(range(len(times)), key=lambda i: (times[i] is not None, times[i] or 0))
    return [times[i] for i in order], [values[i] for i in order]


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[str, Any]]]:
    path = tmp_path_factory.mktemp("rr") / "sub" / "run.rrd"
    ticks = _ticks()
    sink = RerunSink(path, SCENARIO, UAVS)
    _feed(sink, ticks)
    sink.close()
    sink.close()  # idempotent
    return path, ticks


# -- rerun sink ------------------------------------------------------------------------------


def test_covariance_ellipsoid_reconstructs_the_covariance() -> None:
    half, q = covariance_ellipsoid(P_POS, sigma_scale=3.0)
    np.testing.assert_allclose(np.sort(half), 3.0 * np.sort(SIG_COV), rtol=1e-12)
    R = quat_to_rot(q)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R @ np.diag((half / 3.0) ** 2) @ R.T, P_POS, atol=1e-12)
    # a singular (flat) covariance gives a zero half size, not NaN
    half0, _ = covariance_ellipsoid(np.diag([1.0, 0.0, 4.0]))
    np.testing.assert_allclose(np.sort(half0), [0.0, 3.0, 6.0], atol=1e-12)


def test_rrd_is_written_and_lists_the_entities(recording: tuple[Path, list[tuple[str, Any]]]) -> None:
    path, _ = recording
    assert path.stat().st_size > 1000
    assert path.read_bytes()[:4] == b"RRF2"
    entries = RrdReader(path).recordings()
    assert len(entries) == 1 and entries[0].application_id == "dvnfc"
    assert len(RrdReader(path).blueprints()) == 1  # the default layout travels with the file
    paths = {c.entity_path for c in RrdReader(path).store().stream()}
    for u in UAVS:
        for e in (
            "position",
            "odom",
            "path",
            "camera",
            "camera/detection/bbox",
            "estimate",
            "desired",
            "detection",
        ):
            assert f"/world/{u}/{e}" in paths, e
    assert "/world/uav1/camera/image" in paths
    assert "/world/uav1/camera/detection/contour" in paths
    assert "/world/uav2/camera/image" not in paths  # geometric camera: no image
    for e in (
        "/world/tower",
        "/world/obstacles",
        "/world/distractors",
        "/world/human/position",
        "/world/human/path",
    ):
        assert e in paths
    assert "/events" in paths
    assert "/plots/distance_m/uav1" in paths and "/plots/estimate_error_m/uav2" in paths


def test_rrd_tower_boxes_are_static_and_match_the_geometry(
    recording: tuple[Path, list[tuple[str, Any]]],
) -> None:
    path, _ = recording
    times, centers = _column(path, "/world/tower", "Boxes3D:centers")
    assert times == [None]
    tower = SCENARIO.world.tower
    assert tower is not None
    boxes = tower_boxes(tower) + platform_boxes(tower)
    np.testing.assert_allclose(np.array(centers[0]), [b.center_m for b in boxes], atol=1e-6)
    _, halves = _column(path, "/world/tower", "Boxes3D:half_sizes")
    np.testing.assert_allclose(np.array(halves[0]), [b.half_size_m for b in boxes], atol=1e-6)


def test_rrd_images_are_decimated_and_decode(recording: tuple[Path, list[tuple[str, Any]]]) -> None:
    path, ticks = recording
    cams = [r for k, r in ticks if k == "camera" and r.uav_id == "uav1"]
    times, blobs = _column(path, "/world/uav1/camera/image", "EncodedImage:blob")
    expected = [c.t_ns for c in cams[::3]]
    assert times == expected
    img = cv2.imdecode(np.frombuffer(bytes(blobs[0][0]), np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    assert img.shape == (K.height_px, K.width_px, 3)
    # JPEG of the RGB frame: the orange patch comes back orange (BGR order after decoding)
    ref = cams[0].rgb
    assert np.abs(img[..., ::-1].astype(int) - ref.astype(int)).mean() < 8.0


def test_rrd_camera_pose_is_uav_pose_times_mount(recording: tuple[Path, list[tuple[str, Any]]]) -> None:
    path, ticks = recording
    times, trans = _column(path, "/world/uav1/camera", "Transform3D:translation")
    _, mats = _column(path, "/world/uav1/camera", "Transform3D:mat3x3")
    assert len(trans) == len(mats) > 5
    t0 = times[3]
    uav = next(r for k, r in ticks if k == "uav" and r.uav_id == "uav1" and r.t_ns == t0)
    R_wc, p_wc = camera_pose_world(uav.p_true_m, uav.q_true_xyzw, MOUNT_R, MOUNT_P)
    np.testing.assert_allclose(trans[3][0], p_wc, atol=1e-5)
    # rerun stores Mat3x3 column-major
    np.testing.assert_allclose(np.array(mats[3][0]).reshape(3, 3).T, R_wc, atol=1e-6)
    _, res = _column(path, "/world/uav1/camera", "Pinhole:resolution")
    assert res == [[[K.width_px, K.height_px]]]  # logged once, static
    _, proj = _column(path, "/world/uav1/camera", "Pinhole:image_from_camera")
    np.testing.assert_allclose(np.array(proj[0][0]).reshape(3, 3).T, K.matrix(), rtol=1e-6)


def test_rrd_detection_overlay_is_hidden_once_when_lost(
    recording: tuple[Path, list[tuple[str, Any]]],
) -> None:
    path, _ = recording
    times, halves = _column(path, "/world/uav2/camera/detection/bbox", "Boxes2D:half_sizes")
    _, centers = _column(path, "/world/uav2/camera/detection/bbox", "Boxes2D:centers")
    rows = list(zip(times, halves, centers, strict=True))
    shown = [r for r in rows if r[1]]
    hidden = [r for r in rows if not r[1]]
    assert shown and all(t is not None and t < 1_000_000_000 for t, _, _ in shown)
    np.testing.assert_allclose(shown[0][1], [[10.0, 10.0]])  # bbox (10, 10, 20, 20) as centre / half size
    np.testing.assert_allclose(shown[0][2], [[20.0, 20.0]])
    assert len(hidden) == 1 and hidden[0][0] is not None and hidden[0][0] >= 1_000_000_000


def test_a_failed_uavs_detected_series_ends_at_zero(tmp_path: Path) -> None:
    """uav1 sees the worker until it fails at 1.5 s: its detected and gt_visible series drop to
    0 there (its camera stops counting, SPEC), instead of staying at its last view to the end."""
    path = tmp_path / "f.rrd"
    sink = RerunSink(path, SCENARIO, UAVS)
    failed_ns = 1_500_000_000
    ticks = [
        rec
        for rec in _ticks()
        if not (rec[0] == "camera" and rec[1].uav_id == "uav1" and rec[1].t_ns > failed_ns)
    ]
    for kind, rec in ticks:
        if kind == "uav" and rec.uav_id == "uav1" and rec.t_ns > failed_ns:
            rec = dataclasses.replace(rec, active=False)
        _feed(sink, [(kind, rec)])
    sink.close()
    for series in ("detected", "gt_visible"):
        times, values = _column(path, f"/plots/{series}/uav1", "Scalars:scalars")
        timed = [(t, v) for t, v in zip(times, values, strict=True) if t is not None]
        assert timed[0][1] == [1.0]
        assert timed[-1][1] == [0.0]
        assert min(t for t, v in timed if v == [0.0]) <= failed_ns + 200_000_000  # at the failure


def test_rrd_estimate_ellipsoid_is_three_sigma(recording: tuple[Path, list[tuple[str, Any]]]) -> None:
    path, _ = recording
    _, halves = _column(path, "/world/uav1/estimate", "Ellipsoids3D:half_sizes")
    _, quats = _column(path, "/world/uav1/estimate", "Ellipsoids3D:quaternions")
    live = [(h, q) for h, q in zip(halves, quats, strict=True) if h]
    assert live
    h, q = np.array(live[0][0][0]), np.array(live[0][1][0])
    np.testing.assert_allclose(np.sort(h), 3.0 * np.sort(SIG_COV), rtol=1e-5)
    R = quat_to_rot(q)
    np.testing.assert_allclose(R @ np.diag((h / 3.0) ** 2) @ R.T, P_POS, atol=1e-5)


def test_rrd_state_is_logged_at_about_10_hz(recording: tuple[Path, list[tuple[str, Any]]]) -> None:
    path, _ = recording
    times, _ = _column(path, "/world/uav1/position", "Points3D:positions")
    assert len(times) == round(DURATION_S * 10) + 1  # 0.0, 0.1, ... 2.0 from a 100 Hz control clock
    _, texts = _column(path, "/events", "TextLog:text")
    assert any("uav_failure" in str(t) for t in texts)


def test_rerun_sink_unwritable_path_is_an_input_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(InputError, match="file"):
        RerunSink(blocker / "run.rrd", SCENARIO, UAVS)


# -- plots -----------------------------------------------------------------------------------


def _run_data() -> RunData:
    data = RunData(uav_ids=UAVS, standoff_m=5.0, settle_tol_m=0.5, first_motion_s=1.0, approach_s=0.5)
    rec = RunRecorder(data)
    _feed(rec, _ticks())
    return data


def _imread(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, path
    return img


def _pixels_near(img_bgr: np.ndarray, rgb_hex: str, tol: int = 30) -> int:
    rgb = np.array([int(rgb_hex[i : i + 2], 16) for i in (1, 3, 5)])
    return int((np.abs(img_bgr[..., ::-1].astype(int) - rgb).max(axis=2) <= tol).sum())


def test_plot_run_png_size_content_and_determinism(tmp_path: Path) -> None:
    data = _run_data()
    out = plot_run(data, SCENARIO, tmp_path / "plots" / "run.png")
    img = _imread(out)
    assert img.shape == (1200, 1500, 3)
    assert img.astype(float).var() > 100.0
    assert _pixels_near(img, "#1f77b4") > 200  # uav1's paths, distance, error and visibility bars
    assert _pixels_near(img, "#2ca02c") > 200  # uav2
    assert _pixels_near(img, "#ff7f0e") > 100  # the worker's path
    out2 = plot_run(data, SCENARIO, tmp_path / "run2.png")
    assert out.read_bytes() == out2.read_bytes()
    assert b"Software" not in out.read_bytes()


def test_plot_run_with_no_data_still_draws(tmp_path: Path) -> None:
    data = RunData(uav_ids=UAVS, standoff_m=5.0, settle_tol_m=0.5, first_motion_s=None, approach_s=6.0)
    out = plot_run(data, config.Scenario(name="empty", uavs=SCENARIO.uavs), tmp_path / "empty.png")
    img = _imread(out)
    assert img.shape == (1200, 1500, 3) and img.astype(float).var() > 10.0


def test_plot_trajectory_comparison(tmp_path: Path) -> None:
    t = np.linspace(0.0, 10.0, 201)
    p_ref = np.stack([np.cos(t), np.sin(t), 0.1 * t], axis=1)
    p_est = p_ref + np.array([0.2, 0.0, 0.0])
    out = plot_trajectory_comparison(
        t, p_ref, t[::2] + 0.01, p_est[::2], tmp_path / "cmp.png", "uav1 vs golden"
    )
    img = _imread(out)
    assert img.shape == (700, 1500, 3)
    assert img.astype(float).var() > 100.0
    assert _pixels_near(img, "#d62728", tol=20) > 300  # the difference curve (and x axis traces)
    again = plot_trajectory_comparison(
        t, p_ref, t[::2] + 0.01, p_est[::2], tmp_path / "cmp2.png", "uav1 vs golden"
    )
    assert out.read_bytes() == again.read_bytes()


def test_plot_trajectory_comparison_rejects_bad_shapes(tmp_path: Path) -> None:
    t = np.arange(5.0)
    with pytest.raises(TrajectoryError, match="reference"):
        plot_trajectory_comparison(t, np.zeros((4, 3)), t, np.zeros((5, 3)), tmp_path / "x.png", "")
    with pytest.raises(TrajectoryError, match="estimated"):
        plot_trajectory_comparison(t, np.zeros((5, 3)), t, np.zeros((5, 2)), tmp_path / "x.png", "")


# -- in the closed loop ----------------------------------------------------------------------


@pytest.mark.slow
def test_sinks_in_a_short_geometric_simulation(tmp_path: Path) -> None:
    pytest.importorskip("dvnfc_cli.io.profiles")
    from dvnfc_cli.scenario import default_scenario_path, load_scenario
    from dvnfc_cli.sim.loop import SimOptions, Simulation

    sc = load_scenario(default_scenario_path())
    ids = [u.id for u in sc.uavs]
    sim = Simulation(sc, SimOptions(camera="geometric", duration_s=8.0), [])
    data = RunData(
        ids, sc.controller.standoff_m, sc.sim.settle_tol_m, sim.human.first_motion_s(), sc.sim.approach_s
    )
    with RerunSink(tmp_path / "run.rrd", sc, ids) as sink:
        sim.sinks = [RunRecorder(data), sink]
        sim.run()
    sim.close()
    paths = {c.entity_path for c in RrdReader(tmp_path / "run.rrd").store().stream()}
    for u in ids:
        assert {f"/world/{u}/position", f"/world/{u}/camera", f"/world/{u}/estimate"} <= paths
    times, _ = _column(tmp_path / "run.rrd", f"/world/{ids[0]}/position", "Points3D:positions")
    assert len(times) == pytest.approx(8.0 * 10 + 1, abs=1)
    img = _imread(plot_run(data, sc, tmp_path / "run.png"))
    assert img.shape == (1200, 1500, 3)
    assert all(_pixels_near(img, c) > 200 for c in ("#1f77b4", "#2ca02c", "#9467bd"))


@pytest.mark.slow  # waits for the batcher's wall-clock flush
def test_a_recording_not_yet_closed_is_on_disk_within_seconds(tmp_path: Path) -> None:
    """A simulation killed outright (SIGKILL) runs no close(): what it logged more than a few
    seconds before must already be in the file. A small recording stayed in rerun's batcher (it
    flushed by size only) and a killed run left a file with no chunk (a QA round)."""
    import time
    import warnings

    from dvnfc_cli.viz.rerun_sink import FLUSH_EVERY

    path = tmp_path / "run.rrd"
    sink = RerunSink(path, SCENARIO, UAVS)
    try:
        ticks = _ticks()
        _feed(sink, ticks)  # well under the batcher's size bound
        time.sleep(FLUSH_EVERY.total_seconds() + 0.5)
        _feed(sink, [t for t in ticks if t[0] == "camera"][-1:])  # the run goes on, seconds later
        with warnings.catch_warnings():  # "RRD file has no footer": not closed yet, and reads
            warnings.simplefilter("ignore")
            entities = {c.entity_path for c in RrdReader(path).stream()}
    finally:
        sink.close()
    assert "/world/uav1/position" in entities and "/world/human/position" in entities
