"""UAV odometry: truth plus a slowly drifting error (first-order Gauss-Markov) and white noise.

The reported covariance is the stationary covariance of the error, as a real estimator would
report it (R_h of the paper's cost).
"""

from __future__ import annotations

import numpy as np

from dvnfc_cli.errors import BagError
from dvnfc_cli.records import FloatArray, Odometry
from dvnfc_cli.sim.state_kernels import ODOM_FIELDS, odometry_tick

NORMALS_BLOCK = 100
"""Control ticks of noise drawn from the rng at once (one draw per tick costs a numpy call)."""


class OdometryNoise:
    def __init__(
        self, *, sigma_m: float, vel_sigma_mps: float, tau_s: float, rng: np.random.Generator
    ) -> None:
        self.sigma_m = sigma_m
        self.vel_sigma_mps = vel_sigma_mps
        self.tau_s = tau_s
        self.rng = rng
        self.bias_m = rng.normal(0.0, sigma_m, 3) if sigma_m > 0 else np.zeros(3)
        self.cov_p_m2 = np.eye(3) * max(sigma_m, 1e-3) ** 2
        self._decay_dt_s = float("nan")
        self._decay_terms: tuple[float, float] = (1.0, 0.0)
        self._w_block: FloatArray = np.empty((0, 6))
        self._w_next = 0

    def _decay(self, dt_s: float) -> tuple[float, float]:
        """(phi, sqrt(1 - phi^2)) of a step dt_s, computed once per step length."""
        if dt_s != self._decay_dt_s:
            phi = np.exp(-dt_s / self.tau_s)
            self._decay_dt_s, self._decay_terms = dt_s, (phi, np.sqrt(1.0 - phi * phi))
        return self._decay_terms

    def set_sigma(self, sigma_m: float) -> None:
        """Change the error's stationary level (a fault window opens or closes): the reported
        covariance follows at once, the drifting error itself within about `tau_s`."""
        if sigma_m != self.sigma_m:
            self.sigma_m = sigma_m
            self.cov_p_m2 = np.eye(3) * max(sigma_m, 1e-3) ** 2

    def _normals(self) -> FloatArray:
        """The next six unit normals of the rng: drawn NORMALS_BLOCK ticks at a time (the same
        numbers, in the same order, as six at a time)."""
        if self._w_next >= len(self._w_block):
            self._w_block = self.rng.normal(0.0, 1.0, (NORMALS_BLOCK, 6))
            self._w_next = 0
        w: FloatArray = self._w_block[self._w_next]
        self._w_next += 1
        return w

    def measure(
        self, t_ns: int, dt_s: float, state_row: FloatArray, R_world_body: FloatArray
    ) -> tuple[Odometry, FloatArray]:
        """The odometry of a UAV in true state `state_row` (`World.state_row`; `R_world_body` its
        rotation matrix, which is also the odometry's) after `dt_s`, as its /K/odom message
        carries it: (odometry the stack sees, body-frame twist).

        The same numbers as `rosmsg.odometry_as_logged` of truth plus this error (a test checks
        it): what a replay of the log decodes."""
        phi, root = self._decay(dt_s)
        out = np.empty(ODOM_FIELDS)
        ok = odometry_tick(
            state_row, self.bias_m, self._normals(), phi, root, self.sigma_m, self.vel_sigma_mps, out
        )
        if not ok:
            raise BagError(f"odometry at t={t_ns} ns has an unusable orientation {out[3:7].tolist()}")
        v_body = out[10:13]
        out[13:16] = R_world_body @ v_body  # numpy's product, as odometry_from_msg computes it
        odom = Odometry(
            t_ns=int(t_ns),
            p_world_m=out[0:3],
            q_xyzw=out[3:7],
            v_world_mps=out[13:16],
            cov_p_m2=self.cov_p_m2.copy(),
        )
        return odom, v_body
