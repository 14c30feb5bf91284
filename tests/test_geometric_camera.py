"""sim/geometric_camera: the analytic stand-in for rendering and detection (`--camera geometric`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dvnfc_cli.config import CameraConfig, DetectorConfig
from dvnfc_cli.records import Detection, Intrinsics, Odometry
from dvnfc_cli.sim.geometric_camera import GeometricCamera

K = Intrinsics.from_vfov(320, 240, 60.0)
ODOM = Odometry(0, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.eye(3) * 1e-4)
# optical frame (z forward, x right, y down) in the body frame (x forward, y left, z up)
R_BODY_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def observe(cam: GeometricCamera, range_m: float, fraction: float = 1.0) -> Detection:
    return cam.observe(
        t_ns=0,
        uav_id="uav1",
        K=K,
        p_cam_m=np.array([0.0, 0.0, range_m]),
        R_body_cam=R_BODY_CAM,
        p_body_cam_m=np.zeros(3),
        visible=True,
        odom=ODOM,
        seen_fraction=fraction,
    )


def test_a_worker_in_view_is_placed_where_he_is() -> None:
    cam = GeometricCamera(CameraConfig(), DetectorConfig(), np.random.default_rng(0))
    det = observe(cam, 8.0)
    assert det.found and det.blob is not None
    u, v = det.blob.centroid_px
    assert (
        abs(u - K.cx_px) < 5 * CameraConfig().pixel_sigma_px
        and abs(v - K.cy_px) < 5 * CameraConfig().pixel_sigma_px
    )
    # 8 m ahead along the body's x axis (the torso centre, within the noise)
    assert det.p_world_m == pytest.approx([8.0, 0.0, 0.0], abs=0.5)


@pytest.mark.parametrize("fraction", [1.0, 0.6])
def test_a_blob_under_min_area_px_is_not_detected(fraction: float) -> None:
    """A whole worker in view was always detected, whatever detector.min_area_px said (a sweep of
    it in geometric mode changed nothing); only a partial view was tested against it."""
    area = 0.45 * K.fx_px / 8.0 * 0.7 * K.fy_px / 8.0 * fraction  # his torso's blob at 8 m
    for min_area, found in ((area * 0.5, True), (area * 2.0, False), (1e9, False)):
        det_cfg = replace(DetectorConfig(), min_area_px=int(min_area))
        cam = GeometricCamera(CameraConfig(), det_cfg, np.random.default_rng(0))
        assert observe(cam, 8.0, fraction).found is found, (min_area, fraction)


def test_a_far_worker_is_too_small_to_detect() -> None:
    cam = GeometricCamera(CameraConfig(), DetectorConfig(), np.random.default_rng(0))
    assert observe(cam, 10.0).found
    assert not observe(cam, 200.0).found  # a pixel or two at 320 x 240
