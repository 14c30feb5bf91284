"""Colour-blob detector: centroid accuracy on synthetic workers, encodings, profiles, depth,
bad input, equality with full-frame morphology, and the world-side detection."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from dvnfc_cli.config import CameraConfig, DetectorConfig, HsvRange
from dvnfc_cli.core.camera import back_project, camera_pose_world, measurement_covariance_world
from dvnfc_cli.core.detector import PROFILES, Detector, resolve_builtin_profile
from dvnfc_cli.core.geometry import R_body_cam, yaw_to_quat
from dvnfc_cli.errors import ImageError, InputError
from dvnfc_cli.records import CameraFrame, Intrinsics, Odometry

ORANGES = ((255, 100, 0), (230, 120, 20), (200, 80, 5))  # RGB, lit to shaded
WHITE = (240, 240, 240)
GREY_BAR = (120, 120, 120)

Image = NDArray[np.uint8]


def detector(**kw: int) -> Detector:
    return Detector(PROFILES["orange"], DetectorConfig(**kw))


def background(h: int, w: int, kind: str, rng: np.random.Generator) -> Image:
    if kind == "grey":
        return np.full((h, w, 3), 110, np.uint8)
    if kind == "textured":  # shading and colour field (vegetation, gravel) plus sensor noise
        low = rng.normal(0.0, 1.0, (max(2, h // 40), max(2, w // 40), 4)).astype(np.float32)
        field = cv2.resize(low, (w, h), interpolation=cv2.INTER_CUBIC)
        img = (
            np.array([95, 115, 85], np.float32)
            + 30.0 * field[..., :1]
            + 8.0 * field[..., 1:]
            + rng.normal(0.0, 10.0, (h, w, 3))
        )
        return np.clip(img, 0, 255).astype(np.uint8)
    if kind == "cardboard_skin":  # must not be taken for orange
        img = np.full((h, w, 3), (165, 125, 85), np.uint8)  # brown cardboard
        img[: h // 2] = (224, 172, 140)  # skin
        img[: h // 4, : w // 2] = (150, 95, 60)  # darker brown (wood)
        return img
    if kind == "sky":
        return np.full((h, w, 3), (150, 180, 215), np.uint8)
    raise ValueError(kind)


def true_centroid(mask: Image) -> tuple[float, float, float]:
    m = cv2.moments(mask, binaryImage=True)
    return m["m10"] / m["m00"], m["m01"] / m["m00"], m["m00"]


def worker_scene(
    rng: np.random.Generator,
    *,
    size: tuple[int, int],
    kind: str,
    shape: str,
    occlude: bool,
    orange: tuple[int, int, int],
    stripe_px: int,
) -> tuple[Image, Image]:
    """An orange uniform with white stripes across it on a background, RGB; and the true
    uniform mask (stripes included, minus what the grey bar hides)."""
    w, h = size
    s = w / 320.0
    img = background(h, w, kind, rng)
    mask = np.zeros((h, w), np.uint8)
    cx, cy = rng.uniform(70 * s, w - 70 * s), rng.uniform(70 * s, h - 70 * s)
    if shape == "ellipse":
        axes = (round(rng.uniform(14, 30) * s), round(rng.uniform(35, 55) * s))
        cv2.ellipse(mask, (round(cx), round(cy)), axes, rng.uniform(-15, 15), 0, 360, 255, -1)
        half_h = axes[1]
    elif shape == "hexagon":
        ang = np.arange(6) * np.pi / 3 + rng.uniform(-0.2, 0.2, 6)
        rad = rng.uniform(25, 35, 6) * s
        pts = np.stack([cx + rad * np.cos(ang), cy + 1.5 * rad * np.sin(ang)], 1).round().astype(np.int32)
        cv2.fillConvexPoly(mask, cv2.convexHull(pts), 255)
        half_h = 30 * s
    elif shape == "worker":  # torso and two legs, the gap between them wider than the closing
        ww, half_h = rng.uniform(14, 22) * s, rng.uniform(35, 50) * s
        g = 7 * s
        pts = np.array(
            [
                [cx - ww, cy - half_h],
                [cx + ww, cy - half_h],
                [cx + ww, cy + half_h],
                [cx + g, cy + half_h],
                [cx + g, cy + 0.2 * half_h],
                [cx - g, cy + 0.2 * half_h],
                [cx - g, cy + half_h],
                [cx - ww, cy + half_h],
            ]
        )
        cv2.fillPoly(mask, [pts.round().astype(np.int32)], 255)
    else:  # rotated rectangle
        rect = ((cx, cy), (rng.uniform(25, 45) * s, rng.uniform(60, 100) * s), rng.uniform(-20, 20))
        cv2.fillConvexPoly(mask, cv2.boxPoints(rect).round().astype(np.int32), 255)
        half_h = 30 * s
    img[mask > 0] = orange
    stripes = np.zeros_like(mask)
    for y in (round(cy - 0.5 * half_h), round(cy), round(cy + 0.4 * half_h)):
        stripes[y : y + stripe_px] = 255
    img[(stripes > 0) & (mask > 0)] = WHITE
    truth = mask.copy()
    if occlude:  # a grey bar hides the right part; what it leaves is wider than the opening
        x0 = round(cx + 4 * s)
        img[:, x0 : x0 + round(200 * s)] = GREY_BAR
        truth[:, x0 : x0 + round(200 * s)] = 0
    noisy = np.clip(img.astype(np.float32) + rng.normal(0.0, 6.0, img.shape), 0, 255).astype(np.uint8)
    return noisy, truth


SHAPES = ("ellipse", "hexagon", "worker", "rectangle")
KINDS = ("grey", "textured", "cardboard_skin", "sky")


@pytest.mark.parametrize("size", [(320, 240), (640, 480)])
@pytest.mark.parametrize("shape", SHAPES)
def test_centroid_within_half_pixel(size: tuple[int, int], shape: str) -> None:
    """Stripes across the uniform, gaussian noise, four backgrounds, an occluding bar: the
    centroid stays within 0.5 px of the moments of the true uniform mask (stripes included)."""
    rng = np.random.default_rng([size[0], SHAPES.index(shape)])
    det = detector()
    worst = 0.0
    for i in range(16):
        img, truth = worker_scene(
            rng,
            size=size,
            kind=KINDS[i % 4],
            shape=shape,
            occlude=i % 4 == 3,
            orange=ORANGES[i % 3],
            stripe_px=2 + i % 3,
        )
        blob = det.find_blob(img, "rgb8")
        assert blob is not None
        tx, ty, area = true_centroid(truth)
        err = math.hypot(blob.centroid_px[0] - tx, blob.centroid_px[1] - ty)
        worst = max(worst, err)
        # the stripes are bridged: the blob is the whole uniform, not its largest piece
        assert blob.area_px == pytest.approx(area, rel=0.03)
        # and its box holds the uniform (the opening may trim tips thinner than its kernel)
        x, y, bw, bh = cv2.boundingRect(truth)
        bx, by, bbw, bbh = blob.bbox_px
        assert bx >= x - 1 and by >= y - 1 and bx + bbw <= x + bw + 1 and by + bbh <= y + bh + 1
        assert bbw >= 0.9 * bw and bbh >= 0.9 * bh
    assert worst < 0.5


def test_without_closing_the_stripes_split_the_blob() -> None:
    """Negative control: the same striped uniform without the closing gives its largest piece."""
    rng = np.random.default_rng(3)
    img, truth = worker_scene(
        rng, size=(320, 240), kind="grey", shape="rectangle", occlude=False, orange=ORANGES[0], stripe_px=3
    )
    _, _, area = true_centroid(truth)
    closed = detector().find_blob(img)
    split = detector(close_px=0).find_blob(img)
    assert closed is not None and split is not None
    assert closed.area_px == pytest.approx(area, rel=0.03)
    assert split.area_px < 0.6 * area


def test_speckle_is_ignored() -> None:
    rng = np.random.default_rng(4)
    img, truth = worker_scene(
        rng, size=(320, 240), kind="grey", shape="ellipse", occlude=False, orange=ORANGES[0], stripe_px=2
    )
    clean = detector().find_blob(img)
    ys, xs = rng.integers(0, 240, 400), rng.integers(0, 320, 400)
    speckled = img.copy()
    speckled[ys, xs] = ORANGES[0]  # isolated orange pixels all over, some touching the blob
    speckled[ys[:100], np.minimum(xs[:100] + 1, 319)] = ORANGES[0]  # and some 2-pixel ones
    blob = detector().find_blob(speckled)
    assert clean is not None and blob is not None
    tx, ty, _ = true_centroid(truth)
    assert math.hypot(blob.centroid_px[0] - tx, blob.centroid_px[1] - ty) < 0.5
    assert blob.area_px == pytest.approx(clean.area_px, rel=0.01)


def test_largest_blob_wins_after_bridging() -> None:
    """Several blobs: the largest wins, and it is judged after the closing: a striped uniform
    whose pieces are each smaller than a solid distractor still beats it."""
    img = np.full((240, 320, 3), 100, np.uint8)
    cv2.circle(img, (40, 40), 12, ORANGES[0], -1)  # ~450 px
    cv2.rectangle(img, (250, 150), (289, 189), ORANGES[1], -1)  # solid 40 x 40 = 1600 px
    worker = np.zeros((240, 320), np.uint8)
    cv2.rectangle(worker, (140, 60), (169, 159), 255, -1)  # 30 x 100 = 3000 px
    img[worker > 0] = ORANGES[2]
    for y in range(70, 150, 20):  # cut into five pieces of at most 30 x 26 = 780 px
        img[y : y + 4, 140:170] = WHITE
    blob = detector().find_blob(img)
    assert blob is not None
    assert blob.centroid_px == pytest.approx((154.5, 109.5), abs=0.05)
    assert blob.bbox_px == (140, 60, 30, 100)
    assert blob.area_px == 3000.0
    # with the worker gone, the distractor is the largest
    img[worker > 0] = 100
    blob = detector().find_blob(img)
    assert blob is not None and blob.bbox_px == (250, 150, 40, 40)
    assert blob.centroid_px == pytest.approx((269.5, 169.5), abs=1e-9)


def test_window_skipping_keeps_a_winner() -> None:
    """Windows are visited largest-bound first and skipped once they cannot beat the best blob:
    an L whose box is large but whose area (polygon 345.5) is below a 20 x 20 square's (361)
    must not hide the square, even though the square's eroded core box is only 18 x 18."""
    img = np.full((120, 200, 3), 100, np.uint8)
    img[10:48, 10:16] = ORANGES[0]  # L: 6 px arms, 38 px long
    img[42:48, 10:48] = ORANGES[0]
    img[60:80, 120:140] = ORANGES[0]  # square 20 x 20
    blob = detector(min_area_px=0).find_blob(img)
    assert blob is not None and blob.bbox_px == (120, 60, 20, 20)


