"""Colour-blob human detector (DESIGN 1.1, paper IV.A).

Image -> HSV (OpenCV: H in [0, 180)) -> colour mask of the uniform's profile -> morphology
(open removes speckle, close bridges the white reflective stripes) -> external contours -> the
largest one of at least `min_area_px` -> centroid from image moments, robust depth (median of
the valid depth pixels inside the blob) -> back-projection to the world.

Speed: colour conversion, thresholding and the first contour pass run over the full frame (the
bare chain any colour detector pays); the morphology runs only inside padded regions around
the mask components that can survive the opening, and the moments and depth median only
inside the chosen blob's bounding box. The result is identical to full-frame morphology.

Documented rules:
- The blob is the external contour (holes filled) of the morphologically cleaned mask with the
  largest polygon area (cv2.contourArea); `area_px`, `centroid_px` are the pixel count and the
  moments (m10/m00, m01/m00) of that filled contour. It is found iff `area_px >= min_area_px`.
- A frame entirely inside the profile is one full-frame blob: centroid ((W-1)/2, (H-1)/2),
  bbox (0, 0, W, H), area W*H.
- mono8 images have no colour: a pixel is (H, S, V) = (0, 0, gray), so only profiles admitting
  S = 0 (gray) can find anything.
- Depth: the median of the finite, > 0 depth pixels inside the blob; None when there is none.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from dvnfc_cli.config import CameraConfig, DetectorConfig, HsvRange
from dvnfc_cli.core.camera import back_project, camera_pose_world, measurement_covariance_world
from dvnfc_cli.errors import ImageError, InputError
from dvnfc_cli.records import Blob, CameraFrame, Detection, Odometry

PROFILES: dict[str, tuple[HsvRange, ...]] = {
    # High-visibility orange: hue 10-44 deg, strongly saturated and lit. S >= 160 and V >= 100
    # keep out brown cardboard, wood and skin (S < 150 or V < 100 in the real frames we tried).
    "orange": (HsvRange(h_min=5, h_max=22, s_min=160, s_max=255, v_min=100, v_max=255),),
    # Workwear blue (royal to navy). A saturated blue sky can still match: use with care outdoors.
    "blue": (HsvRange(h_min=100, h_max=130, s_min=120, s_max=255, v_min=50, v_max=255),),
    # Gray: any hue, little saturation, neither black nor white (the white stripes are excluded
    # and bridged by the closing).
    "gray": (HsvRange(h_min=0, h_max=179, s_min=0, s_max=40, v_min=60, v_max=190),),
    # Red: an example of the hue wrap-around (h_min > h_max -> [170, 180) and [0, 5]).
    "red": (HsvRange(h_min=170, h_max=5, s_min=150, s_max=255, v_min=100, v_max=255),),
}

# encoding -> (channels, conversion to HSV: a tuple of cvtColor codes applied in order)
_ENCODINGS: dict[str, tuple[int, tuple[int, ...]]] = {
    "rgb8": (3, (cv2.COLOR_RGB2HSV,)),
    "bgr8": (3, (cv2.COLOR_BGR2HSV,)),
    "8UC3": (3, (cv2.COLOR_BGR2HSV,)),
    "rgba8": (4, (cv2.COLOR_RGBA2RGB, cv2.COLOR_RGB2HSV)),
    "bgra8": (4, (cv2.COLOR_BGRA2BGR, cv2.COLOR_BGR2HSV)),
    "8UC4": (4, (cv2.COLOR_BGRA2BGR, cv2.COLOR_BGR2HSV)),
    "mono8": (1, ()),
    "8UC1": (1, ()),
}

ENCODINGS: tuple[str, ...] = tuple(_ENCODINGS)
"""Image encodings `find_blob` accepts (ROS sensor_msgs/Image names)."""

_Mat = NDArray[Any]
"""Arrays that come back from OpenCV (typed loosely by its stubs)."""

_MAX_CLUSTERS = 24
"""Above this many candidate components the morphology runs once over their union ROI."""


def resolve_builtin_profile(name: str) -> tuple[HsvRange, ...]:
    """The built-in HSV ranges called `name` (case-insensitive); InputError for another name."""
    key = name.strip().lower()
    if key not in PROFILES:
        raise InputError(f"unknown colour profile {name!r} (built-in: {', '.join(PROFILES)})")
    return PROFILES[key]


def validate_ranges(ranges: Sequence[HsvRange]) -> tuple[HsvRange, ...]:
    """Check HSV bounds (H in [0, 180), S and V in [0, 255], s/v min <= max); InputError otherwise."""
    out = tuple(ranges)
    if not out:
        raise InputError("colour profile: at least one HSV range is needed")
    for i, r in enumerate(out):
        for name, lo, hi in (("h", 0, 179), ("s", 0, 255), ("v", 0, 255)):
            a, b = getattr(r, f"{name}_min"), getattr(r, f"{name}_max")
            for val in (a, b):
                if isinstance(val, bool) or not isinstance(val, int | np.integer) or not lo <= val <= hi:
                    raise InputError(
                        f"colour profile: ranges[{i}].{name}: {val!r} is not an integer in [{lo}, {hi}]"
                    )
            if name != "h" and a > b:
                raise InputError(f"colour profile: ranges[{i}].{name}: min {a} > max {b}")
    return out


def _rect_kernel(size_px: int, name: str) -> NDArray[np.uint8] | None:
    if size_px < 0:
        raise InputError(f"detector.{name}: must be >= 0, got {size_px}")
    if size_px <= 1:
        return None
    return np.asarray(cv2.getStructuringElement(cv2.MORPH_RECT, (size_px, size_px)), dtype=np.uint8)


def mask_shape_of(image: NDArray[Any]) -> tuple[int, int]:
    """(H, W) of an image array."""
    return int(image.shape[0]), int(image.shape[1])


def _median(values: NDArray[Any]) -> float:
    """Median of a non-empty 1-D array (np.partition: cheaper than np.median on small arrays)."""
    n = values.size
    k = n // 2
    if n % 2:
        return float(np.partition(values, k)[k])
    part = np.partition(values, (k - 1, k))
    return 0.5 * (float(part[k - 1]) + float(part[k]))


def _merge_rects(rects: list[list[int]]) -> list[list[int]]:
    """Merge overlapping [x0, y0, x1, y1) rectangles until none overlap."""
    merged = True
    while merged:
        merged = False
        out: list[list[int]] = []
        for r in rects:
            for o in out:
                if r[0] < o[2] and o[0] < r[2] and r[1] < o[3] and o[1] < r[3]:
                    o[0], o[1] = min(o[0], r[0]), min(o[1], r[1])
                    o[2], o[3] = max(o[2], r[2]), max(o[3], r[3])
                    merged = True
                    break
            else:
                out.append(r)
        rects = out
    return rects


class Detector:
    """Finds the largest blob of a colour profile in an image and turns it into a world point."""

    def __init__(self, ranges: Sequence[HsvRange], cfg: DetectorConfig | None = None) -> None:
        self.ranges = validate_ranges(ranges)
        self.cfg = DetectorConfig() if cfg is None else cfg
        if self.cfg.min_area_px < 0:
            raise InputError(f"detector.min_area_px: must be >= 0, got {self.cfg.min_area_px}")
        # HSV bounds: a wrapping hue range becomes two boxes.
        bounds: list[tuple[NDArray[np.uint8], NDArray[np.uint8]]] = []
        mono: list[tuple[NDArray[np.uint8], NDArray[np.uint8]]] = []
        for r in self.ranges:
            hue_boxes = [(r.h_min, r.h_max)] if r.h_min <= r.h_max else [(r.h_min, 179), (0, r.h_max)]
            for h0, h1 in hue_boxes:
                bounds.append(
                    (
                        np.array([h0, r.s_min, r.v_min], dtype=np.uint8),
                        np.array([h1, r.s_max, r.v_max], dtype=np.uint8),
                    )
                )
            hue_has_zero = r.h_min == 0 or r.h_min > r.h_max
            if hue_has_zero and r.s_min == 0:
                mono.append((np.array([r.v_min], dtype=np.uint8), np.array([r.v_max], dtype=np.uint8)))
        self._bounds = bounds
        self._mono_bounds = mono
        self._open_k = _rect_kernel(self.cfg.open_px, "open_px")
        self._close_k = _rect_kernel(self.cfg.close_px, "close_px")
        r_open = self.cfg.open_px // 2 if self._open_k is not None else 0
        r_close = self.cfg.close_px // 2 if self._close_k is not None else 0
        # Output of open-then-close depends on the mask within 2 * (r_open + r_close) pixels.
        self._pad = 2 * (r_open + r_close) + 1
        self._min_side = self.cfg.open_px if self._open_k is not None else 1
        # Dilation of the opening followed by the dilation of the closing: one rectangle of
        # size k_open + k_close - 1 anchored at k_open // 2 + k_close // 2 (exact).
        k_o = self.cfg.open_px if self._open_k is not None else 1
        k_c = self.cfg.close_px if self._close_k is not None else 1
        self._dilate_k = np.ones((k_o + k_c - 1, k_o + k_c - 1), dtype=np.uint8)
        self._dilate_anchor = (k_o // 2 + k_c // 2, k_o // 2 + k_c // 2)
        # Work arrays reused between frames (no allocation and page faults per frame); the lock
        # makes one Detector safe to share between threads.
        self._buffers: dict[str, _Mat] = {}
        self._lock = threading.Lock()

    @classmethod
    def from_config(cls, cfg: DetectorConfig) -> Detector:
        """A detector for a built-in profile name (files: dvnfc_cli.io.profiles.load_profile)."""
        return cls(resolve_builtin_profile(cfg.profile), cfg)

    # -- image side -------------------------------------------------------------------------

    def _mask(self, image: NDArray[Any], encoding: str) -> _Mat | None:
        """The raw colour mask (uint8 0/255), or None when nothing can match (mono, colour profile)."""
        if not isinstance(image, np.ndarray):
            raise ImageError(f"image: expected a numpy array, got {type(image).__name__}")
        spec = _ENCODINGS.get(encoding)
        if spec is None:
            raise ImageError(f"image: unsupported encoding {encoding!r} (supported: {', '.join(_ENCODINGS)})")
        channels, codes = spec
        if image.dtype != np.uint8:
            raise ImageError(f"image: encoding {encoding} needs dtype uint8, got {image.dtype}")
        if image.ndim == 3 and image.shape[2] == 1:
            image = image[:, :, 0]
        got = 1 if image.ndim == 2 else (image.shape[2] if image.ndim == 3 else -1)
        if got != channels:
            layout = "HxW" if channels == 1 else f"HxWx{channels}"
            raise ImageError(
                f"image: encoding {encoding} needs {channels} channel(s) ({layout}), "
                f"got shape {tuple(image.shape)}"
            )
        if image.shape[0] == 0 or image.shape[1] == 0:
            raise ImageError(f"image: empty image (shape {tuple(image.shape)})")
        if channels == 1:
            if not self._mono_bounds:
                return None
            src: _Mat = image
            bounds = self._mono_bounds
        else:
            src = image
            for code in codes[:-1]:
                src = cv2.cvtColor(src, code)
            src = cv2.cvtColor(src, codes[-1], dst=self._buffer("hsv", (*image.shape[:2], 3)))
            bounds = self._bounds
        mask: _Mat = cv2.inRange(src, bounds[0][0], bounds[0][1], dst=self._buffer("mask", image.shape[:2]))
        if len(bounds) > 1:
            tmp = self._buffer("tmp", image.shape[:2])
            for lo, hi in bounds[1:]:
                cv2.bitwise_or(mask, cv2.inRange(src, lo, hi, dst=tmp), dst=mask)
        return mask

    def _buffer(self, name: str, shape: tuple[int, ...]) -> _Mat:
        """A reused uint8 work array (HSV image and masks; frames of one camera share a size)."""
        buf = self._buffers.get(name)
        if buf is None or buf.shape != shape:
            buf = np.empty(shape, dtype=np.uint8)
            self._buffers[name] = buf
        return buf

    def find_blob(
        self,
        image: NDArray[np.uint8],
        encoding: str = "rgb8",
        depth_m: NDArray[np.floating[Any]] | None = None,
    ) -> Blob | None:
        """The largest profile-coloured blob of at least `min_area_px` pixels, or None.

        `depth_m` (HxW or HxWx1 float metres, same size as the image) gives the blob's robust
        depth. Bad images or depth raise ImageError.
        """
        with self._lock:
            mask = self._mask(image, encoding)
            depth = None if depth_m is None else self._check_depth(depth_m, mask_shape_of(image))
            if mask is None:
                return None
            return self._blob_of_mask(mask, depth)

    def _blob_of_mask(self, mask: _Mat, depth: NDArray[np.floating[Any]] | None) -> Blob | None:
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        if not contours:
            return None
        picked = self._largest_clean_contour(mask, contours)
        if picked is None:
            return None
        # Work in the ROI's local frame, transposed when the ROI is taller than wide (OpenCV's
        # filters cost per row): `local` is a contour of `roi` (or of roi.T when transposed).
        local, x0, y0, transposed = picked
        bx, by, bw, bh = cv2.boundingRect(local)
        filled = np.zeros((bh, bw), dtype=np.uint8)
        cv2.drawContours(filled, [local], -1, 1, thickness=cv2.FILLED, offset=(-bx, -by))
        m = cv2.moments(filled, binaryImage=True)
        area = float(m["m00"])
        if area < max(self.cfg.min_area_px, 1):
            return None
        cx, cy = bx + m["m10"] / area, by + m["m01"] / area
        if transposed:
            centroid = (x0 + cy, y0 + cx)
            x, y, w, h = x0 + by, y0 + bx, bh, bw
            contour = np.ascontiguousarray(local[..., ::-1]) + np.array([x0, y0], dtype=np.int32)
        else:
            centroid = (x0 + cx, y0 + cy)
            x, y, w, h = x0 + bx, y0 + by, bw, bh
            contour = local + np.array([x0, y0], dtype=np.int32)
        blob_depth: float | None = None
        if depth is not None:
            d_box = depth[y : y + h, x : x + w]
            values = (d_box.T if transposed else d_box)[filled.view(np.bool_)]
            values = values[(values > 0.0) & (values < np.inf)]  # NaN fails both comparisons
            if values.size:
                blob_depth = _median(values)
        return Blob(
            centroid_px=(float(centroid[0]), float(centroid[1])),
            bbox_px=(int(x), int(y), int(w), int(h)),
            area_px=area,
            contour=contour.astype(np.int32, copy=False),
            depth_m=blob_depth,
        )

    @staticmethod
    def _check_depth(depth_m: object, shape: tuple[int, int]) -> NDArray[np.floating[Any]]:
        if not isinstance(depth_m, np.ndarray):
            raise ImageError(f"depth: expected a numpy array, got {type(depth_m).__name__}")
        d = depth_m[:, :, 0] if depth_m.ndim == 3 and depth_m.shape[2] == 1 else depth_m
        if d.shape != shape:
            raise ImageError(
                f"depth: shape {tuple(depth_m.shape)} does not match the image ({shape[0]}x{shape[1]}, HxW)"
            )
        if not np.issubdtype(d.dtype, np.floating):
            raise ImageError(f"depth: expected float metres, got dtype {d.dtype}")
        return d

    def _clean(self, roi: _Mat) -> _Mat:
        """close(open(roi)) with rectangular kernels, as erode / one merged dilate / erode."""
        out = roi
        if self._open_k is not None:
            out = cv2.erode(out, self._open_k)
        out = cv2.dilate(out, self._dilate_k, anchor=self._dilate_anchor)
        if self._close_k is not None:
            out = cv2.erode(out, self._close_k)
        return out

    def _largest_clean_contour(
        self, mask: _Mat, contours: Sequence[_Mat]
    ) -> tuple[_Mat, int, int, bool] | None:
        """Largest external contour of close(open(mask)), computed in ROIs around candidates.

        Returns (contour in the ROI's local frame, ROI x0, ROI y0, transposed).
        """
        height, width = mask.shape
        if self._open_k is None and self._close_k is None:
            return max(contours, key=cv2.contourArea), 0, 0, False
        pad, side = self._pad, self._min_side
        rects: list[list[int]] = []
        area_sum = 0
        for c in contours:
            # A component narrower than the opening kernel in x or y cannot hold a full kernel:
            # the opening removes it entirely (exact for a rectangular kernel). Contours of one
            # or two points (single pixels, 1-px lines: most speckle) are such components.
            if len(c) <= 2 and side >= 2:
                continue
            x, y, w, h = cv2.boundingRect(c)
            if w >= side and h >= side:
                rects.append([x - pad, y - pad, x + w + pad, y + h + pad])
                area_sum += (w + 2 * pad) * (h + 2 * pad)
        if not rects:
            return None
        if len(rects) > 1:
            union = [
                min(r[0] for r in rects),
                min(r[1] for r in rects),
                max(r[2] for r in rects),
                max(r[3] for r in rects),
            ]
            # One ROI over the union is exact too; split into clusters only when the union
            # would cost much more than the candidates themselves.
            if len(rects) > _MAX_CLUSTERS or (union[2] - union[0]) * (union[3] - union[1]) <= 2 * area_sum:
                rects = [union]
            else:
                rects = _merge_rects(rects)
        best: tuple[_Mat, int, int, bool] | None = None
        best_area = -1.0
        for r in rects:
            x0, y0 = max(r[0], 0), max(r[1], 0)
            x1, y1 = min(r[2], width), min(r[3], height)
            roi: _Mat = mask[y0:y1, x0:x1]
            transposed = (y1 - y0) > (x1 - x0)
            if transposed:
                roi = cv2.transpose(roi)
            found, _ = cv2.findContours(self._clean(roi), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            for c in found:
                a = cv2.contourArea(c)
                if a > best_area:
                    best, best_area = (c, x0, y0, transposed), a
        return best

    # -- world side -------------------------------------------------------------------------

    def detect(self, frame: CameraFrame, odom: Odometry, cam: CameraConfig) -> Detection:
        """Blob -> torso centre in the world with its covariance; p_world_m None without depth."""
        blob = self.find_blob(frame.image, frame.encoding, frame.depth_m)
        if blob is None or blob.depth_m is None:
            return Detection(frame.t_ns, frame.uav_id, blob, None, None)
        K = frame.intrinsics
        h_img, w_img = frame.image.shape[:2]
        if (K.width_px, K.height_px) != (w_img, h_img):
            raise ImageError(
                f"camera frame of {frame.uav_id}: image is {w_img}x{h_img} but the intrinsics are "
                f"for {K.width_px}x{K.height_px}"
            )
        u, v = blob.centroid_px
        p_surface_cam = back_project(u, v, blob.depth_m, K)
        ray = p_surface_cam / np.linalg.norm(p_surface_cam)
        p_cam = p_surface_cam + self.cfg.body_half_depth_m * ray
        R_world_cam, p_world_cam = camera_pose_world(
            odom.p_world_m, odom.q_xyzw, frame.R_body_cam, frame.p_body_cam_m
        )
        p_world = R_world_cam @ p_cam + p_world_cam
        cov = measurement_covariance_world(u, v, blob.depth_m, K, R_world_cam, cam)
        return Detection(frame.t_ns, frame.uav_id, blob, p_world, cov)
