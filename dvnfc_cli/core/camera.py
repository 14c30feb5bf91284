"""Pinhole camera model: projection, back-projection, camera pose and the measurement covariance.

Camera optical frame: z forward (the optical axis), x right, y down; pixel (u, v) with u to the
right and v down, (0, 0) the centre of the top-left pixel. Depth is the optical z coordinate
(what an RGB-D sensor and MuJoCo's depth buffer give), not the range along the ray.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from dvnfc_cli.config import CameraConfig
from dvnfc_cli.core.geometry import quat_to_rot
from dvnfc_cli.records import FloatArray, Intrinsics


def project(p_cam_m: ArrayLike, K: Intrinsics) -> FloatArray:
    """Pixel coordinates of camera-frame points: (3,) -> (2,), (N, 3) -> (N, 2).

    Points with z <= 0 (on or behind the camera plane) project to NaN.
    """
    p = np.asarray(p_cam_m, dtype=np.float64)
    if p.shape[-1] != 3 or p.ndim not in (1, 2):
        raise ValueError(f"project: expected shape (3,) or (N, 3), got {p.shape}")
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # a point at z ~ 0: inf
        inv_z = np.where(z > 0.0, 1.0 / np.where(z > 0.0, z, 1.0), np.nan)
        u = K.fx_px * p[..., 0] * inv_z + K.cx_px
        v = K.fy_px * p[..., 1] * inv_z + K.cy_px
    return np.stack([u, v], axis=-1)


def project_point(p_cam_m: FloatArray, K: Intrinsics) -> tuple[float, float]:
    """`project` of one camera-frame point (3,) as (u, v): the same arithmetic on floats, at a
    fraction of its cost; NaN for z <= 0."""
    x, y, z = p_cam_m.tolist()
    if not z > 0.0:
        return math.nan, math.nan
    inv_z = 1.0 / z
    return K.fx_px * x * inv_z + K.cx_px, K.fy_px * y * inv_z + K.cy_px


def back_project(u_px: float, v_px: float, depth_m: float, K: Intrinsics) -> FloatArray:
    """The camera-frame point at pixel (u, v) whose optical z is `depth_m`: d * K^-1 [u, v, 1]."""
    d = float(depth_m)
    return np.array([d * (u_px - K.cx_px) / K.fx_px, d * (v_px - K.cy_px) / K.fy_px, d])


def back_project_jacobian(u_px: float, v_px: float, depth_m: float, K: Intrinsics) -> FloatArray:
    """3x3 Jacobian d p_cam / d (u, v, d) of `back_project`."""
    d = float(depth_m)
    return np.array(
        [
            [d / K.fx_px, 0.0, (u_px - K.cx_px) / K.fx_px],
            [0.0, d / K.fy_px, (v_px - K.cy_px) / K.fy_px],
            [0.0, 0.0, 1.0],
        ]
    )


def camera_pose_world(
    p_world_m: ArrayLike, q_xyzw: ArrayLike, R_body_cam: ArrayLike, p_body_cam_m: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Pose of the camera optical frame in the world from the body pose and the camera mount.

    Returns (R_world_cam, p_world_cam_m) so that p_world = R_world_cam @ p_cam + p_world_cam_m.
    """
    R_world_body = quat_to_rot(np.asarray(q_xyzw, dtype=np.float64))
    R_bc = np.asarray(R_body_cam, dtype=np.float64)
    R_world_cam = R_world_body @ R_bc
    p_world_cam_m = np.asarray(p_world_m, dtype=np.float64) + R_world_body @ np.asarray(
        p_body_cam_m, dtype=np.float64
    )
    return R_world_cam, p_world_cam_m


def depth_sigma_m(d: ArrayLike, cam: CameraConfig) -> FloatArray:
    """Depth noise standard deviation a + b * d^2 (stereo / ToF-like), elementwise."""
    dd = np.asarray(d, dtype=np.float64)
    return np.asarray(cam.depth_sigma_a_m + cam.depth_sigma_b_per_m * dd * dd, dtype=np.float64)


def measurement_covariance_world(
    u_px: float,
    v_px: float,
    depth_m: float,
    K: Intrinsics,
    R_world_cam: ArrayLike,
    cam: CameraConfig,
) -> FloatArray:
    """3x3 world covariance of a back-projected detection (symmetric positive definite for d > 0).

    Pixel noise `cam.pixel_sigma_px` on u and v and depth noise `depth_sigma_m(d)` go through the
    Jacobian of the back-projection, C_cam = J diag(su^2, sv^2, sd^2) J^T, then C = R C_cam R^T.
    """
    J = back_project_jacobian(u_px, v_px, depth_m, K)
    s_px = float(cam.pixel_sigma_px)
    s_d = float(depth_sigma_m(depth_m, cam))
    C_cam = (J * np.array([s_px * s_px, s_px * s_px, s_d * s_d])) @ J.T
    R = np.asarray(R_world_cam, dtype=np.float64)
    C = R @ C_cam @ R.T
    return np.asarray(0.5 * (C + C.T), dtype=np.float64)