def test_min_area() -> None:
    img = np.full((60, 80, 3), 100, np.uint8)
    img[20:25, 30:35] = ORANGES[0]  # 25 px
    assert detector(min_area_px=25).find_blob(img) is not None
    assert detector(min_area_px=26).find_blob(img) is None


def _random_mask(rng: np.random.Generator, h: int, w: int, *, speckle_max: float, ellipses_max: int) -> Image:
    """1 to `ellipses_max` filled ellipses (some cut by the image edge), 0 to 3 horizontal gaps
    (stripes) and up to `speckle_max` of the pixels set at random (uint8 0/255)."""
    mask = np.zeros((h, w), np.uint8)
    for _ in range(int(rng.integers(1, ellipses_max + 1))):
        c = (int(rng.integers(-5, w + 5)), int(rng.integers(-5, h + 5)))
        axes = (int(rng.integers(1, 25)), int(rng.integers(1, 25)))
        cv2.ellipse(mask, c, axes, float(rng.uniform(0, 180)), 0, 360, 255, -1)
    for _ in range(int(rng.integers(0, 4))):  # stripes and gaps
        y = int(rng.integers(0, h))
        mask[y : y + int(rng.integers(1, 6))] = 0
    mask[rng.random((h, w)) < rng.uniform(0.0, speckle_max)] = 255
    return mask


