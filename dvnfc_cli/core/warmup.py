"""Load every compiled kernel of the onboard stack and the flight controller before a run.

numba compiles a kernel on its first call (or loads it from its on-disk cache, about 30 ms
each): `load_kernels` makes those first calls on a toy input, so that neither the compilation
of a machine's first run (some seconds) nor the cache loads land in a run's timed loop. It
runs once per process; later calls return at once.
"""

from __future__ import annotations

import numpy as np

from dvnfc_cli.config import (
    CameraConfig,
    ControllerConfig,
    FusionConfig,
    FusionMode,
    KalmanConfig,
    TrackerConfig,
    UavModelConfig,
    Variant,
)
from dvnfc_cli.core import association
from dvnfc_cli.core.cost import FormationProblem
from dvnfc_cli.core.depth_cut import cut_depth_edges
from dvnfc_cli.core.detector import detection_from_blob
from dvnfc_cli.core.finite import all_finite
from dvnfc_cli.core.flight import FlightController
from dvnfc_cli.core.formation import solve
from dvnfc_cli.core.fusion import Fusion
from dvnfc_cli.core.kalman import LocalKF
from dvnfc_cli.core.obstacles import Box, WorldGeometry
from dvnfc_cli.records import Blob, Detection, Estimate, Intrinsics, Odometry, TeammateMessage

_loaded = False


def load_kernels() -> None:
    """Call each kernel once (flight controller, fusion in both modes, formation solve of the
    DVNFC and the paper variants)."""
    global _loaded
    if _loaded:
        return
    for a in (np.zeros(3), np.zeros(4), np.eye(3), np.eye(6), np.eye(6)[0:3, 0:3]):
        all_finite(a)
        a.setflags(write=False)
        all_finite(a)
    FlightController(UavModelConfig(), TrackerConfig(), np.zeros(3), 0.0).step(
        0, np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3)
    )
    kf = LocalKF(KalmanConfig(), uav_id="warmup")
    for k in range(3):  # initialise, update, predict only
        z = np.array([1.0, 2.0, 1.0]) if k < 2 else None
        kf.step(k * 10_000_000, z, 0.01 * np.eye(3) if z is not None else None)
    ref = association.gate_reference(kf.estimate, 30_000_000, KalmanConfig())
    assert ref is not None
    association.nis(Detection(0, "warmup", None, np.zeros(3), np.eye(3)), ref)
    blob = Blob((1.0, 1.0), (0, 0, 1, 1), 1.0, np.zeros((0, 1, 2), np.int32), 2.0)
    odom = Odometry(0, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.eye(3))
    K = Intrinsics.from_vfov(32, 24, 60.0)
    detection_from_blob(0, "warmup", blob, K, odom, np.eye(3), np.zeros(3), CameraConfig(), 0.1)
    filled = np.ones((2, 2), np.uint8)
    for dtype in (np.float32, np.float64):  # the depth images of the renderer and of bags
        # a blob's box inside the frame (a strided view), or as wide as the frame (contiguous)
        for depth in (np.ones((3, 3), dtype)[:2, :2], np.ones((2, 2), dtype)):
            cut_depth_edges(filled, filled, depth, 0.15, np.empty((2, 2), np.uint8))
    mate = Estimate(t_ns=0, uav_id="mate", x=np.zeros(6), P=np.eye(6))
    for mode in FusionMode:
        fusion = Fusion("warmup", FusionConfig(mode=mode))
        fusion.receive(TeammateMessage(received_ns=0, estimate=mate, sender_p_world_m=np.zeros(3)))
        for k in range(1, 3):
            fusion.step(k * 10_000_000, kf.estimate)
    tower = WorldGeometry((Box((5.0, 0.0, 5.0), (1.0, 1.0, 5.0)),))
    for variant in (Variant.DVNFC, Variant.PAPER):
        problem = FormationProblem(
            x_h_world_m=np.array([0.0, 0.0, 1.0]),
            cov_h_m2=0.01 * np.eye(3),
            r_prev_world_m=np.array([4.0, 1.0, 4.0]),
            cov_r_m2=0.01 * np.eye(3),
            teammates_p_world_m=np.array([[-4.0, 1.0, 4.0]]),
            geometry=tower,
            camera=CameraConfig(),
            cfg=ControllerConfig(variant=variant),
        )
        solve(problem, problem.r_prev_world_m, 5)
    _loaded = True
