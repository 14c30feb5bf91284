"""The flight controller of one UAV: MPC tracker -> SO(3) controller -> rotor allocation."""

from __future__ import annotations

import numpy as np

from dvnfc_cli.config import TrackerConfig, UavModelConfig
from dvnfc_cli.core.so3 import So3Controller, allocate
from dvnfc_cli.core.tracker import MpcTracker
from dvnfc_cli.records import FloatArray, TrackerReference


class FlightController:
    """Turns piecewise-constant desired poses into rotor thrusts at the control rate."""

    def __init__(
        self, uav: UavModelConfig, tracker: TrackerConfig, p0_world_m: FloatArray, yaw0_rad: float
    ) -> None:
        self.uav = uav
        self.dt_s = 1.0 / tracker.rate_hz
        self.tracker = MpcTracker(tracker, np.asarray(p0_world_m, float), yaw0_rad)
        self.so3 = So3Controller(uav)
        self.reference: TrackerReference | None = None

    def set_goal(self, p_world_m: FloatArray, yaw_rad: float) -> None:
        self.tracker.set_goal(np.asarray(p_world_m, float), yaw_rad)

    def look_at(self, p_current_m: FloatArray, p_target_m: FloatArray) -> None:
        """Yaw toward a target from where the UAV is now (keeps the worker in view in transit)."""
        d = np.asarray(p_target_m, float)[:2] - np.asarray(p_current_m, float)[:2]
        if float(np.hypot(d[0], d[1])) > 0.5:
            self.tracker.set_goal(self.tracker.goal_p_world_m, float(np.arctan2(d[1], d[0])))

    def step(
        self,
        t_ns: int,
        p_world_m: FloatArray,
        v_world_mps: FloatArray,
        R_world_body: FloatArray,
        omega_body_radps: FloatArray,
    ) -> FloatArray:
        """One control tick: returns the four rotor thrust commands in newtons."""
        self.reference = self.tracker.step(t_ns)
        wrench = self.so3.compute(
            self.reference, p_world_m, v_world_mps, R_world_body, omega_body_radps, self.dt_s
        )
        thrusts: FloatArray = allocate(wrench, self.uav)
        return thrusts
