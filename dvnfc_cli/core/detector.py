"""Colour-blob human detector (DESIGN 1.1, paper IV.A).

Image -> HSV (OpenCV: H in [0, 180)) -> colour mask of the uniform's profile -> morphology
(open removes speckle, close bridges the white reflective stripes) -> external contours -> the
largest one of at least `min_area_px` -> centroid from its moments (m10/m00, m01/m00), robust
depth (median of the valid depth pixels inside the blob) -> back-projection to the world.

Morphology is open(k_open) then close(k_close) with square (rectangular) kernels, and the
result is identical to running both over the full frame (tests check it), but cheaper.

With an opening of 3 px or more the full-frame colour conversion is skipped (the sampled pass):
every pixel the opening keeps lies in a k_open x k_open square of mask pixels, so a coarse grid
(spacing <= k_open, one nearest-neighbour shrink of the image) hits every blob. The colour mask
at the grid points shows where blobs can be; the mask, the morphology and the contours are then
computed only in windows around those groups of hits. A frame with more groups than
_SAMPLED_MAX_WINDOWS (heavy speckle) takes the full-frame mask instead, where a mask
whose pixels fit in a small part of the frame is processed in one window around them
(transposed when tall); otherwise the opening's erosion runs over the band of rows that hold
mask pixels (it removes the speckle), windows are cut around what survives (row bands, then
column runs, separated by empty gaps wider than the morphology can bridge), and the rest (one
merged dilation of size k_open + k_close - 1, then the closing's erosion) and the contour search
run only inside the windows, largest-possible first, skipping windows that cannot hold a bigger
blob than the best so far. The depth median is taken inside the blob's bounding box only. No
full-frame contour pass is needed, which is where the bare chain pays for speckle.

Documented rules:
- The blob is the external contour (holes filled) of the cleaned mask with the largest polygon
  area (cv2.contourArea). `area_px` is its pixel count (the filled contour, holes included),
  `centroid_px` the moments of those pixels (m10/m00, m01/m00), `bbox_px` cv2.boundingRect of
  the contour (x, y, w, h) and `contour` the contour in image pixels (N x 1 x 2 int32, as
  OpenCV draws it). Found iff area_px >= min_area_px (and > 0).
- A frame entirely inside the profile is one full-frame blob: centroid ((W-1)/2, (H-1)/2),
  bbox (0, 0, W, H), area W*H.
- mono8 images have no colour: a pixel is (H, S, V) = (0, 0, gray), so only profiles admitting
  S = 0 and H = 0 (gray) can find anything. mono16 is scaled to 8 bits (top byte) first.
- Depth: the median of the finite, > 0 depth pixels inside the filled blob; None when none is.
- The depth cut (`depth_jump_ratio`, with a depth image): 4-neighbours of a blob whose depths
  differ by more than that fraction of the nearer one are an edge, and the far pixel of each
  leaves the blob. Of the 4-connected pieces that stay, those with at least min_area_px pixels
  of the profile's colour are the blobs in its place, each by the rules above (external contour
  filled, its own depth median), if there are two or more of them and two of their depths next
  in order lie more than the ratio apart; otherwise the blob is kept whole, unchanged.
- Pixel sizes (open_px, close_px, min_area_px) are stated for frames whose short side is
  `reference_short_side_px` (240); a larger frame is searched with them scaled by its short side
  over that, s (`scaled_config`: the closing by s, to the nearest odd size, the area by s; the
  opening is not scaled).
- open_px and close_px are at most `MAX_MORPH_PX` (255) as configured (InputError otherwise): a
  square kernel costs its side in time per pixel and its area in memory (255: 0.35 s for a
  fully matching 12-megapixel frame; 1023: 4 s; 30000: 1.8 GB). That is larger than the whole
  240-row reference frame, so no useful size is refused. The scaled copies for larger frames
  may exceed it (they grow with the frame, so their cost stays proportional to the image's).
"""

from __future__ import annotations

import itertools
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from dvnfc_cli.config import MAX_MORPH_PX, CameraConfig, DetectorConfig, HsvRange
from dvnfc_cli.errors import ImageError, InputError
from dvnfc_cli.records import Blob, CameraFrame, Detection, FloatArray, Intrinsics, Odometry

PROFILES: dict[str, tuple[HsvRange, ...]] = {
    # High-visibility orange: hue 6-38 deg, strongly saturated and lit. Fluorescent orange-red
    # (EN ISO 20471) photographs with the red channel clipped at hue 6-10 deg, so the band starts
    # there (pure reds, hue < 5 deg, stay out); it ends before amber and yellow signs and school
    # buses (40-45 deg). S >= 160 and V >= 100 keep out brown cardboard, wood floors and most skin
    # (S < 150 or V < 100 in the real frames of ../shared/realdata we tried); strongly tanned
    # skin, brick and rust can still match (docs/detector.md). A rendered uniform is shaded so
    # that its lit side has V >= 100.
    "orange": (HsvRange(h_min=3, h_max=19, s_min=160, s_max=255, v_min=100, v_max=255),),
    # Workwear blue (royal to navy). A saturated blue sky can still match: use with care outdoors.
    "blue": (HsvRange(h_min=100, h_max=130, s_min=120, s_max=255, v_min=50, v_max=255),),
    # Gray: any hue, little saturation, neither black nor white (the white stripes are excluded
    # and bridged by the closing). Grey backgrounds (concrete, steel) match too.
    "gray": (HsvRange(h_min=0, h_max=179, s_min=0, s_max=40, v_min=60, v_max=190),),
    # Red: an example of the hue wrap-around (h_min > h_max: [170, 180) and [0, 5]).
    "red": (HsvRange(h_min=170, h_max=5, s_min=150, s_max=255, v_min=100, v_max=255),),
}

