"""What the closed loop hands to its sinks (MCAP log, metrics, rerun, progress)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from dvnfc_cli.records import FloatArray, Intrinsics, Odometry, StackStep, TeammateMessage


@dataclass(frozen=True, eq=False)
class CameraTick:
    """One camera tick of one UAV, with what the camera saw and what the stack made of it."""

    t_ns: int
    uav_id: str
    rgb: np.ndarray | None
    """HxWx3 uint8 RGB, None with the geometric camera or a dropout."""
    depth_mm: np.ndarray | None
    """HxW uint16 millimetres (0 = invalid): exactly what the stack saw."""
    intrinsics: Intrinsics
    R_body_cam: FloatArray
    p_body_cam_m: FloatArray
    step: StackStep
    gt_visible: bool
    dropped: bool
    rgb_compressed: tuple[str, bytes] | None = None
    """(CompressedImage format, data) of a lossy (jpeg) log, whose decode is `rgb`: the log gets
    these bytes, not a second encoding of the decoded image."""


@dataclass(frozen=True, eq=False)
class UavTick:
    """State of one UAV at a control tick."""

    t_ns: int
    uav_id: str
    odom: Odometry
    p_true_m: FloatArray
    q_true_xyzw: FloatArray
    active: bool
    v_body_mps: FloatArray | None = None
    """The body-frame velocity of the /K/odom message `odom` is the decoding of (None: the log
    derives it from `odom`)."""


class SimSink(Protocol):
    def on_uav(self, tick: UavTick) -> None: ...

    def on_human(self, t_ns: int, p_world_m: FloatArray, q_xyzw: FloatArray) -> None: ...

    def on_received(self, uav_id: str, msg: TeammateMessage) -> None: ...

    def on_camera(self, tick: CameraTick) -> None: ...

    def on_status(
        self, t_ns: int, clearance_m: dict[str, float], collisions: list[tuple[str, str]]
    ) -> None: ...

    def on_event(self, t_ns: int, kind: str, data: dict[str, object]) -> None: ...
