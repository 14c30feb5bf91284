"""The flight controller of one UAV: MPC tracker -> SO(3) controller -> rotor allocation."""

from __future__ import annotations

import numpy as np

from dvnfc_cli.config import TrackerConfig, UavModelConfig
from dvnfc_cli.core.jit import kernel
from dvnfc_cli.core.so3 import So3Controller, allocate_into, allocation_inverse, so3_law, vec3_copy
from dvnfc_cli.core.tracker import MpcTracker, advance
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
        self._Binv = allocation_inverse(uav)
        self._t_max = float(uav.max_rotor_thrust_n)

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
        """One control tick: returns the four rotor thrust commands in newtons.

        The same arithmetic as `tracker.step` -> `so3.compute` -> `allocate`, in one compiled
        call after the tracker's (Python) planning decision.
        """
        tr, so3 = self.tracker, self.so3
        bx, by = tr.prepare()
        p, v, a = tr.p_world_m.copy(), tr.v_world_mps.copy(), tr.a_world_mps2.copy()
        F, Rd, M, thrusts = np.empty(3), np.empty((3, 3)), np.empty(3), np.empty(4)
        yaw, rate = _control_tick(
            p,
            v,
            a,
            tr.last_plan_jerk[0],
            bx,
            by,
            tr.lim,
            self.dt_s,
            *tr.yaw_args(),
            so3.gains,
            so3.inertia,
            vec3_copy(p_world_m),
            vec3_copy(v_world_mps),
            np.array(R_world_body, dtype=np.float64).reshape(3, 3),  # a writable copy, as vec3_copy
            vec3_copy(omega_body_radps),
            so3.int_ex,
            F,
            Rd,
            M,
            self._Binv,
            self._t_max,
            thrusts,
        )
        self.reference = tr.commit(t_ns, p, v, a, yaw, rate)
        so3.last_force_world_n, so3.last_Rd = F, Rd
        return thrusts


@kernel
def _control_tick(
    p: FloatArray,
    v: FloatArray,
    a: FloatArray,
    jerk: FloatArray,
    bx: float,
    by: float,
    lim: FloatArray,
    dt: float,
    yaw: float,
    yaw_rate: float,
    goal_yaw: float,
    w_max: float,
    yaw_acc: float,
    gains: FloatArray,
    inertia: FloatArray,
    p_meas: FloatArray,
    v_meas: FloatArray,
    R: FloatArray,
    W: FloatArray,
    int_ex: FloatArray,
    F_out: FloatArray,
    Rd_out: FloatArray,
    M_out: FloatArray,
    Binv: FloatArray,
    t_max: float,
    thrusts_out: FloatArray,
) -> tuple[float, float]:
    """tracker.advance, then the SO(3) law on the new reference, then the rotor allocation.
    Returns the tracker's new (yaw, yaw rate)."""
    yaw, yaw_rate = advance(p, v, a, jerk, bx, by, lim, dt, yaw, yaw_rate, goal_yaw, w_max, yaw_acc)
    thrust = so3_law(
        gains, inertia, p_meas, v_meas, R, W, p, v, a, yaw, yaw_rate, dt, int_ex, F_out, Rd_out, M_out
    )
    allocate_into(Binv, t_max, thrust, M_out[0], M_out[1], M_out[2], thrusts_out)
    return yaw, yaw_rate