# encoding -> (channels, conversion to HSV: cvtColor codes applied in order)
_ENCODINGS: dict[str, tuple[int, tuple[int, ...]]] = {
    "rgb8": (3, (cv2.COLOR_RGB2HSV,)),
    "bgr8": (3, (cv2.COLOR_BGR2HSV,)),
    "8UC3": (3, (cv2.COLOR_BGR2HSV,)),
    "rgba8": (4, (cv2.COLOR_RGBA2RGB, cv2.COLOR_RGB2HSV)),
    "bgra8": (4, (cv2.COLOR_BGRA2BGR, cv2.COLOR_BGR2HSV)),
    "8UC4": (4, (cv2.COLOR_BGRA2BGR, cv2.COLOR_BGR2HSV)),
    "mono8": (1, ()),
    "8UC1": (1, ()),
    "mono16": (1, ()),
}
_UINT16_ENCODINGS = frozenset({"mono16"})
"""uint16 encodings: scaled to 8 bits (the top byte) before thresholding."""

_COMPACT_FRACTION = 8
"""A mask whose pixels (with the morphology's margin) fit in 1/8 of the frame is processed as
one window, without splitting it into groups first."""

_SAMPLED_MAX_WINDOWS = 8
"""The sampled pass (see `Detector._sampled_contours`) hands over to the full-frame mask when its
coarse grid shows more separate groups than this (heavy speckle): a window costs about a tenth
of the full-frame colour conversion."""
_SAMPLED_MIN_PIXELS = 96 * 72
"""Frames smaller than this skip the sampled pass (too little to save)."""

ENCODINGS: tuple[str, ...] = tuple(_ENCODINGS)
"""Image encodings `find_blob` accepts (ROS sensor_msgs/Image names)."""

_Mat = NDArray[Any]
"""Arrays that come back from OpenCV (typed loosely by its stubs)."""


def _odd_kernel(k: int, s: float) -> int:
    """k scaled by s, to the nearest odd size (ties upward; odd kernels are centred); 0 and 1
    (no filter) stay as they are."""
    return k if k <= 1 else 2 * math.floor(k * s / 2.0) + 1


def scaled_config(cfg: DetectorConfig, height_px: int, width_px: int) -> DetectorConfig:
    """`cfg` for a frame of this size (`DetectorConfig.reference_short_side_px`): `cfg` itself
    for a frame no larger than the reference (or no reference), else the scaled pixel sizes
    with the reference cleared (they are now stated for this size).

    With s the short side over the reference: the closing, which bridges the uniform's white
    stripes (their width grows with the image), scales by s; the opening, which rejects sensor
    speckle (a per-pixel effect that does not grow with the image), stays as it is; the
    smallest blob scales by s. A small worker in a large photo keeps its limbs and the bands
    between its stripes: at 4000x3000 the opening is 3 px (scaled by sqrt(s), 11 px, it erased
    a 60-100 px tall worker's 2-px-striped bands and 5-8 px limbs), and the smallest blob
    250 px^2, not 3125.
    """
    ref = cfg.reference_short_side_px
    if ref is None:
        return cfg
    s = min(height_px, width_px) / ref
    if s <= 1.0:
        return cfg
    return replace(
        cfg,
        close_px=_odd_kernel(cfg.close_px, s),
        min_area_px=round(cfg.min_area_px * s),
        reference_short_side_px=None,
    )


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


def check_morph_sizes(
    open_px: int, close_px: int, names: tuple[str, str] = ("detector.open_px", "detector.close_px")
) -> None:
    """InputError naming the first of open_px / close_px outside [0, MAX_MORPH_PX] (`names`: how
    the message calls them, e.g. the command-line options)."""
    for name, value in zip(names, (open_px, close_px), strict=True):
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise InputError(f"{name}: must be an integer in [0, {MAX_MORPH_PX}], got {value!r}")
        if not 0 <= value <= MAX_MORPH_PX:
            raise InputError(
                f"{name}: must be in [0, {MAX_MORPH_PX}] px (a morphology kernel side), got {value}"
            )


def _square(size_px: int) -> NDArray[np.uint8]:
    return np.ones((size_px, size_px), dtype=np.uint8)


def _runs(idx: NDArray[np.intp], gap: int) -> list[tuple[int, int]]:
    """Split sorted indices into runs [first, last] wherever the next index is >= gap further."""
    first, last = int(idx[0]), int(idx[-1])
    if last - first + 1 - idx.size < gap - 1:  # fewer holes than one gap needs: a single run
        return [(first, last)]
    cut = (np.diff(idx) >= gap).nonzero()[0]
    if cut.size == 0:
        return [(first, last)]
    starts = [first, *idx[cut + 1].tolist()]
    ends = [*idx[cut].tolist(), last]
    return list(zip(starts, ends, strict=True))


