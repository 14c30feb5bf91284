"""Detector speed: `Detector.find_blob` against the bare chain cvtColor + inRange + findContours.

Usage: .venv/bin/python benchmarks/bench_detector.py [--repeats N] [--threads N]

For each size (320x240, 640x480) it builds realistic synthetic frames (a worker-sized orange
figure with white reflective stripes, shaded and noisy) on three backgrounds: `textured`
(colour field plus sensor noise, with a few orange-ish speckles as real cameras give, and a
brown cardboard-like patch), `flat` (a smooth, speckle-free background like a clean
render) and `speckled` (textured with 1% of the pixels orange at random: more separate groups
than the sampled pass takes, so the full-frame mask is used; its worst case). It times,
interleaved in one run, the bare chain and find_blob without and with a depth image, and
prints the median per call and the ratio find_blob / bare chain.
The floor (work plan): ratio <= 1.3 on the textured frame at both sizes.
"""

from __future__ import annotations

import argparse
import timeit

import cv2
import numpy as np
from numpy.typing import NDArray

from dvnfc_cli.config import DetectorConfig
from dvnfc_cli.core.detector import PROFILES, Detector


def realistic_frame(
    width_px: int, height_px: int, seed: int = 0, *, textured: bool = True, speckle: float = 0.0
) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """RGB frame and depth (metres) of a worker about 5 m away (at 320x240); `speckle`: that
    fraction of the pixels turned orange at random (a worst case for the sampled pass)."""
    rng = np.random.default_rng(seed)
    s = width_px / 320.0
    low = rng.normal(0.0, 1.0, (6, 8, 3)).astype(np.float32)
    field = cv2.resize(low, (width_px, height_px), interpolation=cv2.INTER_CUBIC)
    base = np.array([95.0, 115.0, 85.0], dtype=np.float32)  # greenish grey (RGB)
    if textured:  # vegetation / gravel colour field plus sensor noise
        img = base + 25.0 * field + rng.normal(0.0, 12.0, (height_px, width_px, 3)).astype(np.float32)
    else:
        img = base + 8.0 * field
    sky = int(0.25 * height_px)
    img[:sky] = np.array([150.0, 180.0, 215.0], dtype=np.float32)
    x0, y0 = int(30 * s), int(150 * s)
    img[y0 : y0 + int(40 * s), x0 : x0 + int(60 * s)] = (165.0, 125.0, 85.0)  # cardboard brown
    img = np.clip(img, 0, 255).astype(np.uint8)
    # The worker: torso, legs, arms, in orange with a horizontal shading gradient.
    figure = np.zeros((height_px, width_px), dtype=np.uint8)
    cx, top = int(165 * s), int(85 * s)
    cv2.ellipse(figure, (cx, top + int(22 * s)), (int(9 * s), int(18 * s)), 0, 0, 360, 255, -1)
    cv2.rectangle(figure, (cx - int(8 * s), top + int(35 * s)), (cx - int(2 * s), top + int(75 * s)), 255, -1)
    cv2.rectangle(figure, (cx + int(2 * s), top + int(35 * s)), (cx + int(8 * s), top + int(75 * s)), 255, -1)
    arm = int(4 * s)
    cv2.line(figure, (cx - int(9 * s), top + int(10 * s)), (cx - int(15 * s), top + int(38 * s)), 255, arm)
    cv2.line(figure, (cx + int(9 * s), top + int(10 * s)), (cx + int(15 * s), top + int(38 * s)), 255, arm)
    shade = np.linspace(0.75, 1.0, width_px, dtype=np.float32)[None, :, None]
    orange = (np.array([255.0, 105.0, 10.0], dtype=np.float32) * shade).astype(np.uint8)
    inside = figure > 0
    img[inside] = np.broadcast_to(orange, img.shape)[inside]
    stripes = np.zeros_like(figure)
    for y in (top + int(18 * s), top + int(30 * s), top + int(55 * s), top + int(65 * s)):
        cv2.line(stripes, (0, y), (width_px - 1, y), 255, max(1, int(2 * s)))
    img[(stripes > 0) & inside] = (235, 235, 235)
    if textured:
        img = np.clip(img.astype(np.float32) + rng.normal(0.0, 6.0, img.shape), 0, 255).astype(np.uint8)
    img[rng.random((height_px, width_px)) < speckle] = (255, 110, 10)
    depth = np.full((height_px, width_px), 12.0, dtype=np.float32)
    depth[inside] = 5.0
    depth[:sky] = 0.0
    return img, depth


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--repeats", type=int, default=25)
    parser.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads (default: OpenCV's)")
    args = parser.parse_args()
    if args.threads is not None:
        cv2.setNumThreads(args.threads)
    detector = Detector(PROFILES["orange"], DetectorConfig())
    orange = PROFILES["orange"][0]
    lo = np.array([orange.h_min, orange.s_min, orange.v_min], dtype=np.uint8)
    hi = np.array([orange.h_max, orange.s_max, orange.v_max], dtype=np.uint8)
    print(
        f"OpenCV {cv2.__version__}, {cv2.getNumThreads()} thread(s); "
        f"medians of {args.repeats} interleaved repeats, microseconds per call"
    )
    print(f"{'frame':>18} {'bare':>8} {'find':>8} {'ratio':>6} {'+depth':>8} {'ratio':>6}  blob")
    for width, height in ((320, 240), (640, 480)):
        for kind in ("textured", "flat", "speckled"):
            img, depth = realistic_frame(
                width, height, textured=kind != "flat", speckle=0.01 if kind == "speckled" else 0.0
            )

            def bare(img: NDArray[np.uint8] = img) -> object:
                hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
                mask = cv2.inRange(hsv, lo, hi)
                return cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)

            def find(img: NDArray[np.uint8] = img) -> object:
                return detector.find_blob(img, "rgb8")

            def find_depth(img: NDArray[np.uint8] = img, depth: NDArray[np.float32] = depth) -> object:
                return detector.find_blob(img, "rgb8", depth)

            number = max(20, int(2_000_000 / (width * height)))
            times: dict[str, list[float]] = {"bare": [], "find": [], "depth": []}
            for fn in (bare, find, find_depth):  # warm-up
                timeit.timeit(fn, number=number)
            for _ in range(args.repeats):
                for name, fn in (("bare", bare), ("find", find), ("depth", find_depth)):
                    times[name].append(timeit.timeit(fn, number=number) / number * 1e6)
            med = {k: float(np.median(v)) for k, v in times.items()}
            blob = detector.find_blob(img, "rgb8", depth)
            desc = (
                "none"
                if blob is None
                else f"u={blob.centroid_px[0]:.1f} v={blob.centroid_px[1]:.1f} "
                f"area={blob.area_px:.0f} d={blob.depth_m}"
            )
            label = f"{width}x{height} {kind}"
            print(
                f"{label:>18} {med['bare']:8.1f} {med['find']:8.1f} {med['find'] / med['bare']:6.2f} "
                f"{med['depth']:8.1f} {med['depth'] / med['bare']:6.2f}  {desc}"
            )


if __name__ == "__main__":
    main()
