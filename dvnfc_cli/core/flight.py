"""The flight controller of one UAV: MPC tracker -> SO(3) controller -> rotor allocation."""

from __future__ import annotations

import numpy as np

from dvnfc_cli.config import TrackerConfig, UavModelConfig
from dvnfc_cli.core.jit import kernel
from dvnfc_cli.core.so3 import So3Controller, allocate_into, allocation_inverse, so3_law
from dvnfc_cli.core.tracker import MpcTracker, PlanInputs, PlanResult, plan_and_advance
from dvnfc_cli.records import FloatArray, TrackerReference

LOOK_AT_MIN_M = 0.5
"""A target nearer than this horizontally has no bearing worth turning to: `look_at` keeps the
yaw, and the search's facing check (sim.loop) counts the UAV as facing it."""


class FlightController:
    """Turns piecewise-constant desired poses into rotor thrusts at the control rate."""

    def __init__(
        self, uav: UavModelConfig, tracker: TrackerConfig, p0_world_m: FloatArray, yaw0_rad: float
    ) -> None:
        self.uav = uav
        self.dt_s = 1.0 / tracker.rate_hz
        self.tracker = MpcTracker(tracker, np.asarray(p0_world_m, float), yaw0_rad)
        self.so3 = So3Controller(uav)
        self._consts = _constants(self.so3, allocation_inverse(uav), float(uav.max_rotor_thrust_n))
        self._t_ns: int | None = None

    def set_goal(self, p_world_m: FloatArray, yaw_rad: float) -> None:
        self.tracker.set_goal(np.asarray(p_world_m, float), yaw_rad)

    def look_at(self, p_current_m: FloatArray, p_target_m: FloatArray) -> None:
        """Yaw toward a target from where the UAV is now (keeps the worker in view in transit)."""
        # scalars, with numpy's hypot and arctan2 (math's differ in the last bit now and then)
        dx = np.float64(p_target_m[0]) - np.float64(p_current_m[0])
        dy = np.float64(p_target_m[1]) - np.float64(p_current_m[1])
        if float(np.hypot(dx, dy)) > LOOK_AT_MIN_M:
            self.tracker.set_goal_yaw(float(np.arctan2(dy, dx)))

    def turn(self, yaw_step_rad: float) -> None:
        """Turn the goal's yaw by `yaw_step_rad`, keeping its position (a search in place)."""
        self.tracker.set_goal_yaw(self.tracker.goal_yaw_rad + yaw_step_rad)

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
        call, planning included; its arrays go in packed (state, measurement, outputs: one
        buffer each).
        """
        tr, so3 = self.tracker, self.so3
        meas = np.concatenate(
            (
                np.asarray(p_world_m, dtype=np.float64).reshape(3),
                np.asarray(v_world_mps, dtype=np.float64).reshape(3),
                np.asarray(R_world_body, dtype=np.float64).reshape(9),
                np.asarray(omega_body_radps, dtype=np.float64).reshape(3),
            )
        )
        out = np.empty(_OUT_FIELDS)
        inputs = tr.plan_inputs()
        tr.take_period(inputs, _control_tick(inputs, self._consts, meas, so3.int_ex, out))
        self._t_ns = int(t_ns)
        so3.last_force_world_n, so3.last_Rd = out[0:3], out[3:12].reshape(3, 3)
        return out[15:19]

    @property
    def reference(self) -> TrackerReference | None:
        """The tracker's reference at the end of the last control tick (None before the first)."""
        if self._t_ns is None:
            return None
        return self.tracker.reference(self._t_ns)


_OUT_FIELDS = 19
"""Outputs of `_control_tick`: force (0:3), desired rotation (3:12), moment (12:15), thrusts (15:19)."""


def _constants(so3: So3Controller, Binv: FloatArray, t_max: float) -> FloatArray:
    """The per-tick constants of `_control_tick` in one array: gains (0:9), inertia (9:12),
    allocation inverse (12:28, row-major), max rotor thrust (28)."""
    return np.concatenate((so3.gains, so3.inertia, np.asarray(Binv).reshape(16), [t_max]))


@kernel
def _control_tick(
    plan: PlanInputs, consts: FloatArray, meas: FloatArray, int_ex: FloatArray, out: FloatArray
) -> PlanResult:
    """plan_and_advance(*plan), which advances the state plan[0] = (p, v, a) in place; then the
    SO(3) law on that new reference with the measurement (p, v, R, omega) = meas, then the rotor
    allocation (`out`: see _OUT_FIELDS). Returns plan_and_advance's result."""
    res = plan_and_advance(*plan)
    pva, tcfg = plan[0], plan[2]
    p, v, a = pva[0:3], pva[3:6], pva[6:9]
    gains, inertia = consts[0:9], consts[9:12]
    Binv = consts[12:28].reshape((4, 4))
    dt, t_max = tcfg[13], consts[28]
    M = out[12:15]
    thrust = so3_law(
        gains,
        inertia,
        meas[0:3],
        meas[3:6],
        meas[6:15].reshape((3, 3)),
        meas[15:18],
        p,
        v,
        a,
        res[0],
        res[1],
        dt,
        int_ex,
        out[0:3],
        out[3:12].reshape((3, 3)),
        M,
    )
    allocate_into(Binv, t_max, thrust, M[0], M[1], M[2], out[15:19])
    return res