def _windows(src: _Mat, pad: int) -> list[list[int]]:
    """Windows around the content of a binary image: [x0, y0, x1, y1, tx0, ty0, tx1, ty1].

    (tx0, ty0, tx1, ty1) is a tight box (exclusive ends) of a group of nonzero pixels, and
    (x0, y0, x1, y1) the same grown by `pad` (not clipped). Groups are row bands separated by at
    least 2 * pad empty rows, split into column runs separated by at least 2 * pad empty
    columns, so windows never overlap and each holds all the pixels of its group. Cost: one
    row reduction over `src`, then column maxima of the bands only.
    """
    rows = cv2.reduce(src, 1, cv2.REDUCE_MAX).ravel().nonzero()[0]
    if rows.size == 0:
        return []
    gap = 2 * pad + 1
    wins: list[list[int]] = []
    for r0, r1 in _runs(rows, gap):
        band = src[r0 : r1 + 1]
        col_runs = _runs(band.max(axis=0).nonzero()[0], gap)
        for c0, c1 in col_runs:
            t0, t1 = r0, r1
            if len(col_runs) > 1:
                rr = band[:, c0 : c1 + 1].max(axis=1).nonzero()[0]
                t0, t1 = r0 + int(rr[0]), r0 + int(rr[-1])
            wins.append([c0 - pad, t0 - pad, c1 + 1 + pad, t1 + 1 + pad, c0, t0, c1 + 1, t1 + 1])
    return wins


