"""The world side of a detection, compiled: blob centroid and depth -> torso centre and covariance.

`detector.detection_from_blob` calls it for every detection (rendered or geometric camera);
written with numpy on 3-vectors it was ~30 small array operations. The same model as
`camera.back_project`, `camera.camera_pose_world` and `camera.measurement_covariance_world`
(a test checks it against them). A module of its own so that `dvnfc detect` on photographs,
which never needs it, does not load numba.
"""

from __future__ import annotations

import math

import numpy as np

from dvnfc_cli.core.jit import kernel
from dvnfc_cli.records import FloatArray


@kernel
def world_detection(
    u: float,
    v: float,
    d: float,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    half_depth_m: float,
    p_world_m: FloatArray,
    q_xyzw: FloatArray,
    R_body_cam: FloatArray,
    p_body_cam_m: FloatArray,
    s_px: float,
    s_depth_a_m: float,
    s_depth_b_per_m: float,
    p_out: FloatArray,
    cov_out: FloatArray,
) -> None:
    """Pinhole intrinsics fx, fy, cx, cy (px); pixel noise s_px; depth noise a + b d^2.

    p_out: the surface point back-projected at depth d, moved half_depth_m further along the
    viewing ray, in the world through the body pose (p, q) and the camera mount. cov_out: the
    pixel and depth noise through the back-projection's Jacobian, rotated to the world,
    symmetrised."""
    s = np.array([d * (u - cx) / fx, d * (v - cy) / fy, d])
    rng_m = math.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
    p_cam = s + half_depth_m * (s / rng_m)
    qx, qy, qz, qw = q_xyzw[0], q_xyzw[1], q_xyzw[2], q_xyzw[3]
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    x, y, z, w = qx / n, qy / n, qz / n, qw / n
    R_wb = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    R = np.zeros((3, 3))  # R_world_cam = R_wb R_body_cam
    for i in range(3):
        for j in range(3):
            R[i, j] = (
                R_wb[i, 0] * R_body_cam[0, j] + R_wb[i, 1] * R_body_cam[1, j] + R_wb[i, 2] * R_body_cam[2, j]
            )
    for i in range(3):
        p_wc = p_world_m[i] + (
            R_wb[i, 0] * p_body_cam_m[0] + R_wb[i, 1] * p_body_cam_m[1] + R_wb[i, 2] * p_body_cam_m[2]
        )
        p_out[i] = R[i, 0] * p_cam[0] + R[i, 1] * p_cam[1] + R[i, 2] * p_cam[2] + p_wc
    J = np.array([[d / fx, 0.0, (u - cx) / fx], [0.0, d / fy, (v - cy) / fy], [0.0, 0.0, 1.0]])
    s_d = s_depth_a_m + s_depth_b_per_m * d * d
    var = np.array([s_px * s_px, s_px * s_px, s_d * s_d])
    C_cam = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += J[i, k] * var[k] * J[j, k]
            C_cam[i, j] = acc
    RC = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            RC[i, j] = R[i, 0] * C_cam[0, j] + R[i, 1] * C_cam[1, j] + R[i, 2] * C_cam[2, j]
    C = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            C[i, j] = RC[i, 0] * R[j, 0] + RC[i, 1] * R[j, 1] + RC[i, 2] * R[j, 2]
    for i in range(3):
        for j in range(3):
            cov_out[i, j] = 0.5 * (C[i, j] + C[j, i])
