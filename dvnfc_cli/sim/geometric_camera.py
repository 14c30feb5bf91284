"""`--camera geometric`: the worker projected analytically instead of rendered and detected.

The torso centre is projected from the true camera pose (`World.torso_in_view`). Where part of
his body is out of view or hidden (`World.body_in_view`: his legs under the image's edge, the
walkway over his torso), the torso centre moves by how the mean of the body points seen differs
from the mean of them all, as the centroid of the rendered camera's blob of the uniform does,
and the blob is that fraction of the body's. Pixel and depth noise are drawn from the same model
the detector's covariance assumes; the result goes through the detector's own world-side
conversion (with the noisy odometry), so everything after the detector is unchanged."""

from __future__ import annotations

import numpy as np

from dvnfc_cli.config import CameraConfig, DetectorConfig
from dvnfc_cli.core.camera import depth_sigma_m, project_point
from dvnfc_cli.core.detector import detection_from_blob, scaled_config
from dvnfc_cli.core.geometry import norm
from dvnfc_cli.records import Blob, Detection, FloatArray, Intrinsics, Odometry


class GeometricCamera:
    def __init__(self, cam: CameraConfig, det: DetectorConfig, rng: np.random.Generator) -> None:
        self.cam = cam
        self.det = det
        self.rng = rng
        self._min_area_px: dict[tuple[int, int], float] = {}
        """The detector's min_area_px scaled to a frame size (a partial view's blob test)."""

    def skip(self) -> None:
        """A tick with the camera dark: the draws of an observation, so the stream stays in step."""
        self.rng.normal(0.0, 1.0, 3)

    def observe(
        self,
        *,
        t_ns: int,
        uav_id: str,
        K: Intrinsics,
        p_cam_m: FloatArray,
        R_body_cam: FloatArray,
        p_body_cam_m: FloatArray,
        visible: bool,
        odom: Odometry,
        seen_fraction: float = 1.0,
    ) -> Detection:
        """The detection of the torso centre at `p_cam_m` (true, in the optical frame) if it is
        `visible`; the world side goes through the noisy odometry `odom`. With `seen_fraction`
        under 1 (part of him is out of view or hidden), the blob is that fraction of the whole
        body's. None when the blob is under the detector's `min_area_px` (scaled to the frame),
        as the rendered camera's detector would find."""
        # draw the noise whatever happens, so visibility does not shift the random stream
        noise = self.rng.normal(0.0, 1.0, 3)
        if not visible:
            return Detection(t_ns, uav_id, None, None, None)
        p_cam = p_cam_m
        rng_m = norm(p_cam)
        surface = p_cam * (1.0 - self.det.body_half_depth_m / rng_m)
        u, v = project_point(p_cam, K)
        d = float(surface[2])
        u += self.cam.pixel_sigma_px * noise[0]
        v += self.cam.pixel_sigma_px * noise[1]
        d += float(depth_sigma_m(d, self.cam)) * noise[2]
        if not (0.0 <= u <= K.width_px - 1 and 0.0 <= v <= K.height_px - 1) or d <= 0.0:
            return Detection(t_ns, uav_id, None, None, None)
        # apparent size of a 0.45 m x 0.7 m torso: the blob's record, and a partial view's area
        w_px = max(1, round(0.45 * K.fx_px / d))
        h_px = max(1, round(0.7 * K.fy_px / d))
        area_px = float(w_px * h_px) * min(seen_fraction, 1.0)
        size = (int(K.height_px), int(K.width_px))
        min_area = self._min_area_px.get(size)
        if min_area is None:
            min_area = self._min_area_px[size] = scaled_config(self.det, *size).min_area_px
        if area_px < min_area:  # too small or too far away to be a blob (was tested for a partial view only)
            return Detection(t_ns, uav_id, None, None, None)
        blob = Blob(
            centroid_px=(u, v),
            bbox_px=(round(u - w_px / 2), round(v - h_px / 2), w_px, h_px),
            area_px=area_px,
            contour=np.zeros((0, 1, 2), np.int32),
            depth_m=d,
        )
        return detection_from_blob(
            t_ns, uav_id, blob, K, odom, R_body_cam, p_body_cam_m, self.cam, self.det.body_half_depth_m
        )
