"""The arrays a run's metrics are computed from, collected live (simulate) or read from a log (score).

`RunRecorder` is a sim sink that fills a `RunData`; `dvnfc_cli.score.log_reader` fills the same
record from a `run.mcap`, so a run scored live and the same run scored from its log agree.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dvnfc_cli.records import FloatArray, TeammateMessage
from dvnfc_cli.sim.sinks import CameraTick, UavTick


def stamp_s(t_ns: int) -> float:
    """A nanosecond stamp in seconds, correctly rounded: the float a TUM file's 9-decimal stamp of
    it reads back as (`t_ns * 1e-9` rounds twice, e.g. 11000000 -> 0.011000000000000001), so a
    trajectory taken from a log and the same trajectory read from its TUM file pair up alike."""
    return int(t_ns) / 1_000_000_000


@dataclass
class RunData:
    uav_ids: list[str]
    standoff_m: float
    settle_tol_m: float
    first_motion_s: float | None
    approach_s: float
    # control clock
    ctrl_t_s: list[float] = field(default_factory=list)
    uav_p_m: list[FloatArray] = field(default_factory=list)
    """(n, 3) true UAV positions per control tick."""
    uav_active: list[np.ndarray] = field(default_factory=list)
    human_t_s: list[float] = field(default_factory=list)
    human_p_m: list[FloatArray] = field(default_factory=list)
    # camera ticks: one row per UAV and tick
    cam_t_s: list[float] = field(default_factory=list)
    cam_uav: list[int] = field(default_factory=list)
    cam_detected: list[bool] = field(default_factory=list)
    cam_gt_visible: list[bool] = field(default_factory=list)
    cam_det_p_m: list[FloatArray] = field(default_factory=list)
    # fused estimates published
    est_t_s: list[float] = field(default_factory=list)
    est_uav: list[int] = field(default_factory=list)
    est_p_m: list[FloatArray] = field(default_factory=list)
    controller_ms: list[float] = field(default_factory=list)
    clearance_min_m: float = float("inf")
    collision_pairs: set[tuple[str, str]] = field(default_factory=set)
    collisions: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0
    worker_truth: bool = True
    """False for a log without the worker's ground truth (a replay of another project's bag): the
    metrics that need it are null."""


class RunRecorder:
    """A sim sink that fills a RunData."""

    def __init__(self, data: RunData) -> None:
        self.data = data
        self._index = {u: i for i, u in enumerate(data.uav_ids)}
        self._pending_p: dict[str, FloatArray] = {}
        self._pending_active: dict[str, bool] = {}
        self._pending_t: int | None = None

    def _flush_ctrl(self) -> None:
        if self._pending_t is None or len(self._pending_p) != len(self.data.uav_ids):
            return
        d = self.data
        d.ctrl_t_s.append(self._pending_t * 1e-9)
        d.uav_p_m.append(np.array([self._pending_p[u] for u in d.uav_ids]))
        d.uav_active.append(np.array([self._pending_active[u] for u in d.uav_ids]))
        self._pending_p.clear()
        self._pending_active.clear()
        self._pending_t = None

    def on_uav(self, tick: UavTick) -> None:
        if self._pending_t is not None and tick.t_ns != self._pending_t:
            self._pending_p.clear()
            self._pending_active.clear()
        self._pending_t = tick.t_ns
        self._pending_p[tick.uav_id] = tick.p_true_m
        self._pending_active[tick.uav_id] = tick.active
        self._flush_ctrl()

    def on_human(self, t_ns: int, p_world_m: FloatArray, q_xyzw: FloatArray) -> None:
        self.data.human_t_s.append(stamp_s(t_ns))
        self.data.human_p_m.append(np.asarray(p_world_m, float))

    def on_received(self, uav_id: str, msg: TeammateMessage) -> None:
        pass

    def on_camera(self, tick: CameraTick) -> None:
        d = self.data
        step = tick.step
        det = step.detection
        d.cam_t_s.append(tick.t_ns * 1e-9)
        d.cam_uav.append(self._index[tick.uav_id])
        d.cam_detected.append(det.found)
        d.cam_gt_visible.append(tick.gt_visible)
        d.cam_det_p_m.append(det.p_world_m if det.p_world_m is not None else np.full(3, np.nan))
        if step.fused is not None:
            d.est_t_s.append(stamp_s(step.fused.t_ns))
            d.est_uav.append(self._index[tick.uav_id])
            d.est_p_m.append(step.fused.x[:3].copy())
        if step.controller_ms is not None:
            d.controller_ms.append(step.controller_ms)

    def on_status(self, t_ns: int, clearance_m: dict[str, float], collisions: list[tuple[str, str]]) -> None:
        d = self.data
        if clearance_m:
            d.clearance_min_m = min(d.clearance_min_m, *clearance_m.values())
        now = set(collisions)
        d.collisions += len(now - d.collision_pairs)
        d.collision_pairs = now

    def on_event(self, t_ns: int, kind: str, data: dict[str, object]) -> None:
        pass
