"""Observation-covariance model Z(r) of a pinhole RGB-D detector and covariance fusion.

A viewer at distance d from the target sees it with
- variance (a + b d^2)^2 along the viewing ray (depth noise, stereo/ToF-like), and
- variance (sigma_px * d / f)^2 in both directions perpendicular to it (pixel noise of the
  blob centroid back-projected at range d with focal length f in pixels).

So Z = s_perp^2 (I - u u^T) + s_par^2 u u^T with u the unit viewing direction, and its inverse
(the information of one view) is Z^-1 = (I - u u^T) / s_perp^2 + u u^T / s_par^2. Fusing
independent views adds informations: O = (sum_i Z_i^-1)^-1.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from dvnfc_cli.records import FloatArray

MIN_RANGE_M = 1e-3
"""Ranges below this are clamped (the model is singular at the target)."""


def view_sigmas_m(
    range_m: ArrayLike,
    *,
    f_px: float,
    pixel_sigma_px: float,
    depth_sigma_a_m: float,
    depth_sigma_b_per_m: float,
) -> tuple[FloatArray, FloatArray]:
    """Standard deviations (perpendicular, along the ray) at `range_m` (any shape)."""
    d = np.maximum(np.asarray(range_m, dtype=float), MIN_RANGE_M)
    s_perp: FloatArray = pixel_sigma_px * d / f_px
    s_par: FloatArray = depth_sigma_a_m + depth_sigma_b_per_m * d * d
    return s_perp, s_par


def _directions(p_viewer_m: ArrayLike, p_target_m: ArrayLike) -> tuple[FloatArray, FloatArray]:
    v = np.asarray(p_target_m, dtype=float) - np.asarray(p_viewer_m, dtype=float)
    v2 = np.atleast_2d(v)
    d = np.linalg.norm(v2, axis=1)
    u = np.zeros_like(v2)
    ok = d > 0.0
    u[ok] = v2[ok] / d[ok, None]
    u[~ok] = (1.0, 0.0, 0.0)  # arbitrary direction for a viewer at the target
    return u, d


def _view_matrix(
    p_viewer_m: ArrayLike, p_target_m: ArrayLike, sigmas: dict[str, float], *, inverse: bool
) -> FloatArray:
    """s_perp^2 (I - u u^T) + s_par^2 u u^T per viewer, or its closed-form inverse."""
    single = np.ndim(p_viewer_m) == 1 and np.ndim(p_target_m) == 1
    u, d = _directions(p_viewer_m, p_target_m)
    s_perp, s_par = view_sigmas_m(d, **sigmas)
    w_perp, w_par = (1.0 / s_perp**2, 1.0 / s_par**2) if inverse else (s_perp**2, s_par**2)
    uu = u[:, :, None] * u[:, None, :]
    out: FloatArray = w_perp[:, None, None] * (np.eye(3)[None] - uu) + w_par[:, None, None] * uu
    return out[0] if single else out


def view_covariance_world(
    p_viewer_m: ArrayLike,
    p_target_m: ArrayLike,
    *,
    f_px: float,
    pixel_sigma_px: float,
    depth_sigma_a_m: float,
    depth_sigma_b_per_m: float,
) -> FloatArray:
    """Covariance (world frame, m^2) of the target seen from the viewer.

    `p_viewer_m` (3,) gives a 3x3 matrix; (k, 3) viewers give (k, 3, 3).
    """
    sigmas = dict(
        f_px=f_px,
        pixel_sigma_px=pixel_sigma_px,
        depth_sigma_a_m=depth_sigma_a_m,
        depth_sigma_b_per_m=depth_sigma_b_per_m,
    )
    return _view_matrix(p_viewer_m, p_target_m, sigmas, inverse=False)


def view_information_world(
    p_viewer_m: ArrayLike,
    p_target_m: ArrayLike,
    *,
    f_px: float,
    pixel_sigma_px: float,
    depth_sigma_a_m: float,
    depth_sigma_b_per_m: float,
) -> FloatArray:
    """Inverse of `view_covariance_world` in closed form (same shapes)."""
    sigmas = dict(
        f_px=f_px,
        pixel_sigma_px=pixel_sigma_px,
        depth_sigma_a_m=depth_sigma_a_m,
        depth_sigma_b_per_m=depth_sigma_b_per_m,
    )
    return _view_matrix(p_viewer_m, p_target_m, sigmas, inverse=True)


def fused_covariance(covs: Sequence[FloatArray] | FloatArray) -> FloatArray:
    """Covariance of independent estimates fused: (sum_i C_i^-1)^-1 for a (k, 3, 3) stack."""
    stack = np.asarray(covs, dtype=float)
    if stack.ndim == 2:
        stack = stack[None]
    if stack.shape[0] == 0:
        raise ValueError("fused_covariance needs at least one covariance")
    info = np.linalg.inv(stack).sum(axis=0)
    fused: FloatArray = np.linalg.inv(info)
    return 0.5 * (fused + fused.T)
