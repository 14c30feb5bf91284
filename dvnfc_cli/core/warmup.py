"""Load every compiled kernel of the onboard stack and the flight controller before a run.

numba compiles a kernel on its first call (or loads it from its on-disk cache, about 30 ms
each): `load_kernels` makes those first calls on a toy input, so that neither the compilation
of a machine's first run (some seconds) nor the cache loads land in a run's timed loop. It
runs once per process; later calls return at once.
"""

from __future__ import annotations

import numpy as np

from dvnfc_cli.config import FusionConfig, FusionMode, KalmanConfig, TrackerConfig, UavModelConfig
from dvnfc_cli.core.flight import FlightController
from dvnfc_cli.core.fusion import Fusion
from dvnfc_cli.core.kalman import LocalKF
from dvnfc_cli.records import Estimate, TeammateMessage

_loaded = False


def load_kernels() -> None:
    """Call each kernel once (flight controller, local KF, fusion in both modes)."""
    global _loaded
    if _loaded:
        return
    FlightController(UavModelConfig(), TrackerConfig(), np.zeros(3), 0.0).step(
        0, np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3)
    )
    kf = LocalKF(KalmanConfig(), uav_id="warmup")
    for k in range(3):  # initialise, update, predict only
        z = np.array([1.0, 2.0, 1.0]) if k < 2 else None
        kf.step(k * 10_000_000, z, 0.01 * np.eye(3) if z is not None else None)
    mate = Estimate(t_ns=0, uav_id="mate", x=np.zeros(6), P=np.eye(6))
    for mode in FusionMode:
        fusion = Fusion("warmup", FusionConfig(mode=mode))
        fusion.receive(TeammateMessage(received_ns=0, estimate=mate, sender_p_world_m=np.zeros(3)))
        for k in range(1, 3):
            fusion.step(k * 10_000_000, kf.estimate)
    _loaded = True
