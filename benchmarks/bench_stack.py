"""Onboard stack timings, measured in one run: detector vs the bare OpenCV chain (timed in
alternating blocks), local KF + fusion step, one full per-UAV camera tick, and a formation
controller step at Imax 200.

    .venv/bin/python benchmarks/bench_stack.py
"""

from __future__ import annotations

import statistics
import time
import timeit

import cv2
import numpy as np

from dvnfc_cli.config import (
    CameraConfig,
    ControllerConfig,
    DetectorConfig,
    FusionConfig,
    KalmanConfig,
    TowerConfig,
    WorldConfig,
)
from dvnfc_cli.core.cost import FormationProblem
from dvnfc_cli.core.detector import Detector, resolve_builtin_profile
from dvnfc_cli.core.formation import solve
from dvnfc_cli.core.fusion import Fusion
from dvnfc_cli.core.geometry import R_body_cam
from dvnfc_cli.core.kalman import LocalKF
from dvnfc_cli.core.obstacles import world_geometry
from dvnfc_cli.records import CameraFrame, Estimate, Intrinsics, Odometry, TeammateMessage


def frame(w: int, h: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    img = rng.integers(60, 140, (h, w, 3), dtype=np.uint8)
    img[: h // 3] = (150, 180, 220)
    cx, cy = w // 2, h // 2
    cv2.ellipse(img, (cx, cy), (w // 20, h // 7), 0, 0, 360, (255, 115, 13), -1)
    for k in (-1, 0, 1):
        cv2.line(img, (cx - w // 20, cy + k * h // 20), (cx + w // 20, cy + k * h // 20), (255, 255, 255), 2)
    depth = np.full((h, w), 6.0, np.float32)
    return img, depth


def median_ms(fn, n: int) -> float:  # type: ignore[no-untyped-def]
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts) * 1e3


def interleaved_ms(a, b, rounds: int = 15, number: int = 40) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """Medians (ms per call) of `a` and `b` timed in alternating blocks of `number` calls, so
    that a load change on this shared machine hits both alike."""
    ta, tb = [], []
    for _ in range(rounds):
        ta.append(timeit.timeit(a, number=number) / number)
        tb.append(timeit.timeit(b, number=number) / number)
    return statistics.median(ta) * 1e3, statistics.median(tb) * 1e3


def main() -> None:
    rng = np.random.default_rng(0)
    ranges = resolve_builtin_profile("orange")
    det = Detector(ranges, DetectorConfig())
    r = ranges[0]
    lo = np.array([r.h_min, r.s_min, r.v_min], np.uint8)
    hi = np.array([r.h_max, r.s_max, r.v_max], np.uint8)
    for w, h in ((320, 240), (640, 480)):
        img, depth = frame(w, h, rng)

        def bare(img: np.ndarray = img) -> None:
            hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
            mask = cv2.inRange(hsv, lo, hi)
            cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)

        ours, ref = interleaved_ms(lambda img=img, depth=depth: det.find_blob(img, "rgb8", depth), bare)
        print(
            f"detector {w}x{h}: ours {ours:.3f} ms, bare cvtColor+inRange+findContours "
            f"{ref:.3f} ms, ratio {ours / ref:.2f}x"
        )

    # one full camera tick: detector + local KF + fusion with two teammates
    K = Intrinsics.from_vfov(320, 240, 60.0)
    img, depth = frame(320, 240, rng)
    odom = Odometry(
        0, np.array([-5.0, 0.0, 3.0]), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.eye(3) * 4e-4
    )
    kf = LocalKF(KalmanConfig(), uav_id="uav1")
    fusion = Fusion("uav1", FusionConfig())
    cam = CameraConfig()
    t = [0]

    def tick() -> None:
        t[0] += 33_333_333
        fr = CameraFrame(
            t[0], "uav1", img, "rgb8", depth, K, R_body_cam(np.deg2rad(20.0)), np.array([0.12, 0, -0.05])
        )
        d = det.detect(fr, odom, cam)
        local = kf.step(t[0], d.p_world_m, d.cov_world_m2)
        for mate in ("uav2", "uav3"):
            est = Estimate(t[0] - 10_000_000, mate, np.array([0, 0, 1.0, 0, 0, 0]), np.eye(6) * 0.01)
            fusion.receive(TeammateMessage(t[0], est, np.array([3.0, 3.0, 3.0])))
        fusion.step(t[0], local)

    def kf_fusion() -> None:
        t[0] += 33_333_333
        local = kf.step(t[0], np.array([0.0, 0.0, 1.0]), np.eye(3) * 0.01)
        fusion.step(t[0], local)

    print(f"local KF + fusion step: {median_ms(kf_fusion, 500):.3f} ms")
    print(f"full camera tick at 320x240 (detector, KF, fusion): {median_ms(tick, 500):.3f} ms (floor 2 ms)")

    geometry = world_geometry(WorldConfig(tower=TowerConfig()))
    cfg = ControllerConfig()
    problem = FormationProblem(
        x_h_world_m=np.array([8.0, 0.0, 1.0]),
        cov_h_m2=np.eye(3) * 0.01,
        r_prev_world_m=np.array([3.0, -1.0, 3.0]),
        cov_r_m2=np.eye(3) * 4e-4,
        teammates_p_world_m=np.array([[4.0, 4.0, 3.0], [8.0, -5.0, 3.0]]),
        geometry=geometry,
        camera=cam,
        cfg=cfg,
        index=0,
        n_uavs=3,
    )
    x0 = np.array([3.0, -1.0, 3.0])
    ms = median_ms(lambda: solve(problem, x0, cfg.imax_moving), 200)
    print(
        f"formation controller step at Imax {cfg.imax_moving} (tower, 2 teammates): {ms:.3f} ms (floor 3 ms)"
    )


if __name__ == "__main__":
    main()