class Detector:
    """Finds the largest blob of a colour profile in an image and turns it into a world point.

    One Detector may be shared between threads (a lock guards its reused work arrays).
    """

    def __init__(
        self, ranges: Sequence[HsvRange], cfg: DetectorConfig | None = None, *, check_bounds: bool = True
    ) -> None:
        """InputError for bad ranges or pixel sizes (`check_morph_sizes`). `check_bounds=False`:
        the scaled copy of a checked detector for a larger frame (its kernels grow with it)."""
        self.ranges = validate_ranges(ranges)
        self.cfg = DetectorConfig() if cfg is None else cfg
        if self.cfg.min_area_px < 0:
            raise InputError(f"detector.min_area_px: must be >= 0, got {self.cfg.min_area_px}")
        for name in ("open_px", "close_px"):
            if getattr(self.cfg, name) < 0:
                raise InputError(f"detector.{name}: must be >= 0, got {getattr(self.cfg, name)}")
        if check_bounds:
            check_morph_sizes(self.cfg.open_px, self.cfg.close_px)
        # HSV boxes: a wrapping hue range becomes two.
        bounds: list[tuple[NDArray[np.uint8], NDArray[np.uint8]]] = []
        mono: list[tuple[NDArray[np.uint8], NDArray[np.uint8]]] = []
        for r in self.ranges:
            hue_boxes = [(r.h_min, r.h_max)] if r.h_min <= r.h_max else [(r.h_min, 179), (0, r.h_max)]
            for h0, h1 in hue_boxes:
                lo = np.array([h0, r.s_min, r.v_min], dtype=np.uint8)
                hi = np.array([h1, r.s_max, r.v_max], dtype=np.uint8)
                bounds.append((lo, hi))
            if (r.h_min == 0 or r.h_min > r.h_max) and r.s_min == 0:
                mono.append((np.array([r.v_min], dtype=np.uint8), np.array([r.v_max], dtype=np.uint8)))
        self._bounds = bounds
        self._mono_bounds = mono
        k_o = self.cfg.open_px if self.cfg.open_px > 1 else 1
        k_c = self.cfg.close_px if self.cfg.close_px > 1 else 1
        self._morph = k_o > 1 or k_c > 1
        self._erode_open = _square(k_o) if k_o > 1 else None
        # The opening's dilation followed by the closing's: one square of k_o + k_c - 1. Each
        # dilation is anchored at the mirror of its erosion's anchor (k - 1 - k // 2, which is
        # k // 2 for odd k): a true opening and closing that do not move the blob, also for even
        # sizes (cv2.morphologyEx anchors both at k // 2, which shifts it by a pixel each).
        a = (k_o - 1 - k_o // 2) + (k_c - 1 - k_c // 2)
        self._dilate = _square(k_o + k_c - 1)
        self._dilate_anchor = (a, a)
        self._erode_close = _square(k_c) if k_c > 1 else None
        self._close_margin = k_c
        """Empty pixels around a window for the closing's erosion: it looks k_c // 2 beyond a pixel."""
        r_o, r_c = k_o // 2, k_c // 2
        self._k_open = k_o
        # A window holds all the pixels of its group with an empty margin. The merged dilation
        # reaches r_o + r_c beyond the group and the closing's erosion looks r_c further: a
        # margin of r_o + 2 r_c makes every window's result equal to the full-frame one (the
        # opening's erosion stays inside the group). Groups at least 2 pad + 1 apart must stay
        # apart after the merged dilation (k_o + k_c - 2 of reach in all, then an empty pixel
        # between): pad >= (k_o + k_c) // 2, which binds without a closing.
        self._pad = max(r_o + 2 * r_c, (k_o + k_c) // 2)
        self._grow = r_o + 1
        """A blob grows at most this far beyond its eroded component's bounding box (the + 1:
        OpenCV's closing with an even kernel shifts by one pixel)."""
        self._buffers: dict[str, _Mat] = {}
        self._grids: dict[tuple[int, int], _Grid | None] = {}
        self._scaled: dict[DetectorConfig, Detector] = {}
        """Detectors for larger frames (`DetectorConfig.reference_short_side_px`), by their config."""
        self._lock = threading.Lock()

    @classmethod
    def from_config(cls, cfg: DetectorConfig) -> Detector:
        """A detector for a built-in profile name (files: dvnfc_cli.io.profiles.load_profile)."""
        return cls(resolve_builtin_profile(cfg.profile), cfg)

    # -- image side -------------------------------------------------------------------------

    def find_blob(
        self,
        image: NDArray[np.uint8],
        encoding: str = "rgb8",
        depth_m: NDArray[np.floating[Any]] | None = None,
    ) -> Blob | None:
        """The largest profile-coloured blob of at least `min_area_px` pixels, or None.

        `image`: HxWxC uint8 for rgb8 / bgr8 (C=3), rgba8 / bgra8 (C=4); HxW or HxWx1 for mono8.
        `depth_m` (HxW or HxWx1 float metres, same size as the image) gives the blob's robust
        depth. Bad images or depth raise ImageError.
        """
        blobs = self.find_blobs(image, encoding, depth_m, 1)
        return blobs[0] if blobs else None

    def find_blobs(
        self,
        image: NDArray[np.uint8],
        encoding: str = "rgb8",
        depth_m: NDArray[np.floating[Any]] | None = None,
        max_blobs: int = 1,
    ) -> list[Blob]:
        """The `max_blobs` largest blobs (by contour area, largest first) of at least `min_area_px`
        pixels; the first is `find_blob`'s. Same inputs and errors as `find_blob`."""
        if isinstance(image, np.ndarray) and image.ndim >= 2:
            sized = scaled_config(self.cfg, image.shape[0], image.shape[1])
            if sized is not self.cfg:
                with self._lock:
                    sub = self._scaled.get(sized)
                    if sub is None:
                        sub = self._scaled[sized] = Detector(self.ranges, sized, check_bounds=False)
                return sub.find_blobs(image, encoding, depth_m, max_blobs)
        with self._lock:
            image, channels, codes = self._validated(image, encoding)
            depth = None if depth_m is None else _check_depth(depth_m, image.shape[0], image.shape[1])
            k = max(1, max_blobs)
            if channels == 1 and not self._mono_bounds:
                return []  # no colour, and the profile needs some
            contours = self._sampled_contours(image, channels, codes, k)
            if contours is None:
                contours = self._largest_contours(self._mask(image, channels, codes), k)
            blobs: list[Blob] = []
            cut = False
            for c in contours:
                filled = _filled(c)
                blob = self._blob_of_filled(c, filled, depth)
                if blob is None:
                    continue
                pieces = self._depth_pieces(blob, filled, image, channels, codes, depth)
                cut = cut or len(pieces) > 1
                blobs.extend(pieces)
            if cut:  # the pieces take their places by size among the other blobs
                blobs.sort(key=lambda b: b.area_px, reverse=True)
            return blobs[:k]

    def _buffer(self, name: str, shape: tuple[int, ...]) -> _Mat:
        """A reused uint8 work array (HSV image and masks; frames of one camera share a size)."""
        buf = self._buffers.get(name)
        if buf is None or buf.shape != shape:
            buf = np.empty(shape, dtype=np.uint8)
            self._buffers[name] = buf
        return buf

    def _validated(self, image: NDArray[Any], encoding: str) -> tuple[_Mat, int, tuple[int, ...]]:
        """(image as 8-bit HxW or HxWxC, channels, cvtColor codes to HSV); ImageError if unusable."""
        if not isinstance(image, np.ndarray):
            raise ImageError(f"image: expected a numpy array, got {type(image).__name__}")
        spec = _ENCODINGS.get(encoding)
        if spec is None:
            raise ImageError(f"image: unsupported encoding {encoding!r} (supported: {', '.join(_ENCODINGS)})")
        channels, codes = spec
        if encoding in _UINT16_ENCODINGS:
            if image.dtype != np.uint16:
                raise ImageError(f"image: encoding {encoding} needs dtype uint16, got {image.dtype}")
            image = (image >> 8).astype(np.uint8)
        elif image.dtype != np.uint8:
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
        return image, channels, codes

    def _mask(self, image: _Mat, channels: int, codes: tuple[int, ...], *, reuse: bool = True) -> _Mat:
        """The raw colour mask (uint8 0/255) of a validated image or a part of one (per pixel, so
        a crop's mask is the crop of the frame's); empty for a mono image and a colour profile.
        `reuse`: write into the detector's work arrays (frames; not for windows and samples)."""
        hw = (image.shape[0], image.shape[1])
        if channels == 1:
            if not self._mono_bounds:
                return np.zeros(hw, dtype=np.uint8)
            src: _Mat = image
            bounds = self._mono_bounds
        else:
            src = image
            for code in codes[:-1]:
                src = cv2.cvtColor(src, code)
            src = cv2.cvtColor(src, codes[-1], dst=self._buffer("hsv", (*hw, 3)) if reuse else None)
            bounds = self._bounds
        lo, hi = bounds[0]
        mask: _Mat = cv2.inRange(src, lo, hi, dst=self._buffer("mask", hw) if reuse else None)
        for lo, hi in bounds[1:]:
            part = cv2.inRange(src, lo, hi, dst=self._buffer("tmp", hw) if reuse else None)
            cv2.bitwise_or(mask, part, dst=mask)
        return mask

    def _mask_flat(self, crop: _Mat, channels: int, codes: tuple[int, ...]) -> _Mat:
        """`_mask` of a crop, converted as one row of pixels: OpenCV's colour conversion pays per
        row, about 30 us for a 35 x 72 crop against 4 us for its 2520 pixels in one row."""
        h, w = crop.shape[:2]
        row = np.ascontiguousarray(crop).reshape(1, h * w, *crop.shape[2:])
        return self._mask(row, channels, codes, reuse=False).reshape(h, w)

    def _blob_of_contour(self, contour: _Mat, depth: NDArray[np.floating[Any]] | None) -> Blob | None:
        return self._blob_of_filled(contour, _filled(contour), depth)

    def _blob_of_filled(
        self, contour: _Mat, filled: _Mat, depth: NDArray[np.floating[Any]] | None
    ) -> Blob | None:
        """The blob of `contour`, whose filled pixels in its bounding box are `filled` (`_filled`)."""
        x, y, w, h = cv2.boundingRect(contour)
        # Moments of the filled blob's pixels (the polygon's own moments would be biased by
        # its half-pixel inset along slanted and concave edges).
        m = cv2.moments(filled)  # values are 0 / 1: the binary moments, cheaper
        area = float(m["m00"])
        if area <= 0.0 or area < self.cfg.min_area_px:
            return None
        blob_depth = None if depth is None else _median_depth(depth[y : y + h, x : x + w], filled)
        return Blob(
            centroid_px=(x + float(m["m10"]) / area, y + float(m["m01"]) / area),
            bbox_px=(int(x), int(y), int(w), int(h)),
            area_px=area,
            contour=np.asarray(contour, dtype=np.int32),
            depth_m=blob_depth,
        )

    def _depth_pieces(
        self,
        blob: Blob,
        filled: _Mat,
        image: _Mat,
        channels: int,
        codes: tuple[int, ...],
        depth: NDArray[np.floating[Any]] | None,
    ) -> list[Blob]:
        """`blob` (its filled pixels in its bounding box: `filled`) cut along its depth edges
        (`DetectorConfig.depth_jump_ratio`): the pieces that hold at least min_area_px pixels of
        the profile's colour, largest first, if there are two or more of them and two lie a jump
        apart in depth; otherwise `[blob]`, unchanged."""
        ratio = self.cfg.depth_jump_ratio
        if depth is None or ratio is None:
            return [blob]
        x, y, w, h = blob.bbox_px
        d_box = depth[y : y + h, x : x + w]
        from dvnfc_cli.core.depth_cut import cut_depth_edges  # compiled: not loaded by `detect`

        # the far pixel of every edge leaves the blob: what stays of the far object has no
        # 4-neighbour in the near one (the near one, often the worker in front, keeps all of his)
        coloured = self._mask_flat(image[y : y + h, x : x + w], channels, codes)
        kept = np.empty((h, w), dtype=np.uint8)
        if not cut_depth_edges(filled, coloured, d_box, float(ratio), kept):
            return [blob]
        n, labels, stats, _ = cv2.connectedComponentsWithStats(kept, connectivity=4)
        need = max(1, self.cfg.min_area_px)
        keep = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= need]
        # the pieces' mean depths a jump apart (the cheaper test), then their colour
        mean_m = np.bincount(labels.ravel(), weights=d_box.ravel(), minlength=n)
        if not _apart([mean_m[i] / stats[i, cv2.CC_STAT_AREA] for i in keep], ratio):
            return [blob]
        counts = np.bincount(labels[coloured.view(np.bool_)], minlength=n)
        keep = [i for i in keep if counts[i] >= need]
        if len(keep) < 2:
            return [blob]
        pieces = []
        for i in keep:
            found, _ = cv2.findContours(
                (labels == i).view(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE, offset=(x, y)
            )
            piece = self._blob_of_contour(max(found, key=cv2.contourArea), depth)
            if piece is not None:
                pieces.append(piece)
        # pieces at one depth are parts of one object (a limb the closing had joined over a gap
        # that shows the ground): the blob stays whole unless two pieces lie a jump apart
        if not _apart([p.depth_m for p in pieces if p.depth_m is not None], ratio):
            return [blob]
        pieces.sort(key=lambda b: b.area_px, reverse=True)
        return pieces

    def _largest_contours(self, mask: _Mat, k: int) -> list[_Mat]:
        """The `k` largest external contours of close(open(mask)), in image pixels, largest first.

        Exact: the same contours as open-then-close over the full frame. The opening's erosion
        runs over the band of rows that hold mask pixels (it removes the speckle), the rest in
        windows around what survives, largest possible blob first.
        """
        if not self._morph:
            found, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            return _largest_k([(cv2.contourArea(c), c, False) for c in found], k)
        height, width = mask.shape
        c0, r0, cw, rh = cv2.boundingRect(mask)  # of the nonzero pixels (one pass, no threads)
        if cw == 0:
            return []
        pad = self._pad
        if (rh + 2 * pad) * (cw + 2 * pad) * _COMPACT_FRACTION <= height * width:
            # One window around every mask pixel, `pad` beyond them: the result inside it is the
            # full-frame one (the same argument as for the windows below).
            x0, y0 = max(c0 - pad, 0), max(r0 - pad, 0)
            x1, y1 = min(c0 + cw + pad, width), min(r0 + rh + pad, height)
            found, transposed = self._morph_contours(mask[y0:y1, x0:x1], x0, y0, opening=True)
            return _largest_k([(cv2.contourArea(c), c, transposed) for c in found], k)
        band_y0, src, grow = 0, mask, 1
        if self._erode_open is not None:
            # The band: rows holding mask pixels plus `pad` empty rows each side (or up to the
            # image edge), which is every row a window can reach. The erosion is exact on it
            # (an empty row erodes to empty whatever lies beyond the band) and empty outside.
            band_y0 = max(r0 - pad, 0)
            band = mask[band_y0 : min(r0 + rh + pad, height)]
            src = cv2.erode(band, self._erode_open, dst=self._buffer("eroded", band.shape))
            grow = self._grow
        return self._windows_contours(src, _windows(src, pad), band_y0, grow, k)

    def _morph_contours(self, roi: _Mat, x0: int, y0: int, *, opening: bool) -> tuple[Sequence[_Mat], bool]:
        """External contours (in image pixels, x/y swapped when `transposed`) of a window whose
        top-left pixel is image (x0, y0) after the morphology: the opening's erosion if
        `opening`, then the merged dilation and the closing's erosion. OpenCV's filters cost per
        row: a tall window is processed transposed."""
        transposed = roi.shape[0] > roi.shape[1]
        if transposed:
            roi = cv2.transpose(roi)
            x0, y0 = y0, x0
        if opening and self._erode_open is not None:
            roi = cv2.erode(roi, self._erode_open)
            if not cv2.countNonZero(roi):
                return (), transposed  # speckle only
        if self._erode_close is None:
            roi = cv2.dilate(roi, self._dilate, anchor=self._dilate_anchor)
        else:
            # The closing of the frame with nothing beyond its edges: on a margin of empty pixels,
            # cropped after. OpenCV's erosion takes what lies beyond the edge as set, so a blob a
            # few pixels from the edge (or a window's edge at the frame's) was closed out to it.
            m = self._close_margin
            roi = cv2.copyMakeBorder(roi, m, m, m, m, cv2.BORDER_CONSTANT, value=0)
            roi = cv2.dilate(roi, self._dilate, anchor=self._dilate_anchor)
            roi = np.ascontiguousarray(cv2.erode(roi, self._erode_close)[m:-m, m:-m])
        found, _ = cv2.findContours(roi, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE, offset=(x0, y0))
        return found, transposed

    def _windows_contours(
        self, src: _Mat, wins: list[list[int]], band_y0: int, grow: int, k: int
    ) -> list[_Mat]:
        """Dilation, closing's erosion and contours in each window (in `src` pixels; `src` starts
        at image row `band_y0`), largest possible first."""
        src_h, width = src.shape[0], src.shape[1]

        def contours_of(r: list[int]) -> tuple[Sequence[_Mat], bool]:
            x0, y0 = max(r[0], 0), max(r[1], 0)
            x1, y1 = min(r[2], width), min(r[3], src_h)
            return self._morph_contours(src[y0:y1, x0:x1], x0, y0 + band_y0, opening=False)

        return self._best_of_windows(wins, grow, k, contours_of)

    def _best_of_windows(
        self,
        wins: list[list[int]],
        grow: int,
        k: int,
        contours_of: Callable[[list[int]], tuple[Sequence[_Mat], bool]],
    ) -> list[_Mat]:
        """The k largest contours that `contours_of` finds in the windows, trying the window that
        can hold the largest blob first: r[4:8] is a window's tight box (x0, y0, x1, y1), and a
        blob lies inside it grown by `grow`, so windows that cannot beat the k-th best blob so
        far are skipped."""
        if not wins:
            return []
        if len(wins) > 1:
            wins.sort(key=lambda r: (r[6] - r[4] + 2 * grow) * (r[7] - r[5] + 2 * grow), reverse=True)
        best: list[tuple[float, _Mat, bool]] = []  # (polygon area, contour, transposed), largest first
        kth_area = -1.0  # polygon area of the k-th best contour so far
        min_area = self.cfg.min_area_px
        for r in wins:
            # the bound counts pixels: >= the pixel count >= the polygon area of any blob inside
            bound = (r[6] - r[4] + 2 * grow) * (r[7] - r[5] + 2 * grow)
            if bound <= kth_area or bound < min_area:
                break
            found, transposed = contours_of(r)
            for c in found:
                a = cv2.contourArea(c)
                if a > kth_area:
                    best.append((a, c, transposed))
                    if len(best) > 1:
                        best.sort(key=lambda e: e[0], reverse=True)
                    if len(best) >= k:
                        del best[k:]
                        kth_area = best[-1][0]
        return _largest_k(best, k)

    def _grid(self, height: int, width: int) -> _Grid | None:
        """The coarse sampling grid of the sampled pass for this frame size (cached), or None."""
        key = (height, width)
        if key not in self._grids:
            self._grids[key] = _make_grid(height, width, self._k_open, self._pad)
        return self._grids[key]

    def _sampled_contours(
        self, image: _Mat, channels: int, codes: tuple[int, ...], k: int
    ) -> list[_Mat] | None:
        """`_largest_contours` of the frame's mask without the full-frame colour conversion, or
        None where this does not apply (no opening, a small frame, heavy speckle).

        The opening keeps only pixels of k_open x k_open squares lying wholly inside the mask
        (clipped at the image edge), and every such square holds a point of the coarse grid
        (spacing <= k_open, see `_make_grid`). So the mask at the grid points, from one
        nearest-neighbour shrink of the image, shows where blobs can be: groups of grid hits,
        far enough apart that their blobs cannot meet, give windows, and the colour mask, the
        morphology and the contours run in those only. Exact: the same contours as the
        full-frame path (a test checks it)."""
        height, width = image.shape[0], image.shape[1]
        if height * width < _SAMPLED_MIN_PIXELS:
            return None
        grid = self._grid(height, width)
        if grid is None:
            return None
        small = cv2.resize(image, (grid.cols.size, grid.rows.size), interpolation=cv2.INTER_NEAREST_EXACT)
        groups = _windows(self._mask_flat(small, channels, codes), grid.pad)
        if len(groups) > _SAMPLED_MAX_WINDOWS:
            return None
        rows, cols = grid.rows, grid.cols
        k_o, a = self._k_open, self._k_open // 2
        margin = max(self._pad, a + 1)
        wins: list[list[int]] = []
        for g in groups:
            gx0, gy0, gx1, gy1 = int(cols[g[4]]), int(rows[g[5]]), int(cols[g[6] - 1]), int(rows[g[7] - 1])
            # where opened pixels can be: a k_o square (offsets -a .. k_o - 1 - a) holds a hit
            cx0, cy0 = max(gx0 - (k_o - 1 - a), 0), max(gy0 - (k_o - 1 - a), 0)
            cx1, cy1 = min(gx1 + a + 1, width), min(gy1 + a + 1, height)
            wins.append(
                [
                    max(cx0 - margin, 0), max(cy0 - margin, 0),
                    min(cx1 + margin, width), min(cy1 + margin, height),
                    cx0, cy0, cx1, cy1,
                    # the pixels those squares cover: the only mask pixels the window needs
                    max(gx0 - (k_o - 1), 0), max(gy0 - (k_o - 1), 0),
                    min(gx1 + k_o, width), min(gy1 + k_o, height),
                ]
            )  # fmt: skip

        def contours_of(r: list[int]) -> tuple[Sequence[_Mat], bool]:
            # Zero beyond the covered pixels, `margin` (> a) of zeros around the opened ones: the
            # erosion keeps exactly the frame's opened pixels (a square reaching past the window
            # also covers zeros), and the closing has the margin it needs.
            x0, y0 = r[0], r[1]
            win = np.zeros((r[3] - y0, r[2] - x0), dtype=np.uint8)
            win[r[9] - y0 : r[11] - y0, r[8] - x0 : r[10] - x0] = self._mask_flat(
                image[r[9] : r[11], r[8] : r[10]], channels, codes
            )
            return self._morph_contours(win, x0, y0, opening=True)

        return self._best_of_windows(wins, self._grow, k, contours_of)

    # -- world side -------------------------------------------------------------------------

    def detect(self, frame: CameraFrame, odom: Odometry, cam: CameraConfig) -> Detection:
        """Blob -> torso centre in the world with its covariance; p_world_m None without depth."""
        return self.detect_candidates(frame, odom, cam, 1)[0]

    def detect_candidates(
        self, frame: CameraFrame, odom: Odometry, cam: CameraConfig, max_blobs: int
    ) -> list[Detection]:
        """One Detection per blob of the `max_blobs` largest (largest first); one without a blob
        when nothing is found, so the list is never empty."""
        blobs = self.find_blobs(frame.image, frame.encoding, frame.depth_m, max_blobs)
        if not blobs:
            return [Detection(frame.t_ns, frame.uav_id, None, None, None)]
        K = frame.intrinsics
        h_img, w_img = frame.image.shape[:2]
        if (K.width_px, K.height_px) != (w_img, h_img):
            raise ImageError(
                f"camera frame of {frame.uav_id}: image is {w_img}x{h_img} but the intrinsics are "
                f"for {K.width_px}x{K.height_px}"
            )
        return [
            detection_from_blob(
                frame.t_ns,
                frame.uav_id,
                blob,
                K,
                odom,
                frame.R_body_cam,
                frame.p_body_cam_m,
                cam,
                self.cfg.body_half_depth_m,
            )
            for blob in blobs
        ]


@dataclass(frozen=True)
class _Grid:
    """The points `cv2.resize(..., INTER_NEAREST_EXACT)` samples when shrinking a frame."""

    rows: NDArray[np.intp]
    """Image row of each sample row (increasing)."""
    cols: NDArray[np.intp]
    pad: int
    """`_windows` pad, in samples: the groups of hits it separates are >= 2 pad_px + k_open
    pixels apart, so their blobs cannot meet."""


def _sampled(n: int, m: int) -> NDArray[np.intp]:
    """The indices out of `n` that a nearest-exact shrink to `m` keeps (read off a ramp)."""
    ramp = np.arange(n, dtype=np.float32).reshape(1, n)  # exact below 2**24
    kept = cv2.resize(ramp, (m, 1), interpolation=cv2.INTER_NEAREST_EXACT)
    return kept.ravel().astype(np.intp)


def _make_grid(height: int, width: int, k_open: int, pad_px: int) -> _Grid | None:
    """A grid of spacing <= k_open that holds a point of every k_open x k_open square of the
    frame, also of those the image edge clips (OpenCV's erosion counts outside pixels as set:
    offsets -a .. k_open - 1 - a with a = k_open // 2 leave k_open - a rows at the top edge and
    a + 1 at the bottom). None when the opening is too small to gain from it."""
    step = k_open if k_open % 2 else k_open - 1  # an even kernel's top edge needs one less
    if step < 2:
        return None
    a = k_open // 2
    axes = []
    for n in (height, width):
        idx = _sampled(n, -(-n // step))
        gaps = np.diff(idx) if idx.size > 1 else np.array([n])
        if gaps.min() < 1 or gaps.max() > k_open or idx[0] > k_open - 1 - a or idx[-1] < n - 1 - a:
            return None
        axes.append((idx, int(gaps.min())))
    (rows, g_r), (cols, g_c) = axes
    # hits in different groups are >= 2 pad + 1 samples apart, >= (2 pad + 1) * min gap pixels
    need = 2 * pad_px + k_open
    pad = max(0, -(-need // min(g_r, g_c)) - 1)
    return _Grid(rows, cols, -(-pad // 2))


def _largest_k(found: list[tuple[float, _Mat, bool]], k: int) -> list[_Mat]:
    """The contours of the `k` largest (polygon area, contour, transposed) entries, largest first
    (ties in their order), in image pixels (x, y)."""
    if len(found) > 1:
        found = sorted(found, key=lambda e: e[0], reverse=True)
    return [np.ascontiguousarray(c[..., ::-1]) if tr else c for _, c, tr in found[:k]]


def _filled(contour: _Mat) -> _Mat:
    """The contour's pixels, holes filled, in its bounding box (uint8 0 / 1)."""
    x, y, w, h = cv2.boundingRect(contour)
    filled = np.zeros((h, w), dtype=np.uint8)
    cv2.drawContours(filled, [contour], -1, 1, thickness=cv2.FILLED, offset=(-x, -y))
    return filled


def _apart(depths_m: Sequence[float], ratio: float) -> bool:
    """Do two depths next in order differ by more than `ratio` times the nearer one? (A jump:
    pieces whose depths rise in steps each under the ratio, ground receding, are not apart.)"""
    d = sorted(depths_m)
    return any(far - near > ratio * near for near, far in itertools.pairwise(d))


def _median_depth(d_box: NDArray[np.floating[Any]], filled: _Mat) -> float | None:
    """Median of the finite, > 0 depths where `filled` (0 / 1, same shape) is set; None if none.

    One sort of the blob's depths: the valid ones are the run after the last value <= 0 and
    before the first +inf (NaN sorts after +inf)."""
    s = np.sort(d_box[filled.view(np.bool_)])
    i0 = int(np.searchsorted(s, 0.0, side="right"))
    i1 = int(np.searchsorted(s, np.inf, side="left"))
    n = i1 - i0
    if n <= 0:
        return None
    k = i0 + n // 2
    return float(s[k]) if n % 2 else 0.5 * (float(s[k - 1]) + float(s[k]))


def _check_depth(depth_m: object, height: int, width: int) -> NDArray[np.floating[Any]]:
    if not isinstance(depth_m, np.ndarray):
        raise ImageError(f"depth: expected a numpy array, got {type(depth_m).__name__}")
    d = depth_m[:, :, 0] if depth_m.ndim == 3 and depth_m.shape[2] == 1 else depth_m
    if d.shape != (height, width):
        raise ImageError(
            f"depth: shape {tuple(depth_m.shape)} does not match the image ({height}x{width}, HxW)"
        )
    kind, size = d.dtype.kind, d.dtype.itemsize
    if kind != "f":
        raise ImageError(f"depth: expected float metres, got dtype {d.dtype}")
    if size not in (4, 8):
        d = d.astype(np.float32)
    return d


def detection_from_blob(
    t_ns: int,
    uav_id: str,
    blob: Blob,
    K: Intrinsics,
    odom: Odometry,
    R_body_cam: FloatArray,
    p_body_cam_m: FloatArray,
    cam: CameraConfig,
    body_half_depth_m: float,
) -> Detection:
    """The world side of a detection: blob centroid and depth -> torso centre and covariance.

    The surface point back-projected at the blob's depth moves `body_half_depth_m` further along
    the viewing ray (front of the body -> torso centre); the covariance is the pixel and depth
    noise model of `measurement_covariance_world` (odometry uncertainty is not added). One
    compiled call (`detection_world.world_detection`).
    """
    if blob.depth_m is None:
        return Detection(t_ns, uav_id, blob, None, None)
    from dvnfc_cli.core.detection_world import world_detection  # compiled: not loaded by `detect`

    u, v = blob.centroid_px
    p_world = np.empty(3)
    cov = np.empty((3, 3))
    world_detection(
        float(u),
        float(v),
        float(blob.depth_m),
        K.fx_px,
        K.fy_px,
        K.cx_px,
        K.cy_px,
        float(body_half_depth_m),
        # writable C copies: one compiled signature whatever the caller's arrays are
        np.array(odom.p_world_m, dtype=np.float64).reshape(3),
        np.array(odom.q_xyzw, dtype=np.float64).reshape(4),
        np.array(R_body_cam, dtype=np.float64).reshape(3, 3),
        np.array(p_body_cam_m, dtype=np.float64).reshape(3),
        float(cam.pixel_sigma_px),
        float(cam.depth_sigma_a_m),
        float(cam.depth_sigma_b_per_m),
        p_world,
        cov,
    )
    return Detection(t_ns, uav_id, blob, p_world, cov)
