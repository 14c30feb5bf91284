"""Typed, frozen records that flow between sources, the onboard stack and sinks.

Arrays are numpy float64 unless said. Frames: world ENU (z up); body FLU; camera optical
(z forward, x right, y down). Time stamps are integer nanoseconds (`t_ns`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Intrinsics:
    """Pinhole intrinsics of an undistorted image."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float

    @staticmethod
    def from_vfov(width_px: int, height_px: int, vfov_deg: float) -> Intrinsics:
        """Square pixels, principal point at the image centre (as MuJoCo renders)."""
        f = 0.5 * height_px / float(np.tan(np.deg2rad(vfov_deg) / 2.0))
        return Intrinsics(width_px, height_px, f, f, (width_px - 1) / 2.0, (height_px - 1) / 2.0)

    def matrix(self) -> FloatArray:
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class Odometry:
    """A UAV state estimate (what the stack sees) or a recorded pose."""

    t_ns: int
    p_world_m: FloatArray
    q_xyzw: FloatArray
    v_world_mps: FloatArray
    cov_p_m2: FloatArray
    """3x3 position covariance as reported (R_h of the paper's cost)."""


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One RGB(-D) frame of a UAV camera with the mount and intrinsics it was taken with."""

    t_ns: int
    uav_id: str
    image: NDArray[np.uint8]
    encoding: str
    """rgb8 | bgr8 | rgba8 | bgra8 | mono8."""
    depth_m: NDArray[np.float32] | None
    intrinsics: Intrinsics
    R_body_cam: FloatArray
    """Rotation of the camera optical frame in the body frame."""
    p_body_cam_m: FloatArray


@dataclass(frozen=True, eq=False)
class Blob:
    """The chosen colour blob in one image."""

    centroid_px: tuple[float, float]
    bbox_px: tuple[int, int, int, int]
    """x, y, w, h."""
    area_px: float
    contour: NDArray[np.int32]
    depth_m: float | None
    """Median of the valid depth pixels inside the blob mask, None if none is valid."""


@dataclass(frozen=True, eq=False)
class Detection:
    """Detector output of one frame: the worker's torso centre in the world, with covariance."""

    t_ns: int
    uav_id: str
    blob: Blob | None
    p_world_m: FloatArray | None
    cov_world_m2: FloatArray | None

    @property
    def found(self) -> bool:
        return self.p_world_m is not None


@dataclass(frozen=True, eq=False)
class Estimate:
    """A filter estimate of the worker: state [x y z vx vy vz] (world, m and m/s) and 6x6 covariance."""

    t_ns: int
    uav_id: str
    x: FloatArray
    P: FloatArray


@dataclass(frozen=True, eq=False)
class TeammateMessage:
    """A teammate's fused estimate as it reached this UAV (`received_ns`) through the comms model."""

    received_ns: int
    estimate: Estimate
    sender_p_world_m: FloatArray
    """The sender's own position when it sent."""
    sender_desired_world_m: FloatArray | None = None
    """The sender's latest desired position (its intent), None before its controller ran.
    Teammates plan against it (separation, O_prior) where known, else against sender_p."""


@dataclass(frozen=True, eq=False)
class DesiredPose:
    """Formation controller output."""

    t_ns: int
    uav_id: str
    p_world_m: FloatArray
    yaw_rad: float
    cost: float
    iterations: int


@dataclass(frozen=True, eq=False)
class TrackerReference:
    """Smooth reference from the MPC tracker for the SO(3) controller."""

    t_ns: int
    p_world_m: FloatArray
    v_world_mps: FloatArray
    a_world_mps2: FloatArray
    yaw_rad: float
    yaw_rate_radps: float


@dataclass(frozen=True, eq=False)
class StackStep:
    """What one camera tick of one UAV produced."""

    t_ns: int
    uav_id: str
    detection: Detection
    local: Estimate | None
    fused: Estimate | None
    desired: DesiredPose | None
    controller_ms: float | None
    """Wall time of the formation controller call when it fired and a clock was injected."""
    gated: bool = False
    """The detection had a world point but the innovation gate kept it from the filter."""
