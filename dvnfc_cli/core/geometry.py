"""Rotations and frames. Quaternions are [x, y, z, w] (ROS order), Hamilton convention."""

from __future__ import annotations

import math

import numpy as np

from dvnfc_cli.records import FloatArray

# Optical frame (z forward, x right, y down) expressed in a FLU body frame at zero pitch.
R_BODY_OPT0: FloatArray = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def norm(v: FloatArray) -> float:
    """Euclidean norm of a 1-D float array: the same number as np.linalg.norm (sqrt of v.dot(v)),
    without its dispatch overhead (it is called in every control tick)."""
    return math.sqrt(float(v.dot(v)))


def all_finite(a: FloatArray) -> bool:
    """np.all(np.isfinite(a)) at half its cost on small arrays (no np.all dispatch)."""
    return bool(np.isfinite(a).all())


def quat_to_rot(q_xyzw: FloatArray) -> FloatArray:
    """Rotation matrix of a quaternion [x, y, z, w] (normalised here)."""
    q = q_xyzw
    if type(q) is not np.ndarray or q.dtype != np.float64 or q.shape != (4,):
        q = np.asarray(q_xyzw, dtype=float).reshape(4)
    n = math.sqrt(float(q.dot(q)))
    x, y, z, w = q.tolist()
    x, y, z, w = x / n, y / n, z / n, w / n  # = (q / n).tolist(): the same divisions
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot_to_quat(R: FloatArray) -> FloatArray:
    """Rotation matrix to [x, y, z, w] with w >= 0 (Shepperd's method)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(R, dtype=float).reshape(3, 3).tolist()
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s]
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = [0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s]
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = [(m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = [(m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s]
    qa = np.array(q)
    qa = qa / norm(qa)
    out: FloatArray = qa if qa[3] >= 0 else -qa
    return out


def rot_x(a: float) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_to_quat(yaw_rad: float) -> FloatArray:
    return np.array([0.0, 0.0, np.sin(yaw_rad / 2.0), np.cos(yaw_rad / 2.0)])


def yaw_of(R: FloatArray) -> float:
    """Heading of the body x axis in the world xy plane."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def wrap_angle(a: float) -> float:
    return float((a + np.pi) % (2.0 * np.pi) - np.pi)


def R_body_cam(pitch_down_rad: float) -> FloatArray:
    """Optical frame of a forward camera pitched down by `pitch_down_rad`, in the FLU body frame."""
    return rot_y(pitch_down_rad) @ R_BODY_OPT0


def hat(v: FloatArray) -> FloatArray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def vee(M: FloatArray) -> FloatArray:
    return np.array([M[2, 1], M[0, 2], M[1, 0]])