def _full_frame_contours(mask: Image, k_open: int, k_close: int) -> list[NDArray[np.int32]]:
    """Reference: open-then-close over the whole mask (the closing on a margin of empty pixels:
    nothing lies beyond the frame), then the external contours, largest polygon area first.
    cv2.morphologyEx for odd sizes; for even ones its erosion and a dilation anchored at the
    mirrored pixel (the true opening and closing, which do not shift)."""
    ref = mask
    if k_open > 1:
        ref = _true_morphology(ref, cv2.MORPH_OPEN, k_open)
    if k_close > 1:  # the closing of the frame with nothing beyond its edges
        padded = cv2.copyMakeBorder(ref, k_close, k_close, k_close, k_close, cv2.BORDER_CONSTANT, value=0)
        ref = np.ascontiguousarray(
            _true_morphology(padded, cv2.MORPH_CLOSE, k_close)[k_close:-k_close, k_close:-k_close]
        )
    found, _ = cv2.findContours(ref, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return sorted(found, key=cv2.contourArea, reverse=True)


def _true_morphology(mask: Image, op: int, k: int) -> Image:
    box = np.ones((k, k), np.uint8)
    if k % 2:
        return np.asarray(cv2.morphologyEx(mask, op, box))
    mirrored = (k - 1 - k // 2, k - 1 - k // 2)
    if op == cv2.MORPH_OPEN:
        return np.asarray(cv2.dilate(cv2.erode(mask, box), box, anchor=mirrored))
    return np.asarray(cv2.erode(cv2.dilate(mask, box, anchor=mirrored), box))


@pytest.mark.parametrize(("k_open", "k_close"), [(4, 0), (0, 8), (2, 2), (4, 6), (3, 7)])
def test_even_kernels_do_not_move_the_blob(k_open: int, k_close: int) -> None:
    """A filled square survives any opening and closing not larger than itself unchanged: the
    same bbox, area and centroid (cv2.morphologyEx with an even kernel moves it a pixel)."""
    mask = np.zeros((200, 200), np.uint8)
    mask[100:109, 100:109] = 255  # 9 x 9 px at (100, 100)
    det = Detector(
        (HsvRange(0, 179, 0, 255, 128, 255),), DetectorConfig(open_px=k_open, close_px=k_close, min_area_px=0)
    )
    blob = det.find_blob(mask, "mono8")
    assert blob is not None
    assert blob.bbox_px == (100, 100, 9, 9)
    assert blob.area_px == 81
    assert blob.centroid_px == pytest.approx((104.0, 104.0), abs=1e-9)
    # the true opening is anti-extensive and idempotent, so it equals the reference above
    assert np.array_equal(_true_morphology(mask, cv2.MORPH_OPEN, max(k_open, 2)), mask)


@pytest.mark.parametrize(
    ("box", "expected"),
    [
        ((150, 2, 171, 61), (150, 2, 21, 59)),  # 2 px below the top edge
        ((3, 100, 31, 161), (3, 100, 28, 61)),  # 3 px right of the left edge
        ((300, 200, 318, 238), (300, 200, 18, 38)),  # 2 px from the right and bottom edges
        ((0, 0, 20, 30), (0, 0, 20, 30)),  # cut by the frame: kept whole, not eroded from outside
    ],
)
def test_a_blob_near_the_frame_edge_is_not_closed_out_to_it(
    box: tuple[int, int, int, int], expected: tuple[int, int, int, int]
) -> None:
    """Nothing lies beyond the frame: OpenCV's erosion takes it as set, so a blob a few pixels from
    an edge was stretched to it (bbox, area and centroid biased; a QA round's repro)."""
    img = np.zeros((240, 320, 3), np.uint8)
    img[:] = (60, 130, 40)  # green (RGB)
    x0, y0, x1, y1 = box
    img[y0:y1, x0:x1] = ORANGES[0]
    blob = Detector.from_config(DetectorConfig()).find_blob(img, "rgb8")
    assert blob is not None
    assert blob.bbox_px == expected
    assert blob.area_px == expected[2] * expected[3]
    assert blob.centroid_px == pytest.approx((x0 + (x1 - x0 - 1) / 2, y0 + (y1 - y0 - 1) / 2), abs=1e-9)


def _filled(contour: NDArray[np.int32], h: int, w: int) -> Image:
    out = np.zeros((h, w), np.uint8)
    cv2.drawContours(out, [contour], -1, 1, cv2.FILLED)
    return out


@pytest.mark.parametrize("k_open, k_close", [(3, 7), (0, 7), (3, 0), (4, 6), (5, 5), (2, 9)])
def test_equals_full_frame_morphology(k_open: int, k_close: int) -> None:
    """The windowed morphology gives exactly the contour of open-then-close over the full frame
    (reference: cv2.morphologyEx on the whole mask), also for blobs touching the image edge."""
    rng = np.random.default_rng(k_open * 10 + k_close)
    det = Detector(
        (HsvRange(0, 179, 0, 255, 128, 255),), DetectorConfig(open_px=k_open, close_px=k_close, min_area_px=0)
    )
    checked = 0
    for _ in range(60):
        h, w = int(rng.integers(20, 120)), int(rng.integers(20, 160))
        mask = _random_mask(rng, h, w, speckle_max=0.05, ellipses_max=5)
        found = _full_frame_contours(mask, k_open, k_close)
        blob = det.find_blob(mask, "mono8")
        if not found:
            assert blob is None
            continue
        areas = [cv2.contourArea(c) for c in found]
        filled = _filled(found[0], h, w)
        best = found[0]
        if areas[0] == 0.0 or (len(areas) > 1 and areas[0] == areas[1]):
            continue  # degenerate or tied: the winner is not unique
        assert blob is not None
        tx, ty, area = true_centroid(filled)
        assert blob.area_px == area
        assert blob.centroid_px == pytest.approx((tx, ty), abs=1e-9)
        assert blob.bbox_px == cv2.boundingRect(best)
        checked += 1
    assert checked > 30


def _random_colour_mask_image(rng: np.random.Generator, h: int, w: int, speckle_max: float) -> Image:
    """`_random_mask` painted orange on gray."""
    mask = _random_mask(rng, h, w, speckle_max=speckle_max, ellipses_max=6)
    img = np.full((h, w, 3), 100, np.uint8)
    img[mask > 0] = ORANGES[0]
    return img


@pytest.mark.parametrize("k_open, k_close", [(3, 7), (2, 9), (4, 6), (5, 5), (3, 0), (0, 7)])
def test_one_window_and_split_windows_agree(
    k_open: int, k_close: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A compact mask is processed as one window around all its pixels, a spread one split into
    groups first: both must give the same k largest contours, point for point, on colour
    frames with blobs cut by the image edge, stripes and speckle."""
    import dvnfc_cli.core.detector as detector_module

    rng = np.random.default_rng(100 + k_open * 10 + k_close)
    det = detector(open_px=k_open, close_px=k_close, min_area_px=0)
    compact = 0
    for i in range(150):
        h, w = int(rng.integers(8, 160)), int(rng.integers(8, 200))
        if i % 2:
            img = _random_colour_mask_image(rng, h, w, 0.003 if i % 3 else 0.05)
        else:  # a worker-like striped blob, sometimes at the edge, in a larger frame
            h, w = 2 * h + 40, 2 * w + 40
            img = np.full((h, w, 3), 100, np.uint8)
            cx, cy = int(rng.integers(0, w)), int(rng.integers(0, h))
            ax = (int(rng.integers(2, 12)), int(rng.integers(2, 20)))
            cv2.ellipse(img, (cx, cy), ax, float(rng.uniform(0, 180)), 0, 360, ORANGES[1], -1)
            img[cy - 2 : cy, :] = WHITE
        image, channels, codes = det._validated(img, "rgb8")
        mask = det._mask(image, channels, codes)
        assert mask is not None
        got = det._largest_contours(mask.copy(), 3)
        rows = np.nonzero(mask.max(axis=1))[0]
        cols = np.nonzero(mask.max(axis=0))[0]
        pad = det._pad
        if rows.size and (rows[-1] - rows[0] + 1 + 2 * pad) * (cols[-1] - cols[0] + 1 + 2 * pad) * 8 <= h * w:
            compact += 1
        with monkeypatch.context() as m:
            m.setattr(detector_module, "_COMPACT_FRACTION", 10**9)  # never one window
            ref = det._largest_contours(mask.copy(), 3)
        assert [cv2.contourArea(c) for c in got] == [cv2.contourArea(c) for c in ref]
        if len({cv2.contourArea(c) for c in ref}) < len(ref):
            continue  # tie: either order is right
        for a, b in zip(got, ref, strict=True):  # the same regions (a transposed window may
            fa, fb = np.zeros((h, w), np.uint8), np.zeros((h, w), np.uint8)  # start elsewhere)
            cv2.drawContours(fa, [a], -1, 1, cv2.FILLED)
            cv2.drawContours(fb, [b], -1, 1, cv2.FILLED)
            assert np.array_equal(fa, fb)
    assert compact > 20, compact


@pytest.mark.parametrize("k_open, k_close", [(3, 7), (3, 0), (4, 6), (5, 5), (4, 0), (6, 3), (7, 9)])
def test_sampled_pass_equals_full_frame_morphology(
    k_open: int, k_close: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The sampled pass (colour mask only in windows found on a coarse grid) gives the k largest
    contours of open-then-close over the whole frame: random striped blobs, some cut by the
    image edge, thin lines the opening removes, speckle, odd frame sizes."""
    import dvnfc_cli.core.detector as detector_module

    monkeypatch.setattr(detector_module, "_SAMPLED_MIN_PIXELS", 0)
    monkeypatch.setattr(detector_module, "_SAMPLED_MAX_WINDOWS", 10**9)
    rng = np.random.default_rng(200 + k_open * 10 + k_close)
    det = detector(open_px=k_open, close_px=k_close, min_area_px=0)
    sampled = compared = 0
    for i in range(120):
        h, w = int(rng.integers(6, 150)), int(rng.integers(6, 190))
        img = _random_colour_mask_image(rng, h, w, 0.002 if i % 3 else 0.03)
        for _ in range(int(rng.integers(0, 4))):  # thin orange lines (1-2 px): the opening's job
            p0 = (int(rng.integers(-5, w + 5)), int(rng.integers(-5, h + 5)))
            p1 = (int(rng.integers(-5, w + 5)), int(rng.integers(-5, h + 5)))
            cv2.line(img, p0, p1, ORANGES[0], int(rng.integers(1, 3)))
        image, channels, codes = det._validated(img, "rgb8")
        got = det._sampled_contours(image, channels, codes, 3)
        if got is None:
            continue
        sampled += 1
        every = _full_frame_contours(det._mask(image, channels, codes), k_open, k_close)
        ref = every[:3]
        assert [cv2.contourArea(c) for c in got] == [cv2.contourArea(c) for c in ref], (i, h, w)
        areas = [cv2.contourArea(c) for c in every]
        if any(areas.count(cv2.contourArea(c)) > 1 for c in ref):
            continue  # tie: either blob is right
        for a, b in zip(got, ref, strict=True):
            assert np.array_equal(_filled(a, h, w), _filled(b, h, w)), (i, h, w)
        compared += 1
    assert sampled == 120 and compared > 60, (sampled, compared)


@pytest.mark.parametrize("k_open", [3, 4, 5, 6, 7])
def test_sampling_grid_holds_a_point_of_every_opening_square(k_open: int) -> None:
    """The grid is what cv2.resize(INTER_NEAREST_EXACT) samples, and every k x k window of rows
    (columns), clipped as OpenCV's erosion clips it at the image edge, holds one of its rows."""
    from dvnfc_cli.core.detector import _make_grid

    rng = np.random.default_rng(k_open)
    a = k_open // 2
    for n_h, n_w in [(240, 320), (480, 640), (7, 9), (101, 33), *rng.integers(4, 400, (20, 2)).tolist()]:
        grid = _make_grid(n_h, n_w, k_open, 7)
        assert grid is not None
        img = rng.integers(0, 256, (n_h, n_w, 3), dtype=np.uint8)
        small = cv2.resize(img, (grid.cols.size, grid.rows.size), interpolation=cv2.INTER_NEAREST_EXACT)
        assert np.array_equal(small, img[np.ix_(grid.rows, grid.cols)])
        for n, idx in ((n_h, grid.rows), (n_w, grid.cols)):
            on = np.zeros(n, bool)
            on[idx] = True
            for p in range(n):  # erosion square of pixel p: offsets -a .. k - 1 - a
                assert on[max(p - a, 0) : min(p + k_open - a, n)].any(), (n, p)
    assert _make_grid(240, 320, 2, 7) is None  # a 2 px opening: nothing to gain


def test_groups_that_touch_after_the_opening_are_one_blob() -> None:
    """Without a closing, two opened squares whose eroded cores are 3 px apart touch after the
    opening's dilation: one contour, as over the full frame (the window pad must keep them in
    one window)."""
    img = np.full((40, 60, 3), 100, np.uint8)
    img[10:13, 20:23] = ORANGES[0]  # rows 10-12, columns 20-22
    img[11:14, 23:26] = ORANGES[0]  # rows 11-13, columns 23-25: touches the first
    det = detector(open_px=3, close_px=0, min_area_px=0)
    ref = _full_frame_contours(det._mask(img, 3, (cv2.COLOR_RGB2HSV,)), 3, 0)
    assert len(ref) == 1
    blobs = det.find_blobs(img, "rgb8", None, 3)
    assert len(blobs) == 1 and blobs[0].area_px == 18.0


def test_colour_mask_equals_opencv_inrange() -> None:
    """The colour mask is the union of cv2.inRange over the profile's HSV boxes (one box, a
    wrapping hue, several ranges; odd sizes)."""
    rng = np.random.default_rng(3)
    profiles = [
        PROFILES["orange"],
        PROFILES["red"],
        (HsvRange(0, 179, 0, 255, 0, 255),),
        (HsvRange(90, 90, 7, 7, 0, 0), HsvRange(20, 60, 0, 80, 30, 200), HsvRange(175, 3, 100, 255, 1, 254)),
    ]
    for ranges in profiles:
        det = Detector(ranges, DetectorConfig())
        for h, w in ((1, 1), (7, 13), (240, 320), (61, 333)):
            img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
            hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
            ref = np.zeros((h, w), np.uint8)
            for r in ranges:
                hues = [(r.h_min, r.h_max)] if r.h_min <= r.h_max else [(r.h_min, 179), (0, r.h_max)]
                for h0, h1 in hues:
                    ref |= cv2.inRange(hsv, (h0, r.s_min, r.v_min), (h1, r.s_max, r.v_max))
            mask = det._mask(img, 3, (cv2.COLOR_RGB2HSV,))
            assert mask is not None
            assert np.array_equal(mask, ref), (ranges, h, w)


def test_odd_sizes_and_rgba_agree_with_rgb() -> None:
    rng = np.random.default_rng(11)
    det = detector()
    for h, w in ((239, 320), (240, 321), (241, 319), (240, 320)):
        img = _random_colour_mask_image(rng, h, w, 0.003)
        ref = det.find_blobs(img, "rgb8", None, 3)
        rgba = np.dstack([img, np.full((h, w), 255, np.uint8)])
        got = det.find_blobs(rgba, "rgba8", None, 3)
        assert [b.bbox_px for b in got] == [b.bbox_px for b in ref]
        assert [b.centroid_px for b in got] == [b.centroid_px for b in ref]


def test_encodings_agree() -> None:
    rng = np.random.default_rng(5)
    rgb, _ = worker_scene(
        rng, size=(320, 240), kind="textured", shape="worker", occlude=False, orange=ORANGES[0], stripe_px=2
    )
    det = detector()
    ref = det.find_blob(rgb, "rgb8")
    assert ref is not None
    alpha = rng.integers(0, 256, (240, 320, 1), dtype=np.uint8)  # alpha is ignored
    variants = {
        "bgr8": np.ascontiguousarray(rgb[..., ::-1]),
        "rgba8": np.concatenate([rgb, alpha], axis=2),
        "bgra8": np.concatenate([rgb[..., ::-1], alpha], axis=2),
        "8UC3": np.ascontiguousarray(rgb[..., ::-1]),
    }
    for enc, img in variants.items():
        blob = det.find_blob(img, enc)
        assert blob is not None, enc
        assert blob.centroid_px == ref.centroid_px and blob.bbox_px == ref.bbox_px
        assert blob.area_px == ref.area_px
        assert np.array_equal(blob.contour, ref.contour)
    # a non-contiguous view works the same
    big = np.zeros((480, 640, 3), np.uint8)
    big[::2, ::2] = rgb
    view_blob = det.find_blob(big[::2, ::2], "rgb8")
    assert view_blob is not None and view_blob.centroid_px == ref.centroid_px
    # the wrong channel order loses the orange: RGB orange read as BGR is blue
    assert det.find_blob(rgb, "bgr8") is None or det.find_blob(rgb, "bgr8").area_px < 0.1 * ref.area_px


def test_mono_has_no_colour_but_gray_works() -> None:
    img = np.full((120, 160), 20, np.uint8)  # dark background
    cv2.rectangle(img, (50, 30), (89, 99), 128, -1)  # a mid-grey 40 x 70 blob
    assert detector().find_blob(img, "mono8") is None  # orange needs colour
    gray = Detector(PROFILES["gray"])
    blob = gray.find_blob(img, "mono8")
    assert blob is not None
    assert blob.centroid_px == pytest.approx((69.5, 64.5)) and blob.area_px == 2800.0
    # HxWx1, 8UC1, mono16 and the same image as RGB give the same blob
    for img_x, enc in (
        (img[:, :, None], "mono8"),
        (img, "8UC1"),
        (img.astype(np.uint16) * 257, "mono16"),
        (np.repeat(img[:, :, None], 3, axis=2), "rgb8"),
    ):
        other = gray.find_blob(img_x, enc)
        assert other is not None and other.centroid_px == blob.centroid_px and other.area_px == blob.area_px


def hsv_patch_image(h_value: int) -> Image:
    """An RGB image with a 30 x 30 patch of the given OpenCV hue (S = V = 220) on grey."""
    img = np.full((80, 80, 3), 100, np.uint8)
    colour = cv2.cvtColor(np.array([[[h_value, 220, 220]]], np.uint8), cv2.COLOR_HSV2RGB)[0, 0]
    img[25:55, 25:55] = colour
    return img


def test_red_hue_wrap() -> None:
    det = Detector((HsvRange(170, 8, 120, 255, 100, 255),))
    for hue in (175, 179, 0, 3, 8):
        blob = det.find_blob(hsv_patch_image(hue))
        assert blob is not None, hue
        assert blob.bbox_px == (25, 25, 30, 30)
    for hue in (12, 90, 165):
        assert det.find_blob(hsv_patch_image(hue)) is None, hue
    # the built-in red profile wraps too; orange takes hue 12 and the orange-red 3 (6 deg, a
    # fluorescent uniform with its red channel clipped) but neither the reds 175 and 1 nor the
    # amber 20 (40 deg: signs, school buses)
    assert Detector(PROFILES["red"]).find_blob(hsv_patch_image(175)) is not None
    assert Detector(PROFILES["red"]).find_blob(hsv_patch_image(3)) is not None
    for hue in (3, 12, 19):
        assert detector().find_blob(hsv_patch_image(hue)) is not None, hue
    for hue in (175, 1, 20):
        assert detector().find_blob(hsv_patch_image(hue)) is None, hue


def test_orange_profile_rejects_brown_and_skin() -> None:
    rng = np.random.default_rng(6)
    img = background(240, 320, "cardboard_skin", rng)
    noisy = np.clip(img.astype(np.float32) + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8)
    assert detector().find_blob(noisy) is None
    # and a typical hi-vis orange, even shaded, is taken
    for rgb in (*ORANGES, (255, 140, 0), (180, 70, 10)):
        patch = np.full((40, 40, 3), 100, np.uint8)
        patch[10:30, 10:30] = rgb
        assert detector().find_blob(patch) is not None, rgb


def test_builtin_profiles() -> None:
    assert set(PROFILES) >= {"orange", "blue", "gray"}
    assert resolve_builtin_profile("ORANGE") == PROFILES["orange"]
    with pytest.raises(InputError, match="unknown colour profile"):
        resolve_builtin_profile("purple")
    with pytest.raises(InputError, match=r"ranges\[0\]\.h"):
        Detector((HsvRange(0, 180, 0, 255, 0, 255),))
    with pytest.raises(InputError, match=r"ranges\[0\]\.s"):
        Detector((HsvRange(0, 10, 200, 100, 0, 255),))
    with pytest.raises(InputError):
        Detector(())
    assert Detector.from_config(DetectorConfig(profile="blue")).ranges == PROFILES["blue"]
    with pytest.raises(InputError, match="built-in"):
        Detector.from_config(DetectorConfig(profile="custom.yaml"))
    with pytest.raises(InputError, match="close_px"):
        Detector(PROFILES["orange"], DetectorConfig(close_px=-1))
    blue = np.full((60, 60, 3), 100, np.uint8)
    blue[10:40, 10:40] = (20, 60, 200)  # workwear blue
    assert Detector(PROFILES["blue"]).find_blob(blue) is not None
    assert detector().find_blob(blue) is None


@pytest.mark.parametrize(
    "image, encoding, match",
    [
        (np.zeros((0, 0, 3), np.uint8), "rgb8", "empty"),
        (np.zeros((0, 10, 3), np.uint8), "rgb8", "empty"),
        (np.zeros((10, 0), np.uint8), "mono8", "empty"),
        (np.zeros((10, 10, 3), np.float32), "rgb8", "dtype"),
        (np.zeros((10, 10, 3), np.uint16), "rgb8", "dtype"),
        (np.zeros((10, 10), np.uint8), "mono16", "dtype"),
        (np.zeros((10, 10, 2), np.uint8), "rgb8", "channel"),
        (np.zeros((10, 10, 4), np.uint8), "rgb8", "channel"),
        (np.zeros((10, 10, 3), np.uint8), "rgba8", "channel"),
        (np.zeros((10, 10), np.uint8), "rgb8", "channel"),
        (np.zeros((10, 10, 3), np.uint8), "mono8", "channel"),
        (np.zeros((2, 10, 10, 3), np.uint8), "rgb8", "channel"),
        (np.zeros(10, np.uint8), "mono8", "channel"),
        (np.zeros((10, 10, 3), np.uint8), "yuv422", "encoding"),
        ([[0, 0], [0, 0]], "mono8", "numpy array"),
    ],
)
def test_bad_images_raise_image_error(image: object, encoding: str, match: str) -> None:
    with pytest.raises(ImageError, match=match):
        detector().find_blob(image, encoding)  # type: ignore[arg-type]


def test_defined_results_for_degenerate_images() -> None:
    det = detector()
    assert det.find_blob(np.zeros((240, 320, 3), np.uint8)) is None  # all black
    for h, w in ((240, 320), (7, 5), (31, 64)):
        full = np.zeros((h, w, 3), np.uint8)
        full[:] = ORANGES[0]
        blob = det.find_blob(full)
        assert blob is not None, (h, w)
        assert blob.bbox_px == (0, 0, w, h)
        assert blob.area_px == h * w
        assert blob.centroid_px == pytest.approx(((w - 1) / 2, (h - 1) / 2))
    for h, w in ((1, 1), (1, 7), (2, 3)):  # too small to hold anything: no crash, no blob
        tiny = np.zeros((h, w, 3), np.uint8)
        tiny[:] = ORANGES[0]
        assert Detector(PROFILES["orange"], DetectorConfig(min_area_px=20)).find_blob(tiny) is None


def test_depth_median_inside_the_blob() -> None:
    """Depth is the median over the filled blob only: background pixels in its bounding box
    (an L-shaped blob: most of the box), stripes read as 0, NaN and inf are not counted."""
    img = np.full((200, 200, 3), 100, np.uint8)
    blob_mask = np.zeros((200, 200), np.uint8)
    blob_mask[40:160, 40:60] = 255  # vertical bar of the L
    blob_mask[140:160, 40:160] = 255  # horizontal bar: bbox 120 x 120, blob 4400 px
    img[blob_mask > 0] = ORANGES[0]
    depth = np.full((200, 200), 30.0, np.float32)  # background, far
    depth[blob_mask > 0] = 5.0
    inside = np.argwhere(blob_mask > 0)
    depth[tuple(inside[::7].T)] = 0.0
    depth[tuple(inside[1::11].T)] = np.nan
    depth[tuple(inside[2::13].T)] = np.inf
    blob = detector().find_blob(img, "rgb8", depth)
    assert blob is not None and blob.depth_m == 5.0
    # median, not mean: half the blob at 4 m, half at 6 m, one pixel of each replaced by a
    # wild value on its side (the median of an even count is the mean of the middle two)
    depth[blob_mask > 0] = np.where(np.arange(4400) % 2 == 0, 4.0, 6.0)
    depth[tuple(inside[0])] = 0.5
    depth[tuple(inside[1])] = 1e6
    blob = detector().find_blob(img, "rgb8", depth.astype(np.float64)[:, :, None])
    assert blob is not None and blob.depth_m == pytest.approx(5.0)


def _worker_before_wall(
    wall_depth_m: float | NDArray[np.float32],
) -> tuple[Image, NDArray[np.float32], Image]:
    """A worker (torso and legs, white stripes, 4 m away) standing in front of a wider orange wall
    that shows on both sides of him and above his shoulders: one blob of the colour mask. RGB
    image, depth, and the worker's own mask."""
    h, w = 240, 320
    img = np.full((h, w, 3), 100, np.uint8)
    depth = np.full((h, w), 30.0, np.float32)  # the ground, far
    wall = np.zeros((h, w), np.uint8)
    wall[60:150, 60:260] = 255
    worker = np.zeros((h, w), np.uint8)
    worker[80:150, 140:176] = 255  # torso over the wall's lower edge
    worker[150:200, 140:154] = 255  # legs, the ground between them
    worker[150:200, 162:176] = 255
    img[wall > 0] = ORANGES[1]
    depth[wall > 0] = wall_depth_m if np.isscalar(wall_depth_m) else np.asarray(wall_depth_m)[wall > 0]
    img[worker > 0] = ORANGES[0]
    depth[worker > 0] = 4.0
    img[110:113, 140:176] = WHITE  # a stripe across his torso
    return img, depth, worker


def test_a_worker_before_an_orange_wall_is_cut_out_of_it_by_depth() -> None:
    """The colour mask merges him with the wall behind him; the depth edge between them cuts the
    blob in pieces: his (at 4 m, the centroid and area of his uniform exactly) and the wall's
    (at 6 m). Without depth, or with `depth_jump_ratio` null, it stays one blob."""
    img, depth, worker = _worker_before_wall(6.0)
    merged = detector().find_blobs(img, "rgb8", None, 3)
    assert len(merged) == 1 and merged[0].area_px > 2.5 * np.count_nonzero(worker)
    off = Detector(PROFILES["orange"], DetectorConfig(depth_jump_ratio=None)).find_blobs(
        img, "rgb8", depth, 3
    )
    assert [(b.centroid_px, b.area_px) for b in off] == [(merged[0].centroid_px, merged[0].area_px)]
    blobs = detector().find_blobs(img, "rgb8", depth, 3)
    assert len(blobs) >= 2
    assert [b.area_px for b in blobs] == sorted((b.area_px for b in blobs), reverse=True)
    his = [b for b in blobs if b.depth_m == 4.0]
    assert len(his) == 1 and all(b.depth_m == 6.0 for b in blobs if b is not his[0])
    # the far pixel of each edge leaves the blob: the near worker keeps every one of his
    cx, cy, area = true_centroid(worker)
    assert his[0].centroid_px == pytest.approx((cx, cy), abs=1e-9) and his[0].area_px == area
    assert sum(b.area_px for b in blobs) < merged[0].area_px  # the edges themselves are gone


def test_one_object_is_never_cut_by_depth() -> None:
    """An oblique wall (depth rising smoothly from 4 m to 9 m across it) and a lone worker whose
    legs frame the far ground stay one blob each, identical to the uncut one; so does a worker
    in front of a wall less than depth_jump_ratio behind him."""
    ramp = np.tile(np.linspace(4.0, 9.0, 320, dtype=np.float32), (240, 1))
    img, _, worker = _worker_before_wall(6.0)
    wall_only = np.full_like(img, 100)
    wall_only[60:150, 60:260] = ORANGES[1]
    lone = np.full_like(img, 100)
    lone[worker > 0] = ORANGES[0]
    _, lone_depth, _ = _worker_before_wall(6.0)
    near_wall = _worker_before_wall(4.0 * (1.0 + 0.9 * DetectorConfig().depth_jump_ratio))  # type: ignore[operator]
    for image, depth in ((wall_only, ramp), (lone, lone_depth), near_wall[:2]):
        cut = detector().find_blobs(image, "rgb8", depth, 3)
        whole = Detector(PROFILES["orange"], DetectorConfig(depth_jump_ratio=None)).find_blobs(
            image, "rgb8", depth, 3
        )
        assert len(cut) == 1
        assert (cut[0].centroid_px, cut[0].area_px, cut[0].depth_m) == (
            whole[0].centroid_px,
            whole[0].area_px,
            whole[0].depth_m,
        )


def test_depth_invalid_and_mismatched() -> None:
    img = np.full((60, 80, 3), 100, np.uint8)
    img[20:40, 30:50] = ORANGES[0]
    nan_depth = np.full((60, 80), np.nan, np.float32)
    blob = detector().find_blob(img, "rgb8", nan_depth)
    assert blob is not None and blob.depth_m is None
    zero_depth = np.zeros((60, 80), np.float32)
    assert detector().find_blob(img, "rgb8", zero_depth).depth_m is None  # type: ignore[union-attr]
    with pytest.raises(ImageError, match=r"depth.*does not match"):
        detector().find_blob(img, "rgb8", np.ones((30, 40), np.float32))
    with pytest.raises(ImageError, match=r"depth.*does not match"):
        detector().find_blob(img, "rgb8", np.ones((80, 60), np.float32))
    with pytest.raises(ImageError, match=r"depth.*float"):
        detector().find_blob(img, "rgb8", np.ones((60, 80), np.uint16))
    # checked even when no blob is found
    with pytest.raises(ImageError, match="depth"):
        detector().find_blob(np.zeros((60, 80, 3), np.uint8), "rgb8", np.ones((10, 10), np.float32))


def frame_with_square(
    depth_value: float, *, size: tuple[int, int] = (320, 240), pitch_deg: float = 0.0
) -> CameraFrame:
    """A 20 x 20 orange square centred on the principal point (centroid (159.5, 119.5))."""
    w, h = size
    img = np.full((h, w, 3), 100, np.uint8)
    img[110:130, 150:170] = ORANGES[0]
    depth = np.full((h, w), 40.0, np.float32)
    depth[110:130, 150:170] = depth_value
    return CameraFrame(
        t_ns=123,
        uav_id="uav1",
        image=img,
        encoding="rgb8",
        depth_m=depth,
        intrinsics=Intrinsics.from_vfov(320, 240, 60.0),
        R_body_cam=R_body_cam(math.radians(pitch_deg)),
        p_body_cam_m=np.array([0.1, 0.0, 0.0]),
    )


def odometry(p: tuple[float, float, float], yaw: float) -> Odometry:
    return Odometry(
        t_ns=100,
        p_world_m=np.array(p),
        q_xyzw=yaw_to_quat(yaw),
        v_world_mps=np.zeros(3),
        cov_p_m2=np.eye(3) * 1e-4,
    )


def test_detect_closed_form() -> None:
    """UAV at (1, 2, 3) facing +y, camera 10 cm ahead of the body, the worker's front 5 m away
    on the optical axis: the torso centre is 5 + 0.12 m further along +y."""
    cam = CameraConfig()
    det = detector()
    det_out = det.detect(frame_with_square(5.0), odometry((1.0, 2.0, 3.0), math.pi / 2), cam)
    assert det_out.found and det_out.t_ns == 123 and det_out.uav_id == "uav1"
    assert det_out.blob is not None and det_out.blob.centroid_px == pytest.approx((159.5, 119.5))
    assert det_out.p_world_m is not None
    assert np.allclose(
        det_out.p_world_m, [1.0, 2.1 + 5.0 + DetectorConfig().body_half_depth_m, 3.0], atol=1e-9
    )
    R_wc, _ = camera_pose_world(
        np.array([1.0, 2.0, 3.0]), yaw_to_quat(math.pi / 2), R_body_cam(0.0), np.array([0.1, 0, 0])
    )
    K = Intrinsics.from_vfov(320, 240, 60.0)
    assert np.allclose(det_out.cov_world_m2, measurement_covariance_world(159.5, 119.5, 5.0, K, R_wc, cam))
    # the long (depth) axis of the covariance is the viewing direction, world +y
    assert det_out.cov_world_m2 is not None
    _, V = np.linalg.eigh(det_out.cov_world_m2)
    assert abs(V[1, 2]) == pytest.approx(1.0, abs=1e-9)


def test_detect_pitched_camera_moves_along_the_ray() -> None:
    pitch = math.radians(20.0)
    frame = frame_with_square(6.0, pitch_deg=20.0)
    d = detector().detect(frame, odometry((0.0, 0.0, 4.0), 0.0), CameraConfig())
    assert d.p_world_m is not None
    axis = np.array([math.cos(pitch), 0.0, -math.sin(pitch)])
    assert np.allclose(d.p_world_m, np.array([0.1, 0.0, 4.0]) + (6.0 + 0.12) * axis, atol=1e-9)
    # off the axis: the surface point is at optical z = d, the torso 0.12 m further on the ray
    frame.image[:] = 100
    frame.image[30:50, 250:270] = ORANGES[0]
    frame.depth_m[30:50, 250:270] = 6.0  # type: ignore[index]
    d = detector().detect(frame, odometry((0.0, 0.0, 4.0), 0.0), CameraConfig())
    assert d.blob is not None and d.p_world_m is not None
    R_wc, p_wc = camera_pose_world(
        np.array([0.0, 0.0, 4.0]), yaw_to_quat(0.0), R_body_cam(pitch), np.array([0.1, 0, 0])
    )
    surface = R_wc @ back_project(*d.blob.centroid_px, 6.0, frame.intrinsics) + p_wc
    offset = d.p_world_m - surface
    assert np.linalg.norm(offset) == pytest.approx(0.12)
    assert np.allclose(np.cross(offset, surface - p_wc), 0.0, atol=1e-9)


def test_detect_without_depth_or_blob() -> None:
    cam = CameraConfig()
    frame = frame_with_square(float("nan"))
    d = detector().detect(frame, odometry((0, 0, 2), 0.0), cam)
    assert d.blob is not None and d.p_world_m is None and d.cov_world_m2 is None and not d.found
    frame.image[:] = 100
    d = detector().detect(frame, odometry((0, 0, 2), 0.0), cam)
    assert d.blob is None and not d.found
    # intrinsics for another image size: a clear error, not a wrong point
    bad = CameraFrame(
        t_ns=1,
        uav_id="uav2",
        image=frame_with_square(5.0).image,
        encoding="rgb8",
        depth_m=frame_with_square(5.0).depth_m,
        intrinsics=Intrinsics.from_vfov(640, 480, 60.0),
        R_body_cam=R_body_cam(0.0),
        p_body_cam_m=np.zeros(3),
    )
    with pytest.raises(ImageError, match="intrinsics"):
        detector().detect(bad, odometry((0, 0, 2), 0.0), cam)


REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "fiducials_raspicam"


@pytest.mark.parametrize("bag", ["aruco_images.bag", "fiducial_board_611.bag", "aruco_marker.bag"])
def test_real_frames_without_a_worker(bag: str) -> None:
    """Real camera frames with brown cardboard, a wooden board, skin and a red cushion but no
    orange worker: the orange profile finds nothing."""
    path = REALDATA / bag
    if not path.exists():
        pytest.skip(f"{path} not available (../shared/realdata is not part of the project)")
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.msgtype.endswith("CompressedImage")]
        frames = []
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            frames.append(cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR))
    assert frames
    for bgr in frames:
        assert detector().find_blob(bgr, "bgr8") is None


def test_a_frame_larger_than_the_reference_gets_scaled_pixel_sizes() -> None:
    """A 1280x960 frame (4x the onboard camera): stripes 12 px wide are bridged as 3 px ones are
    at 320x240, depth included; with the reference cleared the 7 px closing cannot."""
    h, w = 960, 1280
    img = np.full((h, w, 3), 110, np.uint8)
    img[240:640, 560:684] = (255, 100, 0)  # RGB orange, 124 x 400 px
    for y in (320, 440, 540):
        img[y : y + 12, 560:684] = (240, 240, 240)
    depth = np.full((h, w), 6.0, np.float32)
    depth[240:640, 560:684] = 4.0
    blob = Detector(PROFILES["orange"], DetectorConfig()).find_blob(img, "rgb8", depth)
    assert blob is not None
    assert blob.bbox_px == (560, 240, 124, 400)
    assert blob.centroid_px == pytest.approx((560 + 61.5, 240 + 199.5), abs=1e-9)
    assert blob.depth_m == pytest.approx(4.0)
    fixed = Detector(PROFILES["orange"], DetectorConfig(reference_short_side_px=None)).find_blob(img, "rgb8")
    assert fixed is not None and fixed.bbox_px[3] < 400  # a piece between two stripes
    small = cv2.resize(img, (320, 240), interpolation=cv2.INTER_AREA)
    at_ref = Detector(PROFILES["orange"], DetectorConfig()).find_blob(small, "rgb8")
    assert at_ref is not None and at_ref.bbox_px[3] == 100  # the same whole uniform at 320x240
