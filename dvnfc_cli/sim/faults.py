"""Fault schedule of a scenario (SPEC `faults`): who is affected when."""

from __future__ import annotations

from dvnfc_cli.config import FaultConfig, FaultKind


class FaultSchedule:
    def __init__(self, faults: tuple[FaultConfig, ...]) -> None:
        self.faults = faults

    def _active(self, kind: FaultKind, uav_id: str | None, t_s: float) -> FaultConfig | None:
        """The first `kind` entry for `uav_id` (or for every UAV) whose window (`from_s` to
        `to_s`, open ends unbounded) holds `t_s`."""
        for f in self.faults:
            if f.kind is not kind or (f.uav is not None and uav_id is not None and f.uav != uav_id):
                continue
            lo = f.from_s if f.from_s is not None else float("-inf")
            hi = f.to_s if f.to_s is not None else float("inf")
            if lo <= t_s < hi:
                return f
        return None

    def _window(self, kind: FaultKind, uav_id: str | None, t_s: float) -> bool:
        return self._active(kind, uav_id, t_s) is not None

    def camera_dropped(self, uav_id: str, t_s: float) -> bool:
        return self._window(FaultKind.CAMERA_DROPOUT, uav_id, t_s)

    def comm_lost(self, uav_id: str, t_s: float) -> bool:
        """A link touching `uav_id` is cut (comm_loss without `uav` cuts every link)."""
        return self._window(FaultKind.COMM_LOSS, uav_id, t_s)

    def failure(self, uav_id: str) -> FaultConfig | None:
        for f in self.faults:
            if f.kind is FaultKind.UAV_FAILURE and f.uav == uav_id:
                return f
        return None

    def failed(self, uav_id: str, t_s: float) -> bool:
        f = self.failure(uav_id)
        return f is not None and f.at_s is not None and t_s >= f.at_s

    def transitions(self, t_prev_s: float, t_s: float) -> list[tuple[str, FaultConfig]]:
        """Windowed faults that started or ended in (t_prev_s, t_s]: ("start" | "end", fault)."""
        out: list[tuple[str, FaultConfig]] = []
        for f in self.faults:
            if f.kind is FaultKind.UAV_FAILURE:
                continue
            lo = f.from_s if f.from_s is not None else (0.0 if f.kind is FaultKind.ODOM_NOISE else None)
            hi = f.to_s
            if lo is not None and (t_prev_s < lo <= t_s or (lo <= 0.0 and t_prev_s < 0.0 <= t_s)):
                out.append(("start", f))
            if hi is not None and t_prev_s < hi <= t_s:
                out.append(("end", f))
        return out

    def odom_sigma_m(self, uav_id: str, default_m: float, t_s: float = 0.0) -> float:
        """The odometry noise level of `uav_id` at `t_s`: the `sigma_m` of the first `odom_noise`
        entry for it whose window holds `t_s`, else `default_m` (sigma_m is required by the schema)."""
        f = self._active(FaultKind.ODOM_NOISE, uav_id, t_s)
        return default_m if f is None or f.sigma_m is None else f.sigma_m
